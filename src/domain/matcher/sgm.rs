//! Built-in CPU stereo matcher: semi-global matching.
//!
//! H. Hirschmüller, "Stereo Processing by Semiglobal Matching and Mutual
//! Information", IEEE TPAMI 30(2):328-341, 2008. Matching cost is the
//! Hamming distance of 9x7 census transforms (R. Zabih and J. Woodfill,
//! "Non-parametric local transforms for computing visual correspondence",
//! ECCV 1994), which is robust to the left/right exposure differences of
//! endoscopes. Costs are aggregated along 8 directions with penalties P1 (a
//! disparity change of 1) and P2 (larger jumps):
//!
//! `L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d±1) + P1, min_k L_r(p-r, k) + P2) - min_k L_r(p-r, k)`
//!
//! and summed into one `u16` volume S (no per-path volumes: 640x512x128 is
//! 42 MB of `u8` costs plus 84 MB of sums). The disparity is the
//! winner-takes-all minimum of S refined by a parabola through its
//! neighbours, kept only if the right-image disparity found from the same S
//! (Hirschmüller 2008, section 3.4) agrees within `lr_max_diff` pixels, then
//! median-filtered over valid 3x3 neighbours.
//!
//! Parallelism (rayon): census, costs, the two horizontal paths and the
//! winner selection run over rows; the six vertical and diagonal paths run in
//! a top-down and a bottom-up sweep, each row split across threads (a pixel
//! only depends on the previous row).
//!
//! Disparities are in left-image pixels, `x_left - x_right >= 0`; 0 marks an
//! invalid pixel. `scale < 1` matches downscaled images (area averaging) and
//! upsamples the disparity back to full resolution, multiplied by the
//! resolution ratio.

use crate::domain::core::numeric::parabola_vertex;
use crate::domain::core::types::{GreyImage, Grid};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parameters of [`sgm_disparity`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SgmParams {
    /// Disparities searched: 0..max_disp, in full-resolution pixels.
    pub max_disp: u32,
    /// Penalty for a disparity change of 1 between neighbours (census costs
    /// range 0..=62).
    pub p1: u16,
    /// Penalty for larger disparity changes; at least `p1`.
    pub p2: u16,
    /// Resolution at which to match, in (0, 1]: 0.5 matches half-size images.
    pub scale: f64,
    /// Left-right consistency tolerance in (matching-resolution) pixels.
    pub lr_max_diff: u32,
}

impl Default for SgmParams {
    fn default() -> Self {
        // Suits SCARED's 1280x1024 rectified pairs, whose disparities reach
        // ~200 px at 20-30 mm: matched at 640x512 with 128 disparities.
        SgmParams {
            max_disp: 256,
            p1: 10,
            p2: 120,
            scale: 0.5,
            lr_max_diff: 1,
        }
    }
}

/// Why the matcher refused its input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SgmError {
    #[error("left image is {0}x{1} but right image is {2}x{3}")]
    SizeMismatch(u32, u32, u32, u32),
    #[error("scale must be in (0, 1], got {0}")]
    BadScale(f64),
    #[error("max_disp must be in 1..={max} at this resolution, got {got}")]
    BadMaxDisp { got: u32, max: u32 },
    #[error("penalties must satisfy 1 <= p1 <= p2 <= {MAX_PENALTY}, got p1 {0} p2 {1}")]
    BadPenalties(u16, u16),
    #[error("image {0}x{1} is too small to match (needs at least 9x7)")]
    TooSmall(u32, u32),
}

/// Keeps aggregated costs far from `i16` overflow (L <= 62 + P2).
const MAX_PENALTY: u16 = 1000;
/// Padding of the path-cost buffers at d = -1 and d = D: large enough never
/// to win a `min`, small enough that adding P1 cannot overflow `i16`.
const PAD: i16 = 16384;
/// Cost of disparities that point left of the right image.
const OUT_OF_IMAGE_COST: u8 = 63;

