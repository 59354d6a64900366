//! The `colmap` stage: real COLMAP on a sequence's left frames plus its
//! keyframe image (SCARED-C §2.1), one shared PINHOLE camera seeded from
//! that dataset's own calibration (M1 of its `endoscope_calibration.yaml`),
//! refined in bundle adjustment by default.
//!
//! Registration is a ladder of attempts judged by a quality gate on the
//! keyframe's structured-light depth (`domain::colmap::ladder`, driven by
//! `domain::colmap::driver`). A sequence no attempt gets through is
//! *refused* (`TaskContext::refuse`): its `registration.json` is published
//! as evidence, its model is not, and the stages after it skip it.
//!
//! Outputs `SEQ/colmap/sparse/0/{cameras,images,points3D}.bin` (the largest
//! model that holds the keyframe, of the winning attempt, as COLMAP wrote
//! it) and `SEQ/colmap/registration.json` (registered frames and the
//! excluded ones with the reason, every attempt with its params, outcome and
//! gate figures, and the winner). Wall times per attempt go to
//! `logs/colmap/SEQ/ladder_timings.json`. COLMAP's logs go to `logs/colmap/SEQ/STEP.log`. The
//! database and image links live in a scratch directory, not in the outputs.
//!
//! Sequences without a video (keyframe only) get no COLMAP task.

use anyhow::Context;

