//! The `scale` stage: metric scale of a sequence's COLMAP model from the
//! keyframe's structured-light depth (SCARED-C §2.2, eq. 1: s = median(D /
//! D_hat) at the sparse points the keyframe sees, with the filters of
//! [`ScaleParams`]), then metric poses (eq. 2) relative to the keyframe.
//!
//! The work is `domain::scale::publish`. Outputs `SEQ/scale/scale.json` (the
//! scale and its diagnostics), `SEQ/scale/poses.json` (per frame
//! `cam_from_world` and `frame_from_kf`, mm), `SEQ/poses/colmap/*.bin` (the
//! winning model scaled to mm) and the TUM trajectories of the corrected
//! and of SCARED's kinematic poses (`SEQ/poses/trajectory_*.txt`).

use anyhow::Context;

use super::colmap::{model_dir, registration_json};
use super::common::{RelSource, action_for, params_json, write_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::colmap::driver::MODEL_FILES;
use crate::domain::colmap::driver::Registration;
use crate::domain::core::json::read_json;
use crate::domain::core::paths::rel;
use crate::domain::core::types::SequenceId;
use crate::domain::dataset::layout::{Located, stage_dir};
use crate::domain::scale;
use crate::domain::scale::publish::ScaleInput;
use crate::domain::scale::recover::ScaleParams;
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct ScaleStage;

pub fn scale_json(seq: &SequenceId) -> String {
    stage_dir(seq, "scale/scale.json")
}

pub fn poses_json(seq: &SequenceId) -> String {
    stage_dir(seq, "scale/poses.json")
}

/// The metric COLMAP model's directory (`cameras.bin`, `images.bin`, `points3D.bin`).
pub fn metric_model_dir(seq: &SequenceId) -> String {
    stage_dir(seq, "poses/colmap")
}

/// The TUM trajectory of the corrected (metric COLMAP) poses.
pub fn corrected_trajectory(seq: &SequenceId) -> String {
    stage_dir(seq, "poses/trajectory_corrected.txt")
}

/// The TUM trajectory of SCARED's kinematic poses.
pub fn kinematic_trajectory(seq: &SequenceId) -> String {
    stage_dir(seq, "poses/trajectory_kinematic.txt")
}

impl StageKind for ScaleStage {
    fn kind(&self) -> &'static str {
        kinds::SCALE
    }

    fn version(&self) -> u32 {
        // 2: scale.json has the ratio histogram.
        // 3: the metric COLMAP model and the TUM trajectories.
        3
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
                let frame_data =
                    (l.files.frame_data.clone()).context("a sequence with video has frame_data")?;
                let frame_data_inputs = Located::source_inputs(root, &frame_data);
                let action = ScaleAction {
                    seq: *seq,
                    colmap_task: colmap_task.clone(),
                    depth: rel(root, &l.files.left_depth),
                    frame_data: RelSource::new(root, &frame_data),
                    frame_data_inputs: frame_data_inputs.clone(),
                    params: params.clone(),
                };
                let mut inputs = vec![rel(root, &l.files.left_depth)];
                inputs.extend(frame_data_inputs);
                Ok((action, inputs))
            });
            let key = params_json(&params)?;
            let mut t = ctx.task(decl, self.version(), Some(seq), key, action);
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
    /// SCARED's per-frame kinematic poses and timestamps (the trajectories).
    frame_data: RelSource,
    frame_data_inputs: Vec<String>,
    params: ScaleParams,
}

impl Action for ScaleAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let seq = &self.seq;
        let up = |rel: &str| ctx.upstream_file(&self.colmap_task, rel);
        let registration: Registration = read_json(&up(&registration_json(seq))?)?;
        // The gate published this model on the points its filters kept; a
        // scale from other points would not be the scale it judged.
        if let Some(w) = registration
            .winner
            .and_then(|w| registration.attempts.get(w))
        {
            let judged = &w.params.gate.points;
            anyhow::ensure!(
                judged.same_filters(&self.params),
                "{seq}: the scale stage's point filters ({}) are not the ones the colmap gate \
                 judged this model with ({}); set the same values in the colmap stage's \
                 [params.gate.points]",
                self.params.describe_filters(),
                judged.describe_filters()
            );
        }
        // The model is read as a directory: every file of it must be a
        // declared upstream output.
        let model_files: Vec<_> = (MODEL_FILES.iter())
            .map(|f| up(&format!("{}/{f}", model_dir(seq))))
            .collect::<anyhow::Result<_>>()?;
        let out = ctx.out_dir();
        let record = scale::run(&ScaleInput {
            model_dir: model_files[0].parent().context("model directory")?,
            registered: &registration.registered,
            depth: ctx.input_path(&self.depth)?,
            params: &self.params,
            frame_data: self.frame_data.resolve(ctx)?,
            label: seq.to_string(),
            poses_json: out.join(poses_json(seq)),
            metric_model: out.join(metric_model_dir(seq)),
            corrected_trajectory: out.join(corrected_trajectory(seq)),
            kinematic_trajectory: out.join(kinematic_trajectory(seq)),
        })?;
        write_json(ctx, &scale_json(seq), &record)?;
        self.note_provenance(ctx);
        Ok(())
    }
}

impl ScaleAction {
    /// What each output was made from: the scale and poses from the model
    /// and the keyframe depth; the kinematic trajectory from frame_data alone.
    fn note_provenance(&self, ctx: &mut TaskContext) {
        let seq = &self.seq;
        let upstream = MODEL_FILES.map(|f| format!("{}/{f}", model_dir(seq)));
        let mut metric: Vec<UsedRef> = (upstream.into_iter().chain([registration_json(seq)]))
            .map(|u| UsedRef::Upstream(self.colmap_task.clone(), u))
            .collect();
        metric.push(UsedRef::Input(self.depth.clone()));
        let frame_data = self.frame_data_inputs.iter().cloned().map(UsedRef::Input);
        let mut notes = vec![
            (scale_json(seq), metric.clone()),
            (poses_json(seq), metric.clone()),
            (kinematic_trajectory(seq), frame_data.clone().collect()),
        ];
        for f in MODEL_FILES {
            notes.push((format!("{}/{f}", metric_model_dir(seq)), metric.clone()));
        }
        // The corrected trajectory is stamped with frame_data's timestamps.
        notes.push((
            corrected_trajectory(seq),
            metric.into_iter().chain(frame_data).collect(),
        ));
        for (out, used) in notes {
            ctx.note_uses(&out, used);
        }
    }
}
