//! The `report` stage's outputs, from what it resolved of each sequence
//! ([`SequenceSources`]): the paper's stereo tables (Tables 1 and 4, as
//! JSON, CSV and Markdown, in the eval stage's directory), the HTML page
//! (`domain::report::html::page`) and the release summary
//! (`summary.{md,json}`).

use std::path::Path;

use serde::Deserialize;

use super::sources::SequenceSources;
use super::summary::{LabelComparisonSummary, OriginalLabelsSummary, StereoAgreementSummary};
use super::{
    Cause, Combine, DepthAccuracy, Incomplete, ReleaseSummary, ScaleSummary, SequenceSummary,
    Table, TableRow, Totals, excluded_frames, headline_json, headline_md, headline_rows,
    model_names, per_keyframe_json, per_keyframe_md, per_keyframe_rows, rows_csv, summary_md,
    with_mean_rows,
};
use crate::domain::core::json::{read_json, write_json, write_text};
use crate::domain::core::types::SequenceId;
use crate::domain::eval::SequenceMetrics;
use crate::domain::keyframe::release::KeyframeSummary;
use crate::domain::reproject::release::FrameLog;
use crate::domain::scale::recover::ScaleDiagnostics;
use crate::domain::witness::CalibrationRecord;

pub const SUMMARY_JSON: &str = "summary.json";
pub const SUMMARY_MD: &str = "summary.md";

/// Where and what the report writes.
#[derive(Clone, Copy, Debug)]
pub struct ReportJob<'a> {
    /// The out tree (the task's staging dir).
    pub out: &'a Path,
    /// The eval stage reported on: the tables go in its directory.
    pub eval: &'a str,
    /// The HTML page's directory (the report stage's name).
    pub page_dir: &'a str,
    /// Whether to write the release's `summary.{md,json}`.
    pub summary: bool,
    /// Whether the pipeline has a scale / reproject stage.
    pub scale_stage: bool,
    pub reproject_stage: bool,
    /// Whether the pipeline has a keyframe stage.
    pub keyframe_stage: bool,
}

/// `SEQ/scale/scale.json`, the fields the summary shows.
#[derive(Deserialize)]
struct ScaleRecord {
    scale: f64,
    diagnostics: ScaleDiagnostics,
}

/// What the report read about one sequence.
struct SequenceInputs {
    seq: SequenceId,
    metrics: Option<SequenceMetrics>,
    scale: Option<ScaleRecord>,
    frame_log: Option<FrameLog>,
    /// Whether its keyframe was published (`None`: no keyframe task).
    keyframe: Option<bool>,
    /// The keyframe's calibration check.
    calibration: Option<CalibrationRecord>,
    /// Upstream tasks of this sequence that failed, were skipped or refused.
    causes: Vec<Cause>,
    /// Whether the pipeline has a scale / reproject task for it.
    has_scale_task: bool,
    has_reproject_task: bool,
}

/// Writes the tables, the page and (if asked) the summary.
/// `provenance(rel)` is the out-tree-relative link to a file's provenance.
pub fn run(
    job: &ReportJob,
    sources: &[SequenceSources],
    provenance: &dyn Fn(&str) -> String,
) -> anyhow::Result<()> {
    let inputs = sources
        .iter()
        .map(read_sequence)
        .collect::<anyhow::Result<Vec<_>>>()?;
    let metrics: Vec<&SequenceMetrics> = inputs.iter().filter_map(|i| i.metrics.as_ref()).collect();
    let headline = headline_rows(&metrics, Combine::Pooled);
    let mean_of_frames = headline_rows(&metrics, Combine::MeanOfFrames);
    let per_keyframe = per_keyframe_rows(&metrics);
    let models = model_names(&metrics);

    let (out, dir) = (job.out, job.eval);
    let table = |rows: &[TableRow]| Table {
        rows: rows.to_vec(),
    };
    write_json(&out.join(headline_json(dir)), &table(&headline))?;
    write_text(
        &out.join(format!("{dir}/headline.csv")),
        rows_csv(&headline),
    )?;
    let md = headline_md(&headline, &mean_of_frames, &models);
    write_text(&out.join(format!("{dir}/headline.md")), md)?;
    write_json(&out.join(per_keyframe_json(dir)), &table(&per_keyframe))?;
    let with_means = with_mean_rows(&per_keyframe);
    let csv = rows_csv(&with_means);
    write_text(&out.join(format!("{dir}/per_keyframe.csv")), csv)?;
    let md = per_keyframe_md(&with_means, &models, &excluded_frames(&metrics));
    write_text(&out.join(format!("{dir}/per_keyframe.md")), md)?;
    crate::domain::report::html::page::write_page(
        &crate::domain::report::html::page::PageJob {
            out,
            dir: job.page_dir,
            eval: dir,
        },
        headline.iter().map(Into::into).collect(),
        with_means.iter().map(Into::into).collect(),
        sources,
        provenance,
    )?;
    if job.summary {
        let summary = release_summary(job, &inputs, headline);
        write_json(&out.join(SUMMARY_JSON), &summary)?;
        write_text(&out.join(SUMMARY_MD), summary_md(&summary, &models))?;
    }
    Ok(())
}

