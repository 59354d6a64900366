//! The stereo release: per frame the rectified left and right images, the
//! rectified ground-truth disparity and depth as float32 TIFF, a validity
//! mask, and per sequence the rectification (R1 R2 P1 P2 Q, image size) as
//! OpenCV FileStorage YAML.
//!
//! A compact release ([`ReleaseProfile::Compact`], the default) publishes
//! the disparity, the mask and the rectification only. The depth is
//! `f_rect·B/d` of the disparity (0 where it is 0), and the rectified pair is
//! `cv2.initUndistortRectifyMap` + `cv2.remap` of the frames stage's video
//! frames with `rectification.yaml`'s R1/P1 and R2/P2 and the calibration
//! (`python/scaredc_data` does both).
//!
//! Rectification is Bouguet's, as OpenCV's `stereoRectify` with its default
//! call (`CALIB_ZERO_DISPARITY`, `alpha = -1`; `domain::stereo::rectify`), from the
//! sequence's `endoscope_calibration.yaml`: the images are remapped through
//! the calibration's distortion, as `initUndistortRectifyMap` + `remap` do.
//!
//! The labels come from the release's scene points (the corrected depth as
//! XYZ in the unrectified left camera), which were projected with the
//! pinhole of `intrinsics.yaml` and *no distortion*. For each rectified
//! pixel centre (u, v) the ray `R1^T K_rect^-1 (u, v, 1)` is followed to
//! where it meets that pinhole's grid (an undistort-rectify map with zero
//! distortion), the scene points are interpolated bilinearly there, and the
//! point is rotated into the rectified left frame: its Z is the depth and
//! `d = f_rect B / Z` (+ `cx_left - cx_right`, 0 here) the disparity, with
//! `f_rect = P1[0,0]` and `B = -P2[0,3] / P2[0,0]` (SCARED-C §3.1 converts
//! with the *unrectified* fx; that is off by the rectification's zoom). So
//! every value belongs to its pixel's centre (OpenCV convention, top-left
//! pixel centre at (0, 0)) and the pair's disparity is `x_left - x_right`
//! (positive; the right image's match of left pixel (u, v) is at (u - d, v)).
//!
//! A pixel is invalid (0 in disparity and depth, 0 in the mask; 255 valid)
//! when a neighbour the interpolation needs is invalid or out of the grid,
//! when those neighbours straddle a depth edge (their depths differ by more
//! than [`EDGE_RATIO`]), or when its match falls left of the right image.
//! The mask is not occlusion-aware: a surface point hidden from the right
//! camera keeps its disparity (as KITTI's "occ" maps).

use crate::domain::reproject::release::ReleaseProfile;
use std::path::{Path, PathBuf};

use nalgebra::{SMatrix, Vector3, Vector4};
use serde::{Deserialize, Serialize};
use tiff::encoder::{Compression, DeflateLevel, TiffEncoder, colortype};

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, StereoCalibration};
use crate::domain::core::types::{DepthMap, FrameIndex, Grid, XyzImage, xyz_is_valid};
use crate::domain::formats::error::{FormatError, FormatErrorKind, write_atomically};
use crate::domain::formats::opencv_yaml::FileStorage;
use crate::domain::stereo::rectify::{Rectification, undistort_rectify_map};

/// Neighbours whose depths differ by more than this ratio straddle an edge:
/// interpolating between them would invent a point in mid-air.
pub const EDGE_RATIO: f64 = 1.05;

/// The stereo labels of one rectified frame.
#[derive(Clone, Debug, PartialEq)]
pub struct StereoLabels {
    /// `x_left - x_right` in rectified pixels; 0 where invalid.
    pub disparity: Grid<f32>,
    /// Z in the rectified left camera (mm); 0 where invalid.
    pub depth: DepthMap,
    /// 255 where the disparity is valid, else 0.
    pub mask: Grid<u8>,
}

impl StereoLabels {
    /// The fraction of valid pixels.
    pub fn coverage(&self) -> f64 {
        let valid = self.mask.data.iter().filter(|&&m| m != 0).count();
        valid as f64 / self.mask.data.len().max(1) as f64
    }
}

