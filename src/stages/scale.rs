//! The `scale` stage: metric scale of a sequence's COLMAP model from the
//! keyframe's structured-light depth (SCARED-C §2.2, eq. 1: s = median(D /
//! D_hat) at the sparse points the keyframe sees, with the filters of
//! [`ScaleParams`]), then metric poses (eq. 2) relative to the keyframe.
//!
//! Outputs `SEQ/scale/scale.json` (the scale and its diagnostics, also
//! written when the recovery is refused, beside the error) and
//! `SEQ/scale/poses.json` (per frame `cam_from_world` and `frame_from_kf`, mm).

use std::collections::BTreeMap;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::colmap::{Registration, model_dir, registration_json};
use super::sequence::{Located, action_for, params_json, read_json, rel, stage_dir, write_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::colmap::{ImageRole, Model, parse_image_name};
use crate::domain::geometry::Rigid3;
use crate::domain::scale::{MetricPoses, ScaleDiagnostics, ScaleParams, recover_scale};
use crate::domain::scared::read_keyframe_depth;
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

pub struct ScaleStage;

/// `SEQ/scale/scale.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScaleRecord {
    pub scale: f64,
    pub diagnostics: ScaleDiagnostics,
}

pub fn scale_json(seq: &SequenceId) -> String {
    stage_dir(seq, "scale/scale.json")
}

pub fn poses_json(seq: &SequenceId) -> String {
    stage_dir(seq, "scale/poses.json")
}

impl StageKind for ScaleStage {
    fn kind(&self) -> &'static str {
        kinds::SCALE
    }

    fn version(&self) -> u32 {
        // 2: scale.json has the ratio histogram.
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let colmap_stage = ctx.after_of_kind(decl, kinds::COLMAP)?.name.clone();
        let root = ctx.dataset_root();
        let colmap_tasks = ctx.upstream_tasks(&colmap_stage)?;
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let colmap_task = TaskId::new(&colmap_stage, Some(&seq.rel_dir()));
            if !colmap_tasks.iter().any(|t| t.id == colmap_task) {
                continue; // keyframe-only sequence
            }
            let params: ScaleParams = ctx.params(decl, Some(seq))?;
            let located = Located::find(root, *seq);
            let (action, inputs) = action_for(&located, |l| {
                let action = ScaleAction {
                    seq: *seq,
                    colmap_task: colmap_task.clone(),
                    depth: rel(root, &l.files.left_depth),
                    params: params.clone(),
                };
                Ok((action, vec![rel(root, &l.files.left_depth)]))
            });
            let mut t = ctx.task(
                decl,
                self.version(),
                Some(seq),
                params_json(&params)?,
                action,
            );
            t.inputs = inputs;
            t.deps = vec![colmap_task];
            tasks.push(t);
        }
        Ok(tasks)
    }
}

struct ScaleAction {
    seq: SequenceId,
    colmap_task: TaskId,
    depth: String,
    params: ScaleParams,
}

impl Action for ScaleAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let registration: Registration =
            read_json(&ctx.upstream_file(&self.colmap_task, &registration_json(&self.seq))?)?;
        // The model is read as a directory: every file of it must be a
        // declared upstream output.
        let mut model_files = Vec::new();
        for f in ["cameras.bin", "images.bin", "points3D.bin"] {
            model_files.push(
                ctx.upstream_file(&self.colmap_task, &format!("{}/{f}", model_dir(&self.seq)))?,
            );
        }
        let dir = model_files[0].parent().context("model directory")?;
        let model = Model::read_binary(dir)?;
        let depth_path = ctx.input_path(&self.depth)?;
        let depth = read_keyframe_depth(&depth_path)?;

        let mut keyframe = None;
        let mut frames: BTreeMap<FrameIndex, Rigid3> = BTreeMap::new();
        for image in model.images.values() {
            match parse_image_name(&image.name) {
                Some(ImageRole::Keyframe) => keyframe = Some(image),
                Some(ImageRole::Frame(f)) => {
                    frames.insert(f, image.cam_from_world());
                }
                None => anyhow::bail!("{}: unexpected image {:?}", dir.display(), image.name),
            }
        }
        let keyframe = keyframe
            .with_context(|| format!("{}: the keyframe is not in the model", dir.display()))?;
        let registered: Vec<FrameIndex> = frames.keys().copied().collect();
        if registered != registration.registered {
            anyhow::bail!(
                "{}: the model's frames disagree with registration.json",
                dir.display()
            );
        }
        let recovery = match recover_scale(&model, keyframe, &depth, &self.params) {
            Ok(r) => r,
            Err(e) => {
                // Keep the evidence beside the error, but the task still fails:
                // a bad scale is never published.
                if let Some(d) = e.diagnostics() {
                    tracing::warn!("{}: scale refused: {}", self.seq, serde_json::to_string(d)?);
                }
                return Err(e).with_context(|| {
                    format!("scale recovery for {} ({})", self.seq, depth_path.display())
                });
            }
        };
        let poses = MetricPoses::from_unscaled(
            &keyframe.cam_from_world(),
            &frames,
            recovery.scale,
            recovery.intrinsics,
        );
        let poses_path = ctx.out_dir().join(poses_json(&self.seq));
        std::fs::create_dir_all(poses_path.parent().context("poses dir")?)?;
        poses.write_json(&poses_path)?;
        write_json(
            ctx,
            &scale_json(&self.seq),
            &ScaleRecord {
                scale: recovery.scale,
                diagnostics: recovery.diagnostics,
            },
        )
    }
}
