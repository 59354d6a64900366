//! Driving the registration ladder for one sequence (SCARED-C §2.1): real
//! COLMAP on the left frames plus the keyframe image, one attempt per
//! configuration of [`super::ladder`] (through [`super::attempts`]),
//! each judged by the gate on the keyframe's structured-light depth, until
//! one passes; then the winner's model is published, or the sequence is
//! refused with every attempt's figures.
//!
//! Every attempt shares the images and the database (features extracted
//! once, matches accumulated) and maps into its own folder of a scratch
//! workspace. Commands are run by the caller (`run`), which logs them;
//! this module knows only the log paths it asks for.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::attempts::attempts;
use super::evidence::keyframe_evidence;
use super::ladder::{AttemptFigures, AttemptOutcome, choose, passed};
use super::plan::registrator_step;
use super::{
    ColmapParams, ColmapVersion, ColmapWorkspace, FrameExclusion, RegisteredSequence,
    feature_counts_from_log, plan_colmap, select_model,
};
use crate::domain::core::geometry::StereoCalibration;
use crate::domain::core::types::{FrameIndex, XyzImage};
use crate::domain::dataset::scared::read_keyframe_depth;
use crate::domain::formats::opencv_yaml::read_calibration;
use crate::domain::scale::recover::ScaleParams;

/// The files of a published COLMAP model.
pub const MODEL_FILES: [&str; 3] = ["cameras.bin", "images.bin", "points3D.bin"];

/// `SEQ/colmap/registration.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Registration {
    /// How many models the winning attempt's mapper made.
    pub models_found: usize,
    pub registered: Vec<FrameIndex>,
    /// Registered frames that the mapper's model did not hold (with
    /// `map_every` above 1: the frames it was not given, and any it failed
    /// to register): their poses are `image_registrator`'s (absolute pose and its
    /// refinement against the mapped model), not bundle-adjusted. Sorted.
    #[serde(default)]
    pub registered_after_mapping: Vec<FrameIndex>,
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

/// What the ladder runs on: resolved paths and the configured params.
pub struct LadderInput<'a> {
    pub params: &'a ColmapParams,
    /// The frames' size (`frames.json`), for reading the calibration.
    pub width: u32,
    pub height: u32,
    /// The left frames, by index.
    pub frames: Vec<(FrameIndex, PathBuf)>,
    pub keyframe_image: PathBuf,
    /// The keyframe's structured-light depth: the gate's evidence.
    pub keyframe_depth: PathBuf,
    pub calibration: PathBuf,
    /// Out-tree-relative directory for the logs (`attempt_K/STEP.log`).
    pub log_dir: String,
    /// Out-tree-relative directory the winner's model is copied to.
    pub model_dir: String,
    /// The out tree the logs and the model are written under (the
    /// extractor's log is read back).
    pub out_dir: PathBuf,
    /// The sequence, for log messages.
    pub label: String,
    /// An empty folder for the COLMAP workspace (linked images, database,
    /// models): not an output. The caller removes it, however the ladder ends.
    pub scratch: PathBuf,
}

/// A COLMAP step stopped from outside rather than failing on its input
/// (killed by the out-of-memory killer, the run interrupted): the caller's
/// runner wraps such an error in it. The ladder judges no attempt on it and
/// tries no further attempt: the task fails (and reruns next time) instead
/// of the sequence being refused for what its data never caused.
#[derive(Debug, thiserror::Error)]
#[error("{0:#}")]
pub struct StepStopped(pub anyhow::Error);

/// What the ladder did.
pub struct LadderRun {
    /// `registration.json`: filled from the winner's model when published.
    pub registration: Registration,
    /// Wall time per attempt, for the logs (never for outputs: they must be
    /// a function of the key).
    pub timings: Vec<serde_json::Value>,
    /// Out-tree-relative files written: the commands' logs, in order, then
    /// the model's files when published.
    pub outputs: Vec<String>,
    /// `Some(reason)` when no attempt was published: the sequence is refused.
    pub refused: Option<String>,
}

