//! The calibration check: does a rig's calibration row-align its own
//! images, and does it give the scan's scale?
//!
//! Two independent symptoms of a calibration that does not describe the
//! rig that took the images (issue 24: a public dataset-4 calibration is
//! about 1 degree and 1 mm off the others):
//! - **rows**: Bouguet rectification with a wrong R or T leaves matching
//!   points on different rows. A rotation about the baseline shifts every
//!   row by about f theta (19 px per degree at SCARED's 1280 x 1024), one
//!   about the optical axis by theta (x - cx), a wrong T_y by d T_y / B. The
//!   test is on the median |dy| of the matches.
//! - **scale**: a wrong baseline length, or a rotation about the vertical
//!   axis (a disparity offset of f theta), scales or warps Z = f B / d; the
//!   structured-light scan of the keyframe, when there is one, must then
//!   disagree with the stereo depth. The test is on |ln(scan / stereo)|.
//!
//! Both limits come from measurements (the real dataset-8 pair with its own
//! and with a perturbed calibration, healthy and perturbed synthetic
//! sequences over seeds): `docs/witness.md` has the table and the margins.
//! The dy limit is stated for SCARED's 1280 px width and scales with the
//! image width (dy from a rotation scales with the focal length, which
//! scales with the width).

use super::{Agreement, LabelGrid, StereoWitness, WitnessError, WitnessFrame, label_agreement};
use crate::domain::core::geometry::StereoCalibration;
use crate::domain::core::types::{RgbImage, XyzImage};
use crate::domain::stereo::rectify::RectifyOptions;
use serde::{Deserialize, Serialize};

/// SCARED's image width, at which [`CalibrationThresholds`]' dy limit is stated.
pub const SCARED_WIDTH: f64 = 1280.0;

/// The check's limits (the `keyframe` stage's `calibration_check` param:
/// its fields are the keys).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationThresholds {
    /// Fewer matches than this and the check fails: the pair cannot testify
    /// (too little texture, or rows so far off that nothing matched).
    pub min_matches: usize,
    /// Largest median |dy| (px at 1280 px width, scaled with the width).
    pub max_median_abs_dy_px: f64,
    /// Largest |ln(scan / stereo)| of the median ratio (ln 1.05: 5 %).
    pub max_abs_log_ratio: f64,
    /// Fewer scan samples than this and the scale test fails.
    pub min_scan_samples: usize,
}

impl Default for CalibrationThresholds {
    /// The measured defaults (`docs/witness.md`): median |dy| at most 1.5 px
    /// at 1280 px width and the scan within 5 % of the stereo scale, on at
    /// least 50 matches and 50 scan samples.
    /// - 1.5 px sits between the real dataset-8 pair's genuine 0.98 px (its
    ///   calibration is one the paper used: it must pass, at 0.66 of the
    ///   limit) and the least that the dataset-4-like perturbation left on
    ///   that pair over 40 random rotation axes (2.41 px, 1.6 x the limit).
    ///   Healthy synthetic keyframes stay under 0.14 px (at 1280).
    /// - 5 %: healthy synthetic scans (SCARED-like bias and noise) agree to
    ///   0.9 % at worst over 30 keyframes; the perturbed ones that the dy
    ///   test lets through are 13 % off or more. Real scan-versus-stereo
    ///   agreement is looser than synthetic (the SCARED-C paper's
    ///   FoundationStereo-versus-scan AbsRel is 1-3.5 %), hence the room.
    /// - 50: below that a median is a handful of points; a healthy frame
    ///   gives 700-1,000 matches at both sizes.
    fn default() -> Self {
        CalibrationThresholds {
            min_matches: 50,
            max_median_abs_dy_px: 1.5,
            max_abs_log_ratio: 1.05f64.ln(),
            min_scan_samples: 50,
        }
    }
}

impl CalibrationThresholds {
    /// The dy limit for an image `width` px wide.
    pub fn dy_limit_px(&self, width: u32) -> f64 {
        self.max_median_abs_dy_px * width as f64 / SCARED_WIDTH
    }
}

/// The check's outcome, with the figures it was decided on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationVerdict {
    pub passed: bool,
    /// The dy limit applied at this image size (px).
    pub dy_limit_px: f64,
    /// The scan's ratio limits applied, [exp(-m), exp(m)].
    pub ratio_limits: (f64, f64),
    /// Why it failed, one sentence per failed test, with the figures;
    /// empty when it passed.
    pub reasons: Vec<String>,
}

/// What is known of the scan's scale for the check.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScanEvidence<'a> {
    /// No scan for this pair (a video frame): the scale test is not made.
    None,
    /// A scan, and its agreement with the stereo depth ([`super::label_agreement`]);
    /// `None` when no match had a scan sample, which fails the scale test.
    Scan(Option<&'a Agreement>),
}

