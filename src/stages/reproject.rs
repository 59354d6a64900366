//! The `reproject` stage: the keyframe's depth pushed into every registered
//! frame through the corrected poses (the release under `SEQ/`), the original
//! labels (`SEQ/original/`: SCARED's shipped scene points, or where none ship
//! the keyframe depth through SCARED's kinematic poses, the fallback;
//! `domain::reproject::original_labels`), with overlays, or the sequence refused when a
//! paired test finds its corrected labels clearly worse (SCARED-C §2.2, last
//! paragraph; the writing is `domain::reproject::build`). Which source the
//! original labels come from is resolved at plan time (the `auto` param
//! `original_labels`, in the key and shown by `explain`), and the shipped
//! files are inputs of the task. Every registered frame's labels are also
//! compared with the frame's own stereo depth (`stereo_agreement`, issue
//! 24), relative to the keyframe pair's scan / stereo depth (so the keyframe's
//! right image is an input too), and a frame whose corrected label
//! disagrees beyond the measured bound is excluded. Every output's provenance names exactly what it was
//! made from.

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::colmap::registration_json;
use super::common::{RelSource, action_for, params_json};
use super::frames::{frames_json, left_frame, right_frame};
use super::scale::poses_json;
use super::{PlanContext, StageKind, kinds};
use crate::domain::colmap::driver::Registration;
use crate::domain::core::json::read_json;
use crate::domain::core::paths::rel;
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::dataset::layout::Located;
use crate::domain::frames::video::FrameList;
use crate::domain::reproject;
use crate::domain::reproject::build::{
    OriginalChoice, ReleaseInput, ReleaseOptions, ReleaseOutcome, ReleaseSources, ReleaseUses,
    SequenceLayout, StagingDirs,
};
use crate::domain::reproject::original_labels::{
    OriginalLabelsParam, OriginalSource, shipped_name,
};
use crate::engine::config::StageDecl;
use crate::engine::task::ResolvedParam;
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec, UsedRef};

pub struct ReprojectStage;

/// The stage's `[params]`: [`ReleaseOptions`] as they are (its fields are
/// the keys).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ReprojectStageParams(pub ReleaseOptions);

fn layout(seq: &SequenceId) -> SequenceLayout {
    SequenceLayout::new(std::path::Path::new(&seq.rel_dir()))
}

/// An out-tree path as the `String` the engine's manifests and
/// `TaskContext` take.
pub(super) fn path_str(p: std::path::PathBuf) -> String {
    p.to_string_lossy().into_owned()
}

/// The sequence's `intrinsics.yaml` in the release.
pub fn intrinsics_path(seq: &SequenceId) -> String {
    path_str(layout(seq).corrected().intrinsics())
}

pub fn depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(layout(seq).corrected().depth(f))
}

pub fn scene_points_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(layout(seq).corrected().scene_points(f))
}

pub fn rgb_frame_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(layout(seq).corrected().rgb_frame(f))
}

pub fn frame_log_path(seq: &SequenceId) -> String {
    path_str(layout(seq).corrected().frame_log())
}

pub fn original_depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(layout(seq).original().depth(f))
}

pub fn original_scene_points_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(layout(seq).original().scene_points(f))
}

/// Where a refused sequence's label scores are published (the evidence).
pub fn label_quality_path(seq: &SequenceId) -> String {
    path_str(layout(seq).label_quality())
}

pub fn overlay_path(seq: &SequenceId, f: FrameIndex) -> String {
    path_str(layout(seq).overlay(f))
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
        // 5: original/ from SCARED's shipped scene points where they exist,
        // the kinematic reprojection named as the fallback; the paired
        // bootstrap refusal, frames clearly worse than the original
        // excluded, label_quality.json always. 6: every registered frame's
        // stereo agreement in frame_log.json, disagreeing frames excluded.
        // 7: the agreement judged relative to the keyframe's scan / stereo
        // (`stereo_reference`; the keyframe's right image an input), not to
        // the rig: a v6 frame log's exclusions are not v7's.
        7
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let scale_stage = ctx.after_of_kind(decl, kinds::SCALE)?.name.clone();
        let colmap_stage = after(ctx, &scale_stage, kinds::COLMAP)?;
        let frames_stage = after(ctx, &colmap_stage, kinds::FRAMES)?;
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
            let mut resolved = std::collections::BTreeMap::new();
            let (action, inputs) = action_for(&located, |l| {
                let f = &l.files;
                let frame_data = f
                    .frame_data
                    .clone()
                    .context("a sequence with video has frame_data")?;
                let shipped = f.scene_points.as_ref().map(|s| shipped_name(root, s));
                let (source, because) =
                    OriginalSource::resolve(params.0.original_labels, shipped.as_deref());
                if params.0.original_labels == OriginalLabelsParam::Auto {
                    let value = serde_json::json!(source.name());
                    let because = because.clone();
                    resolved.insert(
                        "original_labels".to_string(),
                        ResolvedParam { value, because },
                    );
                }
                let scene_points = match (source, &f.scene_points) {
                    (OriginalSource::ShippedScenePoints, Some(s)) => Some(ShippedSource {
                        source: RelSource::new(root, s),
                        inputs: Located::source_inputs(root, s),
                        name: shipped_name(root, s),
                    }),
                    _ => None,
                };
                let action = ReprojectAction {
                    seq: *seq,
                    deps: deps.clone(),
                    depth: rel(root, &f.left_depth),
                    keyframe_image: rel(root, &f.left_image),
                    keyframe_right_image: rel(root, &f.right_image),
                    calibration: rel(root, &f.calibration),
                    frame_data: RelSource::new(root, &frame_data),
                    frame_data_inputs: Located::source_inputs(root, &frame_data),
                    scene_points,
                    original_because: because,
                    params: params.clone(),
                };
                let a = &action;
                let files = [
                    &a.depth,
                    &a.keyframe_image,
                    &a.keyframe_right_image,
                    &a.calibration,
                ]
                .into_iter();
                let shipped = a.scene_points.iter().flat_map(|s| &s.inputs);
                let inputs = files
                    .chain(&a.frame_data_inputs)
                    .chain(shipped)
                    .cloned()
                    .collect();
                Ok((action, inputs))
            });
            let key = params_json(&params)?;
            let mut t = ctx.task(decl, self.version(), Some(seq), key, action);
            t.inputs = inputs;
            t.resolved = resolved;
            t.deps = vec![deps.frames, deps.colmap, deps.scale];
            tasks.push(t);
        }
        Ok(tasks)
    }
}