/// Errors of the label computation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StereoLabelError {
    #[error(
        "scene points are {got_w}x{got_h} but the pinhole they were projected with is {want_w}x{want_h}"
    )]
    SizeMismatch {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
    #[error("the rectification is not horizontal: no disparity along x")]
    NotHorizontal,
}

/// The labels of the rectified left image from the scene points `xyz`
/// (unrectified left camera, mm, on the grid of `pinhole`, no distortion).
pub(super) fn labels_from_scene_points(
    xyz: &XyzImage,
    pinhole: &PinholeIntrinsics,
    rect: &Rectification,
) -> Result<StereoLabels, StereoLabelError> {
    labels_from_points_on_grid(xyz, pinhole, &Distortion::default(), rect)
}

/// The labels of the rectified left image from points `xyz` (unrectified
/// left camera, mm) held on the pixel grid of the camera `pinhole` with
/// `distortion`: the release's scene points have none (they were projected
/// with the pinhole alone), a keyframe's structured-light map is on the raw
/// image's pixels, so it takes the calibration's distortion, and each
/// rectified pixel samples it where the image's own remap does.
pub fn labels_from_points_on_grid(
    xyz: &XyzImage,
    pinhole: &PinholeIntrinsics,
    distortion: &Distortion,
    rect: &Rectification,
) -> Result<StereoLabels, StereoLabelError> {
    if (xyz.width, xyz.height) != (pinhole.width, pinhole.height) {
        return Err(StereoLabelError::SizeMismatch {
            got_w: xyz.width,
            got_h: xyz.height,
            want_w: pinhole.width,
            want_h: pinhole.height,
        });
    }
    if !rect.is_horizontal() {
        return Err(StereoLabelError::NotHorizontal);
    }
    let map = undistort_rectify_map(pinhole, distortion, &rect.r1, &rect.p1, rect.size);
    let fb = rect.focal_px() * rect.baseline_mm();
    let doffs = rect.disparity_offset();
    let (w, h) = rect.size;
    let mut disparity = Grid::filled(w, h, 0f32);
    let mut depth = Grid::filled(w, h, 0f32);
    let mut mask = Grid::filled(w, h, 0u8);
    for v in 0..h {
        for u in 0..w {
            let [sx, sy] = *map.get(u, v);
            let Some(x) = sample(xyz, sx as f64, sy as f64) else {
                continue;
            };
            let x_rect = rect.r1 * x;
            if x_rect.z.is_nan() || x_rect.z <= 0.0 {
                continue;
            }
            let d = fb / x_rect.z + doffs;
            // The match (u - d, v) must lie on the right image.
            if u as f64 - d < -0.5 {
                continue;
            }
            *disparity.get_mut(u, v) = d as f32;
            *depth.get_mut(u, v) = x_rect.z as f32;
            *mask.get_mut(u, v) = 255;
        }
    }
    Ok(StereoLabels {
        disparity,
        depth,
        mask,
    })
}

/// Bilinear XYZ at continuous position (x, y), OpenCV pixel convention;
/// `None` if a neighbour with non-zero weight is outside or invalid, or the
/// neighbours straddle a depth edge.
fn sample(xyz: &XyzImage, x: f64, y: f64) -> Option<Vector3<f64>> {
    if !(x.is_finite() && y.is_finite()) {
        return None;
    }
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let mut acc = Vector3::zeros();
    let (mut zmin, mut zmax) = (f64::INFINITY, 0f64);
    for (dx, dy, wgt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        if wgt == 0.0 {
            continue;
        }
        let (px, py) = (x0 + dx, y0 + dy);
        if px < 0 || py < 0 || px >= xyz.width as i64 || py >= xyz.height as i64 {
            return None;
        }
        let p = xyz.get(px as u32, py as u32);
        if !xyz_is_valid(p) || p[2] <= 0.0 {
            return None;
        }
        let p = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        zmin = zmin.min(p.z);
        zmax = zmax.max(p.z);
        acc += wgt * p;
    }
    (zmax <= EDGE_RATIO * zmin).then_some(acc)
}

