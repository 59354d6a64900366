//! Per-frame quality of a depth label without ground truth: photometric
//! consistency of the keyframe image warped through the label into the frame.
//!
//! # What it computes
//! A frame's label is the keyframe's structured-light points moved by the
//! frame's pose `frame_from_kf` ([`crate::domain::reproject::reprojector`]). If the points
//! and the pose are right, the keyframe pixel that saw a surface point and the
//! frame pixel the point projects to saw the *same* tissue. So every valid
//! keyframe pixel's point (left keyframe camera, mm, [`xyz_is_valid`]) is
//! moved by `frame_from_kf`, projected with the frame's pinhole intrinsics
//! ([`PinholeIntrinsics::project`]'s formula, OpenCV pixel centres) and the frame's grey
//! value is sampled there bilinearly. The result is the frame "seen from the
//! keyframe", pixel-aligned with the keyframe image; where the label is wrong
//! (bad pose, bad depth) the two images are locally shifted against each other.
//! They are compared by **zero-mean normalised cross-correlation** (ZNCC) over
//! small windows in keyframe pixels (`window` x `window`, centres every
//! `stride` px). A window counts only when at least `min_valid_fraction` of its
//! pixels have both a valid point and an in-frame sample, and both sides have a
//! grey variance of at least `min_variance` (a flat window has no ZNCC and
//! would only add noise). The score is the mean ZNCC over the counted windows:
//! 1 = perfectly consistent, ~0 = unrelated texture.
//!
//! # Why this, and why local ZNCC
//! Checking depth and pose by the photometric error of one image warped into
//! another is the core of direct visual odometry (Engel, Koltun, Cremers,
//! "Direct Sparse Odometry", TPAMI 2018, whose objective is exactly this
//! warped photometric error, with an affine brightness model per frame) and
//! of self-supervised depth learning (Godard et al., "Digging into
//! self-supervised monocular depth estimation", ICCV 2019, and the
//! endoscopic variants trained on SCARED). Here it is used as a *measure*, not
//! an objective: nothing is optimised, the label is only scored.
//!
//! Raw intensity differences mislead in an endoscope: the light source sits at
//! the tip and moves with the camera, so the same tissue is brighter when the
//! camera is closer, and the fall-off and the angle to the light change across
//! the image. DSO models this with a global gain and offset per frame; that
//! is not enough here because the illumination change is spatially varying.
//! ZNCC over a small window is invariant to a gain and an offset *within the
//! window*, so any illumination change that is smooth at the window's scale
//! cancels. ZNCC is the classic robust matching cost of area-based stereo
//! (Hannah, "Computer matching of areas in stereo images", 1974; Faugeras et
//! al., "Real time correlation-based stereo", INRIA RR-2013, 1993; see
//! Scharstein & Szeliski, IJCV 2002, and Hirschmüller & Scharstein, "Evaluation
//! of stereo matching costs on images with radiometric differences", TPAMI
//! 2009, for its robustness to radiometric change).
//!
//! # Limits
//! - Occlusion is not modelled: a keyframe point hidden in the frame (behind an
//!   instrument, a fold) samples the occluder and lowers the score although
//!   its label may be right. On SCARED's mostly convex tissue it is rare.
//! - Lens distortion is ignored, as in the reprojected labels themselves
//!   (SCARED's is tiny: a fraction of a pixel over most of the image).
//! - Specular highlights move with the light and lower the score wherever they
//!   are; textureless regions drop out by `min_variance` rather than count.
//! - The score measures alignment of texture, so depth errors that do not move
//!   texture (a pure error along the viewing ray at the keyframe) are invisible
//!   in a frame with no baseline to the keyframe.
//!
//! # Determinism and speed
//! The warp is per-pixel pure; windows are reduced per row in order and the
//! rows summed in order, so the result does not depend on the thread count.
//! The keyframe side (grey image, points) is prepared once per sequence in a
//! [`LabelScorer`]; a frame costs one grey conversion, one warp of every
//! keyframe point (f32, vectorised as in [`crate::domain::reproject::reprojector`]) and the
//! windows. Measured at 1280x1024 with `cargo bench --bench label_quality`
//! (release, one thread, on a loaded shared machine): about 13 ms CPU per
//! frame for the grey conversion and warp, plus the windows: 20 ms in all at
//! the default stride 4, 16 ms at stride 7, 45 ms at stride 2, 125 ms at
//! stride 1.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use crate::domain::core::luma::grey_from_rgb;
use crate::domain::core::types::{GreyImage, RgbImage, XyzImage, xyz_is_valid};
use crate::domain::scale::recover::SplitMix64;

/// Parameters of [`photometric_score`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoreParams {
    /// Window side in keyframe pixels (odd, >= 3).
    pub window: u32,
    /// Distance between window centres (px, >= 1); 1 = every window.
    pub stride: u32,
    /// Share of a window's pixels that must have a valid point and an
    /// in-frame sample for the window to count (0 < f <= 1).
    pub min_valid_fraction: f64,
    /// Minimum grey variance (8-bit levels squared) of both sides of a window.
    pub min_variance: f64,
    /// Fewer counted windows than this gives no score.
    pub min_windows: usize,
}

impl Default for ScoreParams {
    /// 7x7 windows: small enough that the endoscope's illumination is
    /// locally a gain and offset, large enough for a stable correlation at
    /// SCARED's texture scale. Stride 4 samples one window centre in 16 and
    /// still lets every pixel take part (windows overlap); 80 % valid keeps
    /// windows at the rim of the label meaningful. Variance 4 (a standard
    /// deviation of 2 levels) is just above 8-bit sensor noise, so windows of
    /// pure noise drop out. 50 windows: a frame whose label barely overlaps the
    /// frame gets no score rather than a noisy one.
    fn default() -> Self {
        ScoreParams {
            window: 7,
            stride: 4,
            min_valid_fraction: 0.8,
            min_variance: 4.0,
            min_windows: 50,
        }
    }
}

/// Why [`ScoreParams`] are unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScoreParamsError {
    #[error("window must be odd and at least 3 (got {0})")]
    Window(u32),
    #[error("stride must be at least 1")]
    Stride,
    #[error("min_valid_fraction must be in (0, 1] (got {0})")]
    ValidFraction(f64),
    #[error("min_variance must be finite and non-negative (got {0})")]
    Variance(f64),
    #[error("min_windows must be at least 1")]
    MinWindows,
}

