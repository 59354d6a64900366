//! Writing one sequence's SCARED-C release: the keyframe's structured-light
//! depth pushed into every registered frame (SCARED-C §2.2, last
//! paragraph), in two variants produced side by side so they can be
//! compared:
//! - **corrected**: through the recovered metric poses (`domain::scale`),
//!   in the release layout directly under `SEQ/` (`rgb_frames/`,
//!   `scene_points/`, `depth/`, `frame_data/` with the corrected
//!   `camera-pose`, `intrinsics.yaml`, `frame_log.json`);
//! - **original**: through SCARED's kinematic `camera-pose`, which is how
//!   SCARED made its non-keyframe depth, under `SEQ/original/` (every frame
//!   that has a kinematic pose).
//!
//! Plus `SEQ/overlays/overlay%06d.png` for a few frames: the image with the
//! kinematic (left) and corrected (right) depth blended on top.
//!
//! Every label is scored first (`domain::label_quality`): the scores go into
//! the frame log, may exclude frames, and when the corrected labels score
//! worse than the kinematic ones the sequence is refused before anything
//! that looks like a release is written; only `SEQ/label_quality.json` (the
//! evidence) is. [`build_release`] returns, with what it published, what
//! each output was made from ([`ReleaseInput`]), so the caller can record
//! exact provenance without knowing the layout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::colmap::FrameExclusion;
use super::geometry::{PinholeIntrinsics, Rigid3};
use super::label_quality::{KinematicComparison, LabelScorer, ScoreParams};
use super::opencv_yaml::read_calibration;
use super::overlay::{OverlayParams, kinematic_vs_corrected};
use super::raster_io::{read_depth_exr, read_rgb_png, read_xyz_tiff, write_rgb_png};
use super::release::{
    FrameLog, LabelQuality, ReleasePaths, write_intrinsics_yaml, write_release_depth,
    write_release_scene_points,
};
use super::reproject::{EdgeThreshold, FrameJob, ReprojectParams, Reprojection, Reprojector};
use super::scale::MetricPoses;
use super::scared::{FrameData, FrameDataSource, read_keyframe_depth, write_frame_data};
use super::types::{DepthMap, FrameIndex, XyzImage};

/// Which pinhole the depth is projected with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IntrinsicsSource {
    /// The dataset's own calibration (M1): the camera the images were taken with.
    #[default]
    Calibration,
    /// COLMAP's bundle-adjusted camera (what the poses were estimated with).
    Colmap,
}

/// A sequence's release below its directory `SEQ/` (relative to the out
/// tree, or absolute).
pub struct SequenceLayout {
    root: PathBuf,
}

impl SequenceLayout {
    pub fn new(sequence_dir: &Path) -> Self {
        SequenceLayout {
            root: sequence_dir.to_path_buf(),
        }
    }

    /// The corrected labels: the release proper.
    pub fn corrected(&self) -> ReleasePaths {
        ReleasePaths::new(&self.root)
    }

    /// The kinematic labels, `SEQ/original/`.
    pub fn original(&self) -> ReleasePaths {
        ReleasePaths::new(&self.root.join("original"))
    }

    pub fn overlay(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("overlays")
            .join(format!("overlay{}.png", f.padded()))
    }

    /// Where a refused sequence's label scores are published (the evidence).
    pub fn label_quality(&self) -> PathBuf {
        self.root.join("label_quality.json")
    }
}

