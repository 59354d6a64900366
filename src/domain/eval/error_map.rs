//! Error maps of a sequence's evaluation: for a few frames spread evenly
//! over the registered ones, |disparity error| against the original (left)
//! and the corrected (right) ground truth, side by side, in Turbo from 0
//! (blue) to `max_px` (red); the dimmed image where there is no ground
//! truth, black where there is ground truth but no prediction.

use std::collections::BTreeSet;

use crate::domain::core::luma::luma;
use crate::domain::core::types::{FrameIndex, Grid, RgbImage};
use crate::domain::eval::metrics::is_valid_pair;
use crate::domain::reproject::overlay::{OverlayError, side_by_side, turbo};

/// `n` of `frames` spread evenly, first and last included (the middle one
/// for `n = 1`).
pub fn spread(frames: &[FrameIndex], n: u32) -> BTreeSet<FrameIndex> {
    let len = frames.len();
    match (n as usize).min(len) {
        0 => BTreeSet::new(),
        1 => BTreeSet::from([frames[len / 2]]),
        k => (0..k).map(|i| frames[i * (len - 1) / (k - 1)]).collect(),
    }
}

/// The error map of one frame: the panels against the `original` and the
/// `corrected` ground-truth disparity, 2 px apart.
pub fn error_map(
    left: &RgbImage,
    pred: &Grid<f32>,
    original: &Grid<f32>,
    corrected: &Grid<f32>,
    max_px: f32,
) -> Result<RgbImage, OverlayError> {
    let a = error_panel(left, pred, original, max_px);
    let b = error_panel(left, pred, corrected, max_px);
    side_by_side(&a, &b, 2)
}

/// |pred - gt| in Turbo over `left`: dimmed image without ground truth,
/// black with ground truth but without a prediction.
fn error_panel(left: &RgbImage, pred: &Grid<f32>, gt: &Grid<f32>, max_px: f32) -> RgbImage {
    let data = left
        .data
        .iter()
        .zip(pred.data.iter().zip(&gt.data))
        .map(|(px, (&p, &g))| {
            if !(g.is_finite() && g > 0.0) {
                [(0.4 * luma(px)).round() as u8; 3]
            } else if is_valid_pair(p, g) {
                turbo((p - g).abs() / max_px)
            } else {
                [0, 0, 0]
            }
        })
        .collect();
    Grid::from_vec(left.width, left.height, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_includes_first_and_last() {
        let frames: Vec<FrameIndex> = (10..20).map(FrameIndex).collect();
        let pick = |n| {
            spread(&frames, n)
                .into_iter()
                .map(|f| f.0)
                .collect::<Vec<_>>()
        };
        assert_eq!(pick(3), [10, 14, 19]);
        assert_eq!(pick(1), [15]);
        assert_eq!(pick(0), Vec::<u32>::new());
        assert_eq!(pick(50).len(), 10);
        assert!(spread(&[], 3).is_empty());
    }

    #[test]
    fn error_panel_marks_errors_missing_truth_and_missing_prediction() {
        let left = Grid::filled(4, 1, [100u8, 100, 100]);
        let pred = Grid::from_vec(4, 1, vec![10.0, 15.0, 0.0, 10.0]);
        let gt = Grid::from_vec(4, 1, vec![10.0, 10.0, 10.0, 0.0]);
        let p = error_panel(&left, &pred, &gt, 5.0);
        assert_eq!(p.data[0], turbo(0.0));
        assert_eq!(p.data[1], turbo(1.0));
        assert_eq!(p.data[2], [0, 0, 0]);
        assert_eq!(p.data[3], [40, 40, 40]);
    }
}