impl ScoreParams {
    /// Checks the ranges documented on the fields (call it where params are
    /// read; [`photometric_score`] returns `None` for invalid ones).
    pub fn validate(&self) -> Result<(), ScoreParamsError> {
        if self.window < 3 || self.window.is_multiple_of(2) {
            return Err(ScoreParamsError::Window(self.window));
        }
        if self.stride == 0 {
            return Err(ScoreParamsError::Stride);
        }
        // Written so that NaN fails.
        if !(self.min_valid_fraction > 0.0 && self.min_valid_fraction <= 1.0) {
            return Err(ScoreParamsError::ValidFraction(self.min_valid_fraction));
        }
        if !(self.min_variance.is_finite() && self.min_variance >= 0.0) {
            return Err(ScoreParamsError::Variance(self.min_variance));
        }
        if self.min_windows == 0 {
            return Err(ScoreParamsError::MinWindows);
        }
        Ok(())
    }
}

/// The photometric consistency of one frame's label.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameScore {
    /// Mean ZNCC over the counted windows (1 = perfect).
    pub zncc: f64,
    /// Number of counted windows.
    pub windows: usize,
    /// Share of the keyframe's valid points that land inside the frame (in
    /// front of the camera, within the bilinear footprint of the image).
    pub valid_fraction: f64,
}

/// The keyframe side of the score, prepared once per sequence.
#[derive(Clone, Debug)]
pub struct LabelScorer {
    grey: GreyImage,
    /// Keyframe points as structure of arrays (so the warp vectorises), NaN
    /// where invalid.
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    valid_points: usize,
    params: ScoreParams,
}

impl LabelScorer {
    /// `None` when the image and points differ in size or the params are
    /// invalid (see [`ScoreParams::validate`]).
    pub fn new(kf_image: &RgbImage, kf_points: &XyzImage, params: &ScoreParams) -> Option<Self> {
        if params.validate().is_err()
            || (kf_image.width, kf_image.height) != (kf_points.width, kf_points.height)
        {
            return None;
        }
        let valid = |p: &[f32; 3], c: usize| if xyz_is_valid(p) { p[c] } else { f32::NAN };
        let channel = |c| {
            kf_points
                .data
                .iter()
                .map(|p| valid(p, c))
                .collect::<Vec<f32>>()
        };
        let z = channel(2);
        let valid_points = z.iter().filter(|z| !z.is_nan()).count();
        Some(LabelScorer {
            grey: grey_from_rgb(kf_image),
            x: channel(0),
            y: channel(1),
            z,
            valid_points,
            params: *params,
        })
    }

    /// Scores one frame (see the module doc). `None` when the frame image
    /// does not have `k`'s size, there is no valid keyframe point, or fewer
    /// than `min_windows` windows count.
    pub fn score(
        &self,
        frame_image: &RgbImage,
        frame_from_kf: &Rigid3,
        k: &PinholeIntrinsics,
    ) -> Option<FrameScore> {
        if (frame_image.width, frame_image.height) != (k.width, k.height) || self.valid_points == 0
        {
            return None;
        }
        let frame = grey_from_rgb(frame_image);
        let (warped, landed) = self.warp(&frame, frame_from_kf, k);
        let (sum, windows) = self.windows(&warped);
        if windows < self.params.min_windows {
            return None;
        }
        Some(FrameScore {
            zncc: sum / windows as f64,
            windows,
            valid_fraction: landed as f64 / self.valid_points as f64,
        })
    }

    /// The frame's grey value at every keyframe pixel through the label (NaN
    /// where the point is invalid or lands outside), and how many valid
    /// points landed.
    fn warp(
        &self,
        frame: &GreyImage,
        frame_from_kf: &Rigid3,
        k: &PinholeIntrinsics,
    ) -> (Vec<f32>, usize) {
        let (w, h) = (self.grey.width as usize, self.grey.height as usize);
        let (fw, fh) = (frame.width as usize, frame.height as usize);
        let mut warped = vec![f32::NAN; w * h];
        if w == 0 || h == 0 || fw == 0 || fh == 0 {
            return (warped, 0);
        }
        // PinholeIntrinsics::project, in f32 with the rotation as a matrix
        // (points of ~100 mm keep ~1e-5 mm, pixels ~1e-4 px), as reproject.
        let r = frame_from_kf.rotation_matrix().cast::<f32>();
        let t = frame_from_kf.translation().cast::<f32>();
        let (fx, fy, cx, cy) = (k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32);
        let (umax, vmax) = ((fw - 1) as f32, (fh - 1) as f32);
        // Per row, in chunks: first every point's position, branch-free so
        // that it vectorises (a point that misses gets u = -1), then the
        // samples of those that land.
        const CHUNK: usize = 256;
        let landed: usize = warped
            .par_chunks_mut(w)
            .zip(self.x.par_chunks(w))
            .zip(self.y.par_chunks(w))
            .zip(self.z.par_chunks(w))
            .map(|(((out, xs), ys), zs)| {
                let (mut us, mut vs) = ([0f32; CHUNK], [0f32; CHUNK]);
                let mut n = 0;
                let chunks = out
                    .chunks_mut(CHUNK)
                    .zip(xs.chunks(CHUNK))
                    .zip(ys.chunks(CHUNK))
                    .zip(zs.chunks(CHUNK));
                for (((out, xs), ys), zs) in chunks {
                    let m = out.len();
                    let pos = us[..m].iter_mut().zip(&mut vs[..m]);
                    for (((&px, &py), &pz), (u, v)) in xs.iter().zip(ys).zip(zs).zip(pos) {
                        let x = r[(0, 0)] * px + r[(0, 1)] * py + r[(0, 2)] * pz + t[0];
                        let y = r[(1, 0)] * px + r[(1, 1)] * py + r[(1, 2)] * pz + t[1];
                        let z = r[(2, 0)] * px + r[(2, 1)] * py + r[(2, 2)] * pz + t[2];
                        let inv = 1.0 / z;
                        let (pu, pv) = (fx * x * inv + cx, fy * y * inv + cy);
                        // In front of the camera and, pixel centres being at
                        // integers, inside the bilinear footprint [0, w-1] x
                        // [0, h-1]. NaN (an invalid point) fails every test;
                        // `&` rather than `&&` keeps the loop branch-free.
                        let keep =
                            (z > 0.0) & (pu >= 0.0) & (pu <= umax) & (pv >= 0.0) & (pv <= vmax);
                        *u = if keep { pu } else { -1.0 };
                        *v = pv;
                    }
                    for ((o, &u), &v) in out.iter_mut().zip(&us[..m]).zip(&vs[..m]) {
                        if u >= 0.0 {
                            *o = bilinear(frame, u, v);
                            n += 1;
                        }
                    }
                }
                n
            })
            .sum();
        (warped, landed)
    }

