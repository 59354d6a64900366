//! The `keyframe` stage: every sequence's keyframe pair with its
//! structured-light depth, below `SEQ/keyframe/` (`domain::keyframe::release`
//! writes it). It depends only on the dataset's keyframe files
//! (`Left_Image.png`, `Right_Image.png`, `left_depth_map.tiff`,
//! `endoscope_calibration.yaml`), never on a pose, so a sequence whose
//! COLMAP is refused, or that has no video, still publishes its keyframe.
//! A sequence whose keyframe files cannot be located gets a task that fails
//! with that error, as every SCARED stage's does. The keyframe's
//! `keyframe.json` carries the sequence's calibration check (the pair's own
//! stereo matches against the rows and the scan; issue 24), which the
//! `stereo` stage reads when it runs after this one.

use serde::{Deserialize, Serialize};

use super::common::{action_for, params_json};
use super::reproject::path_str;
use super::{PlanContext, StageKind, kinds};
use crate::domain::core::paths::rel;
use crate::domain::core::types::SequenceId;
use crate::domain::dataset::layout::Located;
use crate::domain::keyframe;
use crate::domain::keyframe::release::{KeyframeInput, KeyframePaths, KeyframeSources};
use crate::domain::witness::CalibrationThresholds;
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskSpec, UsedRef};

pub struct KeyframeStage;

/// The stage's `[params]`: the calibration check's limits
/// (`calibration_check`, [`CalibrationThresholds`], measured defaults).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeyframeParams {
    pub calibration_check: CalibrationThresholds,
}

fn paths(seq: &SequenceId) -> KeyframePaths {
    KeyframePaths::new(std::path::Path::new(&seq.rel_dir()))
}

/// Out-tree paths of a sequence's keyframe, for downstream stages.
pub fn left_path(seq: &SequenceId) -> String {
    path_str(paths(seq).left())
}

pub fn depth_path(seq: &SequenceId) -> String {
    path_str(paths(seq).depth())
}

pub fn scene_points_path(seq: &SequenceId) -> String {
    path_str(paths(seq).scene_points())
}

pub fn intrinsics_path(seq: &SequenceId) -> String {
    path_str(paths(seq).intrinsics())
}

pub fn stereo_left_path(seq: &SequenceId) -> String {
    path_str(paths(seq).stereo_left())
}

pub fn stereo_right_path(seq: &SequenceId) -> String {
    path_str(paths(seq).stereo_right())
}

pub fn stereo_disparity_path(seq: &SequenceId) -> String {
    path_str(paths(seq).stereo_disparity())
}

pub fn stereo_depth_path(seq: &SequenceId) -> String {
    path_str(paths(seq).stereo_depth())
}

pub fn stereo_mask_path(seq: &SequenceId) -> String {
    path_str(paths(seq).stereo_mask())
}

pub fn rectification_path(seq: &SequenceId) -> String {
    path_str(paths(seq).rectification())
}

pub fn summary_path(seq: &SequenceId) -> String {
    path_str(paths(seq).summary())
}

impl StageKind for KeyframeStage {
    fn kind(&self) -> &'static str {
        kinds::KEYFRAME
    }

    fn version(&self) -> u32 {
        // 2: the calibration check in keyframe.json.
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let root = ctx.dataset_root();
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let params: KeyframeParams = ctx.params(decl, Some(seq))?;
            let located = Located::find(root, *seq);
            let (action, inputs) = action_for(&located, |l| {
                let f = &l.files;
                let action = KeyframeAction {
                    seq: *seq,
                    thresholds: params.calibration_check,
                    calibration: rel(root, &f.calibration),
                    left_image: rel(root, &f.left_image),
                    right_image: rel(root, &f.right_image),
                    left_depth: rel(root, &f.left_depth),
                };
                let inputs = vec![
                    action.calibration.clone(),
                    action.left_image.clone(),
                    action.right_image.clone(),
                    action.left_depth.clone(),
                ];
                Ok((action, inputs))
            });
            let mut t = ctx.task(
                decl,
                self.version(),
                Some(seq),
                params_json(&params)?,
                action,
            );
            // No deps: the keyframe reads only the dataset.
            t.inputs = inputs;
            tasks.push(t);
        }
        Ok(tasks)
    }
}

struct KeyframeAction {
    seq: SequenceId,
    thresholds: CalibrationThresholds,
    calibration: String,
    left_image: String,
    right_image: String,
    left_depth: String,
}

impl KeyframeAction {
    fn input(&self, i: &KeyframeInput) -> &str {
        match i {
            KeyframeInput::Calibration => &self.calibration,
            KeyframeInput::LeftImage => &self.left_image,
            KeyframeInput::RightImage => &self.right_image,
            KeyframeInput::LeftDepth => &self.left_depth,
        }
    }
}

impl Action for KeyframeAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let src = KeyframeSources {
            calibration: ctx.input_path(&self.calibration)?,
            left_image: ctx.input_path(&self.left_image)?,
            right_image: ctx.input_path(&self.right_image)?,
            left_depth: ctx.input_path(&self.left_depth)?,
        };
        let seq_dir = std::path::PathBuf::from(self.seq.rel_dir());
        let release = keyframe::run(ctx.out_dir(), &seq_dir, &src, &self.thresholds)?;
        // Each output names exactly the keyframe files it was made from.
        for (out, inputs) in release.uses {
            let used = inputs
                .iter()
                .map(|i| UsedRef::Input(self.input(i).to_string()));
            ctx.note_uses(&path_str(out), used.collect());
        }
        Ok(())
    }
}
