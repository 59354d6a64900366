//! Sparse matching of left corners in the right image of a rectified pair,
//! coarse to fine, with the vertical offset searched rather than assumed.
//!
//! Method: window matching by ZNCC ([`super::zncc`]) in a two-level image
//! pyramid (the coarse-to-fine strategy of B. D. Lucas and T. Kanade, IJCAI
//! 1981, and of every hierarchical stereo matcher since; box-filter
//! decimation as in P. Burt, "Fast filter transforms for image processing",
//! 1981). At the coarse level (about 320 px wide) each corner's template is
//! compared with *every* right-image position over the whole disparity
//! range and a vertical band of +-W/40: that brute-force search is what
//! lets a wrong calibration show as a measured dy of several pixels
//! instead of as "no match". A coarse match must pass three tests:
//! - score: ZNCC at least `min_score`;
//! - uniqueness: `1 - best <= uniqueness * (1 - runner_up)`, the runner-up
//!   being the best score two or more cells away (Lowe's ratio test, IJCV
//!   2004, on ZNCC costs): repetitive or featureless texture is dropped;
//! - left-right consistency (P. Fua, "A parallel stereo algorithm that
//!   produces dense depth maps and preserves image features", MVA 1993):
//!   matching the right window back into the left, over the same ranges,
//!   must return to the corner within one coarse pixel, which removes
//!   occlusions and half-occluded windows.
//!
//! A peak on the edge of the search block (at the disparity or vertical
//! limits) is dropped too: it may be a slope cut off by the limit, not a
//! maximum. The fine level (full resolution, skipped when the image is
//! already about 320 px wide) re-searches +-c px (c the coarse factor)
//! around the scaled coarse match, checks left-right again there, and
//! gives the sub-pixel disparity and dy from the joint quadratic of the
//! ZNCC peak ([`super::zncc::quadratic_vertex`]).

use super::corners::{Corner, CornerParams};
use super::refine::refine_match;
use super::zncc::{Plane, Surface, Template};
use crate::domain::core::types::{GreyImage, Grid};
use crate::domain::stereo::rectify::PixelRect;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Matching settings. [`WitnessParams::for_width`] gives the values used
/// everywhere; every length is in full-resolution pixels unless named
/// `coarse_`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WitnessParams {
    pub corners: CornerParams,
    /// Decimation factor of the coarse level (1: a single level).
    pub coarse_factor: u32,
    /// Half-size of the coarse matching window, in coarse pixels.
    pub coarse_half: i32,
    /// Half-size of the fine matching window.
    pub fine_half: i32,
    /// Disparity range searched (x_left - x_right).
    pub min_disparity: i32,
    pub max_disparity: i32,
    /// Vertical offsets searched: y_right - y_left in [-max_dy, max_dy].
    pub max_dy: i32,
    /// Least ZNCC of a match, at both levels.
    pub min_score: f32,
    /// Peak ratio on ZNCC costs (1 - score), see the module doc.
    pub uniqueness: f32,
}

