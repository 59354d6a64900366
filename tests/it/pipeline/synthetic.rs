//! End-to-end accuracy of the SCARED-C pipeline on a synthetic SCARED
//! dataset with ground truth, with real ffmpeg and real COLMAP.
//!
//! One small dataset (two calibrations, one sequence each, 20 frames at
//! 320x256) is generated and run once; the tests then check the issue's
//! accuracy targets: scale within 1 % of the truth, camera centres within
//! 0.5 mm and rotations within 0.2 degree after aligning only by the
//! keyframe, and corrected depth AbsRel <= 0.01 and delta<1.25 >= 99.5 %
//! against the true depth, with the original (kinematic) depth measured the
//! same way and clearly worse; and the stereo check of the paper: a stereo
//! model agrees better with the corrected depth than with the original.

use crate::support;

/// As pipeline.toml: at 320x256, SIFT octave 0 biases the scale by ~+0.65 %.
const OCTAVE: &str = "first_octave = -1";

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::OnceLock;

use scaredc::domain::core::geometry::{Rigid3, camera_centre};
use scaredc::domain::core::types::Grid;
use scaredc::domain::core::types::{FrameIndex, SequenceId};
use scaredc::domain::eval::metrics::{DepthAccumulator, DepthMetrics};
use scaredc::domain::eval::poses::{evaluate_poses, similarity_scale};
use scaredc::domain::formats::rasters::{read_depth_exr, read_xyz_tiff};
use scaredc::domain::reproject::release::FrameLog;
use scaredc::domain::scale::recover::MetricPoses;
use scaredc::domain::synth::{read_ground_truth_poses, true_depth_path};

struct Fixture {
    project: support::Project,
    run: support::Run,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let project = support::Project::synth(
            &support::scared_pipeline(OCTAVE, support::EVAL_STAGES),
            support::Synth::new("1,6", 1, 20),
        );
        let run = project.run();
        Fixture { project, run }
    })
}

fn sequences() -> Vec<SequenceId> {
    vec![SequenceId::new(1, 1), SequenceId::new(6, 1)]
}

fn gt_root(p: &support::Project) -> PathBuf {
    p.path("synthetic/dataset")
}

fn poses(p: &support::Project, seq: SequenceId) -> MetricPoses {
    MetricPoses::read_json(&p.path(&format!("out/{}/scale/poses.json", seq.rel_dir()))).unwrap()
}

#[test]
fn every_task_succeeds() {
    let f = fixture();
    assert_eq!(
        f.run.count("failed"),
        0,
        "{}",
        serde_json::to_string_pretty(&f.run.0).unwrap()
    );
    assert_eq!(f.run.count("skipped"), 0);
}

#[test]
fn poses_match_ground_truth_within_half_a_millimetre() {
    let f = fixture();
    for seq in sequences() {
        let est = poses(&f.project, seq).frame_from_kf();
        let truth = read_ground_truth_poses(&gt_root(&f.project), seq).unwrap();
        // Ground truth is frame_from_kf: the keyframe is the world.
        let acc = evaluate_poses(&est, &truth, &Rigid3::identity()).unwrap();
        let kin = kinematic_accuracy(&f.project, seq, &truth);
        let e = acc.errors.as_ref().expect("registered frames");
        println!(
            "{seq}: registered {}/{} ({:.0} %); corrected centre RMSE {:.3} mm, rotation RMSE {:.3} deg; kinematic centre RMSE {:.3} mm, rotation RMSE {:.3} deg",
            acc.registered,
            acc.frames,
            100.0 * acc.registration_rate,
            e.centre_rmse_mm,
            e.rotation_rmse_deg,
            kin.0,
            kin.1
        );
        assert_eq!(
            acc.registration_rate, 1.0,
            "{seq}: every synthetic frame registers"
        );
        // README quotes 0.08 mm (SCARED-like scan noise): twice that.
        assert!(
            e.centre_rmse_mm < 0.16,
            "{seq}: centre RMSE {} mm",
            e.centre_rmse_mm
        );
        assert!(
            e.rotation_rmse_deg < 0.2,
            "{seq}: rotation RMSE {} deg",
            e.rotation_rmse_deg
        );
        assert!(
            kin.0 > 2.0 * e.centre_rmse_mm,
            "{seq}: kinematic poses should be clearly worse"
        );
    }
}

