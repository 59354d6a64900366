//! The stereo witness: sparse metric depth from one calibrated SCARED pair,
//! independent of the structured-light scan and of COLMAP (issue 24).
//!
//! Every SCARED frame is a calibrated stereo pair. Rectified with its
//! calibration (Bouguet, [`crate::domain::stereo::rectify`]), a healthy pair has
//! matching points on the same row, and a match's disparity d gives depth
//! Z = f B / d with the rectified focal length f and baseline B. So the
//! pair itself testifies to two things that nothing else in scaredc sees:
//! - the **calibration**: the rows must line up (the measured vertical
//!   offset dy of the matches is near zero), and the scan's depth must
//!   agree with Z = f B / d ([`agreement`], [`check`]);
//! - the **scale of every depth label** of the frame: a label whose shape is
//!   right but whose scale is a few percent off is invisible to a
//!   photometric score and plain in label / stereo ([`agreement`]).
//!
//! How ([`matcher`]): Shi-Tomasi corners on the rectified left image, one
//! per grid cell ([`corners`]); each matched by ZNCC ([`zncc`]) against the
//! right image over the whole disparity range *and* a vertical band (so dy
//! is measured, not assumed zero), coarse to fine, keeping matches that pass
//! a score, a uniqueness and a left-right test; sub-pixel by the joint
//! quadratic of the ZNCC peak. [`WitnessParams::for_width`] states every
//! setting and why. The output is sorted by (v, u): deterministic.
//!
//! What the witness sees on the real dataset-8 pair and what OpenCV (SIFT,
//! ratio test) sees there, its thresholds and the time per frame, are
//! measured in `docs/witness.md`.

pub mod agreement;
pub mod check;
pub mod corners;
pub mod matcher;
pub mod pair_check;
pub mod refine;
pub mod robust;
pub mod zncc;

use std::path::Path;

pub use agreement::{Agreement, LabelGrid, label_agreement};
pub use check::{
    CalibrationRecord, CalibrationThresholds, CalibrationVerdict, ScanEvidence, check_calibration,
    check_keyframe,
};
pub use matcher::{RejectCounts, WitnessParams};
pub use pair_check::{PairCheck, PairCheckError, check_pair_files};

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, StereoCalibration};
use crate::domain::core::luma::grey_from_rgb;
use crate::domain::core::types::{GreyImage, RgbImage};
use crate::domain::formats::error::FormatError;
use crate::domain::stereo::rectify::{PixelRect, RectifyError, RectifyOptions, StereoRectifier};
use crate::domain::stereo::remap::remap_bilinear;
use matcher::{PairPyramid, match_corners};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// Why a witness cannot be built or run.
#[derive(Debug, thiserror::Error)]
pub enum WitnessError {
    #[error("cannot rectify: {0}")]
    Rectify(#[from] RectifyError),
    #[error("the rig's baseline is vertical; the witness handles horizontal rigs (SCARED's) only")]
    VerticalRig,
    #[error("image is {got_w}x{got_h}, the calibration is for {want_w}x{want_h}")]
    ImageSize {
        got_w: u32,
        got_h: u32,
        want_w: u32,
        want_h: u32,
    },
}

/// The rectified rig a witness measured in: all a consumer needs to turn
/// its matches into depth and into points of the unrectified left camera.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RectifiedRig {
    /// Rectified image size (width, height).
    pub size: (u32, u32),
    /// Rectified focal length (px) and left principal point.
    pub focal_px: f64,
    pub cx: f64,
    pub cy: f64,
    /// Rectified baseline (mm).
    pub baseline_mm: f64,
    /// Disparity of a point at infinity (0 with CALIB_ZERO_DISPARITY).
    pub disparity_offset: f64,
    /// OpenCV's R1, row-major: rectified-left from unrectified-left camera.
    pub rect_left_from_left: [[f64; 3]; 3],
    /// The unrectified left camera (where SCARED's depth lives).
    pub left: PinholeIntrinsics,
    pub left_distortion: Distortion,
    /// Rectified pixels with a source pixel, left and right.
    pub valid_roi_left: PixelRect,
    pub valid_roi_right: PixelRect,
}

impl RectifiedRig {
    /// Depth (mm) of disparity `d`, `None` for a point not in front.
    pub fn depth_mm(&self, d: f64) -> Option<f64> {
        let d = d - self.disparity_offset;
        (d > 0.0).then(|| self.focal_px * self.baseline_mm / d)
    }