/// Dense disparity of a rectified pair by semi-global matching.
pub fn sgm_disparity(
    left: &GreyImage,
    right: &GreyImage,
    params: &SgmParams,
) -> Result<Grid<f32>, SgmError> {
    if (left.width, left.height) != (right.width, right.height) {
        return Err(SgmError::SizeMismatch(
            left.width,
            left.height,
            right.width,
            right.height,
        ));
    }
    if !(params.scale > 0.0 && params.scale <= 1.0) {
        return Err(SgmError::BadScale(params.scale));
    }
    if params.p1 == 0 || params.p1 > params.p2 || params.p2 > MAX_PENALTY {
        return Err(SgmError::BadPenalties(params.p1, params.p2));
    }
    if params.scale == 1.0 {
        return match_pair(left, right, params.max_disp, params);
    }
    let w = ((left.width as f64 * params.scale).round() as u32).max(1);
    let h = ((left.height as f64 * params.scale).round() as u32).max(1);
    let ratio = left.width as f64 / w as f64;
    let max_disp = (params.max_disp as f64 / ratio).ceil() as u32;
    let small = match_pair(
        &resize_area(left, w, h),
        &resize_area(right, w, h),
        max_disp,
        params,
    )?;
    Ok(upsample_disparity(&small, left.width, left.height))
}

fn match_pair(
    left: &GreyImage,
    right: &GreyImage,
    max_disp: u32,
    params: &SgmParams,
) -> Result<Grid<f32>, SgmError> {
    let (w, h) = (left.width as usize, left.height as usize);
    if w < 9 || h < 7 {
        return Err(SgmError::TooSmall(left.width, left.height));
    }
    if max_disp == 0 || max_disp > left.width {
        return Err(SgmError::BadMaxDisp {
            got: max_disp,
            max: left.width,
        });
    }
    let nd = max_disp as usize;
    let cost = cost_volume(&census_9x7(left), &census_9x7(right), w, h, nd);
    let sum = aggregate(&cost, w, h, nd, params.p1 as i16, params.p2 as i16);
    drop(cost);
    let raw = select_disparity(&sum, w, h, nd, params.lr_max_diff);
    Ok(median_3x3_valid(&Grid::from_vec(
        left.width,
        left.height,
        raw,
    )))
}

/// Runs `f` compiled for AVX2 + POPCNT when the CPU has them (the default
/// x86-64 target has only SSE2 and no popcount instruction; the hot loops
/// here auto-vectorise over disparities). `f` and the kernels it calls must
/// be `#[inline(always)]`-reachable for the features to apply to them.
#[inline(always)]
fn with_simd<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,popcnt")]
        fn run<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("popcnt") {
            // SAFETY: the features `run` is compiled for were just detected.
            return unsafe { run(f) };
        }
    }
    f()
}

/// 9x7 census: bit set where the neighbour is darker than the centre
/// (62 bits; borders replicate).
fn census_9x7(img: &GreyImage) -> Vec<u64> {
    const RX: usize = 4;
    const RY: usize = 3;
    let (w, h) = (img.width as usize, img.height as usize);
    // Replicate-padded copy, so the inner loops need no clamping.
    let pw = w + 2 * RX;
    let padded: Vec<f32> = (0..h + 2 * RY)
        .flat_map(|py| {
            let row = img.row((py.saturating_sub(RY)).min(h - 1) as u32);
            (0..pw).map(move |px| row[px.saturating_sub(RX).min(w - 1)])
        })
        .collect();
    let mut out = vec![0u64; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let window = &padded[y * pw..(y + 2 * RY + 1) * pw];
        for (x, bits) in row.iter_mut().enumerate() {
            let c = window[RY * pw + x + RX];
            let mut b = 0u64;
            for (dy, r) in window.chunks_exact(pw).enumerate() {
                for (dx, &v) in r[x..x + 2 * RX + 1].iter().enumerate() {
                    if dy != RY || dx != RX {
                        b = (b << 1) | (v < c) as u64;
                    }
                }
            }
            *bits = b;
        }
    });
    out
}