/// Reads what the completed tasks published; the others are listed with
/// their cause (a refused one's evidence is not a result).
fn read_sequence(s: &SequenceSources) -> anyhow::Result<SequenceInputs> {
    let mut causes: Vec<Cause> = [
        s.eval.cause(),
        s.scale.cause(),
        s.reproject.cause(),
        s.keyframe.cause(),
    ]
    .into_iter()
    .flatten()
    .cloned()
    .collect();
    let metrics = match s.eval.done() {
        Some(e) => Some(read_json(&e.metrics.path)?),
        None => None,
    };
    let scale = match s.scale.done() {
        Some(f) => Some(read_json(&f.path)?),
        None => None,
    };
    let frame_log = match s.reproject.done() {
        Some(r) => Some(FrameLog::read(&r.frame_log.path)?),
        None => None,
    };
    // The summary counts it and shows its calibration check.
    let calibration = match s.keyframe.done() {
        Some(f) => Some(read_json::<KeyframeSummary>(&f.path)?.calibration_check),
        None => None,
    };
    causes.sort();
    causes.dedup();
    Ok(SequenceInputs {
        seq: s.seq,
        metrics,
        scale,
        frame_log,
        keyframe: (!s.keyframe.is_absent()).then(|| s.keyframe.done().is_some()),
        calibration,
        causes,
        has_scale_task: !s.scale.is_absent(),
        has_reproject_task: !s.reproject.is_absent(),
    })
}

/// The frames' stereo agreement over the sequence (`None`: not measured).
fn stereo_agreement_summary(log: &FrameLog) -> Option<StereoAgreementSummary> {
    let s = &log.stereo_agreement;
    if s.is_empty() {
        return None;
    }
    let median = |mut v: Vec<f64>| -> Option<f64> {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        (n > 0).then(|| (v[(n - 1) / 2] + v[n / 2]) / 2.0)
    };
    let corrected: Vec<f64> = s
        .iter()
        .filter_map(|f| f.corrected)
        .map(|a| a.median_ratio)
        .collect();
    let range = corrected.iter().fold(None, |r: Option<[f64; 2]>, &x| {
        Some(r.map_or([x, x], |[lo, hi]| [lo.min(x), hi.max(x)]))
    });
    Some(StereoAgreementSummary {
        frames: s.len(),
        corrected_median: median(corrected),
        corrected_range: range,
        original_median: median(
            s.iter()
                .filter_map(|f| f.original)
                .map(|a| a.median_ratio)
                .collect(),
        ),
        corrected_spread: median(
            s.iter()
                .filter_map(|f| f.corrected)
                .map(|a| a.log_spread)
                .collect(),
        ),
        reference: log.stereo_reference,
        frames_excluded: log
            .excluded()
            .iter()
            .filter(|(_, r)| r.starts_with("stereo_disagreement"))
            .count(),
    })
}

/// What a sequence lacks for the release summary.
fn missing(job: &ReportJob, i: &SequenceInputs) -> Vec<String> {
    let mut missing = Vec::new();
    if i.metrics.is_none() {
        missing.push(format!("no `{}` result", job.eval));
    }
    if job.scale_stage && i.scale.is_none() {
        missing.push(if i.has_scale_task {
            "no scale".to_string()
        } else {
            "no scale (no `scale` task)".to_string()
        });
    }
    if job.reproject_stage && i.frame_log.is_none() {
        missing.push(if i.has_reproject_task {
            "no reprojection".to_string()
        } else {
            "no reprojection (no `reproject` task)".to_string()
        });
    }
    if i.frame_log.as_ref().map(|l| l.registered().len()) == Some(0) {
        missing.push("no registered frames".to_string());
    }
    if job.keyframe_stage && i.keyframe != Some(true) {
        missing.push(if i.keyframe.is_some() {
            "no keyframe".to_string()
        } else {
            "no keyframe (no `keyframe` task)".to_string()
        });
    }
    missing
}

