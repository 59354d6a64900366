//! Raster file io: float32 TIFF (3-channel XYZ and single-channel, e.g.
//! SCARED's `left_depth_map.tiff` / `scene_points%06d.tiff` and disparity),
//! single-channel float32 OpenEXR depth (`depth%06d.exr`, channel `Y`), and
//! 8-bit PNG.
//!
//! Readers are strict about what they accept (sample type, channel count,
//! size) and name the file and the problem otherwise; they never convert
//! invalid-pixel conventions (that is the caller's job, see `scared.rs`).
//! Writers are atomic (temp file + rename). TIFFs are written contiguous
//! (chunky) RGB/grey float32, as OpenCV and tifffile write them, so every
//! common reader opens them: uncompressed, or Deflate without a predictor
//! ([`write_xyz_tiff_deflate`], the release's scene points). EXR uses ZIP
//! compression (lossless, compact for depth maps with large invalid areas).

use std::io::{BufReader, Write};
use std::path::Path;

use exr::prelude as exrs;
use exr::prelude::traits::{ReadChannels as _, ReadLayers as _, WritableImage as _};
use tiff::ColorType;
use tiff::decoder::{Decoder, DecodingResult};
use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, colortype};

use crate::domain::core::types::{DepthMap, Grid, RgbImage, XyzImage};
use crate::domain::formats::error::{FormatError, FormatErrorKind, write_atomically};

fn tiff_error(path: &Path, e: tiff::TiffError) -> FormatError {
    match e {
        tiff::TiffError::IoError(io) => FormatError::io(path, io),
        e => FormatError::new(path, FormatErrorKind::Tiff(e)),
    }
}

fn describe_tiff_color(c: ColorType) -> (usize, String) {
    let n = c.num_samples() as usize;
    (n, format!("{c:?}"))
}

/// Decodes the first image of a float32 TIFF with `channels` samples per
/// pixel: (width, height, interleaved samples).
fn read_f32_tiff(path: &Path, channels: usize) -> Result<(u32, u32, Vec<f32>), FormatError> {
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let len = file.metadata().map_err(|e| FormatError::io(path, e))?.len();
    read_f32_tiff_from(path, BufReader::new(file), len, channels)
}

/// Checks that no entry of the first IFD claims more values than the file
/// (`len` bytes) can hold, then rewinds. The `tiff` crate reserves a tag's
/// values by its count before reading them, with limits that cannot be set
/// before its first IFD is read: a 400-byte file made it reserve 256 MB
/// (found by the fuzz run, `tests/it/fuzz.rs`).
fn check_tiff_counts<R: std::io::Read + std::io::Seek>(
    path: &Path,
    r: &mut R,
    len: u64,
) -> Result<(), FormatError> {
    use std::io::SeekFrom;
    let io = |e| FormatError::io(path, e);
    let mut head = [0u8; 16];
    let n = r.read(&mut head).map_err(io)?;
    let little = match &head[..2.min(n)] {
        b"II" => true,
        b"MM" => false,
        _ => return r.seek(SeekFrom::Start(0)).map(drop).map_err(io), // the crate says what is wrong
    };
    let u = |b: &[u8]| -> u64 {
        let v = b.iter().rev().fold(0u64, |a, &x| a << 8 | x as u64);
        if little {
            v
        } else {
            b.iter().fold(0u64, |a, &x| a << 8 | x as u64)
        }
    };
    let big = n >= 4 && u(&head[2..4]) == 43;
    let (ifd, count_len, entry_len) = match (big, n) {
        (false, 8..) => (u(&head[4..8]), 2, 12),
        (true, 16..) => (u(&head[8..16]), 8, 20),
        _ => return r.seek(SeekFrom::Start(0)).map(drop).map_err(io),
    };
    let too_big = |what: String| FormatError::new(path, FormatErrorKind::Truncated(what));
    if ifd.saturating_add(count_len) > len {
        return Err(too_big(format!(
            "the first IFD at {ifd} lies beyond the file's {len} bytes"
        )));
    }
    r.seek(SeekFrom::Start(ifd)).map_err(io)?;
    let mut buf = [0u8; 20];
    r.read_exact(&mut buf[..count_len as usize]).map_err(io)?;
    let entries = u(&buf[..count_len as usize]);
    if entries.saturating_mul(entry_len) > len {
        return Err(too_big(format!(
            "the IFD claims {entries} entries, more than the file's {len} bytes hold"
        )));
    }
    for _ in 0..entries {
        r.read_exact(&mut buf[..entry_len as usize]).map_err(io)?;
        let (tag, kind) = (u(&buf[0..2]), u(&buf[2..4]));
        let count = if big { u(&buf[4..12]) } else { u(&buf[4..8]) };
        let size = match kind {
            3 | 8 => 2,
            4 | 9 | 11 | 13 => 4,
            5 | 10 | 12 | 16..=18 => 8,
            _ => 1,
        };
        if count.saturating_mul(size) > len {
            return Err(too_big(format!(
                "tag {tag} claims {count} values, more than the file's {len} bytes hold"
            )));
        }
    }
    r.seek(SeekFrom::Start(0)).map(drop).map_err(io)
}

