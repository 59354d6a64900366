//! Helpers shared by unit tests of several modules, in one place so that no
//! test reaches into another module's `tests`. Compiled for tests only.

use crate::domain::core::types::FrameIndex;

/// Frames `0..n`.
pub(crate) fn frame_indices(n: u32) -> Vec<FrameIndex> {
    (0..n).map(FrameIndex).collect()
}
