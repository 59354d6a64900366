//! A sequence's keyframe in the release: SCARED's keyframe pair with its
//! structured-light depth, which needs no pose, so it is published for every
//! sequence whose keyframe files are valid (whether its COLMAP passed, was
//! refused, or it has no video at all, as SCARED's keyframe 5 often has
//! not). Below `SEQ/keyframe/`, in the formats of the video frames' labels
//! (`domain::reproject::release`, `domain::stereo::release`):
//!
//! ```text
//! left.png, right.png                 Left_Image.png, Right_Image.png as 8-bit RGB
//! depth.exr                           single-channel float32 Z (mm), invalid = 0
//! scene_points.tiff                   XYZ float32 (Deflate), left camera, mm, invalid = 0
//! intrinsics.yaml                     the calibration's left camera and distortion
//! stereo/left.png, stereo/right.png   the pair rectified (Bouguet, as the video frames)
//! stereo/disparity.tiff, stereo/depth.tiff, stereo/mask.png
//!                                     labels on the rectified left grid
//! stereo/rectification.yaml           R1 R2 P1 P2 Q, as `SEQ/stereo/`
//! keyframe.json                       size, valid points, rectified geometry, coverage,
//!                                     the calibration check
//! ```
//!
//! The calibration check (issue 24, `domain::witness::check_keyframe`): the
//! pair's own stereo matches, in the release's rectification, must lie on
//! the same rows (median |dy|) and give the structured-light map's scale
//! (scan / stereo depth), or the calibration does not describe the rig that
//! took the images (Bouguet rectification: Bouguet, Camera Calibration
//! Toolbox; Z = f B / d: Hartley and Zisserman, Multiple View Geometry,
//! ch. 11). The keyframe is published either way (its images and map do
//! not depend on R and T); the record says whether its stereo part, and the
//! sequence's stereo release, can be trusted. The `stereo` stage refuses a
//! sequence whose check failed.
//!
//! Unlike the video frames' labels (projected with the pinhole alone), the
//! keyframe's depth and scene points are SCARED's own map, on the raw
//! image's pixels: pixel (u, v) holds the point seen at pixel (u, v) of
//! `Left_Image.png`, distortion included (`intrinsics.yaml` says so on top).
//! The rectified labels therefore sample it through the calibration's
//! distortion, where the rectified image samples `Left_Image.png`.
//!
//! [`run`] returns, with the summary, what each output
//! was made from ([`KeyframeInput`]), so the caller can record exact
//! provenance.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::domain::core::json::write_json;
use crate::domain::core::types::{Grid, xyz_is_valid};
use crate::domain::dataset::scared::read_keyframe_depth;
use crate::domain::formats::opencv_yaml::read_calibration;
use crate::domain::formats::rasters::{read_rgb_png, write_rgb_png};
use crate::domain::reproject::release::{
    write_intrinsics_yaml_commented, write_release_depth, write_release_scene_points,
};
use crate::domain::stereo::rectify::{RectifyOptions, StereoRectifier};
use crate::domain::stereo::release::{
    labels_from_points_on_grid, write_float_tiff_deflate, write_mask_png, write_rectification_yaml,
};
use crate::domain::witness::{CalibrationRecord, CalibrationThresholds, check_keyframe};

/// The comment at the top of the keyframe's `intrinsics.yaml`.
pub(super) const KEYFRAME_INTRINSICS_COMMENT: [&str; 3] = [
    "The keyframe's depth and scene points are SCARED's structured-light map on the raw",
    "image's pixels: pixel (u, v) holds the point seen at pixel (u, v) of left.png, which",
    "camera_matrix and distortion_coefficients (the calibration's left camera) describe.",
];

/// Out-tree paths of a sequence's keyframe, below `SEQ/keyframe/`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyframePaths {
    root: PathBuf,
}

impl KeyframePaths {
    /// Paths below `sequence_dir/keyframe`.
    pub fn new(sequence_dir: &Path) -> Self {
        KeyframePaths {
            root: sequence_dir.join("keyframe"),
        }
    }

