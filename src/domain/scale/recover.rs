//! Metric scale of a COLMAP reconstruction from the keyframe's structured-light
//! depth, and the metric poses that follow.
//!
//! SCARED-C (Han et al., "SCARED-C: Corrected Camera Poses for Endoscopic
//! Depth Estimation", Sec. 2.2 "Scale Recovery"): project the sparse points
//! seen by the keyframe through the keyframe's COLMAP pose to get unscaled
//! depths D̂, read the metric depth D of the keyframe depth map at the same
//! pixels, and take s = median(D / D̂) (eq. 1). Metric poses keep the
//! rotation and scale the translation, T_i = (R_i, s t_i) (eq. 2). The paper
//! writes T_i camera-to-world with t_i the camera centre; scaling the centre
//! or the `cam_from_world` translation by s is the same (t = -R C).
//!
//! Beyond the paper, points are filtered before the median (short tracks,
//! high reprojection error, ratios more than `mad_k` scaled MADs from the
//! median) and the result is refused when too few points remain or the
//! ratios disagree too much; the diagnostics record says why, and a seeded
//! bootstrap gives the standard error of s.
//!
//! Depth sampling, in the OpenCV pixel convention (pixel (i, j) has its
//! centre at (i, j)): at a projection (u, v), bilinear interpolation of Z
//! over the four pixels around it (floor(u), floor(v)) .. (+1, +1) when all
//! four are valid; otherwise the nearest pixel (round(u), round(v)) if it is
//! valid; otherwise no depth. Bilinear across a depth edge blends foreground
//! and background; such ratios are the outliers the MAD test removes.

// Checks are negated comparisons (`!(x > 0.0)`, `!(x <= limit)`) so that a
// NaN fails them, which `x <= 0.0` or `x > limit` would let pass.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Vector2};
use serde::{Deserialize, Serialize};

use crate::domain::colmap::{Image, Model, Point3D, RegisteredSequence};
use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3, RigidError, camera_centre};
use crate::domain::core::types::{FrameIndex, XyzImage, xyz_is_valid};

/// Filters and acceptance thresholds of scale recovery.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScaleParams {
    /// Points seen by fewer images are skipped (two-view points are the
    /// least reliable).
    pub min_track_length: usize,
    /// Points whose widest triangulation angle (between the keyframe's ray
    /// and any other ray of the track, degrees) is smaller are skipped:
    /// low-parallax points have noisy, biased depth along the ray.
    pub min_triangulation_angle_deg: f64,
    /// Points whose mean reprojection error (COLMAP's `error`, px) is higher
    /// are skipped.
    pub max_reprojection_error: f64,
    /// Ratios further than `mad_k * 1.4826 * MAD` from the median are
    /// rejected (1.4826 MAD estimates the standard deviation of normal data).
    pub mad_k: f64,
    /// Fewer usable points than this is an error.
    pub min_points: usize,
    /// (p95 - p5) / s of the used ratios above this is an error.
    pub max_spread: f64,
    pub bootstrap_samples: u32,
    pub bootstrap_seed: u64,
}

impl Default for ScaleParams {
    fn default() -> Self {
        ScaleParams {
            min_track_length: 3,
            min_triangulation_angle_deg: 0.0,
            max_reprojection_error: 2.0,
            mad_k: 3.0,
            min_points: 20,
            max_spread: 0.5,
            bootstrap_samples: 200,
            bootstrap_seed: 0,
        }
    }
}

impl ScaleParams {
    /// Whether `other` keeps the same keyframe points (the filters and the
    /// MAD rejection; not the limits or the bootstrap).
    pub fn same_filters(&self, other: &ScaleParams) -> bool {
        self.min_track_length == other.min_track_length
            && self.min_triangulation_angle_deg == other.min_triangulation_angle_deg
            && self.max_reprojection_error == other.max_reprojection_error
            && self.mad_k == other.mad_k
    }

    /// The point filters, as `explain` and errors print them.
    pub fn describe_filters(&self) -> String {
        format!(
            "min_track_length {}, min_triangulation_angle_deg {}, max_reprojection_error {}, mad_k {}",
            self.min_track_length,
            self.min_triangulation_angle_deg,
            self.max_reprojection_error,
            self.mad_k
        )
    }

    pub fn validate(&self) -> Result<(), ScaleError> {
        let bad = |m: &str| Err(ScaleError::Params(m.to_string()));
        if !(self.max_reprojection_error > 0.0) {
            return bad("max_reprojection_error must be positive");
        }
        if !(self.mad_k > 0.0) {
            return bad("mad_k must be positive");
        }
        if self.min_points == 0 {
            return bad("min_points must be at least 1");
        }
        if !(self.max_spread > 0.0) {
            return bad("max_spread must be positive");
        }
        if self.bootstrap_samples < 2 {
            return bad("bootstrap_samples must be at least 2");
        }
        Ok(())
    }
}

/// How many of the keyframe's points were dropped, by reason (in the order
/// the filters run; each point counts once).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rejections {
    pub short_track: usize,
    pub low_triangulation_angle: usize,
    pub high_reprojection_error: usize,
    /// D̂ <= 0: behind the keyframe camera.
    pub not_in_front: usize,
    pub outside_image: usize,
    /// The depth map has no valid value there.
    pub no_metric_depth: usize,
    /// Ratio beyond `mad_k` scaled MADs from the median.
    pub outlier_ratio: usize,
}

