//! Every published frame's labels against the frame's own stereo depth
//! (issue 24): the frame's calibrated pair is witnessed
//! (`domain::witness`: Bouguet rectification, Shi-Tomasi corners, ZNCC
//! matching with uniqueness and left-right checks, Lucas-Kanade sub-pixel,
//! Z = f B / d; Shi and Tomasi, CVPR 1994; Lucas and Kanade, IJCAI 1981;
//! Hartley and Zisserman, Multiple View Geometry, ch. 11), and the median
//! and robust spread of label / stereo over its matches are recorded for
//! the corrected and the original label (`frame_log.json`,
//! `stereo_agreement`).
//!
//! The stereo depth shares nothing with the structured-light scan or with
//! COLMAP, so it sees what the photometric score cannot: a label whose
//! shape is right and whose scale is off by a few percent. With `exclude`
//! (on by default) a frame whose corrected label / stereo depth is outside
//! `[exp(-m), exp(m)]` is left out of the release, reason
//! `stereo_disagreement` with its figures. The bound `m` and its margins on
//! both sides are measured (`examples/stereo_agreement_sweep`,
//! docs/GUIDE.md "The stereo witness").

use std::path::PathBuf;

use anyhow::Context;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3, StereoCalibration};
use crate::domain::core::types::{FrameIndex, XyzImage};
use crate::domain::formats::rasters::{read_rgb_png, read_xyz_tiff};
use crate::domain::reproject::reprojector::Reprojector;
use crate::domain::stereo::rectify::RectifyOptions;
use crate::domain::witness::{Agreement, LabelGrid, StereoWitness, label_agreement};

/// The `reproject` stage's `stereo_agreement` param (its fields are the keys).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StereoAgreementParams {
    /// Witness every registered frame's pair and record the agreement
    /// (off: nothing measured, nothing excluded for it).
    pub measure: bool,
    /// Exclude a frame whose corrected label disagrees beyond the bound.
    pub exclude: bool,
    /// The bound on |ln(corrected label / stereo depth)| (module doc).
    pub max_abs_log_ratio: f64,
    /// Fewer matches with a label sample than this and the frame cannot
    /// testify: its figures are recorded, it is not excluded for them.
    pub min_samples: usize,
}

/// The measured default bound: 1.5 % (|ln r| <= ln 1.015). docs/GUIDE.md
/// "The stereo witness" has the sweep and the margins on both sides.
pub const DEFAULT_MAX_RATIO: f64 = 1.015;

impl Default for StereoAgreementParams {
    fn default() -> Self {
        StereoAgreementParams {
            measure: true,
            exclude: true,
            max_abs_log_ratio: DEFAULT_MAX_RATIO.ln(),
            min_samples: 50,
        }
    }
}

/// One frame's figures in `frame_log.json` (`stereo_agreement`), to 6
/// decimals.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameStereo {
    pub frame: FrameIndex,
    /// Corners detected and matched in the rectified pair.
    pub corners: usize,
    pub matches: usize,
    /// Median |y_right - y_left| of the matches (px).
    pub median_abs_dy_px: Option<f64>,
    /// Corrected label / stereo depth; `None` without a sample.
    pub corrected: Option<Agreement>,
    /// Original label / stereo depth; `None` without a sample.
    pub original: Option<Agreement>,
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

fn rounded(a: Agreement) -> Agreement {
    Agreement {
        count: a.count,
        median_ratio: round6(a.median_ratio),
        log_spread: round6(a.log_spread),
        median_ratio_se: round6(a.median_ratio_se),
    }
}

/// Where a frame's original label is.
#[derive(Clone, Copy, Debug)]
pub enum OriginalLabel<'a> {
    /// The keyframe depth through this (kinematic) pose, on the pinhole grid.
    Reprojected(&'a Rigid3),
    /// SCARED's shipped scene points as written to `original/` (XYZ on the
    /// raw image's pixels, invalid = 0).
    Shipped,
    None,
}

/// What the frames' labels and pairs are.
pub struct StereoFrames<'a> {
    pub calibration: &'a StereoCalibration,
    pub reprojector: &'a Reprojector,
    /// The grid the labels are projected on.
    pub intrinsics: &'a PinholeIntrinsics,
    /// Each frame: its corrected pose, its original label, its left and
    /// right images, and (shipped originals) the written scene points.
    pub frames: Vec<FrameSources<'a>>,
}

pub struct FrameSources<'a> {
    pub frame: FrameIndex,
    pub corrected: &'a Rigid3,
    pub original: OriginalLabel<'a>,
    pub left: PathBuf,
    pub right: PathBuf,
    pub shipped_points: Option<PathBuf>,
}

/// Witnesses every frame's pair (in parallel, each frame on its own) and
/// compares its labels with its stereo depth; sorted by frame.
pub fn measure_frames(src: &StereoFrames) -> anyhow::Result<Vec<FrameStereo>> {
    let witness = StereoWitness::new(src.calibration, &RectifyOptions::default())
        .context("the stereo witness cannot use the sequence's calibration")?;
    let k = src.intrinsics;
    let mut out: Vec<FrameStereo> = src
        .frames
        .par_iter()
        .map(|f| -> anyhow::Result<FrameStereo> {
            let left = read_rgb_png(&f.left)?;
            let right = read_rgb_png(&f.right)?;
            let frame = witness
                .measure(&left, &right)
                .with_context(|| format!("witnessing {}", f.left.display()))?;
            let corrected = src.reprojector.reproject(f.corrected, k);
            let corrected = label_agreement(&frame, LabelGrid::Pinhole(&corrected.depth, k));
            let original = match (f.original, &f.shipped_points) {
                (OriginalLabel::Reprojected(pose), _) => {
                    let r = src.reprojector.reproject(pose, k);
                    label_agreement(&frame, LabelGrid::Pinhole(&r.depth, k))
                }
                (OriginalLabel::Shipped, Some(path)) => {
                    let xyz: XyzImage = read_xyz_tiff(path)?;
                    label_agreement(&frame, LabelGrid::LeftXyz(&xyz))
                }
                _ => None,
            };
            Ok(FrameStereo {
                frame: f.frame,
                corners: frame.summary.corners,
                matches: frame.summary.matches,
                median_abs_dy_px: frame.summary.median_abs_dy.map(round6),
                corrected: corrected.map(rounded),
                original: original.map(rounded),
            })
        })
        .collect::<anyhow::Result<_>>()?;
    out.sort_by_key(|s| s.frame);
    Ok(out)
}