/// [`read_f32_tiff`] from any seekable reader; `path` names it in errors.
fn read_f32_tiff_from<R: std::io::Read + std::io::Seek>(
    path: &Path,
    reader: R,
    len: u64,
    channels: usize,
) -> Result<(u32, u32, Vec<f32>), FormatError> {
    // What the file can hold decides what may be allocated, not its header
    // (a 400-byte file claimed 256 MB, the crate's own limit: the fuzz run).
    let most = len.saturating_mul(MAX_EXPANSION);
    let mut limits = tiff::decoder::Limits::default();
    limits.decoding_buffer_size = usize::try_from(most).unwrap_or(usize::MAX);
    limits.intermediate_buffer_size = limits
        .intermediate_buffer_size
        .min(limits.decoding_buffer_size);
    let mut reader = reader;
    check_tiff_counts(path, &mut reader, len)?;
    let mut dec = Decoder::new(reader)
        .map_err(|e| tiff_error(path, e))?
        .with_limits(limits);
    let (w, h) = dec.dimensions().map_err(|e| tiff_error(path, e))?;
    let claimed = w as u64 * h as u64 * channels as u64 * 4;
    if claimed > most {
        return Err(FormatError::new(
            path,
            FormatErrorKind::WrongShape {
                expected: format!("at most {MAX_EXPANSION} times the file's {len} bytes of pixels"),
                found: format!("a {w}x{h} image of {channels} float32 samples a pixel"),
            },
        ));
    }
    let color = dec.colortype().map_err(|e| tiff_error(path, e))?;
    let (n, name) = describe_tiff_color(color);
    if n != channels {
        return Err(FormatError::new(
            path,
            FormatErrorKind::WrongChannels {
                expected: format!("{channels} ({w}x{h} float32)"),
                found: n,
            },
        ));
    }
    let planar = dec
        .find_tag_unsigned::<u16>(tiff::tags::Tag::PlanarConfiguration)
        .map_err(|e| tiff_error(path, e))?;
    if channels > 1 && planar == Some(2) {
        return Err(FormatError::invalid(
            path,
            "planar (separate-plane) tiff is not supported; expected interleaved samples",
        ));
    }
    let samples = match dec.read_image().map_err(|e| tiff_error(path, e))? {
        DecodingResult::F32(v) => v,
        other => {
            return Err(FormatError::new(
                path,
                FormatErrorKind::WrongSampleType {
                    expected: "float32".to_string(),
                    found: decoding_name(&other, &name),
                },
            ));
        }
    };
    let expected = w as usize * h as usize * channels;
    if samples.len() != expected {
        return Err(FormatError::new(
            path,
            FormatErrorKind::Truncated(format!("{} of {expected} samples", samples.len())),
        ));
    }
    Ok((w, h, samples))
}

fn decoding_name(d: &DecodingResult, color: &str) -> String {
    let t = match d {
        DecodingResult::U8(_) => "uint8",
        DecodingResult::U16(_) => "uint16",
        DecodingResult::U32(_) => "uint32",
        DecodingResult::U64(_) => "uint64",
        DecodingResult::F16(_) => "float16",
        DecodingResult::F32(_) => "float32",
        DecodingResult::F64(_) => "float64",
        DecodingResult::I8(_) => "int8",
        DecodingResult::I16(_) => "int16",
        DecodingResult::I32(_) => "int32",
        DecodingResult::I64(_) => "int64",
    };
    format!("{t} ({color})")
}

/// A float32 H x W x 3 TIFF, channels in file order.
pub fn read_xyz_tiff(path: &Path) -> Result<XyzImage, FormatError> {
    let (w, h, s) = read_f32_tiff(path, 3)?;
    let data = s.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    Ok(Grid::from_vec(w, h, data))
}