/// Out-tree paths of a sequence's stereo release, below `SEQ/stereo/`.
#[derive(Clone, Debug)]
pub struct StereoPaths {
    root: PathBuf,
}

impl StereoPaths {
    /// Paths below `sequence_dir/stereo`.
    pub fn new(sequence_dir: &Path) -> Self {
        StereoPaths {
            root: sequence_dir.join("stereo"),
        }
    }

    pub fn left(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("left")
            .join(format!("frame{}.png", f.padded()))
    }

    pub fn right(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("right")
            .join(format!("frame{}.png", f.padded()))
    }

    pub fn disparity(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("disparity")
            .join(format!("disparity{}.tiff", f.padded()))
    }

    pub fn depth(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("depth")
            .join(format!("depth{}.tiff", f.padded()))
    }

    pub fn mask(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("mask")
            .join(format!("mask{}.png", f.padded()))
    }

    pub fn rectification(&self) -> PathBuf {
        self.root.join("rectification.yaml")
    }

    pub fn summary(&self) -> PathBuf {
        self.root.join("stereo.json")
    }

    /// Creates the five per-frame directories.
    pub fn create_dirs(&self, profile: ReleaseProfile) -> Result<(), FormatError> {
        let dirs: &[&str] = match profile {
            ReleaseProfile::Full => &["left", "right", "disparity", "depth", "mask"],
            ReleaseProfile::Compact => &["disparity", "mask"],
        };
        for d in dirs {
            let p = self.root.join(d);
            std::fs::create_dir_all(&p).map_err(|e| FormatError::io(&p, e))?;
        }
        Ok(())
    }
}

/// Writes a single-channel float32 TIFF, Deflate (lossless; libtiff, i.e.
/// OpenCV, tifffile and imageio read it out of the box).
pub fn write_float_tiff_deflate(path: &Path, img: &Grid<f32>) -> Result<(), FormatError> {
    write_atomically(path, |w| {
        let tiff = |e: tiff::TiffError| match e {
            tiff::TiffError::IoError(io) => FormatError::io(path, io),
            e => FormatError::new(path, FormatErrorKind::Tiff(e)),
        };
        let mut enc = TiffEncoder::new(w)
            .map_err(tiff)?
            .with_compression(Compression::Deflate(DeflateLevel::Fast));
        enc.write_image::<colortype::Gray32Float>(img.width, img.height, &img.data)
            .map_err(tiff)
    })
}

/// Writes an 8-bit greyscale PNG (the mask).
pub fn write_mask_png(path: &Path, mask: &Grid<u8>) -> Result<(), FormatError> {
    use image::ImageEncoder;
    write_atomically(path, |w| {
        let enc = image::codecs::png::PngEncoder::new_with_quality(
            w,
            image::codecs::png::CompressionType::Default,
            image::codecs::png::FilterType::Adaptive,
        );
        enc.write_image(
            &mask.data,
            mask.width,
            mask.height,
            image::ExtendedColorType::L8,
        )
        .map_err(|e| match e {
            image::ImageError::IoError(io) => FormatError::io(path, io),
            e => FormatError::new(path, FormatErrorKind::Png(e)),
        })
    })
}

/// Keys of `rectification.yaml` (`stereoRectify`'s output names).
const KEYS: [&str; 5] = ["R1", "R2", "P1", "P2", "Q"];