/// `C[(y w + x) D + d]` = Hamming distance of left census at x and right
/// census at x - d.
fn cost_volume(cl: &[u64], cr: &[u64], w: usize, h: usize, nd: usize) -> Vec<u8> {
    let mut cost = vec![OUT_OF_IMAGE_COST; w * h * nd];
    cost.par_chunks_mut(w * nd)
        .enumerate()
        .for_each(|(y, row)| {
            let (l, r) = (&cl[y * w..(y + 1) * w], &cr[y * w..(y + 1) * w]);
            with_simd(|| {
                for (x, c) in row.chunks_exact_mut(nd).enumerate() {
                    let lx = l[x];
                    for (d, c) in c.iter_mut().enumerate().take(x + 1) {
                        *c = (lx ^ r[x - d]).count_ones() as u8;
                    }
                }
            })
        });
    cost
}

/// One step of the path recurrence. `prev` and `out` have `nd + 2` entries
/// with `PAD` at both ends; returns min_d of the new costs.
#[inline(always)]
fn path_step(cost: &[u8], prev: &[i16], prev_min: i16, out: &mut [i16], p1: i16, p2: i16) -> i16 {
    let nd = cost.len();
    let (prev, out) = (&prev[..nd + 2], &mut out[1..nd + 1]);
    let jump = prev_min + p2;
    let mut m = i16::MAX;
    for d in 0..nd {
        let best = prev[d + 1]
            .min(prev[d] + p1)
            .min(prev[d + 2] + p1)
            .min(jump);
        let l = cost[d] as i16 + best - prev_min;
        out[d] = l;
        m = m.min(l);
    }
    m
}

#[inline(always)]
fn accumulate(sum: &mut [u16], l: &[i16]) {
    for (s, &v) in sum.iter_mut().zip(&l[1..]) {
        *s += v as u16;
    }
}

/// `count` path-cost buffers of `nd + 2` entries, zero inside (the cost of
/// a path's start) and `PAD` at both ends.
fn padded_zeros(nd: usize, count: usize) -> Vec<i16> {
    let mut v = vec![0i16; (nd + 2) * count];
    for b in v.chunks_exact_mut(nd + 2) {
        b[0] = PAD;
        b[nd + 1] = PAD;
    }
    v
}

/// The left-to-right and right-to-left paths along one row's costs, added
/// into the row's sums. Both run in the same loop: each path is a serial
/// dependency chain, and two independent chains keep the CPU busy.
#[inline(always)]
fn horizontal_paths(c: &[u8], s: &mut [u16], nd: usize, p1: i16, p2: i16) {
    let w = c.len() / nd;
    let mut bufs = padded_zeros(nd, 4);
    let (fwd, bwd) = bufs.split_at_mut(2 * (nd + 2));
    let (mut fa, mut fb) = fwd.split_at_mut(nd + 2);
    let (mut ba, mut bb) = bwd.split_at_mut(nd + 2);
    let (mut fmin, mut bmin) = (0, 0);
    for i in 0..w {
        let (xf, xb) = (i, w - 1 - i);
        fmin = path_step(&c[xf * nd..(xf + 1) * nd], fa, fmin, fb, p1, p2);
        bmin = path_step(&c[xb * nd..(xb + 1) * nd], ba, bmin, bb, p1, p2);
        accumulate(&mut s[xf * nd..(xf + 1) * nd], fb);
        accumulate(&mut s[xb * nd..(xb + 1) * nd], bb);
        std::mem::swap(&mut fa, &mut fb);
        std::mem::swap(&mut ba, &mut bb);
    }
}

/// Sum of the 8 path costs.
fn aggregate(cost: &[u8], w: usize, h: usize, nd: usize, p1: i16, p2: i16) -> Vec<u16> {
    let mut sum = vec![0u16; w * h * nd];
    // Left-to-right and right-to-left, rows independent.
    sum.par_chunks_mut(w * nd)
        .zip(cost.par_chunks(w * nd))
        .for_each(|(s, c)| {
            // Zero already, but written before the first `+=` reads it: a
            // large `vec![0; n]` is fresh pages, and a page read first maps
            // the shared zero page, so the first add to it is a
            // copy-on-write fault with a TLB shootdown to every thread. At
            // 640x512x128 (84 MB of sums) that was about an eighth of the
            // eval stage's CPU time (perf: `ptep_clear_flush`).
            s.fill(0);
            with_simd(|| horizontal_paths(c, s, nd, p1, p2))
        });
    // Down (rows in order) and up: vertical and both diagonals.
    vertical_sweep(cost, &mut sum, w, h, nd, p1, p2, false);
    vertical_sweep(cost, &mut sum, w, h, nd, p1, p2, true);
    sum
}

