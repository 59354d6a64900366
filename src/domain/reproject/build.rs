//! Writing one sequence's SCARED-C release: the keyframe's structured-light
//! depth pushed into every registered frame (SCARED-C §2.2, last
//! paragraph), in two variants produced side by side so they can be
//! compared:
//! - **corrected**: through the recovered metric poses (`domain::scale::recover`),
//!   in the release layout directly under `SEQ/` (`rgb_frames/`,
//!   `scene_points/`, `depth/`, `frame_data/` with the corrected
//!   `camera-pose`, `intrinsics.yaml`, `frame_log.json`);
//! - **original**: SCARED's own labels under `SEQ/original/`: the left half
//!   of the sequence's shipped `data/scene_points` (`domain::reproject::original_labels`,
//!   every frame it ships), and how far our reprojection through SCARED's
//!   kinematic `camera-pose` is from them; for a sequence that ships none,
//!   that kinematic reprojection itself, named as the fallback it is
//!   (`frame_log.json` `original_labels.source`).
//!
//! Plus `SEQ/overlays/overlay%06d.png` for a few frames: the image with the
//! kinematic (left) and corrected (right) depth blended on top.
//!
//! Every label is scored first (`domain::reproject::label_quality`, through
//! the label gate, [`super::label_gate`]): the scores go into the frame log,
//! a frame whose corrected label scores clearly below its original one is
//! excluded (`label_worse_than_original`), and when a paired bootstrap test
//! finds clear evidence that the corrected labels are worse
//! (`label_quality::PairedComparison`) the sequence is refused and nothing
//! that looks like a release is kept; `SEQ/label_quality.json` (the scores,
//! the interval and the decision) is written either way. [`run`] returns,
//! with what it published, what each output was made from
//! ([`ReleaseInput`]), so the caller can record exact provenance without
//! knowing the layout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::domain::colmap::FrameExclusion;
use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use crate::domain::core::types::Grid;
use crate::domain::core::types::{DepthMap, FrameIndex, XyzImage};
use crate::domain::dataset::scared::{
    FrameData, FrameDataSource, read_keyframe_depth, write_frame_data,
};
use crate::domain::formats::opencv_yaml::read_calibration;
use crate::domain::formats::rasters::{read_depth_exr, read_rgb_png, read_xyz_tiff, write_rgb_png};
use crate::domain::reproject::label_gate::{
    LabelQualityRecord, Labels, compare_labels, refusal_reason, score_labels,
};
use crate::domain::reproject::label_quality::{ComparisonParams, ScoreParams, score_frame_points};
use crate::domain::reproject::original_labels::{
    DepthDifference, KinematicVsShipped, OriginalLabels, OriginalLabelsParam, OriginalSource,
    depth_difference, for_each_shipped,
};
use crate::domain::reproject::overlay::{OverlayParams, kinematic_vs_corrected};
use crate::domain::reproject::release::{
    FrameLog, LabelQuality, ReleasePaths, ReleaseProfile, write_intrinsics_yaml,
    write_release_depth, write_release_scene_points,
};
use crate::domain::reproject::reprojector::{
    EdgeThreshold, FrameJob, ReprojectParams, Reprojection, Reprojector,
};
use crate::domain::reproject::stereo_agreement::{
    FrameSources, FrameStereo, KeyframePair, OriginalLabel, StereoAgreementParams, StereoFrames,
    StereoReference, disagreement, measure_frames, stereo_reference,
};
use crate::domain::scale::recover::MetricPoses;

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
    /// A compact release's `SEQ/` below the cache-only outputs: where its
    /// scene points and `original/` go.
    cache_only: Option<PathBuf>,
}

impl SequenceLayout {
    pub fn new(sequence_dir: &Path) -> Self {
        SequenceLayout {
            root: sequence_dir.to_path_buf(),
            cache_only: None,
        }
    }

    /// The layout of a compact release ([`ReleaseProfile::Compact`]): the
    /// scene points and `original/` below `sequence_dir`, the same sequence
    /// directory below the task's cache-only outputs (the same relative
    /// paths, never published).
    pub fn with_cache_only(mut self, sequence_dir: &Path) -> Self {
        self.cache_only = Some(sequence_dir.to_path_buf());
        self
    }

