//! The registration gate's figures against the true pose error, over hard
//! cases, seeds and structured-light noise levels: the measurement behind
//! the gate's defaults (`domain::colmap::ladder`, docs/GUIDE.md "The gate").
//!
//! For each seed it generates a synthetic dataset (one healthy sequence and
//! one of each hard case, exact keyframe scans), runs the pipeline's
//! `frames` and `colmap` stages with real COLMAP and every ladder attempt
//! (`try_every_attempt`), then scores each attempt's kept model against its
//! keyframe scan with the synthetic scan error (`domain::synth::scan_error`)
//! put on at each noise level, with several noise draws: the gate's
//! evidence (`domain::colmap::evidence`), the scale from that noisy scan
//! and the camera-centre error that scale gives against the truth.
//!
//! `cargo run --release --example gate_sweep -- WORK_DIR SEEDS LEVELS [FRAMES]`,
//! e.g. `... /tmp/sweep 1,2,3,4,5 0,0.0069,0.015 16`. Rows go to stdout as
//! TSV (and `WORK_DIR/rows.tsv`); COLMAP runs are kept in WORK_DIR and
//! reused by a rerun (the pipeline's cache).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};
use scaredc::domain::colmap::evidence::keyframe_evidence;
use scaredc::domain::colmap::{ImageRole, Model, parse_image_name};
use scaredc::domain::core::geometry::{Rigid3, camera_centre};
use scaredc::domain::core::types::SequenceId;
use scaredc::domain::dataset::scared::read_keyframe_depth;
use scaredc::domain::eval::poses::{evaluate_poses, similarity_scale};
use scaredc::domain::formats::opencv_yaml::read_calibration;
use scaredc::domain::formats::rasters::read_rgb_png;
use scaredc::domain::scale::recover::{MetricPoses, ScaleParams, recover_scale};
use scaredc::domain::synth::ScanError;
use scaredc::domain::synth::read_ground_truth_poses;
use scaredc::domain::synth::rng::{SplitMix64, derive};

/// keyframe -> case (keyframe 1 is healthy).
const CASES: [(u32, &str); 7] = [
    (1, "healthy"),
    (2, "short_sweep"),
    (3, "low_texture"),
    (4, "specular"),
    (5, "blur"),
    (6, "occluder"),
    (7, "textureless"),
];
const NOISE_DRAWS: u64 = 3;

const PIPELINE: &str = r#"
[pipeline]
dataset = "dataset"
out = "out"
cache = "cache"
[executor]
kind = "local"
[stages.frames]
kind = "frames"
[stages.colmap]
kind = "colmap"
after = ["frames"]
threads = 2
[stages.colmap.params]
matcher = "sequential"
refine_focal = false
refine_principal_point = false
first_octave = "auto"
try_every_attempt = true
"#;

fn bin() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    // target/release/examples/gate_sweep -> target/release/scaredc
    exe.parent()
        .and_then(Path::parent)
        .expect("target dir")
        .join("scaredc")
}