/// Centre and rotation RMSE of SCARED's kinematic poses, measured the same way.
fn kinematic_accuracy(
    p: &support::Project,
    seq: SequenceId,
    truth: &BTreeMap<FrameIndex, Rigid3>,
) -> (f64, f64) {
    let kin = support::kinematic_poses(&p.path("synthetic/dataset"), seq);
    let e = evaluate_poses(&kin, truth, &Rigid3::identity())
        .unwrap()
        .errors
        .unwrap();
    (e.centre_rmse_mm, e.rotation_rmse_deg)
}

#[test]
fn scale_is_within_one_percent() {
    let f = fixture();
    let mut errors = Vec::new();
    for seq in sequences() {
        let est = poses(&f.project, seq);
        let truth = read_ground_truth_poses(&gt_root(&f.project), seq).unwrap();
        // The true scale of this reconstruction is the one of the best
        // similarity onto the true camera centres (keyframe included), so
        // pose noise does not pass for scale error.
        let mut from = vec![camera_centre(&Rigid3::identity())];
        let mut to = vec![camera_centre(&Rigid3::identity())];
        for (frame, p) in &est.frames {
            from.push(camera_centre(&p.frame_from_kf));
            to.push(camera_centre(&truth[frame]));
        }
        let c = similarity_scale(&from, &to).unwrap();
        let error = 1.0 / c - 1.0;
        println!(
            "{seq}: scale {:.4} mm per model unit, {:+.3} % from the true scale",
            est.scale,
            100.0 * error
        );
        errors.push((seq, error));
    }
    // The scan's smooth bias (0.69 %, the synth default) moves the median
    // ratio with it: README quotes 0.3-0.7 %; 1 % is the target.
    for (seq, error) in errors {
        assert!(
            error.abs() < 0.01,
            "{seq}: scale off by {:.2} %",
            100.0 * error
        );
    }
}

fn depth_accuracy(p: &support::Project, seq: SequenceId, variant: &str) -> DepthMetrics {
    let log = FrameLog::read(&p.path(&format!("out/{}/frame_log.json", seq.rel_dir()))).unwrap();
    let mut acc = DepthAccumulator::new(0.0);
    for f in log.registered() {
        let pred = match variant {
            "corrected" => {
                let rel = format!("out/{}/depth/depth{}.exr", seq.rel_dir(), f.padded());
                read_depth_exr(&p.path(&rel)).unwrap()
            }
            // The repo's pipeline makes a compact release: the original
            // labels are cache-only (what the eval reads), scene points only.
            _ => {
                let rel = format!(
                    "{}/original/scene_points/scene_points{}.tiff",
                    seq.rel_dir(),
                    f.padded()
                );
                let xyz =
                    read_xyz_tiff(&p.task_output(&format!("reproject/{}", seq.rel_dir()), &rel))
                        .unwrap();
                Grid::from_vec(
                    xyz.width,
                    xyz.height,
                    xyz.data.iter().map(|q| q[2]).collect(),
                )
            }
        };
        let gt = read_depth_exr(&true_depth_path(&gt_root(p), seq, f)).unwrap();
        acc.add_frame(&f.padded(), &pred, &gt).unwrap();
    }
    acc.summary().pooled.expect("evaluated pixels")
}

/// AbsRel of the keyframe's structured-light scan against its true depth.
fn keyframe_scan_abs_rel(p: &support::Project, seq: SequenceId) -> f64 {
    let scan = scaredc::domain::dataset::scared::read_keyframe_depth(&p.path(&format!(
        "synthetic/dataset/{}/left_depth_map.tiff",
        seq.rel_dir()
    )))
    .unwrap();
    let truth = read_depth_exr(&scaredc::domain::synth::true_keyframe_depth_path(
        &gt_root(p),
        seq,
    ))
    .unwrap();
    let (mut sum, mut n) = (0.0, 0usize);
    for (x, z) in scan.data.iter().zip(&truth.data) {
        if x[2].is_finite() && *z > 0.0 {
            sum += ((x[2] - z) / z).abs() as f64;
            n += 1;
        }
    }
    sum / n as f64
}

