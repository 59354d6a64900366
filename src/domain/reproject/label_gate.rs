//! The release's label gate: every registered frame's corrected (and, as a
//! fallback, kinematic) label scored photometrically ([`score_labels`],
//! `label_quality`'s ZNCC), the paired comparison of corrected against
//! original scores ([`compare_labels`]), the refusal of a sequence whose
//! corrected labels are clearly worse ([`refusal_reason`]), and the record
//! of it all, `SEQ/label_quality.json`. Which single frames are dropped is
//! [`super::build`]'s (it follows the stage's options); what `explain` says
//! of the outcome is [`describe_labels`].

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use crate::domain::core::types::{FrameIndex, RgbImage, XyzImage};
use crate::domain::dataset::scared::FrameData;
use crate::domain::formats::rasters::read_rgb_png;
use crate::domain::reproject::label_quality::{
    ComparisonParams, LabelScorer, PairedComparison, ScoreParams,
};
use crate::domain::reproject::original_labels::OriginalLabels;
use crate::domain::reproject::release::{FrameLog, LabelQuality};
use crate::domain::scale::recover::MetricPoses;

/// `SEQ/label_quality.json`: every scored frame, the paired comparison and
/// the decision.
#[derive(Serialize)]
pub(super) struct LabelQualityRecord {
    decision: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
    original_labels: OriginalLabels,
    comparison: Option<PairedComparison>,
    frames: Vec<FrameLabelQuality>,
}

impl LabelQualityRecord {
    pub(super) fn new(
        quality: &BTreeMap<FrameIndex, LabelQuality>,
        dropped: &[(FrameIndex, String)],
        refusal: &Option<String>,
        original: &OriginalLabels,
        comparison: &Option<PairedComparison>,
    ) -> Self {
        let decision = if refusal.is_some() {
            "refused"
        } else {
            "published"
        };
        LabelQualityRecord {
            decision: decision.to_string(),
            reason: refusal.clone(),
            original_labels: original.clone(),
            comparison: comparison.clone(),
            frames: quality
                .iter()
                .map(|(f, q)| FrameLabelQuality {
                    frame: *f,
                    corrected: q.corrected,
                    original: q.original,
                    excluded: dropped.iter().find(|(d, _)| d == f).map(|(_, r)| r.clone()),
                })
                .collect(),
        }
    }
}

#[derive(Serialize)]
struct FrameLabelQuality {
    frame: FrameIndex,
    corrected: Option<f64>,
    original: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    excluded: Option<String>,
}

/// What the labels of a sequence are made of.
pub struct Labels<'a> {
    /// The extracted frames (only these are scored).
    pub frames: &'a [FrameIndex],
    pub kf_xyz: &'a XyzImage,
    pub poses: &'a MetricPoses,
    pub kinematic: &'a BTreeMap<FrameIndex, FrameData>,
    pub k: &'a PinholeIntrinsics,
}

/// The photometric score of every registered frame's corrected label and,
/// with `kinematic_original`, of its kinematic reprojection (the keyframe
/// image warped through the label's depth and pose into the frame,
/// compared by local ZNCC), to 4 decimals.
pub fn score_labels(
    labels: &Labels,
    kf_image: &RgbImage,
    params: &ScoreParams,
    kinematic_original: bool,
    frame_image: &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
) -> anyhow::Result<BTreeMap<FrameIndex, LabelQuality>> {
    let Some(scorer) = LabelScorer::new(kf_image, labels.kf_xyz, params) else {
        return Ok(BTreeMap::new());
    };
    let frames: Vec<(FrameIndex, PathBuf)> = labels
        .poses
        .frames
        .keys()
        .filter(|f| labels.frames.contains(f))
        .map(|f| Ok((*f, frame_image(*f)?)))
        .collect::<anyhow::Result<_>>()?;
    use rayon::prelude::*;
    let scored: Vec<(FrameIndex, LabelQuality)> = frames
        .par_iter()
        .map(|(f, path)| {
            let img = read_rgb_png(path)?;
            let score = |pose: Option<&Rigid3>| {
                pose.and_then(|p| scorer.score(&img, p, labels.k))
                    .map(|s| (s.zncc * 1e4).round() / 1e4)
            };
            let q = LabelQuality {
                corrected: score(labels.poses.frames.get(f).map(|p| &p.frame_from_kf)),
                original: score(
                    labels
                        .kinematic
                        .get(f)
                        .filter(|_| kinematic_original)
                        .map(|d| &d.frame_from_kf),
                ),
            };
            Ok((*f, q))
        })
        .collect::<anyhow::Result<_>>()?;
    Ok(scored.into_iter().collect())
}

