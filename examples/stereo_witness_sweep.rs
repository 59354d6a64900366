//! The stereo witness's two decisions over seeds (issue 24), on synthetic
//! SCARED data with SCARED-like scan error and sensor noise: a measurement
//! that prints tables, not a test.
//!
//! Per seed, `synth` datasets 1, 6 and 8 with two keyframes each, the
//! second one `bad_calibration` (its written R and T off by 1 degree and
//! (0.8, 0.35, -0.2) mm, the images from the true rig). Then:
//! - **calibration check** of every keyframe pair with its written
//!   calibration (`domain::witness::check_keyframe`, the defaults): median
//!   |dy|, scan / stereo ratio and spread, decision;
//! - **frame agreement** of every video frame of the healthy sequences: the
//!   frame's pair witnessed with its calibration, against the label the
//!   release would publish with a perfect pose (the keyframe scan reprojected
//!   through the true frame_from_kf, `domain::reproject::reprojector`), and
//!   that label scaled by 1 %, 2 % and 3 %; decided as the reproject stage
//!   does: relative to the sequence's reference (the keyframe pair's scan /
//!   stereo, witnessed with the same rectification,
//!   `stereo_agreement::stereo_reference`) with the default bound
//!   (`StereoAgreementParams::default()`). The absolute decision (the rig
//!   taken at its word) is printed beside it for contrast. The same again
//!   with the witness's rig baseline 2 % long (T x 1.02 in the calibration
//!   the witness is given, images and labels from the true rig): SCARED's
//!   calibrations are approximate, and that must exclude no healthy frame.
//!   A real run adds the recovered scale's error (docs/GUIDE.md: within
//!   0.15 % on these sequences).
//!
//! `cargo run --release --example stereo_witness_sweep -- [SEEDS] [FRAMES] [SCALE]`
//! (defaults 1-5, 6 frames, 0.25: 320x256). Also prints the witness's time
//! per frame pair.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use scaredc::domain::core::geometry::StereoCalibration;
use scaredc::domain::core::types::{FrameIndex, RgbImage, SequenceId, XyzImage};
use scaredc::domain::dataset::scared::read_keyframe_depth;
use scaredc::domain::formats::opencv_yaml::read_calibration;
use scaredc::domain::formats::rasters::read_rgb_png;
use scaredc::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
use scaredc::domain::reproject::reprojector::{ReprojectParams, Reprojector};
use scaredc::domain::reproject::stereo_agreement::{
    FrameStereo, StereoAgreementParams, StereoReference, disagreement, stereo_reference,
};
use scaredc::domain::stereo::rectify::RectifyOptions;
use scaredc::domain::synth::cases::HardCase;
use scaredc::domain::synth::{SynthConfig, generate, read_ground_truth_poses};
use scaredc::domain::witness::{
    CalibrationThresholds, LabelGrid, StereoWitness, check_keyframe, label_agreement,
};

fn stats(v: &mut [f64]) -> String {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return "-".into();
    }
    format!(
        "{:.4} / {:.4} / {:.4}",
        v[0],
        v[v.len() / 2],
        v[v.len() - 1]
    )
}

/// The label scales measured on every frame, in percent.
const SCALES: [u32; 4] = [0, 1, 2, 3];
/// The witness's rig baseline: true, and 2 % long.
const RIGS: [f64; 2] = [1.0, 1.02];

/// One frame's row: label / stereo, label / stereo over the reference,
/// spread, excluded (relative), excluded (absolute).
type FrameRow = (f64, f64, f64, bool, bool);

/// Frame rows by (rig baseline x 100, label scale %).
type FrameRows = BTreeMap<(u32, u32), Vec<FrameRow>>;

/// The keyframe pair and scan, and the frames' pairs with their true poses.
struct Healthy<'a> {
    calib: &'a StereoCalibration,
    keyframe: (&'a RgbImage, &'a RgbImage),
    scan: &'a XyzImage,
    /// (frame, left, right, true frame_from_kf).
    frames: Vec<(
        FrameIndex,
        RgbImage,
        RgbImage,
        scaredc::domain::core::geometry::Rigid3,
    )>,
}

