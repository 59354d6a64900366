//! The `report` stage: the SCARED-C paper's stereo tables and the release
//! summary, once over every sequence.
//!
//! From the `metrics.json` of each sequence of an `eval` stage `EVAL`:
//!
//! - `EVAL/headline.{json,csv,md}`: Table 1 of the paper, one row per
//!   variant (`original`, `corrected`, `keyframes`, and `true` when any
//!   sequence has ground truth) pooled over every evaluated pixel of every
//!   sequence. The JSON is `{"rows": [TableRow]}`; the Markdown adds the
//!   mean-of-frames version of the same table.
//! - `EVAL/per_keyframe.{json,csv,md}`: Table 4 of the paper, one row per
//!   sequence and variant (pooled within the sequence) plus, in CSV and
//!   Markdown, a mean row per variant (the plain mean of the sequences' rows,
//!   as the paper's).
//! - `summary.{md,json}` (unless `summary = false`): per sequence the
//!   registered / total frames (`SEQ/frame_log.json` of a `reproject` stage),
//!   the scale and its diagnostics (`SEQ/scale/scale.json` of a `scale`
//!   stage), and, with ground truth, the reprojected depth's AbsRel and
//!   delta < 1.25 against the true depth; sequences lacking any of these are
//!   listed with what they lack.
//!
//! The pooling maths and the CSV/Markdown rendering are `domain::report`
//! (rows pooled from several sequences are rebuilt exactly from the
//! sequences' own pooled metrics; fractions are in [0, 1] in JSON and CSV,
//! percent in Markdown); this file holds the params, the planning, reading
//! the upstream results and writing the files.

use std::sync::Arc;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::eval::metrics_json;
use super::reproject::frame_log_path;
use super::scale::{ScaleRecord, scale_json};
use super::sequence::{params_json, read_json, write_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::eval::SequenceMetrics;
use crate::domain::release::FrameLog;
use crate::domain::report::{
    Combine, DepthAccuracy, Incomplete, ReleaseSummary, ScaleSummary, SequenceSummary, Table,
    TableRow, excluded_frames, headline_json, headline_md, headline_rows, model_names,
    per_keyframe_json, per_keyframe_md, per_keyframe_rows, rows_csv, summary_md, with_mean_rows,
};
use crate::domain::types::SequenceId;
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

// A cause is the domain's (the summary renders it); the stage makes one
// from the engine's record of an incomplete upstream task.
pub use crate::domain::report::Cause;

pub struct ReportStage;

/// `[stages.report.params]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReportParams {
    /// Write the release's top-level `summary.{md,json}` (turn off on a
    /// second report stage, whose summary would collide with the first).
    pub summary: bool,
}

impl Default for ReportParams {
    fn default() -> Self {
        ReportParams { summary: true }
    }
}

impl Cause {
    pub fn of(i: &crate::engine::task::Incomplete) -> Self {
        let task = i.cause.to_string();
        Cause {
            stage: task.split('/').next().unwrap_or(&task).to_string(),
            task,
            status: i.cause_kind.name().to_string(),
            reason: i.reason.clone(),
        }
    }
}

pub const SUMMARY_JSON: &str = "summary.json";
pub const SUMMARY_MD: &str = "summary.md";

impl StageKind for ReportStage {
    fn kind(&self) -> &'static str {
        kinds::REPORT
    }

    fn version(&self) -> u32 {
        // 3: the HTML page (REPORT/index.html) and its thumbnails.
        3
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let eval = ctx.after_of_kind(decl, kinds::EVAL)?.name.clone();
        let optional = |kind| ctx.optional_after_of_kind(decl, kind);
        let scale = optional(kinds::SCALE)?;
        let reproject = optional(kinds::REPROJECT)?;
        // The HTML page shows the registration ladder (`registration.json`).
        let colmap = optional(kinds::COLMAP)?;
        let params: ReportParams = ctx.params(decl, None)?;
        let task_of =
            |stage: &Option<String>, seq: &SequenceId| -> anyhow::Result<Option<TaskId>> {
                let Some(stage) = stage else {
                    return Ok(None);
                };
                let id = TaskId::new(stage, Some(&seq.rel_dir()));
                Ok(ctx
                    .upstream_tasks(stage)?
                    .iter()
                    .any(|t| t.id == id)
                    .then_some(id))
            };
        let mut sequences = Vec::new();
        for seq in ctx.sequences() {
            let entry = SequenceTasks {
                seq: *seq,
                eval: task_of(&Some(eval.clone()), seq)?,
                scale: task_of(&scale, seq)?,
                reproject: task_of(&reproject, seq)?,
                colmap: task_of(&colmap, seq)?,
            };
            // What the report knows about the sequences comes only from its
            // dependencies (so from its key).
            if entry.eval.is_some()
                || entry.scale.is_some()
                || entry.reproject.is_some()
                || entry.colmap.is_some()
            {
                sequences.push(entry);
            }
        }
        let deps = sequences
            .iter()
            .flat_map(|s| [&s.eval, &s.scale, &s.reproject, &s.colmap])
            .flatten()
            .cloned()
            .collect();
        let action = ReportAction {
            eval: eval.clone(),
            scale_stage: scale.is_some(),
            reproject_stage: reproject.is_some(),
            summary: params.summary,
            page_dir: decl.name.clone(),
            sequences,
        };
        // Which stages the tables and summary draw on shapes the output even
        // when a stage has no task (then no dependency shows it).
        let key_params = KeyParams {
            params,
            eval,
            scale,
            reproject,
            colmap,
        };
        let mut t = ctx.task(
            decl,
            self.version(),
            None,
            params_json(&key_params)?,
            Arc::new(action),
        );
        t.deps = deps;
        // The release's tables cover the sequences that made it and list
        // the others: one bad sequence must not take them away.
        t.aggregate = true;
        Ok(vec![t])
    }
}

