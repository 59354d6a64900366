//! The `eval` stage: stereo evaluation of one sequence (SCARED-C §3.1,
//! Tables 1 and 4; the science, the model's run and the outputs
//! `SEQ/STAGE/metrics.json` and `SEQ/STAGE/error_map_%06d.png` are
//! `domain::eval::sequence`; the params, [`EvalParams`], and what a
//! sequence's evaluation is planned from them are `domain::eval::params`).
//! This file holds the planning (the model's weights and the true depth as
//! task inputs, the matcher's `auto` values for the key and `explain`) and
//! the task's files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;

use super::frames::{frames_json, left_frame, right_frame};
use super::reproject::{frame_log_path, original_scene_points_path, scene_points_path};
use crate::domain::frames::video::FrameList;

use super::common::{PlanFailure, log_path, params_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::core::json::read_json;
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::dataset::layout::stage_dir;
use crate::domain::eval;
use crate::domain::eval::{
    EvalParams, FrameFile, JobModel, SequenceIo, SequencePaths, SequencePlan,
};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, ResolvedParam, TaskContext, TaskId, TaskSpec};

pub struct EvalStage;

/// Out-tree path of a sequence's metrics written by eval stage `stage`.
pub fn metrics_json(stage: &str, seq: &SequenceId) -> String {
    stage_dir(seq, &format!("{stage}/metrics.json"))
}

pub fn error_map_png(stage: &str, seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("{stage}/error_map_{}.png", f.padded()))
}

impl StageKind for EvalStage {
    fn kind(&self) -> &'static str {
        kinds::EVAL
    }

    fn version(&self) -> u32 {
        // 2: runs, on the keyframe pair alone, when the sequence's reprojection did not complete.
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let frames_stage = ctx.after_of_kind(decl, kinds::FRAMES)?.name.clone();
        let reproject_stage = ctx.after_of_kind(decl, kinds::REPROJECT)?.name.clone();
        let reproject_tasks = ctx.upstream_tasks(&reproject_stage)?;
        let pipeline_dir = pipeline_dir(ctx)?;
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let (params, name): (EvalParams, _) = (ctx.params(decl, Some(seq))?, &decl.name);
            let context = || format!("stages.{name}.params (for {seq})");
            params.validate().with_context(context)?;
            let model = (params.resolve_model(ctx.dataset_root(), &pipeline_dir))
                .with_context(|| format!("stages.{name}.params.model"))?;
            let frames = ctx.upstream_task(&frames_stage, Some(seq))?;
            let reproject = Some(TaskId::new(&reproject_stage, Some(&seq.rel_dir())))
                .filter(|id| reproject_tasks.iter().any(|t| &t.id == id));
            let deps = std::iter::once(frames.clone())
                .chain(reproject.clone())
                .collect();
            let tasks_of = (frames, reproject);
            let root = ctx.dataset_root();
            let (action, inputs, resolved): (Arc<dyn Action>, _, _) =
                match plan_sequence(name, root, *seq, &params, model, tasks_of) {
                    Ok((action, inputs, resolved)) => (Arc::new(action), inputs, resolved),
                    Err(e) => (PlanFailure::action(e), Vec::new(), BTreeMap::new()),
                };
            let t = ctx.task(
                decl,
                self.version(),
                Some(seq),
                params_json(&params)?,
                action,
            );
            // Aggregate over its own sequence's tasks: a refused or failed
            // COLMAP (so no reprojection) still leaves the keyframe pair,
            // which needs no pose, to evaluate.
            tasks.push(TaskSpec {
                inputs,
                resolved,
                deps,
                aggregate: true,
                ..t
            });
        }
        Ok(tasks)
    }
}

/// The directory relative params are resolved against.
fn pipeline_dir(ctx: &PlanContext) -> anyhow::Result<PathBuf> {
    let dir = match ctx.config().path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    std::path::absolute(dir).with_context(|| format!("cannot resolve {}", dir.display()))
}

/// The action and inputs of one sequence, or the problem with its files.
fn plan_sequence(
    stage: &str,
    root: &Path,
    seq: SequenceId,
    params: &EvalParams,
    model: (JobModel, Option<String>),
    (frames_task, reproject_task): (TaskId, Option<TaskId>),
) -> anyhow::Result<(EvalAction, Vec<String>, BTreeMap<String, ResolvedParam>)> {
    let mut plan = params.plan_sequence(root, seq, model)?;
    let resolved = std::mem::take(&mut plan.auto)
        .into_iter()
        .map(|(name, value, because)| (name, ResolvedParam { value, because }))
        .collect();
    let inputs = plan.inputs();
    let stage = stage.to_string();
    let action = EvalAction {
        stage,
        plan,
        frames_task,
        reproject_task,
    };
    Ok((action, inputs, resolved))
}