fn release_summary(
    job: &ReportJob,
    inputs: &[SequenceInputs],
    stereo: Vec<TableRow>,
) -> ReleaseSummary {
    let mut sequences = Vec::new();
    let mut incomplete = Vec::new();
    // A dataset with its own ground truth is synthetic (real SCARED has
    // none): none of its sequences is SCARED's, whatever their names.
    let synthetic = inputs
        .iter()
        .any(|i| i.metrics.iter().any(|m| !m.depth_vs_true.is_empty()));
    for i in inputs {
        let missing = missing(job, i);
        let registered = i.frame_log.as_ref().map(|l| l.registered().len());
        if !missing.is_empty() || !i.causes.is_empty() {
            incomplete.push(Incomplete {
                sequence: i.seq.rel_dir(),
                missing,
                causes: i.causes.clone(),
            });
        }
        let (paper_frames, paper_note) = super::summary::paper_count(i.seq, synthetic);
        sequences.push(SequenceSummary {
            sequence: i.seq.rel_dir(),
            paper_frames,
            paper_note,
            frames_registered: registered,
            keyframes: i.keyframe.map(usize::from),
            frames_total: i
                .frame_log
                .as_ref()
                .map(|l| l.registered().len() + l.excluded().len()),
            scale: i.scale.as_ref().map(|s| ScaleSummary {
                scale: s.scale,
                points_used: s.diagnostics.points_used,
                relative_spread: s.diagnostics.ratios.as_ref().map(|r| r.relative_spread),
                bootstrap_std_error: s.diagnostics.ratios.as_ref().map(|r| r.bootstrap_std_error),
            }),
            depth_vs_true: i
                .metrics
                .iter()
                .flat_map(|m| &m.depth_vs_true)
                .map(|(v, d)| {
                    let pooled = d.depth.pooled.as_ref();
                    (
                        *v,
                        DepthAccuracy {
                            abs_rel: pooled.map(|m| m.abs_rel),
                            delta1: pooled.map(|m| m.delta_1_25),
                            pixels: d.pixels,
                            frames: d.depth.frames_used,
                        },
                    )
                })
                .collect(),
            original_labels: i.frame_log.as_ref().and_then(original_labels_summary),
            label_comparison: i.frame_log.as_ref().and_then(label_comparison_summary),
            calibration_check: i.calibration.clone(),
            stereo_agreement: i.frame_log.as_ref().and_then(stereo_agreement_summary),
        });
    }
    let totals = Totals {
        video_frames: sequences.iter().filter_map(|s| s.frames_registered).sum(),
        keyframes: sequences.iter().filter_map(|s| s.keyframes).sum(),
    };
    ReleaseSummary {
        sequences,
        totals,
        incomplete,
        stereo,
    }
}

fn original_labels_summary(log: &FrameLog) -> Option<OriginalLabelsSummary> {
    let o = log.original_labels.as_ref()?;
    let k = o.kinematic_vs_shipped.as_ref();
    Some(OriginalLabelsSummary {
        source: o.source.name().to_string(),
        from: o.from.clone(),
        frames: o.frames,
        kinematic_vs_shipped_median_abs_dz_mm: k.and_then(|k| k.median_abs_dz_mm),
        kinematic_vs_shipped_abs_rel: k.and_then(|k| k.abs_rel),
        kinematic_vs_shipped_coverage: k.and_then(|k| k.coverage),
    })
}