    /// The corrected labels: the release proper.
    pub fn corrected(&self) -> ReleasePaths {
        let paths = ReleasePaths::new(&self.root);
        match &self.cache_only {
            Some(d) => paths.with_scene_points_under(d),
            None => paths,
        }
    }

    /// The original labels, `SEQ/original/`.
    pub fn original(&self) -> ReleasePaths {
        ReleasePaths::new(
            &self
                .cache_only
                .as_ref()
                .unwrap_or(&self.root)
                .join("original"),
        )
    }

    pub fn overlay(&self, f: FrameIndex) -> PathBuf {
        self.root
            .join("overlays")
            .join(format!("overlay{}.png", f.padded()))
    }

    /// The label scores, the paired comparison and its decision (published
    /// for a refused sequence too: the evidence).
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
    /// The per-frame photometric label score (`domain::reproject::label_quality`).
    pub score: ScoreParams,
    /// Frames whose corrected label scores below this are excluded (reason
    /// `label_quality`); `None` keeps every registered frame. The score
    /// falls with the distance from the keyframe even for true poses, so a
    /// fixed threshold is a blunt tool: off by default.
    pub min_label_score: Option<f64>,
    /// Refuse the sequence when its corrected labels score clearly worse
    /// than its original ones (the paired test of `label_comparison`): the
    /// correction would make the labels worse, and the tool never publishes
    /// that.
    pub refuse_worse_than_kinematic: bool,
    /// The paired test, and the margin that excludes a single frame.
    pub label_comparison: ComparisonParams,
    /// Which labels `original/` holds (`auto`: SCARED's shipped scene points
    /// where the sequence has them, else the kinematic reprojection).
    pub original_labels: OriginalLabelsParam,
    /// Write `original/depth/`. Off leaves it out of the release: it is
    /// exactly the Z channel of `original/scene_points/` (which the eval
    /// reads), about a quarter of a 1280x1024 frame's bytes
    /// (docs/GUIDE.md, "Full scale"). On by default: the published layout.
    pub original_depth: bool,
    /// Every registered frame's labels against its own stereo depth, and
    /// the exclusion of those that disagree (`stereo_agreement`).
    pub stereo_agreement: StereoAgreementParams,
    /// What is published ([`ReleaseProfile`]): `compact` keeps the scene
    /// points and `original/` in the cache only (the eval and stereo stages
    /// read them there), `full` publishes them.
    pub profile: ReleaseProfile,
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
            label_comparison: ComparisonParams::default(),
            original_labels: OriginalLabelsParam::default(),
            original_depth: true,
            stereo_agreement: StereoAgreementParams::default(),
            profile: ReleaseProfile::default(),
        }
    }
}

impl ReleaseOptions {
    /// Whether `original/depth/` is written: a full release's, when
    /// `original_depth` asks for it (a compact one keeps only what the eval
    /// reads, `original/scene_points/`, in the cache).
    pub fn writes_original_depth(&self) -> bool {
        self.original_depth && self.profile == ReleaseProfile::Full
    }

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
    /// The keyframe's right image: with the left one and the scan, the
    /// stereo agreement's reference.
    pub keyframe_right_image: PathBuf,
    /// Where the original labels come from.
    pub original: OriginalChoice,
}

/// The original labels' source as resolved for the sequence.
pub struct OriginalChoice {
    /// SCARED's shipped scene points, with their dataset-relative name;
    /// `None`: the kinematic reprojection (the fallback).
    pub shipped: Option<(FrameDataSource, String)>,
    /// Why (`OriginalSource::resolve`).
    pub because: String,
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
    /// The keyframe's right image (the stereo agreement's reference).
    KeyframeRightImage,
    Calibration,
    /// The extracted left frame image.
    FrameImage(FrameIndex),
    /// The extracted right frame image (the stereo agreement).
    RightFrameImage(FrameIndex),
    /// The frame's kinematic `frame_data`.
    KinematicPose(FrameIndex),
    /// The frame's shipped `scene_points%06d.tiff`.
    ShippedScenePoints(FrameIndex),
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

/// Where a task writes: published outputs below `published`, cache-only
/// ones below `cache_only` (the engine's staging dirs).
#[derive(Clone, Copy, Debug)]
pub struct StagingDirs<'a> {
    pub published: &'a Path,
    pub cache_only: &'a Path,
}