struct EvalAction {
    stage: String,
    plan: SequencePlan,
    frames_task: TaskId,
    reproject_task: Option<TaskId>,
}

impl Action for EvalAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let seq = &self.plan.settings.seq;
        let [left, right, depth] = self.plan.keyframe.each_ref().map(|p| ctx.input_path(p));
        let [left, right, depth] = [left?, right?, depth?];
        // Without the extracted frames (their task failed), the keyframe
        // pair alone, at its own size.
        let list = if ctx.incomplete().contains_key(&self.frames_task) {
            let (width, height) = image::image_dimensions(&left)
                .with_context(|| format!("reading the size of {}", left.display()))?;
            FrameList {
                width,
                height,
                frames: Vec::new(),
            }
        } else {
            read_json(&ctx.upstream_file(&self.frames_task, &frames_json(seq))?)?
        };
        // Without a reprojection (its task, or one before it, failed or
        // refused), no video frame is evaluated: the keyframe pair only.
        let frame_log = (self.reproject_task.as_ref())
            .filter(|t| !ctx.incomplete().contains_key(*t))
            .map(|t| ctx.upstream_file(t, &frame_log_path(seq)));
        let paths = SequencePaths {
            size: (list.width, list.height),
            extracted: list.frames,
            calibration: ctx.input_path(&self.plan.calibration)?,
            frame_log: frame_log.transpose()?,
            keyframe: [left, right, depth],
            weights: (self.plan.weights)
                .as_deref()
                .map(|w| ctx.input_path(w))
                .transpose()?,
            threads: ctx.threads(),
            metrics: ctx.out_dir().join(metrics_json(&self.stage, seq)),
        };
        eval::run(&self.plan.settings, &paths, &mut Io { action: self, ctx })?;
        Ok(())
    }
}

/// The task's files as `domain::eval` asks for them.
struct Io<'a> {
    action: &'a EvalAction,
    ctx: &'a mut TaskContext,
}

