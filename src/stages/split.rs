//! The `split` stage: the published train/val split of the release
//! (SCARED-C appendix, Table "Suggested train and validation split"), one
//! task over every sequence's registered frames.
//!
//! Outputs `splits/train.txt`, `splits/val.txt` (one RGB-D pair per line:
//! sequence, frame, image path, depth path, relative to the out tree),
//! `splits/counts.csv`, `splits/counts.md` and `splits/report.json` (sequences
//! the preset names that the dataset lacks, and present ones it assigns to
//! neither side: reported, never silently dropped), and `splits/train.csv`,
//! `splits/val.csv` (a header, then every file of each frame: the stereo
//! release of a `stereo` stage in `after`, if there is one, the RGB-D
//! release, the label scores; `domain::split`). With a stereo stage, a
//! sequence whose stereo task did not complete is left out of every list
//! and reported, so the lists always name the same frames.

use std::sync::Arc;

use anyhow::Context;
use serde::Serialize;

use super::reproject::{depth_path, frame_log_path, rgb_frame_path, scene_points_path};
use super::sequence::{params_json, write_json};
use super::stereo;
use super::{PlanContext, StageKind, kinds};
use crate::domain::release::{FrameLog, ReleasePaths};
use crate::domain::split::{ReleaseRow, RgbdPair, SplitParams, Subset, release_csv, split};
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
        // 3: train.csv and val.csv.
        3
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
        // The stereo release is optional; without it the CSVs' stereo columns are empty.
        let stereo_stage = ctx.optional_after_of_kind(decl, kinds::STEREO)?;
        let mut sources = Vec::new();
        for t in ctx.upstream_tasks(&reproject_stage)? {
            let Some(seq) = t.group.as_deref().and_then(SequenceId::parse) else {
                continue;
            };
            // Every published sequence has its stereo task: a missing one
            // is a pipeline error, never a sequence silently left out.
            let stereo = stereo_stage
                .as_ref()
                .map(|st| ctx.upstream_task(st, Some(&seq)))
                .transpose()?;
            sources.push(Source {
                seq,
                reproject: t.id.clone(),
                stereo,
            });
        }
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
        t.deps = sources
            .into_iter()
            .flat_map(|s| std::iter::once(s.reproject).chain(s.stereo))
            .collect();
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

#[derive(Clone)]
struct Source {
    seq: SequenceId,
    reproject: TaskId,
    /// The sequence's stereo task, with a stereo stage.
    stereo: Option<TaskId>,
}

struct SplitAction {
    params: SplitParams,
    sources: Vec<Source>,
}

impl Action for SplitAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let mut pairs = Vec::new();
        let mut rows = Vec::new();
        let mut incomplete = Vec::new();
        for src in &self.sources {
            let seq = &src.seq;
            let failed = std::iter::once(&src.reproject)
                .chain(&src.stereo)
                .find_map(|t| ctx.incomplete().get(t));
            if let Some(i) = failed {
                let cause = super::report::Cause::of(i);
                incomplete.push(IncompleteSequence {
                    sequence: seq.rel_dir(),
                    line: cause.line(),
                    cause,
                });
                continue;
            }
            let log = FrameLog::read(&ctx.upstream_file(&src.reproject, &frame_log_path(seq))?)?;
            let release = ReleasePaths::new(std::path::Path::new(&seq.rel_dir()));
            let p = |path: std::path::PathBuf| path.to_string_lossy().into_owned();
            for f in log.registered() {
                pairs.push(RgbdPair {
                    sequence: *seq,
                    frame: f,
                    image: rgb_frame_path(seq, f),
                    depth: depth_path(seq, f),
                });
                let stereo = |path: fn(&SequenceId, _) -> String| {
                    src.stereo
                        .as_ref()
                        .map(|_| path(seq, f))
                        .unwrap_or_default()
                };
                let quality = log.quality().get(&f);
                rows.push(ReleaseRow {
                    sequence: *seq,
                    frame: f,
                    left: stereo(stereo::left_path),
                    right: stereo(stereo::right_path),
                    depth: stereo(stereo::depth_path),
                    disparity: stereo(stereo::disparity_path),
                    mask: stereo(stereo::mask_path),
                    rectification: src
                        .stereo
                        .as_ref()
                        .map(|_| stereo::rectification_path(seq))
                        .unwrap_or_default(),
                    image: rgb_frame_path(seq, f),
                    release_depth: depth_path(seq, f),
                    scene_points: scene_points_path(seq, f),
                    frame_data: p(release.frame_data(f)),
                    intrinsics: p(release.intrinsics()),
                    label_score_corrected: quality.and_then(|q| q.corrected),
                    label_score_original: quality.and_then(|q| q.original),
                });
            }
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
        for (subset, name) in [(Subset::Train, "train.csv"), (Subset::Val, "val.csv")] {
            std::fs::write(dir.join(name), release_csv(&outcome, &rows, subset))?;
        }
        std::fs::write(dir.join("counts.md"), outcome.counts_markdown())?;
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
