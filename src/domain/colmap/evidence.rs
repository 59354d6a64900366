//! What the registration gate measures of one model against the keyframe's
//! structured-light depth (no ground truth): the figures of
//! [`super::ladder::AttemptFigures`].
//!
//! With the right model the ratios r = D / D̂ of metric over model depth at
//! the keyframe's points are all the scale s (SCARED-C eq. 1), up to the
//! scan's error and the model's own. A distorted model spreads them. But
//! real structured light is noisy (0.45 mm at 65 mm on a public SCARED
//! frame), so the raw spread measures the scan as much as the model. The
//! figures here separate the two where the data allows:
//! - `noise_floor`: the scan's white noise at the sampled depths, measured
//!   on the depth map itself by a least-squares plane fit in a 5x5 window
//!   around each point (the residual RMS, corrected for the 3 fitted
//!   parameters), scaled by the bilinear weights' sum of squares (an
//!   interpolated sample averages four pixels' noise). It shares nothing
//!   with the model.
//! - `excess_spread`: the ratios' robust scatter (1.4826 MAD / s) with the
//!   noise floor removed in quadrature, times 3.29 (the width of the 5-95 %
//!   interval of a normal), so that it reads in the units of the raw spread:
//!   the part of the disagreement that the scan's white noise does not
//!   explain (the model's error and the scan's smooth bias).
//! - `frame_scale_spread`: the scale seen through each registered frame (the
//!   median ratio over the keyframe points that frame also observes), its
//!   p10-p90 range over frames relative to s: a model bent along the sweep
//!   gives the frames different scales; white noise averages out.
//! - `focal_drift`: the model's keyframe focal length against the
//!   calibration's, relative (an attempt with refined intrinsics).
//! - `scale_std_error`: the bootstrap standard error of s, relative.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::domain::colmap::{Image, ImageRole, Model, parse_image_name};
use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::{XyzImage, xyz_is_valid};
use crate::domain::scale::recover::{
    KeyframeSample, ScaleParams, bootstrap_median_std_error, keyframe_samples, mad, quantile,
    reject_outlier_ratios,
};

/// Half width of the plane-fit window of the noise floor (5x5).
const FLOOR_HALF_WINDOW: i64 = 2;
/// A window needs this many valid pixels for a plane fit.
const FLOOR_MIN_PIXELS: usize = 12;
/// A frame's scale needs this many keyframe points it also observes.
const FRAME_MIN_POINTS: usize = 30;
/// 2 * 1.645: the 5-95 % width of a unit normal.
const NORMAL_90_WIDTH: f64 = 3.29;

/// The gate's evidence of one model (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyframeEvidence {
    /// Keyframe points used (after the filters and the MAD rejection).
    pub points: usize,
    pub scale: Option<f64>,
    /// (p95 - p5) / s of the used ratios.
    pub spread: Option<f64>,
    /// 1.4826 MAD / s.
    pub robust_sigma: Option<f64>,
    pub noise_floor: Option<f64>,
    pub excess_spread: Option<f64>,
    pub frame_scale_spread: Option<f64>,
    /// Frames with enough keyframe points for their own scale.
    pub frames_with_scale: usize,
    pub focal_drift: Option<f64>,
    pub scale_std_error: Option<f64>,
}

/// The relative white noise of the scan around `s` (module docs), or `None`
/// where the window has too few valid pixels.
fn local_noise(depth: &XyzImage, s: &KeyframeSample) -> Option<f64> {
    let (cu, cv) = (s.uv.x.round() as i64, s.uv.y.round() as i64);
    let mut rows: Vec<[f64; 3]> = Vec::new();
    for dv in -FLOOR_HALF_WINDOW..=FLOOR_HALF_WINDOW {
        for du in -FLOOR_HALF_WINDOW..=FLOOR_HALF_WINDOW {
            let (u, v) = (cu + du, cv + dv);
            if u < 0 || v < 0 || u >= depth.width as i64 || v >= depth.height as i64 {
                continue;
            }
            let p = depth.get(u as u32, v as u32);
            if xyz_is_valid(p) {
                rows.push([du as f64, dv as f64, p[2] as f64]);
            }
        }
    }
    let n = rows.len();
    if n < FLOOR_MIN_PIXELS {
        return None;
    }
    // Least squares z = a + b du + c dv.
    let a = nalgebra::DMatrix::from_fn(n, 3, |i, j| match j {
        0 => 1.0,
        1 => rows[i][0],
        _ => rows[i][1],
    });
    let z = nalgebra::DVector::from_fn(n, |i, _| rows[i][2]);
    let coef = (a.transpose() * &a).try_inverse()? * a.transpose() * &z;
    let rss: f64 = (&z - &a * coef).iter().map(|r| r * r).sum();
    let sigma = (rss / (n - 3) as f64).sqrt();
    // An outlier pixel in the window inflates the RMS: cap at 5 % (no real
    // scan's white noise is that large), and the floor takes the median.
    Some((sigma / s.metric_depth).min(0.05))
}

