//! Float disparity files: PFM, single-channel float32 TIFF and EXR, chosen
//! by extension, each written atomically (temp file renamed into place).
//!
//! PFM ("Portable Float Map", as written by Middlebury and most stereo
//! networks): `Pf\n<w> <h>\n<scale>\n` then little-endian (scale < 0) or
//! big-endian (scale > 0) f32 rows from the *bottom* row up. Single-channel
//! float32 TIFF and EXR (channel `Y`, as scaredc's depth maps; `Z` is read too) are read and
//! written through [`crate::domain::formats::rasters`]; the extension decides.
//! Disparities are never stored as 8/16-bit PNG with a guessed scale.
//! Invalid = 0 in files we write; readers accept 0 or non-finite as invalid.
//!
//! Its own module (not `domain::stereo::disparity`'s) because the stereo models
//! write and read these files without needing rectification.

use crate::domain::core::types::Grid;
use crate::domain::formats::error::FormatError;
use crate::domain::formats::rasters::{
    read_depth_exr, read_float_tiff, write_depth_exr, write_float_tiff,
};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Errors reading or writing disparity files; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum DisparityIoError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a greyscale PFM ({reason})")]
    BadPfm { path: PathBuf, reason: String },
    #[error("{path}: unsupported disparity format (expected .pfm, .tif, .tiff or .exr)")]
    UnsupportedFormat { path: PathBuf },
    #[error(transparent)]
    Raster(#[from] FormatError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DisparityIoError + '_ {
    move |source| DisparityIoError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes a greyscale little-endian PFM via a temporary file renamed into
/// place, so a half-written file never has the final name.
pub fn write_pfm(path: &Path, img: &Grid<f32>) -> Result<(), DisparityIoError> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let mut tmp = tempfile::NamedTempFile::new_in(dir).map_err(io_err(path))?;
    let mut bytes = format!("Pf\n{} {}\n-1.0\n", img.width, img.height).into_bytes();
    bytes.reserve(img.data.len() * 4);
    for y in (0..img.height).rev() {
        for v in img.row(y) {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    tmp.write_all(&bytes).map_err(io_err(path))?;
    tmp.persist(path).map_err(|e| DisparityIoError::Io {
        path: path.to_path_buf(),
        source: e.error,
    })?;
    Ok(())
}

/// Reads a greyscale PFM (either byte order).
pub fn read_pfm(path: &Path) -> Result<Grid<f32>, DisparityIoError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let bad = |reason: &str| DisparityIoError::BadPfm {
        path: path.to_path_buf(),
        reason: reason.to_string(),
    };
    // Header: three whitespace-separated tokens after the magic, then exactly
    // one whitespace byte before the raster.
    let mut pos = 0;
    let mut token = || -> Option<&[u8]> {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        (pos > start).then(|| &bytes[start..pos])
    };
    match token() {
        Some(b"Pf") => {}
        Some(b"PF") => return Err(bad("3-channel PF, expected 1-channel Pf")),
        _ => return Err(bad("missing Pf magic")),
    }
    let mut number = |what: &str| -> Result<f64, DisparityIoError> {
        let t = token().ok_or_else(|| bad(&format!("missing {what}")))?;
        std::str::from_utf8(t)
            .ok()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad(&format!("bad {what}")))
    };
    let (w, h, scale) = (number("width")?, number("height")?, number("scale")?);
    if !(w >= 1.0 && h >= 1.0 && w.fract() == 0.0 && h.fract() == 0.0 && w * h < 1e10) {
        return Err(bad("bad size"));
    }
    if scale == 0.0 || !scale.is_finite() {
        return Err(bad("scale must be non-zero"));
    }
    let (w, h) = (w as usize, h as usize);
    // A file ending right after the scale has no separator byte at all.
    let raster = bytes
        .get(pos + 1..)
        .ok_or_else(|| bad("truncated: the header ends the file"))?;
    if raster.len() != w * h * 4 {
        return Err(bad(&format!(
            "expected {} raster bytes, found {}",
            w * h * 4,
            raster.len()
        )));
    }
    let mut data = vec![0f32; w * h];
    for (i, c) in raster.chunks_exact(4).enumerate() {
        let b: [u8; 4] = c.try_into().expect("chunks of 4");
        let v = if scale < 0.0 {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        };
        let (row, col) = (i / w, i % w);
        data[(h - 1 - row) * w + col] = v;
    }
    Ok(Grid::from_vec(w as u32, h as u32, data))
}

/// A float disparity file format, chosen by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisparityFormat {
    Pfm,
    /// Single-channel float32 TIFF (`.tif`, `.tiff`).
    Tiff,
    /// Single-channel float32 OpenEXR, channel `Y` (read: `Y` or `Z`).
    Exr,
}