    pub fn left(&self) -> PathBuf {
        self.root.join("left.png")
    }

    pub fn right(&self) -> PathBuf {
        self.root.join("right.png")
    }

    pub fn depth(&self) -> PathBuf {
        self.root.join("depth.exr")
    }

    pub fn scene_points(&self) -> PathBuf {
        self.root.join("scene_points.tiff")
    }

    pub fn intrinsics(&self) -> PathBuf {
        self.root.join("intrinsics.yaml")
    }

    pub fn stereo_left(&self) -> PathBuf {
        self.root.join("stereo/left.png")
    }

    pub fn stereo_right(&self) -> PathBuf {
        self.root.join("stereo/right.png")
    }

    pub fn stereo_disparity(&self) -> PathBuf {
        self.root.join("stereo/disparity.tiff")
    }

    pub fn stereo_depth(&self) -> PathBuf {
        self.root.join("stereo/depth.tiff")
    }

    pub fn stereo_mask(&self) -> PathBuf {
        self.root.join("stereo/mask.png")
    }

    pub fn rectification(&self) -> PathBuf {
        self.root.join("stereo/rectification.yaml")
    }

    pub fn summary(&self) -> PathBuf {
        self.root.join("keyframe.json")
    }
}

/// The keyframe files of a sequence, resolved.
pub struct KeyframeSources {
    pub calibration: PathBuf,
    pub left_image: PathBuf,
    pub right_image: PathBuf,
    /// `left_depth_map.tiff`.
    pub left_depth: PathBuf,
}

/// One thing a keyframe output was made from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyframeInput {
    Calibration,
    LeftImage,
    RightImage,
    LeftDepth,
}

/// `SEQ/keyframe/keyframe.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeSummary {
    pub width: u32,
    pub height: u32,
    /// Pixels of the structured-light map with a valid point.
    pub valid_points: usize,
    /// `valid_points` over the image's pixels.
    pub depth_coverage: f64,
    /// The rectified geometry and the rectified labels' coverage.
    pub stereo: KeyframeStereo,
    /// Does the calibration row-align the pair and give the scan's scale?
    pub calibration_check: CalibrationRecord,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyframeStereo {
    pub width: u32,
    pub height: u32,
    pub focal_px: f64,
    pub baseline_mm: f64,
    /// Fraction of the rectified image with a valid disparity.
    pub coverage: f64,
}

/// What was written: the summary, and each output (path relative to the
/// out tree) with what it was made from.
#[derive(Debug)]
pub struct KeyframeRelease {
    pub summary: KeyframeSummary,
    pub uses: Vec<(PathBuf, Vec<KeyframeInput>)>,
}

