//! The `split` stage: the published train/val split of the release
//! (SCARED-C appendix, Table "Suggested train and validation split"), one
//! task over every sequence's registered frames; the lists, the counts, the
//! CSVs of every frame's files (the stereo release's too, with a `stereo`
//! stage in `after`) and `splits/report.json` are `domain::split::files`.
//! With a stereo stage, a sequence whose stereo task did not complete is
//! left out of every list and reported, so the lists always name the same
//! frames. With a `keyframe` stage in `after`, every sequence's keyframe is
//! a row (`kind` = `keyframe`), whatever became of its video frames: a
//! refused sequence and a keyframe-only one are in the split by their
//! keyframes.

use std::sync::Arc;

use super::common::params_json;
use super::frames::right_frame;
use super::reproject::{depth_path, frame_log_path, rgb_frame_path, scene_points_path};
use super::{PlanContext, StageKind, kinds};
use super::{keyframe, stereo};
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::report::Cause;
use crate::domain::reproject::release::ReleasePaths;
use crate::domain::split;
use crate::domain::split::assign::{FrameKind, ReleaseRow, SplitParams};
use crate::domain::split::files::{KeyframeSource, SplitSource, VideoSource};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

pub struct SplitStage;

impl StageKind for SplitStage {
    fn kind(&self) -> &'static str {
        kinds::SPLIT
    }

    fn version(&self) -> u32 {
        // 3: train.csv and val.csv. 4: keyframe rows and the `kind` column.
        4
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
        // So is the keyframe stage; with it every sequence's keyframe is a row.
        let keyframe_stage = ctx.optional_after_of_kind(decl, kinds::KEYFRAME)?;
        let task_of = |stage: &Option<String>, seq: &SequenceId| -> anyhow::Result<_> {
            let Some(stage) = stage else { return Ok(None) };
            let id = TaskId::new(stage, Some(&seq.rel_dir()));
            Ok(ctx
                .upstream_tasks(stage)?
                .iter()
                .any(|t| t.id == id)
                .then_some(id))
        };
        let mut sources = Vec::new();
        for seq in ctx.sequences() {
            let reproject = task_of(&Some(reproject_stage.clone()), seq)?;
            // Every published sequence has its stereo task: a missing one
            // is a pipeline error, never a sequence silently left out.
            let stereo = match (&reproject, &stereo_stage) {
                (Some(_), Some(st)) => Some(ctx.upstream_task(st, Some(seq))?),
                _ => None,
            };
            let keyframe = task_of(&keyframe_stage, seq)?;
            if reproject.is_none() && keyframe.is_none() {
                continue; // keyframe-only, and no keyframe stage
            }
            sources.push(Source {
                seq: *seq,
                reproject,
                stereo,
                keyframe,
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
    /// The sequence's video tasks (`None`: a keyframe-only sequence).
    reproject: Option<TaskId>,
    /// The sequence's stereo task, with a stereo stage.
    stereo: Option<TaskId>,
    /// The sequence's keyframe task, with a keyframe stage.
    keyframe: Option<TaskId>,
}

struct SplitAction {
    params: SplitParams,
    sources: Vec<Source>,
}

impl Action for SplitAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let sources = self.sources.iter().map(|s| s.resolve(ctx));
        let sources = sources.collect::<anyhow::Result<Vec<_>>>()?;
        split::run(ctx.out_dir(), &self.params, &sources)?;
        Ok(())
    }
}

impl Source {
    fn tasks(&self) -> impl Iterator<Item = &TaskId> + Clone {
        self.video_tasks().chain(&self.keyframe)
    }

    fn video_tasks(&self) -> impl Iterator<Item = &TaskId> + Clone {
        self.reproject.iter().chain(&self.stereo)
    }

    fn resolve<'a>(&'a self, ctx: &'a TaskContext) -> anyhow::Result<SplitSource<'a>> {
        let seq = self.seq;
        let cause = |t: &TaskId| ctx.incomplete().get(t).map(Cause::of);
        let video = match &self.reproject {
            None => VideoSource::Absent,
            Some(reproject) => match self.video_tasks().find_map(cause) {
                Some(cause) => VideoSource::Incomplete(cause),
                None => VideoSource::Published {
                    frame_log: ctx.upstream_file(reproject, &frame_log_path(&seq))?,
                    row: Box::new(move |f| {
                        let published =
                            |p: &str| self.video_tasks().any(|t| ctx.upstream_publishes(t, p));
                        // The right video frame is the frames stage's (which
                        // split does not depend on): listed whenever the
                        // stereo stage, which read it, published the frame.
                        let right = (self.stereo.is_some()).then(|| right_frame(&seq, f));
                        ReleaseRow {
                            image_right: right.unwrap_or_default(),
                            ..self.row(f).retain_paths(published)
                        }
                    }),
                },
            },
        };
        let keyframe = match &self.keyframe {
            None => KeyframeSource::Absent,
            Some(t) => match cause(t) {
                Some(cause) => KeyframeSource::Incomplete(cause),
                None => KeyframeSource::Published(Box::new(self.keyframe_row())),
            },
        };
        Ok(SplitSource {
            seq,
            video,
            keyframe,
        })
    }

    /// The keyframe's row: every path below `SEQ/keyframe/`, its frame 0,
    /// no `frame_data` (the keyframe is the poses' reference).
    fn keyframe_row(&self) -> ReleaseRow {
        let seq = &self.seq;
        ReleaseRow {
            sequence: *seq,
            frame: FrameIndex(0),
            kind: FrameKind::Keyframe,
            left: keyframe::stereo_left_path(seq),
            right: keyframe::stereo_right_path(seq),
            depth: keyframe::stereo_depth_path(seq),
            disparity: keyframe::stereo_disparity_path(seq),
            mask: keyframe::stereo_mask_path(seq),
            rectification: keyframe::rectification_path(seq),
            image: keyframe::left_path(seq),
            release_depth: keyframe::depth_path(seq),
            scene_points: keyframe::scene_points_path(seq),
            frame_data: String::new(),
            intrinsics: keyframe::intrinsics_path(seq),
            label_score_corrected: None,
            label_score_original: None,
            image_right: String::new(),
        }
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
            kind: FrameKind::Video,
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
            image_right: String::new(),
        }
    }
}