impl DisparityFormat {
    /// The format of `path` by its extension (case-insensitive).
    pub fn of(path: &Path) -> Result<DisparityFormat, DisparityIoError> {
        match path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase)
            .as_deref()
        {
            Some("pfm") => Ok(DisparityFormat::Pfm),
            Some("tif" | "tiff") => Ok(DisparityFormat::Tiff),
            Some("exr") => Ok(DisparityFormat::Exr),
            _ => Err(DisparityIoError::UnsupportedFormat {
                path: path.to_path_buf(),
            }),
        }
    }
}

/// Reads a float disparity file (PFM, float TIFF or EXR) by extension.
pub fn read_disparity(path: &Path) -> Result<Grid<f32>, DisparityIoError> {
    Ok(match DisparityFormat::of(path)? {
        DisparityFormat::Pfm => read_pfm(path)?,
        DisparityFormat::Tiff => read_float_tiff(path)?,
        DisparityFormat::Exr => read_depth_exr(path)?,
    })
}

/// Writes a float disparity file (PFM, float TIFF or EXR) by extension,
/// atomically (temp file renamed into place).
pub fn write_disparity(path: &Path, img: &Grid<f32>) -> Result<(), DisparityIoError> {
    match DisparityFormat::of(path)? {
        DisparityFormat::Pfm => write_pfm(path, img),
        DisparityFormat::Tiff => Ok(write_float_tiff(path, img)?),
        DisparityFormat::Exr => Ok(write_depth_exr(path, img)?),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression (found by the fuzz run, `tests/it/fuzz.rs`): a PFM cut
    /// right after its scale token indexed past the end of the file.
    #[test]
    fn a_pfm_ending_right_after_its_scale_is_an_error_not_a_panic() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.pfm");
        std::fs::write(&p, b"Pf\n3 2\n-1.0").unwrap();
        let e = read_pfm(&p).unwrap_err().to_string();
        assert!(e.contains("d.pfm") && e.contains("truncated"), "{e}");
    }

    #[test]
    fn pfm_round_trips_bottom_up_little_endian() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.pfm");
        let img = Grid::from_vec(3, 2, vec![1.0, 2.0, 3.0, 4.5, f32::NAN, 0.0]);
        write_pfm(&p, &img).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert!(bytes.starts_with(b"Pf\n3 2\n-1.0\n"));
        // First stored row is the bottom image row.
        assert_eq!(&bytes[12..16], &4.5f32.to_le_bytes());
        let back = read_disparity(&p).unwrap();
        assert_eq!((back.width, back.height), (3, 2));
        assert_eq!(&back.data[..4], &img.data[..4]);
        assert!(back.data[4].is_nan() && back.data[5] == 0.0);
        // Only the final file exists: no temp leftovers.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn pfm_reads_big_endian_and_rejects_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("be.pfm");
        let mut bytes = b"Pf\n1 2\n1.0\n".to_vec();
        bytes.extend_from_slice(&7f32.to_be_bytes()); // bottom row
        bytes.extend_from_slice(&9f32.to_be_bytes()); // top row
        std::fs::write(&p, &bytes).unwrap();
        assert_eq!(read_pfm(&p).unwrap().data, vec![9.0, 7.0]);

        std::fs::write(&p, b"PF\n1 1\n-1.0\n000000000000").unwrap();
        let e = read_pfm(&p).unwrap_err().to_string();
        assert!(e.contains("be.pfm") && e.contains("3-channel"), "{e}");
        std::fs::write(&p, b"Pf\n2 2\n-1.0\n0000").unwrap();
        assert!(
            read_pfm(&p)
                .unwrap_err()
                .to_string()
                .contains("raster bytes")
        );
        let png = dir.path().join("d.png");
        assert!(matches!(
            read_disparity(&png),
            Err(DisparityIoError::UnsupportedFormat { .. })
        ));
    }

    #[test]
    fn disparity_files_round_trip_in_every_format() {
        let dir = tempfile::tempdir().unwrap();
        let img = Grid::from_vec(3, 2, vec![1.5, 0.0, 3.25, 40.0, 7.0, 0.125]);
        for name in ["d.pfm", "d.tiff", "d.TIF", "d.exr"] {
            let p = dir.path().join(name);
            write_disparity(&p, &img).unwrap();
            assert_eq!(read_disparity(&p).unwrap(), img, "{name}");
        }
        let e = write_disparity(&dir.path().join("d.png"), &img).unwrap_err();
        assert!(
            e.to_string().contains("d.png") && e.to_string().contains(".exr"),
            "{e}"
        );
        // A 3-channel TIFF is not a disparity; the error names the file.
        let xyz = dir.path().join("xyz.tiff");
        crate::domain::formats::rasters::write_xyz_tiff(&xyz, &Grid::filled(2, 2, [1.0f32; 3]))
            .unwrap();
        let e = read_disparity(&xyz).unwrap_err().to_string();
        assert!(e.contains("xyz.tiff") && e.contains("channel"), "{e}");
    }
}