/// A float32 H x W x 3 TIFF held in memory (a member read out of an
/// archive); `name` is what errors call it (the archive path and member).
pub fn read_xyz_tiff_bytes(name: &Path, bytes: &[u8]) -> Result<XyzImage, FormatError> {
    let len = bytes.len() as u64;
    let (w, h, s) = read_f32_tiff_from(name, std::io::Cursor::new(bytes), len, 3)?;
    let data = s.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    Ok(Grid::from_vec(w, h, data))
}

/// Writes a float32 H x W x 3 TIFF (photometric RGB, as OpenCV writes CV_32FC3),
/// uncompressed, as SCARED's own files are.
pub fn write_xyz_tiff(path: &Path, img: &XyzImage) -> Result<(), FormatError> {
    write_xyz_tiff_with(path, img, Compression::Uncompressed)
}

/// Writes a float32 H x W x 3 TIFF like [`write_xyz_tiff`], Deflate-compressed
/// (lossless, TIFF compression 8, no predictor). About 29 % smaller for a
/// 1280x1024 frame of scene points (15.7 MB to 11.2 MB). The floating-point
/// predictor would halve it again, but the `tiff` crate cannot write it and
/// tifffile (so imageio) cannot read it without the optional `imagecodecs`.
/// libtiff (OpenCV), tifffile and imageio read plain Deflate out of the box.
pub fn write_xyz_tiff_deflate(path: &Path, img: &XyzImage) -> Result<(), FormatError> {
    // Level "fast": within 0.3 % of level 6 on scene points, at 2/3 the time.
    write_xyz_tiff_with(path, img, Compression::Deflate(DeflateLevel::Fast))
}

fn write_xyz_tiff_with(
    path: &Path,
    img: &XyzImage,
    compression: Compression,
) -> Result<(), FormatError> {
    let flat: Vec<f32> = img.data.iter().flatten().copied().collect();
    write_atomically(path, |w| {
        let mut enc = TiffEncoder::new(w)
            .map_err(|e| tiff_error(path, e))?
            .with_compression(compression);
        enc.write_image::<colortype::RGB32Float>(img.width, img.height, &flat)
            .map_err(|e| tiff_error(path, e))
    })
}

/// A single-channel float32 TIFF (disparity, depth).
pub fn read_float_tiff(path: &Path) -> Result<Grid<f32>, FormatError> {
    let (w, h, s) = read_f32_tiff(path, 1)?;
    Ok(Grid::from_vec(w, h, s))
}

pub(super) fn write_float_tiff(path: &Path, img: &Grid<f32>) -> Result<(), FormatError> {
    write_atomically(path, |w| {
        let mut enc = TiffEncoder::new(w).map_err(|e| tiff_error(path, e))?;
        enc.write_image::<colortype::Gray32Float>(img.width, img.height, &img.data)
            .map_err(|e| tiff_error(path, e))
    })
}

fn exr_error(path: &Path, e: exr::error::Error) -> FormatError {
    match e {
        exr::error::Error::Io(io) => FormatError::io(path, io),
        e => FormatError::new(path, FormatErrorKind::Exr(e)),
    }
}

/// The name of the depth channel in SCARED-C's EXR files. `Y` (luminance)
/// is the one single-channel name every common reader maps to a grey image:
/// OpenCV (`cv2.imread(.., IMREAD_ANYDEPTH)`) and imageio return all zeros,
/// without an error, for a lone `Z` (the OpenEXR name for depth).
pub(super) const EXR_DEPTH_CHANNEL: &str = "Y";

/// The channel name of depth EXRs written before the switch to `Y`; still read.
pub(super) const EXR_LEGACY_DEPTH_CHANNEL: &str = "Z";