/// Runs the ladder; on a winner, copies its model's [`MODEL_FILES`] into
/// `model_dir`. `run` runs a command with its output logged to an
/// out-tree-relative path and fails if it fails.
pub fn run(
    input: &LadderInput,
    run: &mut dyn FnMut(&mut Command, &str) -> anyhow::Result<()>,
) -> anyhow::Result<LadderRun> {
    let calib = read_calibration(&input.calibration, input.width, input.height)?;
    let depth = read_keyframe_depth(&input.keyframe_depth)?;
    let program = Path::new("colmap");
    let version = ColmapVersion::probe(program)?;
    let ws = ColmapWorkspace::new(&input.scratch);
    let linked = ws.link_images(&input.frames, &input.keyframe_image, &calib.left)?;
    // `map_every = "auto"` depends on the frame count, known only now.
    let mut base = input.params.clone();
    base.resolve_frame_count(linked.len());
    let mut records: Vec<AttemptRecord> = Vec::new();
    let mut timings = Vec::new();
    let mut models: Vec<Option<Mapped>> = Vec::new();
    let mut driver = Attempts {
        input,
        run,
        extractor_log: String::new(),
        logs: Vec::new(),
    };
    for (k, (name, params)) in attempts(&base, linked.len()).iter().enumerate() {
        let started = std::time::Instant::now();
        let attempt_ws = ws.with_sparse(&k.to_string());
        let result = driver.attempt(&AttemptInput {
            program,
            version,
            params,
            ws: &attempt_ws,
            calib: &calib,
            linked: &linked,
            depth: &depth,
            log_dir: &format!("{}/attempt_{k}", input.log_dir),
            first: k == 0,
        });
        if let Err(e) = &result
            && e.is::<StepStopped>()
        {
            let e = result.err().expect("an error");
            return Err(e.context(format!(
                "{}: attempt {k} ({name}) was stopped; no attempt is judged on a stopped step",
                input.label
            )));
        }
        let (outcome, model) = judge(&base, result);
        tracing::info!("{}: attempt {k} ({name}): {outcome:?}", input.label);
        // Every attempt's model stays with its logs (not in the release), so
        // a refusal can be audited on the model that was refused.
        if let Some(m) = &model {
            let dir = format!("{}/attempt_{k}/model", input.log_dir);
            publish_model(&m.model, &input.out_dir.join(&dir))?;
            driver
                .logs
                .extend(MODEL_FILES.map(|f| format!("{dir}/{f}")));
        }
        let done = passed(&outcome) && !base.try_every_attempt;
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
    let winner = choose(&outcomes, base.gate.coverage_tolerance);
    let mut registration = Registration {
        models_found: 0,
        registered: Vec::new(),
        registered_after_mapping: Vec::new(),
        excluded: Vec::new(),
        winner,
        attempts: records,
    };
    let refused = match winner {
        None => Some(refusal_reason(&registration.attempts)),
        Some(w) => {
            let Mapped {
                model: chosen,
                mapped,
            } = models[w].take().expect("a judged attempt has a model");
            publish_model(&chosen, &input.out_dir.join(&input.model_dir))?;
            let files = MODEL_FILES.map(|f| format!("{}/{f}", input.model_dir));
            driver.logs.extend(files);
            registration.models_found = chosen.models_found;
            registration.registered = chosen.frame_image_ids.keys().copied().collect();
            registration.registered_after_mapping = (registration.registered.iter())
                .filter(|f| mapped.binary_search(f).is_err())
                .copied()
                .collect();
            registration.excluded = chosen.exclusions.clone();
            None
        }
    };
    Ok(LadderRun {
        registration,
        timings,
        outputs: driver.logs,
        refused,
    })
}

/// Copies the winning model's files, as COLMAP wrote them.
fn publish_model(chosen: &RegisteredSequence, out_model: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(out_model)?;
    for f in MODEL_FILES {
        std::fs::copy(chosen.model_dir.join(f), out_model.join(f))
            .with_context(|| format!("copying {} of {}", f, chosen.model_dir.display()))?;
    }
    Ok(())
}

/// What one attempt runs on.
struct AttemptInput<'a> {
    program: &'a Path,
    version: ColmapVersion,
    params: &'a ColmapParams,
    ws: &'a ColmapWorkspace,
    calib: &'a StereoCalibration,
    linked: &'a [FrameIndex],
    depth: &'a XyzImage,
    log_dir: &'a str,
    /// Feature extraction runs on the first attempt only.
    first: bool,
}

