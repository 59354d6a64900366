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
//!   that label scaled by 1 %, 2 % and 3 %; decision with the default bound
//!   (`StereoAgreementParams::default()`). A real run adds the recovered
//!   scale's error (docs/GUIDE.md: within 0.15 % on these sequences).
//!
//! `cargo run --release --example stereo_witness_sweep -- [SEEDS] [FRAMES] [SCALE]`
//! (defaults 1-5, 6 frames, 0.25: 320x256). Also prints the witness's time
//! per frame pair.

use std::collections::BTreeMap;
use std::time::Instant;

use anyhow::Context;
use scaredc::domain::core::types::{FrameIndex, SequenceId};
use scaredc::domain::dataset::scared::read_keyframe_depth;
use scaredc::domain::formats::opencv_yaml::read_calibration;
use scaredc::domain::formats::rasters::read_rgb_png;
use scaredc::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
use scaredc::domain::reproject::reprojector::{ReprojectParams, Reprojector};
use scaredc::domain::reproject::stereo_agreement::{FrameStereo, StereoAgreementParams, disagreement};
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
    format!("{:.4} / {:.4} / {:.4}", v[0], v[v.len() / 2], v[v.len() - 1])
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
    // Frame rows by label scale: (|ln r|, ratio, spread, excluded).
    let mut frame_rows: BTreeMap<u32, Vec<(f64, f64, bool)>> = BTreeMap::new();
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
            let calib =
                read_calibration(&sdir.join("endoscope_calibration.yaml"), left.width, left.height)?;
            let scan = read_keyframe_depth(&sdir.join("left_depth_map.tiff"))?;
            let r = check_keyframe(&calib, &left, &right, &scan, &thresholds)?;
            let case = cfg.case_of(seq).map_or("healthy", HardCase::name).to_string();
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
            // The video frames, extracted as the frames stage does.
            let video = sdir.join("data/rgb.mp4");
            let info = probe_video(&video)?;
            let (ldir, rdir) = (dir.path().join("l"), dir.path().join("r"));
            for d in [&ldir, &rdir] {
                let _ = std::fs::remove_dir_all(d);
                std::fs::create_dir_all(d)?;
            }
            let out = extract_stereo_frames(&video, &info, &ldir, &rdir).output()?;
            anyhow::ensure!(out.status.success(), "ffmpeg failed");
            let truth = read_ground_truth_poses(&root, seq)?;
            let reprojector = Reprojector::new(&scan, ReprojectParams::default())?;
            let witness = StereoWitness::new(&calib, &RectifyOptions::default())?;
            for (f, pose) in &truth {
                let l = read_rgb_png(&frame_png_path(&ldir, *f))?;
                let rr = read_rgb_png(&frame_png_path(&rdir, *f))?;
                let t = Instant::now();
                let frame = witness.measure(&l, &rr)?;
                times.push(t.elapsed().as_secs_f64() * 1e3);
                let label = reprojector.reproject(pose, &calib.left);
                for pct in [0u32, 1, 2, 3] {
                    let mut d = label.depth.clone();
                    d.data.iter_mut().for_each(|z| *z *= 1.0 + pct as f32 / 100.0);
                    let a = label_agreement(&frame, LabelGrid::Pinhole(&d, &calib.left));
                    let Some(a) = a else { continue };
                    let s = FrameStereo {
                        frame: FrameIndex(f.0),
                        corners: frame.summary.corners,
                        matches: frame.summary.matches,
                        median_abs_dy_px: frame.summary.median_abs_dy,
                        corrected: Some(a),
                        original: None,
                    };
                    let excluded = disagreement(&s, &params).is_some();
                    frame_rows.entry(pct).or_default().push((a.median_ratio, a.log_spread, excluded));
                }
            }
        }
    }
    println!("\n## Calibration check (keyframe pairs), seeds {seeds:?}, scale {scale}");
    println!("| case | runs | scan / stereo min / median / max | spread min / median / max | median |dy| px min / median / max | flagged |");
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
    println!(
        "\n## Frame agreement (healthy sequences' video frames, label = scan through the true pose x scale), bound {:.4}",
        params.max_abs_log_ratio.exp()
    );
    println!("| label scale | frames | label / stereo min / median / max | spread min / median / max | excluded |");
    for (pct, rows) in &frame_rows {
        let mut ratio: Vec<f64> = rows.iter().map(|r| r.0).collect();
        let mut spread: Vec<f64> = rows.iter().map(|r| r.1).collect();
        let excluded = rows.iter().filter(|r| r.2).count();
        println!(
            "| x {:.2} | {} | {} | {} | {excluded} |",
            1.0 + *pct as f64 / 100.0,
            rows.len(),
            stats(&mut ratio),
            stats(&mut spread)
        );
    }
    let mut t = times.clone();
    println!("\nwitness time per frame pair (ms, min / median / max): {}", stats(&mut t));
    Ok(())
}