/// Statistics of the ratios D / D̂ that were used.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RatioStats {
    /// The scale s (median of the used ratios).
    pub scale: f64,
    /// Median before the MAD rejection (the paper's s, after the other filters).
    pub median_before_rejection: f64,
    /// Median absolute deviation of the used ratios (unscaled).
    pub mad: f64,
    pub p05: f64,
    pub p95: f64,
    /// (p95 - p05) / scale.
    pub relative_spread: f64,
    /// Standard deviation of the median over bootstrap resamples.
    pub bootstrap_std_error: f64,
    /// The used ratios binned (for the release report's histogram).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub histogram: Option<RatioHistogram>,
}

/// Equal-width bins of the used ratios from their minimum to their maximum.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RatioHistogram {
    pub lo: f64,
    pub hi: f64,
    pub counts: Vec<usize>,
}

/// Bins of [`RatioHistogram`].
pub(super) const HISTOGRAM_BINS: usize = 30;

impl RatioHistogram {
    /// `sorted` must be sorted and non-empty.
    pub fn of_sorted(sorted: &[f64], bins: usize) -> Self {
        let (lo, hi) = (sorted[0], sorted[sorted.len() - 1]);
        let mut counts = vec![0; bins];
        let width = (hi - lo) / bins as f64;
        for v in sorted {
            let i = if width > 0.0 {
                (((v - lo) / width) as usize).min(bins - 1)
            } else {
                0
            };
            counts[i] += 1;
        }
        RatioHistogram { lo, hi, counts }
    }
}

/// The per-sequence record of a scale recovery.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScaleDiagnostics {
    /// Distinct 3D points the keyframe observes.
    pub points_observed: usize,
    pub points_used: usize,
    pub rejected: Rejections,
    /// Of the used points, how many had their depth interpolated, and how
    /// many took the nearest pixel.
    pub sampled_bilinear: usize,
    pub sampled_nearest: usize,
    /// `None` when no point was usable.
    pub ratios: Option<RatioStats>,
    /// The keyframe camera used (COLMAP-refined, OpenCV convention).
    pub intrinsics: PinholeIntrinsics,
    pub params: ScaleParams,
}

/// `SEQ/scale/scale.json`: the scale and its diagnostics.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScaleRecord {
    pub scale: f64,
    pub diagnostics: ScaleDiagnostics,
}

/// A recovered scale: metric mm per model unit.
#[derive(Clone, Debug, PartialEq)]
pub struct ScaleRecovery {
    pub scale: f64,
    pub intrinsics: PinholeIntrinsics,
    pub diagnostics: ScaleDiagnostics,
}

#[derive(Debug, thiserror::Error)]
pub enum ScaleError {
    #[error("bad scale params: {0}")]
    Params(String),
    #[error("keyframe camera {camera_id} is {model}, expected PINHOLE")]
    NotPinhole { camera_id: u32, model: &'static str },
    #[error(
        "keyframe depth map is {depth_width}x{depth_height} but the keyframe camera is {width}x{height}"
    )]
    DepthSize {
        depth_width: u32,
        depth_height: u32,
        width: u32,
        height: u32,
    },
    #[error("keyframe image {image_id} is not consistent with the model: {message}")]
    Inconsistent { image_id: u32, message: String },
    #[error("only {used} usable points for the scale (min_points is {min}); rejected: {rejected:?}", rejected = diagnostics.rejected)]
    TooFewPoints {
        used: usize,
        min: usize,
        diagnostics: Box<ScaleDiagnostics>,
    },
    #[error(
        "depth ratios spread over {spread:.3} of the scale between the 5th and 95th percentiles (max_spread is {max})"
    )]
    SpreadTooLarge {
        spread: f64,
        max: f64,
        diagnostics: Box<ScaleDiagnostics>,
    },
}

impl ScaleError {
    /// The diagnostics of a recovery that was refused, to write them anyway.
    pub fn diagnostics(&self) -> Option<&ScaleDiagnostics> {
        match self {
            ScaleError::TooFewPoints { diagnostics, .. }
            | ScaleError::SpreadTooLarge { diagnostics, .. } => Some(diagnostics),
            _ => None,
        }
    }
}

/// Smallest MAD rejection limit, relative to the median ratio: well above
/// the rounding of f32 depth maps (6e-8), far below any real depth noise.
const MAD_FLOOR: f64 = 1e-6;

/// The result of reading a depth map at a continuous position.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DepthSample {
    Bilinear(f64),
    Nearest(f64),
    OutsideImage,
    Invalid,
}

/// The widest angle (degrees) between the keyframe's ray to `point` and the
/// ray of any other image in its track.
fn triangulation_angle_deg(model: &Model, kf_from_world: &Rigid3, point: &Point3D) -> f64 {
    let x = nalgebra::Vector3::from(point.xyz);
    let kf_ray = x - camera_centre(kf_from_world);
    point
        .track
        .iter()
        .filter_map(|t| model.images.get(&t.image_id))
        .map(|im| {
            (x - camera_centre(&im.cam_from_world()))
                .angle(&kf_ray)
                .to_degrees()
        })
        .fold(0.0, f64::max)
}

