//! The `reproject` stage: the keyframe's structured-light depth pushed into
//! every registered frame (SCARED-C §2.2, last paragraph), in two variants
//! produced side by side so they can be compared:
//! - **corrected**: through the recovered metric poses (`scale` stage), in
//!   the SCARED-C release layout directly under `SEQ/`
//!   (`rgb_frames/`, `scene_points/`, `depth/`, `frame_data/` with the
//!   corrected `camera-pose`, `intrinsics.yaml`, `frame_log.json`);
//! - **original**: through SCARED's kinematic `camera-pose`, which is how
//!   SCARED made its non-keyframe depth, under `SEQ/original/` (every frame
//!   that has a kinematic pose).
//!
//! Plus `SEQ/overlays/overlay%06d.png` for a few frames: the image with the
//! kinematic (left) and corrected (right) depth blended on top.
//!
//! Every output's provenance names exactly what it was made from. A depth
//! map (or scene-point file): the keyframe depth, the metric poses
//! (`poses.json`; original: that frame's kinematic `frame_data`) and the
//! pinhole (M1 of `endoscope_calibration.yaml` at the size in `frames.json`,
//! or COLMAP's camera in `poses.json`). The COLMAP model, the frames and the
//! video follow from the upstream records.

use std::collections::BTreeMap;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::colmap::{Registration, registration_json};
use super::frames::{FrameList, frames_json, left_frame};
use super::scale::poses_json;
use super::sequence::{Located, RelSource, action_for, params_json, read_json, rel, stage_dir};
use super::{PlanContext, StageKind, kinds};
use crate::domain::geometry::{PinholeIntrinsics, Rigid3};
use crate::domain::label_quality::{KinematicComparison, LabelScorer, ScoreParams};
use crate::domain::opencv_yaml::read_calibration;
use crate::domain::overlay::{OverlayParams, kinematic_vs_corrected};
use crate::domain::raster_io::{read_rgb_png, write_rgb_png};
use crate::domain::release::{
    FrameLog, LabelQuality, ReleasePaths, write_intrinsics_yaml, write_release_depth,
    write_release_scene_points,
};
use crate::domain::reproject::{
    EdgeThreshold, FrameJob, ReprojectParams, Reprojection, Reprojector,
};
use crate::domain::scale::MetricPoses;
use crate::domain::scared::{FrameData, read_keyframe_depth, write_frame_data};
use crate::domain::types::{DepthMap, FrameIndex, SequenceId, XyzImage};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct ReprojectStage;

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

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReprojectStageParams {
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

impl Default for ReprojectStageParams {
    fn default() -> Self {
        let r = ReprojectParams::default();
        ReprojectStageParams {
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

impl ReprojectStageParams {
    fn domain(&self) -> ReprojectParams {
        ReprojectParams {
            fill: self.fill,
            edge: self.edge,
            min_depth_mm: self.min_depth_mm,
            max_depth_mm: self.max_depth_mm,
        }
    }
}

fn release(seq: &SequenceId) -> ReleasePaths {
    ReleasePaths::new(std::path::Path::new(&seq.rel_dir()))
}

/// An out-tree path as the `String` the engine's manifests and
/// `TaskContext` take.
pub(super) fn path_str(p: std::path::PathBuf) -> String {
    p.to_string_lossy().into_owned()
}

/// The sequence's `intrinsics.yaml` in the release.
pub fn intrinsics_path(seq: &SequenceId) -> String {
    path_str(release(seq).intrinsics())
}

pub fn depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(release(seq).depth(f))
}

pub fn scene_points_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(release(seq).scene_points(f))
}

pub fn rgb_frame_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(release(seq).rgb_frame(f))
}

pub fn frame_log_path(seq: &SequenceId) -> String {
    path_str(release(seq).frame_log())
}

fn original(seq: &SequenceId) -> ReleasePaths {
    ReleasePaths::new(&std::path::Path::new(&seq.rel_dir()).join("original"))
}

pub fn original_depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(original(seq).depth(f))
}

pub fn original_scene_points_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(original(seq).scene_points(f))
}

