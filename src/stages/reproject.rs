//! TEMPORARY stub of the lead's `reproject` stage paths (replaced on merge).

use super::sequence::stage_dir;
use crate::domain::types::{FrameIndex, SequenceId};

pub fn depth_path(seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("depth/depth{}.exr", f.padded()))
}

pub fn scene_points_path(seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("scene_points/scene_points{}.tiff", f.padded()))
}

pub fn original_scene_points_path(seq: &SequenceId, f: FrameIndex) -> String {
    stage_dir(seq, &format!("original/scene_points/scene_points{}.tiff", f.padded()))
}

pub fn frame_log_path(seq: &SequenceId) -> String {
    stage_dir(seq, "frame_log.json")
}
