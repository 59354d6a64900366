//! The `colmap` stage: real COLMAP on a sequence's left frames plus its
//! keyframe image (SCARED-C §2.1), one shared PINHOLE camera seeded from
//! that dataset's own calibration (M1 of its `endoscope_calibration.yaml`),
//! refined in bundle adjustment by default.
//!
//! Registration is a ladder (`domain::colmap::ladder`): the configured
//! params first, then wider matching, refined intrinsics and a relaxed
//! initialisation, until an attempt passes the quality gate, judged on the
//! keyframe's structured-light depth (declared as an input). A sequence no
//! attempt gets through is *refused* (`TaskContext::refuse`): its
//! `registration.json` is published as evidence, its model is not, and the
//! stages after it skip it.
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

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::frames::{FrameList, frames_json, left_frame};
use super::sequence::{Located, action_for, params_json, read_json, rel, stage_dir, write_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::colmap::cli::attempts;
use crate::domain::colmap::ladder::{AttemptFigures, AttemptOutcome, choose, passed};
use crate::domain::colmap::{
    ColmapParams, ColmapVersion, ColmapWorkspace, FrameExclusion, RegisteredSequence,
    feature_counts_from_log, plan_colmap, select_model,
};
use crate::domain::geometry::StereoCalibration;
use crate::domain::opencv_yaml::read_calibration;
use crate::domain::scale::{ScaleParams, recover_scale};
use crate::domain::scared::read_keyframe_depth;
use crate::domain::types::XyzImage;
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::config::StageDecl;
use crate::engine::key::LOG_DIR;
use crate::engine::task::{Action, ResolvedParam, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct ColmapStage;

/// `SEQ/colmap/registration.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Registration {
    /// How many models the winning attempt's mapper made.
    pub models_found: usize,
    pub registered: Vec<FrameIndex>,
    pub excluded: Vec<FrameExclusion>,
    /// Index of the published attempt; `None` when refused.
    pub winner: Option<usize>,
    /// Every attempt of the ladder, in the order tried.
    pub attempts: Vec<AttemptRecord>,
}

/// One attempt of the registration ladder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AttemptRecord {
    pub name: String,
    /// The COLMAP params it ran with.
    pub params: ColmapParams,
    pub outcome: AttemptOutcome,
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
            let mut resolved = BTreeMap::new();
            let (action, inputs) = action_for(&located, |l| {
                let mut params = params.clone();
                // `auto` params are resolved from the images at plan time,
                // so the resolved value is in the key and `explain` shows it.
                let (w, h) = l.files.image_size()?;
                for r in params.resolve_auto(w, h) {
                    resolved.insert(
                        r.name.to_string(),
                        ResolvedParam {
                            value: r.value,
                            because: format!("image {w}x{h}"),
                        },
                    );
                }
                let action = ColmapAction {
                    seq: *seq,
                    frames_task: frames_task.clone(),
                    keyframe_image: rel(root, &l.files.left_image),
                    keyframe_depth: rel(root, &l.files.left_depth),
                    calibration: rel(root, &l.files.calibration),
                    params,
                };
                let inputs = vec![
                    rel(root, &l.files.left_image),
                    rel(root, &l.files.left_depth),
                    rel(root, &l.files.calibration),
                ];
                Ok((action, inputs))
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
        let depth = read_keyframe_depth(&ctx.input_path(&self.keyframe_depth)?)?;
        let program = Path::new("colmap");
        let version = ColmapVersion::probe(program)?;
        let scratch = tempfile::Builder::new()
            .prefix("scaredc-colmap-")
            .tempdir()
            .context("creating a scratch directory for colmap")?;
        let ws = ColmapWorkspace::new(scratch.path());
        let keyframe = ctx.input_path(&self.keyframe_image)?;
        let linked = ws.link_images(&frames, &keyframe, &calib.left)?;
        let log_dir = format!("{LOG_DIR}/colmap/{}", self.seq.rel_dir());

        // The ladder: every attempt shares the images and the database
        // (features extracted once, matches accumulated), each maps into its
        // own folder and is judged by the gate.
        let configs = attempts(&self.params, linked.len());
        let mut records: Vec<AttemptRecord> = Vec::new();
        let mut timings = Vec::new();
        let mut models: Vec<Option<RegisteredSequence>> = Vec::new();
        let mut extractor_log = String::new();
        let mut logs: Vec<String> = Vec::new();
        for (k, (name, params)) in configs.iter().enumerate() {
            let started = std::time::Instant::now();
            let attempt_ws = ws.with_sparse(&k.to_string());
            let result = self.attempt(
                ctx,
                &AttemptInput {
                    program,
                    version,
                    params,
                    ws: &attempt_ws,
                    calib: &calib,
                    linked: &linked,
                    keyframe: &keyframe,
                    depth: &depth,
                    log_dir: &format!("{log_dir}/attempt_{k}"),
                },
                &mut extractor_log,
                &mut logs,
                k == 0,
            );
            let (outcome, model) = self.judge(result);
            tracing::info!("{}: attempt {k} ({name}): {outcome:?}", self.seq);
            let done = passed(&outcome);
            timings.push(serde_json::json!({
                "attempt": name,
                "seconds": (started.elapsed().as_secs_f64() * 10.0).round() / 10.0,
            }));
            records.push(AttemptRecord {
                name: name.clone(),
                params: params.clone(),
                outcome,
            });
            models.push(model);
            if done {
                break;
            }
        }
        let outcomes: Vec<AttemptOutcome> = records.iter().map(|r| r.outcome.clone()).collect();
        let winner = choose(&outcomes);
        let mut registration = Registration {
            models_found: 0,
            registered: Vec::new(),
            excluded: Vec::new(),
            winner,
            attempts: records,
        };
        // Wall time goes to the logs, not into registration.json: outputs
        // must be a function of the key, logs are exempt (invariant 2).
        let timings_log = format!("{log_dir}/ladder_timings.json");
        write_json(ctx, &timings_log, &timings)?;
        logs.push(timings_log);
        let Some(w) = winner else {
            write_json(ctx, &registration_json(&self.seq), &registration)?;
            self.note_uses(ctx, &list, logs);
            ctx.refuse(refusal_reason(&registration.attempts));
            return Ok(());
        };
        let chosen = models[w].take().expect("a judged attempt has a model");
        let out_model = ctx.out_dir().join(model_dir(&self.seq));
        std::fs::create_dir_all(&out_model)?;
        for f in MODEL_FILES {
            std::fs::copy(chosen.model_dir.join(f), out_model.join(f))
                .with_context(|| format!("copying {} of {}", f, chosen.model_dir.display()))?;
        }
        registration.models_found = chosen.models_found;
        registration.registered = chosen.frame_image_ids.keys().copied().collect();
        registration.excluded = chosen.exclusions.clone();
        write_json(ctx, &registration_json(&self.seq), &registration)?;
        let model_files = MODEL_FILES
            .iter()
            .map(|f| format!("{}/{f}", model_dir(&self.seq)));
        self.note_uses(ctx, &list, model_files.chain(logs).collect());
        Ok(())
    }
}

/// What one attempt runs on.
struct AttemptInput<'a> {
    program: &'a Path,
    version: ColmapVersion,
    params: &'a ColmapParams,
    ws: &'a ColmapWorkspace,
    calib: &'a StereoCalibration,
    linked: &'a [FrameIndex],
    keyframe: &'a Path,
    depth: &'a XyzImage,
    log_dir: &'a str,
}