    /// Sum of ZNCC over the counted windows, and their number. Rows of
    /// windows are reduced in parallel, each in order, then summed in order.
    fn windows(&self, warped: &[f32]) -> (f64, usize) {
        let p = &self.params;
        let (w, h) = (self.grey.width, self.grey.height);
        if w < p.window || h < p.window {
            return (0.0, 0);
        }
        let r = p.window / 2;
        let centres = |len: u32| (r..len - r).step_by(p.stride as usize);
        let rows: Vec<u32> = centres(h).collect();
        let min_n = (p.min_valid_fraction * (p.window * p.window) as f64).ceil() as usize;
        let per_row: Vec<(f64, usize)> = rows
            .par_iter()
            .map(|&cy| {
                let (mut sum, mut count) = (0.0, 0);
                for cx in centres(w) {
                    if let Some(z) = self.zncc(warped, cx, cy, min_n) {
                        sum += z;
                        count += 1;
                    }
                }
                (sum, count)
            })
            .collect();
        per_row
            .iter()
            .fold((0.0, 0), |(s, n), &(rs, rn)| (s + rs, n + rn))
    }

    /// ZNCC of the window centred on keyframe pixel (cx, cy), if it counts.
    fn zncc(&self, warped: &[f32], cx: u32, cy: u32, min_n: usize) -> Option<f64> {
        let w = self.grey.width as usize;
        let r = (self.params.window / 2) as usize;
        let (cx, cy) = (cx as usize, cy as usize);
        let (mut n, mut sa, mut sb, mut saa, mut sbb, mut sab) = (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
        for y in cy - r..=cy + r {
            let row = y * w;
            let span = row + cx - r..=row + cx + r;
            for (&a, &b) in self.grey.data[span.clone()].iter().zip(&warped[span]) {
                if b.is_nan() {
                    continue;
                }
                let (a, b) = (a as f64, b as f64);
                n += 1;
                sa += a;
                sb += b;
                saa += a * a;
                sbb += b * b;
                sab += a * b;
            }
        }
        if n < min_n {
            return None;
        }
        let nf = n as f64;
        // Grey levels are at most 255 and n at most a few hundred: the
        // one-pass moments lose nothing that matters in f64.
        let var_a = saa / nf - (sa / nf) * (sa / nf);
        let var_b = sbb / nf - (sb / nf) * (sb / nf);
        let min_var = self.params.min_variance.max(1e-9);
        if var_a < min_var || var_b < min_var {
            return None;
        }
        let cov = sab / nf - (sa / nf) * (sb / nf);
        Some((cov / (var_a * var_b).sqrt()).clamp(-1.0, 1.0))
    }
}

/// Bilinear sample at (u, v) in pixel-centre coordinates, 0 <= u <= w-1,
/// 0 <= v <= h-1.
#[inline]
fn bilinear(img: &GreyImage, u: f32, v: f32) -> f32 {
    let (w, h) = (img.width as usize, img.height as usize);
    let (x0, y0) = (u as usize, v as usize); // u, v >= 0: truncation is floor
    let (ax, ay) = (u - x0 as f32, v - y0 as f32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let d = &img.data;
    let top = d[y0 * w + x0] * (1.0 - ax) + d[y0 * w + x1] * ax;
    let bottom = d[y1 * w + x0] * (1.0 - ax) + d[y1 * w + x1] * ax;
    top * (1.0 - ay) + bottom * ay
}

/// The photometric consistency of a frame's label: the keyframe image warped
/// through the keyframe points and `frame_from_kf` into the frame, compared
/// with the frame by local ZNCC (see the module doc). `k` is the frame's left
/// camera, whose size the frame image must have. `None` when no window (or
/// too few) can be scored, the inputs disagree in size, or the params are
/// invalid. For many frames of one sequence, build a [`LabelScorer`] once.
pub fn photometric_score(
    kf_image: &RgbImage,
    kf_points: &XyzImage,
    frame_image: &RgbImage,
    frame_from_kf: &Rigid3,
    k: &PinholeIntrinsics,
    params: &ScoreParams,
) -> Option<FrameScore> {
    LabelScorer::new(kf_image, kf_points, params)?.score(frame_image, frame_from_kf, k)
}

/// A per-frame label held as that frame's own points (SCARED's shipped
/// `scene_points`, in the frame's left camera) scored against the keyframe
/// image: the same score with the roles swapped. The frame's points are moved
/// into the keyframe by `kf_from_frame` (for SCARED's scene points, the
/// inverse of the kinematic `frame_from_kf` they were made with), the keyframe
/// image sampled there, and the windows (in frame pixels) compared by ZNCC.
/// ZNCC is symmetric in its two images, so a label scores the same either way
/// up to the window domain (frame pixels with a point here, keyframe pixels
/// with a point there). `None` as [`LabelScorer::score`].
pub(super) fn score_frame_points(
    frame_image: &RgbImage,
    frame_points: &XyzImage,
    kf_image: &RgbImage,
    kf_from_frame: &Rigid3,
    k: &PinholeIntrinsics,
    params: &ScoreParams,
) -> Option<FrameScore> {
    LabelScorer::new(frame_image, frame_points, params)?.score(kf_image, kf_from_frame, k)
}

/// How corrected labels are compared with the original ones (the `reproject`
/// stage's `[params.label_comparison]`), see [`PairedComparison`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComparisonParams {
    /// The sequence is refused only when the whole confidence interval of
    /// the median per-frame difference (corrected - original) lies below
    /// `-margin`.
    pub margin: f64,
    /// A frame whose corrected score is below its original one by more than
    /// this is excluded (reason `label_worse_than_original`).
    pub frame_margin: f64,
    /// Two-sided confidence of the interval (0 < c < 1).
    pub confidence: f64,
    /// Bootstrap resamples.
    pub resamples: u32,
    /// Seed of the resampling (fixed: the same scores give the same interval).
    pub seed: u64,
}

impl Default for ComparisonParams {
    /// `margin` 0.02 and `frame_margin` 0.25 (ZNCC), measured by the test
    /// `equal_quality_labels_differ_by_less_than_the_frame_margin` on the
    /// synthetic sequence: two labels with the same pose error in different
    /// directions score up to 0.018 apart at 0.1 mm, 0.083 at 0.25 mm and
    /// 0.197 at 0.5 mm, so a single frame is excluded only beyond all of
    /// those; a 0.1 mm pose error costs the median frame 0.018 and 0.25 mm
    /// costs 0.10, so the sequence is refused only when its median frame
    /// is surely worse by more than about what 0.1 mm costs.
    /// 95 % and 2000 resamples: the usual percentile bootstrap (Efron &
    /// Tibshirani, "An Introduction to the Bootstrap", 1993, ch. 13), whose
    /// 2.5 % tail is then estimated from 50 resamples.
    fn default() -> Self {
        ComparisonParams {
            margin: 0.02,
            frame_margin: 0.25,
            confidence: 0.95,
            resamples: 2000,
            seed: 1,
        }
    }
}

/// Why [`ComparisonParams`] are unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ComparisonParamsError {
    #[error("label_comparison.margin must be finite and non-negative (got {0})")]
    Margin(f64),
    #[error("label_comparison.frame_margin must be finite and non-negative (got {0})")]
    FrameMargin(f64),
    #[error("label_comparison.confidence must be in (0, 1) (got {0})")]
    Confidence(f64),
    #[error("label_comparison.resamples must be at least 100 (got {0})")]
    Resamples(u32),
}