/// Errors of a keyframe whose files do not fit together.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum KeyframeError {
    #[error(
        "{}: {what} is {got_w}x{got_h} but Left_Image.png is {want_w}x{want_h}",
        path.display()
    )]
    SizeMismatch {
        path: PathBuf,
        what: &'static str,
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

fn rounded(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// Writes the keyframe of the sequence `sequence_dir` (relative) into
/// `out_dir`, its calibration checked with `thresholds`.
pub fn run(
    out_dir: &Path,
    sequence_dir: &Path,
    src: &KeyframeSources,
    thresholds: &CalibrationThresholds,
) -> anyhow::Result<KeyframeRelease> {
    let left = read_rgb_png(&src.left_image)?;
    let right = read_rgb_png(&src.right_image)?;
    let (w, h) = (left.width, left.height);
    let fits = |path: &Path, what, got: (u32, u32)| {
        if got == (w, h) {
            Ok(())
        } else {
            Err(KeyframeError::SizeMismatch {
                path: path.to_path_buf(),
                what,
                got_w: got.0,
                got_h: got.1,
                want_w: w,
                want_h: h,
            })
        }
    };
    fits(
        &src.right_image,
        "Right_Image.png",
        (right.width, right.height),
    )?;
    let xyz = read_keyframe_depth(&src.left_depth)?;
    fits(&src.left_depth, "the depth map", (xyz.width, xyz.height))?;
    let calib = read_calibration(&src.calibration, w, h)?;
    let rectifier = StereoRectifier::new(&calib, &RectifyOptions::default())
        .with_context(|| format!("cannot rectify with {}", src.calibration.display()))?;
    let rect = &rectifier.rect;
    let labels = labels_from_points_on_grid(&xyz, &calib.left, &calib.left_distortion, rect)
        .with_context(|| format!("{}", src.left_depth.display()))?;
    let calibration_check = check_keyframe(&calib, &left, &right, &xyz, thresholds)
        .with_context(|| format!("checking {}", src.calibration.display()))?;

    let out = KeyframePaths::new(&out_dir.join(sequence_dir));
    let stereo_dir = out.stereo_left();
    let stereo_dir = stereo_dir.parent().context("stereo dir")?;
    std::fs::create_dir_all(stereo_dir)
        .with_context(|| format!("creating {}", stereo_dir.display()))?;
    write_rgb_png(&out.left(), &left)?;
    write_rgb_png(&out.right(), &right)?;
    let z = Grid::from_vec(w, h, xyz.data.iter().map(|p| p[2]).collect());
    write_release_depth(&out.depth(), &z)?;
    write_release_scene_points(&out.scene_points(), &xyz)?;
    write_intrinsics_yaml_commented(
        &out.intrinsics(),
        &calib.left,
        &calib.left_distortion,
        &KEYFRAME_INTRINSICS_COMMENT,
    )?;
    let (rect_left, rect_right) = rectifier.rectify_pair(&left, &right);
    write_rgb_png(&out.stereo_left(), &rect_left)?;
    write_rgb_png(&out.stereo_right(), &rect_right)?;
    write_float_tiff_deflate(&out.stereo_disparity(), &labels.disparity)?;
    write_float_tiff_deflate(&out.stereo_depth(), &labels.depth)?;
    write_mask_png(&out.stereo_mask(), &labels.mask)?;
    write_rectification_yaml(&out.rectification(), rect, &calib)?;
    let valid_points = xyz.data.iter().filter(|p| xyz_is_valid(p)).count();
    let summary = KeyframeSummary {
        width: w,
        height: h,
        valid_points,
        depth_coverage: rounded(valid_points as f64 / (w as f64 * h as f64).max(1.0)),
        stereo: KeyframeStereo {
            width: rect.size.0,
            height: rect.size.1,
            focal_px: rect.focal_px(),
            baseline_mm: rect.baseline_mm(),
            coverage: rounded(labels.coverage()),
        },
        calibration_check,
    };
    write_json(&out.summary(), &summary)?;
    Ok(KeyframeRelease {
        summary,
        uses: keyframe_uses(sequence_dir),
    })
}

/// What each output was made from: an image its own file (the rectified
/// ones the rig too), a label the depth map (the rectified ones the rig
/// too), the summary all four.
pub(super) fn keyframe_uses(sequence_dir: &Path) -> Vec<(PathBuf, Vec<KeyframeInput>)> {
    use KeyframeInput::*;
    let p = KeyframePaths::new(sequence_dir);
    let mut notes = vec![
        (p.left(), vec![LeftImage]),
        (p.right(), vec![RightImage]),
        (p.depth(), vec![LeftDepth]),
        (p.scene_points(), vec![LeftDepth]),
        (p.intrinsics(), vec![Calibration, LeftImage]),
        (p.stereo_left(), vec![LeftImage, Calibration]),
        (p.stereo_right(), vec![RightImage, Calibration, LeftImage]),
        (p.rectification(), vec![Calibration, LeftImage]),
        (
            p.summary(),
            vec![Calibration, LeftImage, RightImage, LeftDepth],
        ),
    ];
    for label in [p.stereo_disparity(), p.stereo_depth(), p.stereo_mask()] {
        notes.push((label, vec![LeftDepth, Calibration, LeftImage]));
    }
    notes.sort_by(|a, b| a.0.cmp(&b.0));
    notes
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
    use crate::domain::core::types::{RgbImage, XyzImage};
    use crate::domain::formats::opencv_yaml::write_calibration;
    use crate::domain::formats::rasters::{
        read_depth_exr, read_float_tiff, read_xyz_tiff, write_xyz_tiff,
    };
    use crate::domain::reproject::release::read_intrinsics_yaml;
    use nalgebra::Vector3;

    const W: u32 = 64;
    const H: u32 = 48;
    const Z_MM: f64 = 50.0;

    fn camera() -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: W,
            height: H,
            fx: 80.0,
            fy: 80.0,
            cx: (W as f64 - 1.0) / 2.0,
            cy: (H as f64 - 1.0) / 2.0,
        }
    }

    /// The normalised ray whose distorted image is (xd, yd).
    fn undistort(d: &Distortion, xd: f64, yd: f64) -> (f64, f64) {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..50 {
            let (dx, dy) = d.distort(x, y);
            (x, y) = (x - (dx - xd), y - (dy - yd));
        }
        (x, y)
    }

    /// A keyframe of the plane Z = 50 + `tilt` X (mm; the top-left quarter
    /// without depth), a rig 5 mm wide; `distortion` on the left camera.
    fn keyframe(dir: &Path, distortion: Distortion, tilt: f64) -> KeyframeSources {
        let k = camera();
        let calib = StereoCalibration {
            left: k,
            left_distortion: distortion,
            right: k,
            right_distortion: Distortion::default(),
            right_from_left: Rigid3::from_rotation_translation(
                nalgebra::UnitQuaternion::identity(),
                Vector3::new(-5.0, 0.0, 0.0),
            ),
        };
        let src = KeyframeSources {
            calibration: dir.join("endoscope_calibration.yaml"),
            left_image: dir.join("Left_Image.png"),
            right_image: dir.join("Right_Image.png"),
            left_depth: dir.join("left_depth_map.tiff"),
        };
        write_calibration(&src.calibration, &calib).unwrap();
        let img = |seed: u32| -> RgbImage {
            let data = (0..W * H)
                .map(|i| [((i * 37 + seed) % 251) as u8, (i % 200) as u8, 9])
                .collect();
            Grid::from_vec(W, H, data)
        };
        write_rgb_png(&src.left_image, &img(1)).unwrap();
        write_rgb_png(&src.right_image, &img(2)).unwrap();
        // Each pixel's point: where its (distorted) ray meets the plane.
        let pts = (0..H)
            .flat_map(|v| (0..W).map(move |u| (u, v)))
            .map(|(u, v)| {
                if u < W / 4 && v < H / 4 {
                    return [f32::NAN; 3];
                }
                let (x, y) = undistort(
                    &distortion,
                    (u as f64 - k.cx) / k.fx,
                    (v as f64 - k.cy) / k.fy,
                );
                let t = Z_MM / (1.0 - tilt * x);
                [(t * x) as f32, (t * y) as f32, t as f32]
            })
            .collect();
        let xyz: XyzImage = Grid::from_vec(W, H, pts);
        write_xyz_tiff(&src.left_depth, &xyz).unwrap();
        src
    }

    #[test]
    fn the_keyframe_is_published_in_the_release_formats() {
        let dir = tempfile::tempdir().unwrap();
        let src = keyframe(dir.path(), Distortion::default(), 0.0);
        let out = dir.path().join("out");
        let seq = Path::new("dataset_1/keyframe_5");
        let release = run(&out, seq, &src, &CalibrationThresholds::default()).unwrap();
        let p = KeyframePaths::new(&out.join(seq));
        assert_eq!(
            p.depth(),
            out.join("dataset_1/keyframe_5/keyframe/depth.exr")
        );
        // Every noted output exists, and nothing else was written.
        let mut written: Vec<PathBuf> = walk(&out.join(seq));
        written.sort();
        let mut noted: Vec<PathBuf> = release.uses.iter().map(|(p, _)| out.join(p)).collect();
        noted.sort();
        assert_eq!(written, noted);
        // The depth is Z, invalid as 0; the scene points are the map's.
        let depth = read_depth_exr(&p.depth()).unwrap();
        assert!((depth.get(W - 1, H - 1) - Z_MM as f32).abs() < 1e-4);
        let z00 = *depth.get(0, 0);
        assert!(z00.is_nan() || z00 == 0.0, "{z00}");
        let xyz = read_xyz_tiff(&p.scene_points()).unwrap();
        assert_eq!(*xyz.get(0, 0), [0.0; 3]);
        assert_eq!(xyz.get(W / 2, H / 2)[2], Z_MM as f32);
        assert_eq!(read_intrinsics_yaml(&p.intrinsics()).unwrap().0, camera());
        assert!(
            std::fs::read_to_string(p.intrinsics())
                .unwrap()
                .contains("structured-light map on the raw")
        );
        // d = f B / Z on the rectified grid, where the map has depth.
        let s = &release.summary;
        assert_eq!((s.width, s.height), (W, H));
        assert_eq!(s.valid_points, (W * H - (W / 4) * (H / 4)) as usize);
        let disparity = read_float_tiff(&p.stereo_disparity()).unwrap();
        let expect = s.stereo.focal_px * s.stereo.baseline_mm / Z_MM;
        let d = *disparity.get(W - 10, H - 10) as f64;
        assert!((d - expect).abs() < 1e-3, "{d} vs {expect}");
        assert_eq!(*disparity.get(2, 2), 0.0, "no depth, no disparity");
        assert!(s.stereo.coverage > 0.5 && s.stereo.coverage < 0.95, "{s:?}");
        let json: KeyframeSummary = crate::domain::core::json::read_json(&p.summary()).unwrap();
        assert_eq!(&json, s);
    }

    #[test]
    fn distorted_keyframe_labels_follow_the_image_through_the_distortion() {
        let dir = tempfile::tempdir().unwrap();
        let d = Distortion {
            k1: -0.2,
            ..Distortion::default()
        };
        let tilt = 0.3;
        let src = keyframe(dir.path(), d, tilt);
        let out = dir.path().join("out");
        let seq = Path::new("dataset_1/keyframe_1");
        run(&out, seq, &src, &CalibrationThresholds::default()).unwrap();
        let p = KeyframePaths::new(&out.join(seq));
        // Each rectified pixel's depth is where its own ray meets the plane:
        // the label was sampled where the rectified image samples the raw one.
        let calib = read_calibration(&src.calibration, W, H).unwrap();
        let rect = StereoRectifier::new(&calib, &RectifyOptions::default())
            .unwrap()
            .rect;
        let (f, cx, cy) = (rect.p1[(0, 0)], rect.p1[(0, 2)], rect.p1[(1, 2)]);
        let depth = read_float_tiff(&p.stereo_depth()).unwrap();
        let (mut valid, mut worst) = (0, 0f64);
        for v in 0..H {
            for u in 0..W {
                let z = *depth.get(u, v) as f64;
                if z <= 0.0 {
                    continue;
                }
                let ray = rect.r1.transpose()
                    * Vector3::new((u as f64 - cx) / f, (v as f64 - cy) / f, 1.0);
                // The ray in the rectified frame has z = 1, so t is its depth.
                let t = Z_MM / (ray.z - tilt * ray.x);
                worst = worst.max((z - t).abs());
                valid += 1;
            }
        }
        assert!(valid > (W * H / 3) as usize, "{valid}");
        assert!(worst < 0.02, "worst depth error {worst} mm");
    }

    #[test]
    fn a_right_image_of_another_size_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let src = keyframe(dir.path(), Distortion::default(), 0.0);
        write_rgb_png(&src.right_image, &Grid::filled(W / 2, H, [0u8; 3])).unwrap();
        let err = run(
            &dir.path().join("out"),
            Path::new("s"),
            &src,
            &CalibrationThresholds::default(),
        )
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("Right_Image.png is 32x48"), "{msg}");
        assert!(!dir.path().join("out/s/keyframe/left.png").exists());
    }

    fn walk(dir: &Path) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                out.extend(walk(&p));
            } else {
                out.push(p);
            }
        }
        out
    }
}
