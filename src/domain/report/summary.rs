//! The release summary (`summary.{md,json}`): per sequence the registered /
//! total frames, the scale and its diagnostics and, with ground truth, the
//! reprojected depth's accuracy against the true depth, where the original
//! labels came from (and how far the kinematic reprojection is from SCARED's
//! shipped ones), the corrected-vs-original label comparison; the sequences
//! lacking a result with what they lack and why; the headline stereo rows.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::tables::{TableRow, capitalised, headline_table, models_line};
use crate::domain::eval::Variant;
use crate::domain::reproject::stereo_agreement::StereoReference;
use crate::domain::witness::CalibrationRecord;

/// `summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReleaseSummary {
    pub sequences: Vec<SequenceSummary>,
    /// What the release publishes, over every sequence.
    #[serde(default)]
    pub totals: Totals,
    /// Sequences lacking a result, with what they lack.
    pub incomplete: Vec<Incomplete>,
    /// The headline rows (pooled).
    pub stereo: Vec<TableRow>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceSummary {
    pub sequence: String,
    /// Published video frames (`None`: no reprojection).
    pub frames_registered: Option<usize>,
    /// Published keyframes: 1, or 0 when its keyframe task did not
    /// complete (`None`: the pipeline has no keyframe stage). A sequence
    /// refused for its video still counts its keyframe.
    #[serde(default)]
    pub keyframes: Option<usize>,
    /// Registered plus excluded frames.
    pub frames_total: Option<usize>,
    /// The SCARED-C paper's frames of this sequence (its appendix table,
    /// `domain::split::assign::PAPER_FRAMES`), beside this run's
    /// [`SequenceSummary::published`]; `None` with [`SequenceSummary::paper_note`]
    /// saying why (a synthetic sequence, one the table lacks).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper_frames: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper_note: Option<String>,
    pub scale: Option<ScaleSummary>,
    /// `original` and `corrected` depth maps against the true depth.
    pub depth_vs_true: BTreeMap<Variant, DepthAccuracy>,
    /// The original labels' source, from the frame log.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub original_labels: Option<OriginalLabelsSummary>,
    /// The paired label-score comparison, from the frame log.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label_comparison: Option<LabelComparisonSummary>,
    /// The calibration check of the keyframe pair, from `keyframe.json`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_check: Option<CalibrationRecord>,
    /// The frames' labels against their own stereo depth, from the frame log.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stereo_agreement: Option<StereoAgreementSummary>,
}

/// Label / stereo depth over a sequence's measured frames: the median and
/// range over frames of each frame's median ratio, and the frames excluded
/// for it (`stereo_disagreement`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StereoAgreementSummary {
    pub frames: usize,
    pub corrected_median: Option<f64>,
    pub corrected_range: Option<[f64; 2]>,
    pub original_median: Option<f64>,
    /// Median over frames of each frame's relative spread (corrected).
    pub corrected_spread: Option<f64>,
    /// What each frame's ratio was judged against (the keyframe's scan /
    /// stereo, or a fallback); `None` in a frame log from before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<StereoReference>,
    pub frames_excluded: usize,
}

/// Where a sequence's original labels came from; for SCARED's shipped
/// scene points, how far the kinematic reprojection is from them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OriginalLabelsSummary {
    /// `shipped_scene_points` or `kinematic_reprojection_fallback`.
    pub source: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
    pub frames: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kinematic_vs_shipped_median_abs_dz_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kinematic_vs_shipped_abs_rel: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kinematic_vs_shipped_coverage: Option<f64>,
}

/// The corrected-minus-original label score: median, interval, and the
/// frames excluded as clearly worse.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelComparisonSummary {
    pub frames: usize,
    pub median_difference: f64,
    pub interval: [f64; 2],
    pub corrected_is_worse: bool,
    pub frames_excluded_worse: usize,
}