fn label_comparison_summary(log: &FrameLog) -> Option<LabelComparisonSummary> {
    let c = log.label_comparison.as_ref()?;
    Some(LabelComparisonSummary {
        frames: c.frames,
        median_difference: c.median_difference,
        interval: c.interval,
        corrected_is_worse: c.corrected_is_worse,
        frames_excluded_worse: log
            .excluded()
            .iter()
            .filter(|(_, r)| r.starts_with("label_worse_than_original"))
            .count(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::FrameIndex;
    use crate::domain::eval::{DepthVsTrue, Variant};
    use crate::domain::test_support::{FRAMES_A, sequence_metrics, variant_metrics};

    #[test]
    fn summary_lists_incomplete_sequences_and_depth_accuracy() {
        let job = ReportJob {
            out: Path::new("out"),
            eval: "eval",
            page_dir: "report",
            summary: true,
            scale_stage: true,
            reproject_stage: true,
            keyframe_stage: false,
        };
        let mut full = sequence_metrics(
            "dataset_1/keyframe_1",
            vec![(Variant::Corrected, variant_metrics(&FRAMES_A))],
        );
        let truth = variant_metrics(&FRAMES_A);
        full.depth_vs_true.insert(
            Variant::Corrected,
            DepthVsTrue {
                pixels: truth.pixels,
                depth: truth.depth.clone(),
            },
        );
        let mut log = FrameLog::new();
        log.register(FrameIndex(0)).unwrap();
        log.exclude(FrameIndex(1), "not registered by colmap")
            .unwrap();
        let inputs = [
            SequenceInputs {
                seq: SequenceId::new(1, 1),
                metrics: Some(full),
                scale: None,
                frame_log: Some(log),
                keyframe: None,
                calibration: None,
                causes: Vec::new(),
                has_scale_task: false,
                has_reproject_task: true,
            },
            SequenceInputs {
                seq: SequenceId::new(1, 5),
                metrics: None,
                scale: None,
                frame_log: Some(FrameLog::new()),
                keyframe: None,
                calibration: None,
                causes: Vec::new(),
                has_scale_task: false,
                has_reproject_task: true,
            },
        ];
        let s = release_summary(&job, &inputs, Vec::new());
        assert_eq!(
            (
                s.sequences[0].frames_registered,
                s.sequences[0].frames_total
            ),
            (Some(1), Some(2))
        );
        let acc = &s.sequences[0].depth_vs_true[&Variant::Corrected];
        assert_eq!(acc.abs_rel, truth.depth.pooled.map(|m| m.abs_rel));
        assert_eq!(s.incomplete.len(), 2);
        assert_eq!(s.incomplete[0].missing, ["no scale (no `scale` task)"]);
        assert_eq!(
            s.incomplete[1].missing,
            [
                "no `eval` result",
                "no scale (no `scale` task)",
                "no registered frames"
            ]
        );
        let md = summary_md(&s, &[]);
        assert!(md.contains("| dataset_1/keyframe_1 | 1 / 2 | – |"), "{md}");
        assert!(md.contains("Corrected Abs. Rel. vs true"), "{md}");
        assert!(!md.contains("Original Abs. Rel. vs true"), "{md}");
        assert!(
            md.contains("- dataset_1/keyframe_5: no `eval` result;"),
            "{md}"
        );
    }
    #[test]
    fn a_refused_sequence_is_incomplete_for_its_video_and_counts_its_keyframe() {
        let job = ReportJob {
            out: Path::new("out"),
            eval: "eval",
            page_dir: "report",
            summary: true,
            scale_stage: true,
            reproject_stage: true,
            keyframe_stage: true,
        };
        let mut log = FrameLog::new();
        log.register(FrameIndex(0)).unwrap();
        log.register(FrameIndex(1)).unwrap();
        let refused = Cause {
            task: "colmap/dataset_1/keyframe_2".to_string(),
            stage: "colmap".to_string(),
            status: "refused".to_string(),
            reason: "no registration passed the quality gate".to_string(),
        };
        let input = |seq, frame_log, keyframe, causes| SequenceInputs {
            seq,
            metrics: None,
            scale: None,
            frame_log,
            keyframe,
            calibration: None,
            causes,
            has_scale_task: true,
            has_reproject_task: true,
        };
        let inputs = [
            input(SequenceId::new(1, 1), Some(log), Some(true), vec![]),
            input(SequenceId::new(1, 2), None, Some(true), vec![refused]),
            input(SequenceId::new(1, 3), None, Some(false), vec![]),
        ];
        let s = release_summary(&job, &inputs, Vec::new());
        let keyframes: Vec<Option<usize>> = s.sequences.iter().map(|q| q.keyframes).collect();
        assert_eq!(keyframes, [Some(1), Some(1), Some(0)]);
        assert_eq!(
            s.totals,
            Totals {
                video_frames: 2,
                keyframes: 2
            }
        );
        let refused = s
            .incomplete
            .iter()
            .find(|i| i.sequence == "dataset_1/keyframe_2");
        let refused = refused.expect("the refused sequence is listed");
        assert!(refused.missing.contains(&"no reprojection".to_string()));
        assert!(
            !refused.missing.iter().any(|m| m.contains("keyframe")),
            "{refused:?}"
        );
        let lost = s
            .incomplete
            .iter()
            .find(|i| i.sequence == "dataset_1/keyframe_3");
        assert!(lost.unwrap().missing.contains(&"no keyframe".to_string()));
        let md = summary_md(&s, &[]);
        // No video frame, its keyframe, 1 frame as the paper counts a
        // keyframe-only sequence, beside the paper's 280 for 1_2.
        assert!(
            md.contains("| dataset_1/keyframe_2 | – | 1 | 1 | 280 | – |"),
            "{md}"
        );
        assert!(
            md.contains("Published: 2 video frames and 2 keyframes"),
            "{md}"
        );
    }
}
