//! How well a rectified stereo pair is row-aligned, measured from the
//! images alone: Harris corners matched by normalised cross-correlation,
//! the median vertical offset of the matches. A check of
//! [`crate::domain::stereo::rectify`] (against a synthetic rig and against OpenCV's
//! rectification of a real SCARED frame), used only by tests: the module is
//! compiled for tests only.

use crate::domain::core::numeric::parabola_vertex;
use crate::domain::core::types::GreyImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Vertical misalignment of a rectified pair, from matched corners.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerticalOffset {
    /// Corners matched with NCC above the acceptance threshold.
    pub matches: usize,
    /// Median |y_right - y_left| in pixels (subpixel).
    pub median_abs_dy: f64,
    /// Median signed y_right - y_left in pixels.
    pub median_dy: f64,
}

/// Measures how well a rectified pair is aligned: strongest Harris corners
/// (C. Harris and M. Stephens, "A combined corner and edge detector", 1988)
/// in the left image, each matched in the right image by normalised
/// cross-correlation of a 15x15 patch over disparities 0..=max_disp and
/// vertical offsets -4..=4, refined to subpixel by a parabola through the NCC
/// peak's vertical neighbours. Corners whose best NCC is below 0.9 or whose
/// peak sits at the edge of the search window are dropped.
pub(super) fn measure_vertical_offset(
    left: &GreyImage,
    right: &GreyImage,
    max_disp: u32,
) -> VerticalOffset {
    const HALF: i32 = 7;
    const DY: i32 = 4;
    const MAX_CORNERS: usize = 600;
    let corners = harris_corners(left, (HALF + DY + 2) as u32, MAX_CORNERS);
    let (w, h) = (right.width as i32, right.height as i32);
    let mut dys: Vec<f64> = corners
        .par_iter()
        .filter_map(|&(x, y)| {
            let (x, y) = (x as i32, y as i32);
            let tpl = Template::new(left, x, y, HALF);
            let d_hi = (max_disp as i32).min(x - HALF);
            let mut scores =
                vec![[f64::NEG_INFINITY; (2 * DY + 1) as usize]; (d_hi + 1).max(0) as usize];
            let mut best = (f64::NEG_INFINITY, 0, 0);
            for d in 0..=d_hi {
                for dy in -DY..=DY {
                    if y + dy - HALF < 0 || y + dy + HALF >= h || x - d + HALF >= w {
                        continue;
                    }
                    let s = tpl.ncc(right, x - d, y + dy);
                    scores[d as usize][(dy + DY) as usize] = s;
                    if s > best.0 {
                        best = (s, d, dy);
                    }
                }
            }
            let (score, d, dy) = best;
            if score < 0.9 || dy.abs() == DY || d == 0 || d == max_disp as i32 {
                return None;
            }
            let row = &scores[d as usize];
            let (a, b, c) = (
                row[(dy + DY - 1) as usize],
                row[(dy + DY) as usize],
                row[(dy + DY + 1) as usize],
            );
            Some(dy as f64 + parabola_vertex(a, b, c))
        })
        .collect();
    let matches = dys.len();
    let median_dy = median(&mut dys);
    let mut abs: Vec<f64> = dys.iter().map(|v| v.abs()).collect();
    VerticalOffset {
        matches,
        median_abs_dy: median(&mut abs),
        median_dy,
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// A mean-subtracted square patch, correlated against image positions
/// without copying them: with a zero-mean template, NCC = sum(a b) /
/// (|a| sqrt(sum b^2 - (sum b)^2 / n)).
struct Template {
    values: Vec<f64>,
    norm: f64,
    half: i32,
}

impl Template {
    /// The caller keeps the patch inside the image.
    fn new(img: &GreyImage, cx: i32, cy: i32, half: i32) -> Template {
        let mut values = Vec::with_capacity(((2 * half + 1) * (2 * half + 1)) as usize);
        for y in cy - half..=cy + half {
            let row = img.row(y as u32);
            values.extend(
                row[(cx - half) as usize..=(cx + half) as usize]
                    .iter()
                    .map(|&v| v as f64),
            );
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        values.iter_mut().for_each(|v| *v -= mean);
        let norm = values.iter().map(|v| v * v).sum::<f64>().sqrt();
        Template { values, norm, half }
    }

    /// NCC with the patch of `img` centred at (cx, cy), inside the image.
    fn ncc(&self, img: &GreyImage, cx: i32, cy: i32) -> f64 {
        let side = (2 * self.half + 1) as usize;
        let (mut sab, mut sb, mut sbb) = (0.0, 0.0, 0.0);
        for (i, y) in (cy - self.half..=cy + self.half).enumerate() {
            let row = &img.row(y as u32)[(cx - self.half) as usize..][..side];
            for (&a, &b) in self.values[i * side..(i + 1) * side].iter().zip(row) {
                let b = b as f64;
                sab += a * b;
                sb += b;
                sbb += b * b;
            }
        }
        let var = sbb - sb * sb / self.values.len() as f64;
        let den = self.norm * var.max(0.0).sqrt();
        if den == 0.0 {
            f64::NEG_INFINITY
        } else {
            sab / den
        }
    }
}

/// Strongest Harris corners (k = 0.04, 5x5 box-summed structure tensor of
/// central-difference gradients), non-maximum suppressed in 11x11
/// neighbourhoods, at least `margin` pixels from the border, best first.
fn harris_corners(img: &GreyImage, margin: u32, max_corners: usize) -> Vec<(u32, u32)> {
    let (w, h) = (img.width as usize, img.height as usize);
    let at = |x: usize, y: usize| *img.get(x as u32, y as u32) as f64;
    let mut tensor = vec![[0f64; 3]; w * h];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let gx = 0.5 * (at(x + 1, y) - at(x - 1, y));
            let gy = 0.5 * (at(x, y + 1) - at(x, y - 1));
            tensor[y * w + x] = [gx * gx, gx * gy, gy * gy];
        }
    }
    let mut response = vec![f64::NEG_INFINITY; w * h];
    response
        .par_chunks_mut(w)
        .enumerate()
        .skip(3)
        .take(h.saturating_sub(6))
        .for_each(|(y, row)| {
            for (x, r) in row.iter_mut().enumerate().skip(3).take(w - 6) {
                let mut s = [0f64; 3];
                for yy in y - 2..=y + 2 {
                    for t in &tensor[yy * w + x - 2..=yy * w + x + 2] {
                        s[0] += t[0];
                        s[1] += t[1];
                        s[2] += t[2];
                    }
                }
                let tr = s[0] + s[2];
                *r = s[0] * s[2] - s[1] * s[1] - 0.04 * tr * tr;
            }
        });
    const NMS: usize = 5;
    let m = (margin as usize).max(NMS);
    let mut corners: Vec<(f64, u32, u32)> = Vec::new();
    for y in m..h.saturating_sub(m) {
        for x in m..w.saturating_sub(m) {
            let r = response[y * w + x];
            if r <= 0.0 {
                continue;
            }
            let is_max = (y - NMS..=y + NMS).all(|yy| {
                (x - NMS..=x + NMS).all(|xx| (xx, yy) == (x, y) || response[yy * w + xx] < r)
            });
            if is_max {
                corners.push((r, x as u32, y as u32));
            }
        }
    }
    corners.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    corners
        .into_iter()
        .take(max_corners)
        .map(|(_, x, y)| (x, y))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::Grid;

    /// The measurement itself: a known subpixel vertical shift is recovered.
    #[test]
    fn vertical_offset_measures_a_known_shift() {
        let tex = crate::domain::test_support::Texture::new(5);
        let (w, h) = (200, 160);
        let left = Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| tex.at((i % w) as f64, (i / w) as f64))
                .collect(),
        );
        // Right: shifted 12 px left and 0.3 px down (y_right = y_left + 0.3).
        let right = Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| tex.at((i % w) as f64 + 12.0, (i / w) as f64 - 0.3))
                .collect(),
        );
        let off = measure_vertical_offset(&left, &right, 32);
        assert!(off.matches >= 50, "{off:?}");
        assert!((off.median_dy - 0.3).abs() < 0.05, "{off:?}");
    }
}