/// How the release is made: the `reproject` stage's `[params]` (its fields
/// are the keys, serialised as they are here).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReleaseOptions {
    /// Close holes of up to this many pixels inside a surface (0: holes stay invalid).
    pub fill: u32,
    /// A hole next to a depth jump above this stays a hole.
    pub edge: EdgeThreshold,
    pub min_depth_mm: f32,
    pub max_depth_mm: f32,
    pub intrinsics: IntrinsicsSource,
    /// Overlay PNGs for this many frames (first, evenly spaced, last).
    pub overlays: u32,
    /// The per-frame photometric label score (`domain::label_quality`).
    pub score: ScoreParams,
    /// Frames whose corrected label scores below this are excluded (reason
    /// `label_quality`); `None` keeps every registered frame. The score
    /// falls with the distance from the keyframe even for true poses, so a
    /// fixed threshold is a blunt tool: off by default.
    pub min_label_score: Option<f64>,
    /// Refuse the sequence when its corrected labels score worse than its
    /// kinematic ones (median over the registered frames): the correction
    /// would make the labels worse, and the tool never publishes that.
    pub refuse_worse_than_kinematic: bool,
    /// Write `original/depth/`. Off leaves it out of the release: it is
    /// exactly the Z channel of `original/scene_points/` (which the eval
    /// reads), about a quarter of a 1280x1024 frame's bytes
    /// (docs/GUIDE.md, "Full scale"). On by default: the published layout.
    pub original_depth: bool,
}

impl Default for ReleaseOptions {
    fn default() -> Self {
        let r = ReprojectParams::default();
        ReleaseOptions {
            fill: r.fill,
            edge: r.edge,
            min_depth_mm: r.min_depth_mm,
            max_depth_mm: r.max_depth_mm,
            intrinsics: IntrinsicsSource::default(),
            overlays: 3,
            score: ScoreParams::default(),
            min_label_score: None,
            refuse_worse_than_kinematic: true,
            original_depth: true,
        }
    }
}

impl ReleaseOptions {
    /// The [`Reprojector`]'s share of the options.
    pub fn reproject(&self) -> ReprojectParams {
        ReprojectParams {
            fill: self.fill,
            edge: self.edge,
            min_depth_mm: self.min_depth_mm,
            max_depth_mm: self.max_depth_mm,
        }
    }
}

/// What the release is made from, resolved to files.
pub struct ReleaseSources<'a> {
    /// `frames.json`: the frame size and every extracted frame.
    pub size: (u32, u32),
    pub frames: &'a [FrameIndex],
    /// The frames the registration excluded, with why.
    pub excluded: &'a [FrameExclusion],
    /// `poses.json` of the scale stage.
    pub poses: PathBuf,
    pub calibration: PathBuf,
    /// The sequence's kinematic `frame_data`.
    pub frame_data: FrameDataSource,
    pub keyframe_depth: PathBuf,
    /// The keyframe image, warped through the labels for their score.
    pub keyframe_image: PathBuf,
}

/// One thing an output was made from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReleaseInput {
    /// `frames.json` (the frame size the calibration is scaled to).
    FrameList,
    /// The registration record (the frames it excluded).
    Registration,
    /// The metric poses (and COLMAP's camera) of the scale stage.
    Poses,
    KeyframeDepth,
    KeyframeImage,
    Calibration,
    /// The extracted left frame image.
    FrameImage(FrameIndex),
    /// The frame's kinematic `frame_data`.
    KinematicPose(FrameIndex),
}

/// Each output (path relative to the out tree) with what it was made from.
pub type ReleaseUses = Vec<(PathBuf, Vec<ReleaseInput>)>;

#[derive(Debug)]
pub enum ReleaseOutcome {
    Published {
        /// The frames with corrected labels.
        frames: Vec<FrameIndex>,
        overlays: Vec<FrameIndex>,
        uses: ReleaseUses,
    },
    Refused {
        reason: String,
    },
}