    /// The point at rectified left pixel (u, v) and depth z, in the
    /// unrectified left camera (mm).
    pub fn left_point(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        let x_rect = Vector3::new(
            (u - self.cx) / self.focal_px * z,
            (v - self.cy) / self.focal_px * z,
            z,
        );
        let r = Matrix3::from_fn(|i, j| self.rect_left_from_left[i][j]);
        r.transpose() * x_rect
    }
}

/// One match: where, how far apart, how well, how deep.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StereoMatch {
    /// Rectified left pixel (integer corner position).
    pub u: f64,
    pub v: f64,
    /// x_left - x_right (px, sub-pixel).
    pub disparity: f64,
    /// y_right - y_left (px, sub-pixel): 0 for a perfectly rectified pair.
    pub dy: f64,
    /// ZNCC of the match at full resolution.
    pub score: f64,
    /// f B / (d - disparity offset) in mm; `None` for d at or below the
    /// offset (not in front of the rig).
    pub depth_mm: Option<f64>,
}

/// A frame's figures. Medians are `None` without matches.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WitnessSummary {
    /// Corners detected in the left image, and those matched.
    pub corners: usize,
    pub matches: usize,
    /// Median y_right - y_left (px).
    pub median_dy: Option<f64>,
    /// Median |y_right - y_left| (px): what the calibration check tests.
    pub median_abs_dy: Option<f64>,
    /// 1.4826 MAD of dy (px): the matcher's noise when the rig is healthy.
    pub dy_spread: Option<f64>,
    pub median_disparity: Option<f64>,
    pub median_depth_mm: Option<f64>,
    pub rejected: RejectCounts,
}

/// What the witness measured on one pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WitnessFrame {
    pub rig: RectifiedRig,
    pub params: WitnessParams,
    /// Sorted by (v, u).
    pub matches: Vec<StereoMatch>,
    pub summary: WitnessSummary,
}

/// A calibrated rig ready to witness pairs: the rectification maps are built
/// once (per sequence) and reused for every frame.
pub struct StereoWitness {
    rectifier: StereoRectifier,
    rig: RectifiedRig,
    params: WitnessParams,
}

impl StereoWitness {
    /// A witness for `calib` with the default settings for its image width.
    pub fn new(calib: &StereoCalibration, rectify: &RectifyOptions) -> Result<Self, WitnessError> {
        Self::with_params(calib, rectify, WitnessParams::for_width(calib.left.width))
    }

    pub fn with_params(
        calib: &StereoCalibration,
        rectify: &RectifyOptions,
        params: WitnessParams,
    ) -> Result<Self, WitnessError> {
        let rectifier = StereoRectifier::new(calib, rectify)?;
        let rect = &rectifier.rect;
        if !rect.is_horizontal() {
            return Err(WitnessError::VerticalRig);
        }
        let rig = RectifiedRig {
            size: rect.size,
            focal_px: rect.focal_px(),
            cx: rect.p1[(0, 2)],
            cy: rect.p1[(1, 2)],
            baseline_mm: rect.baseline_mm(),
            disparity_offset: rect.disparity_offset(),
            rect_left_from_left: std::array::from_fn(|i| std::array::from_fn(|j| rect.r1[(i, j)])),
            left: calib.left,
            left_distortion: calib.left_distortion,
            valid_roi_left: rect.valid_roi_left,
            valid_roi_right: rect.valid_roi_right,
        };
        Ok(StereoWitness {
            rectifier,
            rig,
            params,
        })
    }

    pub fn rig(&self) -> &RectifiedRig {
        &self.rig
    }

    pub fn params(&self) -> &WitnessParams {
        &self.params
    }

    /// Grey rectified pair of an unrectified RGB pair (luma first, then a
    /// float remap: no rounding to 8 bits in between).
    pub fn rectify(
        &self,
        left: &RgbImage,
        right: &RgbImage,
    ) -> Result<(GreyImage, GreyImage), WitnessError> {
        let (w, h) = (self.rig.left.width, self.rig.left.height);
        for img in [left, right] {
            if (img.width, img.height) != (w, h) {
                return Err(WitnessError::ImageSize {
                    got_w: img.width,
                    got_h: img.height,
                    want_w: w,
                    want_h: h,
                });
            }
        }
        Ok((
            remap_bilinear(&grey_from_rgb(left), &self.rectifier.left_map),
            remap_bilinear(&grey_from_rgb(right), &self.rectifier.right_map),
        ))
    }

    /// Rectifies and measures an unrectified RGB pair.
    pub fn measure(&self, left: &RgbImage, right: &RgbImage) -> Result<WitnessFrame, WitnessError> {
        let (l, r) = self.rectify(left, right)?;
        self.measure_rectified(l, r)
    }