/// A depth map from the float32 channel `Y` (or, in older files, `Z`) of the
/// first layer of an EXR.
pub fn read_depth_exr(path: &Path) -> Result<DepthMap, FormatError> {
    check_exr_size(path)?;
    let image = exrs::read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| exr_error(path, e))?;
    let layer = &image.layer_data;
    let (w, h) = (layer.size.width(), layer.size.height());
    let channels = &layer.channel_data.list;
    let named = |name: &str| channels.iter().find(|c| c.name.to_string() == name);
    let channel = named(EXR_DEPTH_CHANNEL)
        .or_else(|| named(EXR_LEGACY_DEPTH_CHANNEL))
        .ok_or_else(|| {
            let names: Vec<String> = channels.iter().map(|c| c.name.to_string()).collect();
            FormatError::new(
                path,
                FormatErrorKind::MissingKey(format!(
                    "channel {EXR_DEPTH_CHANNEL} or {EXR_LEGACY_DEPTH_CHANNEL} (found {names:?})"
                )),
            )
        })?;
    let data = match &channel.sample_data {
        exrs::FlatSamples::F32(v) => v.clone(),
        exrs::FlatSamples::F16(_) => return Err(wrong_exr_type(path, "float16")),
        exrs::FlatSamples::U32(_) => return Err(wrong_exr_type(path, "uint32")),
    };
    Ok(Grid::from_vec(w as u32, h as u32, data))
}

/// How many times its size a file may decode to (EXR, TIFF): deflate's
/// (ZIP) limit is about 1032, and SCARED-C's depth EXRs are ZIP. A header claiming more is
/// refused before the decoder allocates what it claims.
const MAX_EXPANSION: u64 = 2048;
/// Small files may always decode to this much (a constant image compresses
/// beyond any ratio).
const DECODE_FLOOR: u64 = 64 << 20;

/// Refuses an EXR whose header claims more pixel bytes than the file could
/// hold (the `exr` crate allocates what the header says: a mutated
/// 2 KB file asked for 9 GB, found by the fuzz run, `tests/it/fuzz.rs`).
fn check_exr_size(path: &Path) -> Result<(), FormatError> {
    let len = std::fs::metadata(path)
        .map_err(|e| FormatError::io(path, e))?
        .len();
    let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|e| exr_error(path, e))?;
    for h in &meta.headers {
        let bytes_per_pixel: u64 = (h.channels.list.iter())
            .map(|c| c.sample_type.bytes_per_sample() as u64)
            .sum();
        let claimed = (h.layer_size.0 as u64)
            .checked_mul(h.layer_size.1 as u64)
            .and_then(|a| a.checked_mul(bytes_per_pixel));
        if claimed.is_none_or(|c| c > DECODE_FLOOR.max(len.saturating_mul(MAX_EXPANSION))) {
            return Err(FormatError::new(
                path,
                FormatErrorKind::WrongShape {
                    expected: format!(
                        "at most {MAX_EXPANSION} times the file's {len} bytes of pixels"
                    ),
                    found: format!(
                        "a {}x{} layer of {bytes_per_pixel} bytes a pixel",
                        h.layer_size.0, h.layer_size.1
                    ),
                },
            ));
        }
    }
    Ok(())
}

fn wrong_exr_type(path: &Path, found: &str) -> FormatError {
    FormatError::new(
        path,
        FormatErrorKind::WrongSampleType {
            expected: format!("float32 channel {EXR_DEPTH_CHANNEL}"),
            found: found.to_string(),
        },
    )
}

/// Writes a single-channel float32 EXR with channel `Y`, ZIP-compressed
/// (lossless).
pub fn write_depth_exr(path: &Path, d: &DepthMap) -> Result<(), FormatError> {
    let channel = exrs::AnyChannel::new(EXR_DEPTH_CHANNEL, exrs::FlatSamples::F32(d.data.clone()));
    let layer = exrs::Layer::new(
        (d.width as usize, d.height as usize),
        exrs::LayerAttributes::default(),
        exrs::Encoding::SMALL_LOSSLESS,
        exrs::AnyChannels::sort(exrs::SmallVec::from_vec(vec![channel])),
    );
    let image = exrs::Image::from_layer(layer);
    write_atomically(path, |w| {
        // exr needs `Seek`; write to memory, then to the temp file.
        let mut buf = std::io::Cursor::new(Vec::new());
        image
            .write()
            .to_buffered(&mut buf)
            .map_err(|e| exr_error(path, e))?;
        w.write_all(buf.get_ref())
            .map_err(|e| FormatError::io(path, e))
    })
}

fn png_error(path: &Path, e: image::ImageError) -> FormatError {
    match e {
        image::ImageError::IoError(io) => FormatError::io(path, io),
        e => FormatError::new(path, FormatErrorKind::Png(e)),
    }
}

/// Deflate's largest expansion (a 258-byte match coded in about 2 bits): a
/// PNG's pixels cannot take more than this many times the file's size.
const DEFLATE_MAX_RATIO: u64 = 1032;