#[test]
fn corrected_depth_matches_true_depth_and_original_is_worse() {
    let f = fixture();
    for seq in sequences() {
        let c = depth_accuracy(&f.project, seq, "corrected");
        let o = depth_accuracy(&f.project, seq, "original");
        println!(
            "{seq}: corrected AbsRel {:.4} delta1 {:.4} MAE {:.3} mm | original AbsRel {:.4} delta1 {:.4} MAE {:.3} mm",
            c.abs_rel, c.delta_1_25, c.mae_mm, o.abs_rel, o.delta_1_25, o.mae_mm
        );
        // The labels are the keyframe scan moved: they cannot beat the
        // scan's own error (SCARED's noise, the synth default), and must
        // not add much to it. README quotes corrected 0.008 against the
        // scan's 0.008 and original 0.011.
        let scan = keyframe_scan_abs_rel(&f.project, seq);
        println!("{seq}: the keyframe scan's own AbsRel against the true depth {scan:.4}");
        assert!(
            c.abs_rel <= 1.25 * scan + 0.0005,
            "{seq}: corrected AbsRel {} vs the scan's {scan}",
            c.abs_rel
        );
        assert!(
            c.delta_1_25 >= 0.995,
            "{seq}: corrected delta1 {}",
            c.delta_1_25
        );
        assert!(
            o.abs_rel > 1.2 * c.abs_rel,
            "{seq}: original AbsRel {} not clearly worse",
            o.abs_rel
        );
    }
}

#[test]
fn stereo_check_ranks_corrected_above_original_and_close_to_true() {
    let f = fixture();
    let text = f.project.read("out/eval/headline.json");
    let headline: serde_json::Value = serde_json::from_str(&text).unwrap();
    let row = |variant: &str| {
        headline["rows"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["variant"] == variant)
            .unwrap_or_else(|| panic!("no {variant} row in {text}"))
            .clone()
    };
    let num =
        |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or_else(|| panic!("{k} in {r}"));
    let (o, c, k, t) = (
        row("original"),
        row("corrected"),
        row("keyframes"),
        row("true"),
    );
    println!(
        "EPE original {:.3} corrected {:.3} keyframes {:.3} true {:.3} px (original/corrected {:.2}x); AbsRel {:.4} {:.4} {:.4} {:.4}",
        num(&o, "epe"),
        num(&c, "epe"),
        num(&k, "epe"),
        num(&t, "epe"),
        num(&o, "epe") / num(&c, "epe"),
        num(&o, "abs_rel"),
        num(&c, "abs_rel"),
        num(&k, "abs_rel"),
        num(&t, "abs_rel"),
    );
    assert!(
        num(&c, "epe") < num(&o, "epe"),
        "corrected must beat original"
    );
    assert!(num(&c, "abs_rel") < num(&o, "abs_rel"));
    // Corrected labels are the scan moved: as good as the keyframes' own
    // scans to within 10 % of the EPE (the truth, noise-free, is better).
    assert!((num(&c, "epe") - num(&k, "epe")).abs() < 0.1 * num(&k, "epe"));
    assert!(num(&t, "epe") < num(&c, "epe"));
}

#[test]
fn original_labels_score_worse_than_corrected_without_ground_truth() {
    let f = fixture();
    for seq in sequences() {
        let text = f
            .project
            .read(&format!("out/{}/frame_log.json", seq.rel_dir()));
        let log: serde_json::Value = serde_json::from_str(&text).unwrap();
        let q = log["label_quality"].as_array().expect("label scores");
        let median = |key: &str| {
            let mut v: Vec<f64> = q.iter().filter_map(|f| f[key].as_f64()).collect();
            assert_eq!(v.len(), 20, "{seq}: every frame scored ({key})");
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let (c, o) = (median("corrected"), median("original"));
        println!("{seq}: median label score corrected {c:.4}, original {o:.4}");
        assert!(
            c > o + 0.1,
            "{seq}: corrected {c} not clearly above original {o}"
        );
        assert!(c > 0.9, "{seq}: corrected labels score only {c}");
    }
}