impl WitnessParams {
    /// The settings for an image `width` px wide, scaled from SCARED's 1280:
    /// - coarse factor c = round(width / 320), so the exhaustive search runs
    ///   on about 320 x 256 pixels whatever the input;
    /// - coarse window 11 x 11 (44 px of a 1280 image: tissue texture is
    ///   smooth, smaller windows are ambiguous), fine window 15 x 15 (large
    ///   enough for a stable sub-pixel peak, small enough to stay on one
    ///   surface patch);
    /// - disparities -W/32 .. W/4 (-40 .. 320 px at 1280: depth down to
    ///   15 mm on SCARED's rigs, f B ~ 4,500-4,900 px mm; slightly negative
    ///   so that a calibration that shifts disparities is measured, not cut);
    /// - dy within +-W/40 (+-32 px at 1280), wider than a 1 degree rotation
    ///   about the baseline moves rows (f x 0.0175 ~ 19 px);
    /// - one Shi-Tomasi corner per W/40-px cell (40 x 32 cells), 5x5 tensor;
    ///   quality 0.01 of the 99th-percentile score (OpenCV's default
    ///   qualityLevel); no specular pixel (luma >= 250) within 2 coarse px;
    /// - ZNCC >= 0.8 and uniqueness 0.7: conventional values (0.7 is close
    ///   to Lowe's 0.75 ratio), not tuned: on the real dataset-8 pair they
    ///   keep 838 of 1,133 corners with a dy spread of 0.44 px, on the
    ///   synthetic keyframes 700-980 with 0.04 px; the match count is far
    ///   above what the medians need, and a false match that slips through
    ///   moves a median by nothing (`docs/witness.md`).
    pub fn for_width(width: u32) -> WitnessParams {
        let c = ((width as f64 / 320.0).round() as u32).max(1);
        let w = width as i32;
        WitnessParams {
            corners: CornerParams {
                cell: (width / 40).max(4),
                tensor_half: 2,
                quality: 0.01,
                margin: 0,
                specular_luma: 250.0,
                specular_half: 2 * c,
            },
            coarse_factor: c,
            coarse_half: 5,
            fine_half: 7,
            min_disparity: -w / 32,
            max_disparity: w / 4,
            max_dy: w / 40,
            min_score: 0.8,
            uniqueness: 0.7,
        }
    }
}

/// A corner matched in the right image: rectified left position, disparity
/// and vertical offset with sub-pixel precision, fine-level ZNCC.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RawMatch {
    pub x: u32,
    pub y: u32,
    /// x_left - x_right.
    pub disparity: f64,
    /// y_right - y_left.
    pub dy: f64,
    pub score: f64,
}

/// Why corners were not matched, for the summary (tuning and diagnosis).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectCounts {
    /// Outside the valid region, or a flat window.
    pub no_window: usize,
    /// Best ZNCC below `min_score`.
    pub weak: usize,
    /// Failed the uniqueness (peak ratio) test.
    pub ambiguous: usize,
    /// Peak at the edge of the search block.
    pub search_limit: usize,
    /// Failed a left-right check.
    pub left_right: usize,
    /// The sub-pixel refinement did not converge near the integer match.
    pub no_convergence: usize,
}

#[derive(Clone, Copy)]
enum Reason {
    NoWindow,
    Weak,
    Ambiguous,
    SearchLimit,
    LeftRight,
    NoConvergence,
}

impl RejectCounts {
    fn add(&mut self, r: Reason) {
        *match r {
            Reason::NoWindow => &mut self.no_window,
            Reason::Weak => &mut self.weak,
            Reason::Ambiguous => &mut self.ambiguous,
            Reason::SearchLimit => &mut self.search_limit,
            Reason::LeftRight => &mut self.left_right,
            Reason::NoConvergence => &mut self.no_convergence,
        } += 1;
    }
}

enum Outcome {
    Matched(RawMatch),
    Rejected(Reason),
}

/// The two levels of both images and the valid regions, ready to match.
pub struct PairPyramid {
    fine_left: Plane,
    fine_right: Plane,
    coarse_left: Plane,
    coarse_right: Plane,
    /// Valid regions (rectified pixels with a source pixel), fine level.
    roi_left: PixelRect,
    roi_right: PixelRect,
}

/// Box-filter decimation by `c` (each coarse pixel is the mean of a c x c
/// block; a coarse pixel i covers fine pixels c i .. c i + c - 1).
fn decimate(img: &GreyImage, c: u32) -> GreyImage {
    if c == 1 {
        return img.clone();
    }
    let (w, h) = (img.width / c, img.height / c);
    let inv = 1.0 / (c * c) as f32;
    let data = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let mut s = 0.0;
            for yy in y * c..(y + 1) * c {
                s += img.row(yy)[(x * c) as usize..((x + 1) * c) as usize]
                    .iter()
                    .sum::<f32>();
            }
            s * inv
        })
        .collect();
    Grid::from_vec(w, h, data)
}