impl ComparisonParams {
    pub fn validate(&self) -> Result<(), ComparisonParamsError> {
        let ok = |x: f64| x.is_finite() && x >= 0.0;
        if !ok(self.margin) {
            return Err(ComparisonParamsError::Margin(self.margin));
        }
        if !ok(self.frame_margin) {
            return Err(ComparisonParamsError::FrameMargin(self.frame_margin));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(ComparisonParamsError::Confidence(self.confidence));
        }
        if self.resamples < 100 {
            return Err(ComparisonParamsError::Resamples(self.resamples));
        }
        Ok(())
    }

    /// Whether a frame's corrected label is clearly worse than its original one.
    pub fn frame_is_worse(&self, corrected: f64, original: f64) -> bool {
        corrected < original - self.frame_margin
    }
}

/// Corrected against original labels of one sequence, paired by frame: the
/// median per-frame difference `corrected - original` of the label score
/// with a seeded percentile-bootstrap confidence interval (frames resampled
/// with replacement, the median of each resample; Efron & Tibshirani 1993).
/// The medians of the two sides alone would ignore the pairing (a frame far
/// from the keyframe scores lower under both labels); comparing them with no
/// margin refuses half the time when both labels are equally good.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedComparison {
    /// Frames scored both ways.
    pub frames: usize,
    pub corrected_median: f64,
    pub original_median: f64,
    /// Median of the per-frame differences (corrected - original).
    pub median_difference: f64,
    /// Its confidence interval [low, high].
    pub interval: [f64; 2],
    pub confidence: f64,
    pub margin: f64,
    pub resamples: u32,
    pub seed: u64,
    /// Frames whose corrected label scores below the original one at all,
    /// and by more than the frame margin.
    pub worse_frames: usize,
    pub clearly_worse_frames: usize,
    pub frame_margin: f64,
    /// `interval[1] < -margin`: clear evidence the correction made the
    /// labels worse.
    pub corrected_is_worse: bool,
}

fn median_of(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The `q` quantile (0..=1) of sorted `v`, linearly interpolated.
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

impl PairedComparison {
    /// Compares (corrected, original) scores; `None` without any pair.
    /// Deterministic: the same pairs in the same order and params give the
    /// same interval.
    pub fn of(pairs: &[(f64, f64)], p: &ComparisonParams) -> Option<Self> {
        if pairs.is_empty() {
            return None;
        }
        let n = pairs.len();
        let diffs: Vec<f64> = pairs.iter().map(|(c, o)| c - o).collect();
        let mut rng = SplitMix64(p.seed);
        let mut sample = vec![0.0; n];
        let mut medians: Vec<f64> = (0..p.resamples.max(1))
            .map(|_| {
                for s in sample.iter_mut() {
                    // Modulo: n is a frame count, its bias below 2^-50.
                    *s = diffs[(rng.next() % n as u64) as usize];
                }
                median_of(&mut sample)
            })
            .collect();
        medians.sort_by(f64::total_cmp);
        let tail = (1.0 - p.confidence) / 2.0;
        let interval = [
            quantile_sorted(&medians, tail),
            quantile_sorted(&medians, 1.0 - tail),
        ];
        let side =
            |i: usize| median_of(&mut pairs.iter().map(|q| [q.0, q.1][i]).collect::<Vec<_>>());
        Some(PairedComparison {
            frames: n,
            corrected_median: side(0),
            original_median: side(1),
            median_difference: median_of(&mut diffs.clone()),
            interval,
            confidence: p.confidence,
            margin: p.margin,
            resamples: p.resamples,
            seed: p.seed,
            worse_frames: pairs.iter().filter(|q| q.0 < q.1).count(),
            clearly_worse_frames: pairs.iter().filter(|q| p.frame_is_worse(q.0, q.1)).count(),
            frame_margin: p.frame_margin,
            corrected_is_worse: interval[1] < -p.margin,
        })
    }
}

/// Spearman's rank correlation of `a` and `b` (Pearson correlation of their
/// ranks, tied values sharing the mean of their ranks). NaN when there are
/// fewer than two pairs or either side is constant. Panics if the lengths
/// differ; NaN values rank above everything (`f64::total_cmp`), so pass none.
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "spearman: lengths differ");
    if a.len() < 2 {
        return f64::NAN;
    }
    pearson(&ranks(a), &ranks(b))
}