fn run(cmd: &mut Command) -> anyhow::Result<()> {
    let out = cmd.output().with_context(|| format!("running {cmd:?}"))?;
    if !out.status.success() {
        bail!(
            "{cmd:?} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

fn prepare(work: &Path, seed: u64, frames: u32) -> anyhow::Result<PathBuf> {
    let dir = work.join(format!("seed_{seed}"));
    std::fs::create_dir_all(&dir)?;
    let mut synth = Command::new(bin());
    synth.args(["synth", "--out"]).arg(&dir).args([
        "--seed",
        &seed.to_string(),
        "--datasets",
        "1",
        "--keyframes",
        &CASES.len().to_string(),
        "--frames",
        &frames.to_string(),
        "--scan-error",
        "exact",
    ]);
    for (k, case) in CASES.iter().filter(|c| c.1 != "healthy") {
        synth.args(["--case", &format!("dataset_1/keyframe_{k}={case}")]);
    }
    run(&mut synth)?;
    std::fs::write(dir.join("pipeline.toml"), PIPELINE)?;
    let mut pipeline = Command::new(bin());
    pipeline
        .current_dir(&dir)
        .args(["-p", "pipeline.toml", "run", "-j", "2"]);
    // A refused sequence makes the run exit 1; the models are still kept.
    let _ = pipeline.output().context("running the pipeline")?;
    Ok(dir)
}

/// The keyframe pose and the frames' `cam_from_world` of a kept model.
fn poses(
    model: &Model,
) -> Option<(
    Rigid3,
    BTreeMap<scaredc::domain::core::types::FrameIndex, Rigid3>,
    u32,
)> {
    let mut kf = None;
    let mut frames = BTreeMap::new();
    for im in model.images.values() {
        match parse_image_name(&im.name) {
            Some(ImageRole::Keyframe) => kf = Some((im.cam_from_world(), im.image_id)),
            Some(ImageRole::Frame(f)) => {
                frames.insert(f, im.cam_from_world());
            }
            None => {}
        }
    }
    kf.map(|(k, id)| (k, frames, id))
}

fn fmt(x: Option<f64>) -> String {
    x.map_or("-".into(), |v| format!("{v:.5}"))
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (work, seeds, levels, frames) = match args.as_slice() {
        [w, s, l] => (w, s, l, 16),
        [w, s, l, f] => (w, s, l, f.parse()?),
        _ => bail!("usage: gate_sweep WORK_DIR SEEDS LEVELS [FRAMES]"),
    };
    let work = PathBuf::from(work);
    let seeds: Vec<u64> = seeds.split(',').map(str::parse).collect::<Result<_, _>>()?;
    let levels: Vec<f64> = levels
        .split(',')
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(&work)?;
    let header = "case\tseed\tattempt\tname\tlevel\tdraw\tregistered\tframes\tpoints\tspread\trobust_sigma\tnoise_floor\texcess_spread\tframe_scale_spread\tfocal_drift\tscale_se\tscale_err_pct\tcentre_rmse_mm\tkinematic_mm";
    let mut rows = vec![header.to_string()];
    println!("{header}");
    for &seed in &seeds {
        let dir = prepare(&work, seed, frames)?;
        let dataset = dir.join("dataset");
        for (k, case) in CASES {
            let seq = SequenceId::new(1, k);
            let seq_dir = dataset.join(seq.rel_dir());
            let truth = read_ground_truth_poses(&dataset, seq)?;
            let exact = read_keyframe_depth(&seq_dir.join("left_depth_map.tiff"))?;
            let image = read_rgb_png(&seq_dir.join("Left_Image.png"))?;
            let calib = read_calibration(
                &seq_dir.join("endoscope_calibration.yaml"),
                exact.width,
                exact.height,
            )?;
            let kinematic = kinematic_rmse(&seq_dir, &truth)?;
            let log_dir = dir.join("out/logs/colmap").join(seq.rel_dir());
            for attempt in 0..8 {
                let model_dir = log_dir.join(format!("attempt_{attempt}/model"));
                // A failed attempt has a log but no model.
                if !model_dir.join("cameras.bin").is_file() {
                    continue;
                }
                let model = Model::read_binary(&model_dir)?;
                let Some((kf, cams, kf_id)) = poses(&model) else {
                    continue;
                };
                let keyframe = &model.images[&kf_id];
                let name = attempt_name(&dir, seq, attempt);
                for &level in &levels {
                    for draw in 0..NOISE_DRAWS {
                        let err = ScanError::at_level(level);
                        let mut rng = SplitMix64::new(derive(seed, &[k as u64, draw, 77]));
                        let depth = err
                            .field(exact.width, exact.height, &mut rng)
                            .apply(&exact, &image);
                        let params = ScaleParams {
                            max_spread: f64::MAX,
                            min_points: 1,
                            ..ScaleParams::default()
                        };
                        let ev = keyframe_evidence(&model, keyframe, &depth, &calib.left, &params);
                        let (scale_err, rmse) =
                            match recover_scale(&model, keyframe, &depth, &params) {
                                Ok(r) => {
                                    let est = MetricPoses::from_unscaled(
                                        &kf,
                                        &cams,
                                        r.scale,
                                        r.intrinsics,
                                    );
                                    let acc = evaluate_poses(
                                        &est.frame_from_kf(),
                                        &truth,
                                        &Rigid3::identity(),
                                    )?;
                                    let mut from = vec![camera_centre(&Rigid3::identity())];
                                    let mut to = from.clone();
                                    for (f, p) in &est.frames {
                                        from.push(camera_centre(&p.frame_from_kf));
                                        to.push(camera_centre(&truth[f]));
                                    }
                                    let c = similarity_scale(&from, &to);
                                    (
                                        c.map(|c| 100.0 * (1.0 / c - 1.0)),
                                        acc.errors.map(|e| e.centre_rmse_mm),
                                    )
                                }
                                Err(_) => (None, None),
                            };
                        let row = format!(
                            "{case}\t{seed}\t{attempt}\t{name}\t{level}\t{draw}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{kinematic:.4}",
                            cams.len(),
                            truth.len(),
                            ev.points,
                            fmt(ev.spread),
                            fmt(ev.robust_sigma),
                            fmt(ev.noise_floor),
                            fmt(ev.excess_spread),
                            fmt(ev.frame_scale_spread),
                            fmt(ev.focal_drift),
                            fmt(ev.scale_std_error),
                            fmt(scale_err),
                            fmt(rmse),
                        );
                        println!("{row}");
                        rows.push(row);
                    }
                }
            }
        }
        std::fs::write(work.join("rows.tsv"), rows.join("\n") + "\n")?;
    }
    Ok(())
}

fn attempt_name(dir: &Path, seq: SequenceId, attempt: usize) -> String {
    let reg = dir
        .join("out")
        .join(seq.rel_dir())
        .join("colmap/registration.json");
    std::fs::read_to_string(reg)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["attempts"][attempt]["name"].as_str().map(str::to_string))
        .unwrap_or_else(|| "?".into())
        .replace(' ', "_")
}

/// Centre RMSE of SCARED's kinematic poses against the truth.
fn kinematic_rmse(
    seq_dir: &Path,
    truth: &BTreeMap<scaredc::domain::core::types::FrameIndex, Rigid3>,
) -> anyhow::Result<f64> {
    let files = scaredc::domain::dataset::scared::SequenceFiles::locate(seq_dir)?;
    let (w, h) = files.image_size()?;
    let kin: BTreeMap<_, _> = files
        .frame_data
        .context("frame_data")?
        .read_all_frame_data(w, h)?
        .into_iter()
        .map(|(f, fd)| (f, fd.frame_from_kf))
        .collect();
    let acc = evaluate_poses(&kin, truth, &Rigid3::identity())?;
    Ok(acc.errors.map_or(f64::NAN, |e| e.centre_rmse_mm))
}