/// The report task's params in its key: the stage's params and the
/// stages it reports on.
#[derive(Serialize)]
struct KeyParams {
    #[serde(flatten)]
    params: ReportParams,
    eval: String,
    scale: Option<String>,
    reproject: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    colmap: Option<String>,
}

struct SequenceTasks {
    seq: SequenceId,
    eval: Option<TaskId>,
    scale: Option<TaskId>,
    reproject: Option<TaskId>,
    colmap: Option<TaskId>,
}

struct ReportAction {
    eval: String,
    scale_stage: bool,
    reproject_stage: bool,
    summary: bool,
    /// The HTML page's directory: the stage's name.
    page_dir: String,
    sequences: Vec<SequenceTasks>,
}

/// What the report read about one sequence.
struct SequenceInputs {
    seq: SequenceId,
    metrics: Option<SequenceMetrics>,
    scale: Option<ScaleRecord>,
    frame_log: Option<FrameLog>,
    /// Upstream tasks of this sequence that failed, were skipped or refused.
    causes: Vec<Cause>,
    /// Whether the pipeline has a scale / reproject task for it.
    has_scale_task: bool,
    has_reproject_task: bool,
}

impl Action for ReportAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let inputs = self
            .sequences
            .iter()
            .map(|s| self.read_sequence(ctx, s))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let metrics: Vec<&SequenceMetrics> =
            inputs.iter().filter_map(|i| i.metrics.as_ref()).collect();
        let headline = headline_rows(&metrics, Combine::Pooled);
        let mean_of_frames = headline_rows(&metrics, Combine::MeanOfFrames);
        let per_keyframe = per_keyframe_rows(&metrics);
        let models = model_names(&metrics);

        let dir = &self.eval;
        write_json(
            ctx,
            &headline_json(dir),
            &Table {
                rows: headline.clone(),
            },
        )?;
        write_text(ctx, &format!("{dir}/headline.csv"), &rows_csv(&headline))?;
        write_text(
            ctx,
            &format!("{dir}/headline.md"),
            &headline_md(&headline, &mean_of_frames, &models),
        )?;
        write_json(
            ctx,
            &per_keyframe_json(dir),
            &Table {
                rows: per_keyframe.clone(),
            },
        )?;
        let with_means = with_mean_rows(&per_keyframe);
        write_text(
            ctx,
            &format!("{dir}/per_keyframe.csv"),
            &rows_csv(&with_means),
        )?;
        write_text(
            ctx,
            &format!("{dir}/per_keyframe.md"),
            &per_keyframe_md(&with_means, &models, &excluded_frames(&metrics)),
        )?;
        let page_deps = self
            .sequences
            .iter()
            .map(|s| self.page_deps(ctx, s))
            .collect::<Vec<_>>();
        super::report_page::write_page(
            ctx,
            &self.page_dir,
            dir,
            headline.iter().map(Into::into).collect(),
            with_means.iter().map(Into::into).collect(),
            &page_deps,
        )?;
        if self.summary {
            let summary = self.release_summary(&inputs, headline);
            write_json(ctx, SUMMARY_JSON, &summary)?;
            write_text(ctx, SUMMARY_MD, &summary_md(&summary, &models))?;
        }
        Ok(())
    }
}

impl ReportAction {
    /// What the HTML page may read of one sequence: its completed tasks.
    fn page_deps(&self, ctx: &TaskContext, s: &SequenceTasks) -> super::report_page::SequenceDeps {
        let mut causes = Vec::new();
        let mut done = |t: &Option<TaskId>| -> Option<TaskId> {
            let t = t.as_ref()?;
            match ctx.incomplete().get(t) {
                Some(i) => {
                    causes.push(Cause::of(i).line());
                    None
                }
                None => Some(t.clone()),
            }
        };
        let deps = super::report_page::SequenceDeps {
            seq: s.seq,
            colmap: done(&s.colmap),
            scale: done(&s.scale),
            reproject: done(&s.reproject),
            eval: done(&s.eval),
            causes: Vec::new(),
        };
        causes.sort();
        causes.dedup();
        super::report_page::SequenceDeps { causes, ..deps }
    }