/// Z of `depth` at `uv` (OpenCV convention), as described in the module doc.
pub(super) fn sample_depth(depth: &XyzImage, uv: &Vector2<f64>) -> DepthSample {
    let (w, h) = (depth.width as f64, depth.height as f64);
    let (x0, y0) = (uv.x.floor(), uv.y.floor());
    if x0 >= 0.0 && y0 >= 0.0 && x0 + 1.0 < w && y0 + 1.0 < h {
        let (xi, yi) = (x0 as u32, y0 as u32);
        let p = [
            depth.get(xi, yi),
            depth.get(xi + 1, yi),
            depth.get(xi, yi + 1),
            depth.get(xi + 1, yi + 1),
        ];
        if p.iter().all(|q| xyz_is_valid(q)) {
            let (tx, ty) = (uv.x - x0, uv.y - y0);
            let z = |i: usize| p[i][2] as f64;
            let top = z(0) * (1.0 - tx) + z(1) * tx;
            let bottom = z(2) * (1.0 - tx) + z(3) * tx;
            return DepthSample::Bilinear(top * (1.0 - ty) + bottom * ty);
        }
    }
    let (xn, yn) = ((uv.x + 0.5).floor(), (uv.y + 0.5).floor());
    if !(xn >= 0.0 && yn >= 0.0 && xn < w && yn < h) {
        return DepthSample::OutsideImage;
    }
    let p = depth.get(xn as u32, yn as u32);
    if xyz_is_valid(p) {
        DepthSample::Nearest(p[2] as f64)
    } else {
        DepthSample::Invalid
    }
}

/// One keyframe point that passed the filters: where it projects in the
/// keyframe, its model depth D̂ and the metric depth D read there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeyframeSample {
    pub point_id: u64,
    pub uv: Vector2<f64>,
    pub model_depth: f64,
    pub metric_depth: f64,
    /// The depth was interpolated (else the nearest pixel).
    pub bilinear: bool,
}

impl KeyframeSample {
    pub fn ratio(&self) -> f64 {
        self.metric_depth / self.model_depth
    }
}

/// The keyframe's points of `model` that pass [`ScaleParams`]' point
/// filters, with their depths (before the MAD rejection), the rejections,
/// and the keyframe camera. The scale recovery and the registration gate
/// both start from these, so they judge the same points.
pub fn keyframe_samples(
    model: &Model,
    keyframe: &Image,
    depth: &XyzImage,
    params: &ScaleParams,
) -> Result<(Vec<KeyframeSample>, Rejections, PinholeIntrinsics), ScaleError> {
    params.validate()?;
    let inconsistent = |message: String| ScaleError::Inconsistent {
        image_id: keyframe.image_id,
        message,
    };
    let camera = model
        .cameras
        .get(&keyframe.camera_id)
        .ok_or_else(|| inconsistent(format!("camera {} is missing", keyframe.camera_id)))?;
    let k = camera.pinhole().ok_or(ScaleError::NotPinhole {
        camera_id: camera.camera_id,
        model: camera.model.name(),
    })?;
    if (depth.width, depth.height) != (k.width, k.height) {
        return Err(ScaleError::DepthSize {
            depth_width: depth.width,
            depth_height: depth.height,
            width: k.width,
            height: k.height,
        });
    }
    let kf_from_world = keyframe.cam_from_world();

    let ids = keyframe.observed_point_ids();
    let mut rejected = Rejections::default();
    let mut samples: Vec<KeyframeSample> = Vec::with_capacity(ids.len());
    for &id in &ids {
        let point = model
            .points3d
            .get(&id)
            .ok_or_else(|| inconsistent(format!("point {id} is missing")))?;
        if point.track.len() < params.min_track_length {
            rejected.short_track += 1;
            continue;
        }
        if !(point.error <= params.max_reprojection_error) {
            rejected.high_reprojection_error += 1;
            continue;
        }
        if params.min_triangulation_angle_deg > 0.0
            && triangulation_angle_deg(model, &kf_from_world, point)
                < params.min_triangulation_angle_deg
        {
            rejected.low_triangulation_angle += 1;
            continue;
        }
        let x_in_kf = kf_from_world.transform_point(&point.xyz.into());
        let Some(uv) = k.project(&x_in_kf) else {
            rejected.not_in_front += 1;
            continue;
        };
        let sample = |metric_depth, bilinear| KeyframeSample {
            point_id: id,
            uv,
            model_depth: x_in_kf.z,
            metric_depth,
            bilinear,
        };
        match sample_depth(depth, &uv) {
            DepthSample::Bilinear(z) => samples.push(sample(z, true)),
            DepthSample::Nearest(z) => samples.push(sample(z, false)),
            DepthSample::OutsideImage => rejected.outside_image += 1,
            DepthSample::Invalid => rejected.no_metric_depth += 1,
        }
    }
    Ok((samples, rejected, k))
}

/// The samples whose ratio is within `mad_k` scaled MADs of the median of
/// all, and the median of all; `None` without samples.
pub fn reject_outlier_ratios(
    samples: &[KeyframeSample],
    mad_k: f64,
) -> Option<(Vec<KeyframeSample>, f64)> {
    if samples.is_empty() {
        return None;
    }
    let mut sorted: Vec<f64> = samples.iter().map(|s| s.ratio()).collect();
    sorted.sort_by(f64::total_cmp);
    let median_all = quantile(&sorted, 0.5);
    // The floor keeps exactly consistent ratios (MAD ~ 0) from being
    // split by the rounding of the f32 depth map.
    let limit = (mad_k * 1.4826 * mad(&sorted, median_all)).max(MAD_FLOOR * median_all.abs());
    let kept = samples
        .iter()
        .filter(|s| (s.ratio() - median_all).abs() <= limit)
        .copied()
        .collect();
    Some((kept, median_all))
}