impl StagingDirs<'_> {
    /// The layout of sequence `sequence_dir` (relative) in these dirs: a
    /// compact release's scene points and `original/` cache-only.
    fn layout(&self, sequence_dir: &Path, profile: ReleaseProfile) -> SequenceLayout {
        let out = SequenceLayout::new(&self.published.join(sequence_dir));
        match profile {
            ReleaseProfile::Compact => out.with_cache_only(&self.cache_only.join(sequence_dir)),
            ReleaseProfile::Full => out,
        }
    }
}

/// Writes the release of the sequence `sequence_dir` (relative) into
/// `staging`; `frame_image` is where frame `f`'s extracted left image is,
/// `right_image` its right one.
pub fn run(
    staging: StagingDirs<'_>,
    sequence_dir: &Path,
    src: &ReleaseSources,
    opts: &ReleaseOptions,
    frame_image: impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
    right_image: impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
) -> anyhow::Result<ReleaseOutcome> {
    let (w, h) = src.size;
    let mut poses = MetricPoses::read_json(&src.poses)?;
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
    // before anything that looks like a release is kept.
    let kf_image = read_rgb_png(&src.keyframe_image)?;
    let labels = Labels {
        frames: src.frames,
        kf_xyz: &kf_xyz,
        poses: &poses,
        kinematic: &kinematic,
        k: &intrinsics,
    };
    let out = staging.layout(sequence_dir, opts.profile);
    let shipped = match &src.original.shipped {
        Some((source, name)) => {
            let pass = Shipped {
                source,
                name,
                size: src.size,
                labels: &labels,
                reprojector: &reprojector,
                kf_image: &kf_image,
            };
            Some(pass.run(&out, opts, &frame_image)?)
        }
        None => None,
    };
    let mut quality = score_labels(
        &labels,
        &kf_image,
        &opts.score,
        shipped.is_none(),
        &frame_image,
    )?;
    if let Some(s) = &shipped {
        for (f, q) in quality.iter_mut() {
            q.original = s.scores.get(f).copied();
        }
    }
    let original = original_labels(src, &shipped, &kinematic);
    let comparison = compare_labels(&quality, &opts.label_comparison);
    let refusal = refusal_of(&comparison, opts, sequence_dir);
    let measure = refusal.is_none() && opts.stereo_agreement.measure;
    let with = (&labels, &reprojector, shipped.is_some(), (src, &kf_xyz));
    let images = (&frame_image, &right_image);
    let stereo = measure
        .then(|| stereo_agreements(&out, &calib, with, images, opts))
        .transpose()?;
    let mut dropped = Vec::new();
    if refusal.is_none() {
        dropped = frames_to_drop(&quality, opts);
        drop_disagreeing(stereo.as_ref(), &opts.stereo_agreement, &mut dropped);
        for (f, _) in &dropped {
            poses.frames.remove(f);
        }
    }
    let record = LabelQualityRecord::new(&quality, &dropped, &refusal, &original, &comparison);
    write_record(&out.label_quality(), &record)?;
    if let Some(reason) = refusal {
        // Nothing that looks like a release stays: the shipped pass wrote
        // the original labels already.
        remove_dir_if_present(out.original().root())?;
        return Ok(ReleaseOutcome::Refused { reason });
    }

    write_labels(
        &out,
        &reprojector,
        &poses,
        &kinematic,
        &intrinsics,
        opts,
        shipped.is_none(),
    )?;
    // Release frame images, corrected frame_data, intrinsics, frame log.
    let mut log = frame_log(src.frames, &poses, &dropped, &quality, src.excluded)?;
    log.original_labels = Some(original);
    log.label_comparison = comparison;
    log.stereo_reference = stereo.as_ref().map(|s| s.0);
    log.stereo_agreement = stereo.as_ref().map_or_else(Vec::new, |s| s.1.clone());
    write_frames(&out.corrected(), &poses, &kinematic, &frame_image)?;
    let corrected = out.corrected();
    write_intrinsics_yaml(&corrected.intrinsics(), &intrinsics, &calib.left_distortion)?;
    log.write(&corrected.frame_log())?;
    let overlays = write_overlays(&out, &poses, opts, &frame_image)?;
    let frames: Vec<FrameIndex> = poses.frames.keys().copied().collect();
    let originals = match &shipped {
        Some(s) => OriginalFrames::Shipped(s.frames.clone()),
        None => OriginalFrames::Kinematic(kinematic.keys().copied().collect()),
    };
    let mut uses = release_uses(sequence_dir, &frames, &originals, &overlays, opts);
    note_stereo_uses(&mut uses, sequence_dir, stereo.as_ref().map(|s| &s.1[..]));
    Ok(ReleaseOutcome::Published {
        frames,
        overlays,
        uses,
    })
}