impl ColmapAction {
    /// An attempt's outcome: its figures judged by the gate (and its model
    /// kept), or its error.
    fn judge(
        &self,
        result: anyhow::Result<(AttemptFigures, RegisteredSequence)>,
    ) -> (AttemptOutcome, Option<RegisteredSequence>) {
        match result {
            Ok((figures, model)) => (
                AttemptOutcome::Judged {
                    verdict: self.params.gate.judge(&figures),
                    figures,
                },
                Some(model),
            ),
            Err(e) => (
                AttemptOutcome::Failed {
                    reason: format!("{e:#}"),
                },
                None,
            ),
        }
    }

    /// Runs one configuration (feature extraction only on the first) and
    /// measures its model for the gate.
    fn attempt(
        &self,
        ctx: &mut TaskContext,
        a: &AttemptInput,
        extractor_log: &mut String,
        logs: &mut Vec<String>,
        first: bool,
    ) -> anyhow::Result<(AttemptFigures, RegisteredSequence)> {
        let mut plan = plan_colmap(
            a.program,
            a.version,
            a.params,
            a.ws,
            &a.calib.left,
            a.linked,
        )?;
        plan.prepare()?;
        for step in &mut plan.steps {
            if step.name == "feature_extractor" && !first {
                continue;
            }
            let log = format!("{}/{}.log", a.log_dir, step.name);
            logs.push(log.clone());
            ctx.run_command(&mut step.command, &log)?;
            if step.name == "feature_extractor" {
                *extractor_log = std::fs::read_to_string(ctx.out_dir().join(&log))?;
            }
        }
        let counts = feature_counts_from_log(extractor_log);
        let chosen = select_model(
            &a.ws.sparse_dir(),
            a.linked,
            &counts,
            a.params.min_registered,
        )
        .with_context(|| {
            format!(
                "registering {} with {} frames",
                a.keyframe.display(),
                a.linked.len()
            )
        })?;
        // The scale recovery's own diagnostics, without its refusal limits:
        // the gate judges them.
        let scale_params = ScaleParams {
            max_spread: f64::MAX,
            min_points: 1,
            ..ScaleParams::default()
        };
        let diagnostics =
            match recover_scale(&chosen.model, chosen.keyframe(), a.depth, &scale_params) {
                Ok(r) => Some(r.diagnostics),
                Err(e) => e.diagnostics().cloned(),
            };
        let points = chosen.model.points3d.values();
        let n = chosen.model.points3d.len().max(1) as f64;
        let mean_reprojection_px = points.map(|p| p.error).sum::<f64>() / n;
        let ratios = diagnostics.as_ref().and_then(|d| d.ratios.as_ref());
        let figures = AttemptFigures {
            registered: chosen.frame_image_ids.len(),
            frames: a.linked.len(),
            scale_points: diagnostics.as_ref().map_or(0, |d| d.points_used),
            scale_spread: ratios.map(|r| r.relative_spread),
            scale: ratios.map(|r| r.scale),
            mean_reprojection_px,
        };
        Ok((figures, chosen))
    }
}