/// Published frames of the whole release, by kind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Totals {
    pub video_frames: usize,
    pub keyframes: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScaleSummary {
    pub scale: f64,
    pub points_used: usize,
    pub relative_spread: Option<f64>,
    pub bootstrap_std_error: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthAccuracy {
    pub abs_rel: Option<f64>,
    pub delta1: Option<f64>,
    pub pixels: u64,
    pub frames: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Incomplete {
    pub sequence: String,
    pub missing: Vec<String>,
    /// Why: the tasks that failed or refused, with their reasons (empty when
    /// a result is missing because the pipeline has no such task).
    #[serde(default)]
    pub causes: Vec<Cause>,
}

/// A task that failed or refused, as the release summary lists it.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Cause {
    pub task: String,
    /// The stage of `task` (`colmap`, ...).
    pub stage: String,
    /// `failed` or `refused`.
    pub status: String,
    /// The error or refusal, in full.
    pub reason: String,
}

impl Cause {
    /// `colmap failed: <first line>` (the first line trimmed, as the run's
    /// own messages word a reason: `engine::task::first_line`, which the
    /// domain cannot import).
    pub fn line(&self) -> String {
        let first = self.reason.lines().next().unwrap_or("").trim();
        format!("{} {}: {first}", self.stage, self.status)
    }
}

fn opt_num(v: Option<f64>, decimals: usize) -> String {
    v.map(|x| format!("{x:.decimals$}"))
        .unwrap_or_else(|| "–".to_string())
}

impl SequenceSummary {
    /// Frames published, counted as the paper's table counts them: the
    /// video frames, or 1 for a sequence with its keyframe alone.
    pub fn published(&self) -> usize {
        match self.frames_registered {
            Some(n) if n > 0 => n,
            _ => self.keyframes.unwrap_or(0),
        }
    }

    /// The paper's count, or the note in its place.
    pub fn paper_text(&self) -> String {
        match (self.paper_frames, &self.paper_note) {
            (Some(n), _) => n.to_string(),
            (None, Some(note)) => note.clone(),
            (None, None) => "–".to_string(),
        }
    }
}

/// The paper's count of `seq` for the summary: `(frames, note)`. A
/// sequence of a `synthetic` dataset (one that carries its own ground
/// truth, which real SCARED does not) is no SCARED sequence, whatever its name.
pub fn paper_count(
    seq: crate::domain::core::types::SequenceId,
    synthetic: bool,
) -> (Option<usize>, Option<String>) {
    if synthetic {
        return (None, Some("not a SCARED sequence (synthetic)".to_string()));
    }
    match crate::domain::split::assign::paper_frames(seq) {
        Some(n) => (Some(n), None),
        None => (None, Some("not in the paper's table".to_string())),
    }
}

/// `summary.md`: the release summary.
pub fn summary_md(s: &ReleaseSummary, models: &[String]) -> String {
    let truth: Vec<Variant> = [Variant::Original, Variant::Corrected]
        .into_iter()
        .filter(|v| s.sequences.iter().any(|q| q.depth_vs_true.contains_key(v)))
        .collect();
    let mut out = String::from("# SCARED-C release summary\n\n## Sequences\n\n");
    out.push_str("| Sequence | Frames (registered / total) | Keyframe | Published (as the paper counts) | SCARED-C paper | Scale | Points used | Relative spread | Bootstrap s.e. |");
    for v in &truth {
        let _ = write!(
            out,
            " {} Abs. Rel. vs true | {} δ<1.25 (%) vs true |",
            capitalised(*v),
            capitalised(*v)
        );
    }
    out.push_str("\n|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    out.push_str(&"---:|---:|".repeat(truth.len()));
    out.push('\n');
    for q in &s.sequences {
        let frames = match (q.frames_registered, q.frames_total) {
            (Some(r), Some(t)) => format!("{r} / {t}"),
            _ => "–".to_string(),
        };
        let scale = q.scale.as_ref();
        let _ = write!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            q.sequence,
            frames,
            q.keyframes.map_or("–".to_string(), |k| k.to_string()),
            q.published(),
            q.paper_text(),
            opt_num(scale.map(|s| s.scale), 5),
            scale.map_or("–".to_string(), |s| s.points_used.to_string()),
            opt_num(scale.and_then(|s| s.relative_spread), 3),
            opt_num(scale.and_then(|s| s.bootstrap_std_error), 5),
        );
        for v in &truth {
            let d = q.depth_vs_true.get(v);
            let _ = write!(
                out,
                " {} | {} |",
                opt_num(d.and_then(|d| d.abs_rel), 4),
                opt_num(d.and_then(|d| d.delta1).map(|x| 100.0 * x), 2)
            );
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "\nPublished: {} video frames and {} keyframes (a keyframe needs no pose: \
         a sequence refused for its video keeps its keyframe).",
        s.totals.video_frames, s.totals.keyframes
    );
    if !truth.is_empty() {
        out.push_str(
            "\nDepth accuracy vs true: each published depth map against the true depth \
             of its frame, pooled over the sequence's frames (no stereo model involved).\n",
        );
    }
    original_labels_md(&mut out, s);
    witness_md(&mut out, s);
    out.push_str("\n## Incomplete sequences\n\n");
    if s.incomplete.is_empty() {
        out.push_str("None.\n");
    } else {
        for i in &s.incomplete {
            let causes: Vec<String> = i.causes.iter().map(Cause::line).collect();
            let what = if causes.is_empty() {
                i.missing.join("; ")
            } else {
                format!("{} (so {})", causes.join("; "), i.missing.join("; "))
            };
            let _ = writeln!(out, "- {}: {what}", i.sequence);
        }
    }
    let _ = write!(
        out,
        "\n## Stereo check\n\n{}\n\nPooled over every evaluated pixel of every sequence.\n\n{}",
        models_line(models),
        headline_table(&s.stereo)
    );
    out
}

/// The "Original labels" section: per sequence the source and, for shipped
/// labels, the kinematic reprojection's distance from them; the label-score
/// comparison.
fn original_labels_md(out: &mut String, s: &ReleaseSummary) {
    let rows: Vec<&SequenceSummary> = s
        .sequences
        .iter()
        .filter(|q| q.original_labels.is_some() || q.label_comparison.is_some())
        .collect();
    if rows.is_empty() {
        return;
    }
    out.push_str("\n## Original labels\n\n");
    out.push_str("| Sequence | Source | Kinematic vs shipped median \\|dz\\| (mm) | Abs. Rel. | Coverage | Label score corrected − original (95 % interval) | Frames excluded as worse |\n");
    out.push_str("|---|---|---:|---:|---:|---|---:|\n");
    for q in rows {
        let o = q.original_labels.as_ref();
        let c = q.label_comparison.as_ref();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} |",
            q.sequence,
            o.map_or("–".to_string(), |o| o.source.replace('_', " ")),
            opt_num(o.and_then(|o| o.kinematic_vs_shipped_median_abs_dz_mm), 4),
            opt_num(o.and_then(|o| o.kinematic_vs_shipped_abs_rel), 5),
            opt_num(o.and_then(|o| o.kinematic_vs_shipped_coverage), 3),
            c.map_or("–".to_string(), |c| format!(
                "{:.4} [{:.4}, {:.4}]",
                c.median_difference, c.interval[0], c.interval[1]
            )),
            c.map_or("–".to_string(), |c| c.frames_excluded_worse.to_string()),
        );
    }
    out.push_str(
        "\nOriginal labels: SCARED's shipped scene points where the sequence has them, else \
         scaredc's reprojection of the keyframe depth through the kinematic poses (the fallback). \
         Kinematic vs shipped: that reprojection against the shipped labels over the pixels both \
         label (median over frames of each frame's median). The label score is the photometric \
         ZNCC of `frame_log.json`; a sequence is refused only when the whole interval lies below \
         the margin.\n",
    );
}