impl StageKind for ReprojectStage {
    fn kind(&self) -> &'static str {
        kinds::REPROJECT
    }

    fn version(&self) -> u32 {
        // 2: depth EXR channel `Y` (was `Z`), Deflate scene-point TIFFs,
        // exact per-file provenance. 3: per-frame label scores in
        // frame_log.json, refusal of labels worse than the kinematic ones.
        // 4: intrinsics.yaml says the labels were projected without distortion.
        4
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let scale_stage = ctx.after_of_kind(decl, kinds::SCALE)?.name.clone();
        let colmap_stage = ctx
            .after_of_kind(
                ctx.config().stage(&scale_stage).context("scale stage")?,
                kinds::COLMAP,
            )?
            .name
            .clone();
        let frames_stage = ctx
            .after_of_kind(
                ctx.config().stage(&colmap_stage).context("colmap stage")?,
                kinds::FRAMES,
            )?
            .name
            .clone();
        let root = ctx.dataset_root();
        let scale_tasks = ctx.upstream_tasks(&scale_stage)?;
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let scale_task = TaskId::new(&scale_stage, Some(&seq.rel_dir()));
            if !scale_tasks.iter().any(|t| t.id == scale_task) {
                continue; // keyframe-only sequence
            }
            let params: ReprojectStageParams = ctx.params(decl, Some(seq))?;
            let deps = Deps {
                scale: scale_task,
                colmap: ctx.upstream_task(&colmap_stage, Some(seq))?,
                frames: ctx.upstream_task(&frames_stage, Some(seq))?,
            };
            let located = Located::find(root, *seq);
            let (action, inputs) = action_for(&located, |l| {
                let frame_data = l
                    .files
                    .frame_data
                    .clone()
                    .context("a sequence with video has frame_data")?;
                let frame_data_inputs = Located::source_inputs(root, &frame_data);
                let mut inputs = vec![
                    rel(root, &l.files.left_depth),
                    rel(root, &l.files.left_image),
                    rel(root, &l.files.calibration),
                ];
                inputs.extend(frame_data_inputs.iter().cloned());
                let action = ReprojectAction {
                    seq: *seq,
                    deps: deps.clone(),
                    depth: rel(root, &l.files.left_depth),
                    keyframe_image: rel(root, &l.files.left_image),
                    calibration: rel(root, &l.files.calibration),
                    frame_data: RelSource::new(root, &frame_data),
                    frame_data_inputs,
                    params: params.clone(),
                };
                Ok((action, inputs))
            });
            let mut t = ctx.task(
                decl,
                self.version(),
                Some(seq),
                params_json(&params)?,
                action,
            );
            t.inputs = inputs;
            t.deps = vec![deps.frames, deps.colmap, deps.scale];
            tasks.push(t);
        }
        Ok(tasks)
    }
}

#[derive(Clone)]
struct Deps {
    scale: TaskId,
    colmap: TaskId,
    frames: TaskId,
}

struct ReprojectAction {
    seq: SequenceId,
    deps: Deps,
    depth: String,
    /// The keyframe image, warped through the labels for their score.
    keyframe_image: String,
    calibration: String,
    frame_data: RelSource,
    frame_data_inputs: Vec<String>,
    params: ReprojectStageParams,
}

impl ReprojectAction {
    /// What frame `f`'s kinematic pose was read from.
    fn frame_data_input(&self, f: FrameIndex) -> String {
        let name = format!("frame_data{}.json", f.padded());
        self.frame_data_inputs
            .iter()
            .find(|p| p.ends_with(&name))
            .or_else(|| self.frame_data_inputs.first())
            .cloned()
            .unwrap_or_default()
    }
}