/// Writes the release of the sequence `sequence_dir` (relative) into
/// `out_dir`; `frame_image` is where frame `f`'s extracted left image is.
pub fn build_release(
    out_dir: &Path,
    sequence_dir: &Path,
    src: &ReleaseSources,
    opts: &ReleaseOptions,
    frame_image: impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
) -> anyhow::Result<ReleaseOutcome> {
    let (w, h) = src.size;
    let poses = MetricPoses::read_json(&src.poses)?;
    let calib = read_calibration(&src.calibration, w, h)?;
    let kinematic: BTreeMap<FrameIndex, FrameData> = src
        .frame_data
        .read_all_frame_data(w, h)?
        .into_iter()
        .collect();
    let kf_xyz = read_keyframe_depth(&src.keyframe_depth)?;
    let reprojector = Reprojector::new(&kf_xyz, opts.reproject())
        .with_context(|| format!("reprojecting {}", src.keyframe_depth.display()))?;
    let intrinsics: PinholeIntrinsics = match opts.intrinsics {
        IntrinsicsSource::Calibration => calib.left,
        IntrinsicsSource::Colmap => poses.intrinsics,
    };

    // Label quality first: it may exclude frames, or refuse the sequence
    // before anything that looks like a release is written.
    let kf_image = read_rgb_png(&src.keyframe_image)?;
    let labels = Labels {
        frames: src.frames,
        kf_xyz: &kf_xyz,
        poses: &poses,
        kinematic: &kinematic,
        k: &intrinsics,
    };
    let quality = score_labels(&labels, &kf_image, &opts.score, &frame_image)?;
    let out = SequenceLayout::new(&out_dir.join(sequence_dir));
    let evidence = SequenceLayout::new(sequence_dir).label_quality();
    let refusal = opts
        .refuse_worse_than_kinematic
        .then(|| worse_than_kinematic(&quality, &evidence))
        .flatten();
    if let Some(reason) = refusal {
        let mut log = FrameLog::new();
        for (f, q) in &quality {
            log.set_quality(*f, *q);
        }
        let path = out.label_quality();
        std::fs::create_dir_all(path.parent().context("dir")?)?;
        log.write(&path)?;
        return Ok(ReleaseOutcome::Refused { reason });
    }
    let mut poses = poses;
    let mut low_score = Vec::new();
    if let Some(min) = opts.min_label_score {
        for (f, q) in &quality {
            if q.corrected.is_none_or(|s| s < min) {
                poses.frames.remove(f);
                low_score.push(*f);
            }
        }
    }

    write_labels(&out, &reprojector, &poses, &kinematic, &intrinsics, opts)?;
    // Release frame images, corrected frame_data, intrinsics, frame log.
    let log = frame_log(src.frames, &poses, &low_score, &quality, src.excluded)?;
    write_frames(&out.corrected(), &poses, &kinematic, &frame_image)?;
    let corrected = out.corrected();
    write_intrinsics_yaml(&corrected.intrinsics(), &intrinsics, &calib.left_distortion)?;
    log.write(&corrected.frame_log())?;
    let overlays = write_overlays(&out, &poses, opts, &frame_image)?;
    let frames: Vec<FrameIndex> = poses.frames.keys().copied().collect();
    let kinematic: Vec<FrameIndex> = kinematic.keys().copied().collect();
    let uses = release_uses(sequence_dir, &frames, &kinematic, &overlays, opts);
    Ok(ReleaseOutcome::Published {
        frames,
        overlays,
        uses,
    })
}

/// Both label variants of every frame: the corrected ones of the frames
/// with a metric pose, the original ones of the frames with a kinematic one.
fn write_labels(
    out: &SequenceLayout,
    reprojector: &Reprojector,
    poses: &MetricPoses,
    kinematic: &BTreeMap<FrameIndex, FrameData>,
    intrinsics: &PinholeIntrinsics,
    opts: &ReleaseOptions,
) -> anyhow::Result<()> {
    let corrected = out.corrected();
    corrected.create_dirs()?;
    let orig = out.original();
    if opts.original_depth {
        std::fs::create_dir_all(orig.depth(FrameIndex(0)).parent().context("dir")?)?;
    }
    std::fs::create_dir_all(orig.scene_points(FrameIndex(0)).parent().context("dir")?)?;
    let job = |(f, frame_from_kf): (&FrameIndex, Rigid3)| FrameJob {
        frame: *f,
        frame_from_kf,
        intrinsics: *intrinsics,
    };
    let corrected_jobs: Vec<FrameJob> = poses
        .frames
        .iter()
        .map(|(f, p)| job((f, p.frame_from_kf)))
        .collect();
    let original_jobs: Vec<FrameJob> = kinematic
        .iter()
        .map(|(f, fd)| job((f, fd.frame_from_kf)))
        .collect();
    reprojector.reproject_each(&corrected_jobs, |f, r| write_frame(&corrected, f, r, true))?;
    let with_depth = opts.original_depth;
    reprojector.reproject_each(&original_jobs, |f, r| write_frame(&orig, f, r, with_depth))?;
    Ok(())
}