/// Writes `label_quality.json` (creating its directory).
fn write_record(path: &Path, record: &LabelQualityRecord) -> anyhow::Result<()> {
    std::fs::create_dir_all(path.parent().context("dir")?)?;
    Ok(crate::domain::core::json::write_json(path, record)?)
}

/// Why the sequence is refused, if it is: its corrected labels score
/// clearly worse than the original ones and the options refuse that.
fn refusal_of(
    comparison: &Option<crate::domain::reproject::label_quality::PairedComparison>,
    opts: &ReleaseOptions,
    sequence_dir: &Path,
) -> Option<String> {
    let evidence = SequenceLayout::new(sequence_dir).label_quality();
    match comparison {
        Some(c) if opts.refuse_worse_than_kinematic && c.corrected_is_worse => {
            Some(refusal_reason(c, &evidence))
        }
        _ => None,
    }
}

/// The stereo agreement of every registered frame that was extracted
/// (`labels`: what the labels are made of, the reprojector, whether the
/// original labels are the shipped ones written to `out`'s `original/`),
/// and the sequence's reference it is judged against (the keyframe pair of
/// `src` with its scan `kf_xyz`, or a fallback).
fn stereo_agreements(
    out: &SequenceLayout,
    calib: &crate::domain::core::geometry::StereoCalibration,
    with: (&Labels, &Reprojector, bool, (&ReleaseSources, &XyzImage)),
    (left, right): (
        &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
        &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
    ),
    opts: &ReleaseOptions,
) -> anyhow::Result<(StereoReference, Vec<FrameStereo>)> {
    let (labels, reprojector, shipped, (src, kf_xyz)) = with;
    let mut frames = Vec::new();
    for (f, pose) in &labels.poses.frames {
        if !labels.frames.contains(f) {
            continue;
        }
        let points = out.original().scene_points(*f);
        let original = match (shipped, labels.kinematic.get(f)) {
            (true, _) if points.exists() => OriginalLabel::Shipped,
            (false, Some(k)) => OriginalLabel::Reprojected(&k.frame_from_kf),
            _ => OriginalLabel::None,
        };
        frames.push(FrameSources {
            frame: *f,
            corrected: &pose.frame_from_kf,
            original,
            left: left(*f)?,
            right: right(*f)?,
            shipped_points: shipped.then_some(points),
        });
    }
    let measured = measure_frames(&StereoFrames {
        calibration: calib,
        reprojector,
        intrinsics: labels.k,
        keyframe: KeyframePair {
            left: src.keyframe_image.clone(),
            right: src.keyframe_right_image.clone(),
            scan: kf_xyz,
        },
        frames,
    })?;
    let p = &opts.stereo_agreement;
    let reference = stereo_reference(measured.keyframe, &measured.frames, p);
    Ok((reference, measured.frames))
}

/// Adds the frames whose corrected label disagrees with their stereo depth,
/// relative to the sequence's reference, to `dropped` (those not dropped
/// already), with the reason.
fn drop_disagreeing(
    stereo: Option<&(StereoReference, Vec<FrameStereo>)>,
    params: &StereoAgreementParams,
    dropped: &mut Vec<(FrameIndex, String)>,
) {
    let Some((reference, frames)) = stereo else {
        return;
    };
    for s in frames {
        if dropped.iter().any(|(f, _)| *f == s.frame) {
            continue;
        }
        if let Some(why) = disagreement(s, reference, params) {
            dropped.push((s.frame, why));
        }
    }
    dropped.sort_by_key(|(f, _)| *f);
}

