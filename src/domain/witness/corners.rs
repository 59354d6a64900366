//! Corners to match: Shi-Tomasi "good features to track" (J. Shi and C.
//! Tomasi, CVPR 1994), one per cell of a regular grid.
//!
//! The Shi-Tomasi score is the smaller eigenvalue of the gradient structure
//! tensor over a window: large only where the image varies in two
//! directions, which is exactly where a window match is pinned both along
//! the epipolar line (the disparity) and across it (the vertical offset dy
//! this witness measures). Edges, whose larger eigenvalue is large but whose
//! smaller one is not, would slide along themselves and bias dy.
//!
//! One corner per grid cell, not the N strongest overall: the strongest
//! corners of an endoscopic image cluster on vessels and specular rims, and
//! a witness of the whole frame's scale and alignment needs matches spread
//! over the frame. Specular highlights are skipped (near-saturated pixels):
//! they move with the viewpoint, so their "matches" are not surface points.

use crate::domain::core::types::GreyImage;
use rayon::prelude::*;

/// Corner detection settings (see [`super::WitnessParams`] for the values
/// and why).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CornerParams {
    /// Grid cell side (px); at most one corner per cell.
    pub cell: u32,
    /// Half-size of the structure-tensor window (px).
    pub tensor_half: u32,
    /// A cell's best corner is kept when its score is at least this
    /// fraction of the image's 99th-percentile score (OpenCV's
    /// `qualityLevel` idea, against a percentile so that a few glints do not
    /// set the scale).
    pub quality: f64,
    /// Corners closer than this to the image border are skipped (px).
    pub margin: u32,
    /// Luma at or above which a pixel counts as specular (0-255).
    pub specular_luma: f32,
    /// Half-size of the neighbourhood that must be free of specular pixels.
    pub specular_half: u32,
}

/// A detected corner: integer pixel position and its Shi-Tomasi score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub x: u32,
    pub y: u32,
    pub score: f32,
}

/// Smaller eigenvalue of the structure tensor of central-difference
/// gradients, box-summed over `(2 half + 1)^2`; 0 where undefined (border).
pub fn min_eigenvalue(img: &GreyImage, half: u32) -> Vec<f32> {
    let (w, h) = (img.width as usize, img.height as usize);
    let r = half as usize;
    let mut tensor = vec![[0f32; 3]; w * h];
    tensor
        .par_chunks_mut(w)
        .enumerate()
        .skip(1)
        .take(h.saturating_sub(2))
        .for_each(|(y, out)| {
            let (up, row, down) = (
                img.row(y as u32 - 1),
                img.row(y as u32),
                img.row(y as u32 + 1),
            );
            for x in 1..w.saturating_sub(1) {
                let gx = 0.5 * (row[x + 1] - row[x - 1]);
                let gy = 0.5 * (down[x] - up[x]);
                out[x] = [gx * gx, gx * gy, gy * gy];
            }
        });
    // Box sums over (2r + 1)^2, separably: along each row, then down each
    // column of the row sums.
    let mut rows = vec![[0f32; 3]; w * h];
    rows.par_chunks_mut(w)
        .zip(tensor.par_chunks(w))
        .for_each(|(out, t)| {
            for x in r..w.saturating_sub(r) {
                let mut s = [0f32; 3];
                for v in &t[x - r..=x + r] {
                    s[0] += v[0];
                    s[1] += v[1];
                    s[2] += v[2];
                }
                out[x] = s;
            }
        });
    let mut score = vec![0f32; w * h];
    let lo = r + 1;
    score
        .par_chunks_mut(w)
        .enumerate()
        .skip(lo)
        .take(h.saturating_sub(2 * lo))
        .for_each(|(y, out)| {
            for (x, o) in out
                .iter_mut()
                .enumerate()
                .skip(lo)
                .take(w.saturating_sub(2 * lo))
            {
                let mut s = [0f32; 3];
                for yy in y - r..=y + r {
                    let v = rows[yy * w + x];
                    s[0] += v[0];
                    s[1] += v[1];
                    s[2] += v[2];
                }
                let (a, b, c) = (s[0], s[1], s[2]);
                // Smaller root of l^2 - (a + c) l + (a c - b^2).
                *o = 0.5 * (a + c - ((a - c) * (a - c) + 4.0 * b * b).sqrt());
            }
        });
    score
}