/// The stage of `kind` that `stage` runs after.
fn after(ctx: &PlanContext, stage: &str, kind: &str) -> anyhow::Result<String> {
    let decl = ctx.config().stage(stage);
    let decl = decl.with_context(|| format!("{stage} stage"))?;
    Ok(ctx.after_of_kind(decl, kind)?.name.clone())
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
    /// With the left one and the scan, the stereo agreement's reference.
    keyframe_right_image: String,
    calibration: String,
    frame_data: RelSource,
    frame_data_inputs: Vec<String>,
    /// SCARED's shipped scene points, when the original labels come from them.
    scene_points: Option<ShippedSource>,
    original_because: String,
    params: ReprojectStageParams,
}

/// A sequence's shipped `data/scene_points(.tar.gz)`.
struct ShippedSource {
    source: RelSource,
    /// Its files (the archive, or every file of the directory).
    inputs: Vec<String>,
    name: String,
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

    /// What frame `f`'s shipped scene points were read from (the member
    /// file of a directory, or the archive).
    fn scene_points_input(&self, f: FrameIndex) -> String {
        let Some(s) = &self.scene_points else {
            return String::new();
        };
        let name = format!("scene_points{}.tiff", f.padded());
        s.inputs
            .iter()
            .find(|p| p.ends_with(&name))
            .or_else(|| s.inputs.first())
            .cloned()
            .unwrap_or_default()
    }

    /// Narrows every output's provenance to exactly the inputs it was made
    /// from (its record then leads on to theirs: the poses to the COLMAP
    /// model, the frames to the video).
    fn note_provenance(&self, ctx: &mut TaskContext, uses: ReleaseUses) {
        let seq = &self.seq;
        let up = |t: &TaskId, p: String| UsedRef::Upstream(t.clone(), p);
        let used = |i: &ReleaseInput| match *i {
            ReleaseInput::FrameList => up(&self.deps.frames, frames_json(seq)),
            ReleaseInput::Registration => up(&self.deps.colmap, registration_json(seq)),
            ReleaseInput::Poses => up(&self.deps.scale, poses_json(seq)),
            ReleaseInput::KeyframeDepth => UsedRef::Input(self.depth.clone()),
            ReleaseInput::KeyframeImage => UsedRef::Input(self.keyframe_image.clone()),
            ReleaseInput::KeyframeRightImage => UsedRef::Input(self.keyframe_right_image.clone()),
            ReleaseInput::Calibration => UsedRef::Input(self.calibration.clone()),
            ReleaseInput::FrameImage(f) => up(&self.deps.frames, left_frame(seq, f)),
            ReleaseInput::RightFrameImage(f) => up(&self.deps.frames, right_frame(seq, f)),
            ReleaseInput::KinematicPose(f) => UsedRef::Input(self.frame_data_input(f)),
            ReleaseInput::ShippedScenePoints(f) => UsedRef::Input(self.scene_points_input(f)),
        };
        for (out, inputs) in uses {
            ctx.note_uses(&path_str(out), inputs.iter().map(used).collect());
        }
    }
}

impl Action for ReprojectAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let seq = &self.seq;
        let list: FrameList = read_json(&ctx.upstream_file(&self.deps.frames, &frames_json(seq))?)?;
        let registration: Registration =
            read_json(&ctx.upstream_file(&self.deps.colmap, &registration_json(seq))?)?;
        let src = ReleaseSources {
            size: (list.width, list.height),
            frames: &list.frames,
            excluded: &registration.excluded,
            poses: ctx.upstream_file(&self.deps.scale, &poses_json(seq))?,
            calibration: ctx.input_path(&self.calibration)?,
            frame_data: self.frame_data.resolve(ctx)?,
            keyframe_depth: ctx.input_path(&self.depth)?,
            keyframe_image: ctx.input_path(&self.keyframe_image)?,
            keyframe_right_image: ctx.input_path(&self.keyframe_right_image)?,
            original: OriginalChoice {
                shipped: match &self.scene_points {
                    Some(s) => Some((s.source.resolve(ctx)?, s.name.clone())),
                    None => None,
                },
                because: self.original_because.clone(),
            },
        };
        let frame_image = |f| ctx.upstream_file(&self.deps.frames, &left_frame(seq, f));
        let right_image = |f| ctx.upstream_file(&self.deps.frames, &right_frame(seq, f));
        let seq_dir = std::path::PathBuf::from(seq.rel_dir());
        let params = &self.params.0;
        let cache_only = ctx.cache_only_dir();
        let staging = StagingDirs {
            published: ctx.out_dir(),
            cache_only: &cache_only,
        };
        match reproject::run(staging, &seq_dir, &src, params, frame_image, right_image)? {
            ReleaseOutcome::Refused { reason } => ctx.refuse(reason),
            ReleaseOutcome::Published { uses, .. } => self.note_provenance(ctx, uses),
        }
        Ok(())
    }
}