/// The frame log also holds the stereo agreement: every measured frame's
/// pair, the calibration it was rectified with, and the reference's
/// keyframe pair and scan (measured even when it could not testify).
fn note_stereo_uses(uses: &mut ReleaseUses, sequence_dir: &Path, stereo: Option<&[FrameStereo]>) {
    let Some(stereo) = stereo else {
        return;
    };
    let log = SequenceLayout::new(sequence_dir).corrected().frame_log();
    for (_, used) in uses.iter_mut().filter(|(p, _)| *p == log) {
        let more = stereo.iter().flat_map(|s| {
            [
                ReleaseInput::FrameImage(s.frame),
                ReleaseInput::RightFrameImage(s.frame),
            ]
        });
        let keyframe = [
            ReleaseInput::Calibration,
            ReleaseInput::KeyframeImage,
            ReleaseInput::KeyframeRightImage,
            ReleaseInput::KeyframeDepth,
        ];
        for i in keyframe.into_iter().chain(more) {
            if !used.contains(&i) {
                used.push(i);
            }
        }
    }
}

fn remove_dir_if_present(dir: &Path) -> anyhow::Result<()> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    Ok(())
}

/// What the shipped pass found.
struct ShippedLabels {
    /// Frames written to `original/`.
    frames: Vec<FrameIndex>,
    /// The original label score of every registered frame that has one.
    scores: BTreeMap<FrameIndex, f64>,
    /// The kinematic reprojection's distance from the shipped label.
    differences: Vec<(FrameIndex, DepthDifference)>,
}

/// One pass over SCARED's shipped scene points.
struct Shipped<'a> {
    source: &'a FrameDataSource,
    name: &'a str,
    size: (u32, u32),
    labels: &'a Labels<'a>,
    reprojector: &'a Reprojector,
    kf_image: &'a crate::domain::core::types::RgbImage,
}

impl Shipped<'_> {
    /// Streams the archive once: every shipped frame's left points written
    /// to `original/`, compared with the kinematic reprojection of that
    /// frame, and (a registered frame) scored photometrically through the
    /// kinematic pose SCARED made them with.
    fn run(
        &self,
        out: &SequenceLayout,
        opts: &ReleaseOptions,
        frame_image: &impl Fn(FrameIndex) -> anyhow::Result<PathBuf>,
    ) -> anyhow::Result<ShippedLabels> {
        let orig = out.original();
        let dir = |p: PathBuf| -> anyhow::Result<()> {
            Ok(std::fs::create_dir_all(p.parent().context("dir")?)?)
        };
        dir(orig.scene_points(FrameIndex(0)))?;
        if opts.writes_original_depth() {
            dir(orig.depth(FrameIndex(0)))?;
        }
        let l = self.labels;
        let expected: Vec<FrameIndex> = l.kinematic.keys().copied().collect();
        let mut found = ShippedLabels {
            frames: Vec::new(),
            scores: BTreeMap::new(),
            differences: Vec::new(),
        };
        let frames = for_each_shipped(self.source, self.size, &expected, |f, left| {
            write_release_scene_points(&orig.scene_points(f), &left)?;
            if opts.writes_original_depth() {
                let z = Grid::from_vec(
                    left.width,
                    left.height,
                    left.data.iter().map(|p| p[2]).collect(),
                );
                write_release_depth(&orig.depth(f), &z)?;
            }
            let Some(kin) = l.kinematic.get(&f) else {
                return Ok(());
            };
            let ours = self.reprojector.reproject(&kin.frame_from_kf, l.k);
            found
                .differences
                .push((f, depth_difference(&ours.depth, &left)));
            if l.poses.frames.contains_key(&f) && l.frames.contains(&f) {
                let img = read_rgb_png(&frame_image(f)?)?;
                let kf_from_frame = kin.frame_from_kf.inverse();
                let s = score_frame_points(
                    &img,
                    &left,
                    self.kf_image,
                    &kf_from_frame,
                    l.k,
                    &opts.score,
                );
                if let Some(s) = s {
                    found.scores.insert(f, (s.zncc * 1e4).round() / 1e4);
                }
            }
            Ok::<(), anyhow::Error>(())
        })
        .with_context(|| format!("reading the shipped scene points {}", self.name))?;
        found.frames = frames;
        Ok(found)
    }
}

