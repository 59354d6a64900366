//! The `stereo` stage: the stereo release of one sequence
//! (`domain::stereo_release`). For every frame the release publishes
//! (`frame_log.json`'s registered frames), the video pair rectified with the
//! sequence's `endoscope_calibration.yaml` and the corrected labels
//! (`SEQ/scene_points/`, projected with `intrinsics.yaml`'s pinhole)
//! resampled onto the rectified left grid as float disparity and depth, with
//! a validity mask; per sequence `rectification.yaml` and `stereo.json`.
//!
//! Outputs below `SEQ/stereo/`: `left/frame%06d.png`, `right/frame%06d.png`,
//! `disparity/disparity%06d.tiff`, `depth/depth%06d.tiff` (float32, 0 =
//! invalid), `mask/mask%06d.png` (255 = valid), `rectification.yaml`,
//! `stereo.json`. A refused or failed `reproject` skips the sequence (the
//! engine does that).

use anyhow::Context;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::frames::{FrameList, frames_json, left_frame, right_frame};
use super::reproject::{frame_log_path, intrinsics_path, path_str, scene_points_path};
use super::sequence::{Located, action_for, params_json, read_json, rel};
use super::{PlanContext, StageKind, kinds};
use crate::domain::opencv_yaml::read_calibration;
use crate::domain::raster_io::{read_rgb_png, read_xyz_tiff, write_rgb_png};
use crate::domain::rectify::{RectifyOptions, StereoRectifier};
use crate::domain::release::{FrameLog, read_intrinsics_yaml};
use crate::domain::stereo_release::{
    FrameCoverage, StereoPaths, StereoSummary, labels_from_scene_points, write_float_tiff_deflate,
    write_mask_png, write_rectification_yaml,
};
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct StereoStage;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoParams {}

fn paths(seq: &SequenceId) -> StereoPaths {
    StereoPaths::new(std::path::Path::new(&seq.rel_dir()))
}

/// Out-tree paths of the stereo release, for downstream stages.
pub fn left_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).left(f))
}

pub fn right_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).right(f))
}

pub fn disparity_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).disparity(f))
}

pub fn depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).depth(f))
}

pub fn mask_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(paths(seq).mask(f))
}

pub fn rectification_path(seq: &SequenceId) -> String {
    path_str(paths(seq).rectification())
}

pub fn summary_path(seq: &SequenceId) -> String {
    path_str(paths(seq).summary())
}

impl StageKind for StereoStage {
    fn kind(&self) -> &'static str {
        kinds::STEREO
    }

    fn version(&self) -> u32 {
        1
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let frames_stage = ctx.after_of_kind(decl, kinds::FRAMES)?.name.clone();
        let reproject_stage = ctx.after_of_kind(decl, kinds::REPROJECT)?.name.clone();
        let root = ctx.dataset_root();
        let reproject_tasks = ctx.upstream_tasks(&reproject_stage)?;
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let reproject = TaskId::new(&reproject_stage, Some(&seq.rel_dir()));
            if !reproject_tasks.iter().any(|t| t.id == reproject) {
                continue; // keyframe-only sequence
            }
            let params: StereoParams = ctx.params(decl, Some(seq))?;
            let frames = ctx.upstream_task(&frames_stage, Some(seq))?;
            let located = Located::find(root, *seq);
            let (action, inputs) = action_for(&located, |l| {
                let calibration = rel(root, &l.files.calibration);
                let action = StereoAction {
                    seq: *seq,
                    frames: frames.clone(),
                    reproject: reproject.clone(),
                    calibration: calibration.clone(),
                };
                Ok((action, vec![calibration]))
            });
            let mut t = ctx.task(
                decl,
                self.version(),
                Some(seq),
                params_json(&params)?,
                action,
            );
            t.inputs = inputs;
            t.deps = vec![frames, reproject];
            tasks.push(t);
        }
        Ok(tasks)
    }
}

struct StereoAction {
    seq: SequenceId,
    frames: TaskId,
    reproject: TaskId,
    calibration: String,
}

/// One frame's files: what it reads, where it writes.
struct FrameFiles {
    frame: FrameIndex,
    left: std::path::PathBuf,
    right: std::path::PathBuf,
    scene_points: std::path::PathBuf,
}