    /// Measures a pair already rectified with this witness's rectification.
    pub fn measure_rectified(
        &self,
        left: GreyImage,
        right: GreyImage,
    ) -> Result<WitnessFrame, WitnessError> {
        let (w, h) = self.rig.size;
        for img in [&left, &right] {
            if (img.width, img.height) != (w, h) {
                return Err(WitnessError::ImageSize {
                    got_w: img.width,
                    got_h: img.height,
                    want_w: w,
                    want_h: h,
                });
            }
        }
        let corners = corners::detect_corners(&left, &self.params.corners);
        let pyr = PairPyramid::new(
            left,
            right,
            self.params.coarse_factor,
            self.rig.valid_roi_left,
            self.rig.valid_roi_right,
        );
        let (raw, rejected) = match_corners(&pyr, &corners, &self.params);
        Ok(frame_from_matches(
            &self.rig,
            &self.params,
            corners.len(),
            &raw,
            rejected,
        ))
    }
}

/// Matches with their depth, sorted by (v, u), and the frame's summary.
fn frame_from_matches(
    rig: &RectifiedRig,
    params: &WitnessParams,
    corners: usize,
    raw: &[matcher::RawMatch],
    rejected: RejectCounts,
) -> WitnessFrame {
    let mut matches: Vec<StereoMatch> = raw
        .iter()
        .map(|m| StereoMatch {
            u: m.x as f64,
            v: m.y as f64,
            disparity: m.disparity,
            dy: m.dy,
            score: m.score,
            depth_mm: rig.depth_mm(m.disparity),
        })
        .collect();
    matches.sort_by(|a, b| a.v.total_cmp(&b.v).then(a.u.total_cmp(&b.u)));
    let mut dy: Vec<f64> = matches.iter().map(|m| m.dy).collect();
    let median_dy = robust::median(&mut dy);
    let mut abs_dy: Vec<f64> = dy.iter().map(|v| v.abs()).collect();
    let mut disparity: Vec<f64> = matches.iter().map(|m| m.disparity).collect();
    let mut depth: Vec<f64> = matches.iter().filter_map(|m| m.depth_mm).collect();
    let summary = WitnessSummary {
        corners,
        matches: matches.len(),
        median_dy,
        median_abs_dy: robust::median(&mut abs_dy),
        dy_spread: median_dy.and_then(|c| robust::sigma_mad(&dy, c)),
        median_disparity: robust::median(&mut disparity),
        median_depth_mm: robust::median(&mut depth),
        rejected,
    };
    WitnessFrame {
        rig: *rig,
        params: *params,
        matches,
        summary,
    }
}

