//! Disparity in rectified stereo: ground truth from 3-D points, depth from a
//! predicted disparity, and float disparity files (PFM, float TIFF, EXR).
//!
//! Ground truth: points in the *unrectified* left camera (SCARED's keyframe
//! structured-light XYZ, depth reprojected into a frame, synthetic truth) are
//! rotated into the rectified left frame by R1 and projected by P1 and P2;
//! the nearest surface wins per rectified pixel (z-buffer; a point belongs to
//! the pixel whose centre is nearest, OpenCV convention); the disparity is
//! `x_left - x_right` of that point, in rectified pixels. Points that do not
//! project inside both rectified images are dropped (no matcher can find
//! them).
//!
//! Depth from disparity uses the *rectified* focal length and baseline from
//! P2 (`f = P2[0,0]`, `B = -P2[0,3] / P2[0,0]`): `Z = f B / (d - doffs)`,
//! where `doffs = cx_left - cx_right` is 0 for CALIB_ZERO_DISPARITY
//! rectification (then `Z = f B / d`). The published SCARED-C code used the
//! unrectified fx here, which is off by the rectification zoom. Z is along
//! the rectified left optical axis, the frame the ground truth's depth is in.
//!
//! PFM ("Portable Float Map", as written by Middlebury and most stereo
//! networks): `Pf\n<w> <h>\n<scale>\n` then little-endian (scale < 0) or
//! big-endian (scale > 0) f32 rows from the *bottom* row up. Single-channel
//! float32 TIFF and EXR (channel `Y`, as scaredc's depth maps; `Z` is read too) are read and
//! written through [`crate::domain::raster_io`]; the extension decides.
//! Disparities are never stored as 8/16-bit PNG with a guessed scale.
//! Invalid = 0 in files we write; readers accept 0 or non-finite as invalid.

use crate::domain::format_error::FormatError;
use crate::domain::raster_io::{
    read_depth_exr, read_float_tiff, write_depth_exr, write_float_tiff,
};
use crate::domain::rectify::Rectification;
use crate::domain::types::{DepthMap, Grid, XyzImage, xyz_is_valid};
use nalgebra::{Vector2, Vector3, Vector4};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Ground truth on the rectified left image grid.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// `x_left - x_right` in rectified pixels; 0 where no point landed.
    pub disparity: Grid<f32>,
    /// Z in the rectified left frame (mm); 0 where no point landed.
    pub depth: DepthMap,
}

/// Ground truth from points `x_in_left` (unrectified left camera, mm).
///
/// # Panics
/// If the rectification is not horizontal (SCARED's rigs all are).
pub fn ground_truth_from_points(
    points: impl IntoIterator<Item = Vector3<f64>>,
    rect: &Rectification,
) -> GroundTruth {
    assert!(
        rect.is_horizontal(),
        "ground truth needs a horizontal stereo rig"
    );
    let (w, h) = rect.size;
    let mut depth = Grid::filled(w, h, f32::INFINITY);
    let mut disparity = Grid::filled(w, h, 0f32);
    // Both rectified images share the left one's pixel grid.
    let grid = rect.rectified_left();
    for x_in_left in points {
        let x_in_rect = rect.r1 * x_in_left;
        if x_in_rect.z.is_nan() || x_in_rect.z <= 0.0 {
            continue;
        }
        let hp = Vector4::new(x_in_rect.x, x_in_rect.y, x_in_rect.z, 1.0);
        let (pl, pr) = (rect.p1 * hp, rect.p2 * hp);
        let (ul, vl, ur) = (pl.x / pl.z, pl.y / pl.z, pr.x / pr.z);
        let (Some((px, py)), Some(_)) = (
            grid.pixel_of(&Vector2::new(ul, vl)),
            grid.pixel_of(&Vector2::new(ur, vl)),
        ) else {
            continue;
        };
        let z = x_in_rect.z as f32;
        let cell = depth.get_mut(px, py);
        if z < *cell {
            *cell = z;
            *disparity.get_mut(px, py) = (ul - ur) as f32;
        }
    }
    depth
        .data
        .iter_mut()
        .filter(|z| z.is_infinite())
        .for_each(|z| *z = 0.0);
    GroundTruth { disparity, depth }
}

/// Ground truth from a per-pixel XYZ image in the unrectified left camera
/// (invalid points, NaN or all-zero, are skipped).
pub fn ground_truth_from_xyz(xyz: &XyzImage, rect: &Rectification) -> GroundTruth {
    ground_truth_from_points(
        xyz.data
            .iter()
            .filter(|p| xyz_is_valid(p))
            .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)),
        rect,
    )
}