fn write_frame(
    paths: &ReleasePaths,
    f: FrameIndex,
    r: &Reprojection,
    with_depth: bool,
) -> anyhow::Result<()> {
    if with_depth {
        write_release_depth(&paths.depth(f), &r.depth)?;
    }
    write_release_scene_points(&paths.scene_points(f), &r.xyz)?;
    Ok(())
}

/// Every published frame's image (a hard link where the file system allows)
/// and its `frame_data` with the corrected pose.
fn write_frames(
    corrected: &ReleasePaths,
    poses: &MetricPoses,
    kinematic: &BTreeMap<FrameIndex, FrameData>,
    frame_image: &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
) -> anyhow::Result<()> {
    for (f, pose) in &poses.frames {
        let src = frame_image(*f)?;
        let dst = corrected.rgb_frame(*f);
        if std::fs::hard_link(&src, &dst).is_err() {
            std::fs::copy(&src, &dst).with_context(|| format!("copying {}", src.display()))?;
        }
        let k = kinematic
            .get(f)
            .with_context(|| format!("frame {f} has no frame_data"))?;
        let fd = FrameData {
            calibration: k.calibration,
            frame_from_kf: pose.frame_from_kf,
            timestamp_us: k.timestamp_us,
        };
        write_frame_data(&corrected.frame_data(*f), &fd)?;
    }
    Ok(())
}

/// The release's frame log: every frame with a corrected pose registered,
/// the low-scoring ones and those the registration excluded (by its reason's
/// kind) excluded, every scored frame with its label quality.
pub fn frame_log(
    frames: &[FrameIndex],
    poses: &MetricPoses,
    low_score: &[FrameIndex],
    quality: &BTreeMap<FrameIndex, LabelQuality>,
    excluded: &[FrameExclusion],
) -> anyhow::Result<FrameLog> {
    let mut log = FrameLog::new();
    for f in frames {
        if poses.frames.contains_key(f) {
            log.register(*f)
                .map_err(|c| anyhow::anyhow!("frame {} logged twice", c.0))?;
        }
    }
    for f in low_score {
        log.exclude(*f, "label_quality")
            .map_err(|c| anyhow::anyhow!("frame {} logged twice", c.0))?;
    }
    for (f, q) in quality {
        log.set_quality(*f, *q);
    }
    for ex in excluded {
        let reason = serde_json::to_value(&ex.reason)?;
        let reason = reason
            .get("kind")
            .and_then(|k| k.as_str())
            .unwrap_or("excluded")
            .to_string();
        log.exclude(ex.frame, &reason)
            .map_err(|c| anyhow::anyhow!("frame {} logged twice", c.0))?;
    }
    Ok(log)
}

/// What the labels of a sequence are made of.
pub struct Labels<'a> {
    /// The extracted frames (only these are scored).
    pub frames: &'a [FrameIndex],
    pub kf_xyz: &'a XyzImage,
    pub poses: &'a MetricPoses,
    pub kinematic: &'a BTreeMap<FrameIndex, FrameData>,
    pub k: &'a PinholeIntrinsics,
}