/// Recovers the metric scale of `model` from the keyframe's metric depth
/// (`depth`: XYZ in the keyframe camera, mm, NaN = unknown), SCARED-C eq. 1
/// with the filters of [`ScaleParams`].
pub fn recover_scale(
    model: &Model,
    keyframe: &Image,
    depth: &XyzImage,
    params: &ScaleParams,
) -> Result<ScaleRecovery, ScaleError> {
    let ids_observed = keyframe.observed_point_ids().len();
    let (all, mut rejected, k) = keyframe_samples(model, keyframe, depth, params)?;
    let mut samples: Vec<(f64, bool)> = Vec::new();
    let mut stats = None;
    if let Some((kept, median_all)) = reject_outlier_ratios(&all, params.mad_k) {
        rejected.outlier_ratio = all.len() - kept.len();
        samples = kept.iter().map(|s| (s.ratio(), s.bilinear)).collect();
        if !samples.is_empty() {
            stats = Some(ratio_stats(&samples, median_all, params));
        }
    }
    let diagnostics = ScaleDiagnostics {
        points_observed: ids_observed,
        points_used: samples.len(),
        rejected,
        sampled_bilinear: samples.iter().filter(|s| s.1).count(),
        sampled_nearest: samples.iter().filter(|s| !s.1).count(),
        ratios: stats.clone(),
        intrinsics: k,
        params: params.clone(),
    };
    let stats = match stats {
        Some(stats) if samples.len() >= params.min_points => stats,
        _ => {
            return Err(ScaleError::TooFewPoints {
                used: samples.len(),
                min: params.min_points,
                diagnostics: Box::new(diagnostics),
            });
        }
    };
    if !(stats.relative_spread <= params.max_spread) {
        return Err(ScaleError::SpreadTooLarge {
            spread: stats.relative_spread,
            max: params.max_spread,
            diagnostics: Box::new(diagnostics),
        });
    }
    Ok(ScaleRecovery {
        scale: stats.scale,
        intrinsics: k,
        diagnostics,
    })
}

fn ratio_stats(samples: &[(f64, bool)], median_all: f64, params: &ScaleParams) -> RatioStats {
    let mut sorted: Vec<f64> = samples.iter().map(|s| s.0).collect();
    sorted.sort_by(f64::total_cmp);
    let scale = quantile(&sorted, 0.5);
    let (p05, p95) = (quantile(&sorted, 0.05), quantile(&sorted, 0.95));
    RatioStats {
        scale,
        median_before_rejection: median_all,
        mad: mad(&sorted, scale),
        p05,
        p95,
        relative_spread: (p95 - p05) / scale,
        bootstrap_std_error: bootstrap_median_std_error(
            &sorted,
            params.bootstrap_samples,
            params.bootstrap_seed,
        ),
        histogram: Some(RatioHistogram::of_sorted(&sorted, HISTOGRAM_BINS)),
    }
}

/// Linear interpolation between order statistics (Hyndman and Fan type 7,
/// numpy's default); `sorted` must be sorted and non-empty.
pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

/// Median absolute deviation from `centre` (unscaled).
pub(crate) fn mad(values: &[f64], centre: f64) -> f64 {
    let mut dev: Vec<f64> = values.iter().map(|v| (v - centre).abs()).collect();
    dev.sort_by(f64::total_cmp);
    quantile(&dev, 0.5)
}

/// SplitMix64 (Steele, Lea and Flood, "Fast splittable pseudorandom number
/// generators", OOPSLA 2014): tiny, seedable, and the same on every platform,
/// so the bootstrap is reproducible. Also the label comparison's
/// (`label_quality`) resampling generator.
pub(crate) struct SplitMix64(pub(crate) u64);

impl SplitMix64 {
    pub(crate) fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in 0..n (Lemire's multiply-shift; the bias is below 2^-32 for
    /// any n this code sees).
    fn below(&mut self, n: usize) -> usize {
        ((self.next() as u128 * n as u128) >> 64) as usize
    }
}

/// Standard error of the median by the bootstrap (Efron 1979): the standard
/// deviation of the medians of `samples` resamples with replacement.
pub(crate) fn bootstrap_median_std_error(values: &[f64], samples: u32, seed: u64) -> f64 {
    let mut rng = SplitMix64(seed);
    let mut buf = vec![0.0; values.len()];
    let medians: Vec<f64> = (0..samples)
        .map(|_| {
            for v in buf.iter_mut() {
                *v = values[rng.below(values.len())];
            }
            buf.sort_by(f64::total_cmp);
            quantile(&buf, 0.5)
        })
        .collect();
    let mean = medians.iter().sum::<f64>() / medians.len() as f64;
    let var = medians.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (medians.len() - 1) as f64;
    var.sqrt()
}

/// One registered frame's metric pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FramePose {
    /// In COLMAP's world frame scaled to mm (SCARED-C eq. 2).
    pub cam_from_world: Rigid3,
    /// Takes keyframe-camera points to this frame's camera points (mm): the
    /// convention of SCARED's `camera-pose`.
    pub frame_from_kf: Rigid3,
}

