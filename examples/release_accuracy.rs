//! How far a finished run's published poses are from a synthetic dataset's
//! truth, per sequence: what the colmap stage decided, frames registered,
//! camera-centre RMSE and max of the published (`scale/poses.json`) and of
//! the kinematic poses, and the scale's error. For trying a change of
//! `synth` (noise, `--breathing`, a hard case) or of `pipeline.toml` end to
//! end, as a user would, without a test.
//!
//! `cargo run --release --example release_accuracy -- OUT_DIR DATASET_ROOT`
//! (the run's `out` and the synthetic dataset's root). Prints a Markdown table.

use std::path::{Path, PathBuf};

use anyhow::Context;
use scaredc::domain::core::geometry::{Rigid3, camera_centre};
use scaredc::domain::dataset::layout::discover_sequences;
use scaredc::domain::dataset::scared::SequenceFiles;
use scaredc::domain::eval::poses::{evaluate_poses, similarity_scale};
use scaredc::domain::scale::recover::MetricPoses;
use scaredc::domain::synth::read_ground_truth_poses;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [out, root] = args.as_slice() else {
        anyhow::bail!("usage: release_accuracy OUT_DIR DATASET_ROOT");
    };
    let (out, root) = (PathBuf::from(out), PathBuf::from(root));
    println!(
        "| sequence | colmap | registered | centre RMSE mm | centre max mm | kinematic RMSE mm | scale error % |"
    );
    println!("|---|---|---|---:|---:|---:|---:|");
    for seq in discover_sequences(&root)? {
        let dir = out.join(seq.rel_dir());
        let status = registration_status(&dir);
        let truth = read_ground_truth_poses(&root, seq)?;
        let kinematic = evaluate_poses(&kinematic_poses(&root, seq)?, &truth, &Rigid3::identity())?
            .errors
            .map_or(f64::NAN, |e| e.centre_rmse_mm);
        let poses_file = dir.join("scale/poses.json");
        if !poses_file.is_file() {
            println!(
                "| {seq} | {status} | 0/{} | - | - | {kinematic:.3} | - |",
                truth.len()
            );
            continue;
        }
        let poses = MetricPoses::read_json(&poses_file)
            .with_context(|| format!("reading {}", poses_file.display()))?;
        let est = poses.frame_from_kf();
        let acc = evaluate_poses(&est, &truth, &Rigid3::identity())?;
        let e = acc.errors.context("no registered frame")?;
        // Scale error: the similarity between estimated and true centres.
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for (f, p) in &est {
            if let Some(t) = truth.get(f) {
                a.push(camera_centre(p));
                b.push(camera_centre(t));
            }
        }
        let scale_err = similarity_scale(&a, &b).map_or(f64::NAN, |s| 100.0 * (1.0 / s - 1.0));
        println!(
            "| {seq} | {status} | {}/{} | {:.3} | {:.3} | {kinematic:.3} | {scale_err:+.2} |",
            acc.registered, acc.frames, e.centre_rmse_mm, e.centre_max_mm
        );
    }
    Ok(())
}

/// The colmap stage's decision, from its registration.json.
fn registration_status(dir: &Path) -> String {
    let path = dir.join("colmap/registration.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return "no colmap".into();
    };
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
    match v["winner"].as_u64() {
        Some(w) => format!("published (attempt {w})"),
        None => "refused".into(),
    }
}

/// The kinematic frame_from_kf of every frame, from the frame_data files.
fn kinematic_poses(
    root: &Path,
    seq: scaredc::domain::core::types::SequenceId,
) -> anyhow::Result<std::collections::BTreeMap<scaredc::domain::core::types::FrameIndex, Rigid3>> {
    let files = SequenceFiles::locate(&root.join(seq.rel_dir()))?;
    let (w, h) = files.image_size()?;
    Ok(files
        .frame_data
        .context("no frame_data")?
        .read_all_frame_data(w, h)?
        .into_iter()
        .map(|(f, fd)| (f, fd.frame_from_kf))
        .collect())
}