/// The photometric score of every registered frame's corrected and
/// original label (the keyframe image warped through the label's depth
/// and pose into the frame, compared by local ZNCC), to 4 decimals.
pub fn score_labels(
    labels: &Labels,
    kf_image: &super::types::RgbImage,
    params: &ScoreParams,
    frame_image: &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
) -> anyhow::Result<BTreeMap<FrameIndex, LabelQuality>> {
    let Some(scorer) = LabelScorer::new(kf_image, labels.kf_xyz, params) else {
        return Ok(BTreeMap::new());
    };
    let frames: Vec<(FrameIndex, PathBuf)> = labels
        .poses
        .frames
        .keys()
        .filter(|f| labels.frames.contains(f))
        .map(|f| Ok((*f, frame_image(*f)?)))
        .collect::<anyhow::Result<_>>()?;
    use rayon::prelude::*;
    let scored: Vec<(FrameIndex, LabelQuality)> = frames
        .par_iter()
        .map(|(f, path)| {
            let img = read_rgb_png(path)?;
            let score = |pose: Option<&Rigid3>| {
                pose.and_then(|p| scorer.score(&img, p, labels.k))
                    .map(|s| (s.zncc * 1e4).round() / 1e4)
            };
            let q = LabelQuality {
                corrected: score(labels.poses.frames.get(f).map(|p| &p.frame_from_kf)),
                original: score(labels.kinematic.get(f).map(|d| &d.frame_from_kf)),
            };
            Ok((*f, q))
        })
        .collect::<anyhow::Result<_>>()?;
    Ok(scored.into_iter().collect())
}

/// The refusal when the corrected labels score worse than the kinematic
/// ones (median over the frames scored both ways), with the figures;
/// `evidence` is where the scores are published.
pub fn worse_than_kinematic(
    q: &BTreeMap<FrameIndex, LabelQuality>,
    evidence: &Path,
) -> Option<String> {
    let pairs: Vec<(f64, f64)> = q
        .values()
        .filter_map(|q| Some((q.corrected?, q.original?)))
        .collect();
    let cmp = KinematicComparison::of(&pairs)?;
    cmp.corrected_is_worse().then(|| {
        format!(
            "corrected labels are photometrically worse than the kinematic ones: median label score {:.4} vs {:.4} (local ZNCC, 1 = perfect), worse on {} of {} frames; see {}",
            cmp.corrected_median,
            cmp.original_median,
            cmp.worse_frames,
            cmp.frames,
            evidence.display()
        )
    })
}

/// The overlays of the first, evenly spaced and last published frames
/// (those whose two depth maps both read back); the frames written.
fn write_overlays(
    out: &SequenceLayout,
    poses: &MetricPoses,
    opts: &ReleaseOptions,
    frame_image: &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
) -> anyhow::Result<Vec<FrameIndex>> {
    let frames: Vec<FrameIndex> = poses.frames.keys().copied().collect();
    let n = (opts.overlays as usize).min(frames.len());
    let mut written = Vec::new();
    if n == 0 {
        return Ok(written);
    }
    let picks: Vec<FrameIndex> = (0..n)
        .map(|i| {
            frames[if n == 1 {
                0
            } else {
                i * (frames.len() - 1) / (n - 1)
            }]
        })
        .collect();
    let (corrected, orig) = (out.corrected(), out.original());
    for f in picks {
        let rgb = read_rgb_png(&frame_image(f)?)?;
        let read = |p: PathBuf| -> anyhow::Result<DepthMap> { Ok(read_depth_exr(&p)?) };
        // Without `original/depth/`, its Z channel is the same map.
        let kin = if opts.original_depth {
            read(orig.depth(f))
        } else {
            read_xyz_tiff(&orig.scene_points(f))
                .map(|xyz| {
                    DepthMap::from_vec(
                        xyz.width,
                        xyz.height,
                        xyz.data.iter().map(|p| p[2]).collect(),
                    )
                })
                .map_err(anyhow::Error::from)
        };
        let (Ok(kin), Ok(cor)) = (kin, read(corrected.depth(f))) else {
            continue;
        };
        if let Some(img) = kinematic_vs_corrected(&rgb, &kin, &cor, &OverlayParams::default())? {
            let p = out.overlay(f);
            std::fs::create_dir_all(p.parent().context("dir")?)?;
            write_rgb_png(&p, &img)?;
            written.push(f);
        }
    }
    Ok(written)
}

