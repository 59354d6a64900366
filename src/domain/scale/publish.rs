//! A sequence's metric scale and poses, published from its registered
//! COLMAP model: the scale from the keyframe's structured-light depth
//! (SCARED-C §2.2, eq. 1, [`recover_scale`]), the metric poses relative to
//! the keyframe (eq. 2, [`MetricPoses`]), the model scaled to mm, and TUM
//! trajectories ([`crate::domain::formats::tum`]; camera-to-world, world = the
//! keyframe camera, mm) of the corrected poses and of SCARED's kinematic
//! ones, stamped with `frame_data`'s timestamps.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::domain::colmap::{ImageRole, Model, parse_image_name};
use crate::domain::core::geometry::Rigid3;
use crate::domain::core::types::FrameIndex;
use crate::domain::dataset::scared::{FrameDataSource, read_keyframe_depth};
use crate::domain::formats::tum::{TumPose, write_tum};
use crate::domain::scale::recover::{MetricPoses, ScaleParams, ScaleRecord, recover_scale};

/// What the scale is recovered from, and where its outputs go.
pub struct ScaleInput<'a> {
    /// The winning COLMAP model (`cameras.bin`, `images.bin`, `points3D.bin`).
    pub model_dir: &'a Path,
    /// The frames `registration.json` says the model holds.
    pub registered: &'a [FrameIndex],
    /// The keyframe's structured-light depth.
    pub depth: PathBuf,
    pub params: &'a ScaleParams,
    /// SCARED's per-frame kinematic poses and timestamps.
    pub frame_data: FrameDataSource,
    /// The sequence, for messages and the trajectories' headers.
    pub label: String,
    pub poses_json: PathBuf,
    /// The metric model's directory.
    pub metric_model: PathBuf,
    pub corrected_trajectory: PathBuf,
    pub kinematic_trajectory: PathBuf,
}

/// Recovers the scale and writes poses.json, the metric model and the two
/// trajectories; returns `scale.json`'s record. A refused recovery is an
/// error (a bad scale is never published), its diagnostics logged.
pub fn run(input: &ScaleInput) -> anyhow::Result<ScaleRecord> {
    let dir = input.model_dir;
    let model = Model::read_binary(dir)?;
    let depth = read_keyframe_depth(&input.depth)?;
    let mut keyframe = None;
    let mut frames: BTreeMap<FrameIndex, Rigid3> = BTreeMap::new();
    for image in model.images.values() {
        match parse_image_name(&image.name) {
            Some(ImageRole::Keyframe) => keyframe = Some(image),
            Some(ImageRole::Frame(f)) => {
                frames.insert(f, image.cam_from_world());
            }
            None => anyhow::bail!("{}: unexpected image {:?}", dir.display(), image.name),
        }
    }
    let keyframe =
        keyframe.with_context(|| format!("{}: the keyframe is not in the model", dir.display()))?;
    let registered: Vec<FrameIndex> = frames.keys().copied().collect();
    if registered != input.registered {
        anyhow::bail!(
            "{}: the model's frames disagree with registration.json",
            dir.display()
        );
    }
    let recovery = match recover_scale(&model, keyframe, &depth, input.params) {
        Ok(r) => r,
        Err(e) => {
            // Keep the evidence beside the error, but the task still fails:
            // a bad scale is never published.
            if let Some(d) = e.diagnostics() {
                tracing::warn!(
                    "{}: scale refused: {}",
                    input.label,
                    serde_json::to_string(d)?
                );
            }
            return Err(e).with_context(|| {
                format!(
                    "scale recovery for {} ({})",
                    input.label,
                    input.depth.display()
                )
            });
        }
    };
    let poses = MetricPoses::from_unscaled(
        &keyframe.cam_from_world(),
        &frames,
        recovery.scale,
        recovery.intrinsics,
    );
    std::fs::create_dir_all(input.poses_json.parent().context("poses dir")?)?;
    poses.write_json(&input.poses_json)?;
    model
        .scaled(recovery.scale)
        .write_binary(&input.metric_model)?;
    write_trajectories(input, &poses, &model)?;
    Ok(ScaleRecord {
        scale: recovery.scale,
        diagnostics: recovery.diagnostics,
    })
}

/// The corrected and the kinematic trajectory, TUM, stamped with
/// `frame_data`'s timestamps.
fn write_trajectories(
    input: &ScaleInput,
    poses: &MetricPoses,
    model: &Model,
) -> anyhow::Result<()> {
    let camera = model
        .cameras
        .values()
        .next()
        .context("the model has no camera")?;
    let kinematic = input
        .frame_data
        .read_all_frame_data(camera.width as u32, camera.height as u32)?;
    let stamps: BTreeMap<FrameIndex, i64> = kinematic
        .iter()
        .map(|(f, fd)| (*f, fd.timestamp_us))
        .collect();
    let corrected: Vec<TumPose> = poses
        .frames
        .iter()
        .map(|(f, p)| {
            Ok(TumPose {
                timestamp_us: *stamps
                    .get(f)
                    .with_context(|| format!("frame {f} has no frame_data"))?,
                world_from_cam: p.frame_from_kf.inverse(),
            })
        })
        .collect::<anyhow::Result<_>>()?;
    let kinematic: Vec<TumPose> = kinematic
        .iter()
        .map(|(_, fd)| TumPose {
            timestamp_us: fd.timestamp_us,
            world_from_cam: fd.frame_from_kf.inverse(),
        })
        .collect();
    let path = &input.corrected_trajectory;
    std::fs::create_dir_all(path.parent().context("dir")?)?;
    write_tum(
        path,
        &format!("{}: corrected poses (COLMAP, metric scale)", input.label),
        &corrected,
    )?;
    write_tum(
        &input.kinematic_trajectory,
        &format!(
            "{}: SCARED's kinematic poses (frame_data camera-pose)",
            input.label
        ),
        &kinematic,
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_model_is_an_error_naming_its_directory() {
        let dir = tempfile::tempdir().unwrap();
        let model_dir = dir.path().join("sparse/0");
        let out = |f: &str| dir.path().join(f);
        let err = run(&ScaleInput {
            model_dir: &model_dir,
            registered: &[],
            depth: out("left_depth_map.tiff"),
            params: &ScaleParams::default(),
            frame_data: FrameDataSource::Dir(out("frame_data")),
            label: "dataset_1/keyframe_1".into(),
            poses_json: out("poses.json"),
            metric_model: out("poses/colmap"),
            corrected_trajectory: out("corrected.txt"),
            kinematic_trajectory: out("kinematic.txt"),
        })
        .expect_err("no model, no scale");
        assert!(format!("{err:#}").contains("sparse/0"), "{err:#}");
        assert!(!out("poses.json").exists(), "nothing is written on failure");
    }
}