    fn read_sequence(
        &self,
        ctx: &TaskContext,
        s: &SequenceTasks,
    ) -> anyhow::Result<SequenceInputs> {
        let mut causes = Vec::new();
        // A task that completed reads as usual; one that did not is listed
        // with its cause (a refused one's evidence is not a result).
        let done = |t: &Option<TaskId>, causes: &mut Vec<Cause>| -> Option<TaskId> {
            let t = t.as_ref()?;
            match ctx.incomplete().get(t) {
                Some(i) => {
                    causes.push(Cause::of(i));
                    None
                }
                None => Some(t.clone()),
            }
        };
        let metrics = match done(&s.eval, &mut causes) {
            Some(t) => Some(read_json(
                &ctx.upstream_file(&t, &metrics_json(&self.eval, &s.seq))?,
            )?),
            None => None,
        };
        let scale = match done(&s.scale, &mut causes) {
            Some(t) => Some(read_json(&ctx.upstream_file(&t, &scale_json(&s.seq))?)?),
            None => None,
        };
        let frame_log = match done(&s.reproject, &mut causes) {
            Some(t) => Some(FrameLog::read(
                &ctx.upstream_file(&t, &frame_log_path(&s.seq))?,
            )?),
            None => None,
        };
        causes.sort();
        causes.dedup();
        Ok(SequenceInputs {
            seq: s.seq,
            metrics,
            scale,
            frame_log,
            causes,
            has_scale_task: s.scale.is_some(),
            has_reproject_task: s.reproject.is_some(),
        })
    }

    fn release_summary(&self, inputs: &[SequenceInputs], stereo: Vec<TableRow>) -> ReleaseSummary {
        let mut sequences = Vec::new();
        let mut incomplete = Vec::new();
        for i in inputs {
            let mut missing = Vec::new();
            if i.metrics.is_none() {
                missing.push(format!("no `{}` result", self.eval));
            }
            if self.scale_stage && i.scale.is_none() {
                missing.push(if i.has_scale_task {
                    "no scale".to_string()
                } else {
                    "no scale (no `scale` task)".to_string()
                });
            }
            if self.reproject_stage && i.frame_log.is_none() {
                missing.push(if i.has_reproject_task {
                    "no reprojection".to_string()
                } else {
                    "no reprojection (no `reproject` task)".to_string()
                });
            }
            let registered = i.frame_log.as_ref().map(|l| l.registered().len());
            if registered == Some(0) {
                missing.push("no registered frames".to_string());
            }
            if !missing.is_empty() || !i.causes.is_empty() {
                incomplete.push(Incomplete {
                    sequence: i.seq.rel_dir(),
                    missing,
                    causes: i.causes.clone(),
                });
            }
            sequences.push(SequenceSummary {
                sequence: i.seq.rel_dir(),
                frames_registered: registered,
                frames_total: i
                    .frame_log
                    .as_ref()
                    .map(|l| l.registered().len() + l.excluded().len()),
                scale: i.scale.as_ref().map(|s| ScaleSummary {
                    scale: s.scale,
                    points_used: s.diagnostics.points_used,
                    relative_spread: s.diagnostics.ratios.as_ref().map(|r| r.relative_spread),
                    bootstrap_std_error: s
                        .diagnostics
                        .ratios
                        .as_ref()
                        .map(|r| r.bootstrap_std_error),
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
            });
        }
        ReleaseSummary {
            sequences,
            incomplete,
            stereo,
        }
    }
}

fn write_text(ctx: &TaskContext, rel_path: &str, text: &str) -> anyhow::Result<()> {
    let path = ctx.out_dir().join(rel_path);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::eval::{DepthVsTrue, Variant};
    use crate::domain::report::tables::tests::{A, sequence, variant};

    #[test]
    fn summary_lists_incomplete_sequences_and_depth_accuracy() {
        let action = ReportAction {
            eval: "eval".to_string(),
            scale_stage: true,
            reproject_stage: true,
            summary: true,
            page_dir: "report".to_string(),
            sequences: Vec::new(),
        };
        let mut full = sequence(
            "dataset_1/keyframe_1",
            vec![(Variant::Corrected, variant(&A))],
        );
        let truth = variant(&A);
        full.depth_vs_true.insert(
            Variant::Corrected,
            DepthVsTrue {
                pixels: truth.pixels,
                depth: truth.depth.clone(),
            },
        );
        let mut log = FrameLog::new();
        log.register(crate::domain::types::FrameIndex(0)).unwrap();
        log.exclude(
            crate::domain::types::FrameIndex(1),
            "not registered by colmap",
        )
        .unwrap();
        let inputs = [
            SequenceInputs {
                seq: SequenceId::new(1, 1),
                metrics: Some(full),
                scale: None,
                frame_log: Some(log),
                causes: Vec::new(),
                has_scale_task: false,
                has_reproject_task: true,
            },
            SequenceInputs {
                seq: SequenceId::new(1, 5),
                metrics: None,
                scale: None,
                frame_log: Some(FrameLog::new()),
                causes: Vec::new(),
                has_scale_task: false,
                has_reproject_task: true,
            },
        ];
        let s = action.release_summary(&inputs, Vec::new());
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
}
