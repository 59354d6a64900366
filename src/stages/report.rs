//! The `report` stage: the SCARED-C paper's stereo tables (Tables 1 and 4,
//! `EVAL/headline.*`, `EVAL/per_keyframe.*`), the HTML page
//! (`REPORT/index.html`) and the release summary (`summary.{md,json}`,
//! unless `summary = false`), once over every sequence. What they hold and
//! how they are written is `domain::report` (see `domain::report::outputs`);
//! this file holds the params, the planning and the task's upstream files
//! (`report_inputs`).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::common::params_json;
use super::report_inputs::SequenceTasks;
use super::{PlanContext, StageKind, kinds};
use crate::domain::core::types::SequenceId;
use crate::domain::report;
use crate::domain::report::{Cause, ReportJob};
use crate::engine::config::StageDecl;
use crate::engine::rocrate::{CRATE_PREVIEW, preview_anchor};
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

// A cause is the domain's (the summary renders it); the stage makes one
// from the engine's record of an incomplete upstream task.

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

impl StageKind for ReportStage {
    fn kind(&self) -> &'static str {
        kinds::REPORT
    }

    fn version(&self) -> u32 {
        // 3: the HTML page (REPORT/index.html) and its thumbnails.
        // 4: keyframes in the summary; the summary's original labels
        // (source, kinematic vs shipped) and label comparison; the page's
        // overlays called original.
        // 5: a figure's provenance link names its group's anchor in the
        // crate preview (engine::rocrate::preview_anchor), which lists a
        // series of per-frame files as one entry.
        5
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let eval = ctx.after_of_kind(decl, kinds::EVAL)?.name.clone();
        let optional = |kind| ctx.optional_after_of_kind(decl, kind);
        let scale = optional(kinds::SCALE)?;
        let reproject = optional(kinds::REPROJECT)?;
        // The HTML page shows the registration ladder (`registration.json`).
        let colmap = optional(kinds::COLMAP)?;
        // The summary counts each sequence's published keyframe.
        let keyframe = optional(kinds::KEYFRAME)?;
        let params: ReportParams = ctx.params(decl, None)?;
        let task_of = |stage: Option<&String>, seq: &SequenceId| -> anyhow::Result<_> {
            let Some(stage) = stage else { return Ok(None) };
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
                eval: task_of(Some(&eval), seq)?,
                scale: task_of(scale.as_ref(), seq)?,
                reproject: task_of(reproject.as_ref(), seq)?,
                colmap: task_of(colmap.as_ref(), seq)?,
                keyframe: task_of(keyframe.as_ref(), seq)?,
            };
            // What the report knows about the sequences comes only from its
            // dependencies (so from its key).
            if entry.tasks().next().is_some() {
                sequences.push(entry);
            }
        }
        let deps = sequences.iter().flat_map(|s| s.tasks().cloned()).collect();
        let action = ReportAction {
            eval: eval.clone(),
            scale_stage: scale.is_some(),
            reproject_stage: reproject.is_some(),
            keyframe_stage: keyframe.is_some(),
            summary: params.summary,
            page_dir: decl.name.clone(),
            sequences,
        };
        // Which stages the tables and summary draw on shapes the output even
        // when a stage has no task (then no dependency shows it).
        let key = KeyParams {
            params,
            eval,
            scale,
            reproject,
            colmap,
            keyframe,
        };
        let t = ctx.task(
            decl,
            self.version(),
            None,
            params_json(&key)?,
            Arc::new(action),
        );
        // The release's tables cover the sequences that made it and list
        // the others: one bad sequence must not take them away.
        Ok(vec![TaskSpec {
            deps,
            aggregate: true,
            ..t
        }])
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
    #[serde(skip_serializing_if = "Option::is_none")]
    keyframe: Option<String>,
}

struct ReportAction {
    eval: String,
    scale_stage: bool,
    reproject_stage: bool,
    keyframe_stage: bool,
    summary: bool,
    /// The HTML page's directory: the stage's name.
    page_dir: String,
    sequences: Vec<SequenceTasks>,
}

impl Action for ReportAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let sources = self.sequences.iter().map(|s| s.sources(ctx, &self.eval));
        let sources = sources.collect::<anyhow::Result<Vec<_>>>()?;
        let job = ReportJob {
            out: ctx.out_dir(),
            eval: &self.eval,
            page_dir: &self.page_dir,
            summary: self.summary,
            scale_stage: self.scale_stage,
            reproject_stage: self.reproject_stage,
            keyframe_stage: self.keyframe_stage,
        };
        let provenance = |rel: &str| format!("{CRATE_PREVIEW}#{}", preview_anchor(rel));
        report::run(&job, &sources, &provenance)
    }
}