/// What every output of a published release was made from, exactly: a
/// depth map (or scene-point file) the keyframe depth, its pose (the metric
/// poses, or that frame's kinematic `frame_data`) and the pinhole (M1 of the
/// calibration at the frames' size, or COLMAP's camera in the poses).
pub fn release_uses(
    sequence_dir: &Path,
    frames: &[FrameIndex],
    kinematic: &[FrameIndex],
    overlays: &[FrameIndex],
    opts: &ReleaseOptions,
) -> ReleaseUses {
    use ReleaseInput::*;
    let layout = SequenceLayout::new(sequence_dir);
    let (release, orig) = (layout.corrected(), layout.original());
    let pinhole = match opts.intrinsics {
        IntrinsicsSource::Calibration => vec![Calibration, FrameList],
        IntrinsicsSource::Colmap => vec![Poses],
    };
    let with = |mut used: Vec<ReleaseInput>, more: &[ReleaseInput]| {
        used.extend_from_slice(more);
        used
    };
    let corrected = with(vec![KeyframeDepth, Poses], &pinhole);
    let original = |f: FrameIndex| with(vec![KeyframeDepth, KinematicPose(f)], &pinhole);
    let mut notes: ReleaseUses = Vec::new();
    for &f in frames {
        notes.push((release.depth(f), corrected.clone()));
        notes.push((release.scene_points(f), corrected.clone()));
        notes.push((release.rgb_frame(f), vec![FrameImage(f)]));
        notes.push((release.frame_data(f), vec![Poses, KinematicPose(f)]));
    }
    for &f in kinematic {
        if opts.original_depth {
            notes.push((orig.depth(f), original(f)));
        }
        notes.push((orig.scene_points(f), original(f)));
    }
    for &f in overlays {
        let used = with(with(vec![FrameImage(f)], &corrected), &original(f));
        notes.push((layout.overlay(f), used));
    }
    notes.push((release.intrinsics(), with(pinhole.clone(), &[Calibration]))); // D1
    // The frame log also holds the label scores: the keyframe image
    // warped through both labels into every registered frame.
    let mut log_uses = with(
        vec![FrameList, Registration, Poses, KeyframeDepth, KeyframeImage],
        &pinhole,
    );
    for &f in frames {
        log_uses.extend([FrameImage(f), KinematicPose(f)]);
    }
    notes.push((release.frame_log(), log_uses));
    notes
}

#[cfg(test)]
mod label_gate_tests {
    use super::*;

    fn q(pairs: &[(f64, f64)]) -> BTreeMap<FrameIndex, LabelQuality> {
        pairs
            .iter()
            .enumerate()
            .map(|(i, &(c, o))| {
                let q = LabelQuality {
                    corrected: Some(c),
                    original: Some(o),
                };
                (FrameIndex(i as u32), q)
            })
            .collect()
    }