/// 1-based ranks, ties averaged.
fn ranks(x: &[f64]) -> Vec<f64> {
    // + 0.0 turns -0.0 into 0.0, which total_cmp would rank apart.
    let x: Vec<f64> = x.iter().map(|v| v + 0.0).collect();
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&i, &j| x[i].total_cmp(&x[j]).then(i.cmp(&j)));
    let mut out = vec![0.0; x.len()];
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && x[order[end]].total_cmp(&x[order[start]]).is_eq() {
            end += 1;
        }
        // Ranks start+1 ..= end share their mean.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            out[i] = rank;
        }
        start = end;
    }
    out
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut saa, mut sbb, mut sab) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (x - ma, y - mb);
        saa += dx * dx;
        sbb += dy * dy;
        sab += dx * dy;
    }
    if saa == 0.0 || sbb == 0.0 {
        return f64::NAN;
    }
    sab / (saa * sbb).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::{FrameIndex, Grid, SequenceId};
    use crate::domain::dataset::scared::{SequenceFiles, read_keyframe_depth};
    use crate::domain::formats::opencv_yaml::read_calibration;
    use crate::domain::formats::rasters::{read_depth_exr, read_rgb_png};
    use crate::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
    use crate::domain::reproject::reprojector::{ReprojectParams, Reprojector};
    use crate::domain::synth::{SynthConfig, generate, read_ground_truth_poses, true_depth_path};
    use nalgebra::{UnitQuaternion, Vector3};
    use std::collections::BTreeMap;
    use std::path::PathBuf;
    use std::sync::OnceLock;

    // ---- spearman -------------------------------------------------------

    #[test]
    fn spearman_of_monotone_reversed_and_tied_data() {
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        // Any monotone map of a has rank correlation 1, its reverse -1.
        let b: Vec<f64> = a.iter().map(|x: &f64| x.powi(3) - 7.0).collect();
        assert!((spearman(&a, &b) - 1.0).abs() < 1e-12);
        let c: Vec<f64> = a.iter().map(|x| (-x).exp()).collect();
        assert!((spearman(&a, &c) + 1.0).abs() < 1e-12);
        // Ties share the mean rank: [1, 2, 2, 3] -> ranks [1, 2.5, 2.5, 4].
        assert_eq!(ranks(&[1.0, 2.0, 2.0, 3.0]), vec![1.0, 2.5, 2.5, 4.0]);
        assert_eq!(ranks(&[0.0, -0.0, 5.0, -1.0]), vec![2.5, 2.5, 4.0, 1.0]);
        // Hand computation: ranks x = [1, 2.5, 2.5, 4], y = [1, 2, 3, 4]:
        // Pearson = 4.5 / sqrt(4.5 * 5).
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &[10.0, 20.0, 30.0, 40.0]);
        assert!((r - 4.5 / (4.5f64 * 5.0).sqrt()).abs() < 1e-12, "{r}");
        // A known textbook pair (no ties): d^2 sum = 2 over n = 5 ->
        // 1 - 6*2 / (5*24) = 0.9.
        let r = spearman(&[1.0, 2.0, 3.0, 4.0, 5.0], &[2.0, 1.0, 3.0, 4.0, 5.0]);
        assert!((r - 0.9).abs() < 1e-12, "{r}");
        assert!(spearman(&[1.0], &[2.0]).is_nan());
        assert!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_nan());
    }

    #[test]
    #[should_panic(expected = "lengths differ")]
    fn spearman_refuses_unpaired_data() {
        spearman(&[1.0, 2.0], &[1.0]);
    }

    // ---- the paired comparison ----------------------------------------------

    /// `n` frames of (corrected, original) scores: a per-frame base that falls
    /// with the distance from the keyframe (shared by both labels, as on real
    /// sequences) plus independent noise of `sigma` on each side, and
    /// `shift` added to the corrected side.
    fn paired_scores(seed: u64, n: usize, shift: f64, sigma: f64) -> Vec<(f64, f64)> {
        let mut rng = SplitMix64(seed ^ 0x5eed);
        let mut unit = || (rng.next() >> 11) as f64 / (1u64 << 53) as f64;
        // Approximately normal: the sum of 12 uniforms minus 6 (Irwin-Hall).
        let mut normal = || (0..12).map(|_| unit()).sum::<f64>() - 6.0;
        (0..n)
            .map(|i| {
                let base = 0.9 - 0.5 * i as f64 / n as f64;
                let c = base + shift + sigma * normal();
                let o = base + sigma * normal();
                (c, o)
            })
            .collect()
    }

    #[test]
    fn equal_quality_labels_are_not_refused_over_many_seeds() {
        // Regression test of the strict comparison of medians, which refused
        // about half of the sequences whose two labels were equally good.
        let p = ComparisonParams::default();
        let (mut refused, mut old_rule, mut excluded_frames, mut frames) = (0, 0, 0, 0);
        for seed in 0..200u64 {
            for n in [8usize, 30, 120] {
                let pairs = paired_scores(seed, n, 0.0, 0.03);
                let c = PairedComparison::of(&pairs, &ComparisonParams { seed, ..p }).unwrap();
                refused += usize::from(c.corrected_is_worse);
                old_rule += usize::from(c.corrected_median < c.original_median);
                excluded_frames += c.clearly_worse_frames;
                frames += n;
                assert!(c.interval[0] <= c.median_difference + 1e-12, "{c:?}");
                assert!(c.interval[1] >= c.median_difference - 1e-12, "{c:?}");
            }
        }
        println!(
            "equal labels: refused {refused} of 600, strict medians {old_rule} of 600, frames excluded {excluded_frames} of {frames}"
        );
        assert_eq!(refused, 0, "equal-quality labels refused");
        // The old rule is the coin flip this test is there to catch.
        assert!((200..=400).contains(&old_rule), "{old_rule}");
        // Noise of 0.03 per side: a difference below -0.25 is 5.9 sigma.
        assert!(
            excluded_frames * 1000 < frames,
            "{excluded_frames} of {frames}"
        );
    }

    #[test]
    fn clearly_worse_labels_are_refused_over_many_seeds() {
        let p = ComparisonParams::default();
        for seed in 0..200u64 {
            for n in [8usize, 30, 120] {
                let pairs = paired_scores(seed, n, -0.2, 0.03);
                let c = PairedComparison::of(&pairs, &ComparisonParams { seed, ..p }).unwrap();
                assert!(c.corrected_is_worse, "seed {seed}, {n} frames: {c:?}");
                assert!(c.interval[1] < -p.margin, "{c:?}");
            }
        }
        // Slightly worse, within the margin: no clear evidence, published.
        let pairs = paired_scores(3, 120, -0.005, 0.01);
        let c = PairedComparison::of(&pairs, &p).unwrap();
        assert!(c.median_difference < 0.0 && !c.corrected_is_worse, "{c:?}");
    }

    #[test]
    fn the_interval_is_seeded_and_small_samples_need_every_frame() {
        let p = ComparisonParams::default();
        let pairs = paired_scores(7, 40, -0.01, 0.05);
        let a = PairedComparison::of(&pairs, &p).unwrap();
        assert_eq!(a, PairedComparison::of(&pairs, &p).unwrap());
        let b = PairedComparison::of(&pairs, &ComparisonParams { seed: 2, ..p }).unwrap();
        assert_ne!(a.interval, b.interval);
        assert_eq!(a.median_difference, b.median_difference);
        // One frame: the interval is that frame's difference.
        let one = PairedComparison::of(&[(0.5, 0.9)], &p).unwrap();
        assert_eq!(one.interval, [one.median_difference; 2]);
        assert!(one.corrected_is_worse && one.clearly_worse_frames == 1);
        // Three frames, one better: the interval reaches above -margin.
        let three = PairedComparison::of(&[(0.5, 0.9), (0.6, 0.8), (0.95, 0.7)], &p).unwrap();
        assert!(!three.corrected_is_worse, "{three:?}");
        assert_eq!((three.worse_frames, three.clearly_worse_frames), (2, 1));
        assert!(PairedComparison::of(&[], &p).is_none());
        assert!(p.frame_is_worse(0.5, 0.76) && !p.frame_is_worse(0.5, 0.74));
        assert_eq!(p.validate(), Ok(()));
        let bad = ComparisonParams {
            confidence: 1.0,
            ..p
        };
        assert_eq!(bad.validate(), Err(ComparisonParamsError::Confidence(1.0)));
        let bad = ComparisonParams { resamples: 10, ..p };
        assert_eq!(bad.validate(), Err(ComparisonParamsError::Resamples(10)));
        let bad = ComparisonParams {
            margin: f64::NAN,
            ..p
        };
        assert!(bad.validate().is_err());
    }

    // ---- params ----------------------------------------------------------

    #[test]
    fn params_round_trip_and_are_validated() {
        let p: ScoreParams = toml::from_str("stride = 2\n").unwrap();
        assert_eq!(
            p,
            ScoreParams {
                stride: 2,
                ..ScoreParams::default()
            }
        );
        assert!(toml::from_str::<ScoreParams>("strid = 2").is_err());
        assert_eq!(ScoreParams::default().validate(), Ok(()));
        let bad = |p: ScoreParams| p.validate().unwrap_err();
        let d = ScoreParams::default();
        assert_eq!(
            bad(ScoreParams { window: 6, ..d }),
            ScoreParamsError::Window(6)
        );
        assert_eq!(
            bad(ScoreParams { window: 1, ..d }),
            ScoreParamsError::Window(1)
        );
        assert_eq!(
            bad(ScoreParams { stride: 0, ..d }),
            ScoreParamsError::Stride
        );
        assert!(matches!(
            bad(ScoreParams {
                min_valid_fraction: f64::NAN,
                ..d
            }),
            ScoreParamsError::ValidFraction(_)
        ));
        assert!(matches!(
            bad(ScoreParams {
                min_variance: -1.0,
                ..d
            }),
            ScoreParamsError::Variance(_)
        ));
        assert_eq!(
            bad(ScoreParams {
                min_windows: 0,
                ..d
            }),
            ScoreParamsError::MinWindows
        );
    }

    // ---- a procedural scene: a textured plane ------------------------------

    fn intrinsics(width: u32, height: u32) -> PinholeIntrinsics {
        // SCARED datasets 1-3, scaled to the width.
        let s = width as f64 / 1280.0;
        PinholeIntrinsics {
            width,
            height,
            fx: 1035.30811 * s,
            fy: 1035.08765 * s,
            cx: 596.955017 * s,
            cy: 520.410034 * s,
        }
    }

    /// Texture of the plane z = 80 mm at (x, y) mm: waves with periods of 8 to
    /// 21 keyframe pixels (`px_mm` = size of a keyframe pixel on the plane), so
    /// that point-sampled rendering does not alias.
    fn texture(x: f64, y: f64, px_mm: f64) -> f64 {
        let (x, y) = (x / px_mm, y / px_mm);
        128.0
            + 40.0 * (0.3 * x).sin() * (0.35 * y).cos()
            + 25.0 * (0.5 * x + 0.3 * y).sin()
            + 15.0 * (0.2 * x - 0.75 * y).cos()
    }

    /// The keyframe camera at the plane's origin looking down z; a frame camera
    /// with `frame_from_kf` renders the plane exactly (by ray casting).
    fn plane_view(k: &PinholeIntrinsics, frame_from_kf: &Rigid3) -> RgbImage {
        let kf_from_frame = frame_from_kf.inverse();
        let o = kf_from_frame.translation();
        let mut img = Grid::filled(k.width, k.height, [0u8; 3]);
        for v in 0..k.height {
            for u in 0..k.width {
                let d = kf_from_frame.rotation_matrix() * k.unproject(u as f64, v as f64, 1.0);
                let t = (80.0 - o.z) / d.z;
                let p = o + t * d;
                let g = texture(p.x, p.y, 80.0 / k.fx).round().clamp(0.0, 255.0) as u8;
                *img.get_mut(u, v) = [g, g, g];
            }
        }
        img
    }

    fn plane_points(k: &PinholeIntrinsics) -> XyzImage {
        let mut g = Grid::filled(k.width, k.height, [0.0f32; 3]);
        for v in 0..k.height {
            for u in 0..k.width {
                let p = k.unproject(u as f64, v as f64, 80.0);
                *g.get_mut(u, v) = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
        g
    }

    fn shift(mm: [f64; 3]) -> Rigid3 {
        Rigid3::from_rotation_translation(UnitQuaternion::identity(), Vector3::from(mm))
    }

    #[test]
    fn exact_label_scores_one_and_a_shifted_one_less() {
        let k = intrinsics(160, 128);
        let (kf, pts) = (plane_view(&k, &Rigid3::identity()), plane_points(&k));
        let pose = shift([1.5, -0.5, 3.0]);
        let frame = plane_view(&k, &pose);
        let p = ScoreParams::default();
        let exact = photometric_score(&kf, &pts, &frame, &pose, &k, &p).unwrap();
        let off =
            photometric_score(&kf, &pts, &frame, &(shift([1.0, 0.0, 0.0]) * pose), &k, &p).unwrap();
        // COLMAP's pixel convention by mistake: half a pixel off in u and v.
        let colmap = PinholeIntrinsics {
            cx: k.cx + 0.5,
            cy: k.cy + 0.5,
            ..k
        };
        let half = photometric_score(&kf, &pts, &frame, &pose, &colmap, &p).unwrap();
        println!("plane: exact {exact:?}, 1 mm off {off:?}, half a pixel off {half:?}");
        // Rounding to 8 bits is the only difference.
        assert!(exact.zncc > 0.99, "{exact:?}");
        assert!(off.zncc < exact.zncc - 0.1, "{off:?} vs {exact:?}");
        assert!(half.zncc < exact.zncc - 0.01, "{half:?} vs {exact:?}");
        assert!(exact.valid_fraction > 0.99, "{exact:?}");
    }

    #[test]
    fn no_valid_points_or_frame_outside_gives_none() {
        let k = intrinsics(160, 128);
        let (kf, pts) = (plane_view(&k, &Rigid3::identity()), plane_points(&k));
        let p = ScoreParams::default();
        let none = Grid::filled(k.width, k.height, [f32::NAN; 3]);
        assert_eq!(
            photometric_score(&kf, &none, &kf, &Rigid3::identity(), &k, &p),
            None
        );
        let zeros = Grid::filled(k.width, k.height, [0.0f32; 3]);
        assert_eq!(
            photometric_score(&kf, &zeros, &kf, &Rigid3::identity(), &k, &p),
            None
        );
        // The frame looks somewhere else entirely, or the points are behind it.
        for far in [[500.0, 0.0, 0.0], [0.0, -500.0, 0.0], [0.0, 0.0, -200.0]] {
            assert_eq!(
                photometric_score(&kf, &pts, &kf, &shift(far), &k, &p),
                None,
                "{far:?}"
            );
        }
        // Sizes that disagree, and invalid params.
        let small = intrinsics(80, 64);
        assert_eq!(
            photometric_score(&kf, &pts, &kf, &Rigid3::identity(), &small, &p),
            None
        );
        let bad = ScoreParams { window: 4, ..p };
        assert_eq!(
            photometric_score(&kf, &pts, &kf, &Rigid3::identity(), &k, &bad),
            None
        );
        // A sliver of overlap (the last 8 columns land on the frame's first
        // ones) gives one column of windows, fewer than min_windows.
        let sliver = shift([-152.0 * 80.0 / k.fx, 0.0, 0.0]);
        let s = photometric_score(
            &kf,
            &pts,
            &kf,
            &sliver,
            &k,
            &ScoreParams {
                min_windows: 1,
                ..p
            },
        );
        assert!(s.is_some_and(|s| s.windows < p.min_windows), "{s:?}");
        assert_eq!(photometric_score(&kf, &pts, &kf, &sliver, &k, &p), None);
    }

    #[test]
    fn result_does_not_depend_on_the_thread_count() {
        let k = intrinsics(320, 256);
        let (kf, pts) = (plane_view(&k, &Rigid3::identity()), plane_points(&k));
        let pose = shift([1.0, 0.5, 2.0]);
        let frame = plane_view(&k, &shift([1.1, 0.4, 2.0]));
        let p = ScoreParams {
            stride: 1,
            ..ScoreParams::default()
        };
        let on = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| photometric_score(&kf, &pts, &frame, &pose, &k, &p).unwrap())
        };
        let one = on(1);
        assert_eq!(one.zncc.to_bits(), on(2).zncc.to_bits());
        assert_eq!(one, on(3));
    }

    /// Timing at SCARED's full size; prints, never asserts a time.
    #[test]
    fn full_size_frame_timing_is_printed() {
        let k = intrinsics(1280, 1024);
        let (kf, pts) = (plane_view(&k, &Rigid3::identity()), plane_points(&k));
        let pose = shift([1.0, 0.5, 2.0]);
        let frame = plane_view(&k, &pose);
        for stride in [1, 2, 4, 8] {
            let p = ScoreParams {
                stride,
                ..ScoreParams::default()
            };
            let scorer = LabelScorer::new(&kf, &pts, &p).unwrap();
            let t = std::time::Instant::now();
            let reps = 3;
            let mut s = None;
            for _ in 0..reps {
                s = scorer.score(&frame, &pose, &k);
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / reps as f64;
            let s = s.unwrap();
            println!(
                "1280x1024, stride {stride}: {ms:.1} ms per frame ({} threads, {} windows, zncc {:.4})",
                rayon::current_num_threads(),
                s.windows,
                s.zncc
            );
            assert!(s.zncc > 0.99, "{s:?}");
        }
    }

    // ---- the synthetic SCARED sequence with ground truth -------------------

    const SEQ: SequenceId = SequenceId {
        dataset: 1,
        keyframe: 1,
    };

    struct Fixture {
        _dir: tempfile::TempDir,
        root: PathBuf,
        kf_image: RgbImage,
        kf_points: XyzImage,
        k: PinholeIntrinsics,
        frames: Vec<RgbImage>,
        truth: BTreeMap<FrameIndex, Rigid3>,
        kinematic: BTreeMap<FrameIndex, Rigid3>,
    }

    /// One synthetic sequence (1/4 scale, 8 frames, default drift: up to
    /// 3 mm and 1 degree at the last frame), shared by the tests below.
    fn fixture() -> &'static Fixture {
        static F: OnceLock<Fixture> = OnceLock::new();
        F.get_or_init(|| {
            let cfg = SynthConfig {
                seed: 11,
                datasets: vec![SEQ.dataset],
                keyframes: 1,
                frames: 8,
                scale: 0.25,
                ..SynthConfig::default()
            };
            let dir = tempfile::tempdir().unwrap();
            let root = dir.path().join("scared");
            generate(&cfg, &root).unwrap();
            let files = SequenceFiles::locate(&root.join(SEQ.rel_dir())).unwrap();
            let (w, h) = files.image_size().unwrap();
            let calib = read_calibration(&files.calibration, w, h).unwrap();
            let kinematic = files
                .frame_data
                .as_ref()
                .unwrap()
                .read_all_frame_data(w, h)
                .unwrap()
                .into_iter()
                .map(|(i, fd)| (i, fd.frame_from_kf))
                .collect();
            let video = files.video.as_ref().unwrap();
            let info = probe_video(video).unwrap();
            let (l, r) = (dir.path().join("l"), dir.path().join("r"));
            std::fs::create_dir(&l).unwrap();
            std::fs::create_dir(&r).unwrap();
            crate::domain::test_support::run_to_success(extract_stereo_frames(
                video, &info, &l, &r,
            ));
            let frames = (0..cfg.frames)
                .map(|i| read_rgb_png(&frame_png_path(&l, FrameIndex(i))).unwrap())
                .collect();
            Fixture {
                kf_image: read_rgb_png(&files.left_image).unwrap(),
                kf_points: read_keyframe_depth(&files.left_depth).unwrap(),
                k: calib.left,
                frames,
                truth: read_ground_truth_poses(&root, SEQ).unwrap(),
                kinematic,
                root,
                _dir: dir,
            }
        })
    }

    impl Fixture {
        fn score(
            &self,
            frame: FrameIndex,
            frame_from_kf: &Rigid3,
            img: Option<&RgbImage>,
        ) -> FrameScore {
            let img = img.unwrap_or(&self.frames[frame.0 as usize]);
            photometric_score(
                &self.kf_image,
                &self.kf_points,
                img,
                frame_from_kf,
                &self.k,
                &ScoreParams::default(),
            )
            .unwrap_or_else(|| panic!("frame {frame}: no score"))
        }
    }

    fn median(mut x: Vec<f64>) -> f64 {
        x.sort_by(f64::total_cmp);
        let n = x.len();
        if n % 2 == 1 {
            x[n / 2]
        } else {
            0.5 * (x[n / 2 - 1] + x[n / 2])
        }
    }

    #[test]
    fn true_poses_score_higher_than_kinematic_ones() {
        let f = fixture();
        let (mut t, mut kin, mut wins) = (Vec::new(), Vec::new(), 0);
        for (i, truth) in &f.truth {
            let (st, sk) = (f.score(*i, truth, None), f.score(*i, &f.kinematic[i], None));
            let drift = (f.kinematic[i] * truth.inverse()).translation().norm();
            println!(
                "frame {i}: drift {drift:.2} mm, zncc true {:.4} ({} windows) kinematic {:.4} ({} windows)",
                st.zncc, st.windows, sk.zncc, sk.windows
            );
            wins += usize::from(st.zncc > sk.zncc);
            t.push(st.zncc);
            kin.push(sk.zncc);
        }
        let (mt, mk) = (median(t), median(kin));
        println!("median zncc: true {mt:.4}, kinematic {mk:.4}; true higher on {wins} of 8");
        assert!(
            wins >= 7,
            "true poses score higher on only {wins} of 8 frames"
        );
        assert!(mt > mk + 0.05, "median true {mt} vs kinematic {mk}");
    }

    /// A pose error of `mm` along a fixed direction and `mm / 4` degrees about
    /// a fixed axis, both depending on `seed`, in the frame camera.
    fn perturbation(mm: f64, seed: u32) -> Rigid3 {
        let a = seed as f64 * 2.1;
        let dir = Vector3::new(a.cos(), a.sin(), 0.6 * (1.7 * a).cos()).normalize();
        let axis = Vector3::new((1.3 * a).sin(), 0.8, (0.7 * a).cos()).normalize();
        Rigid3::from_rotation_translation(
            UnitQuaternion::from_scaled_axis(axis * (mm / 4.0).to_radians()),
            dir * mm,
        )
    }

    #[test]
    fn score_ranks_frames_like_their_true_depth_error() {
        let f = fixture();
        let rep = Reprojector::new(&f.kf_points, ReprojectParams::default()).unwrap();
        let (mut scores, mut errors) = (Vec::new(), Vec::new());
        for frame in [1u32, 3, 5, 7] {
            let i = FrameIndex(frame);
            let true_depth = read_depth_exr(&true_depth_path(&f.root, SEQ, i)).unwrap();
            for mm in [0.0, 0.25, 0.5, 1.0, 2.0, 4.0] {
                let pose = perturbation(mm, frame) * f.truth[&i];
                let s = f.score(i, &pose, None);
                // AbsRel of the label against the frame's true depth.
                let label = rep.reproject(&pose, &f.k);
                let (mut sum, mut n) = (0.0, 0usize);
                for (&z, &t) in label.depth.data.iter().zip(&true_depth.data) {
                    if z > 0.0 && t > 0.0 {
                        sum += ((z - t) / t).abs() as f64;
                        n += 1;
                    }
                }
                assert!(n > 1000, "frame {frame}, {mm} mm: {n} pixels");
                let err = sum / n as f64;
                println!(
                    "frame {frame}, {mm:4} mm: zncc {:.4} depth AbsRel {err:.5}",
                    s.zncc
                );
                scores.push(-s.zncc);
                errors.push(err);
            }
        }
        let rho = spearman(&scores, &errors);
        println!(
            "Spearman(-zncc, AbsRel) = {rho:.3} over {} labels",
            errors.len()
        );
        assert!(rho >= 0.7, "Spearman {rho}");
    }

    /// The measurement behind [`ComparisonParams::default`]'s margins: two
    /// labels of the same quality (the same pose error, in two directions)
    /// score apart by the score's own noise; a frame is excluded only when
    /// its corrected label scores below its original one by more than
    /// that, and the sequence margin is a fraction of the loss a quarter
    /// millimetre of pose error costs.
    #[test]
    fn equal_quality_labels_differ_by_less_than_the_frame_margin() {
        let f = fixture();
        let p = ComparisonParams::default();
        let (mut worst, mut loss_tenth_mm, mut loss_quarter_mm) = (0.0f64, Vec::new(), Vec::new());
        for frame in 1..8u32 {
            let i = FrameIndex(frame);
            let exact = f.score(i, &f.truth[&i], None).zncc;
            for mm in [0.1, 0.25, 0.5] {
                let a = f
                    .score(i, &(perturbation(mm, frame) * f.truth[&i]), None)
                    .zncc;
                let b = f
                    .score(i, &(perturbation(mm, frame + 50) * f.truth[&i]), None)
                    .zncc;
                println!("frame {frame}, {mm} mm: {a:.4} vs {b:.4}, exact {exact:.4}");
                worst = worst.max((a - b).abs());
                if mm == 0.1 {
                    loss_tenth_mm.push(exact - a.max(b));
                }
                if mm == 0.25 {
                    loss_quarter_mm.push(exact - a.max(b));
                }
            }
        }
        let (tenth, quarter) = (median(loss_tenth_mm), median(loss_quarter_mm));
        println!(
            "largest |difference| of equal-quality labels {worst:.4}; median loss of 0.1 mm {tenth:.4}, of 0.25 mm {quarter:.4}; frame_margin {}, margin {}",
            p.frame_margin, p.margin
        );
        assert!(worst < p.frame_margin, "{worst} >= {}", p.frame_margin);
        assert!(
            tenth / 2.0 < p.margin && p.margin < quarter,
            "margin {} vs the loss of 0.1 mm {tenth} and 0.25 mm {quarter}",
            p.margin
        );
    }

    /// A label held as the frame's own points (SCARED's shipped scene points)
    /// scores like the same label held as keyframe points and a pose.
    #[test]
    fn frame_points_score_like_the_keyframe_side() {
        let f = fixture();
        let rep = Reprojector::new(&f.kf_points, ReprojectParams::default()).unwrap();
        for frame in [1u32, 4, 7] {
            let i = FrameIndex(frame);
            for (name, pose) in [("true", f.truth[&i]), ("kinematic", f.kinematic[&i])] {
                let kf_side = f.score(i, &pose, None).zncc;
                let label = rep.reproject(&pose, &f.k);
                let frame_side = score_frame_points(
                    &f.frames[frame as usize],
                    &label.xyz,
                    &f.kf_image,
                    &pose.inverse(),
                    &f.k,
                    &ScoreParams::default(),
                )
                .unwrap()
                .zncc;
                println!(
                    "frame {frame}, {name}: keyframe side {kf_side:.4}, frame side {frame_side:.4}"
                );
                assert!(
                    (kf_side - frame_side).abs() < 0.1,
                    "{kf_side} vs {frame_side}"
                );
            }
        }
    }

    #[test]
    fn score_is_invariant_to_global_and_smooth_gain() {
        let f = fixture();
        let gain = |img: &RgbImage, g: &dyn Fn(u32, u32) -> f64| {
            let mut out = img.clone();
            for y in 0..img.height {
                for x in 0..img.width {
                    let p = out.get_mut(x, y);
                    for c in p.iter_mut() {
                        *c = (*c as f64 * g(x, y)).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
            out
        };
        let (w, h) = (f.k.width as f64, f.k.height as f64);
        for frame in [2u32, 6] {
            let i = FrameIndex(frame);
            let img = &f.frames[frame as usize];
            let base = f.score(i, &f.truth[&i], None).zncc;
            let global = gain(img, &|_, _| 0.7);
            // A smooth ramp 0.6 .. 1.0 across the diagonal, as a light
            // fall-off would be.
            let ramp = gain(img, &|x, y| 0.6 + 0.4 * (x as f64 / w + y as f64 / h) / 2.0);
            let (g, r) = (
                f.score(i, &f.truth[&i], Some(&global)).zncc,
                f.score(i, &f.truth[&i], Some(&ramp)).zncc,
            );
            println!("frame {frame}: zncc {base:.4}, global gain {g:.4}, ramp {r:.4}");
            assert!((base - g).abs() < 0.02, "global gain: {base} -> {g}");
            assert!((base - r).abs() < 0.02, "ramp gain: {base} -> {r}");
            // A 0.5 mm pose error costs more than either gain change.
            let off = f
                .score(i, &(perturbation(0.5, frame) * f.truth[&i]), None)
                .zncc;
            assert!(
                base - off > 2.0 * (base - r).abs().max((base - g).abs()),
                "{off}"
            );
        }
    }
}