/// Sum of squared bilinear weights of a sample (1 for the nearest pixel).
fn weight_energy(s: &KeyframeSample) -> f64 {
    if !s.bilinear {
        return 1.0;
    }
    let (tx, ty) = (s.uv.x - s.uv.x.floor(), s.uv.y - s.uv.y.floor());
    ((1.0 - tx).powi(2) + tx * tx) * ((1.0 - ty).powi(2) + ty * ty)
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(quantile(&v, 0.5))
}

/// The evidence of `model` (its keyframe image `keyframe`) against the scan
/// `depth`, with the scale recovery's point filters `params`; `calibration`
/// is the left camera the attempt was seeded with.
pub fn keyframe_evidence(
    model: &Model,
    keyframe: &Image,
    depth: &XyzImage,
    calibration: &PinholeIntrinsics,
    params: &ScaleParams,
) -> KeyframeEvidence {
    let Ok((all, _, k)) = keyframe_samples(model, keyframe, depth, params) else {
        return KeyframeEvidence::default();
    };
    let focal_drift =
        Some(((k.fx / calibration.fx - 1.0).abs()).max((k.fy / calibration.fy - 1.0).abs()));
    let Some((used, _)) = reject_outlier_ratios(&all, params.mad_k) else {
        return KeyframeEvidence {
            focal_drift,
            ..KeyframeEvidence::default()
        };
    };
    let mut ratios: Vec<f64> = used.iter().map(|s| s.ratio()).collect();
    ratios.sort_by(f64::total_cmp);
    if ratios.is_empty() {
        return KeyframeEvidence {
            focal_drift,
            ..KeyframeEvidence::default()
        };
    }
    let scale = quantile(&ratios, 0.5);
    let spread = (quantile(&ratios, 0.95) - quantile(&ratios, 0.05)) / scale;
    let robust_sigma = 1.4826 * mad(&ratios, scale) / scale;
    // The floor: the median of each point's noise variance at its sample.
    let floor_var = median(
        used.iter()
            .filter_map(|s| local_noise(depth, s).map(|n| n * n * weight_energy(s)))
            .collect(),
    );
    let noise_floor = floor_var.map(f64::sqrt);
    let excess_spread =
        floor_var.map(|v| NORMAL_90_WIDTH * (robust_sigma.powi(2) - v).max(0.0).sqrt());
    let (frame_scale_spread, frames_with_scale) = frame_scales(model, keyframe, &used, scale);
    let se = bootstrap_median_std_error(&ratios, params.bootstrap_samples, params.bootstrap_seed);
    KeyframeEvidence {
        points: used.len(),
        scale: Some(scale),
        spread: Some(spread),
        robust_sigma: Some(robust_sigma),
        noise_floor,
        excess_spread,
        frame_scale_spread,
        frames_with_scale,
        focal_drift,
        scale_std_error: Some(se / scale),
    }
}

/// p10-p90 range over frames of each frame's scale, relative to `scale`,
/// and how many frames had one.
fn frame_scales(
    model: &Model,
    keyframe: &Image,
    used: &[KeyframeSample],
    scale: f64,
) -> (Option<f64>, usize) {
    let ratio_of: BTreeMap<u64, f64> = used.iter().map(|s| (s.point_id, s.ratio())).collect();
    let mut per_frame: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for (id, r) in &ratio_of {
        let Some(p) = model.points3d.get(id) else {
            continue;
        };
        let mut images: Vec<u32> = p.track.iter().map(|t| t.image_id).collect();
        images.sort_unstable();
        images.dedup();
        for im in images {
            if im == keyframe.image_id {
                continue;
            }
            let is_frame = model
                .images
                .get(&im)
                .is_some_and(|i| matches!(parse_image_name(&i.name), Some(ImageRole::Frame(_))));
            if is_frame {
                per_frame.entry(im).or_default().push(*r);
            }
        }
    }
    let mut medians: Vec<f64> = per_frame
        .into_values()
        .filter(|v| v.len() >= FRAME_MIN_POINTS)
        .filter_map(median)
        .collect();
    medians.sort_by(f64::total_cmp);
    if medians.len() < 2 {
        return (None, medians.len());
    }
    let range = (quantile(&medians, 0.9) - quantile(&medians, 0.1)) / scale;
    (Some(range), medians.len())
}