    #[test]
    fn corrected_labels_worse_than_kinematic_are_refused_with_the_medians() {
        let evidence = SequenceLayout::new(Path::new("dataset_2/keyframe_1")).label_quality();
        let worse = |pairs: &[(f64, f64)]| worse_than_kinematic(&q(pairs), &evidence);
        let r = worse(&[(0.5, 0.9), (0.6, 0.8), (0.95, 0.7)]).expect("refused");
        assert!(r.contains("median label score 0.6000 vs 0.8000"), "{r}");
        assert!(r.contains("worse on 2 of 3 frames"), "{r}");
        assert!(r.contains("dataset_2/keyframe_1/label_quality.json"), "{r}");
        // Better, or equal: published.
        assert!(worse(&[(0.97, 0.3), (0.96, 0.2)]).is_none());
        assert!(worse(&[(0.8, 0.8)]).is_none());
        // Nothing scored both ways: no evidence either way.
        let none = BTreeMap::from([(
            FrameIndex(0),
            LabelQuality {
                corrected: Some(0.1),
                original: None,
            },
        )]);
        assert!(worse_than_kinematic(&none, &evidence).is_none());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::colmap::ExclusionReason;
    use crate::domain::release::FrameStatus;
    use crate::domain::scale::FramePose;

    fn poses(frames: &[u32]) -> MetricPoses {
        let k = PinholeIntrinsics {
            width: 8,
            height: 6,
            fx: 10.0,
            fy: 10.0,
            cx: 4.0,
            cy: 3.0,
        };
        let pose = FramePose {
            cam_from_world: Rigid3::identity(),
            frame_from_kf: Rigid3::identity(),
        };
        MetricPoses {
            scale: 1.0,
            intrinsics: k,
            keyframe_cam_from_world: Rigid3::identity(),
            frames: frames.iter().map(|&f| (FrameIndex(f), pose)).collect(),
        }
    }

    #[test]
    fn the_layout_is_the_release_layout_below_the_sequence() {
        let l = SequenceLayout::new(Path::new("dataset_2/keyframe_1"));
        let s = |p: PathBuf| p.to_string_lossy().into_owned();
        assert_eq!(
            s(l.overlay(FrameIndex(7))),
            "dataset_2/keyframe_1/overlays/overlay000007.png"
        );
        assert_eq!(
            s(l.original().scene_points(FrameIndex(3))),
            "dataset_2/keyframe_1/original/scene_points/scene_points000003.tiff"
        );
        assert_eq!(
            s(l.corrected().frame_log()),
            "dataset_2/keyframe_1/frame_log.json"
        );
    }

    #[test]
    fn the_frame_log_registers_posed_frames_and_excludes_by_reason_kind() {
        let frames: Vec<FrameIndex> = (0..5).map(FrameIndex).collect();
        let excluded = [FrameExclusion {
            frame: FrameIndex(4),
            reason: ExclusionReason::NotRegistered,
        }];
        let log = frame_log(
            &frames,
            &poses(&[0, 1, 3]),
            &[FrameIndex(2)],
            &BTreeMap::new(),
            &excluded,
        )
        .unwrap();
        assert_eq!(
            log.registered(),
            vec![FrameIndex(0), FrameIndex(1), FrameIndex(3)]
        );
        let reason = |f| match log.status(FrameIndex(f)) {
            Some(FrameStatus::Excluded(reason)) => reason.clone(),
            other => panic!("frame {f}: {other:?}"),
        };
        assert_eq!(reason(2), "label_quality");
        assert_eq!(reason(4), "not_registered");
        // A frame excluded twice is an error, not a silent overwrite.
        let twice = frame_log(
            &frames,
            &poses(&[0]),
            &[FrameIndex(0)],
            &BTreeMap::new(),
            &[],
        );
        assert!(twice.unwrap_err().to_string().contains("logged twice"));
    }

    #[test]
    fn each_output_names_its_own_pose_and_pinhole() {
        let seq = Path::new("dataset_1/keyframe_1");
        let mut opts = ReleaseOptions::default();
        let f = FrameIndex(5);
        let uses = release_uses(seq, &[f], &[f, FrameIndex(6)], &[f], &opts);
        let l = SequenceLayout::new(seq);
        let of = |uses: &ReleaseUses, p: PathBuf| {
            uses.iter().find(|(q, _)| *q == p).expect("noted").1.clone()
        };
        use ReleaseInput::*;
        let pinhole = [Calibration, FrameList];
        assert_eq!(
            of(&uses, l.corrected().depth(f)),
            [&[KeyframeDepth, Poses][..], &pinhole].concat()
        );
        assert_eq!(
            of(&uses, l.original().depth(FrameIndex(6))),
            [&[KeyframeDepth, KinematicPose(FrameIndex(6))][..], &pinhole].concat()
        );
        assert_eq!(of(&uses, l.corrected().rgb_frame(f)), vec![FrameImage(f)]);
        assert!(of(&uses, l.overlay(f)).contains(&KinematicPose(f)));
        assert!(of(&uses, l.corrected().frame_log()).contains(&Registration));
        // COLMAP's camera comes with the poses; no original depth, none noted.
        opts.intrinsics = IntrinsicsSource::Colmap;
        opts.original_depth = false;
        let uses = release_uses(seq, &[f], &[f], &[], &opts);
        assert_eq!(
            of(&uses, l.corrected().scene_points(f)),
            vec![KeyframeDepth, Poses, Poses]
        );
        assert!(!uses.iter().any(|(p, _)| *p == l.original().depth(f)));
        assert_eq!(
            of(&uses, l.corrected().intrinsics()),
            vec![Poses, Calibration]
        );
    }
}
