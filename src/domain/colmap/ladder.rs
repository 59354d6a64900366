//! The registration ladder and its quality gate: how scaredc decides, per
//! sequence and from the data alone, which COLMAP configuration to trust,
//! and when to trust none.
//!
//! # Why a ladder
//! No single configuration is right for every sequence. On SCARED-format
//! synthetic data with exact calibration, a short sweep (about 10 mm of
//! travel at about 100 mm) found no initial pair with sequential matching;
//! exhaustive matching with the intrinsics fixed registered every frame but
//! distorted the model (scale-ratio spread 0.498, camera centres 4.05 mm
//! off, worse than the kinematic 1.12 mm); exhaustive matching with focal
//! refinement gave 0.022 mm. On the default sequences refinement does the
//! opposite (2.18 mm). The paper co-registered only 11 of 88 frames of
//! dataset 2 keyframe 1. So the stage tries configurations in order of cost
//! ([`default_ladder`]) until one passes the gate, and records every attempt.
//!
//! Matching is cumulative: every attempt uses the same COLMAP database, and
//! COLMAP's matchers skip image pairs already matched, so a wider attempt
//! only adds pairs and feature extraction runs once.
//!
//! # The gate (no ground truth)
//! What real data has: the keyframe's structured-light depth at the model's
//! sparse points. With the right model the ratios metric / unscaled depth
//! agree (SCARED-C eq. 1) up to the scan's error; a distorted model spreads
//! them. Real scans are noisy (0.45 mm at 65 mm on a public SCARED frame),
//! and the raw spread (p95 - p5) / median grows with that noise: at 0.69 %
//! white noise with a smooth bias of the same size, healthy models reach
//! 0.045, at 1.5 % 0.087, so the old limit of 0.025 refused every healthy
//! real sequence. [`GateParams`] judges evidence that does not grow with
//! the scan's white noise ([`super::evidence`]):
//! - **excess spread** at most `max_excess_spread` (0.15): the ratios'
//!   robust scatter with the white-noise floor, measured on the scan
//!   itself, removed;
//! - **focal drift** at most `max_focal_drift` (1.5 %): a model whose
//!   refined focal length left the calibration;
//! - at least `min_points` (100) usable points and a mean reprojection error
//!   at most `max_mean_reprojection_px` (2 px);
//! - **coverage (soft)**: at least `min_registered_fraction` of the frames.
//!
//! Measured by `examples/gate_sweep` (real COLMAP, 16 frames at 320x256,
//! seeds 1-5, every ladder attempt, 3 scan-noise draws per level; the full
//! table, per case, is in docs/GUIDE.md, "The gate over five seeds"):
//!
//! | models | scan noise 0 / 0.69 % / 1.5 %: excess spread | focal drift | centres (mm) |
//! |---|---|---|---|
//! | healthy, short sweep, specular, occluder (intrinsics fixed) | <= 0.021 / 0.062 / 0.122 | 0 | 0.03-0.24 |
//! | low texture, blur (intrinsics fixed) | 0.010-0.071 / 0.017-0.087 / 0.017-0.118 | 0 | 0.22-0.95 (kinematic 1.5-1.6) |
//! | any case, refined intrinsics | 0.009-0.160 | 0.008-5.2 | passing: 0.06-0.10 |
//!
//! So the limits: 0.15 is 1.2x the worst healthy excess spread at 1.5 %
//! noise (the occluder case, 0.122; 2.4x at SCARED's 0.69 %), and 3.3x
//! below the distorted short-sweep model measured earlier on exact scans
//! (0.498, 4.05 mm off). 1.5 % focal drift refuses every refined model but
//! 6 of 27 short-sweep ones (drift 0.8 %, 0.06-0.10 mm off); the healthy
//! case's smallest refined drift, 1.7 %, is only 1.1x above the limit, a
//! thin margin on that side (those models are refused and a fixed-intrinsics
//! attempt is published instead). What the keyframe cannot tell:
//! low-texture and blurred sweeps give 0.2-1.0 mm models whose evidence
//! overlaps the healthy ones' at real noise; they pass (below the kinematic
//! error), and the label score is what flags their frames.
//!
//! Among the attempts that pass quality, those within `coverage_tolerance`
//! of the most registered frames compete and the lowest excess spread wins
//! (the paper's 11 of 88 frames, if that is all there is). The ladder stops
//! at the first attempt passing quality and coverage (`try_every_attempt`
//! runs them all). If no attempt passes quality, the sequence is refused
//! with every attempt's figures: its video frames are never published (its
//! keyframe is: it needs no pose).

