//! Pose and scale accuracy of a COLMAP model folder against a synthetic
//! sequence's truth, through the pipeline's own readers: the model is chosen
//! as the colmap stage chooses it (`domain::colmap::select_model`), scaled
//! as the scale stage scales it (`domain::scale::recover::recover_scale`, SCARED-C
//! eq. 1) and compared as the `full_sequence` bench compares it. For hand
//! runs of COLMAP (parameter studies) outside the pipeline.
//!
//! `cargo run --release --example model_accuracy -- SPARSE_DIR DATASET_ROOT dataset_1/keyframe_1`
//! (`SPARSE_DIR` holds `0/`, `1/`, ... as the mapper writes them).

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context;
use scaredc::domain::colmap::select_model;
use scaredc::domain::core::geometry::{Rigid3, camera_centre};
use scaredc::domain::core::types::SequenceId;
use scaredc::domain::dataset::scared::read_keyframe_depth;
use scaredc::domain::eval::poses::{evaluate_poses, similarity_scale};
use scaredc::domain::scale::recover::{MetricPoses, ScaleParams, recover_scale};
use scaredc::domain::synth::read_ground_truth_poses;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [sparse, root, seq] = args.as_slice() else {
        anyhow::bail!("usage: model_accuracy SPARSE_DIR DATASET_ROOT dataset_D/keyframe_K");
    };
    let seq = SequenceId::parse(seq).context("a sequence is dataset_D/keyframe_K")?;
    let root = PathBuf::from(root);
    let truth = read_ground_truth_poses(&root, seq)?;
    let frames: Vec<_> = truth.keys().copied().collect();
    let chosen = select_model(&PathBuf::from(sparse), &frames, &BTreeMap::new(), 1)?;
    let depth_path = root.join(seq.rel_dir()).join("left_depth_map.tiff");
    let depth = read_keyframe_depth(&depth_path)?;
    let recovery = recover_scale(
        &chosen.model,
        chosen.keyframe(),
        &depth,
        &ScaleParams::default(),
    )?;
    let est = MetricPoses::new(&chosen, &recovery);
    let acc = evaluate_poses(&est.frame_from_kf(), &truth, &Rigid3::identity())?;
    let mut from = vec![camera_centre(&Rigid3::identity())];
    let mut to = from.clone();
    for (frame, p) in &est.frames {
        from.push(camera_centre(&p.frame_from_kf));
        to.push(camera_centre(&truth[frame]));
    }
    let c = similarity_scale(&from, &to).context("too few frames for the scale error")?;
    let e = acc.errors.context("no frame registered")?;
    let worst = (acc.per_frame.iter())
        .max_by(|a, b| a.centre_error_mm.total_cmp(&b.centre_error_mm))
        .map_or(-1, |w| i64::from(w.frame.0));
    println!(
        "model_accuracy model={} registered={}/{} points={} centre_rmse_mm={:.4} \
         centre_max_mm={:.4} worst_frame={worst} rotation_rmse_deg={:.4} scale_error_pct={:+.4}",
        chosen.model_dir.display(),
        acc.registered,
        acc.frames,
        chosen.model.points3d.len(),
        e.centre_rmse_mm,
        e.centre_max_mm,
        e.rotation_rmse_deg,
        100.0 * (1.0 / c - 1.0)
    );
    Ok(())
}