impl PairPyramid {
    pub fn new(
        left: GreyImage,
        right: GreyImage,
        c: u32,
        roi_left: PixelRect,
        roi_right: PixelRect,
    ) -> Self {
        let coarse_left = Plane::new(decimate(&left, c));
        let coarse_right = Plane::new(decimate(&right, c));
        PairPyramid {
            fine_left: Plane::new(left),
            fine_right: Plane::new(right),
            coarse_left,
            coarse_right,
            roi_left,
            roi_right,
        }
    }

    pub fn left(&self) -> &GreyImage {
        &self.fine_left.img
    }
}

/// Half-open ranges of window centres with the window inside `roi`, at a
/// level decimated by `c` (a coarse pixel counts when its whole block does).
fn centre_range(roi: &PixelRect, c: i32, half: i32) -> (i32, i32, i32, i32) {
    let x0 = (roi.x + c - 1).div_euclid(c) + half;
    let y0 = (roi.y + c - 1).div_euclid(c) + half;
    let x1 = (roi.x + roi.width).div_euclid(c) - half;
    let y1 = (roi.y + roi.height).div_euclid(c) - half;
    (x0, y0, x1, y1)
}

/// ZNCC surface of `tpl` over x in [xa, xb], y in [ya, yb] (inclusive),
/// clipped to `bounds` (half-open, from [`centre_range`]); `None` when the
/// clipped block is empty.
fn search(
    tpl: &Template,
    target: &Plane,
    (xa, xb): (i32, i32),
    (ya, yb): (i32, i32),
    bounds: (i32, i32, i32, i32),
) -> Option<Surface> {
    let (bx0, by0, bx1, by1) = bounds;
    let (x0, x1) = (xa.max(bx0), xb.min(bx1 - 1));
    let (y0, y1) = (ya.max(by0), yb.min(by1 - 1));
    (x1 >= x0 && y1 >= y0).then(|| {
        Surface::compute(
            tpl,
            target,
            x0,
            (x1 - x0 + 1) as usize,
            y0,
            (y1 - y0 + 1) as usize,
        )
    })
}

/// Matches one corner; see the module doc for the tests applied.
fn match_corner(pyr: &PairPyramid, corner: &Corner, p: &WitnessParams) -> Outcome {
    let c = p.coarse_factor as i32;
    let hc = p.coarse_half;
    let (dmin, dmax) = (p.min_disparity.div_euclid(c), p.max_disparity.div_euclid(c));
    let r = p.max_dy.div_euclid(c);
    let left_bounds = centre_range(&pyr.roi_left, c, hc);
    let right_bounds = centre_range(&pyr.roi_right, c, hc);
    // The coarse pixel whose block holds the corner.
    let (xc, yc) = (corner.x as i32 / c, corner.y as i32 / c);
    let inside =
        xc >= left_bounds.0 && xc < left_bounds.2 && yc >= left_bounds.1 && yc < left_bounds.3;
    let Some(tpl) = inside
        .then(|| Template::new(&pyr.coarse_left, xc, yc, hc))
        .flatten()
    else {
        return Outcome::Rejected(Reason::NoWindow);
    };
    let Some(fwd) = search(
        &tpl,
        &pyr.coarse_right,
        (xc - dmax, xc - dmin),
        (yc - r, yc + r),
        right_bounds,
    )
    .and_then(|s| s.peak(2)) else {
        return Outcome::Rejected(Reason::NoWindow);
    };
    if fwd.score < p.min_score {
        return Outcome::Rejected(Reason::Weak);
    }
    if fwd.on_edge {
        return Outcome::Rejected(Reason::SearchLimit);
    }
    if 1.0 - fwd.score > p.uniqueness * (1.0 - fwd.runner_up) {
        return Outcome::Rejected(Reason::Ambiguous);
    }
    // Back from the right window into the left, over the same ranges.
    let back = Template::new(&pyr.coarse_right, fwd.x, fwd.y, hc)
        .and_then(|t| {
            search(
                &t,
                &pyr.coarse_left,
                (fwd.x + dmin, fwd.x + dmax),
                (fwd.y - r, fwd.y + r),
                left_bounds,
            )
        })
        .and_then(|s| s.peak(2));
    if !back.is_some_and(|b| (b.x - xc).abs() <= 1 && (b.y - yc).abs() <= 1) {
        return Outcome::Rejected(Reason::LeftRight);
    }
    if c == 1 {
        return sub_pixel(pyr, corner, p, (fwd.x, fwd.y), fwd.score);
    }
    fine_level(
        pyr,
        corner,
        p,
        (xc - fwd.x) as f64 - fwd.sub_x,
        (fwd.y - yc) as f64 + fwd.sub_y,
    )
}