/// Why a frame is excluded for its stereo agreement, if it is: its
/// corrected label testifies (at least `min_samples`) and its ratio is
/// outside the bound.
pub fn disagreement(s: &FrameStereo, p: &StereoAgreementParams) -> Option<String> {
    let a = s.corrected?;
    if !p.exclude || a.count < p.min_samples || a.abs_log_ratio() <= p.max_abs_log_ratio {
        return None;
    }
    Some(format!(
        "stereo_disagreement: corrected label / stereo depth {:.4} +- {:.4} (spread {:.1} %, {} \
         samples) outside [{:.4}, {:.4}]",
        a.median_ratio,
        a.median_ratio_se,
        100.0 * a.log_spread,
        a.count,
        (-p.max_abs_log_ratio).exp(),
        p.max_abs_log_ratio.exp()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::dataset::scared::read_keyframe_depth;
    use crate::domain::formats::opencv_yaml::read_calibration;
    use crate::domain::reproject::reprojector::ReprojectParams;
    use crate::domain::synth::{SynthConfig, generate};

    /// A synthetic keyframe (dataset 8, 320 x 256, SCARED-like scan error
    /// and sensor noise) as a frame: its label the scan reprojected through
    /// the identity pose, as the release would publish it. That label agrees
    /// with the pair's stereo depth within the bound and is kept; the same
    /// label scaled by 3 % (the scan's points times 1.03) is excluded, its
    /// ratio read back as about 1.03. The original label (here the same
    /// reprojection) is recorded too.
    #[test]
    fn a_label_scaled_by_three_percent_is_excluded_and_the_true_one_kept() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            seed: 5,
            datasets: vec![8],
            keyframes: 1,
            frames: 2,
            ..SynthConfig::default()
        };
        generate(&cfg, &dir.path().join("d")).unwrap();
        let seq = dir.path().join("d/dataset_8/keyframe_1");
        let (w, h) = (320, 256);
        let calib = read_calibration(&seq.join("endoscope_calibration.yaml"), w, h).unwrap();
        let scan = read_keyframe_depth(&seq.join("left_depth_map.tiff")).unwrap();
        let mut scaled = scan.clone();
        scaled.data.iter_mut().for_each(|p| p.iter_mut().for_each(|c| *c *= 1.03));
        let identity = Rigid3::identity();
        let p = StereoAgreementParams::default();
        let mut ratios = Vec::new();
        for (points, should_exclude) in [(&scan, false), (&scaled, true)] {
            let reprojector = Reprojector::new(points, ReprojectParams::default()).unwrap();
            let src = StereoFrames {
                calibration: &calib,
                reprojector: &reprojector,
                intrinsics: &calib.left,
                frames: vec![FrameSources {
                    frame: FrameIndex(0),
                    corrected: &identity,
                    original: OriginalLabel::Reprojected(&identity),
                    left: seq.join("Left_Image.png"),
                    right: seq.join("Right_Image.png"),
                    shipped_points: None,
                }],
            };
            let s = measure_frames(&src).unwrap();
            println!("{s:?}");
            let c = s[0].corrected.unwrap();
            assert!(c.count > 300, "{c:?}");
            assert_eq!(s[0].original, s[0].corrected);
            assert_eq!(disagreement(&s[0], &p).is_some(), should_exclude, "{c:?}");
            ratios.push(c.median_ratio);
        }
        assert!((ratios[0] - 1.0).abs() < 0.01, "{ratios:?}");
        assert!((ratios[1] / ratios[0] - 1.03).abs() < 0.002, "{ratios:?}");
    }

    fn frame(ratio: f64, count: usize) -> FrameStereo {
        FrameStereo {
            frame: FrameIndex(3),
            corners: 900,
            matches: 800,
            median_abs_dy_px: Some(0.1),
            corrected: Some(Agreement {
                count,
                median_ratio: ratio,
                log_spread: 0.01,
                median_ratio_se: 0.0005,
            }),
            original: None,
        }
    }

    /// Either direction beyond the bound is excluded with its figures; a
    /// frame within it, one with too few samples, or with `exclude` off is
    /// kept. A label scaled by 3 % is beyond the default bound.
    #[test]
    fn a_frame_is_excluded_beyond_the_bound_in_either_direction() {
        let p = StereoAgreementParams::default();
        for r in [1.03, 1.0 / 1.03, 1.016] {
            let why = disagreement(&frame(r, 800), &p).unwrap();
            assert!(why.starts_with("stereo_disagreement: corrected label / stereo depth"));
            assert!(why.contains("800 samples") && why.contains("[0.9852, 1.0150]"), "{why}");
        }
        for r in [1.0, 1.014, 1.0 / 1.014] {
            assert_eq!(disagreement(&frame(r, 800), &p), None, "{r}");
        }
        assert_eq!(disagreement(&frame(1.03, 49), &p), None);
        let off = StereoAgreementParams {
            exclude: false,
            ..p
        };
        assert_eq!(disagreement(&frame(1.03, 800), &off), None);
    }
}