/// The metric poses of one sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricPoses {
    pub scale: f64,
    /// The refined keyframe camera the poses go with (OpenCV convention).
    pub intrinsics: PinholeIntrinsics,
    /// The keyframe's `cam_from_world`, metric.
    pub keyframe_cam_from_world: Rigid3,
    pub frames: BTreeMap<FrameIndex, FramePose>,
}

impl MetricPoses {
    pub fn new(seq: &RegisteredSequence, recovery: &ScaleRecovery) -> Self {
        Self::from_unscaled(
            &seq.keyframe().cam_from_world(),
            &seq.unscaled_cam_from_world(),
            recovery.scale,
            recovery.intrinsics,
        )
    }

    /// Scales each `cam_from_world` translation by `scale` (eq. 2) and
    /// expresses the frames relative to the keyframe:
    /// `frame_from_kf = frame_from_world * world_from_kf`.
    pub fn from_unscaled(
        kf_cam_from_world: &Rigid3,
        frames: &BTreeMap<FrameIndex, Rigid3>,
        scale: f64,
        intrinsics: PinholeIntrinsics,
    ) -> Self {
        let kf = kf_cam_from_world.with_scaled_translation(scale);
        let world_from_kf = kf.inverse();
        let frames = frames
            .iter()
            .map(|(f, cam_from_world)| {
                let cam_from_world = cam_from_world.with_scaled_translation(scale);
                (
                    *f,
                    FramePose {
                        cam_from_world,
                        frame_from_kf: cam_from_world * world_from_kf,
                    },
                )
            })
            .collect();
        MetricPoses {
            scale,
            intrinsics,
            keyframe_cam_from_world: kf,
            frames,
        }
    }

    pub fn frame_from_kf(&self) -> BTreeMap<FrameIndex, Rigid3> {
        self.frames
            .iter()
            .map(|(f, p)| (*f, p.frame_from_kf))
            .collect()
    }

    /// Writes the poses file (JSON, frames sorted, 4x4 row-major matrices in
    /// mm) through a temporary file renamed into place.
    pub fn write_json(&self, path: &Path) -> Result<(), PosesFileError> {
        let file = PosesFile {
            units: "mm".into(),
            scale: self.scale,
            intrinsics: self.intrinsics,
            keyframe_cam_from_world: rows(&self.keyframe_cam_from_world),
            frames: self
                .frames
                .iter()
                .map(|(f, p)| PosesFileFrame {
                    frame: *f,
                    cam_from_world: rows(&p.cam_from_world),
                    frame_from_kf: rows(&p.frame_from_kf),
                })
                .collect(),
        };
        let mut text = serde_json::to_string_pretty(&file).expect("poses serialise");
        text.push('\n');
        crate::util::write_atomic(path, text.as_bytes()).map_err(|source| PosesFileError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    pub fn read_json(path: &Path) -> Result<Self, PosesFileError> {
        let text = std::fs::read_to_string(path).map_err(|source| PosesFileError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let file: PosesFile =
            serde_json::from_str(&text).map_err(|source| PosesFileError::Json {
                path: path.to_path_buf(),
                source,
            })?;
        if file.units != "mm" {
            return Err(PosesFileError::Units {
                path: path.to_path_buf(),
                units: file.units,
            });
        }
        let rigid = |m: &[[f64; 4]; 4], what: String| {
            Rigid3::from_matrix4(&Matrix4::from_fn(|r, c| m[r][c]), 1e-9).map_err(|source| {
                PosesFileError::NotRigid {
                    path: path.to_path_buf(),
                    what,
                    source,
                }
            })
        };
        let mut frames = BTreeMap::new();
        for f in &file.frames {
            let pose = FramePose {
                cam_from_world: rigid(
                    &f.cam_from_world,
                    format!("frame {} cam_from_world", f.frame),
                )?,
                frame_from_kf: rigid(&f.frame_from_kf, format!("frame {} frame_from_kf", f.frame))?,
            };
            if frames.insert(f.frame, pose).is_some() {
                return Err(PosesFileError::DuplicateFrame {
                    path: path.to_path_buf(),
                    frame: f.frame,
                });
            }
        }
        Ok(MetricPoses {
            scale: file.scale,
            intrinsics: file.intrinsics,
            keyframe_cam_from_world: rigid(
                &file.keyframe_cam_from_world,
                "keyframe_cam_from_world".into(),
            )?,
            frames,
        })
    }
}

fn rows(t: &Rigid3) -> [[f64; 4]; 4] {
    let m = t.to_matrix4();
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// The poses file as written: see [`MetricPoses::write_json`].
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PosesFile {
    units: String,
    scale: f64,
    intrinsics: PinholeIntrinsics,
    keyframe_cam_from_world: [[f64; 4]; 4],
    frames: Vec<PosesFileFrame>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PosesFileFrame {
    frame: FrameIndex,
    cam_from_world: [[f64; 4]; 4],
    frame_from_kf: [[f64; 4]; 4],
}

#[derive(Debug, thiserror::Error)]
pub enum PosesFileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: units are {units:?}, expected \"mm\"")]
    Units { path: PathBuf, units: String },
    #[error("{path}: {what} is not a rigid transform: {source}")]
    NotRigid {
        path: PathBuf,
        what: String,
        source: RigidError,
    },
    #[error("{path}: frame {frame} appears twice")]
    DuplicateFrame { path: PathBuf, frame: FrameIndex },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_counts_every_ratio_once_with_the_maximum_in_the_last_bin() {
        let h = RatioHistogram::of_sorted(&[1.0, 1.5, 1.9, 2.0], 2);
        assert_eq!((h.lo, h.hi), (1.0, 2.0));
        assert_eq!(h.counts, vec![1, 3]);
        assert_eq!(
            RatioHistogram::of_sorted(&[3.0, 3.0], 4).counts,
            vec![2, 0, 0, 0]
        );
    }
    use crate::domain::colmap::{Camera, CameraModel, Point2D, Point3D, TrackElement};
    use nalgebra::{UnitQuaternion, Vector3};

    const W: u32 = 64;
    const H: u32 = 48;

    fn k() -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: W,
            height: H,
            fx: 50.0,
            fy: 52.0,
            cx: 31.2,
            cy: 23.7,
        }
    }