/// The fine level: +-c px around the scaled coarse disparity and dy, a
/// left-right check there, and the sub-pixel position.
fn fine_level(
    pyr: &PairPyramid,
    corner: &Corner,
    p: &WitnessParams,
    d_coarse: f64,
    dy_coarse: f64,
) -> Outcome {
    let c = p.coarse_factor as i32;
    let h = p.fine_half;
    let (x, y) = (corner.x as i32, corner.y as i32);
    let left_bounds = centre_range(&pyr.roi_left, 1, h);
    let right_bounds = centre_range(&pyr.roi_right, 1, h);
    let inside = x >= left_bounds.0 && x < left_bounds.2 && y >= left_bounds.1 && y < left_bounds.3;
    let Some(tpl) = inside
        .then(|| Template::new(&pyr.fine_left, x, y, h))
        .flatten()
    else {
        return Outcome::Rejected(Reason::NoWindow);
    };
    let xr = x - (d_coarse * c as f64).round() as i32;
    let yr = y + (dy_coarse * c as f64).round() as i32;
    let Some(fwd) = search(
        &tpl,
        &pyr.fine_right,
        (xr - c, xr + c),
        (yr - c, yr + c),
        right_bounds,
    )
    .and_then(|s| s.peak(2)) else {
        return Outcome::Rejected(Reason::NoWindow);
    };
    if fwd.score < p.min_score {
        return Outcome::Rejected(Reason::Weak);
    }
    if fwd.on_edge {
        return Outcome::Rejected(Reason::SearchLimit);
    }
    let back = Template::new(&pyr.fine_right, fwd.x, fwd.y, h)
        .and_then(|t| {
            search(
                &t,
                &pyr.fine_left,
                (x - c, x + c),
                (y - c, y + c),
                left_bounds,
            )
        })
        .and_then(|s| s.peak(2));
    if !back.is_some_and(|b| (b.x - x).abs() <= 1 && (b.y - y).abs() <= 1) {
        return Outcome::Rejected(Reason::LeftRight);
    }
    sub_pixel(pyr, corner, p, (fwd.x, fwd.y), fwd.score)
}

/// The match's sub-pixel position by Lucas-Kanade from the integer peak
/// ([`super::refine`]).
fn sub_pixel(
    pyr: &PairPyramid,
    corner: &Corner,
    p: &WitnessParams,
    (xr, yr): (i32, i32),
    score: f32,
) -> Outcome {
    let (x, y) = (corner.x as i32, corner.y as i32);
    // Both windows of the refinement (one pixel of slack for its shift)
    // inside the valid regions: rectification's black border is no texture.
    let (l0, l1) = (
        centre_range(&pyr.roi_left, 1, p.fine_half),
        centre_range(&pyr.roi_right, 1, p.fine_half + 2),
    );
    let within = |(x0, y0, x1, y1): (i32, i32, i32, i32), x: i32, y: i32| {
        x >= x0 && x < x1 && y >= y0 && y < y1
    };
    if !within(l0, x, y) || !within(l1, xr, yr) {
        return Outcome::Rejected(Reason::NoWindow);
    }
    match refine_match(
        &pyr.fine_left,
        &pyr.fine_right,
        (x, y),
        (xr, yr),
        p.fine_half,
    ) {
        Some((sx, sy)) => Outcome::Matched(RawMatch {
            x: corner.x,
            y: corner.y,
            disparity: x as f64 - sx,
            dy: sy - y as f64,
            score: score as f64,
        }),
        None => Outcome::Rejected(Reason::NoConvergence),
    }
}