/// Checks a rig on one witnessed pair and, when there is one, the agreement
/// of its structured-light scan with the stereo depth.
pub fn check_calibration(
    frame: &WitnessFrame,
    scan: ScanEvidence,
    t: &CalibrationThresholds,
) -> CalibrationVerdict {
    let s = &frame.summary;
    let dy_limit_px = t.dy_limit_px(frame.rig.size.0);
    let mut reasons = Vec::new();
    if s.matches < t.min_matches {
        reasons.push(format!(
            "only {} of {} corners matched (at least {} needed): too little texture, or the \
             calibration leaves the rows so far apart that nothing matched within +-{} px",
            s.matches, s.corners, t.min_matches, frame.params.max_dy
        ));
    } else if let Some(abs_dy) = s.median_abs_dy.filter(|v| *v > dy_limit_px) {
        reasons.push(format!(
            "median |dy| {abs_dy:.2} px exceeds {dy_limit_px:.2} px (median dy {:+.2} px over {} \
             matches): the calibration does not row-align this pair",
            s.median_dy.unwrap_or(f64::NAN),
            s.matches
        ));
    }
    match scan {
        ScanEvidence::None => {}
        ScanEvidence::Scan(a) if a.is_none_or(|a| a.count < t.min_scan_samples) => {
            reasons.push(format!(
                "only {} matches have a scan depth (at least {} needed) to compare scales",
                a.map_or(0, |a| a.count),
                t.min_scan_samples
            ));
        }
        ScanEvidence::Scan(Some(a)) if a.abs_log_ratio() > t.max_abs_log_ratio => {
            reasons.push(format!(
                "scan / stereo depth {:.4} +- {:.4} is outside [{:.4}, {:.4}] ({} samples, \
                 spread {:.1} %): the calibration's scale disagrees with the scan",
                a.median_ratio,
                a.median_ratio_se,
                (-t.max_abs_log_ratio).exp(),
                t.max_abs_log_ratio.exp(),
                a.count,
                100.0 * a.log_spread
            ));
        }
        ScanEvidence::Scan(_) => {}
    }
    CalibrationVerdict {
        passed: reasons.is_empty(),
        dy_limit_px,
        ratio_limits: ((-t.max_abs_log_ratio).exp(), t.max_abs_log_ratio.exp()),
        reasons,
    }
}

/// A sequence's calibration check as the release records it (the
/// keyframe's `keyframe.json`, `calibration_check`): the figures, the
/// limits applied and the verdict, to 6 decimals.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationRecord {
    pub passed: bool,
    pub corners: usize,
    pub matches: usize,
    /// Median y_right - y_left of the rectified matches (px).
    pub median_dy_px: Option<f64>,
    /// Median |dy| (px): what the row test compares with `dy_limit_px`.
    pub median_abs_dy_px: Option<f64>,
    pub dy_limit_px: f64,
    /// Scan / stereo depth over the matches with a scan sample.
    pub scan: Option<Agreement>,
    /// The scan ratio's limits, [exp(-m), exp(m)].
    pub ratio_limits: (f64, f64),
    /// One sentence per failed test, with its figures; empty when passed.
    pub reasons: Vec<String>,
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

impl CalibrationRecord {
    pub fn new(frame: &WitnessFrame, scan: Option<&Agreement>, t: &CalibrationThresholds) -> Self {
        let v = check_calibration(frame, ScanEvidence::Scan(scan), t);
        let s = &frame.summary;
        CalibrationRecord {
            passed: v.passed,
            corners: s.corners,
            matches: s.matches,
            median_dy_px: s.median_dy.map(round6),
            median_abs_dy_px: s.median_abs_dy.map(round6),
            dy_limit_px: round6(v.dy_limit_px),
            scan: scan.map(|a| Agreement {
                count: a.count,
                median_ratio: round6(a.median_ratio),
                log_spread: round6(a.log_spread),
                median_ratio_se: round6(a.median_ratio_se),
            }),
            ratio_limits: (round6(v.ratio_limits.0), round6(v.ratio_limits.1)),
            reasons: v.reasons,
        }
    }

    /// One line for a summary: the figures, and why it failed.
    pub fn describe(&self) -> String {
        let dy = self
            .median_abs_dy_px
            .map_or("-".to_string(), |v| format!("{v:.2}"));
        let scan = self
            .scan
            .as_ref()
            .map_or("no scan samples".to_string(), |a| {
                format!(
                    "scan / stereo {:.4} (spread {:.1} %)",
                    a.median_ratio,
                    100.0 * a.log_spread
                )
            });
        let figures = format!(
            "median |dy| {dy} px (limit {:.2}), {scan}, {} matches",
            self.dy_limit_px, self.matches
        );
        if self.passed {
            format!("passed: {figures}")
        } else {
            format!("FLAGGED: {figures}: {}", self.reasons.join("; "))
        }
    }
}

/// The per-sequence calibration check: the keyframe pair witnessed in the
/// release's rectification (`RectifyOptions::default()`, as the stereo
/// release), its structured-light map (SCARED's `left_depth_map.tiff`, on
/// the raw image's pixels) compared with the stereo depth, both tests made.
pub fn check_keyframe(
    calib: &StereoCalibration,
    left: &RgbImage,
    right: &RgbImage,
    scan: &XyzImage,
    t: &CalibrationThresholds,
) -> Result<CalibrationRecord, WitnessError> {
    let witness = StereoWitness::new(calib, &RectifyOptions::default())?;
    let frame = witness.measure(left, right)?;
    let agreement = label_agreement(&frame, LabelGrid::LeftXyz(scan));
    Ok(CalibrationRecord::new(&frame, agreement.as_ref(), t))
}