/// Reads a rig from an `endoscope_calibration.yaml` or (a `.json` name) a
/// SCARED `frame_data%06d.json`'s `camera-calibration`; neither stores the
/// image size, so the caller passes it.
pub fn read_rig(path: &Path, width: u32, height: u32) -> Result<StereoCalibration, FormatError> {
    let is_json = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if is_json {
        Ok(crate::domain::dataset::scared::read_frame_data(path, width, height)?.calibration)
    } else {
        crate::domain::formats::opencv_yaml::read_calibration(path, width, height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::dataset::scared::read_keyframe_depth;
    use crate::domain::formats::rasters::read_depth_exr;
    use crate::domain::stereo::rectify::RectifyScaling;
    use crate::domain::synth::{SynthConfig, generate};
    use std::path::PathBuf;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/scared")
            .join(name)
    }

    fn alpha0() -> RectifyOptions {
        RectifyOptions {
            scaling: RectifyScaling::Alpha(0.0),
            ..RectifyOptions::default()
        }
    }

    /// OpenCV's SIFT figures on the same pair (tests/python/witness_reference.py).
    fn opencv_reference(calib: &StereoCalibration, dir: &Path) -> serde_json::Value {
        let rows = |m: &Matrix3<f64>| -> Vec<Vec<f64>> {
            (0..3)
                .map(|i| (0..3).map(|j| m[(i, j)]).collect())
                .collect()
        };
        let request = serde_json::json!({
            "K1": rows(&calib.left.matrix()), "D1": calib.left_distortion.to_array(),
            "K2": rows(&calib.right.matrix()), "D2": calib.right_distortion.to_array(),
            "R": rows(&calib.right_from_left.rotation_matrix()),
            "T": calib.right_from_left.translation().as_slice(),
            "size": [calib.left.width, calib.left.height],
            "left": fixture("frame_data000000_left.png"),
            "right": fixture("frame_data000000_right.png"),
        });
        let req = dir.join("request.json");
        std::fs::write(&req, serde_json::to_vec(&request).unwrap()).unwrap();
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/python/witness_reference.py"
        );
        let out = std::process::Command::new("python3")
            .arg(script)
            .arg(&req)
            .output()
            .expect("python3 (with opencv-python-headless, numpy) must be installed");
        assert!(
            out.status.success(),
            "opencv reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    }

    /// Median of the per-cell medians over the 32-px cells both point sets
    /// occupy: a median disparity over the same parts of the image.
    fn cell_matched_medians(a: &[(f64, f64, f64)], b: &[(f64, f64, f64)]) -> (f64, f64, usize) {
        use std::collections::BTreeMap;
        let cells = |pts: &[(f64, f64, f64)]| {
            let mut m: BTreeMap<(i64, i64), Vec<f64>> = BTreeMap::new();
            for &(u, v, d) in pts {
                m.entry(((u / 32.0) as i64, (v / 32.0) as i64))
                    .or_default()
                    .push(d);
            }
            m.into_iter()
                .map(|(k, mut v)| (k, robust::median(&mut v).unwrap()))
                .collect::<BTreeMap<_, _>>()
        };
        let (ca, cb) = (cells(a), cells(b));
        let common: Vec<_> = ca.keys().filter(|k| cb.contains_key(k)).collect();
        let mut ma: Vec<f64> = common.iter().map(|k| ca[k]).collect();
        let mut mb: Vec<f64> = common.iter().map(|k| cb[k]).collect();
        (
            robust::median(&mut ma).unwrap(),
            robust::median(&mut mb).unwrap(),
            common.len(),
        )
    }

    /// The real dataset-8 pair with its own calibration, against OpenCV
    /// (stereoRectify alpha 0, SIFT, ratio 0.75) on the same pair: the match
    /// count within an order of magnitude, the median dy and |dy| within
    /// 0.2 px, and the disparity within 0.2 px where both measured the same
    /// point (keypoint within 2 px of a corner) and within 2 px over the
    /// image cells both cover. The whole-set median disparities differ by
    /// more (SIFT's keypoints crowd the lower, nearer half of this frame;
    /// the witness takes one corner per cell), which is printed, not tested.
    #[test]
    fn real_pair_agrees_with_opencv_sift() {
        let calib = read_rig(&fixture("frame_data000000.json"), 1280, 1024).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let cv = opencv_reference(&calib, dir.path());
        let load = |n: &str| crate::domain::formats::rasters::read_rgb_png(&fixture(n)).unwrap();
        let witness = StereoWitness::new(&calib, &alpha0()).unwrap();
        let frame = witness
            .measure(
                &load("frame_data000000_left.png"),
                &load("frame_data000000_right.png"),
            )
            .unwrap();
        let s = frame.summary;
        let f = |k: &str| cv[k].as_f64().unwrap();
        println!(
            "witness {s:?}\nopencv {} matches, median dy {:+.3}, |dy| {:.3}, disparity {:.2}",
            cv["matches"],
            f("median_dy"),
            f("median_abs_dy"),
            f("median_disparity")
        );
        assert!((frame.rig.focal_px - f("focal_px")).abs() < 1e-6);
        assert!((frame.rig.baseline_mm - f("baseline_mm")).abs() < 1e-9);
        let n_cv = f("matches");
        assert!(
            s.matches >= 300
                && (s.matches as f64) > n_cv / 10.0
                && (s.matches as f64) < n_cv * 10.0,
            "{} matches vs opencv's {n_cv}",
            s.matches
        );
        assert!((s.median_dy.unwrap() - f("median_dy")).abs() < 0.2, "{s:?}");
        assert!(
            (s.median_abs_dy.unwrap() - f("median_abs_dy")).abs() < 0.2,
            "{s:?}"
        );
        // SIFT's plausible matches (|dy| < 3 px, in front).
        let sift: Vec<[f64; 4]> = serde_json::from_value::<Vec<[f64; 4]>>(cv["points"].clone())
            .unwrap()
            .into_iter()
            .filter(|p| p[3].abs() < 3.0 && p[2] > 0.0)
            .collect();
        let (mut dd, mut ddy) = (Vec::new(), Vec::new());
        for m in &frame.matches {
            let near = sift
                .iter()
                .filter(|p| (p[0] - m.u).hypot(p[1] - m.v) < 2.0)
                .min_by(|a, b| {
                    let da = (a[0] - m.u).hypot(a[1] - m.v);
                    da.total_cmp(&(b[0] - m.u).hypot(b[1] - m.v))
                });
            if let Some(p) = near {
                dd.push(m.disparity - p[2]);
                ddy.push(m.dy - p[3]);
            }
        }
        let n_pairs = dd.len();
        let (med_dd, med_ddy) = (
            robust::median(&mut dd).unwrap(),
            robust::median(&mut ddy).unwrap(),
        );
        let mut abs_dd: Vec<f64> = dd.iter().map(|v| v.abs()).collect();
        let med_abs_dd = robust::median(&mut abs_dd).unwrap();
        println!(
            "co-located with SIFT: {n_pairs} points, disparity difference median {med_dd:+.3} (|.| {med_abs_dd:.3}), dy difference {med_ddy:+.3} px"
        );
        assert!(n_pairs >= 50, "{n_pairs} co-located points");
        assert!(med_dd.abs() < 0.2 && med_abs_dd < 0.5 && med_ddy.abs() < 0.1);
        let ours: Vec<_> = frame
            .matches
            .iter()
            .map(|m| (m.u, m.v, m.disparity))
            .collect();
        let theirs: Vec<_> = sift.iter().map(|p| (p[0], p[1], p[2])).collect();
        let (a, b, cells) = cell_matched_medians(&ours, &theirs);
        println!(
            "median disparity: whole sets {:.2} vs {:.2}; over {cells} common cells {a:.2} vs {b:.2}",
            s.median_disparity.unwrap(),
            f("median_disparity")
        );
        assert!(
            cells >= 100 && (a - b).abs() < 2.0,
            "{a} vs {b} over {cells} cells"
        );
        // Deterministic: a second run gives the same matches.
        let again = witness
            .measure(
                &load("frame_data000000_left.png"),
                &load("frame_data000000_right.png"),
            )
            .unwrap();
        assert_eq!(again, frame);
    }

    /// A synthetic keyframe rendered from its rig (dataset 8's calibration at
    /// 320 x 256, SCARED-like scan noise): the stereo depth agrees with the
    /// exact depth to well under 1 %, the scan passes the calibration check,
    /// and a label scaled by 1.03 is measured as 1.03 within its error.
    #[test]
    fn synthetic_keyframe_scale_and_a_scaled_label() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            seed: 11,
            datasets: vec![8],
            keyframes: 1,
            frames: 2,
            ..SynthConfig::default()
        };
        generate(&cfg, &dir.path().join("dataset")).unwrap();
        let seq = dir.path().join("dataset/dataset_8/keyframe_1");
        let left =
            crate::domain::formats::rasters::read_rgb_png(&seq.join("Left_Image.png")).unwrap();
        let right =
            crate::domain::formats::rasters::read_rgb_png(&seq.join("Right_Image.png")).unwrap();
        let calib = read_rig(
            &seq.join("endoscope_calibration.yaml"),
            left.width,
            left.height,
        )
        .unwrap();
        // The pipeline's rectification (alpha -1), not the CLI's.
        let witness = StereoWitness::new(&calib, &RectifyOptions::default()).unwrap();
        let frame = witness.measure(&left, &right).unwrap();
        let truth = read_depth_exr(&seq.join("ground_truth/depth/keyframe.exr")).unwrap();
        let exact = label_agreement(&frame, LabelGrid::Left(&truth)).unwrap();
        let scan_xyz = read_keyframe_depth(&seq.join("left_depth_map.tiff")).unwrap();
        let scan = label_agreement(&frame, LabelGrid::LeftXyz(&scan_xyz)).unwrap();
        println!("{:?}\nexact {exact:?}\nscan {scan:?}", frame.summary);
        assert!(frame.summary.matches > 500, "{:?}", frame.summary);
        assert!(
            exact.count > 500 && (exact.median_ratio - 1.0).abs() < 0.005,
            "{exact:?}"
        );
        let verdict = check_calibration(
            &frame,
            ScanEvidence::Scan(Some(&scan)),
            &CalibrationThresholds::default(),
        );
        assert!(verdict.passed, "{verdict:?}");
        let mut scaled = truth.clone();
        scaled.data.iter_mut().for_each(|z| *z *= 1.03);
        let a = label_agreement(&frame, LabelGrid::Left(&scaled)).unwrap();
        println!("label x 1.03: {a:?}");
        // Within 3 standard errors plus the stereo's own bias bound (0.5 %).
        assert!(
            (a.median_ratio - 1.03).abs() < 3.0 * a.median_ratio_se + 0.005,
            "{a:?}"
        );
        assert!(a.median_ratio - 3.0 * a.median_ratio_se > 1.015, "{a:?}");
    }
}
