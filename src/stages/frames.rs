//! The `frames` stage: left and right eye frames of a sequence's `rgb.mp4`,
//! extracted with real ffmpeg as `SEQ/frames/{left,right}/%06d.png`
//! (0-based, matching `frame_data%06d.json`), after checking that the video's
//! frame count equals the frame_data count.
//!
//! A sequence without a video (SCARED's keyframe 5 is often a single frame)
//! gets an empty frame list; the downstream stages then publish only its
//! keyframe.

use std::sync::Arc;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::sequence::{
    Located, PlanFailure, RelSource, log_path, params_json, rel, stage_dir, write_json,
};
use super::{PlanContext, StageKind, kinds};
use crate::domain::scared::PerFrameKind;
use crate::domain::types::{FrameIndex, SequenceId};
use crate::domain::video::{check_frame_count, extract_stereo_frames, frame_png_path, probe_video};
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskSpec};

pub struct FramesStage;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesParams {}

/// `SEQ/frames/frames.json`: what downstream stages need to know about the frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameList {
    pub width: u32,
    pub height: u32,
    pub frames: Vec<FrameIndex>,
}

/// Out-tree paths of a sequence's extracted frames.
pub fn frames_json(seq: &SequenceId) -> String {
    stage_dir(seq, "frames/frames.json")
}

pub fn left_frame(seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("frames/left/{}.png", f.padded()))
}

pub fn right_frame(seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("frames/right/{}.png", f.padded()))
}

impl StageKind for FramesStage {
    fn kind(&self) -> &'static str {
        kinds::FRAMES
    }

    fn version(&self) -> u32 {
        1
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let root = ctx.dataset_root();
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let params: FramesParams = ctx.params(decl, Some(seq))?;
            let task = |action: Arc<dyn Action>| -> anyhow::Result<TaskSpec> {
                let mut t = ctx.task(
                    decl,
                    self.version(),
                    Some(seq),
                    params_json(&params)?,
                    action,
                );
                t.tools = vec!["ffmpeg".to_string()];
                Ok(t)
            };
            let located = match Located::find(root, *seq) {
                Ok(l) => l,
                Err(e) => {
                    tasks.push(task(PlanFailure::action(e))?);
                    continue;
                }
            };
            let files = &located.files;
            let action = FramesAction {
                seq: *seq,
                video: files.video.as_ref().map(|v| rel(root, v)),
                frame_data: files.frame_data.as_ref().map(|s| RelSource::new(root, s)),
                left_image: rel(root, &files.left_image),
            };
            let mut t = task(Arc::new(action))?;
            t.inputs.push(rel(root, &files.left_image));
            t.inputs.extend(files.video.iter().map(|v| rel(root, v)));
            if let Some(src) = &files.frame_data {
                t.inputs.extend(Located::source_inputs(root, src));
            }
            t.inputs.sort();
            tasks.push(t);
        }
        Ok(tasks)
    }
}

struct FramesAction {
    seq: SequenceId,
    video: Option<String>,
    frame_data: Option<RelSource>,
    left_image: String,
}

impl Action for FramesAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let (width, height) = image::image_dimensions(ctx.input_path(&self.left_image)?)
            .with_context(|| format!("reading the size of {}", self.left_image))?;
        let mut list = FrameList {
            width,
            height,
            frames: Vec::new(),
        };
        if let Some(video_rel) = &self.video {
            let video = ctx.input_path(video_rel)?;
            let info = probe_video(&video)?;
            let source = self
                .frame_data
                .as_ref()
                .context("a video needs frame_data")?
                .resolve(ctx)?;
            let indices = source.indices(PerFrameKind::FrameData)?;
            check_frame_count(&video, info.frames(), &indices)?;
            if info.eye_size() != (width, height) {
                anyhow::bail!(
                    "{}: video eye size {}x{} differs from the keyframe image {}x{}",
                    video.display(),
                    info.eye_size().0,
                    info.eye_size().1,
                    width,
                    height
                );
            }
            let left = ctx.out_dir().join(stage_dir(&self.seq, "frames/left"));
            let right = ctx.out_dir().join(stage_dir(&self.seq, "frames/right"));
            std::fs::create_dir_all(&left)?;
            std::fs::create_dir_all(&right)?;
            let mut cmd = extract_stereo_frames(&video, &info, &left, &right);
            ctx.run_command(&mut cmd, &log_path(kinds::FRAMES, &self.seq))?;
            // ffmpeg exits 0 on a video cut short; check every frame arrived.
            for f in &indices {
                for dir in [&left, &right] {
                    let p = frame_png_path(dir, *f);
                    if !p.is_file() {
                        anyhow::bail!(
                            "{}: ffmpeg wrote no frame {} ({})",
                            video.display(),
                            f,
                            p.display()
                        );
                    }
                }
            }
            list.frames = indices;
        }
        write_json(ctx, &frames_json(&self.seq), &list)
    }
}
