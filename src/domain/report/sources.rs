//! What the `report` stage hands the release report about each sequence:
//! for every upstream stage, whether its task is absent, incomplete (with
//! the cause) or done, and then the files it published that the report
//! reads (resolved by the stage, which knows where they are).

use std::collections::BTreeMap;
use std::path::PathBuf;

use super::Cause;
use crate::domain::core::types::{FrameIndex, SequenceId};

/// One upstream task of a sequence, as the report sees it.
#[derive(Clone, Debug)]
pub enum Upstream<T> {
    /// The pipeline has no such task for the sequence.
    Absent,
    /// The task failed, was skipped or refused: its outputs are not results.
    Incomplete(Cause),
    Done(T),
}

impl<T> Upstream<T> {
    pub fn done(&self) -> Option<&T> {
        match self {
            Upstream::Done(t) => Some(t),
            _ => None,
        }
    }

    pub fn cause(&self) -> Option<&Cause> {
        match self {
            Upstream::Incomplete(c) => Some(c),
            _ => None,
        }
    }

    /// A done task's value mapped by `f` (which may fail).
    pub fn try_map<U>(self, f: impl FnOnce(T) -> anyhow::Result<U>) -> anyhow::Result<Upstream<U>> {
        Ok(match self {
            Upstream::Absent => Upstream::Absent,
            Upstream::Incomplete(c) => Upstream::Incomplete(c),
            Upstream::Done(t) => Upstream::Done(f(t)?),
        })
    }

    pub fn is_absent(&self) -> bool {
        matches!(self, Upstream::Absent)
    }
}

/// The out-tree paths among `rels` that `path` names for some frame, by
/// frame (`path` gives a frame's PNG with the index as its last digits).
pub fn frame_files<'a>(
    rels: impl IntoIterator<Item = &'a String>,
    path: impl Fn(FrameIndex) -> String,
) -> BTreeMap<FrameIndex, String> {
    let frame = |rel: &str| {
        let stem = rel.strip_suffix(".png")?;
        let digits = stem.rsplit(|c: char| !c.is_ascii_digit()).next()?;
        Some(FrameIndex(digits.parse().ok()?))
    };
    rels.into_iter()
        .filter_map(|rel| {
            frame(rel)
                .filter(|&f| path(f) == *rel)
                .map(|f| (f, rel.clone()))
        })
        .collect()
}

/// A published file: its out-tree path (shown and linked) and where to read it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UpstreamFile {
    pub rel: String,
    pub path: PathBuf,
}

/// The reprojection's frame log and the overlays it published, by frame.
#[derive(Clone, Debug)]
pub struct ReprojectFiles {
    pub frame_log: UpstreamFile,
    pub overlays: BTreeMap<FrameIndex, UpstreamFile>,
}

/// An eval task's `metrics.json` and the error maps it published, by frame.
#[derive(Clone, Debug)]
pub struct EvalFiles {
    pub metrics: UpstreamFile,
    pub error_maps: BTreeMap<FrameIndex, UpstreamFile>,
}

/// Everything the report reads of one sequence.
#[derive(Clone, Debug)]
pub struct SequenceSources {
    pub seq: SequenceId,
    /// `registration.json`.
    pub colmap: Upstream<UpstreamFile>,
    /// `scale.json`.
    pub scale: Upstream<UpstreamFile>,
    pub reproject: Upstream<ReprojectFiles>,
    pub eval: Upstream<EvalFiles>,
    /// The keyframe's `keyframe.json`.
    pub keyframe: Upstream<UpstreamFile>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_files_are_the_paths_a_frame_names() {
        let path = |f: FrameIndex| format!("s/eval/error_map_{}.png", f.padded());
        let rels = [
            "s/eval/error_map_000012.png",
            "s/eval/error_map_3.png",
            "s/eval/metrics.json",
            "s/eval/error_map_000002.png",
            "s/other/error_map_000004.png",
        ]
        .map(String::from);
        let found = frame_files(&rels, path);
        let frames: Vec<u32> = found.keys().map(|f| f.0).collect();
        assert_eq!(frames, [2, 12]);
        assert_eq!(found[&FrameIndex(12)], "s/eval/error_map_000012.png");
    }
}