/// Every frame of a healthy sequence, every label scale, with the witness's
/// rig baseline times `baseline`; rows into `rows`, witness times into
/// `times`. The reference is measured with the same witness as the frames.
fn measure_sequence(
    h: &Healthy,
    baseline: f64,
    params: &StereoAgreementParams,
    rows: &mut FrameRows,
    times: &mut Vec<f64>,
) -> anyhow::Result<StereoReference> {
    let mut calib = *h.calib;
    calib.right_from_left = calib.right_from_left.with_scaled_translation(baseline);
    let witness = StereoWitness::new(&calib, &RectifyOptions::default())?;
    let kf = witness.measure(h.keyframe.0, h.keyframe.1)?;
    let kf = label_agreement(&kf, LabelGrid::LeftXyz(h.scan));
    let reprojector = Reprojector::new(h.scan, ReprojectParams::default())?;
    let mut by_scale: BTreeMap<u32, Vec<FrameStereo>> = BTreeMap::new();
    for (f, l, r, pose) in &h.frames {
        let t = Instant::now();
        let frame = witness.measure(l, r)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        // The label on its pinhole grid, as the release writes it: the
        // true rig's left camera (the witness's left camera is the same).
        let label = reprojector.reproject(pose, &h.calib.left);
        for pct in SCALES {
            let mut d = label.depth.clone();
            d.data
                .iter_mut()
                .for_each(|z| *z *= 1.0 + pct as f32 / 100.0);
            let a = label_agreement(&frame, LabelGrid::Pinhole(&d, &h.calib.left));
            by_scale.entry(pct).or_default().push(FrameStereo {
                frame: *f,
                corners: frame.summary.corners,
                matches: frame.summary.matches,
                median_abs_dy_px: frame.summary.median_abs_dy,
                corrected: a,
                original: None,
            });
        }
    }
    let absolute = stereo_reference(None, &[], params);
    let reference = stereo_reference(kf, &by_scale[&0], params);
    for (pct, frames) in &by_scale {
        // Each label scale is its own sequence: its frames' fallback would
        // be its own median (the keyframe testifies on every seed here).
        let reference = stereo_reference(kf, frames, params);
        for s in frames {
            let Some(a) = s.corrected else { continue };
            rows.entry(((baseline * 100.0).round() as u32, *pct))
                .or_default()
                .push((
                    a.median_ratio,
                    a.median_ratio / reference.median_ratio,
                    a.log_spread,
                    disagreement(s, &reference, params).is_some(),
                    disagreement(s, &absolute, params).is_some(),
                ));
        }
    }
    Ok(reference)
}

/// The healthy sequence's video frames, extracted as the frames stage does.
fn video_frames(
    root: &Path,
    sdir: &Path,
    seq: SequenceId,
    scratch: &Path,
) -> anyhow::Result<
    Vec<(
        FrameIndex,
        RgbImage,
        RgbImage,
        scaredc::domain::core::geometry::Rigid3,
    )>,
> {
    let video = sdir.join("data/rgb.mp4");
    let info = probe_video(&video)?;
    let (ldir, rdir) = (scratch.join("l"), scratch.join("r"));
    for d in [&ldir, &rdir] {
        let _ = std::fs::remove_dir_all(d);
        std::fs::create_dir_all(d)?;
    }
    let out = extract_stereo_frames(&video, &info, &ldir, &rdir).output()?;
    anyhow::ensure!(out.status.success(), "ffmpeg failed");
    let truth = read_ground_truth_poses(root, seq)?;
    truth
        .into_iter()
        .map(|(f, pose)| {
            let l = read_rgb_png(&frame_png_path(&ldir, f))?;
            let r = read_rgb_png(&frame_png_path(&rdir, f))?;
            Ok((f, l, r, pose))
        })
        .collect()
}

