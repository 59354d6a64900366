//! The `report` stage's upstream files: per sequence, which of its tasks
//! completed and the files of theirs `domain::report` reads.

use super::colmap::registration_json;
use super::eval::{error_map_png, metrics_json};
use super::keyframe;

use super::reproject::{frame_log_path, overlay_path};
use super::scale::scale_json;
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::report::{
    Cause, EvalFiles, ReprojectFiles, SequenceSources, Upstream, UpstreamFile, frame_files,
};
use crate::engine::task::{TaskContext, TaskId};

/// One sequence's upstream tasks (`None`: the pipeline has none).
pub struct SequenceTasks {
    pub seq: SequenceId,
    pub eval: Option<TaskId>,
    pub scale: Option<TaskId>,
    pub reproject: Option<TaskId>,
    pub colmap: Option<TaskId>,
    pub keyframe: Option<TaskId>,
}

impl SequenceTasks {
    pub fn tasks(&self) -> impl Iterator<Item = &TaskId> {
        [
            &self.eval,
            &self.scale,
            &self.reproject,
            &self.colmap,
            &self.keyframe,
        ]
        .into_iter()
        .flatten()
    }

    /// What the report may read of them: a task that did not complete is
    /// listed with its cause (a refused one's evidence is not a result).
    pub fn sources(&self, ctx: &TaskContext, eval: &str) -> anyhow::Result<SequenceSources> {
        let seq = &self.seq;
        let file = |t: &TaskId, rel: String| {
            Ok(UpstreamFile {
                path: ctx.upstream_file(t, &rel)?,
                rel,
            })
        };
        let frames = |t: &TaskId, path: &dyn Fn(FrameIndex) -> String| {
            let found = frame_files(ctx.upstream(t)?.keys(), path).into_iter();
            found
                .map(|(f, rel)| Ok((f, file(t, rel)?)))
                .collect::<anyhow::Result<_>>()
        };
        let upstream = |task: &Option<TaskId>| match task {
            None => Upstream::Absent,
            Some(t) => ctx
                .incomplete()
                .get(t)
                .map_or(Upstream::Done(t.clone()), |i| {
                    Upstream::Incomplete(Cause::of(i))
                }),
        };
        Ok(SequenceSources {
            seq: *seq,
            colmap: upstream(&self.colmap).try_map(|t| file(&t, registration_json(seq)))?,
            scale: upstream(&self.scale).try_map(|t| file(&t, scale_json(seq)))?,
            reproject: upstream(&self.reproject).try_map(|t| {
                Ok(ReprojectFiles {
                    frame_log: file(&t, frame_log_path(seq))?,
                    overlays: frames(&t, &|f| overlay_path(seq, f))?,
                })
            })?,
            eval: upstream(&self.eval).try_map(|t| {
                Ok(EvalFiles {
                    metrics: file(&t, metrics_json(eval, seq))?,
                    error_maps: frames(&t, &|f| error_map_png(eval, seq, f))?,
                })
            })?,
            keyframe: upstream(&self.keyframe)
                .try_map(|t| file(&t, keyframe::summary_path(seq)))?,
        })
    }
}