/// The paired comparison over the frames scored both ways.
pub fn compare_labels(
    q: &BTreeMap<FrameIndex, LabelQuality>,
    params: &ComparisonParams,
) -> Option<PairedComparison> {
    let pairs: Vec<(f64, f64)> = q
        .values()
        .filter_map(|q| Some((q.corrected?, q.original?)))
        .collect();
    PairedComparison::of(&pairs, params)
}

/// The refusal of labels clearly worse than the original ones, with the
/// figures; `evidence` is where the scores are published.
pub fn refusal_reason(c: &PairedComparison, evidence: &Path) -> String {
    format!(
        "corrected labels are photometrically worse than the original ones: median per-frame difference of the label score {:.4}, {:.0} % interval [{:.4}, {:.4}] below -{} (local ZNCC, 1 = perfect; medians {:.4} vs {:.4}), worse on {} of {} frames; see {}",
        c.median_difference,
        c.confidence * 100.0,
        c.interval[0],
        c.interval[1],
        c.margin,
        c.corrected_median,
        c.original_median,
        c.worse_frames,
        c.frames,
        evidence.display()
    )
}

/// What `explain` says about a release's labels: the original labels'
/// source (and its distance from the kinematic reprojection), the paired
/// comparison and the frames it excluded.
pub fn describe_labels(log: &FrameLog) -> Vec<String> {
    let mut lines = Vec::new();
    if let Some(o) = &log.original_labels {
        let from = o
            .from
            .as_deref()
            .map(|f| format!(" ({f})"))
            .unwrap_or_default();
        lines.push(format!(
            "original labels: {}{from}, {} frames: {}",
            o.source.name(),
            o.frames,
            o.because
        ));
        if let Some(k) = &o.kinematic_vs_shipped {
            lines.push(k.describe());
        }
    }
    if let Some(c) = &log.label_comparison {
        lines.push(format!(
            "label score corrected - original: median {:.4}, {:.0} % interval [{:.4}, {:.4}] over {} frames (refused only below -{})",
            c.median_difference,
            c.confidence * 100.0,
            c.interval[0],
            c.interval[1],
            c.frames,
            c.margin
        ));
    }
    let worse = log
        .excluded()
        .iter()
        .filter(|(_, r)| r.starts_with("label_worse_than_original"))
        .count();
    if worse > 0 {
        lines.push(format!(
            "{worse} frames excluded: corrected label clearly worse than the original"
        ));
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::reproject::build::SequenceLayout;
    use crate::domain::test_support::label_scores as quality;

    #[test]
    fn the_refusal_names_the_interval_and_the_evidence() {
        let evidence = SequenceLayout::new(Path::new("dataset_2/keyframe_1")).label_quality();
        let q = quality(&[(Some(0.5), Some(0.9)); 6]);
        let c = compare_labels(&q, &ComparisonParams::default()).unwrap();
        assert!(c.corrected_is_worse, "{c:?}");
        let r = refusal_reason(&c, &evidence);
        assert!(r.contains("difference of the label score -0.4000"), "{r}");
        assert!(
            r.contains("95 % interval [-0.4000, -0.4000] below -0.02"),
            "{r}"
        );
        assert!(r.contains("worse on 6 of 6 frames"), "{r}");
        assert!(r.contains("dataset_2/keyframe_1/label_quality.json"), "{r}");
        // Nothing scored both ways: no evidence either way.
        assert!(
            compare_labels(&quality(&[(Some(0.1), None)]), &ComparisonParams::default()).is_none()
        );
    }
}