fn print_tables(
    seeds: &[u64],
    scale: f64,
    params: &StereoAgreementParams,
    calib_rows: &[(String, f64, f64, f64, bool)],
    frame_rows: &FrameRows,
    references: &BTreeMap<u32, Vec<f64>>,
) {
    println!("\n## Calibration check (keyframe pairs), seeds {seeds:?}, scale {scale}");
    println!(
        "| case | runs | scan / stereo min / median / max | spread min / median / max | median |dy| px min / median / max | flagged |"
    );
    for case in ["healthy", "bad_calibration"] {
        let rows: Vec<_> = calib_rows.iter().filter(|r| r.0 == case).collect();
        let mut ratio: Vec<f64> = rows.iter().map(|r| r.1).collect();
        let mut spread: Vec<f64> = rows.iter().map(|r| r.2).collect();
        let mut dy: Vec<f64> = rows.iter().map(|r| r.3).collect();
        let flagged = rows.iter().filter(|r| !r.4).count();
        println!(
            "| {case} | {} | {} | {} | {} | {flagged} |",
            rows.len(),
            stats(&mut ratio),
            stats(&mut spread),
            stats(&mut dy)
        );
    }
    println!("\n## Reference (keyframe scan / stereo, the frames' witness)");
    for (rig, r) in references {
        let mut r = r.clone();
        println!(
            "rig baseline x {:.2}: {} sequences, {}",
            *rig as f64 / 100.0,
            r.len(),
            stats(&mut r)
        );
    }
    println!(
        "\n## Frame agreement (healthy sequences' video frames, label = scan through the true pose x scale), bound {:.4}",
        params.max_abs_log_ratio.exp()
    );
    println!(
        "| rig baseline | label scale | frames | label / stereo min / median / max | relative to reference min / median / max | spread min / median / max | excluded (relative) | excluded (absolute) |"
    );
    for ((rig, pct), rows) in frame_rows {
        let col = |i: usize| -> Vec<f64> { rows.iter().map(|r| [r.0, r.1, r.2][i]).collect() };
        let relative = rows.iter().filter(|r| r.3).count();
        let absolute = rows.iter().filter(|r| r.4).count();
        println!(
            "| x {:.2} | x {:.2} | {} | {} | {} | {} | {relative} | {absolute} |",
            *rig as f64 / 100.0,
            1.0 + *pct as f64 / 100.0,
            rows.len(),
            stats(&mut col(0)),
            stats(&mut col(1)),
            stats(&mut col(2))
        );
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seeds: Vec<u64> = match args.first() {
        Some(s) => s.split(',').map(|x| x.parse()).collect::<Result<_, _>>()?,
        None => (1..=5).collect(),
    };
    let frames: u32 = args.get(1).map_or(Ok(6), |s| s.parse())?;
    let scale: f64 = args.get(2).map_or(Ok(0.25), |s| s.parse())?;
    let params = StereoAgreementParams::default();
    let thresholds = CalibrationThresholds::default();
    // Calibration rows: (case, ratio, spread, |dy|, passed).
    let mut calib_rows: Vec<(String, f64, f64, f64, bool)> = Vec::new();
    let mut frame_rows = FrameRows::new();
    let mut references: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    let mut times = Vec::new();
    for &seed in &seeds {
        let dir = tempfile::tempdir()?;
        let root = dir.path().join("dataset");
        let mut cfg = SynthConfig {
            seed,
            datasets: vec![1, 6, 8],
            keyframes: 2,
            frames,
            scale,
            ..SynthConfig::default()
        };
        for d in &cfg.datasets {
            cfg.cases
                .insert(SequenceId::new(*d, 2).rel_dir(), HardCase::BadCalibration);
        }
        generate(&cfg, &root)?;
        for seq in cfg.sequences() {
            let sdir = root.join(seq.rel_dir());
            let left = read_rgb_png(&sdir.join("Left_Image.png"))?;
            let right = read_rgb_png(&sdir.join("Right_Image.png"))?;
            let calib = read_calibration(
                &sdir.join("endoscope_calibration.yaml"),
                left.width,
                left.height,
            )?;
            let scan = read_keyframe_depth(&sdir.join("left_depth_map.tiff"))?;
            let r = check_keyframe(&calib, &left, &right, &scan, &thresholds)?;
            let case = cfg
                .case_of(seq)
                .map_or("healthy", HardCase::name)
                .to_string();
            let a = r.scan.context("no scan samples")?;
            println!("seed {seed} {seq} {case}: {}", r.describe());
            calib_rows.push((
                case.clone(),
                a.median_ratio,
                a.log_spread,
                r.median_abs_dy_px.unwrap_or(f64::NAN),
                r.passed,
            ));
            if case != "healthy" {
                continue;
            }
            let h = Healthy {
                calib: &calib,
                keyframe: (&left, &right),
                scan: &scan,
                frames: video_frames(&root, &sdir, seq, dir.path())?,
            };
            for baseline in RIGS {
                let reference =
                    measure_sequence(&h, baseline, &params, &mut frame_rows, &mut times)?;
                println!("  rig x {baseline:.2}: reference {reference:?}");
                let rig = (baseline * 100.0).round() as u32;
                references
                    .entry(rig)
                    .or_default()
                    .push(reference.median_ratio);
            }
        }
    }
    print_tables(
        &seeds,
        scale,
        &params,
        &calib_rows,
        &frame_rows,
        &references,
    );
    let mut t = times.clone();
    println!(
        "\nwitness time per frame pair (ms, min / median / max): {}",
        stats(&mut t)
    );
    Ok(())
}