/// Depth (mm, rectified left frame) of a rectified-left disparity; 0 where
/// the disparity is invalid (0, negative after the offset, or non-finite).
///
/// # Panics
/// If the rectification is not horizontal.
pub fn depth_from_disparity(disparity: &Grid<f32>, rect: &Rectification) -> DepthMap {
    assert!(
        rect.is_horizontal(),
        "depth from disparity needs a horizontal stereo rig"
    );
    let fb = rect.focal_px() * rect.baseline_mm();
    let doffs = rect.disparity_offset();
    Grid::from_vec(
        disparity.width,
        disparity.height,
        disparity
            .data
            .iter()
            .map(|&d| {
                let shifted = d as f64 - doffs;
                if d.is_finite() && d > 0.0 && shifted > 0.0 {
                    (fb / shifted) as f32
                } else {
                    0.0
                }
            })
            .collect(),
    )
}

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
    let raster = &bytes[pos + 1..];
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
    use crate::domain::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
    use crate::domain::rectify::{RectifyOptions, stereo_rectify};
    use nalgebra::UnitQuaternion;

    fn rig() -> Rectification {
        let k = PinholeIntrinsics {
            width: 80,
            height: 60,
            fx: 100.0,
            fy: 100.0,
            cx: 39.5,
            cy: 29.5,
        };
        let calib = StereoCalibration {
            left: k,
            left_distortion: Distortion::default(),
            right: k,
            right_distortion: Distortion::default(),
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::identity(),
                Vector3::new(-5.0, 0.0, 0.0),
            ),
        };
        stereo_rectify(&calib, &RectifyOptions::default()).unwrap()
    }

    #[test]
    fn ground_truth_keeps_nearest_point_and_rounds_to_pixel_centres() {
        let rect = rig();
        // Both points project to (u, v) = (70.6, 30.2): pixel (71, 30) by
        // rounding (flooring would give 70); the far one at z = 20 loses.
        let near = Vector3::new(3.11, 0.07, 10.0);
        let far = Vector3::new(6.22, 0.14, 20.0);
        let gt = ground_truth_from_points([far, near], &rect);
        let (px, py) = (71, 30);
        assert!((gt.depth.get(px, py) - 10.0).abs() < 1e-6);
        // d = f B / Z = 100 * 5 / 10.
        assert!((gt.disparity.get(px, py) - 50.0).abs() < 1e-4);
        assert_eq!(gt.disparity.data.iter().filter(|&&d| d > 0.0).count(), 1);
        assert_eq!(gt.depth.data.iter().filter(|&&z| z > 0.0).count(), 1);
    }

    #[test]
    fn ground_truth_drops_points_outside_the_right_image_or_behind() {
        let rect = rig();
        // Near the left border at disparity 50: x_right = u - 50 < -0.5.
        let x = (2.0 - 39.5) / 100.0 * 10.0;
        let gt = ground_truth_from_points(
            [Vector3::new(x, 0.0, 10.0), Vector3::new(0.0, 0.0, -5.0)],
            &rect,
        );
        assert!(gt.disparity.data.iter().all(|&d| d == 0.0));
    }

    #[test]
    fn xyz_ground_truth_skips_invalid_points() {
        let rect = rig();
        let xyz = Grid::from_vec(
            3,
            1,
            vec![[0.0, 0.0, 50.0], [f32::NAN, 0.0, 50.0], [0.0, 0.0, 0.0]],
        );
        let gt = ground_truth_from_xyz(&xyz, &rect);
        assert_eq!(gt.depth.data.iter().filter(|&&z| z > 0.0).count(), 1);
    }

    #[test]
    fn depth_round_trips_through_disparity() {
        let rect = rig();
        let gt = ground_truth_from_points([Vector3::new(0.3, -0.2, 42.0)], &rect);
        let z = depth_from_disparity(&gt.disparity, &rect);
        let i = gt.depth.data.iter().position(|&v| v > 0.0).unwrap();
        assert!((z.data[i] - 42.0).abs() < 1e-3, "{}", z.data[i]);
        assert_eq!(z.data.iter().filter(|&&v| v > 0.0).count(), 1);
        let special = Grid::from_vec(3, 1, vec![0.0, f32::NAN, -1.0]);
        assert_eq!(depth_from_disparity(&special, &rect).data, vec![0.0; 3]);
    }

    /// The rectified focal length differs from the unrectified fx when
    /// rectification zooms; depth must use the rectified one.
    #[test]
    fn depth_uses_rectified_focal_and_offset() {
        let mut rect = rig();
        rect.p1[(0, 0)] = 80.0;
        rect.p2[(0, 0)] = 80.0;
        rect.p2[(0, 3)] = -80.0 * 5.0;
        rect.p2[(0, 2)] = rect.p1[(0, 2)] - 3.0;
        // d = f B / Z + doffs = 80 * 5 / 20 + 3 = 23.
        let z = depth_from_disparity(&Grid::from_vec(1, 1, vec![23.0]), &rect);
        assert!((z.data[0] - 20.0).abs() < 1e-5, "{}", z.data[0]);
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
        crate::domain::raster_io::write_xyz_tiff(&xyz, &Grid::filled(2, 2, [1.0f32; 3])).unwrap();
        let e = read_disparity(&xyz).unwrap_err().to_string();
        assert!(e.contains("xyz.tiff") && e.contains("channel"), "{e}");
    }
}