/// `frame_log.json`'s `original_labels`.
fn original_labels(
    src: &ReleaseSources,
    shipped: &Option<ShippedLabels>,
    kinematic: &BTreeMap<FrameIndex, FrameData>,
) -> OriginalLabels {
    match (shipped, &src.original.shipped) {
        (Some(s), Some((_, name))) => OriginalLabels {
            source: OriginalSource::ShippedScenePoints,
            from: Some(name.clone()),
            because: src.original.because.clone(),
            frames: s.frames.len(),
            kinematic_vs_shipped: Some(KinematicVsShipped::of(&s.differences)),
        },
        _ => OriginalLabels {
            source: OriginalSource::KinematicReprojectionFallback,
            from: None,
            because: src.original.because.clone(),
            frames: kinematic.len(),
            kinematic_vs_shipped: None,
        },
    }
}

/// The frames left out for their label score, with the reason the frame log
/// records: below `min_label_score` (`label_quality`), or clearly worse
/// than the original label (`label_worse_than_original`, with both scores).
pub(super) fn frames_to_drop(
    quality: &BTreeMap<FrameIndex, LabelQuality>,
    opts: &ReleaseOptions,
) -> Vec<(FrameIndex, String)> {
    let c = &opts.label_comparison;
    quality
        .iter()
        .filter_map(|(f, q)| {
            if let Some(min) = opts.min_label_score
                && q.corrected.is_none_or(|s| s < min)
            {
                return Some((*f, "label_quality".to_string()));
            }
            let (cor, orig) = (q.corrected?, q.original?);
            c.frame_is_worse(cor, orig).then(|| {
                let why = format!(
                    "label_worse_than_original: corrected label score {cor:.4} < original {orig:.4} - frame_margin {}",
                    c.frame_margin
                );
                (*f, why)
            })
        })
        .collect()
}