/// The three paths entering each row from the previous row (straight, from
/// the left diagonal, from the right diagonal), swept down or up.
#[allow(clippy::too_many_arguments)]
fn vertical_sweep(
    cost: &[u8],
    sum: &mut [u16],
    w: usize,
    h: usize,
    nd: usize,
    p1: i16,
    p2: i16,
    upward: bool,
) {
    const CHUNK: usize = 32;
    let stride = nd + 2;
    let start = padded_zeros(nd, 1);
    // Per pixel: 3 paths x (nd + 2) costs, and 3 minima.
    let mut prev = padded_zeros(nd, w * 3);
    let mut prev_min = vec![0i16; w * 3];
    let mut cur = prev.clone();
    let mut cur_min = prev_min.clone();
    for (i, y) in (0..h).map(|i| if upward { (i, h - 1 - i) } else { (i, i) }) {
        let c_row = &cost[y * w * nd..(y + 1) * w * nd];
        let s_row = &mut sum[y * w * nd..(y + 1) * w * nd];
        let (prev_ref, prev_min_ref) = (&prev, &prev_min);
        cur.par_chunks_mut(CHUNK * 3 * stride)
            .zip(cur_min.par_chunks_mut(CHUNK * 3))
            .zip(s_row.par_chunks_mut(CHUNK * nd))
            .enumerate()
            .for_each(|(chunk, ((cur, cur_min), s))| {
                with_simd(|| {
                    for k in 0..cur_min.len() / 3 {
                        let x = chunk * CHUNK + k;
                        let c = &c_row[x * nd..(x + 1) * nd];
                        for (path, dx) in [0i64, -1, 1].into_iter().enumerate() {
                            let px = x as i64 + dx;
                            let (p, pm) = if i == 0 || px < 0 || px >= w as i64 {
                                (&start[..], 0)
                            } else {
                                let j = px as usize * 3 + path;
                                (&prev_ref[j * stride..(j + 1) * stride], prev_min_ref[j])
                            };
                            let out =
                                &mut cur[(k * 3 + path) * stride..(k * 3 + path + 1) * stride];
                            cur_min[k * 3 + path] = path_step(c, p, pm, out, p1, p2);
                            accumulate(&mut s[k * nd..(k + 1) * nd], out);
                        }
                    }
                })
            });
        std::mem::swap(&mut prev, &mut cur);
        std::mem::swap(&mut prev_min, &mut cur_min);
    }
}

/// Winner-takes-all with parabola refinement and the left-right check
/// against the right-image disparity `argmin_d S(x_r + d, d)`, both found in
/// one pass over each row of S (ties go to the smaller disparity).
fn select_disparity(sum: &[u16], w: usize, h: usize, nd: usize, lr_max_diff: u32) -> Vec<f32> {
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w)
        .zip(sum.par_chunks(w * nd))
        .for_each(|(out, s)| {
            // (cost, disparity) of the best match of each right-image pixel.
            let mut right = vec![(u16::MAX, 0usize); w];
            let mut left = vec![0usize; w];
            for (x, l) in left.iter_mut().enumerate() {
                let dmax = (nd - 1).min(x);
                let (mut best, mut bd) = (u16::MAX, 0);
                for (d, &v) in s[x * nd..x * nd + dmax + 1].iter().enumerate() {
                    if v < best {
                        (best, bd) = (v, d);
                    }
                    let r = &mut right[x - d];
                    if v < r.0 {
                        *r = (v, d);
                    }
                }
                *l = bd;
            }
            for (x, (o, &d)) in out.iter_mut().zip(&left).enumerate() {
                if d == 0 || right[x - d].1.abs_diff(d) > lr_max_diff as usize {
                    continue;
                }
                let at = |d: usize| s[x * nd + d] as f64;
                let frac = if d < (nd - 1).min(x) {
                    parabola_vertex(at(d - 1), at(d), at(d + 1))
                } else {
                    0.0
                };
                *o = d as f32 + frac as f32;
            }
        });
    out
}