// Checks are negated comparisons (`!(x > 0.0)`, `!(x <= limit)`) so that a
// NaN fails them, which `x <= 0.0` or `x > limit` would let pass.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use serde::{Deserialize, Serialize};

/// The matcher of a ladder step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MatcherChoice {
    Sequential,
    Exhaustive,
    /// Exhaustive while the sequence has at most `exhaustive_max_frames`
    /// frames, else sequential with 3x the overlap and quadratic overlap.
    Wide,
}

/// One step of the ladder: what it changes from the configured params.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Attempt {
    pub name: String,
    pub matcher: Option<MatcherChoice>,
    pub overlap: Option<u32>,
    pub quadratic_overlap: Option<bool>,
    pub refine_focal: Option<bool>,
    pub refine_principal_point: Option<bool>,
    pub init_min_tri_angle: Option<f64>,
    pub init_min_num_inliers: Option<u32>,
}

/// After the configured params: wider matching, then refined intrinsics,
/// then a relaxed initialisation (COLMAP issues #1072 and #2770 lower
/// `init_min_tri_angle` to 2-8 degrees for "no good initial image pair"),
/// then both. Ordered by cost and by how much each departs from the
/// calibration.
pub fn default_ladder() -> Vec<Attempt> {
    let wide = Some(MatcherChoice::Wide);
    vec![
        Attempt {
            name: "wide matching".into(),
            matcher: wide,
            ..Attempt::default()
        },
        Attempt {
            name: "wide matching, refined intrinsics".into(),
            matcher: wide,
            refine_focal: Some(true),
            refine_principal_point: Some(true),
            ..Attempt::default()
        },
        Attempt {
            name: "wide matching, relaxed initialisation".into(),
            matcher: wide,
            init_min_tri_angle: Some(4.0),
            init_min_num_inliers: Some(50),
            ..Attempt::default()
        },
        Attempt {
            name: "wide matching, relaxed initialisation, refined intrinsics".into(),
            matcher: wide,
            refine_focal: Some(true),
            refine_principal_point: Some(true),
            init_min_tri_angle: Some(4.0),
            init_min_num_inliers: Some(50),
            ..Attempt::default()
        },
    ]
}

/// The quality gate (see the module docs for the figures behind the defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GateParams {
    /// The ratios' spread with the scan's white noise removed
    /// ([`super::evidence`]: `excess_spread`) at most this.
    pub max_excess_spread: f64,
    /// The model's keyframe focal length at most this far from the
    /// calibration's, relative.
    pub max_focal_drift: f64,
    pub min_points: usize,
    pub max_mean_reprojection_px: f64,
    pub min_registered_fraction: f64,
    /// Among the attempts that pass quality, those registering at least
    /// (1 - this) of the most registered frames compete on accuracy (the
    /// lowest excess spread wins).
    pub coverage_tolerance: f64,
    /// The point filters of the scale recovery (its limits are not used
    /// here): the gate judges the points the `scale` stage will use, and
    /// that stage checks that its filters are these.
    pub points: crate::domain::scale::recover::ScaleParams,
    /// Replaced by `max_excess_spread`: the raw spread grows with the
    /// scan's noise. Kept only to say so when a pipeline sets it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_spread: Option<f64>,
}

impl Default for GateParams {
    fn default() -> Self {
        GateParams {
            max_excess_spread: 0.15,
            max_focal_drift: 0.015,
            min_points: 100,
            max_mean_reprojection_px: 2.0,
            min_registered_fraction: 0.8,
            coverage_tolerance: 0.05,
            points: crate::domain::scale::recover::ScaleParams::default(),
            max_spread: None,
        }
    }
}

impl GateParams {
    pub fn validate(&self) -> Result<(), String> {
        if self.max_spread.is_some() {
            return Err(
                "gate.max_spread was replaced by gate.max_excess_spread (the spread \
                 with the keyframe scan's own white noise removed; the raw spread grows \
                 with the scan's noise and refused healthy sequences): see docs/GUIDE.md, \
                 section 8"
                    .into(),
            );
        }
        if !(self.max_excess_spread > 0.0) {
            return Err("gate.max_excess_spread must be positive".into());
        }
        if !(self.max_focal_drift >= 0.0) {
            return Err("gate.max_focal_drift must not be negative".into());
        }
        if !(self.max_mean_reprojection_px > 0.0) {
            return Err("gate.max_mean_reprojection_px must be positive".into());
        }
        if !(0.0..=1.0).contains(&self.min_registered_fraction) {
            return Err("gate.min_registered_fraction must be in [0, 1]".into());
        }
        if !(0.0..1.0).contains(&self.coverage_tolerance) {
            return Err("gate.coverage_tolerance must be in [0, 1)".into());
        }
        self.points
            .validate()
            .map_err(|e| format!("gate.points: {e}"))
    }
}