/// Writes `rectification.yaml`: `image_width`, `image_height`, R1 R2 (3x3),
/// P1 P2 (3x4), Q (4x4) as OpenCV's `stereoRectify` returns them, plus the
/// rectified `focal_px` and `baseline_mm`, readable with `cv2.FileStorage`.
pub fn write_rectification_yaml(
    path: &Path,
    rect: &Rectification,
    calib: &StereoCalibration,
) -> Result<(), FormatError> {
    let mut fs = FileStorage::new();
    for c in [
        "Rectification of this sequence's endoscope_calibration.yaml (Bouguet, as OpenCV's",
        "stereoRectify with CALIB_ZERO_DISPARITY, alpha -1). Pixels: OpenCV convention, the",
        "centre of the top-left pixel is (0, 0). R1/R2 rotate unrectified left/right camera",
        "points into the rectified left/right camera; P1/P2 project rectified left camera",
        "points (mm). Disparity d = x_left - x_right > 0; depth Z = focal_px * baseline_mm / d,",
        "with the rectified focal length P1[0,0] and baseline -P2[0,3] / P2[0,0] (mm).",
        "M1 D1 / M2 D2: the left / right camera and distortion at this image size (OpenCV's",
        "5 coefficients), so initUndistortRectifyMap(M1, D1, R1, P1) + remap of a video frame",
        "gives the rectified image (how a compact release's reader makes the rectified pair).",
    ] {
        fs.add_comment(c);
    }
    fs.set_int("image_width", rect.size.0.into());
    fs.set_int("image_height", rect.size.1.into());
    fs.set_matrix("R1", 3, 3, &row_major(&rect.r1));
    fs.set_matrix("R2", 3, 3, &row_major(&rect.r2));
    fs.set_matrix("P1", 3, 4, &row_major(&rect.p1));
    fs.set_matrix("P2", 3, 4, &row_major(&rect.p2));
    fs.set_matrix("Q", 4, 4, &row_major(&rect.q));
    fs.set_matrix("M1", 3, 3, &row_major(&calib.left.matrix()));
    fs.set_matrix("D1", 1, 5, &calib.left_distortion.to_array());
    fs.set_matrix("M2", 3, 3, &row_major(&calib.right.matrix()));
    fs.set_matrix("D2", 1, 5, &calib.right_distortion.to_array());
    fs.set_real("focal_px", rect.focal_px());
    fs.set_real("baseline_mm", rect.baseline_mm());
    fs.write(path)
}

fn row_major<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<f64> {
    (0..R)
        .flat_map(|i| (0..C).map(move |j| m[(i, j)]))
        .collect()
}

/// What [`read_rectification_yaml`] gives back: the matrices row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct RectificationFile {
    pub size: (u32, u32),
    /// R1 R2 P1 P2 Q, row-major.
    pub matrices: [Vec<f64>; 5],
    pub focal_px: f64,
    pub baseline_mm: f64,
}

/// Reads what [`write_rectification_yaml`] writes.
pub fn read_rectification_yaml(path: &Path) -> Result<RectificationFile, FormatError> {
    let fs = FileStorage::read(path)?;
    let size = |k: &str| -> Result<u32, FormatError> {
        let v = fs.int(k)?;
        u32::try_from(v)
            .ok()
            .filter(|&v| v > 0)
            .ok_or_else(|| FormatError::invalid(path, format!("`{k}` is {v}, not an image size")))
    };
    let shapes = [(3, 3), (3, 3), (3, 4), (3, 4), (4, 4)];
    let mut matrices: [Vec<f64>; 5] = Default::default();
    for (i, (k, (r, c))) in KEYS.iter().zip(shapes).enumerate() {
        matrices[i] = fs.matrix(k, r, c)?;
    }
    Ok(RectificationFile {
        size: (size("image_width")?, size("image_height")?),
        matrices,
        focal_px: fs.real("focal_px")?,
        baseline_mm: fs.real("baseline_mm")?,
    })
}

/// `SEQ/stereo/stereo.json`: the rectified geometry and each frame's label
/// coverage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StereoSummary {
    pub width: u32,
    pub height: u32,
    pub focal_px: f64,
    pub baseline_mm: f64,
    pub frames: Vec<FrameCoverage>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameCoverage {
    pub frame: FrameIndex,
    /// Fraction of the rectified image with a valid disparity.
    pub coverage: f64,
}