impl Action for StereoAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let seq = &self.seq;
        let list: FrameList = read_json(&ctx.upstream_file(&self.frames, &frames_json(seq))?)?;
        let log = FrameLog::read(&ctx.upstream_file(&self.reproject, &frame_log_path(seq))?)?;
        let (pinhole, _) =
            read_intrinsics_yaml(&ctx.upstream_file(&self.reproject, &intrinsics_path(seq))?)?;
        let calib_path = ctx.input_path(&self.calibration)?;
        let calib = read_calibration(&calib_path, list.width, list.height)?;
        let rectifier = StereoRectifier::new(&calib, &RectifyOptions::default())
            .with_context(|| format!("cannot rectify with {}", calib_path.display()))?;
        let rect = &rectifier.rect;
        let files: Vec<FrameFiles> = log
            .registered()
            .into_iter()
            .map(|f| {
                Ok(FrameFiles {
                    frame: f,
                    left: ctx.upstream_file(&self.frames, &left_frame(seq, f))?,
                    right: ctx.upstream_file(&self.frames, &right_frame(seq, f))?,
                    scene_points: ctx.upstream_file(&self.reproject, &scene_points_path(seq, f))?,
                })
            })
            .collect::<anyhow::Result<_>>()?;

        let out = StereoPaths::new(&ctx.out_dir().join(seq.rel_dir()));
        out.create_dirs()?;
        write_rectification_yaml(&out.rectification(), rect)?;
        let mut frames: Vec<FrameCoverage> = files
            .par_iter()
            .map(|ff| -> anyhow::Result<FrameCoverage> {
                let f = ff.frame;
                let (left, right) =
                    rectifier.rectify_pair(&read_rgb_png(&ff.left)?, &read_rgb_png(&ff.right)?);
                write_rgb_png(&out.left(f), &left)?;
                write_rgb_png(&out.right(f), &right)?;
                let xyz = read_xyz_tiff(&ff.scene_points)?;
                let labels = labels_from_scene_points(&xyz, &pinhole, rect)
                    .with_context(|| format!("{}", ff.scene_points.display()))?;
                write_float_tiff_deflate(&out.disparity(f), &labels.disparity)?;
                write_float_tiff_deflate(&out.depth(f), &labels.depth)?;
                write_mask_png(&out.mask(f), &labels.mask)?;
                Ok(FrameCoverage {
                    frame: f,
                    coverage: (labels.coverage() * 1e6).round() / 1e6,
                })
            })
            .collect::<anyhow::Result<_>>()?;
        frames.sort_by_key(|c| c.frame);
        let summary = StereoSummary {
            width: rect.size.0,
            height: rect.size.1,
            focal_px: rect.focal_px(),
            baseline_mm: rect.baseline_mm(),
            frames,
        };
        super::sequence::write_json(ctx, &summary_path(seq), &summary)?;
        self.note_provenance(ctx, &log.registered());
        Ok(())
    }
}

impl StereoAction {
    /// Each output names what it was made from: an image its video frame
    /// and the rig; a label the frame's scene points, their pinhole and the
    /// rig; the frame size comes from `frames.json`.
    fn note_provenance(&self, ctx: &mut TaskContext, frames: &[FrameIndex]) {
        let seq = &self.seq;
        let rig = vec![
            UsedRef::Input(self.calibration.clone()),
            UsedRef::Upstream(self.frames.clone(), frames_json(seq)),
        ];
        let with = |mut v: Vec<UsedRef>| {
            v.extend(rig.iter().cloned());
            v
        };
        let mut notes = vec![(rectification_path(seq), rig.clone())];
        let mut summary = with(vec![
            UsedRef::Upstream(self.reproject.clone(), frame_log_path(seq)),
            UsedRef::Upstream(self.reproject.clone(), intrinsics_path(seq)),
        ]);
        for &f in frames {
            let up = |t: &TaskId, p: String| UsedRef::Upstream(t.clone(), p);
            notes.push((
                left_path(seq, f),
                with(vec![up(&self.frames, left_frame(seq, f))]),
            ));
            notes.push((
                right_path(seq, f),
                with(vec![up(&self.frames, right_frame(seq, f))]),
            ));
            let labels = with(vec![
                up(&self.reproject, scene_points_path(seq, f)),
                up(&self.reproject, intrinsics_path(seq)),
            ]);
            for p in [
                disparity_path(seq, f),
                depth_path(seq, f),
                mask_path(seq, f),
            ] {
                notes.push((p, labels.clone()));
            }
            summary.push(up(&self.reproject, scene_points_path(seq, f)));
        }
        notes.push((summary_path(seq), summary));
        for (out, used) in notes {
            ctx.note_uses(&out, used);
        }
    }
}
