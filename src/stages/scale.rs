//! The `scale` stage: metric scale of a sequence's COLMAP model from the
//! keyframe's structured-light depth (SCARED-C §2.2, eq. 1: s = median(D /
//! D_hat) at the sparse points the keyframe sees, with the filters of
//! [`ScaleParams`]), then metric poses (eq. 2) relative to the keyframe.
//!
//! Outputs `SEQ/scale/scale.json` (the scale and its diagnostics, also
//! written when the recovery is refused, beside the error) and
//! `SEQ/scale/poses.json` (per frame `cam_from_world` and `frame_from_kf`, mm),
//! and the metric poses in standard formats: `SEQ/poses/colmap/*.bin`, the
//! winning COLMAP model with translations and points scaled to mm (COLMAP's
//! world frame, as `cam_from_world` in poses.json), and TUM trajectories
//! (`domain::trajectory`; camera-to-world, world = the keyframe camera, mm)
//! of the corrected poses (`SEQ/poses/trajectory_corrected.txt`) and of
//! SCARED's kinematic ones (`SEQ/poses/trajectory_kinematic.txt`), stamped
//! with `frame_data`'s timestamps.

use std::collections::BTreeMap;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::colmap::{Registration, model_dir, registration_json};
use super::sequence::{
    Located, RelSource, action_for, params_json, read_json, rel, stage_dir, write_json,
};
use super::{PlanContext, StageKind, kinds};
use crate::domain::colmap::{ImageRole, Model, parse_image_name};
use crate::domain::geometry::Rigid3;
use crate::domain::scale::{MetricPoses, ScaleDiagnostics, ScaleParams, recover_scale};
use crate::domain::scared::read_keyframe_depth;
use crate::domain::trajectory::{TumPose, write_tum};
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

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

const MODEL_FILES: [&str; 3] = ["cameras.bin", "images.bin", "points3D.bin"];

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
                let frame_data = l
                    .files
                    .frame_data
                    .clone()
                    .context("a sequence with video has frame_data")?;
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
    /// SCARED's per-frame kinematic poses and timestamps (the trajectories).
    frame_data: RelSource,
    frame_data_inputs: Vec<String>,
    params: ScaleParams,
}

impl Action for ScaleAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let registration: Registration =
            read_json(&ctx.upstream_file(&self.colmap_task, &registration_json(&self.seq))?)?;
        // The model is read as a directory: every file of it must be a
        // declared upstream output.
        let mut model_files = Vec::new();
        for f in MODEL_FILES {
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
        )?;
        model
            .scaled(recovery.scale)
            .write_binary(&ctx.out_dir().join(metric_model_dir(&self.seq)))?;
        self.write_trajectories(ctx, &poses, &model)?;
        self.note_provenance(ctx);
        Ok(())
    }
}

impl ScaleAction {
    /// The corrected and the kinematic trajectory, TUM, stamped with
    /// `frame_data`'s timestamps.
    fn write_trajectories(
        &self,
        ctx: &TaskContext,
        poses: &MetricPoses,
        model: &Model,
    ) -> anyhow::Result<()> {
        let camera = model
            .cameras
            .values()
            .next()
            .context("the model has no camera")?;
        let kinematic = self
            .frame_data
            .resolve(ctx)?
            .read_all_frame_data(camera.width as u32, camera.height as u32)?;
        let stamps: BTreeMap<FrameIndex, i64> = kinematic
            .iter()
            .map(|(f, fd)| (*f, fd.timestamp_us))
            .collect();
        let corrected: Vec<TumPose> = poses
            .frames
            .iter()
            .map(|(f, p)| {
                Ok(TumPose {
                    timestamp_us: *stamps
                        .get(f)
                        .with_context(|| format!("frame {f} has no frame_data"))?,
                    world_from_cam: p.frame_from_kf.inverse(),
                })
            })
            .collect::<anyhow::Result<_>>()?;
        let kinematic: Vec<TumPose> = kinematic
            .iter()
            .map(|(_, fd)| TumPose {
                timestamp_us: fd.timestamp_us,
                world_from_cam: fd.frame_from_kf.inverse(),
            })
            .collect();
        let path = ctx.out_dir().join(corrected_trajectory(&self.seq));
        std::fs::create_dir_all(path.parent().context("dir")?)?;
        write_tum(
            &path,
            &format!("{}: corrected poses (COLMAP, metric scale)", self.seq),
            &corrected,
        )?;
        write_tum(
            &ctx.out_dir().join(kinematic_trajectory(&self.seq)),
            &format!(
                "{}: SCARED's kinematic poses (frame_data camera-pose)",
                self.seq
            ),
            &kinematic,
        )?;
        Ok(())
    }

    /// What each output was made from: the scale and poses from the model
    /// and the keyframe depth; the kinematic trajectory from frame_data alone.
    fn note_provenance(&self, ctx: &mut TaskContext) {
        let seq = &self.seq;
        let mut metric: Vec<UsedRef> = MODEL_FILES
            .iter()
            .map(|f| UsedRef::Upstream(self.colmap_task.clone(), format!("{}/{f}", model_dir(seq))))
            .collect();
        metric.push(UsedRef::Upstream(
            self.colmap_task.clone(),
            registration_json(seq),
        ));
        metric.push(UsedRef::Input(self.depth.clone()));
        let frame_data: Vec<UsedRef> = self
            .frame_data_inputs
            .iter()
            .cloned()
            .map(UsedRef::Input)
            .collect();
        let mut notes = vec![
            (scale_json(seq), metric.clone()),
            (poses_json(seq), metric.clone()),
            (kinematic_trajectory(seq), frame_data.clone()),
        ];
        for f in MODEL_FILES {
            notes.push((format!("{}/{f}", metric_model_dir(seq)), metric.clone()));
        }
        let mut corrected = metric;
        corrected.extend(frame_data); // the timestamps
        notes.push((corrected_trajectory(seq), corrected));
        for (out, used) in notes {
            ctx.note_uses(&out, used);
        }
    }
}
