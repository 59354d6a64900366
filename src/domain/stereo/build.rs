//! Writing one sequence's stereo release (`domain::stereo::release`): for
//! every frame the release publishes (`frame_log.json`'s registered frames),
//! the video pair rectified with the sequence's `endoscope_calibration.yaml`
//! (Bouguet's rectification, `domain::stereo::rectify`) and the corrected labels
//! (`SEQ/scene_points/`, projected with `intrinsics.yaml`'s pinhole)
//! resampled onto the rectified left grid as float disparity and depth, with
//! a validity mask; per sequence `rectification.yaml` and `stereo.json` (the
//! rectified geometry and each frame's label coverage; SCARED-C §3.1).
//!
//! [`run`] returns, with the summary, what each output was
//! made from ([`StereoInput`]), so the caller can record exact provenance.

use crate::domain::reproject::release::ReleaseProfile;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rayon::prelude::*;

use crate::domain::core::types::FrameIndex;
use crate::domain::formats::opencv_yaml::read_calibration;
use crate::domain::formats::rasters::{read_rgb_png, read_xyz_tiff, write_rgb_png};
use crate::domain::reproject::release::{FrameLog, read_intrinsics_yaml};
use crate::domain::stereo::rectify::{RectifyOptions, StereoRectifier};
use crate::domain::stereo::release::{
    FrameCoverage, StereoPaths, StereoSummary, labels_from_scene_points, write_float_tiff_deflate,
    write_mask_png, write_rectification_yaml,
};

/// What the stereo release is made from, resolved to files.
pub struct StereoSources {
    /// The frame size (`frames.json`) the calibration is scaled to.
    pub size: (u32, u32),
    pub calibration: PathBuf,
    /// The release's `frame_log.json` (which frames are published).
    pub frame_log: PathBuf,
    /// The release's `intrinsics.yaml` (the labels' pinhole).
    pub intrinsics: PathBuf,
}

/// One frame's files: the extracted video pair and its corrected labels.
pub struct StereoFrameFiles {
    pub left: PathBuf,
    pub right: PathBuf,
    pub scene_points: PathBuf,
}

/// One thing a stereo output was made from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StereoInput {
    Calibration,
    /// `frames.json` (the frame size).
    FrameList,
    FrameLog,
    Intrinsics,
    LeftFrame(FrameIndex),
    RightFrame(FrameIndex),
    ScenePoints(FrameIndex),
}

/// What was written: the summary, and each output (path relative to the
/// out tree) with what it was made from.
#[derive(Debug)]
pub struct StereoRelease {
    pub summary: StereoSummary,
    pub uses: Vec<(PathBuf, Vec<StereoInput>)>,
}