/// What the gate looks at, for one attempt that produced a model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AttemptFigures {
    pub registered: usize,
    pub frames: usize,
    /// Usable keyframe points of the scale recovery.
    pub scale_points: usize,
    /// (p95 - p5) / median of the ratios; `None` without usable points.
    pub scale_spread: Option<f64>,
    pub scale: Option<f64>,
    pub mean_reprojection_px: f64,
    /// The noise-aware figures ([`super::evidence`]).
    #[serde(default)]
    pub evidence: super::evidence::KeyframeEvidence,
}

/// The gate's verdict on one attempt.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GateVerdict {
    pub quality: bool,
    pub coverage: bool,
    /// Each failed criterion with its figures.
    pub reasons: Vec<String>,
}

impl GateParams {
    pub fn judge(&self, f: &AttemptFigures) -> GateVerdict {
        let mut reasons = Vec::new();
        let mut quality = true;
        let e = &f.evidence;
        match (e.excess_spread, e.noise_floor) {
            (Some(x), _) if x <= self.max_excess_spread => {}
            (Some(x), floor) => {
                quality = false;
                reasons.push(format!(
                    "scale-ratio spread {x:.4} beyond the scan's noise (raw {}, noise floor {}) > {} \
                     (the model disagrees with the keyframe depth)",
                    f.scale_spread.map_or("-".into(), |s| format!("{s:.4}")),
                    floor.map_or("-".into(), |n| format!("{n:.4}")),
                    self.max_excess_spread
                ));
            }
            (None, _) => {
                quality = false;
                reasons.push("no usable keyframe point for the scale".into());
            }
        }
        if let Some(d) = e.focal_drift.filter(|d| !(*d <= self.max_focal_drift)) {
            quality = false;
            reasons.push(format!(
                "focal length {:.1} % from the calibration > {:.1} % (refined intrinsics drifted)",
                100.0 * d,
                100.0 * self.max_focal_drift
            ));
        }
        if f.scale_points < self.min_points {
            quality = false;
            reasons.push(format!(
                "{} usable keyframe points < {}",
                f.scale_points, self.min_points
            ));
        }
        if !(f.mean_reprojection_px <= self.max_mean_reprojection_px) {
            quality = false;
            reasons.push(format!(
                "mean reprojection error {:.3} px > {}",
                f.mean_reprojection_px, self.max_mean_reprojection_px
            ));
        }
        let fraction = f.registered as f64 / f.frames.max(1) as f64;
        let coverage = fraction >= self.min_registered_fraction;
        if !coverage {
            reasons.push(format!(
                "registered {} of {} frames ({:.0} % < {:.0} %)",
                f.registered,
                f.frames,
                100.0 * fraction,
                100.0 * self.min_registered_fraction
            ));
        }
        GateVerdict {
            quality,
            coverage,
            reasons,
        }
    }
}

/// What happened to one attempt.
// A handful per sequence: boxing the figures would save nothing worth the
// indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "outcome", rename_all = "snake_case")]
pub enum AttemptOutcome {
    /// COLMAP produced no usable model (its error).
    Failed { reason: String },
    /// A model, measured and judged.
    Judged {
        figures: AttemptFigures,
        verdict: GateVerdict,
    },
}

/// Index of the winning attempt, or `None` when no attempt passes
/// quality. Among the quality passes, those registering at least (1 -
/// `coverage_tolerance`) of the most registered frames compete, and the
/// lowest excess spread wins (the earliest on ties): more frames only
/// when they are clearly more, else the more accurate model.
pub(super) fn choose(outcomes: &[AttemptOutcome], coverage_tolerance: f64) -> Option<usize> {
    let passing: Vec<(usize, &AttemptFigures)> = (outcomes.iter().enumerate())
        .filter_map(|(i, o)| match o {
            AttemptOutcome::Judged { figures, verdict } if verdict.quality => Some((i, figures)),
            _ => None,
        })
        .collect();
    let most = passing.iter().map(|(_, f)| f.registered).max()?;
    let floor = (1.0 - coverage_tolerance) * most as f64;
    let spread = |f: &AttemptFigures| f.evidence.excess_spread.unwrap_or(f64::INFINITY);
    (passing.iter())
        .filter(|(_, f)| f.registered as f64 >= floor)
        .min_by(|a, b| spread(a.1).total_cmp(&spread(b.1)).then(a.0.cmp(&b.0)))
        .map(|(i, _)| *i)
}

