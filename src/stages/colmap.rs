//! The `colmap` stage: real COLMAP on a sequence's left frames plus its
//! keyframe image (SCARED-C §2.1), one shared PINHOLE camera seeded from
//! that dataset's own calibration (M1 of its `endoscope_calibration.yaml`),
//! refined in bundle adjustment by default.
//!
//! Outputs `SEQ/colmap/sparse/0/{cameras,images,points3D}.bin` (the largest
//! model that holds the keyframe, as COLMAP wrote it) and
//! `SEQ/colmap/registration.json` (registered frames and the excluded ones
//! with the reason). COLMAP's logs go to `logs/colmap/SEQ/STEP.log`. The
//! database and image links live in a scratch directory, not in the outputs.
//!
//! Sequences without a video (keyframe only) get no COLMAP task.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::frames::{FrameList, frames_json, left_frame};
use super::sequence::{Located, action_for, params_json, read_json, rel, stage_dir, write_json};
use super::{PlanContext, StageKind};
use crate::domain::colmap::{
    ColmapParams, ColmapVersion, ColmapWorkspace, FrameExclusion, feature_counts_from_log,
    plan_colmap, select_model,
};
use crate::domain::opencv_yaml::read_calibration;
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct ColmapStage;

/// `SEQ/colmap/registration.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Registration {
    /// How many models the mapper made.
    pub models_found: usize,
    pub registered: Vec<FrameIndex>,
    pub excluded: Vec<FrameExclusion>,
}

pub fn model_dir(seq: &SequenceId) -> String {
    stage_dir(seq, "colmap/sparse/0")
}

pub fn registration_json(seq: &SequenceId) -> String {
    stage_dir(seq, "colmap/registration.json")
}

const MODEL_FILES: [&str; 3] = ["cameras.bin", "images.bin", "points3D.bin"];

impl StageKind for ColmapStage {
    fn kind(&self) -> &'static str {
        "colmap"
    }

    fn version(&self) -> u32 {
        1
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let frames_stage = ctx.after_of_kind(decl, "frames")?.name.clone();
        let root = ctx.dataset_root();
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let mut params: ColmapParams = ctx.params(decl, Some(seq))?;
            // COLMAP's thread count is the task's declared threads, so the
            // scheduler's budget and COLMAP agree.
            params.threads = decl.resources.threads;
            params
                .validate()
                .with_context(|| format!("stages.{}.params", decl.name))?;
            let located = Located::find(root, *seq);
            if let Ok(l) = &located
                && l.files.video.is_none()
            {
                tracing::info!("{seq}: keyframe only (no video), no colmap task");
                continue;
            }
            let frames_task = ctx.upstream_task(&frames_stage, Some(seq))?;
            let (action, inputs) = action_for(&located, |l| {
                let action = ColmapAction {
                    seq: *seq,
                    frames_task: frames_task.clone(),
                    keyframe_image: rel(root, &l.files.left_image),
                    calibration: rel(root, &l.files.calibration),
                    params: params.clone(),
                };
                let inputs = vec![
                    rel(root, &l.files.left_image),
                    rel(root, &l.files.calibration),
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
            t.inputs = inputs;
            t.deps = vec![frames_task];
            t.tools = vec!["colmap".to_string()];
            tasks.push(t);
        }
        Ok(tasks)
    }
}

struct ColmapAction {
    seq: SequenceId,
    frames_task: TaskId,
    keyframe_image: String,
    calibration: String,
    params: ColmapParams,
}

impl Action for ColmapAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let list: FrameList =
            read_json(&ctx.upstream_file(&self.frames_task, &frames_json(&self.seq))?)?;
        let calib = read_calibration(&ctx.input_path(&self.calibration)?, list.width, list.height)?;
        let frames: Vec<(FrameIndex, PathBuf)> = list
            .frames
            .iter()
            .map(|f| {
                Ok((
                    *f,
                    ctx.upstream_file(&self.frames_task, &left_frame(&self.seq, *f))?,
                ))
            })
            .collect::<anyhow::Result<_>>()?;
        let program = Path::new("colmap");
        let version = ColmapVersion::probe(program)?;
        let scratch = tempfile::Builder::new()
            .prefix("scaredc-colmap-")
            .tempdir()
            .context("creating a scratch directory for colmap")?;
        let ws = ColmapWorkspace::new(scratch.path());
        let keyframe = ctx.input_path(&self.keyframe_image)?;
        let linked = ws.link_images(&frames, &keyframe, &calib.left)?;
        let mut plan = plan_colmap(program, version, &self.params, &ws, &calib.left, &linked)?;
        plan.prepare()?;
        let log_dir = format!("logs/colmap/{}", self.seq.rel_dir());
        let mut extractor_log = String::new();
        let mut logs = Vec::new();
        for step in &mut plan.steps {
            let log = format!("{log_dir}/{}.log", step.name);
            logs.push(log.clone());
            ctx.run_command(&mut step.command, &log)?;
            if step.name == "feature_extractor" {
                extractor_log = std::fs::read_to_string(ctx.out_dir().join(&log))?;
            }
        }
        let counts = feature_counts_from_log(&extractor_log);
        let chosen = select_model(
            &ws.sparse_dir(),
            &linked,
            &counts,
            self.params.min_registered,
        )
        .with_context(|| {
            format!(
                "registering {} with {} frames",
                keyframe.display(),
                linked.len()
            )
        })?;
        let out_model = ctx.out_dir().join(model_dir(&self.seq));
        std::fs::create_dir_all(&out_model)?;
        for f in MODEL_FILES {
            std::fs::copy(chosen.model_dir.join(f), out_model.join(f))
                .with_context(|| format!("copying {} of {}", f, chosen.model_dir.display()))?;
        }
        let registration = Registration {
            models_found: chosen.models_found,
            registered: chosen.frame_image_ids.keys().copied().collect(),
            excluded: chosen.exclusions.clone(),
        };
        write_json(ctx, &registration_json(&self.seq), &registration)?;

        // What COLMAP saw: the left frames listed in frames.json, the
        // keyframe image, and the calibration its camera is seeded from
        // (never the right frames).
        let mut used = vec![
            UsedRef::Input(self.keyframe_image.clone()),
            UsedRef::Input(self.calibration.clone()),
            UsedRef::Upstream(self.frames_task.clone(), frames_json(&self.seq)),
        ];
        used.extend(
            list.frames
                .iter()
                .map(|f| UsedRef::Upstream(self.frames_task.clone(), left_frame(&self.seq, *f))),
        );
        let outputs = MODEL_FILES
            .iter()
            .map(|f| format!("{}/{f}", model_dir(&self.seq)))
            .chain([registration_json(&self.seq)])
            .chain(logs);
        for out in outputs {
            ctx.note_uses(&out, used.clone());
        }
        Ok(())
    }
}