/// The release's frame log: every frame with a corrected pose registered,
/// the low-scoring ones and those the registration excluded (by its reason's
/// kind) excluded, every scored frame with its label quality.
fn frame_log(
    list: &FrameList,
    poses: &MetricPoses,
    low_score: &[FrameIndex],
    quality: &BTreeMap<FrameIndex, LabelQuality>,
    registration: &Registration,
) -> anyhow::Result<FrameLog> {
    let mut log = FrameLog::new();
    for f in &list.frames {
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
    for ex in &registration.excluded {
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

impl Action for ReprojectAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let seq = &self.seq;
        let list: FrameList = read_json(&ctx.upstream_file(&self.deps.frames, &frames_json(seq))?)?;
        let registration: Registration =
            read_json(&ctx.upstream_file(&self.deps.colmap, &registration_json(seq))?)?;
        let poses =
            MetricPoses::read_json(&ctx.upstream_file(&self.deps.scale, &poses_json(seq))?)?;
        let calib = read_calibration(&ctx.input_path(&self.calibration)?, list.width, list.height)?;
        let kinematic: BTreeMap<FrameIndex, FrameData> = self
            .frame_data
            .resolve(ctx)?
            .read_all_frame_data(list.width, list.height)?
            .into_iter()
            .collect();
        let depth_path = ctx.input_path(&self.depth)?;
        let kf_xyz = read_keyframe_depth(&depth_path)?;
        let reprojector = Reprojector::new(&kf_xyz, self.params.domain())
            .with_context(|| format!("reprojecting {}", depth_path.display()))?;
        let intrinsics: PinholeIntrinsics = match self.params.intrinsics {
            IntrinsicsSource::Calibration => calib.left,
            IntrinsicsSource::Colmap => poses.intrinsics,
        };

        // Label quality first: it may exclude frames, or refuse the sequence
        // before anything that looks like a release is written.
        let quality = self.score_labels(ctx, &list, &kf_xyz, &poses, &kinematic, &intrinsics)?;
        let refusal = self
            .params
            .refuse_worse_than_kinematic
            .then(|| worse_than_kinematic(seq, &quality))
            .flatten();
        if let Some(reason) = refusal {
            let mut log = FrameLog::new();
            for (f, q) in &quality {
                log.set_quality(*f, *q);
            }
            let path = ctx.out_dir().join(label_quality_path(seq));
            std::fs::create_dir_all(path.parent().context("dir")?)?;
            log.write(&path)?;
            ctx.refuse(reason);
            return Ok(());
        }
        let mut poses = poses;
        let mut low_score = Vec::new();
        if let Some(min) = self.params.min_label_score {
            for (f, q) in &quality {
                if q.corrected.is_none_or(|s| s < min) {
                    poses.frames.remove(f);
                    low_score.push(*f);
                }
            }
        }

        let out = ctx.out_dir().to_path_buf();
        let corrected = ReleasePaths::new(&out.join(seq.rel_dir()));
        corrected.create_dirs()?;
        let orig = ReleasePaths::new(&out.join(seq.rel_dir()).join("original"));
        if self.params.original_depth {
            std::fs::create_dir_all(orig.depth(FrameIndex(0)).parent().context("dir")?)?;
        }
        std::fs::create_dir_all(orig.scene_points(FrameIndex(0)).parent().context("dir")?)?;

        let corrected_jobs: Vec<FrameJob> = poses
            .frames
            .iter()
            .map(|(f, p)| FrameJob {
                frame: *f,
                frame_from_kf: p.frame_from_kf,
                intrinsics,
            })
            .collect();
        let original_jobs: Vec<FrameJob> = kinematic
            .iter()
            .map(|(f, fd)| FrameJob {
                frame: *f,
                frame_from_kf: fd.frame_from_kf,
                intrinsics,
            })
            .collect();
        reprojector.reproject_each(&corrected_jobs, |f, r| write_frame(&corrected, f, r, true))?;
        let with_depth = self.params.original_depth;
        reprojector.reproject_each(&original_jobs, |f, r| write_frame(&orig, f, r, with_depth))?;

        // Release frame images, corrected frame_data, intrinsics, frame log.
        let log = frame_log(&list, &poses, &low_score, &quality, &registration)?;
        for (f, pose) in &poses.frames {
            let src = ctx.upstream_file(&self.deps.frames, &left_frame(seq, *f))?;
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
        write_intrinsics_yaml(&corrected.intrinsics(), &intrinsics, &calib.left_distortion)?;
        log.write(&corrected.frame_log())?;
        let overlays = self.write_overlays(ctx, &poses, &out)?;
        self.note_provenance(ctx, &poses, &kinematic, &overlays);
        Ok(())
    }
}

impl ReprojectAction {
    /// The photometric score of every registered frame's corrected and
    /// original label (the keyframe image warped through the label's depth
    /// and pose into the frame, compared by local ZNCC).
    fn score_labels(
        &self,
        ctx: &TaskContext,
        list: &FrameList,
        kf_xyz: &XyzImage,
        poses: &MetricPoses,
        kinematic: &BTreeMap<FrameIndex, FrameData>,
        k: &PinholeIntrinsics,
    ) -> anyhow::Result<BTreeMap<FrameIndex, LabelQuality>> {
        let kf_image = read_rgb_png(&ctx.input_path(&self.keyframe_image)?)?;
        let Some(scorer) = LabelScorer::new(&kf_image, kf_xyz, &self.params.score) else {
            return Ok(BTreeMap::new());
        };
        let frames: Vec<(FrameIndex, std::path::PathBuf)> = poses
            .frames
            .keys()
            .filter(|f| list.frames.contains(f))
            .map(|f| {
                Ok((
                    *f,
                    ctx.upstream_file(&self.deps.frames, &left_frame(&self.seq, *f))?,
                ))
            })
            .collect::<anyhow::Result<_>>()?;
        use rayon::prelude::*;
        let scored: Vec<(FrameIndex, LabelQuality)> = frames
            .par_iter()
            .map(|(f, path)| {
                let img = read_rgb_png(path)?;
                let score = |pose: Option<&Rigid3>| {
                    pose.and_then(|p| scorer.score(&img, p, k))
                        .map(|s| (s.zncc * 1e4).round() / 1e4)
                };
                let q = LabelQuality {
                    corrected: score(poses.frames.get(f).map(|p| &p.frame_from_kf)),
                    original: score(kinematic.get(f).map(|d| &d.frame_from_kf)),
                };
                Ok((*f, q))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(scored.into_iter().collect())
    }

    fn write_overlays(
        &self,
        ctx: &TaskContext,
        poses: &MetricPoses,
        out: &std::path::Path,
    ) -> anyhow::Result<Vec<FrameIndex>> {
        let frames: Vec<FrameIndex> = poses.frames.keys().copied().collect();
        let n = (self.params.overlays as usize).min(frames.len());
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
        let corrected = ReleasePaths::new(&out.join(self.seq.rel_dir()));
        let orig = ReleasePaths::new(&out.join(self.seq.rel_dir()).join("original"));
        for f in picks {
            let rgb =
                read_rgb_png(&ctx.upstream_file(&self.deps.frames, &left_frame(&self.seq, f))?)?;
            let read = |p: std::path::PathBuf| -> anyhow::Result<DepthMap> {
                Ok(crate::domain::raster_io::read_depth_exr(&p)?)
            };
            // Without `original/depth/`, its Z channel is the same map.
            let kin = if self.params.original_depth {
                read(orig.depth(f))
            } else {
                crate::domain::raster_io::read_xyz_tiff(&orig.scene_points(f))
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
            if let Some(img) = kinematic_vs_corrected(&rgb, &kin, &cor, &OverlayParams::default())?
            {
                let p = out.join(overlay_path(&self.seq, f));
                std::fs::create_dir_all(p.parent().context("dir")?)?;
                write_rgb_png(&p, &img)?;
                written.push(f);
            }
        }
        Ok(written)
    }

    /// Narrows every output's provenance to exactly the inputs it was made
    /// from (its record then leads on to theirs: the poses to the COLMAP
    /// model, the frames to the video).
    fn note_provenance(
        &self,
        ctx: &mut TaskContext,
        poses: &MetricPoses,
        kinematic: &BTreeMap<FrameIndex, FrameData>,
        overlays: &[FrameIndex],
    ) {
        let seq = &self.seq;
        let frames_list = UsedRef::Upstream(self.deps.frames.clone(), frames_json(seq));
        let poses_ref = UsedRef::Upstream(self.deps.scale.clone(), poses_json(seq));
        let keyframe_depth = UsedRef::Input(self.depth.clone());
        let calibration = UsedRef::Input(self.calibration.clone());
        let frame_image =
            |f: FrameIndex| UsedRef::Upstream(self.deps.frames.clone(), left_frame(seq, f));
        let kinematic_pose = |f: FrameIndex| UsedRef::Input(self.frame_data_input(f));
        // The pinhole the depth is projected with: M1 of the calibration at
        // the frames' size, or COLMAP's camera (kept in poses.json).
        let pinhole = match self.params.intrinsics {
            IntrinsicsSource::Calibration => vec![calibration.clone(), frames_list.clone()],
            IntrinsicsSource::Colmap => vec![poses_ref.clone()],
        };
        let mut corrected = vec![keyframe_depth.clone(), poses_ref.clone()];
        corrected.extend(pinhole.iter().cloned());
        let original = |f: FrameIndex| -> Vec<UsedRef> {
            let mut used = vec![keyframe_depth.clone(), kinematic_pose(f)];
            used.extend(pinhole.iter().cloned());
            used
        };
        let mut notes: Vec<(String, Vec<UsedRef>)> = Vec::new();
        for &f in poses.frames.keys() {
            notes.push((depth_path(seq, f), corrected.clone()));
            notes.push((scene_points_path(seq, f), corrected.clone()));
            notes.push((rgb_frame_path(seq, f), vec![frame_image(f)]));
            notes.push((
                path_str(release(seq).frame_data(f)),
                vec![poses_ref.clone(), kinematic_pose(f)],
            ));
        }
        for &f in kinematic.keys() {
            if self.params.original_depth {
                notes.push((original_depth_path(seq, f), original(f)));
            }
            notes.push((original_scene_points_path(seq, f), original(f)));
        }
        for &f in overlays {
            let mut used = vec![frame_image(f)];
            used.extend(corrected.iter().cloned());
            used.extend(original(f));
            notes.push((overlay_path(seq, f), used));
        }
        let mut intrinsics = pinhole.clone();
        intrinsics.push(calibration.clone()); // D1
        notes.push((intrinsics_path(seq), intrinsics));
        // The frame log also holds the label scores: the keyframe image
        // warped through both labels into every registered frame.
        let mut log_uses = vec![
            frames_list.clone(),
            UsedRef::Upstream(self.deps.colmap.clone(), registration_json(seq)),
            poses_ref.clone(),
            keyframe_depth.clone(),
            UsedRef::Input(self.keyframe_image.clone()),
        ];
        log_uses.extend(pinhole.iter().cloned());
        for &f in poses.frames.keys() {
            log_uses.push(frame_image(f));
            log_uses.push(kinematic_pose(f));
        }
        notes.push((frame_log_path(seq), log_uses));
        for (out, used) in notes {
            ctx.note_uses(&out, used);
        }
    }
}

/// The refusal when the corrected labels score worse than the kinematic
/// ones (median over the frames scored both ways), with the figures.
fn worse_than_kinematic(
    seq: &SequenceId,
    q: &BTreeMap<FrameIndex, LabelQuality>,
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
            label_quality_path(seq)
        )
    })
}

/// Where a refused sequence's label scores are published (the evidence).
pub fn label_quality_path(seq: &SequenceId) -> String {
    stage_dir(seq, "label_quality.json")
}

pub fn overlay_path(seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("overlays/overlay{}.png", f.padded()))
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
        let seq = SequenceId::new(2, 1);
        let r = worse_than_kinematic(&seq, &q(&[(0.5, 0.9), (0.6, 0.8), (0.95, 0.7)]))
            .expect("refused");
        assert!(r.contains("median label score 0.6000 vs 0.8000"), "{r}");
        assert!(r.contains("worse on 2 of 3 frames"), "{r}");
        assert!(r.contains("dataset_2/keyframe_1/label_quality.json"), "{r}");
        // Better, or equal: published.
        assert!(worse_than_kinematic(&seq, &q(&[(0.97, 0.3), (0.96, 0.2)])).is_none());
        assert!(worse_than_kinematic(&seq, &q(&[(0.8, 0.8)])).is_none());
        // Nothing scored both ways: no evidence either way.
        let none = BTreeMap::from([(
            FrameIndex(0),
            LabelQuality {
                corrected: Some(0.1),
                original: None,
            },
        )]);
        assert!(worse_than_kinematic(&seq, &none).is_none());
    }
}