/// The corrected labels of the frames with a metric pose and, with
/// `kinematic_original` (the fallback), the original ones of the frames with
/// a kinematic pose.
fn write_labels(
    out: &SequenceLayout,
    reprojector: &Reprojector,
    poses: &MetricPoses,
    kinematic: &BTreeMap<FrameIndex, FrameData>,
    intrinsics: &PinholeIntrinsics,
    opts: &ReleaseOptions,
    kinematic_original: bool,
) -> anyhow::Result<()> {
    let corrected = out.corrected();
    corrected.create_dirs()?;
    let orig = out.original();
    if kinematic_original {
        if opts.writes_original_depth() {
            std::fs::create_dir_all(orig.depth(FrameIndex(0)).parent().context("dir")?)?;
        }
        std::fs::create_dir_all(orig.scene_points(FrameIndex(0)).parent().context("dir")?)?;
    }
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
        .filter(|_| kinematic_original)
        .map(|(f, fd)| job((f, fd.frame_from_kf)))
        .collect();
    reprojector.reproject_each(&corrected_jobs, |f, r| write_frame(&corrected, f, r, true))?;
    let with_depth = opts.writes_original_depth();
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
/// those dropped for their label score (with the reason) and those the
/// registration excluded (by its reason's kind) excluded, every scored frame
/// with its label quality.
pub fn frame_log(
    frames: &[FrameIndex],
    poses: &MetricPoses,
    dropped: &[(FrameIndex, String)],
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
    for (f, reason) in dropped {
        log.exclude(*f, reason)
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
        let kin = if opts.writes_original_depth() {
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

/// The frames with an original label, by where it came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum OriginalFrames {
    /// Those the dataset ships scene points for.
    Shipped(Vec<FrameIndex>),
    /// The kinematic reprojection of those with a kinematic pose.
    Kinematic(Vec<FrameIndex>),
}

/// What every output of a published release was made from, exactly: a
/// depth map (or scene-point file) the keyframe depth, its pose (the metric
/// poses, or that frame's kinematic `frame_data`) and the pinhole (M1 of the
/// calibration at the frames' size, or COLMAP's camera in the poses); a
/// shipped original label its scene-point file.
pub(super) fn release_uses(
    sequence_dir: &Path,
    frames: &[FrameIndex],
    originals: &OriginalFrames,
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
    let original = |f: FrameIndex| match originals {
        OriginalFrames::Shipped(_) => vec![ShippedScenePoints(f)],
        OriginalFrames::Kinematic(_) => with(vec![KeyframeDepth, KinematicPose(f)], &pinhole),
    };
    let (OriginalFrames::Shipped(original_frames) | OriginalFrames::Kinematic(original_frames)) =
        originals;
    let mut notes: ReleaseUses = Vec::new();
    for &f in frames {
        notes.push((release.depth(f), corrected.clone()));
        notes.push((release.scene_points(f), corrected.clone()));
        notes.push((release.rgb_frame(f), vec![FrameImage(f)]));
        notes.push((release.frame_data(f), vec![Poses, KinematicPose(f)]));
    }
    for &f in original_frames {
        if opts.writes_original_depth() {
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
    // The shipped labels' scores, and their distance from the kinematic
    // reprojection of every frame.
    if let OriginalFrames::Shipped(shipped) = originals {
        log_uses.extend(shipped.iter().map(|&f| ShippedScenePoints(f)));
    }
    notes.push((layout.label_quality(), log_uses.clone()));
    notes.push((release.frame_log(), log_uses));
    notes
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::colmap::ExclusionReason;
    use crate::domain::reproject::release::FrameStatus;
    use crate::domain::scale::recover::FramePose;
    use crate::domain::test_support::label_scores as quality;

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
            &[(FrameIndex(2), "label_quality".to_string())],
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
            &[(FrameIndex(0), "label_quality".to_string())],
            &BTreeMap::new(),
            &[],
        );
        assert!(twice.unwrap_err().to_string().contains("logged twice"));
    }

    #[test]
    fn each_output_names_its_own_pose_and_pinhole() {
        let seq = Path::new("dataset_1/keyframe_1");
        let mut opts = ReleaseOptions {
            profile: ReleaseProfile::Full,
            ..ReleaseOptions::default()
        };
        let f = FrameIndex(5);
        let kin = OriginalFrames::Kinematic(vec![f, FrameIndex(6)]);
        let uses = release_uses(seq, &[f], &kin, &[f], &opts);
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
        let uses = release_uses(seq, &[f], &OriginalFrames::Kinematic(vec![f]), &[], &opts);
        assert_eq!(
            of(&uses, l.corrected().scene_points(f)),
            vec![KeyframeDepth, Poses, Poses]
        );
        assert!(!uses.iter().any(|(p, _)| *p == l.original().depth(f)));
        assert_eq!(
            of(&uses, l.corrected().intrinsics()),
            vec![Poses, Calibration]
        );
        // Shipped original labels: each file from its own shipped file.
        let shipped = OriginalFrames::Shipped(vec![f, FrameIndex(9)]);
        let uses = release_uses(seq, &[f], &shipped, &[f], &opts);
        assert_eq!(
            of(&uses, l.original().scene_points(FrameIndex(9))),
            vec![ShippedScenePoints(FrameIndex(9))]
        );
        let log = of(&uses, l.corrected().frame_log());
        assert!(log.contains(&ShippedScenePoints(FrameIndex(9))), "{log:?}");
        assert_eq!(of(&uses, l.label_quality()), log);
        assert!(of(&uses, l.overlay(f)).contains(&ShippedScenePoints(f)));
    }

    #[test]
    fn frames_clearly_worse_than_the_original_are_dropped_with_both_scores() {
        let q = quality(&[
            (Some(0.9), Some(0.3)),
            (Some(0.4), Some(0.7)), // worse by 0.3 > 0.25
            (Some(0.5), Some(0.7)), // worse by 0.2: kept
            (None, Some(0.9)),
            (Some(0.2), None),
        ]);
        let mut opts = ReleaseOptions::default();
        let dropped = frames_to_drop(&q, &opts);
        assert_eq!(dropped.len(), 1, "{dropped:?}");
        assert_eq!(dropped[0].0, FrameIndex(1));
        assert!(
            dropped[0].1.starts_with(
                "label_worse_than_original: corrected label score 0.4000 < original 0.7000"
            ),
            "{}",
            dropped[0].1
        );
        opts.min_label_score = Some(0.45);
        let dropped: Vec<FrameIndex> = frames_to_drop(&q, &opts).into_iter().map(|d| d.0).collect();
        assert_eq!(dropped, [1, 3, 4].map(FrameIndex));
    }
}