use super::common::{action_for, params_json, write_json};
use super::frames::{frames_json, left_frame};
use super::{PlanContext, StageKind, kinds};
use crate::domain::colmap;
use crate::domain::colmap::ColmapParams;
use crate::domain::colmap::driver::{LadderInput, StepStopped};
use crate::domain::colmap::params::{Auto, MAP_SUBSET_FROM_FRAMES, MAP_SUBSET_STRIDE};
use crate::domain::core::json::read_json;
use crate::domain::core::paths::rel;
use crate::domain::core::types::SequenceId;
use crate::domain::dataset::layout::{Located, stage_dir};
use crate::domain::frames::video::FrameList;
use crate::engine::child::CommandStopped;
use crate::engine::config::StageDecl;
use crate::engine::key::LOG_DIR;
use crate::engine::task::{Action, ResolvedParam, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct ColmapStage;

pub fn model_dir(seq: &SequenceId) -> String {
    stage_dir(seq, "colmap/sparse/0")
}

pub fn registration_json(seq: &SequenceId) -> String {
    stage_dir(seq, "colmap/registration.json")
}

impl StageKind for ColmapStage {
    fn kind(&self) -> &'static str {
        kinds::COLMAP
    }

    fn version(&self) -> u32 {
        // 2: the registration ladder and its gate; registration.json lists the attempts.
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let frames_stage = ctx.after_of_kind(decl, kinds::FRAMES)?.name.clone();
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
            let key_params = params_json(&params)?;
            let mut resolved = std::collections::BTreeMap::new();
            let (action, inputs) = action_for(&located, |l| {
                let mut params = params.clone();
                // `auto` params are resolved from the images at plan time,
                // so the resolved value is in the key and `explain` shows it.
                let (w, h) = l.files.image_size()?;
                for r in params.resolve_auto(w, h) {
                    resolved.insert(r.name.to_string(), auto(r.value, w, h));
                }
                // A value given with one resolved from the images (say
                // `map_every` against an `auto` overlap) is checked now.
                params.validate().with_context(|| {
                    format!(
                        "stages.{}.params, as resolved for {w}x{h} images",
                        decl.name
                    )
                })?;
                if params.map_every == Auto::Auto {
                    // The frame count is known when the task runs; the rule
                    // is shown, the value is in registration.json.
                    resolved.insert("map_every".to_string(), map_every_rule());
                }
                let f = &l.files;
                let inputs = [&f.left_image, &f.left_depth, &f.calibration].map(|p| rel(root, p));
                let [keyframe_image, keyframe_depth, calibration] = inputs.clone();
                let action = ColmapAction {
                    seq: *seq,
                    frames_task: frames_task.clone(),
                    keyframe_image,
                    keyframe_depth,
                    calibration,
                    params,
                };
                Ok((action, inputs.to_vec()))
            });
            let mut t = ctx.task(decl, self.version(), Some(seq), key_params, action);
            t.resolved = resolved;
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
    /// The keyframe's structured-light depth: the gate's evidence.
    keyframe_depth: String,
    calibration: String,
    params: ColmapParams,
}

/// How `map_every = "auto"` resolves, for `explain` and the key.
fn map_every_rule() -> ResolvedParam {
    ResolvedParam {
        value: format!(
            "1 below {MAP_SUBSET_FROM_FRAMES} frames, {MAP_SUBSET_STRIDE} from {MAP_SUBSET_FROM_FRAMES}"
        )
        .into(),
        because: "the frame count, when the task runs".to_string(),
    }
}

/// An `auto` param's value resolved from the image size (in the key, shown by `explain`).
fn auto(value: impl Into<serde_json::Value>, w: u32, h: u32) -> ResolvedParam {
    ResolvedParam {
        value: value.into(),
        because: format!("image {w}x{h}"),
    }
}

impl Action for ColmapAction {
    /// The ladder (`domain::colmap::driver`) on the resolved paths; its
    /// logs, `registration.json` and, unless refused, the winner's model.
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let up = |rel: &str| ctx.upstream_file(&self.frames_task, rel);
        let list: FrameList = read_json(&up(&frames_json(&self.seq))?)?;
        let frames = (list.frames.iter())
            .map(|f| Ok((*f, up(&left_frame(&self.seq, *f))?)))
            .collect::<anyhow::Result<_>>()?;
        let input = LadderInput {
            params: &self.params,
            width: list.width,
            height: list.height,
            frames,
            keyframe_image: ctx.input_path(&self.keyframe_image)?,
            keyframe_depth: ctx.input_path(&self.keyframe_depth)?,
            calibration: ctx.input_path(&self.calibration)?,
            log_dir: format!("{LOG_DIR}/colmap/{}", self.seq.rel_dir()),
            model_dir: model_dir(&self.seq),
            out_dir: ctx.out_dir().to_path_buf(),
            label: self.seq.to_string(),
            // Removed with the task however it ends (interrupted too).
            scratch: ctx.scratch_dir("colmap")?,
        };
        let run = colmap::run(&input, &mut |cmd, log| {
            ctx.run_command(cmd, log).map_err(stopped_step)
        })?;
        // Wall time goes to the logs, not into registration.json: outputs
        // must be a function of the key, logs are exempt (invariant 2).
        let timings_log = format!("{}/ladder_timings.json", input.log_dir);
        write_json(ctx, &timings_log, &run.timings)?;
        write_json(ctx, &registration_json(&self.seq), &run.registration)?;
        let outputs = run.outputs.into_iter().chain([timings_log]);
        self.note_uses(ctx, &list, outputs.collect());
        if let Some(reason) = run.refused {
            ctx.refuse(reason);
        }
        Ok(())
    }
}

/// A command stopped from outside (the OOM killer's SIGKILL, the run
/// interrupted) is no attempt's verdict: the ladder must stop on it.
fn stopped_step(e: anyhow::Error) -> anyhow::Error {
    if e.is::<CommandStopped>() {
        StepStopped(e).into()
    } else {
        e
    }
}

impl ColmapAction {
    /// What COLMAP saw: the left frames listed in frames.json, the keyframe
    /// image, and the calibration its camera is seeded from (never the right
    /// frames); and the keyframe depth the gate judged the attempts on.
    fn note_uses(&self, ctx: &mut TaskContext, list: &FrameList, outputs: Vec<String>) {
        let seq = &self.seq;
        let frames = (list.frames.iter()).map(|f| left_frame(seq, *f));
        let mut used: Vec<UsedRef> = ([frames_json(seq)].into_iter().chain(frames))
            .map(|u| UsedRef::Upstream(self.frames_task.clone(), u))
            .collect();
        for i in [
            &self.keyframe_image,
            &self.keyframe_depth,
            &self.calibration,
        ] {
            used.push(UsedRef::Input(i.clone()));
        }
        for out in outputs.into_iter().chain([registration_json(&self.seq)]) {
            ctx.note_uses(&out, used.clone());
        }
    }
}
