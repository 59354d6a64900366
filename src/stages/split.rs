//! The `split` stage: the published train/val split of the release
//! (SCARED-C appendix, Table "Suggested train and validation split"), one
//! task over every sequence's registered frames.
//!
//! Outputs `splits/train.txt`, `splits/val.txt` (one RGB-D pair per line:
//! sequence, frame, image path, depth path, relative to the out tree),
//! `splits/counts.csv`, `splits/counts.md` and `splits/report.json` (sequences
//! the preset names that the dataset lacks, and present ones it assigns to
//! neither side: reported, never silently dropped).

use std::sync::Arc;

use anyhow::Context;
use serde::Serialize;

use super::reproject::{depth_path, frame_log_path, rgb_frame_path};
use super::sequence::{params_json, write_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::release::FrameLog;
use crate::domain::split::{RgbdPair, SplitParams, split};
use crate::domain::types::SequenceId;
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

pub struct SplitStage;

#[derive(Serialize)]
struct SplitReport {
    /// Sequences of the dataset that are not in the split because a task
    /// of theirs failed or refused, with the cause.
    incomplete: Vec<IncompleteSequence>,
    missing: Vec<String>,
    unassigned: Vec<String>,
    train_pairs: usize,
    val_pairs: usize,
}

impl StageKind for SplitStage {
    fn kind(&self) -> &'static str {
        kinds::SPLIT
    }

    fn version(&self) -> u32 {
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let reproject_stage = ctx.after_of_kind(decl, kinds::REPROJECT)?.name.clone();
        // No params at all means the paper's split (a tagged enum cannot
        // default its tag by itself).
        let params: SplitParams = if ctx.config().resolved_params(&decl.name, None).is_empty() {
            SplitParams::default()
        } else {
            ctx.params(decl, None)?
        };
        let sources: Vec<(SequenceId, TaskId)> = ctx
            .upstream_tasks(&reproject_stage)?
            .iter()
            .filter_map(|t| Some((SequenceId::parse(t.group.as_deref()?)?, t.id.clone())))
            .collect();
        let action = SplitAction {
            params: params.clone(),
            sources: sources.clone(),
        };
        let mut t = ctx.task(
            decl,
            self.version(),
            None,
            params_json(&params)?,
            Arc::new(action),
        );
        t.deps = sources.into_iter().map(|(_, id)| id).collect();
        // The split covers the sequences that made it and lists the others.
        t.aggregate = true;
        Ok(vec![t])
    }
}

#[derive(Serialize)]
struct IncompleteSequence {
    sequence: String,
    /// `colmap failed: <first line of the reason>`.
    line: String,
    cause: super::report::Cause,
}

struct SplitAction {
    params: SplitParams,
    sources: Vec<(SequenceId, TaskId)>,
}

impl Action for SplitAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let mut pairs = Vec::new();
        let mut incomplete = Vec::new();
        for (seq, task) in &self.sources {
            if let Some(i) = ctx.incomplete().get(task) {
                let cause = super::report::Cause::of(i);
                incomplete.push(IncompleteSequence {
                    sequence: seq.rel_dir(),
                    line: cause.line(),
                    cause,
                });
                continue;
            }
            let log = FrameLog::read(&ctx.upstream_file(task, &frame_log_path(seq))?)?;
            pairs.extend(log.registered().into_iter().map(|f| RgbdPair {
                sequence: *seq,
                frame: f,
                image: rgb_frame_path(seq, f),
                depth: depth_path(seq, f),
            }));
        }
        pairs.sort();
        let outcome = split(&pairs, &self.params).context("splitting the release")?;
        if !outcome.missing.is_empty() {
            let names: Vec<String> = outcome.missing.iter().map(SequenceId::short).collect();
            tracing::info!(
                "split: the preset names sequences the dataset lacks: {}",
                names.join(" ")
            );
        }
        let dir = ctx.out_dir().join("splits");
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join("train.txt"), &outcome.train_txt)?;
        std::fs::write(dir.join("val.txt"), &outcome.val_txt)?;
        std::fs::write(dir.join("counts.csv"), outcome.counts_csv())?;
        std::fs::write(dir.join("counts.md"), outcome.counts_markdown())?;
        use crate::domain::split::Subset;
        let report = SplitReport {
            incomplete,
            missing: outcome.missing.iter().map(SequenceId::rel_dir).collect(),
            unassigned: outcome.unassigned.iter().map(SequenceId::rel_dir).collect(),
            train_pairs: outcome.total(Some(Subset::Train)),
            val_pairs: outcome.total(Some(Subset::Val)),
        };
        write_json(ctx, "splits/report.json", &report)
    }
}