/// Writes the stereo release of the sequence `sequence_dir` (relative) into
/// `out_dir`; `frame_files` is where frame `f`'s inputs are.
pub fn run(
    out_dir: &Path,
    sequence_dir: &Path,
    src: &StereoSources,
    profile: ReleaseProfile,
    frame_files: impl Fn(FrameIndex) -> anyhow::Result<StereoFrameFiles>,
) -> anyhow::Result<StereoRelease> {
    let full = profile == ReleaseProfile::Full;
    let log = FrameLog::read(&src.frame_log)?;
    let (pinhole, _) = read_intrinsics_yaml(&src.intrinsics)?;
    let calib = read_calibration(&src.calibration, src.size.0, src.size.1)?;
    let rectifier = StereoRectifier::new(&calib, &RectifyOptions::default())
        .with_context(|| format!("cannot rectify with {}", src.calibration.display()))?;
    let rect = &rectifier.rect;
    let registered = log.registered();
    let files: Vec<(FrameIndex, StereoFrameFiles)> = registered
        .iter()
        .map(|&f| Ok((f, frame_files(f)?)))
        .collect::<anyhow::Result<_>>()?;

    let out = StereoPaths::new(&out_dir.join(sequence_dir));
    out.create_dirs(profile)?;
    write_rectification_yaml(&out.rectification(), rect, &calib)?;
    let mut frames: Vec<FrameCoverage> = files
        .par_iter()
        .map(|(f, ff)| -> anyhow::Result<FrameCoverage> {
            let f = *f;
            if full {
                let (left, right) =
                    rectifier.rectify_pair(&read_rgb_png(&ff.left)?, &read_rgb_png(&ff.right)?);
                write_rgb_png(&out.left(f), &left)?;
                write_rgb_png(&out.right(f), &right)?;
            }
            let xyz = read_xyz_tiff(&ff.scene_points)?;
            let labels = labels_from_scene_points(&xyz, &pinhole, rect)
                .with_context(|| format!("{}", ff.scene_points.display()))?;
            write_float_tiff_deflate(&out.disparity(f), &labels.disparity)?;
            if full {
                write_float_tiff_deflate(&out.depth(f), &labels.depth)?;
            }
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
    write_summary(&out.summary(), &summary)?;
    let uses = stereo_uses(sequence_dir, &registered, profile);
    Ok(StereoRelease { summary, uses })
}

/// `stereo.json`: sorted keys (through `serde_json::Value`, whose map is
/// sorted), pretty, with a trailing newline.
fn write_summary(path: &Path, summary: &StereoSummary) -> anyhow::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    let mut text = serde_json::to_string_pretty(&serde_json::to_value(summary)?)?;
    text.push('\n');
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// What each output was made from: an image its video frame and the rig; a
/// label the frame's scene points, their pinhole and the rig; the frame
/// size comes from `frames.json`.
pub(super) fn stereo_uses(
    sequence_dir: &Path,
    frames: &[FrameIndex],
    profile: ReleaseProfile,
) -> Vec<(PathBuf, Vec<StereoInput>)> {
    let full = profile == ReleaseProfile::Full;
    use StereoInput::*;
    let paths = StereoPaths::new(sequence_dir);
    let with = |mut v: Vec<StereoInput>| {
        v.extend([Calibration, FrameList]);
        v
    };
    let mut notes = vec![(paths.rectification(), with(vec![]))];
    let mut summary = with(vec![FrameLog, Intrinsics]);
    for &f in frames {
        if full {
            notes.push((paths.left(f), with(vec![LeftFrame(f)])));
            notes.push((paths.right(f), with(vec![RightFrame(f)])));
        }
        let labels = with(vec![ScenePoints(f), Intrinsics]);
        let depth = full.then(|| paths.depth(f));
        for p in [Some(paths.disparity(f)), depth, Some(paths.mask(f))]
            .into_iter()
            .flatten()
        {
            notes.push((p, labels.clone()));
        }
        summary.push(ScenePoints(f));
    }
    notes.push((paths.summary(), summary));
    notes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_stereo_output_names_the_rig_and_its_own_frame() {
        let seq = Path::new("dataset_1/keyframe_2");
        let frames = [FrameIndex(0), FrameIndex(3)];
        let compact = stereo_uses(seq, &frames, ReleaseProfile::Compact);
        // Rectification, disparity and mask per frame, the summary.
        assert_eq!(compact.len(), 1 + 2 * 2 + 1);
        let uses = stereo_uses(seq, &frames, ReleaseProfile::Full);
        // Rectification, five files per frame, the summary.
        assert_eq!(uses.len(), 1 + 2 * 5 + 1);
        let of = |p: PathBuf| &uses.iter().find(|(q, _)| *q == p).expect("noted").1;
        let paths = StereoPaths::new(seq);
        use StereoInput::*;
        assert_eq!(of(paths.rectification()), &vec![Calibration, FrameList]);
        assert_eq!(
            of(paths.right(FrameIndex(3))),
            &vec![RightFrame(FrameIndex(3)), Calibration, FrameList]
        );
        assert_eq!(
            of(paths.mask(FrameIndex(0))),
            &vec![
                ScenePoints(FrameIndex(0)),
                Intrinsics,
                Calibration,
                FrameList
            ]
        );
        let summary = of(paths.summary());
        assert!(summary.contains(&FrameLog) && summary.contains(&ScenePoints(FrameIndex(3))));
        assert!(!summary.contains(&LeftFrame(FrameIndex(0))));
    }
}