impl ColmapAction {
    /// What COLMAP saw: the left frames listed in frames.json, the keyframe
    /// image, and the calibration its camera is seeded from (never the right
    /// frames); and the keyframe depth the gate judged the attempts on.
    fn note_uses(&self, ctx: &mut TaskContext, list: &FrameList, outputs: Vec<String>) {
        let mut used = vec![
            UsedRef::Input(self.keyframe_image.clone()),
            UsedRef::Input(self.keyframe_depth.clone()),
            UsedRef::Input(self.calibration.clone()),
            UsedRef::Upstream(self.frames_task.clone(), frames_json(&self.seq)),
        ];
        used.extend(
            list.frames
                .iter()
                .map(|f| UsedRef::Upstream(self.frames_task.clone(), left_frame(&self.seq, *f))),
        );
        for out in outputs.into_iter().chain([registration_json(&self.seq)]) {
            ctx.note_uses(&out, used.clone());
        }
    }
}

/// One line per attempt of the ladder, for `explain`: its name, what
/// happened, the gate's figures, and which attempt won.
pub fn describe_attempts(reg: &Registration) -> Vec<String> {
    let mut lines: Vec<String> = reg
        .attempts
        .iter()
        .enumerate()
        .map(|(k, a)| {
            let what = match &a.outcome {
                AttemptOutcome::Failed { reason } => format!("failed: {}", failure_line(reason)),
                AttemptOutcome::Judged { figures, verdict } => {
                    let spread = figures
                        .scale_spread
                        .map_or("-".to_string(), |s| format!("{s:.4}"));
                    let judged = if verdict.quality && verdict.coverage {
                        "passed".to_string()
                    } else {
                        format!("not passed: {}", verdict.reasons.join(", "))
                    };
                    format!(
                        "registered {} of {}, scale-ratio spread {spread}, {} points, mean reprojection {:.3} px: {judged}",
                        figures.registered,
                        figures.frames,
                        figures.scale_points,
                        figures.mean_reprojection_px
                    )
                }
            };
            let won = if reg.winner == Some(k) { " <- published" } else { "" };
            format!("attempt {k} ({}): {what}{won}", a.name)
        })
        .collect();
    if reg.winner.is_none() {
        lines.push("no attempt published: the sequence is refused".to_string());
    }
    lines
}

/// A failed attempt in one line: the error's first line, and for a
/// command the last line of its log tail (COLMAP's own complaint, such as
/// "No images with matches found in the database").
fn failure_line(reason: &str) -> String {
    let mut lines = reason.lines().map(str::trim).filter(|l| !l.is_empty());
    let first = lines.next().unwrap_or("").trim_end_matches(':');
    match lines.filter(|l| !l.starts_with("(task ")).last() {
        Some(last) => format!("{first}: {last}"),
        None => first.to_string(),
    }
}

/// Why no attempt was published, with every attempt's figures.
fn refusal_reason(attempts: &[AttemptRecord]) -> String {
    let each: Vec<String> = attempts
        .iter()
        .map(|a| match &a.outcome {
            AttemptOutcome::Failed { reason } => {
                format!("{}: failed ({})", a.name, failure_line(reason))
            }
            AttemptOutcome::Judged { verdict, .. } => {
                format!("{}: {}", a.name, verdict.reasons.join(", "))
            }
        })
        .collect();
    format!(
        "no registration passed the quality gate ({} attempts): {}",
        attempts.len(),
        each.join("; ")
    )
}