/// Whether to go on after `outcome`: only a full pass stops the ladder.
pub fn passed(outcome: &AttemptOutcome) -> bool {
    matches!(outcome, AttemptOutcome::Judged { verdict, .. } if verdict.quality && verdict.coverage)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::colmap::evidence::KeyframeEvidence;

    /// An attempt's figures: `excess` spread, focal drift and points.
    fn figures(registered: usize, excess: f64, drift: f64, points: usize) -> AttemptFigures {
        AttemptFigures {
            registered,
            frames: 30,
            scale_points: points,
            scale_spread: Some(excess + 0.01),
            scale: Some(1.0),
            mean_reprojection_px: 0.5,
            evidence: KeyframeEvidence {
                points,
                excess_spread: Some(excess),
                noise_floor: Some(0.0046),
                focal_drift: Some(drift),
                ..KeyframeEvidence::default()
            },
        }
    }

    fn judged(g: &GateParams, registered: usize, excess: f64) -> AttemptOutcome {
        let f = figures(registered, excess, 0.0, 500);
        AttemptOutcome::Judged {
            verdict: g.judge(&f),
            figures: f,
        }
    }

    /// Figures of `examples/gate_sweep` (module docs): healthy models at
    /// 1.5 % scan noise reach an excess spread of 0.075-0.08, and must pass;
    /// the distorted short-sweep model (0.498) and refined intrinsics that
    /// drifted 4.7-23 % must not.
    #[test]
    fn healthy_models_on_noisy_scans_pass_and_distorted_or_drifted_ones_do_not() {
        let g = GateParams::default();
        for healthy in [0.009, 0.038, 0.080] {
            let v = g.judge(&figures(30, healthy, 0.0, 1000));
            assert!(v.quality, "{healthy}: {:?}", v.reasons);
        }
        let v = g.judge(&figures(30, 0.498, 0.0, 1000));
        assert!(!v.quality);
        assert!(
            v.reasons[0].contains("0.4980 beyond the scan's noise"),
            "{:?}",
            v.reasons
        );
        let v = g.judge(&figures(30, 0.02, 0.047, 1000));
        assert!(!v.quality);
        assert!(
            v.reasons[0].contains("focal length 4.7 %"),
            "{:?}",
            v.reasons
        );
        // Blur's 54 points are too few, whatever the spread.
        assert!(!g.judge(&figures(30, 0.02, 0.0, 54)).quality);
    }

    #[test]
    fn the_old_max_spread_param_is_refused_with_its_replacement() {
        let g = GateParams {
            max_spread: Some(0.025),
            ..GateParams::default()
        };
        assert!(g.validate().unwrap_err().contains("max_excess_spread"));
        assert!(GateParams::default().validate().is_ok());
    }

    #[test]
    fn the_most_accurate_pass_wins_within_the_coverage_tolerance() {
        let g = GateParams::default();
        let failed = AttemptOutcome::Failed {
            reason: "no good initial image pair".into(),
        };
        let distorted = judged(&g, 30, 0.5);
        let good = judged(&g, 30, 0.03);
        let better = judged(&g, 29, 0.01);
        assert_eq!(
            choose(&[failed.clone(), distorted.clone(), good.clone()], 0.05),
            Some(2)
        );
        assert!(!passed(&distorted) && passed(&good));
        // 29 of 30 frames is within 5 % of 30: the more accurate one wins.
        assert_eq!(choose(&[good.clone(), better.clone()], 0.05), Some(1));
        // Without a tolerance, the frame count decides.
        assert_eq!(choose(&[good.clone(), better], 0.0), Some(0));
        // 11 and 20 of 30 frames, both accurate: the one with clearly more frames.
        let few = judged(&g, 11, 0.01);
        let more = judged(&g, 20, 0.03);
        assert_eq!(choose(&[few.clone(), more.clone(), few], 0.05), Some(1));
        assert!(!passed(&more));
        // Nothing accurate: refused.
        assert_eq!(choose(&[failed, distorted], 0.05), None);
    }
}
