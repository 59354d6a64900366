//! The `split` stage: the published train/val split of the release
//! (SCARED-C appendix, Table "Suggested train and validation split"), one
//! task over every sequence's registered frames; the lists, the counts, the
//! CSVs of every frame's files (the stereo release's too, with a `stereo`
//! stage in `after`) and `splits/report.json` are `domain::split_files`.
//! With a stereo stage, a sequence whose stereo task did not complete is
//! left out of every list and reported, so the lists always name the same
//! frames.

use std::sync::Arc;

use super::report::Cause;
use super::reproject::{depth_path, frame_log_path, rgb_frame_path, scene_points_path};
use super::sequence::params_json;
use super::stereo;
use super::{PlanContext, StageKind, kinds};
use crate::domain::release::ReleasePaths;
use crate::domain::split::{ReleaseRow, SplitParams};
use crate::domain::split_files::{SplitSource, write_split};
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

pub struct SplitStage;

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
            let reproject = t.id.clone();
            sources.push(Source {
                seq,
                reproject,
                stereo,
            });
        }
        let deps = sources.iter().flat_map(|s| s.tasks().cloned()).collect();
        let params_key = params_json(&params)?;
        let action = Arc::new(SplitAction { params, sources });
        let t = ctx.task(decl, self.version(), None, params_key, action);
        // The split covers the sequences that made it and lists the others.
        Ok(vec![TaskSpec {
            deps,
            aggregate: true,
            ..t
        }])
    }
}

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
        let sources = self.sources.iter().map(|s| s.resolve(ctx));
        let sources = sources.collect::<anyhow::Result<Vec<_>>>()?;
        write_split(ctx.out_dir(), &self.params, &sources)?;
        Ok(())
    }
}

impl Source {
    fn tasks(&self) -> impl Iterator<Item = &TaskId> + Clone {
        std::iter::once(&self.reproject).chain(&self.stereo)
    }

    fn resolve(&self, ctx: &TaskContext) -> anyhow::Result<SplitSource<'_>> {
        let seq = self.seq;
        if let Some(i) = self.tasks().find_map(|t| ctx.incomplete().get(t)) {
            let cause = Cause::of(i);
            return Ok(SplitSource::Incomplete { seq, cause });
        }
        let frame_log = ctx.upstream_file(&self.reproject, &frame_log_path(&seq))?;
        let row = Box::new(move |f| self.row(f));
        Ok(SplitSource::Published {
            seq,
            frame_log,
            row,
        })
    }

    /// Every path of frame `f` (stereo ones empty without a stereo task).
    fn row(&self, f: FrameIndex) -> ReleaseRow {
        let seq = &self.seq;
        let release = ReleasePaths::new(std::path::Path::new(&seq.rel_dir()));
        let p = |path: std::path::PathBuf| path.to_string_lossy().into_owned();
        let stereo = |path: fn(&SequenceId, _) -> String| {
            self.stereo
                .as_ref()
                .map(|_| path(seq, f))
                .unwrap_or_default()
        };
        ReleaseRow {
            sequence: *seq,
            frame: f,
            left: stereo(stereo::left_path),
            right: stereo(stereo::right_path),
            depth: stereo(stereo::depth_path),
            disparity: stereo(stereo::disparity_path),
            mask: stereo(stereo::mask_path),
            rectification: (self.stereo.as_ref())
                .map(|_| stereo::rectification_path(seq))
                .unwrap_or_default(),
            image: rgb_frame_path(seq, f),
            release_depth: depth_path(seq, f),
            scene_points: scene_points_path(seq, f),
            frame_data: p(release.frame_data(f)),
            intrinsics: p(release.intrinsics()),
            label_score_corrected: None,
            label_score_original: None,
        }
    }
}
