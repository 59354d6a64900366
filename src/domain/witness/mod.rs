//! The stereo witness: sparse metric depth from one calibrated SCARED pair,
//! independent of the structured-light scan and of COLMAP (issue 24).
//!
//! Every SCARED frame is a calibrated stereo pair. Rectified with its
//! calibration (Bouguet, [`crate::domain::rectify`]), a healthy pair has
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
pub mod refine;
pub mod robust;
pub mod zncc;

use std::path::Path;

pub use agreement::{Agreement, LabelGrid, label_agreement};
pub use check::{CalibrationThresholds, CalibrationVerdict, ScanEvidence, check_calibration};
pub use matcher::{RejectCounts, WitnessParams};

use crate::domain::format_error::FormatError;
use crate::domain::geometry::{Distortion, PinholeIntrinsics, StereoCalibration};
use crate::domain::luma::grey_from_rgb;
use crate::domain::rectify::{
    PixelRect, RectifyError, RectifyOptions, StereoRectifier, remap_bilinear,
};
use crate::domain::types::{GreyImage, RgbImage};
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
        Ok(crate::domain::scared::read_frame_data(path, width, height)?.calibration)
    } else {
        crate::domain::opencv_yaml::read_calibration(path, width, height)
    }
}