/// A PNG decoded by the `image` crate, which allocates the whole image as
/// its header states before it reads a pixel: a header whose size the file
/// cannot hold (deflate expands at most [`DEFLATE_MAX_RATIO`] times) is
/// refused first.
pub fn decode_png(path: &Path) -> Result<image::DynamicImage, FormatError> {
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let len = file.metadata().map_err(|e| FormatError::io(path, e))?.len();
    let reader = image::ImageReader::new(BufReader::new(file))
        .with_guessed_format()
        .map_err(|e| FormatError::io(path, e))?;
    let decoder = reader.into_decoder().map_err(|e| png_error(path, e))?;
    let claimed = image::ImageDecoder::total_bytes(&decoder);
    if claimed > DEFLATE_MAX_RATIO.saturating_mul(len) {
        let (w, h) = image::ImageDecoder::dimensions(&decoder);
        return Err(FormatError::new(
            path,
            FormatErrorKind::Truncated(format!(
                "the header says {w}x{h} pixels ({claimed} bytes), more than a {len}-byte \
                 file can hold"
            )),
        ));
    }
    image::Limits::default()
        .reserve(claimed)
        .map_err(|e| png_error(path, e))?;
    image::DynamicImage::from_decoder(decoder).map_err(|e| png_error(path, e))
}

/// An 8-bit PNG as RGB: RGB as is, RGBA without its alpha (SCARED's keyframe
/// images are RGBA with alpha 255), grey (with or without alpha) replicated.
pub fn read_rgb_png(path: &Path) -> Result<RgbImage, FormatError> {
    let img = decode_png(path)?;
    let (w, h) = (img.width(), img.height());
    let data: Vec<[u8; 3]> = match img {
        image::DynamicImage::ImageRgb8(b) => b.pixels().map(|p| p.0).collect(),
        image::DynamicImage::ImageRgba8(b) => {
            b.pixels().map(|p| [p.0[0], p.0[1], p.0[2]]).collect()
        }
        image::DynamicImage::ImageLuma8(b) => b.pixels().map(|p| [p.0[0]; 3]).collect(),
        image::DynamicImage::ImageLumaA8(b) => b.pixels().map(|p| [p.0[0]; 3]).collect(),
        other => {
            return Err(FormatError::new(
                path,
                FormatErrorKind::WrongSampleType {
                    expected: "8-bit rgb, rgba or grey".to_string(),
                    found: format!("{:?}", other.color()),
                },
            ));
        }
    };
    Ok(Grid::from_vec(w, h, data))
}

