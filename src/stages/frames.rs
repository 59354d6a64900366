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

use super::common::{PlanFailure, RelSource, log_path, params_json, write_json};
use super::{PlanContext, StageKind, kinds};
use crate::domain::core::paths::rel;
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::dataset::layout::{Located, stage_dir};
use crate::domain::frames;
use crate::engine::config::StageDecl;
use crate::engine::task::{Action, TaskContext, TaskSpec};

pub struct FramesStage;

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesParams {}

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
        // 2: PNGs written with `-pred mixed` (smaller, the same pixels).
        2
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let root = ctx.dataset_root();
        let mut tasks = Vec::new();
        for seq in ctx.sequences() {
            let params: FramesParams = ctx.params(decl, Some(seq))?;
            let key = params_json(&params)?;
            let task = |action: Arc<dyn Action>| -> anyhow::Result<TaskSpec> {
                let mut t = ctx.task(decl, self.version(), Some(seq), key.clone(), action);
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
        let size = image::image_dimensions(ctx.input_path(&self.left_image)?)
            .with_context(|| format!("reading the size of {}", self.left_image))?;
        let video = self.video.as_ref().map(|v| ctx.input_path(v)).transpose()?;
        let frame_data = (self.frame_data.as_ref().map(|s| s.resolve(ctx))).transpose()?;
        let eye = |e: &str| {
            ctx.out_dir()
                .join(stage_dir(&self.seq, &format!("frames/{e}")))
        };
        let (left, right) = (eye("left"), eye("right"));
        let video = video.as_deref().map(|v| (v, frame_data));
        let log = log_path(kinds::FRAMES, &self.seq);
        let list = frames::run(size, video, &left, &right, |cmd| ctx.run_command(cmd, &log))?;
        write_json(ctx, &frames_json(&self.seq), &list)
    }
}