    fn kf_from_world() -> Rigid3 {
        Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.05),
            Vector3::new(0.3, -0.1, 0.5),
        )
    }

    /// A keyframe observing one point per entry of `pixels` (integer pixel,
    /// unscaled depth), each with a track of 3 and error 0.5, and a depth map
    /// holding `scale * depth` at those pixels (NaN elsewhere).
    struct Scene {
        model: Model,
        depth: XyzImage,
    }

    impl Scene {
        fn new(pixels: &[(u32, u32, f64)], scale: f64) -> Scene {
            let (qvec, tvec) = kf_from_world().to_colmap();
            let mut model = Model::default();
            model.cameras.insert(
                1,
                Camera {
                    camera_id: 1,
                    model: CameraModel::Pinhole,
                    width: W as u64,
                    height: H as u64,
                    params: k().to_colmap().to_vec(),
                },
            );
            let mut depth = XyzImage::filled(W, H, [f32::NAN; 3]);
            let mut points2d = Vec::new();
            for (i, &(u, v, z)) in pixels.iter().enumerate() {
                let x_in_kf = k().unproject(u as f64, v as f64, z);
                let xyz = kf_from_world().inverse().transform_point(&x_in_kf);
                let id = 100 + i as u64;
                let track = (0..3)
                    .map(|j| TrackElement {
                        image_id: 1 + j,
                        point2d_idx: i as u32,
                    })
                    .collect();
                model.points3d.insert(
                    id,
                    Point3D {
                        point3d_id: id,
                        xyz: xyz.into(),
                        rgb: [0; 3],
                        error: 0.5,
                        track,
                    },
                );
                points2d.push(Point2D {
                    xy: [u as f64 + 0.5, v as f64 + 0.5],
                    point3d_id: Some(id),
                });
                let m = x_in_kf * scale;
                *depth.get_mut(u, v) = [m.x as f32, m.y as f32, m.z as f32];
            }
            points2d.push(Point2D {
                xy: [1.0, 1.0],
                point3d_id: None,
            });
            model.images.insert(
                1,
                Image {
                    image_id: 1,
                    qvec,
                    tvec,
                    camera_id: 1,
                    name: "keyframe.png".into(),
                    points2d,
                },
            );
            Scene { model, depth }
        }

        fn recover(&self, params: &ScaleParams) -> Result<ScaleRecovery, ScaleError> {
            recover_scale(&self.model, &self.model.images[&1], &self.depth, params)
        }

        fn point_mut(&mut self, i: usize) -> &mut Point3D {
            self.model.points3d.get_mut(&(100 + i as u64)).unwrap()
        }
    }

    /// `n` distinct pixels spread over the image with depths 0.8..1.6.
    fn grid(n: usize) -> Vec<(u32, u32, f64)> {
        (0..n)
            .map(|i| {
                (
                    2 + (i as u32 * 7) % (W - 4),
                    2 + (i as u32 * 5) % (H - 4),
                    0.8 + 0.8 * (i as f64 / n as f64),
                )
            })
            .collect()
    }

    #[test]
    fn exact_scale_on_consistent_depth() {
        let scene = Scene::new(&grid(40), 87.5);
        // Asking for more parallax than any track has rejects every point.
        let strict = ScaleParams {
            min_triangulation_angle_deg: 179.0,
            ..ScaleParams::default()
        };
        let err = scene.recover(&strict).unwrap_err();
        let d = err.diagnostics().expect("diagnostics of a refusal");
        assert_eq!(d.rejected.low_triangulation_angle, d.points_observed);
        let rec = scene.recover(&ScaleParams::default()).unwrap();
        assert!((rec.scale - 87.5).abs() < 1e-4, "{}", rec.scale);
        let d = &rec.diagnostics;
        assert_eq!((d.points_observed, d.points_used), (40, 40));
        assert_eq!(d.rejected, Rejections::default());
        // Neighbours are NaN, so every sample took the nearest pixel.
        assert_eq!((d.sampled_bilinear, d.sampled_nearest), (0, 40));
        let r = d.ratios.as_ref().unwrap();
        assert!(r.relative_spread < 1e-6 && r.bootstrap_std_error < 1e-5);
        assert_eq!(rec.intrinsics, k());
    }

    #[test]
    fn filters_count_each_rejection_reason() {
        let mut px = grid(30);
        px.push((10, 10, -1.0)); // behind the camera
        let mut scene = Scene::new(&px, 10.0);
        scene.point_mut(0).track.truncate(2);
        scene.point_mut(1).error = 5.0;
        // Points 2 and 3: metric depth unknown / a gross outlier.
        let (u, v, _) = px[2];
        *scene.depth.get_mut(u, v) = [f32::NAN; 3];
        let (u, v, _) = px[3];
        scene.depth.get_mut(u, v)[2] *= 3.0;
        // Point 4 moved outside the image (far to the right of the keyframe).
        let far = kf_from_world()
            .inverse()
            .transform_point(&Vector3::new(10.0, 0.0, 1.0));
        scene.point_mut(4).xyz = far.into();
        let rec = scene.recover(&ScaleParams::default()).unwrap();
        let d = &rec.diagnostics;
        let expected = Rejections {
            short_track: 1,
            low_triangulation_angle: 0,
            high_reprojection_error: 1,
            not_in_front: 1,
            outside_image: 1,
            no_metric_depth: 1,
            outlier_ratio: 1,
        };
        assert_eq!(d.rejected, expected);
        assert_eq!(d.points_used, 25);
        assert!((rec.scale - 10.0).abs() < 1e-5);
        // Without the MAD test the outlier would be used.
        assert!((d.ratios.as_ref().unwrap().median_before_rejection - 10.0).abs() < 1e-5);
    }

    #[test]
    fn zero_mad_does_not_reject_rounding_noise() {
        // Exactly consistent ratios differ only by the f32 rounding of the
        // depth map; with a MAD of ~1e-16 the MAD test used to reject some
        // of them as outliers.
        let scene = Scene::new(&grid(5), 3.0);
        let p = ScaleParams {
            min_points: 5,
            ..Default::default()
        };
        let rec = scene.recover(&p).unwrap();
        assert_eq!(rec.diagnostics.rejected.outlier_ratio, 0);
        assert_eq!(rec.diagnostics.points_used, 5);
    }

    #[test]
    fn too_few_points_is_an_error_with_diagnostics() {
        let scene = Scene::new(&grid(5), 3.0);
        let err = scene.recover(&ScaleParams::default()).unwrap_err();
        assert!(
            matches!(
                err,
                ScaleError::TooFewPoints {
                    used: 5,
                    min: 20,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(err.diagnostics().unwrap().points_used, 5);
        let no_points = Scene::new(&[], 3.0);
        let err = no_points.recover(&ScaleParams::default()).unwrap_err();
        assert!(err.diagnostics().unwrap().ratios.is_none());
    }

    #[test]
    fn wide_spread_is_refused() {
        let mut scene = Scene::new(&grid(40), 2.0);
        // Metric depths disagree by a smooth +-40 %: no outliers, just spread.
        for (i, &(u, v, _)) in grid(40).iter().enumerate() {
            scene.depth.get_mut(u, v)[2] *= 0.6 + 0.8 * (i as f32 / 39.0);
        }
        let err = scene.recover(&ScaleParams::default()).unwrap_err();
        assert!(matches!(err, ScaleError::SpreadTooLarge { .. }), "{err}");
        let lenient = ScaleParams {
            max_spread: 1.0,
            ..Default::default()
        };
        assert!(scene.recover(&lenient).is_ok());
    }

    #[test]
    fn bootstrap_is_seeded_and_deterministic() {
        let mut scene = Scene::new(&grid(40), 2.0);
        for (i, &(u, v, _)) in grid(40).iter().enumerate() {
            scene.depth.get_mut(u, v)[2] *= 1.0 + 0.01 * ((i * 7919) % 13) as f32;
        }
        let se = |seed| {
            let p = ScaleParams {
                bootstrap_seed: seed,
                ..Default::default()
            };
            scene
                .recover(&p)
                .unwrap()
                .diagnostics
                .ratios
                .unwrap()
                .bootstrap_std_error
        };
        assert_eq!(se(1), se(1));
        assert_ne!(se(1), se(2));
        assert!(se(1) > 0.0 && se(1) < 0.1);
    }

    #[test]
    fn depth_size_must_match_camera() {
        let mut scene = Scene::new(&grid(30), 2.0);
        scene.depth = XyzImage::filled(W * 2, H * 2, [f32::NAN; 3]);
        assert!(matches!(
            scene.recover(&ScaleParams::default()),
            Err(ScaleError::DepthSize { .. })
        ));
    }

    fn ramp() -> XyzImage {
        // Z = 10 + x + 2 y: linear, so bilinear interpolation is exact.
        let mut d = XyzImage::filled(8, 6, [0.0; 3]);
        for y in 0..6 {
            for x in 0..8 {
                *d.get_mut(x, y) = [0.0, 0.0, 10.0 + x as f32 + 2.0 * y as f32];
            }
        }
        d
    }

    #[test]
    fn sampling_uses_pixel_centres() {
        let d = ramp();
        // A pixel centre returns that pixel's value exactly.
        assert_eq!(
            sample_depth(&d, &Vector2::new(3.0, 2.0)),
            DepthSample::Bilinear(17.0)
        );
        // Between centres: interpolated (not the floor() pixel).
        assert_eq!(
            sample_depth(&d, &Vector2::new(3.25, 2.5)),
            DepthSample::Bilinear(18.25)
        );
        // Past the last centre, only the nearest pixel is there.
        assert_eq!(
            sample_depth(&d, &Vector2::new(7.3, 0.0)),
            DepthSample::Nearest(17.0)
        );
        assert_eq!(
            sample_depth(&d, &Vector2::new(-0.4, 0.0)),
            DepthSample::Nearest(10.0)
        );
        assert_eq!(
            sample_depth(&d, &Vector2::new(-0.6, 0.0)),
            DepthSample::OutsideImage
        );
        assert_eq!(
            sample_depth(&d, &Vector2::new(7.5, 0.0)),
            DepthSample::OutsideImage
        );
    }

    #[test]
    fn sampling_falls_back_to_nearest_next_to_unknown_depth() {
        let mut d = ramp();
        *d.get_mut(4, 2) = [f32::NAN; 3];
        // (3.4, 2.2): neighbour (4, 2) is unknown, nearest is (3, 2).
        assert_eq!(
            sample_depth(&d, &Vector2::new(3.4, 2.2)),
            DepthSample::Nearest(17.0)
        );
        // (3.6, 2.2): the nearest pixel is the unknown one.
        assert_eq!(
            sample_depth(&d, &Vector2::new(3.6, 2.2)),
            DepthSample::Invalid
        );
        // SCARED's all-zero marker is unknown too.
        *d.get_mut(4, 2) = [0.0; 3];
        assert_eq!(
            sample_depth(&d, &Vector2::new(3.6, 2.2)),
            DepthSample::Invalid
        );
    }

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.5), 2.5);
        assert!((quantile(&v, 0.05) - 1.15).abs() < 1e-12);
        assert_eq!(quantile(&[7.0], 0.95), 7.0);
        assert_eq!(mad(&[1.0, 2.0, 3.0, 4.0, 100.0], 3.0), 1.0);
    }

    #[test]
    fn invalid_params_are_refused() {
        let scene = Scene::new(&grid(30), 2.0);
        for p in [
            ScaleParams {
                mad_k: 0.0,
                ..Default::default()
            },
            ScaleParams {
                max_reprojection_error: f64::NAN,
                ..Default::default()
            },
            ScaleParams {
                bootstrap_samples: 1,
                ..Default::default()
            },
        ] {
            assert!(matches!(scene.recover(&p), Err(ScaleError::Params(_))));
        }
        assert!(toml::from_str::<ScaleParams>("mad_k = 2.5\nmin_pointz = 3\n").is_err());
        assert_eq!(
            toml::from_str::<ScaleParams>("mad_k = 2.5\n")
                .unwrap()
                .min_points,
            20
        );
    }

    fn poses() -> MetricPoses {
        let kf = kf_from_world();
        let frames: BTreeMap<FrameIndex, Rigid3> = (0..3)
            .map(|i| {
                let t = Rigid3::from_rotation_translation(
                    UnitQuaternion::from_euler_angles(0.02 * i as f64, 0.1, -0.03),
                    Vector3::new(0.1 * i as f64, 0.2, 0.4),
                );
                (FrameIndex(10 - 3 * i), t)
            })
            .collect();
        MetricPoses::from_unscaled(&kf, &frames, 25.0, k())
    }

    #[test]
    fn metric_frame_from_kf_maps_scaled_points() {
        let p = poses();
        let unscaled_frame = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.02, 0.1, -0.03),
            Vector3::new(0.1, 0.2, 0.4),
        );
        // A world point, seen from the keyframe and from frame 7, scaled to mm.
        let x_world = Vector3::new(0.3, -0.2, 2.0);
        let x_in_kf_mm = kf_from_world().transform_point(&x_world) * 25.0;
        let x_in_frame_mm = unscaled_frame.transform_point(&x_world) * 25.0;
        let got = p.frames[&FrameIndex(7)]
            .frame_from_kf
            .transform_point(&x_in_kf_mm);
        assert!((got - x_in_frame_mm).norm() < 1e-9);
        // Rotation is untouched by scaling (eq. 2).
        assert!(
            (p.frames[&FrameIndex(7)].cam_from_world.rotation_matrix()
                - unscaled_frame.rotation_matrix())
            .abs()
            .max()
                < 1e-15
        );
    }

    #[test]
    fn poses_file_round_trips_sorted() {
        let p = poses();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("poses.json");
        p.write_json(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let order: Vec<usize> = ["\"frame\": 4", "\"frame\": 7", "\"frame\": 10"]
            .iter()
            .map(|s| text.find(s).unwrap())
            .collect();
        assert!(order.windows(2).all(|w| w[0] < w[1]), "frames not sorted");
        let back = MetricPoses::read_json(&path).unwrap();
        assert_eq!(
            back.frames.keys().collect::<Vec<_>>(),
            p.frames.keys().collect::<Vec<_>>()
        );
        for (f, pose) in &p.frames {
            let b = &back.frames[f];
            assert!(
                (b.frame_from_kf.to_matrix4() - pose.frame_from_kf.to_matrix4())
                    .abs()
                    .max()
                    < 1e-12
            );
        }
        assert_eq!(back.intrinsics, p.intrinsics);
        std::fs::write(&path, text.replace("\"mm\"", "\"m\"")).unwrap();
        assert!(matches!(
            MetricPoses::read_json(&path),
            Err(PosesFileError::Units { .. })
        ));
    }
}