/// Writes an 8-bit RGB PNG (fast deflate: frames are written by the thousand).
pub fn write_rgb_png(path: &Path, img: &RgbImage) -> Result<(), FormatError> {
    use image::ImageEncoder;
    let flat: Vec<u8> = img.data.iter().flatten().copied().collect();
    write_atomically(path, |w| {
        let enc = image::codecs::png::PngEncoder::new_with_quality(
            w,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Adaptive,
        );
        enc.write_image(&flat, img.width, img.height, image::ExtendedColorType::Rgb8)
            .map_err(|e| png_error(path, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression (found by the fuzz run): a tag claiming more values than
    /// the file holds made the `tiff` crate reserve up to 256 MB.
    #[test]
    fn a_tiff_tag_claiming_more_values_than_the_file_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.tiff");
        write_float_tiff(&p, &Grid::from_vec(4, 3, vec![1.0; 12])).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
        // The first entry's count set to 40 million.
        bytes[ifd + 2 + 4..ifd + 2 + 8].copy_from_slice(&40_000_000u32.to_le_bytes());
        std::fs::write(&p, &bytes).unwrap();
        let e = read_float_tiff(&p).unwrap_err().to_string();
        assert!(
            e.contains("d.tiff") && e.contains("claims 40000000 values"),
            "{e}"
        );
    }

    /// Regression (found by the fuzz run): a float TIFF whose header claims
    /// a huge image made the decoder allocate up to its own 256 MB limit.
    #[test]
    fn a_tiff_claiming_a_huge_image_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.tiff");
        write_float_tiff(&p, &Grid::from_vec(4, 3, vec![1.0; 12])).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        // The IFD's ImageWidth (256) and ImageLength (257) entries set huge.
        let ifd = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
        let n = u16::from_le_bytes(bytes[ifd..ifd + 2].try_into().unwrap()) as usize;
        for e in (0..n).map(|k| ifd + 2 + 12 * k) {
            let tag = u16::from_le_bytes(bytes[e..e + 2].try_into().unwrap());
            if tag == 256 || tag == 257 {
                bytes[e + 2..e + 4].copy_from_slice(&4u16.to_le_bytes()); // LONG
                bytes[e + 8..e + 12].copy_from_slice(&5000u32.to_le_bytes());
            }
        }
        std::fs::write(&p, &bytes).unwrap();
        let e = read_float_tiff(&p).unwrap_err().to_string();
        assert!(e.contains("d.tiff") && e.contains("5000x5000"), "{e}");
    }

    /// Regression (found by the fuzz run): a depth EXR whose header claims a
    /// huge layer made the decoder allocate 9 GB before reading a pixel.
    #[test]
    fn an_exr_claiming_a_huge_layer_is_refused_before_allocating() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("depth.exr");
        write_depth_exr(&p, &Grid::from_vec(4, 3, vec![1.0; 12])).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        // dataWindow (box2i: xMin yMin xMax yMax) set to 0..=99999 square.
        let at = bytes.windows(10).position(|w| w == b"dataWindow").unwrap();
        let value = at + b"dataWindow\0box2i\0".len() + 4;
        bytes[value + 8..value + 12].copy_from_slice(&99_999i32.to_le_bytes());
        bytes[value + 12..value + 16].copy_from_slice(&99_999i32.to_le_bytes());
        std::fs::write(&p, &bytes).unwrap();
        let e = read_depth_exr(&p).unwrap_err().to_string();
        assert!(
            e.contains("depth.exr") && e.contains("100000x100000"),
            "{e}"
        );
    }

    fn fixture(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/scared")
            .join(name)
    }

    fn xyz(w: u32, h: u32) -> XyzImage {
        let data = (0..w * h)
            .map(|i| [i as f32 * 0.5 - 3.0, -(i as f32) * 0.25, 40.0 + i as f32])
            .collect();
        let mut g = Grid::from_vec(w, h, data);
        g.data[1] = [f32::NAN; 3];
        g.data[2] = [0.0; 3];
        g
    }

    fn same_bits(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    #[test]
    fn xyz_tiff_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("left_depth_map.tiff");
        let img = xyz(7, 5);
        write_xyz_tiff(&p, &img).unwrap();
        let back = read_xyz_tiff(&p).unwrap();
        assert_eq!((back.width, back.height), (7, 5));
        let flat = |g: &XyzImage| g.data.iter().flatten().copied().collect::<Vec<f32>>();
        assert!(same_bits(&flat(&back), &flat(&img)));
    }

    #[test]
    fn deflate_xyz_tiff_round_trips_exactly_and_is_smaller() {
        let dir = tempfile::tempdir().unwrap();
        let (plain, packed) = (
            dir.path().join("plain.tiff"),
            dir.path().join("packed.tiff"),
        );
        // A smooth surface with an invalid (zero) border, as scene points are.
        let mut img = xyz(64, 48);
        for (i, p) in img.data.iter_mut().enumerate() {
            if i % 64 < 8 {
                *p = [0.0; 3];
            }
        }
        write_xyz_tiff(&plain, &img).unwrap();
        write_xyz_tiff_deflate(&packed, &img).unwrap();
        let back = read_xyz_tiff(&packed).unwrap();
        let flat = |g: &XyzImage| g.data.iter().flatten().copied().collect::<Vec<f32>>();
        assert!(same_bits(&flat(&back), &flat(&img)));
        let size = |p: &Path| std::fs::metadata(p).unwrap().len();
        assert!(
            size(&packed) < size(&plain),
            "{} vs {}",
            size(&packed),
            size(&plain)
        );
        let mut dec = Decoder::new(std::fs::File::open(&packed).unwrap()).unwrap();
        assert_eq!(
            dec.find_tag_unsigned::<u16>(tiff::tags::Tag::Compression)
                .unwrap(),
            Some(8),
            "adobe deflate"
        );
    }

    #[test]
    fn float_tiff_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("disp.tiff");
        let img = Grid::from_vec(
            3,
            2,
            vec![0.0, -1.5, f32::NAN, 1e-30, 250.25, f32::INFINITY],
        );
        write_float_tiff(&p, &img).unwrap();
        let back = read_float_tiff(&p).unwrap();
        assert_eq!((back.width, back.height), (3, 2));
        assert!(same_bits(&back.data, &img.data));
    }

    #[test]
    fn wrong_channel_count_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("grey.tiff");
        write_float_tiff(&p, &Grid::filled(4, 4, 1.0)).unwrap();
        let e = read_xyz_tiff(&p).unwrap_err();
        assert!(
            matches!(e.kind, FormatErrorKind::WrongChannels { found: 1, .. }),
            "{e}"
        );
        assert!(
            e.to_string().contains("grey.tiff") && e.to_string().contains("expected 3"),
            "{e}"
        );
        let p3 = dir.path().join("xyz.tiff");
        write_xyz_tiff(&p3, &xyz(4, 4)).unwrap();
        assert!(matches!(
            read_float_tiff(&p3).unwrap_err().kind,
            FormatErrorKind::WrongChannels { found: 3, .. }
        ));
    }

    #[test]
    fn wrong_sample_type_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("u16.tiff");
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = TiffEncoder::new(f).unwrap();
        enc.write_image::<colortype::RGB16>(2, 2, &[1u16; 12])
            .unwrap();
        let e = read_xyz_tiff(&p).unwrap_err();
        assert!(
            matches!(e.kind, FormatErrorKind::WrongSampleType { .. }),
            "{e}"
        );
        assert!(e.to_string().contains("uint16"), "{e}");
    }

    #[test]
    fn truncated_tiff_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scene_points000003.tiff");
        write_xyz_tiff(&p, &xyz(64, 32)).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        // Pixel data first, directory last: cut in the middle of the data,
        // then cut the header.
        for keep in [bytes.len() / 2, 5] {
            std::fs::write(&p, &bytes[..keep]).unwrap();
            let e = read_xyz_tiff(&p).unwrap_err();
            assert!(e.to_string().starts_with(&p.display().to_string()), "{e}");
            assert!(
                matches!(
                    e.kind,
                    FormatErrorKind::Truncated(_) | FormatErrorKind::Tiff(_)
                ),
                "keep {keep}: {e}"
            );
        }
        std::fs::write(&p, &bytes[..bytes.len() - 40]).unwrap();
        assert!(read_xyz_tiff(&p).is_err(), "cut directory must not decode");
    }

    #[test]
    fn depth_exr_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("depth000000.exr");
        let d = Grid::from_vec(
            5,
            3,
            (0..15)
                .map(|i| {
                    if i % 4 == 0 {
                        0.0
                    } else {
                        30.0 + i as f32 / 7.0
                    }
                })
                .collect(),
        );
        write_depth_exr(&p, &d).unwrap();
        let back = read_depth_exr(&p).unwrap();
        assert_eq!((back.width, back.height), (5, 3));
        assert!(same_bits(&back.data, &d.data));
    }

    fn single_channel_names(p: &Path) -> Vec<String> {
        let meta = exr::meta::MetaData::read_from_file(p, false).unwrap();
        meta.headers[0]
            .channels
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect()
    }

    #[test]
    fn depth_exr_is_written_as_one_zip_compressed_y_channel() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("depth000001.exr");
        write_depth_exr(&p, &Grid::filled(4, 3, 12.5)).unwrap();
        assert_eq!(single_channel_names(&p), vec!["Y".to_string()]);
        let meta = exr::meta::MetaData::read_from_file(&p, false).unwrap();
        assert_eq!(
            meta.headers[0].compression,
            exr::compression::Compression::ZIP16
        );
    }

    #[test]
    fn legacy_z_channel_depth_exr_is_still_read() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("old.exr");
        let values = vec![0.0f32, 31.25, 0.0, 40.5];
        let ch = exrs::AnyChannel::new("Z", exrs::FlatSamples::F32(values.clone()));
        let layer = exrs::Layer::new(
            (2, 2),
            exrs::LayerAttributes::default(),
            exrs::Encoding::SMALL_LOSSLESS,
            exrs::AnyChannels::sort(exrs::SmallVec::from_vec(vec![ch])),
        );
        exrs::Image::from_layer(layer).write().to_file(&p).unwrap();
        assert_eq!(single_channel_names(&p), vec!["Z".to_string()]);
        let back = read_depth_exr(&p).unwrap();
        assert!(same_bits(&back.data, &values));
    }

    #[test]
    fn exr_without_y_or_z_or_with_half_floats_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.exr");
        exrs::write_rgb_file(&p, 2, 2, |_, _| (0.5f32, 0.5f32, 0.5f32)).unwrap();
        let e = read_depth_exr(&p).unwrap_err();
        assert!(
            e.to_string().contains("channel Y or Z") && e.to_string().contains("rgb.exr"),
            "{e}"
        );
        let p = dir.path().join("half.exr");
        let ch = exrs::AnyChannel::new(
            "Y",
            exrs::FlatSamples::F16(vec![exrs::f16::from_f32(1.0); 4]),
        );
        let layer = exrs::Layer::new(
            (2, 2),
            exrs::LayerAttributes::default(),
            exrs::Encoding::UNCOMPRESSED,
            exrs::AnyChannels::sort(exrs::SmallVec::from_vec(vec![ch])),
        );
        exrs::Image::from_layer(layer).write().to_file(&p).unwrap();
        assert!(matches!(
            read_depth_exr(&p).unwrap_err().kind,
            FormatErrorKind::WrongSampleType { .. }
        ));
    }

    #[test]
    fn reads_real_rgba_keyframe_png_dropping_alpha() {
        let img = read_rgb_png(&fixture("Left_Image.png")).unwrap();
        assert_eq!((img.width, img.height), (1280, 1024));
        // Against the image crate's own RGBA decode: the colour is unchanged.
        let rgba = image::open(fixture("Left_Image.png")).unwrap().into_rgba8();
        let p = rgba.get_pixel(640, 512).0;
        assert_eq!(*img.get(640, 512), [p[0], p[1], p[2]]);
        assert!(
            img.data.iter().any(|p| p[0] != p[1]),
            "colour image read as grey"
        );
    }

    #[test]
    fn real_rgb_frame_png_round_trips_exactly() {
        let img = read_rgb_png(&fixture("frame_data000000_left.png")).unwrap();
        assert_eq!((img.width, img.height), (1280, 1024));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frame000000.png");
        write_rgb_png(&p, &img).unwrap();
        assert_eq!(read_rgb_png(&p).unwrap(), img);
    }

    #[test]
    fn grey_png_is_replicated_and_16_bit_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g.png");
        image::GrayImage::from_raw(2, 1, vec![7, 200])
            .unwrap()
            .save(&p)
            .unwrap();
        assert_eq!(read_rgb_png(&p).unwrap().data, vec![[7; 3], [200; 3]]);
        let p = dir.path().join("g16.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(1, 1, vec![1000u16])
            .unwrap()
            .save(&p)
            .unwrap();
        let e = read_rgb_png(&p).unwrap_err();
        assert!(
            matches!(e.kind, FormatErrorKind::WrongSampleType { .. }),
            "{e}"
        );
        let p = dir.path().join("missing.png");
        assert!(matches!(
            read_rgb_png(&p).unwrap_err().kind,
            FormatErrorKind::Missing
        ));
    }

    /// Found by review of the PNG fuzz target: a 72-byte PNG whose header
    /// (with a valid CRC) says 11000x11000 RGB made the decoder allocate 363 MB
    /// before it found the pixels missing.
    #[test]
    fn png_whose_header_claims_more_pixels_than_the_file_can_hold_is_refused_before_decoding() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("Left_Image.png");
        write_rgb_png(&p, &Grid::from_vec(1, 1, vec![[1, 2, 3]])).unwrap();
        let mut png = std::fs::read(&p).unwrap();
        // IHDR: width and height at 16..24, its CRC (of type and data) at 29..33.
        png[16..20].copy_from_slice(&11000u32.to_be_bytes());
        png[20..24].copy_from_slice(&11000u32.to_be_bytes());
        let mut crc = flate2::Crc::new();
        crc.update(&png[12..29]);
        png[29..33].copy_from_slice(&crc.sum().to_be_bytes());
        std::fs::write(&p, &png).unwrap();
        let e = read_rgb_png(&p).unwrap_err();
        let msg = e.to_string();
        assert!(
            matches!(e.kind, FormatErrorKind::Truncated(_))
                && msg.contains("Left_Image.png")
                && msg.contains("11000x11000 pixels (363000000 bytes)"),
            "{msg}"
        );
        // A real, well-compressed image is well within the bound.
        let flat = Grid::from_vec(640, 512, vec![[9u8; 3]; 640 * 512]);
        write_rgb_png(&p, &flat).unwrap();
        assert_eq!(read_rgb_png(&p).unwrap(), flat);
    }
}
