//! The `stereo` stage: the stereo release of one sequence below
//! `SEQ/stereo/` (rectified pairs, float disparity and depth, validity
//! masks, `rectification.yaml`, `stereo.json`), written by
//! `domain::stereo::build` for every frame `reproject` published. A
//! refused or failed `reproject` skips the sequence (the engine does that).
//! Run after the `keyframe` stage, it reads the sequence's calibration
//! check (`keyframe.json`, `domain::witness::check_keyframe`) first and,
//! with `refuse_bad_calibration` (on by default), refuses a sequence whose
//! calibration failed it: its rectified pairs and disparity labels would be
//! wrong (issue 24). The refusal's reason carries the check's figures.

use serde::{Deserialize, Serialize};

use super::common::{action_for, params_json};
use super::frames::{frames_json, left_frame, right_frame};
use super::keyframe::summary_path as keyframe_summary;
use super::reproject::{frame_log_path, intrinsics_path, path_str, scene_points_path};
use super::{PlanContext, StageKind, kinds};
use crate::domain::core::json::read_json;
use crate::domain::core::paths::rel;
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::dataset::layout::Located;
use crate::domain::frames::video::FrameList;
use crate::domain::keyframe::release::KeyframeSummary;
use crate::domain::reproject::release::ReleaseProfile;
use crate::domain::stereo;
use crate::domain::stereo::build::{StereoFrameFiles, StereoInput, StereoSources};
use crate::domain::stereo::release::StereoPaths;
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct StereoStage;

/// The stage's `[params]`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StereoParams {
    /// Refuse a sequence whose calibration check (read from the `keyframe`
    /// stage, when it is in `after`) failed; off publishes it anyway, the
    /// check's flag still in the report.
    pub refuse_bad_calibration: bool,
    /// What is published: `compact` (the default) leaves out the rectified
    /// pair and the depth, which follow from the frames, the rectification
    /// and the disparity; `full` writes them (`domain::stereo::release`).
    pub profile: ReleaseProfile,
}

impl Default for StereoParams {
    fn default() -> Self {
        StereoParams {
            refuse_bad_calibration: true,
            profile: ReleaseProfile::default(),
        }
    }
}

fn paths(seq: &SequenceId) -> StereoPaths {
    StereoPaths::new(std::path::Path::new(&seq.rel_dir()))
}

/// Out-tree paths of the stereo release, for downstream stages.
pub fn left_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).left(f))
}

pub fn right_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).right(f))
}

pub fn disparity_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).disparity(f))
}

pub fn depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).depth(f))
}

pub fn mask_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).mask(f))
}

pub fn rectification_path(seq: &SequenceId) -> String {
    path_str(paths(seq).rectification())
}

pub fn summary_path(seq: &SequenceId) -> String {
    path_str(paths(seq).summary())
}

impl StageKind for StereoStage {
    fn kind(&self) -> &'static str {
        kinds::STEREO
    }

    fn version(&self) -> u32 {
        // 2: refuses a sequence whose calibration check failed.
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let frames_stage = ctx.after_of_kind(decl, kinds::FRAMES)?.name.clone();
        let reproject_stage = ctx.after_of_kind(decl, kinds::REPROJECT)?.name.clone();
        let keyframe_stage = ctx.optional_after_of_kind(decl, kinds::KEYFRAME)?;
        let root = ctx.dataset_root();
        let reproject_tasks = ctx.upstream_tasks(&reproject_stage)?;
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let reproject = TaskId::new(&reproject_stage, Some(&seq.rel_dir()));
            if !reproject_tasks.iter().any(|t| t.id == reproject) {
                continue; // keyframe-only sequence
            }
            let params: StereoParams = ctx.params(decl, Some(seq))?;
            let frames = ctx.upstream_task(&frames_stage, Some(seq))?;
            let keyframe = match &keyframe_stage {
                Some(k) => Some(ctx.upstream_task(k, Some(seq))?),
                None => None,
            };
            let located = Located::find(root, *seq);
            let (action, inputs) = action_for(&located, |l| {
                let calibration = rel(root, &l.files.calibration);
                let action = StereoAction {
                    seq: *seq,
                    frames: frames.clone(),
                    reproject: reproject.clone(),
                    keyframe: keyframe.clone(),
                    refuse_bad_calibration: params.refuse_bad_calibration,
                    profile: params.profile,
                    calibration: calibration.clone(),
                };
                Ok((action, vec![calibration]))
            });
            let key = params_json(&params)?;
            let mut t = ctx.task(decl, self.version(), Some(seq), key, action);
            t.inputs = inputs;
            t.deps = vec![frames, reproject];
            t.deps.extend(keyframe);
            tasks.push(t);
        }
        Ok(tasks)
    }
}

struct StereoAction {
    seq: SequenceId,
    frames: TaskId,
    reproject: TaskId,
    /// The sequence's keyframe task, whose `keyframe.json` holds the
    /// calibration check.
    keyframe: Option<TaskId>,
    refuse_bad_calibration: bool,
    profile: ReleaseProfile,
    calibration: String,
}

impl Action for StereoAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let seq = &self.seq;
        if let (Some(k), true) = (&self.keyframe, self.refuse_bad_calibration) {
            let summary: KeyframeSummary =
                read_json(&ctx.upstream_file(k, &keyframe_summary(seq))?)?;
            let check = &summary.calibration_check;
            if !check.passed {
                ctx.refuse(format!(
                    "the calibration check of the keyframe pair failed ({}): the rectified pairs \
                     and disparity labels would be wrong; `refuse_bad_calibration = false` \
                     publishes them anyway",
                    check.describe()
                ));
                return Ok(());
            }
        }
        let list: FrameList = read_json(&ctx.upstream_file(&self.frames, &frames_json(seq))?)?;
        let src = StereoSources {
            size: (list.width, list.height),
            calibration: ctx.input_path(&self.calibration)?,
            frame_log: ctx.upstream_file(&self.reproject, &frame_log_path(seq))?,
            intrinsics: ctx.upstream_file(&self.reproject, &intrinsics_path(seq))?,
        };
        let frame_files = |f| {
            Ok(StereoFrameFiles {
                left: ctx.upstream_file(&self.frames, &left_frame(seq, f))?,
                right: ctx.upstream_file(&self.frames, &right_frame(seq, f))?,
                scene_points: ctx.upstream_file(&self.reproject, &scene_points_path(seq, f))?,
            })
        };
        let seq_dir = std::path::PathBuf::from(seq.rel_dir());
        let release = stereo::run(ctx.out_dir(), &seq_dir, &src, self.profile, frame_files)?;
        // Each output names exactly what it was made from.
        let up = |t: &TaskId, p: String| UsedRef::Upstream(t.clone(), p);
        let used = |i: &StereoInput| match *i {
            StereoInput::Calibration => UsedRef::Input(self.calibration.clone()),
            StereoInput::FrameList => up(&self.frames, frames_json(seq)),
            StereoInput::FrameLog => up(&self.reproject, frame_log_path(seq)),
            StereoInput::Intrinsics => up(&self.reproject, intrinsics_path(seq)),
            StereoInput::LeftFrame(f) => up(&self.frames, left_frame(seq, f)),
            StereoInput::RightFrame(f) => up(&self.frames, right_frame(seq, f)),
            StereoInput::ScenePoints(f) => up(&self.reproject, scene_points_path(seq, f)),
        };
        for (out, inputs) in release.uses {
            ctx.note_uses(&path_str(out), inputs.iter().map(used).collect());
        }
        Ok(())
    }
}