/// Median of 9 values by the 19 compare-exchange network of A. Paeth
/// ("Median finding on a 3x3 grid", Graphics Gems, 1990): branch-free, so
/// it does not stall on noisy disparities as a sort does.
#[inline]
fn median9(mut p: [f32; 9]) -> f32 {
    let mut op = |a: usize, b: usize| {
        let (lo, hi) = (p[a].min(p[b]), p[a].max(p[b]));
        p[a] = lo;
        p[b] = hi;
    };
    #[rustfmt::skip]
    let network = [
        (1, 2), (4, 5), (7, 8), (0, 1), (3, 4), (6, 7), (1, 2), (4, 5), (7, 8), (0, 3),
        (5, 8), (4, 7), (3, 6), (1, 4), (2, 5), (4, 7), (4, 2), (6, 4), (4, 2),
    ];
    for (a, b) in network {
        op(a, b);
    }
    p[4]
}

/// 3x3 median over the valid (non-zero) neighbours of each valid pixel;
/// removes isolated outliers without filling holes.
fn median_3x3_valid(disp: &Grid<f32>) -> Grid<f32> {
    let (w, h) = (disp.width as usize, disp.height as usize);
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (y0, y1) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for (x, o) in row.iter_mut().enumerate() {
            if disp.data[y * w + x] <= 0.0 {
                continue;
            }
            let mut v = [0f32; 9];
            let mut n = 0;
            for r in (y0..=y1).map(|yy| disp.row(yy as u32)) {
                for &d in &r[x.saturating_sub(1)..(x + 2).min(w)] {
                    v[n] = d;
                    n += (d > 0.0) as usize;
                }
            }
            *o = if n == 9 {
                median9(v)
            } else {
                v[..n].sort_unstable_by(f32::total_cmp);
                v[n / 2]
            };
        }
    });
    Grid::from_vec(disp.width, disp.height, out)
}

/// Per destination pixel, the (source index, weight) pairs of an area
/// (box) resampling of `src` samples onto `dst` samples along one axis.
fn area_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let step = src as f64 / dst as f64;
    (0..dst)
        .map(|i| {
            let (a, b) = (i as f64 * step, (i + 1) as f64 * step);
            let mut ws: Vec<(usize, f32)> = (a.floor() as usize..(b.ceil() as usize).min(src))
                .map(|j| (j, ((b.min(j as f64 + 1.0) - a.max(j as f64)) / step) as f32))
                .filter(|&(_, w)| w > 0.0)
                .collect();
            if ws.is_empty() {
                ws.push((a.floor() as usize, 1.0));
            }
            ws
        })
        .collect()
}

/// Area-averaging resize (OpenCV's INTER_AREA for shrinking): each output
/// pixel is the mean of the input area it covers, so downscaled images do
/// not alias.
pub(crate) fn resize_area(img: &GreyImage, new_w: u32, new_h: u32) -> GreyImage {
    let wx = area_weights(img.width as usize, new_w as usize);
    let wy = area_weights(img.height as usize, new_h as usize);
    let horiz: Vec<f32> = (0..img.height)
        .into_par_iter()
        .flat_map_iter(|y| {
            let row = img.row(y);
            wx.iter()
                .map(move |ws| ws.iter().map(|&(j, w)| row[j] * w).sum::<f32>())
                .collect::<Vec<_>>()
        })
        .collect();
    let nw = new_w as usize;
    let mut out = vec![0f32; nw * new_h as usize];
    out.par_chunks_mut(nw).zip(&wy).for_each(|(row, ws)| {
        for (x, o) in row.iter_mut().enumerate() {
            *o = ws.iter().map(|&(j, w)| horiz[j * nw + x] * w).sum();
        }
    });
    Grid::from_vec(new_w, new_h, out)
}