/// Projects `x_in_rect` (rectified left camera) into both rectified images:
/// `((u_left, v_left), u_right)`.
pub fn project_rectified(rect: &Rectification, x_in_rect: &Vector3<f64>) -> ((f64, f64), f64) {
    let hp = Vector4::new(x_in_rect.x, x_in_rect.y, x_in_rect.z, 1.0);
    let (l, r) = (rect.p1 * hp, rect.p2 * hp);
    ((l.x / l.z, l.y / l.z), r.x / r.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::{Rigid3, StereoCalibration};
    use crate::domain::formats::rasters::read_float_tiff;
    use crate::domain::stereo::rectify::{RectifyOptions, stereo_rectify};
    use crate::domain::test_support::run_python_cv2;
    use nalgebra::{Rotation3, UnitQuaternion};

    fn pinhole(w: u32, h: u32) -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: w,
            height: h,
            fx: 0.8125 * w as f64,
            fy: 0.81 * w as f64,
            cx: 0.5 * w as f64 - 1.7,
            cy: 0.5 * h as f64 + 2.1,
        }
    }

    /// A verged rig with a small rotation, as SCARED's: rectification is not
    /// the identity.
    fn rig() -> StereoCalibration {
        let k = pinhole(80, 64);
        let r = Rotation3::from_euler_angles(0.01, -0.02, 0.005);
        StereoCalibration {
            left: k,
            left_distortion: Distortion::default(),
            right: PinholeIntrinsics { cx: 37.5, ..k },
            right_distortion: Distortion::default(),
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::from_rotation_matrix(&r),
                Vector3::new(-4.2, 0.1, 0.05),
            ),
        }
    }

    /// Scene points of a plane Z = z0 + a X, as the reprojection writes them
    /// (one point per pinhole pixel centre).
    fn plane(k: &PinholeIntrinsics, z0: f64, a: f64) -> XyzImage {
        let mut g = Grid::filled(k.width, k.height, [0f32; 3]);
        for v in 0..k.height {
            for u in 0..k.width {
                let xn = (u as f64 - k.cx) / k.fx;
                let yn = (v as f64 - k.cy) / k.fy;
                // Z = z0 + a xn Z  =>  Z = z0 / (1 - a xn)
                let z = z0 / (1.0 - a * xn);
                *g.get_mut(u, v) = [(xn * z) as f32, (yn * z) as f32, z as f32];
            }
        }
        g
    }

    #[test]
    fn labels_are_the_disparity_of_the_surface_seen_through_each_pixel_centre() {
        let calib = rig();
        let rect = stereo_rectify(&calib, &RectifyOptions::default()).unwrap();
        let (z0, a) = (60.0, 0.3);
        let xyz = plane(&calib.left, z0, a);
        let labels = labels_from_scene_points(&xyz, &calib.left, &rect).unwrap();
        assert!(labels.coverage() > 0.8, "coverage {}", labels.coverage());
        let (f, b) = (rect.focal_px(), rect.baseline_mm());
        let k_rect = rect.rectified_left();
        let r_left_from_rect = rect.r1.transpose();
        let mut checked = 0;
        for v in 0..64 {
            for u in 0..80 {
                let d = *labels.disparity.get(u, v) as f64;
                if *labels.mask.get(u, v) == 0 {
                    assert_eq!(d, 0.0);
                    continue;
                }
                // The true point on this pixel's ray: intersect the plane.
                let ray_rect = Vector3::new(
                    (u as f64 - k_rect.cx) / k_rect.fx,
                    (v as f64 - k_rect.cy) / k_rect.fy,
                    1.0,
                );
                let ray = r_left_from_rect * ray_rect;
                // Z = z0 + a X along t ray: t ray.z = z0 + a t ray.x
                let t = z0 / (ray.z - a * ray.x);
                let z_rect = t; // ray_rect.z = 1
                let depth = *labels.depth.get(u, v) as f64;
                assert!(
                    (depth - z_rect).abs() < 1e-3 * z_rect,
                    "{u},{v}: {depth} vs {z_rect}"
                );
                assert!((d - f * b / z_rect).abs() < 2e-3, "{u},{v}: {d}");
                // Positive, and the right projection of the point is at u - d on row v.
                assert!(d > 0.0);
                let ((ul, vl), ur) = project_rectified(&rect, &(ray_rect * t));
                assert!((ul - u as f64).abs() < 1e-9 && (vl - v as f64).abs() < 1e-9);
                assert!((ur - (u as f64 - d)).abs() < 2e-3);
                // depth = f B / d, exactly up to float rounding.
                assert!((f * b / d - depth).abs() < 1e-5 * depth);
                checked += 1;
            }
        }
        assert!(checked > 3000, "{checked}");
    }

    #[test]
    fn depth_edges_invalid_points_and_a_wrong_grid_are_not_interpolated() {
        let calib = rig();
        let rect = stereo_rectify(&calib, &RectifyOptions::default()).unwrap();
        let mut xyz = plane(&calib.left, 60.0, 0.0);
        // A step: the right half twice as far.
        for v in 0..64 {
            for u in 40..80 {
                let p = xyz.get_mut(u, v);
                *p = [p[0] * 2.0, p[1] * 2.0, p[2] * 2.0];
            }
        }
        // An invalid block.
        for v in 20..30 {
            for u in 10..20 {
                *xyz.get_mut(u, v) = [0.0; 3];
            }
        }
        let labels = labels_from_scene_points(&xyz, &calib.left, &rect).unwrap();
        let depths: Vec<f32> = labels
            .depth
            .data
            .iter()
            .copied()
            .filter(|&z| z > 0.0)
            .collect();
        // No depth between the two planes (about 60 and 120 mm).
        assert!(
            !depths.iter().any(|z| (64.0..=115.0).contains(z)),
            "an interpolated edge"
        );
        assert!(depths.iter().any(|&z| z < 64.0) && depths.iter().any(|&z| z > 115.0));
        // The mask marks exactly the pixels with a label.
        assert_eq!(
            labels.mask.data.iter().filter(|&&m| m == 255).count(),
            depths.len()
        );
        let e = labels_from_scene_points(&plane(&pinhole(40, 32), 60.0, 0.0), &calib.left, &rect)
            .unwrap_err();
        assert!(e.to_string().contains("40x32"), "{e}");
    }

    #[test]
    fn rectification_yaml_round_trips_and_opencv_reads_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rectification.yaml");
        let rect = stereo_rectify(&rig(), &RectifyOptions::default()).unwrap();
        write_rectification_yaml(&p, &rect, &rig()).unwrap();
        let back = read_rectification_yaml(&p).unwrap();
        assert_eq!(back.size, (80, 64));
        assert_eq!(back.matrices[3][3], rect.p2[(0, 3)]);
        assert_eq!(back.focal_px, rect.focal_px());
        let out = run_python_cv2(
            r#"
import sys, cv2
fs = cv2.FileStorage(sys.argv[1], cv2.FILE_STORAGE_READ)
m = {k: fs.getNode(k).mat() for k in ["R1", "R2", "P1", "P2", "Q"]}
assert [m[k].shape for k in m] == [(3, 3), (3, 3), (3, 4), (3, 4), (4, 4)]
f, b = fs.getNode("focal_px").real(), fs.getNode("baseline_mm").real()
assert abs(f * b - m["P1"][0, 0] * -m["P2"][0, 3] / m["P2"][0, 0] * f / m["P1"][0, 0]) < 1e-9
print(int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()), repr(float(m["P2"][0, 3])), repr(float(m["Q"][3, 2])))
"#,
            &p,
        );
        let v: Vec<f64> = out.split_whitespace().map(|x| x.parse().unwrap()).collect();
        assert_eq!(v, vec![80.0, 64.0, rect.p2[(0, 3)], rect.q[(3, 2)]]);
    }

    #[test]
    fn float_tiff_and_mask_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let g = Grid::from_vec(3, 2, vec![0.0, 1.5, 1e-7, 300.25, 0.0, 7.0]);
        let p = dir.path().join("d.tiff");
        write_float_tiff_deflate(&p, &g).unwrap();
        assert_eq!(read_float_tiff(&p).unwrap(), g);
        let m = Grid::from_vec(2, 2, vec![0u8, 255, 255, 0]);
        let pm = dir.path().join("m.png");
        write_mask_png(&pm, &m).unwrap();
        let img = image::open(&pm).unwrap().to_luma8();
        assert_eq!(img.into_raw(), m.data);
    }
}
