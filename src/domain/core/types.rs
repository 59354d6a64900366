//! Small value types shared by the SCARED domain code: frame indices,
//! sequence ids and dense image grids.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A 0-based video frame index, as SCARED numbers `frame_data%06d.json`.
///
/// ffmpeg numbers its output from 1 by default; everything in scaredc keeps
/// SCARED's 0-based index (the published SCARED-C code got off by one there).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FrameIndex(pub u32);

impl FrameIndex {
    /// `%06d`, as in `frame_data000042.json`.
    pub fn padded(self) -> String {
        format!("{:06}", self.0)
    }
}

impl fmt::Display for FrameIndex {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// One SCARED sequence: `dataset_N/keyframe_M`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct SequenceId {
    pub dataset: u32,
    pub keyframe: u32,
}

impl SequenceId {
    pub fn new(dataset: u32, keyframe: u32) -> Self {
        SequenceId { dataset, keyframe }
    }

    /// The relative directory, `dataset_1/keyframe_2`.
    pub fn rel_dir(&self) -> String {
        format!("dataset_{}/keyframe_{}", self.dataset, self.keyframe)
    }

    /// The paper's short name, `1_2`.
    pub fn short(&self) -> String {
        format!("{}_{}", self.dataset, self.keyframe)
    }

    /// Parses `dataset_1/keyframe_2` or `1_2`.
    pub fn parse(s: &str) -> Option<Self> {
        let s = s.trim_end_matches('/');
        if let Some((d, k)) = s.split_once('/') {
            let d = d.strip_prefix("dataset_")?.parse().ok()?;
            let k = k.strip_prefix("keyframe_")?.parse().ok()?;
            return Some(SequenceId::new(d, k));
        }
        let (d, k) = s.split_once('_')?;
        Some(SequenceId::new(d.parse().ok()?, k.parse().ok()?))
    }
}

impl fmt::Display for SequenceId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.rel_dir())
    }
}

/// A dense row-major image of `T`.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid<T> {
    pub width: u32,
    pub height: u32,
    pub data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    pub fn filled(width: u32, height: u32, value: T) -> Self {
        Grid {
            width,
            height,
            data: vec![value; width as usize * height as usize],
        }
    }
}

impl<T> Grid<T> {
    pub fn from_vec(width: u32, height: u32, data: Vec<T>) -> Self {
        assert_eq!(
            data.len(),
            width as usize * height as usize,
            "grid size mismatch"
        );
        Grid {
            width,
            height,
            data,
        }
    }

    #[inline]
    pub fn index(&self, x: u32, y: u32) -> usize {
        y as usize * self.width as usize + x as usize
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> &T {
        &self.data[self.index(x, y)]
    }

    #[inline]
    pub fn get_mut(&mut self, x: u32, y: u32) -> &mut T {
        let i = self.index(x, y);
        &mut self.data[i]
    }

    pub fn row(&self, y: u32) -> &[T] {
        let w = self.width as usize;
        &self.data[y as usize * w..(y as usize + 1) * w]
    }
}

/// Depth (Z along the optical axis, mm). Invalid pixels are 0 in files that
/// scaredc writes; readers of SCARED's NaN convention convert.
pub type DepthMap = Grid<f32>;

/// Per-pixel XYZ in a camera frame (mm), as SCARED's `left_depth_map.tiff` and
/// `scene_points%06d.tiff`. Invalid points are NaN (keyframe depth) or all-zero
/// (scene points); use [`xyz_is_valid`].
pub type XyzImage = Grid<[f32; 3]>;

/// A point is valid when finite and not the all-zero "unknown" marker.
#[inline]
pub fn xyz_is_valid(p: &[f32; 3]) -> bool {
    p.iter().all(|c| c.is_finite()) && p[2] > 0.0
}

/// 8-bit RGB image.
pub type RgbImage = Grid<[u8; 3]>;

/// Grey image as f32 in [0, 255].
pub type GreyImage = Grid<f32>;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_id_parses_both_forms() {
        assert_eq!(
            SequenceId::parse("dataset_1/keyframe_2"),
            Some(SequenceId::new(1, 2))
        );
        assert_eq!(SequenceId::parse("7_4"), Some(SequenceId::new(7, 4)));
        assert_eq!(SequenceId::parse("dataset_x/keyframe_2"), None);
        assert_eq!(SequenceId::new(3, 5).to_string(), "dataset_3/keyframe_5");
    }

    #[test]
    fn frame_index_pads_to_six() {
        assert_eq!(FrameIndex(42).padded(), "000042");
    }

    #[test]
    fn xyz_validity() {
        assert!(xyz_is_valid(&[1.0, 2.0, 50.0]));
        assert!(!xyz_is_valid(&[0.0, 0.0, 0.0]));
        assert!(!xyz_is_valid(&[f32::NAN, 0.0, 50.0]));
    }
}