/// The state the attempts share: the command runner, the extractor's log
/// (its feature counts serve every attempt) and the logs written so far.
struct Attempts<'a, 'r> {
    input: &'a LadderInput<'a>,
    run: &'r mut dyn FnMut(&mut Command, &str) -> anyhow::Result<()>,
    extractor_log: String,
    logs: Vec<String>,
}

/// An attempt's model and the frames the mapper registered in it (sorted;
/// the others were registered to it afterwards).
struct Mapped {
    model: RegisteredSequence,
    mapped: Vec<FrameIndex>,
}

/// An attempt's outcome: its figures judged by the gate (and its model
/// kept), or its error.
fn judge(
    params: &ColmapParams,
    result: anyhow::Result<(AttemptFigures, Mapped)>,
) -> (AttemptOutcome, Option<Mapped>) {
    match result {
        Ok((figures, model)) => (
            AttemptOutcome::Judged {
                verdict: params.gate.judge(&figures),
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

impl Attempts<'_, '_> {
    /// Runs one COLMAP step through the caller's runner, logging to `log`;
    /// a stopped step stays a [`StepStopped`], now naming the step.
    fn step(&mut self, name: &str, cmd: &mut Command, log: &str) -> anyhow::Result<()> {
        self.logs.push(log.to_string());
        (self.run)(cmd, log).map_err(|e| match e.downcast::<StepStopped>() {
            Ok(StepStopped(e)) => StepStopped(e.context(format!("COLMAP's {name} step"))).into(),
            Err(e) => e,
        })
    }

    /// Runs one configuration (feature extraction only on the first; the
    /// registrator after the mapper when it mapped a subset) and measures
    /// its model for the gate.
    fn attempt(&mut self, a: &AttemptInput) -> anyhow::Result<(AttemptFigures, Mapped)> {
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
            if step.name == "feature_extractor" && !a.first {
                continue;
            }
            let log = format!("{}/{}.log", a.log_dir, step.name);
            self.step(step.name, &mut step.command, &log)?;
            if step.name == "feature_extractor" {
                self.extractor_log = std::fs::read_to_string(self.input.out_dir.join(&log))?;
            }
        }
        let counts = feature_counts_from_log(&self.extractor_log);
        let context = || {
            format!(
                "registering {} with {} frames",
                self.input.keyframe_image.display(),
                a.linked.len()
            )
        };
        let subset = plan.image_list_file.is_some();
        // With a subset, the keyframe's model is chosen among the mapper's
        // and the rest registered to it; `min_registered` judges the result.
        let min = if subset { 1 } else { a.params.min_registered };
        let mut chosen =
            select_model(&a.ws.sparse_dir(), a.linked, &counts, min).with_context(context)?;
        let mapped: Vec<FrameIndex> = chosen.frame_image_ids.keys().copied().collect();
        if subset {
            let out = a.ws.registered_dir().join("0");
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut step = registrator_step(a.program, a.params, a.ws, &chosen.model_dir);
            let log = format!("{}/{}.log", a.log_dir, step.name);
            self.step(step.name, &mut step.command, &log)?;
            let models_found = chosen.models_found;
            chosen = select_model(
                &a.ws.registered_dir(),
                a.linked,
                &counts,
                a.params.min_registered,
            )
            .with_context(context)?;
            chosen.models_found = models_found;
        }
        Ok((
            figures(&chosen, a),
            Mapped {
                model: chosen,
                mapped,
            },
        ))
    }
}

/// The gate's figures of a model, from the points the scale stage uses
/// (its filters, without its refusal limits: the gate judges them).
fn figures(chosen: &RegisteredSequence, a: &AttemptInput) -> AttemptFigures {
    let scale_params = ScaleParams {
        max_spread: f64::MAX,
        min_points: 1,
        ..a.params.gate.points.clone()
    };
    let points = chosen.model.points3d.values();
    let n = chosen.model.points3d.len().max(1) as f64;
    let mean_reprojection_px = points.map(|p| p.error).sum::<f64>() / n;
    // The evidence's points, scale and spread are the scale recovery's
    // (the same samples, MAD rejection and quantiles).
    let evidence = keyframe_evidence(
        &chosen.model,
        chosen.keyframe(),
        a.depth,
        &a.calib.left,
        &scale_params,
    );
    AttemptFigures {
        registered: chosen.frame_image_ids.len(),
        frames: a.linked.len(),
        scale_points: evidence.points,
        scale_spread: evidence.spread,
        scale: evidence.scale,
        mean_reprojection_px,
        evidence,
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
                    let f4 = |x: Option<f64>| x.map_or("-".to_string(), |s| format!("{s:.4}"));
                    let e = &figures.evidence;
                    let spread = format!(
                        "{} ({} beyond the scan's noise floor {}; focal drift {})",
                        f4(figures.scale_spread),
                        f4(e.excess_spread),
                        f4(e.noise_floor),
                        f4(e.focal_drift)
                    );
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
    } else if !reg.registered_after_mapping.is_empty() {
        let n = reg.registered_after_mapping.len();
        lines.push(format!(
            "mapped {} of the {} registered frames; {n} registered to that model afterwards (image_registrator, no bundle adjustment)",
            reg.registered.len() - n,
            reg.registered.len(),
        ));
    }
    lines
}

/// A failed attempt in one line: the error's first line, and for a
/// command the last line of its log tail (COLMAP's own complaint, such as
/// "No images with matches found in the database").
fn failure_line(reason: &str) -> String {
    let mut lines = reason.lines().map(str::trim).filter(|l| !l.is_empty());
    let first = lines.next().unwrap_or("").trim_end_matches(':');
    match lines.rfind(|l| !l.starts_with("(task ")) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::colmap::ladder::GateParams;

    fn judged(registered: usize, spread: f64) -> AttemptOutcome {
        let figures = AttemptFigures {
            registered,
            frames: 10,
            scale_points: 500,
            scale_spread: Some(spread),
            scale: Some(2.0),
            mean_reprojection_px: 0.5,
            evidence: crate::domain::colmap::evidence::KeyframeEvidence {
                excess_spread: Some(spread),
                noise_floor: Some(0.005),
                focal_drift: Some(0.0),
                ..Default::default()
            },
        };
        AttemptOutcome::Judged {
            verdict: GateParams::default().judge(&figures),
            figures,
        }
    }

    fn record(name: &str, outcome: AttemptOutcome) -> AttemptRecord {
        AttemptRecord {
            name: name.into(),
            params: ColmapParams::default(),
            outcome,
        }
    }

    const COMMAND_FAILURE: &str = "running colmap mapper:\n  (task colmap/dataset_1/keyframe_1)\n  \
        log tail:\n  No images with matches found in the database\n";

    #[test]
    fn a_failure_line_keeps_the_first_line_and_colmaps_complaint() {
        assert_eq!(
            failure_line(COMMAND_FAILURE),
            "running colmap mapper: No images with matches found in the database"
        );
        assert_eq!(failure_line("no model:\n"), "no model");
        assert_eq!(failure_line("  one line  "), "one line");
    }

    #[test]
    fn a_refusal_names_every_attempt_and_its_figures() {
        let attempts = vec![
            record(
                "as configured",
                AttemptOutcome::Failed {
                    reason: COMMAND_FAILURE.into(),
                },
            ),
            record("wide matching", judged(10, 0.498)),
        ];
        let reason = refusal_reason(&attempts);
        assert!(
            reason.starts_with("no registration passed the quality gate (2 attempts): "),
            "{reason}"
        );
        assert!(
            reason.contains(
                "as configured: failed (running colmap mapper: No images with matches found in the database); "
            ),
            "{reason}"
        );
        assert!(
            reason.contains("wide matching: scale-ratio spread 0.4980 beyond the scan's noise"),
            "{reason}"
        );
    }

    #[test]
    fn describe_attempts_marks_the_winner_or_the_refusal() {
        let mut reg = Registration {
            models_found: 1,
            registered: vec![FrameIndex(0)],
            registered_after_mapping: vec![],
            excluded: Vec::new(),
            winner: Some(1),
            attempts: vec![
                record("as configured", judged(3, 0.498)),
                record("wide matching", judged(10, 0.01)),
            ],
        };
        let lines = describe_attempts(&reg);
        assert_eq!(lines.len(), 2);
        assert!(
            lines[0].starts_with(
                "attempt 0 (as configured): registered 3 of 10, scale-ratio spread 0.4980 \
                 (0.4980 beyond the scan's noise floor 0.0050; focal drift 0.0000), \
                 500 points, mean reprojection 0.500 px: not passed: scale-ratio spread"
            ),
            "{}",
            lines[0]
        );
        assert_eq!(
            lines[1],
            "attempt 1 (wide matching): registered 10 of 10, scale-ratio spread 0.0100 \
             (0.0100 beyond the scan's noise floor 0.0050; focal drift 0.0000), \
             500 points, mean reprojection 0.500 px: passed <- published"
        );
        // A mapped subset says how many frames the mapper saw.
        reg.registered = (0..10).map(FrameIndex).collect();
        reg.registered_after_mapping = vec![FrameIndex(1), FrameIndex(2)];
        let lines = describe_attempts(&reg);
        assert_eq!(
            lines[2],
            "mapped 8 of the 10 registered frames; 2 registered to that model afterwards \
             (image_registrator, no bundle adjustment)"
        );
        reg.winner = None;
        let lines = describe_attempts(&reg);
        assert_eq!(lines.len(), 3);
        assert!(!lines[1].ends_with("<- published"));
        assert_eq!(lines[2], "no attempt published: the sequence is refused");
    }

    #[test]
    fn a_registration_round_trips_through_json() {
        let reg = Registration {
            models_found: 2,
            registered: vec![FrameIndex(0), FrameIndex(2)],
            registered_after_mapping: vec![FrameIndex(2)],
            excluded: Vec::new(),
            winner: Some(0),
            attempts: vec![record("as configured", judged(2, 0.01))],
        };
        let text = serde_json::to_string(&reg).unwrap();
        assert!(text.contains("\"outcome\":\"judged\""), "{text}");
        let back: Registration = serde_json::from_str(&text).unwrap();
        assert_eq!(back, reg);
        // A registration.json from before `map_every` still reads.
        let old = text.replace(",\"registered_after_mapping\":[2]", "");
        assert_ne!(old, text);
        let back: Registration = serde_json::from_str(&old).unwrap();
        assert!(back.registered_after_mapping.is_empty());
    }

    #[test]
    fn the_ladder_fails_naming_a_missing_calibration() {
        let dir = tempfile::tempdir().unwrap();
        let input = LadderInput {
            params: &ColmapParams::default(),
            width: 320,
            height: 256,
            frames: Vec::new(),
            keyframe_image: dir.path().join("Left_Image.png"),
            keyframe_depth: dir.path().join("left_depth_map.tiff"),
            calibration: dir.path().join("endoscope_calibration.yaml"),
            log_dir: "logs/colmap/x".into(),
            model_dir: "x/colmap/sparse/0".into(),
            out_dir: dir.path().to_path_buf(),
            label: "x".into(),
            scratch: dir.path().join("ws"),
        };
        let mut ran = 0;
        let err = run(&input, &mut |_, _| {
            ran += 1;
            Ok(())
        })
        .err()
        .expect("no calibration, no ladder");
        assert!(
            format!("{err:#}").contains("endoscope_calibration.yaml"),
            "{err:#}"
        );
        assert_eq!(ran, 0);
    }
}