impl SequenceIo for Io<'_> {
    fn frame_file(&self, file: FrameFile, f: FrameIndex) -> anyhow::Result<PathBuf> {
        let (a, seq) = (self.action, &self.action.plan.settings.seq);
        let reproject = || a.reproject_task.as_ref().context("frames need reproject");
        let (task, rel) = match file {
            FrameFile::Left => (&a.frames_task, left_frame(seq, f)),
            FrameFile::Right => (&a.frames_task, right_frame(seq, f)),
            FrameFile::Original => (reproject()?, original_scene_points_path(seq, f)),
            FrameFile::Corrected => (reproject()?, scene_points_path(seq, f)),
            FrameFile::TrueDepth => {
                let map = a.plan.true_depth.as_ref().context("no ground truth")?;
                let missing = || format!("ground truth has no true depth for {seq} frame {f}");
                return self.ctx.input_path(map.get(&f).with_context(missing)?);
            }
        };
        self.ctx.upstream_file(task, &rel)
    }

    fn error_map(&self, f: FrameIndex) -> PathBuf {
        let rel = error_map_png(&self.action.stage, &self.action.plan.settings.seq, f);
        self.ctx.out_dir().join(rel)
    }

    fn run_model(&mut self, cmd: &mut std::process::Command) -> anyhow::Result<()> {
        let log = log_path(&self.action.stage, &self.action.plan.settings.seq);
        self.ctx.run_command(cmd, &log)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
    use crate::domain::core::types::{Grid, RgbImage, XyzImage};
    use crate::domain::eval::{SequenceMetrics, Variant, pooled_pixels};
    use crate::domain::formats::opencv_yaml::write_calibration;
    use crate::domain::formats::rasters::{
        read_rgb_png, write_depth_exr, write_rgb_png, write_xyz_tiff,
    };
    use crate::domain::reproject::release::FrameLog;
    use crate::domain::synth::true_depth_path;
    use crate::domain::test_support::parse_eval_params;
    use crate::domain::test_support::plane_pair;
    use crate::engine::task::{OutputFile, OutputManifest};
    use nalgebra::Vector3;

    /// A tiny sequence on disk: a rectified rig (identity rectification)
    /// looking at a textured plane at 50 mm (10 px of disparity), with the
    /// outputs of the frames and reproject stages for frames 0 and 1: the
    /// corrected scene points on the plane, the original ones 10 % too far.
    struct Fixture {
        dir: tempfile::TempDir,
        seq: SequenceId,
        frames_task: TaskId,
        reproject_task: TaskId,
        upstream: BTreeMap<TaskId, OutputManifest>,
    }

    const W: u32 = 96;
    const H: u32 = 64;
    const Z_MM: f32 = 50.0;

    impl Fixture {
        fn new() -> Fixture {
            let dir = tempfile::tempdir().unwrap();
            let seq = SequenceId::new(1, 1);
            let k = PinholeIntrinsics {
                width: W,
                height: H,
                fx: 100.0,
                fy: 100.0,
                cx: (W as f64 - 1.0) / 2.0,
                cy: (H as f64 - 1.0) / 2.0,
            };
            let calib = StereoCalibration {
                left: k,
                left_distortion: Distortion::default(),
                right: k,
                right_distortion: Distortion::default(),
                right_from_left: Rigid3::from_rotation_translation(
                    nalgebra::UnitQuaternion::identity(),
                    Vector3::new(-5.0, 0.0, 0.0),
                ),
            };
            // d = f B / Z = 100 * 5 / 50.
            let (l, r, _) = plane_pair(W, H, 0.0, 0.0, 10.0);
            let rgb = |g: &Grid<f32>| -> RgbImage {
                Grid::from_vec(W, H, g.data.iter().map(|&v| [v.round() as u8; 3]).collect())
            };
            let (l, r) = (rgb(&l), rgb(&r));
            let plane = |z: f32| -> XyzImage {
                let pts = (0..H)
                    .flat_map(|v| (0..W).map(move |u| (u, v)))
                    .map(|(u, v)| {
                        let p = k.unproject(u as f64, v as f64, z as f64);
                        [p.x as f32, p.y as f32, p.z as f32]
                    })
                    .collect();
                Grid::from_vec(W, H, pts)
            };
            let data = dir.path().join("data").join(seq.rel_dir());
            std::fs::create_dir_all(&data).unwrap();
            write_calibration(&data.join("endoscope_calibration.yaml"), &calib).unwrap();
            write_rgb_png(&data.join("Left_Image.png"), &l).unwrap();
            write_rgb_png(&data.join("Right_Image.png"), &r).unwrap();
            write_xyz_tiff(&data.join("left_depth_map.tiff"), &plane(Z_MM)).unwrap();

            let out = dir.path().join("out");
            let frames = [FrameIndex(0), FrameIndex(1)];
            let mut frame_files = vec![frames_json(&seq)];
            let mut reproject_files = vec![frame_log_path(&seq)];
            let mut log = FrameLog::new();
            let gt_depth = dir
                .path()
                .join("data")
                .join(seq.rel_dir())
                .join("ground_truth/depth");
            std::fs::create_dir_all(&gt_depth).unwrap();
            for f in frames {
                frame_files.extend([left_frame(&seq, f), right_frame(&seq, f)]);
                reproject_files.extend([
                    scene_points_path(&seq, f),
                    original_scene_points_path(&seq, f),
                ]);
                log.register(f).unwrap();
                let write = |rel: &str, img: &RgbImage| {
                    let p = out.join(rel);
                    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
                    write_rgb_png(&p, img).unwrap();
                };
                write(&left_frame(&seq, f), &l);
                write(&right_frame(&seq, f), &r);
                for (rel, z) in [
                    (scene_points_path(&seq, f), Z_MM),
                    (original_scene_points_path(&seq, f), Z_MM * 1.1),
                ] {
                    let p = out.join(rel);
                    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
                    write_xyz_tiff(&p, &plane(z)).unwrap();
                }
                write_depth_exr(
                    &true_depth_path(&dir.path().join("data"), seq, f),
                    &Grid::filled(W, H, Z_MM),
                )
                .unwrap();
            }
            crate::domain::dataset::truth::write_binding(&data, seq).unwrap();
            let list = FrameList {
                width: W,
                height: H,
                frames: frames.to_vec(),
            };
            std::fs::write(
                out.join(frames_json(&seq)),
                serde_json::to_string(&list).unwrap(),
            )
            .unwrap();
            log.write(&out.join(frame_log_path(&seq))).unwrap();
            let manifest = |files: &[String]| -> OutputManifest {
                files
                    .iter()
                    .map(|f| {
                        let file = OutputFile::published(
                            crate::engine::hash::ContentHash::of_bytes(b""),
                            0,
                        );
                        (f.clone(), file)
                    })
                    .collect()
            };
            let frames_task = TaskId::new("frames", Some(&seq.rel_dir()));
            let reproject_task = TaskId::new("reproject", Some(&seq.rel_dir()));
            let upstream = BTreeMap::from([
                (frames_task.clone(), manifest(&frame_files)),
                (reproject_task.clone(), manifest(&reproject_files)),
            ]);
            Fixture {
                dir,
                seq,
                frames_task,
                reproject_task,
                upstream,
            }
        }

        /// Plans the eval task as the stage would (with `params` as TOML)
        /// and runs it; returns its staging dir and metrics.
        fn run(&self, params: &str, staging: &str) -> (PathBuf, SequenceMetrics) {
            let params = parse_eval_params(params).unwrap();
            let root = self.dir.path().join("data");
            let model = params.resolve_model(&root, self.dir.path()).unwrap();
            let (action, inputs, _) = plan_sequence(
                "eval",
                &root,
                self.seq,
                &params,
                model,
                (self.frames_task.clone(), Some(self.reproject_task.clone())),
            )
            .unwrap();
            assert!(inputs.contains(&"dataset_1/keyframe_1/left_depth_map.tiff".to_string()));
            let staging = self.dir.path().join(staging);
            std::fs::create_dir_all(&staging).unwrap();
            let mut ctx = TaskContext::new(
                TaskId::new("eval", Some(&self.seq.rel_dir())),
                root,
                self.dir.path().join("out"),
                staging.clone(),
                1,
                params_json(&params).unwrap(),
                self.upstream.clone(),
            )
            .with_inputs(inputs.clone());
            action.run(&mut ctx).unwrap();
            let metrics = read_json(&staging.join(metrics_json("eval", &self.seq))).unwrap();
            (staging, metrics)
        }
    }

    fn epe(m: &SequenceMetrics, v: Variant) -> f64 {
        m.variants[&v].disparity.pooled.unwrap().epe
    }

    #[test]
    fn sgm_scores_the_corrected_depth_above_the_original() {
        let fx = Fixture::new();
        let (staging, m) = fx.run("sgm = { max_disp = 32 }", "s1");
        assert_eq!(m.frames, [FrameIndex(0), FrameIndex(1)]);
        assert!((m.rectification.focal_px - 100.0).abs() < 1e-9);
        assert!((m.rectification.baseline_mm - 5.0).abs() < 1e-9);
        let (kf, corrected, original, truth) = (
            epe(&m, Variant::Keyframes),
            epe(&m, Variant::Corrected),
            epe(&m, Variant::Original),
            epe(&m, Variant::True),
        );
        println!("epe keyframes {kf} corrected {corrected} original {original} true {truth}");
        // The original is 10 % too far: 10 px of disparity read as 9.09.
        assert!(kf < 0.3 && corrected < 0.3 && truth < 0.3, "{m:#?}");
        assert!(original > 0.6, "{original}");
        assert!((corrected - truth).abs() < 1e-6);
        let v = &m.variants[&Variant::Corrected];
        assert_eq!((v.disparity.frames_used, v.depth.frames_used), (2, 2));
        assert_eq!(v.pixels, pooled_pixels(&v.disparity));
        assert!(v.pixels > 2 * 80 * 60, "{}", v.pixels);
        assert_eq!(
            m.variants[&Variant::Keyframes].disparity.frames[0].frame,
            "keyframe"
        );
        let abs_rel = |v: Variant| m.depth_vs_true[&v].depth.pooled.unwrap().abs_rel;
        assert!(abs_rel(Variant::Corrected) < 1e-5);
        assert!((abs_rel(Variant::Original) - 0.1).abs() < 1e-4);
        // Depth from the predicted disparity: AbsRel of a 10 % scale error.
        let depth = |v: Variant| m.variants[&v].depth.pooled.unwrap().abs_rel;
        assert!(depth(Variant::Corrected) < 0.03 && depth(Variant::Original) > 0.07);
        for f in [0, 1] {
            let p = staging.join(error_map_png("eval", &fx.seq, FrameIndex(f)));
            let img = read_rgb_png(&p).unwrap();
            assert_eq!((img.width, img.height), (2 * W + 2, H));
        }
    }

    /// Pairs are evaluated in parallel but added in order: equal keys, equal bytes.
    #[test]
    fn outputs_do_not_depend_on_thread_timing() {
        let fx = Fixture::new();
        let params = "sgm = { max_disp = 32 }";
        let (a, _) = fx.run(params, "a");
        let (b, _) = fx.run(params, "b");
        for rel in [
            metrics_json("eval", &fx.seq),
            error_map_png("eval", &fx.seq, FrameIndex(1)),
        ] {
            assert_eq!(
                std::fs::read(a.join(&rel)).unwrap(),
                std::fs::read(b.join(&rel)).unwrap(),
                "{rel}"
            );
        }
    }

    #[test]
    fn frames_below_the_coverage_threshold_are_listed_and_excluded() {
        let fx = Fixture::new();
        // A tenth of the columns has no match in the right image: coverage 0.9.
        let (_, m) = fx.run(
            "sgm = { max_disp = 32 }\nmin_coverage = 0.95\nerror_maps = 0\ntruth = \"off\"",
            "s2",
        );
        let s = &m.variants[&Variant::Corrected].disparity;
        assert_eq!(s.excluded, ["000000", "000001"]);
        assert_eq!((s.pooled, s.frames_used, s.frames.len()), (None, 0, 2));
        assert_eq!(m.variants[&Variant::Corrected].pixels, 0);
        // `truth = "off"`: the dataset's own truth is not used.
        assert!(m.depth_vs_true.is_empty());
        assert!(!m.variants.contains_key(&Variant::True));
    }

    #[test]
    fn truth_bound_to_other_files_fails_the_task_naming_the_binding() {
        let fx = Fixture::new();
        let calib = fx
            .dir
            .path()
            .join("data")
            .join(fx.seq.rel_dir())
            .join("endoscope_calibration.yaml");
        let text = std::fs::read_to_string(&calib).unwrap();
        std::fs::write(&calib, text + "\n").unwrap();
        let params = parse_eval_params("sgm = { max_disp = 32 }").unwrap();
        let root = fx.dir.path().join("data");
        let model = params.resolve_model(&root, fx.dir.path()).unwrap();
        let err = plan_sequence(
            "eval",
            &root,
            fx.seq,
            &params,
            model,
            (fx.frames_task.clone(), Some(fx.reproject_task.clone())),
        )
        .err()
        .expect("a mismatched truth is refused");
        let msg = format!("{err:#}");
        assert!(msg.contains("ground_truth/truth.json"), "{msg}");
        assert!(
            msg.contains("endoscope_calibration.yaml has different content"),
            "{msg}"
        );
    }

    #[test]
    fn old_ground_truth_param_is_refused_with_the_way_out() {
        let err = parse_eval_params("ground_truth = \"data/synthetic/ground_truth\"")
            .and_then(|p| p.validate().map(|()| p))
            .unwrap_err();
        assert!(format!("{err:#}").contains("truth = \"auto\""), "{err:#}");
    }

    #[test]
    fn external_model_runs_once_over_a_manifest_and_is_read_back() {
        let fx = Fixture::new();
        let script = fx.dir.path().join("fake_stereo.py");
        std::fs::write(
            &script,
            r#"import json, struct, sys
with open("calls.txt", "a") as c:
    c.write(sys.argv[2] + "\n")
for line in open(sys.argv[1]):
    e = json.loads(line)
    n = e["width"] * e["height"]
    with open(e["output"] + ".tmp", "wb") as f:
        f.write(b"Pf\n%d %d\n-1.0\n" % (e["width"], e["height"]))
        f.write(struct.pack("<%df" % n, *([10.0] * n)))
    __import__("os").rename(e["output"] + ".tmp", e["output"])
"#,
        )
        .unwrap();
        std::fs::write(fx.dir.path().join("w.bin"), b"weights").unwrap();
        let (staging, m) = fx.run(
            "model = { command = \"python3 fake_stereo.py {manifest} {weights}\", version = \"fake-1\", weights = \"w.bin\" }",
            "s3",
        );
        let calls = std::fs::read_to_string(fx.dir.path().join("calls.txt")).unwrap();
        assert_eq!(calls.lines().count(), 1, "{calls}");
        assert!(calls.trim().ends_with("w.bin"), "{calls}");
        assert!(staging.join("logs/eval/dataset_1/keyframe_1.log").is_file());
        assert_eq!(m.sgm, None);
        // The fake predicts the plane's disparity exactly.
        assert!(epe(&m, Variant::Keyframes) < 1e-5);
        assert!(epe(&m, Variant::Corrected) < 1e-5);
        assert!((epe(&m, Variant::Original) - (10.0 - 10.0 / 1.1)).abs() < 1e-3);
    }
}