/// The best corner of each grid cell that passes the quality and specular
/// tests, sorted by (y, x).
pub fn detect_corners(img: &GreyImage, p: &CornerParams) -> Vec<Corner> {
    let (w, h) = (img.width, img.height);
    let score = min_eigenvalue(img, p.tensor_half);
    let mut positive: Vec<f32> = score.iter().copied().filter(|&s| s > 0.0).collect();
    if positive.is_empty() {
        return Vec::new();
    }
    let k = (positive.len() - 1) * 99 / 100;
    let p99 = *positive.select_nth_unstable_by(k, f32::total_cmp).1;
    let floor = (p.quality * p99 as f64) as f32;
    let margin = p.margin.max(p.tensor_half + 1);
    let cells_x = w.div_ceil(p.cell);
    let cells_y = h.div_ceil(p.cell);
    let mut corners: Vec<Corner> = (0..cells_y * cells_x)
        .into_par_iter()
        .filter_map(|c| {
            let (cx, cy) = (c % cells_x, c / cells_x);
            let xs = (cx * p.cell).max(margin)..((cx + 1) * p.cell).min(w.saturating_sub(margin));
            let ys = (cy * p.cell).max(margin)..((cy + 1) * p.cell).min(h.saturating_sub(margin));
            let mut best: Option<Corner> = None;
            for y in ys {
                for x in xs.clone() {
                    let s = score[(y * w + x) as usize];
                    if s >= floor && s > 0.0 && best.is_none_or(|b| s > b.score) {
                        best = Some(Corner { x, y, score: s });
                    }
                }
            }
            best.filter(|b| !near_specular(img, b.x, b.y, p))
        })
        .collect();
    corners.sort_by_key(|c| (c.y, c.x));
    corners
}

fn near_specular(img: &GreyImage, x: u32, y: u32, p: &CornerParams) -> bool {
    let r = p.specular_half;
    let (x0, x1) = (x.saturating_sub(r), (x + r).min(img.width - 1));
    let (y0, y1) = (y.saturating_sub(r), (y + r).min(img.height - 1));
    (y0..=y1).any(|yy| {
        img.row(yy)[x0 as usize..=x1 as usize]
            .iter()
            .any(|&v| v >= p.specular_luma)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::Grid;

    fn params() -> CornerParams {
        CornerParams {
            cell: 16,
            tensor_half: 2,
            quality: 0.05,
            margin: 4,
            specular_luma: 250.0,
            specular_half: 2,
        }
    }

    /// A checkerboard's corners are found where the squares meet, edges and
    /// flat areas are not corners, and a glint next to a corner removes it.
    #[test]
    fn corners_sit_on_checkerboard_junctions_not_on_edges() {
        let (w, h) = (64u32, 64u32);
        let mut img = Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| {
                    if ((i % w) / 16 + (i / w) / 16) % 2 == 0 {
                        40.0
                    } else {
                        200.0
                    }
                })
                .collect(),
        );
        let score = min_eigenvalue(&img, 2);
        // Junction (16, 16) versus the middle of an edge (16, 8) and a flat square.
        let at = |x: u32, y: u32| score[(y * w + x) as usize];
        assert!(
            at(16, 16) > 50.0 * at(16, 8).max(1e-3),
            "{} {}",
            at(16, 16),
            at(16, 8)
        );
        assert_eq!(at(8, 8), 0.0);
        let corners = detect_corners(&img, &params());
        assert!(!corners.is_empty());
        for c in &corners {
            // The 5x5 tensor window sees a junction from 2 px away.
            let near = |v: u32| [16, 32, 48].iter().any(|j| v.abs_diff(*j) <= 2);
            assert!(near(c.x) && near(c.y), "{c:?} is not at a junction");
        }
        assert!(
            corners
                .windows(2)
                .all(|p| (p[0].y, p[0].x) < (p[1].y, p[1].x))
        );
        let n = corners.len();
        *img.get_mut(33, 33) = 255.0;
        let without = detect_corners(&img, &params());
        assert!(without.len() < n, "{without:?}");
        assert!(
            without
                .iter()
                .all(|c| c.x.abs_diff(33) > 2 || c.y.abs_diff(33) > 2),
            "{without:?}"
        );
    }
}