/// Matches every corner (in parallel; the result is in corner order, so it
/// does not depend on scheduling) and counts the rejections.
pub fn match_corners(
    pyr: &PairPyramid,
    corners: &[Corner],
    p: &WitnessParams,
) -> (Vec<RawMatch>, RejectCounts) {
    let outcomes: Vec<Outcome> = corners
        .par_iter()
        .map(|c| match_corner(pyr, c, p))
        .collect();
    let mut rejected = RejectCounts::default();
    let mut matches = Vec::with_capacity(outcomes.len());
    for o in outcomes {
        match o {
            Outcome::Matched(m) => matches.push(m),
            Outcome::Rejected(r) => rejected.add(r),
        }
    }
    (matches, rejected)
}

/// The valid-region rectangle of a whole `w x h` image.
pub fn full_rect(w: u32, h: u32) -> PixelRect {
    PixelRect {
        x: 0,
        y: 0,
        width: w as i32,
        height: h as i32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::test_support::value_noise as texture;
    use crate::domain::witness::corners::detect_corners;

    /// A right image that is the left shifted by `d` px left and `dy` down:
    /// right(x, y) = left(x + d, y - dy).
    fn pair(w: u32, h: u32, d: f64, dy: f64) -> (GreyImage, GreyImage) {
        let img = |sx: f64, sy: f64| {
            Grid::from_vec(
                w,
                h,
                (0..w * h)
                    .map(|i| texture((i % w) as f64 + sx, (i / w) as f64 + sy))
                    .collect(),
            )
        };
        (img(0.0, 0.0), img(d, -dy))
    }

    fn run(w: u32, h: u32, d: f64, dy: f64) -> (Vec<RawMatch>, RejectCounts) {
        let p = WitnessParams::for_width(w);
        let (l, r) = pair(w, h, d, dy);
        let corners = detect_corners(&l, &p.corners);
        let pyr = PairPyramid::new(l, r, p.coarse_factor, full_rect(w, h), full_rect(w, h));
        match_corners(&pyr, &corners, &p)
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// A known sub-pixel disparity and vertical offset are measured at both
    /// sizes the witness runs at: one level (320 px) and two (1280 px, where
    /// dy = 9.4 px is found by the coarse band search, not assumed zero).
    #[test]
    fn known_disparity_and_vertical_offset_are_recovered() {
        for (w, h, d, dy) in [(320, 256, 12.3, 0.4), (1280, 1024, 161.6, -9.4)] {
            let (m, rej) = run(w, h, d, dy);
            assert!(m.len() > 300, "{w}: {} matches, rejected {rej:?}", m.len());
            let md = median(m.iter().map(|m| m.disparity).collect());
            let mdy = median(m.iter().map(|m| m.dy).collect());
            assert!((md - d).abs() < 0.05, "{w}: median disparity {md} vs {d}");
            assert!((mdy - dy).abs() < 0.05, "{w}: median dy {mdy} vs {dy}");
        }
    }

    /// Rows 11 px apart, beyond the +-8 px band at 320 px: the true match is
    /// never found. Most corners are rejected (weak, ambiguous, or at the
    /// band's edge); the few chance matches left scatter over the band, so
    /// their median |dy| is pixels, far beyond any healthy figure: a check
    /// fails either on the count or on dy, never passes on a cut-off dy.
    #[test]
    fn offsets_beyond_the_band_give_few_scattered_matches() {
        let (m, rej) = run(320, 256, 12.0, 11.0);
        let total = m.len() + rej.no_window + rej.weak + rej.ambiguous + rej.search_limit;
        assert!(
            m.len() * 10 < total,
            "{} matches, rejected {rej:?}",
            m.len()
        );
        let abs_dy = median(m.iter().map(|m| m.dy.abs()).collect());
        assert!(
            abs_dy > 1.0,
            "median |dy| {abs_dy} of {} chance matches",
            m.len()
        );
    }
}