/// Bilinear upsampling of a low-resolution disparity to `w` x `h` over valid
/// neighbours (weights renormalised), invalid where the nearest
/// low-resolution pixel is invalid; values multiplied by the width ratio.
fn upsample_disparity(small: &Grid<f32>, w: u32, h: u32) -> Grid<f32> {
    let (sw, sh) = (small.width as f64, small.height as f64);
    let (rx, ry) = (sw / w as f64, sh / h as f64);
    let gain = (w as f64 / sw) as f32;
    let at = |x: i64, y: i64| {
        *small.get(
            x.clamp(0, sw as i64 - 1) as u32,
            y.clamp(0, sh as i64 - 1) as u32,
        )
    };
    let mut out = vec![0f32; w as usize * h as usize];
    out.par_chunks_mut(w as usize)
        .enumerate()
        .for_each(|(y, row)| {
            // Pixel centres: u_small = (u + 0.5) r - 0.5.
            let ys = (y as f64 + 0.5) * ry - 0.5;
            for (x, o) in row.iter_mut().enumerate() {
                let xs = (x as f64 + 0.5) * rx - 0.5;
                if at(xs.round() as i64, ys.round() as i64) <= 0.0 {
                    continue;
                }
                let (x0, y0) = (xs.floor(), ys.floor());
                let (ax, ay) = (xs - x0, ys - y0);
                let (x0, y0) = (x0 as i64, y0 as i64);
                let mut acc = 0.0;
                let mut wsum = 0.0;
                for (dx, dy, wgt) in [
                    (0, 0, (1.0 - ax) * (1.0 - ay)),
                    (1, 0, ax * (1.0 - ay)),
                    (0, 1, (1.0 - ax) * ay),
                    (1, 1, ax * ay),
                ] {
                    let d = at(x0 + dx, y0 + dy);
                    if d > 0.0 && wgt > 0.0 {
                        acc += d as f64 * wgt;
                        wsum += wgt;
                    }
                }
                *o = (acc / wsum) as f32 * gain;
            }
        });
    Grid::from_vec(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::test_support::plane_pair;

    #[test]
    fn census_bits_mark_darker_neighbours() {
        let mut img = Grid::filled(9, 7, 10f32);
        *img.get_mut(0, 0) = 0.0; // top-left neighbour of the centre (4, 3): first bit.
        *img.get_mut(8, 6) = 0.0; // bottom-right: last bit.
        let c = census_9x7(&img)[3 * 9 + 4];
        assert_eq!(c, (1u64 << 61) | 1);
        assert_eq!(census_9x7(&Grid::filled(9, 7, 5f32))[3 * 9 + 4], 0);
    }

    #[test]
    fn path_step_applies_penalties() {
        // prev costs [0, 5, 9] (padded), min 0; P1 2, P2 4.
        let prev = [PAD, 0, 5, 9, PAD];
        let mut out = [PAD; 5];
        let m = path_step(&[1, 1, 1], &prev, 0, &mut out, 2, 4);
        // d0: min(0) = 0 -> 1; d1: min(5, 0+2, 9+2, 4) = 2 -> 3; d2: min(9, 5+2, 4) = 4 -> 5.
        assert_eq!(&out[1..4], &[1, 3, 5]);
        assert_eq!(m, 1);
        assert_eq!((out[0], out[4]), (PAD, PAD));
    }

    #[test]
    fn median9_matches_sorting() {
        let mut s = 12345u32;
        for _ in 0..1000 {
            let v: [f32; 9] = std::array::from_fn(|_| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                (s >> 24) as f32
            });
            let mut sorted = v;
            sorted.sort_by(f32::total_cmp);
            assert_eq!(median9(v), sorted[4], "{v:?}");
        }
    }

    #[test]
    fn median_filter_ignores_invalid_neighbours() {
        let mut d = Grid::filled(5, 5, 10f32);
        *d.get_mut(2, 2) = 50.0; // outlier among valid neighbours
        *d.get_mut(0, 0) = 0.0; // hole stays a hole
        *d.get_mut(4, 0) = 30.0;
        let m = median_3x3_valid(&d);
        assert_eq!(*m.get(2, 2), 10.0);
        assert_eq!(*m.get(0, 0), 0.0);
        // Corner (4, 0): valid neighbours 30, 10, 10, 10 -> upper median 10.
        assert_eq!(*m.get(4, 0), 10.0);
    }

    #[test]
    fn area_resize_averages_blocks() {
        let img = Grid::from_vec(4, 2, vec![0f32, 2.0, 4.0, 6.0, 2.0, 4.0, 6.0, 8.0]);
        let half = resize_area(&img, 2, 1);
        assert_eq!(half.data, vec![2.0, 6.0]);
        let third = resize_area(&Grid::from_vec(3, 1, vec![0f32, 3.0, 6.0]), 2, 1);
        // Output pixel 0 covers [0, 1.5): (0 + 0.5 * 3) / 1.5 = 1.
        assert!((third.data[0] - 1.0).abs() < 1e-6 && (third.data[1] - 5.0).abs() < 1e-6);
    }

    #[test]
    fn upsampling_scales_values_and_keeps_holes() {
        let small = Grid::from_vec(2, 1, vec![10f32, 0.0]);
        let up = upsample_disparity(&small, 4, 2);
        assert_eq!(up.data[0], 20.0);
        assert_eq!(up.data[1], 20.0, "valid-only interpolation next to a hole");
        assert_eq!(up.data[3], 0.0);
    }

    fn epe_and_bad1(
        est: &Grid<f32>,
        truth: &Grid<f32>,
        margin: u32,
        max_disp: f32,
    ) -> (f64, f64, f64) {
        let (mut n, mut sum, mut bad, mut total) = (0usize, 0f64, 0usize, 0usize);
        for y in margin..est.height - margin {
            for x in (margin + max_disp as u32)..est.width - margin {
                total += 1;
                let e = *est.get(x, y);
                if e > 0.0 {
                    let err = (e - *truth.get(x, y)).abs() as f64;
                    n += 1;
                    sum += err;
                    bad += (err > 1.0) as usize;
                }
            }
        }
        (
            sum / n as f64,
            bad as f64 / n as f64,
            n as f64 / total as f64,
        )
    }

    #[test]
    fn recovers_slanted_plane_with_subpixel_accuracy() {
        let (l, r, truth) = plane_pair(160, 120, 0.05, 0.03, 8.0);
        let params = SgmParams {
            max_disp: 32,
            scale: 1.0,
            ..Default::default()
        };
        let est = sgm_disparity(&l, &r, &params).unwrap();
        let (epe, bad1, density) = epe_and_bad1(&est, &truth, 5, 20.0);
        println!(
            "plane: EPE {epe:.3} px, bad-1 {:.2} %, density {:.1} %",
            bad1 * 100.0,
            density * 100.0
        );
        assert!(epe < 0.3, "EPE {epe}");
        assert!(bad1 < 0.02, "bad-1 {bad1}");
        assert!(density > 0.95, "density {density}");
    }

    #[test]
    fn half_scale_matching_returns_full_resolution_disparity() {
        let (l, r, truth) = plane_pair(160, 120, 0.05, 0.03, 8.0);
        let params = SgmParams {
            max_disp: 32,
            scale: 0.5,
            ..Default::default()
        };
        let est = sgm_disparity(&l, &r, &params).unwrap();
        assert_eq!((est.width, est.height), (160, 120));
        let (epe, _, density) = epe_and_bad1(&est, &truth, 6, 20.0);
        println!(
            "plane at half scale: EPE {epe:.3} px, density {:.1} %",
            density * 100.0
        );
        assert!(epe < 0.6, "EPE {epe}");
        assert!(density > 0.9, "density {density}");
    }

    #[test]
    fn rejects_bad_parameters() {
        let img = Grid::filled(20, 10, 0f32);
        let bad = |p: SgmParams| sgm_disparity(&img, &img, &p).unwrap_err();
        assert_eq!(
            bad(SgmParams {
                scale: 0.0,
                ..Default::default()
            }),
            SgmError::BadScale(0.0)
        );
        assert_eq!(
            bad(SgmParams {
                p1: 50,
                p2: 10,
                ..Default::default()
            }),
            SgmError::BadPenalties(50, 10)
        );
        assert_eq!(
            bad(SgmParams {
                max_disp: 21,
                scale: 1.0,
                ..Default::default()
            }),
            SgmError::BadMaxDisp { got: 21, max: 20 }
        );
        let other = Grid::filled(21, 10, 0f32);
        assert!(matches!(
            sgm_disparity(&img, &other, &SgmParams::default()),
            Err(SgmError::SizeMismatch(..))
        ));
    }
}