/// The "Stereo witness" section: per sequence the calibration check of the
/// keyframe pair (FLAGGED with its reasons) and the frames' label / stereo
/// depth.
fn witness_md(out: &mut String, s: &ReleaseSummary) {
    let rows: Vec<&SequenceSummary> = s
        .sequences
        .iter()
        .filter(|q| q.calibration_check.is_some() || q.stereo_agreement.is_some())
        .collect();
    if rows.is_empty() {
        return;
    }
    out.push_str("\n## Stereo witness\n\n");
    out.push_str("| Sequence | Calibration | Median \\|dy\\| (px) / limit | Scan / stereo | Frames measured | Corrected / stereo: median [min, max] | Spread | Reference (source) | Original / stereo | Frames excluded |\n");
    out.push_str("|---|---|---:|---:|---:|---|---:|---|---:|---:|\n");
    for q in &rows {
        let c = q.calibration_check.as_ref();
        let a = q.stereo_agreement.as_ref();
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            q.sequence,
            c.map_or("–", |c| if c.passed { "passed" } else { "FLAGGED" }),
            c.map_or("–".to_string(), |c| format!(
                "{} / {:.2}",
                opt_num(c.median_abs_dy_px, 2),
                c.dy_limit_px
            )),
            opt_num(c.and_then(|c| c.scan.map(|a| a.median_ratio)), 4),
            a.map_or("–".to_string(), |a| a.frames.to_string()),
            a.map_or("–".to_string(), |a| format!(
                "{} [{}, {}]",
                opt_num(a.corrected_median, 4),
                opt_num(a.corrected_range.map(|r| r[0]), 4),
                opt_num(a.corrected_range.map(|r| r[1]), 4)
            )),
            opt_num(a.and_then(|a| a.corrected_spread).map(|x| 100.0 * x), 1) + " %",
            a.and_then(|a| a.reference)
                .map_or("–".to_string(), |r| format!(
                    "{:.4} ({})",
                    r.median_ratio,
                    r.source.name()
                )),
            opt_num(a.and_then(|a| a.original_median), 4),
            a.map_or("–".to_string(), |a| a.frames_excluded.to_string()),
        );
    }
    for q in rows {
        if let Some(c) = q.calibration_check.as_ref().filter(|c| !c.passed) {
            let _ = writeln!(out, "\n- {}: calibration {}", q.sequence, c.describe());
        }
    }
    out.push_str(
        "\nThe stereo witness (issue 24): each calibrated pair's own sparse stereo depth \
         (rectified ZNCC matches, Z = f B / d), shared with neither the structured light nor \
         COLMAP. Calibration: the keyframe pair's matches must lie on the same rows (median \
         |dy| within the limit) and give the scan's scale; a FLAGGED sequence's stereo release \
         is refused by the `stereo` stage. Corrected / stereo: per frame the median over its \
         matches of label / stereo depth, judged against the sequence's reference (the keyframe \
         scan / stereo through the same rig, so a calibration's common scale error cancels; \
         `frames`: the frames' median, `rig`: 1.0, when the keyframe cannot testify); a frame \
         whose ratio over the reference is outside the bound is excluded \
         (`stereo_disagreement` in `frame_log.json`).\n",
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::SequenceId;

    #[test]
    fn the_papers_frame_count_stands_beside_ours_or_says_why_not() {
        let s = SequenceId::new(1, 1);
        assert_eq!(paper_count(s, false), (Some(197), None));
        assert_eq!(
            paper_count(s, true),
            (None, Some("not a SCARED sequence (synthetic)".to_string()))
        );
        let (n, note) = paper_count(SequenceId::new(4, 2), false);
        assert_eq!(
            (n, note.as_deref()),
            (None, Some("not in the paper's table"))
        );
        let q = SequenceSummary {
            sequence: s.rel_dir(),
            frames_registered: Some(0),
            keyframes: Some(1),
            frames_total: Some(12),
            paper_frames: Some(197),
            paper_note: None,
            scale: None,
            depth_vs_true: BTreeMap::new(),
            original_labels: None,
            label_comparison: None,
            calibration_check: None,
            stereo_agreement: None,
        };
        // A sequence with its keyframe alone counts 1, as the paper counts.
        assert_eq!((q.published(), q.paper_text()), (1, "197".to_string()));
        let summary = ReleaseSummary {
            sequences: vec![q],
            totals: Totals::default(),
            incomplete: vec![],
            stereo: vec![],
        };
        let md = summary_md(&summary, &[]);
        assert!(
            md.contains("| dataset_1/keyframe_1 | 0 / 12 | 1 | 1 | 197 |"),
            "{md}"
        );
    }
}
