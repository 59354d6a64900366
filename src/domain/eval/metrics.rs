//! Stereo evaluation metrics: disparity errors and depth errors, per frame
//! and over a set of frames.
//!
//! Disparity (px): EPE (mean |e|), RMSE, Bad-n (fraction with |e| > n px,
//! n = 1, 2, 3) and KITTI's D1 (A. Geiger et al., CVPR 2012; M. Menze and A.
//! Geiger, CVPR 2015: fraction with |e| > 3 px *and* |e| > 5 % of the true
//! disparity). "Bad-3" and "D1" are different numbers that papers both call
//! the 3-px error; they are kept apart by name here.
//!
//! Depth (mm): the metrics of D. Eigen et al., "Depth map prediction from a
//! single image using a multi-scale deep network", NeurIPS 2014: AbsRel =
//! mean |p - g| / g, SqRel = mean (p - g)^2 / g, RMSE, RMSElog =
//! sqrt(mean (ln p - ln g)^2), MAE, and the threshold accuracies
//! delta < 1.25^k (fraction with max(p/g, g/p) < 1.25^k, k = 1, 2, 3).
//! Fractions are in [0, 1], not percent.
//!
//! A pixel is evaluated when the ground truth is finite and > 0 and the
//! prediction is finite and > 0 (prediction and ground truth must have the
//! same size; a size mismatch is an error, never a crop).
//!
//! Over several frames two summaries are given, labelled: `pooled` (every
//! evaluated pixel of every frame weighs the same) and `mean_of_frames` (each
//! frame's metric, then the mean over frames). Frames whose ground-truth
//! coverage (valid ground-truth pixels / image pixels) is below
//! `min_coverage` (default 10 %) are listed and excluded from both. Coverage
//! depends on the ground truth only, so every method is scored on the same
//! frames; prediction density (evaluated / valid ground truth) is reported
//! per frame.

use crate::domain::core::types::Grid;
use crate::domain::formats::disparity_files::read_disparity;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Default minimum ground-truth coverage of a frame (10 %).
pub const DEFAULT_MIN_COVERAGE: f64 = 0.10;

/// Whether a (prediction, ground truth) pair is evaluated.
#[inline]
pub(super) fn is_valid_pair(pred: f32, gt: f32) -> bool {
    is_valid_gt(gt) && pred.is_finite() && pred > 0.0
}

#[inline]
fn is_valid_gt(gt: f32) -> bool {
    gt.is_finite() && gt > 0.0
}

/// Disparity errors (px; `bad*` and `d1_kitti` are fractions).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DisparityMetrics {
    /// End-point error: mean |pred - gt|.
    pub epe: f64,
    pub rmse: f64,
    /// |e| > 1 px.
    pub bad1: f64,
    /// |e| > 2 px.
    pub bad2: f64,
    /// |e| > 3 px (not KITTI's D1, see `d1_kitti`).
    pub bad3: f64,
    /// KITTI D1: |e| > 3 px and |e| > 0.05 gt.
    pub d1_kitti: f64,
}

/// Depth errors (mm where dimensional; `delta*` are fractions).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse_mm: f64,
    pub rmse_log: f64,
    pub mae_mm: f64,
    /// max(p/g, g/p) < 1.25.
    pub delta_1_25: f64,
    /// max(p/g, g/p) < 1.25^2.
    pub delta_1_25_2: f64,
    /// max(p/g, g/p) < 1.25^3.
    pub delta_1_25_3: f64,
}

/// Running sums of one metric family over evaluated pixels.
pub trait PixelMetric: Default + Clone {
    type Metrics: Clone + Serialize;
    /// Adds one evaluated pixel (both values finite and > 0).
    fn add(&mut self, pred: f64, gt: f64);
    fn merge(&mut self, other: &Self);
    fn count(&self) -> u64;
    /// The metrics of the pixels added so far; `None` if there are none.
    fn metrics(&self) -> Option<Self::Metrics>;
    /// Field-wise mean of per-frame metrics (non-empty slice).
    fn mean(frames: &[Self::Metrics]) -> Self::Metrics;
}

/// Sums behind [`DisparityMetrics`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DisparitySums {
    n: u64,
    abs: f64,
    sq: f64,
    bad: [u64; 3],
    d1: u64,
}

impl PixelMetric for DisparitySums {
    type Metrics = DisparityMetrics;

    fn add(&mut self, pred: f64, gt: f64) {
        let e = (pred - gt).abs();
        self.n += 1;
        self.abs += e;
        self.sq += e * e;
        for (i, b) in self.bad.iter_mut().enumerate() {
            *b += (e > (i + 1) as f64) as u64;
        }
        self.d1 += (e > 3.0 && e > 0.05 * gt) as u64;
    }

    fn merge(&mut self, o: &Self) {
        self.n += o.n;
        self.abs += o.abs;
        self.sq += o.sq;
        for (b, ob) in self.bad.iter_mut().zip(o.bad) {
            *b += ob;
        }
        self.d1 += o.d1;
    }

    fn count(&self) -> u64 {
        self.n
    }

    fn metrics(&self) -> Option<DisparityMetrics> {
        let n = (self.n > 0).then_some(self.n as f64)?;
        Some(DisparityMetrics {
            epe: self.abs / n,
            rmse: (self.sq / n).sqrt(),
            bad1: self.bad[0] as f64 / n,
            bad2: self.bad[1] as f64 / n,
            bad3: self.bad[2] as f64 / n,
            d1_kitti: self.d1 as f64 / n,
        })
    }

    fn mean(frames: &[DisparityMetrics]) -> DisparityMetrics {
        let m = |f: fn(&DisparityMetrics) -> f64| {
            frames.iter().map(f).sum::<f64>() / frames.len() as f64
        };
        DisparityMetrics {
            epe: m(|x| x.epe),
            rmse: m(|x| x.rmse),
            bad1: m(|x| x.bad1),
            bad2: m(|x| x.bad2),
            bad3: m(|x| x.bad3),
            d1_kitti: m(|x| x.d1_kitti),
        }
    }
}

/// Sums behind [`DepthMetrics`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DepthSums {
    n: u64,
    abs_rel: f64,
    sq_rel: f64,
    sq: f64,
    log_sq: f64,
    abs: f64,
    delta: [u64; 3],
}

impl PixelMetric for DepthSums {
    type Metrics = DepthMetrics;

    fn add(&mut self, pred: f64, gt: f64) {
        let e = pred - gt;
        self.n += 1;
        self.abs_rel += e.abs() / gt;
        self.sq_rel += e * e / gt;
        self.sq += e * e;
        self.log_sq += (pred.ln() - gt.ln()).powi(2);
        self.abs += e.abs();
        let ratio = (pred / gt).max(gt / pred);
        for (k, d) in self.delta.iter_mut().enumerate() {
            *d += (ratio < 1.25f64.powi(k as i32 + 1)) as u64;
        }
    }

    fn merge(&mut self, o: &Self) {
        self.n += o.n;
        self.abs_rel += o.abs_rel;
        self.sq_rel += o.sq_rel;
        self.sq += o.sq;
        self.log_sq += o.log_sq;
        self.abs += o.abs;
        for (d, od) in self.delta.iter_mut().zip(o.delta) {
            *d += od;
        }
    }

    fn count(&self) -> u64 {
        self.n
    }

    fn metrics(&self) -> Option<DepthMetrics> {
        let n = (self.n > 0).then_some(self.n as f64)?;
        Some(DepthMetrics {
            abs_rel: self.abs_rel / n,
            sq_rel: self.sq_rel / n,
            rmse_mm: (self.sq / n).sqrt(),
            rmse_log: (self.log_sq / n).sqrt(),
            mae_mm: self.abs / n,
            delta_1_25: self.delta[0] as f64 / n,
            delta_1_25_2: self.delta[1] as f64 / n,
            delta_1_25_3: self.delta[2] as f64 / n,
        })
    }

    fn mean(frames: &[DepthMetrics]) -> DepthMetrics {
        let m =
            |f: fn(&DepthMetrics) -> f64| frames.iter().map(f).sum::<f64>() / frames.len() as f64;
        DepthMetrics {
            abs_rel: m(|x| x.abs_rel),
            sq_rel: m(|x| x.sq_rel),
            rmse_mm: m(|x| x.rmse_mm),
            rmse_log: m(|x| x.rmse_log),
            mae_mm: m(|x| x.mae_mm),
            delta_1_25: m(|x| x.delta_1_25),
            delta_1_25_2: m(|x| x.delta_1_25_2),
            delta_1_25_3: m(|x| x.delta_1_25_3),
        }
    }
}

/// Prediction and ground truth of different sizes.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("prediction is {0}x{1} but ground truth is {2}x{3}")]
pub struct SizeMismatch(pub u32, pub u32, pub u32, pub u32);

/// One frame's evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameEvaluation<M> {
    pub frame: String,
    /// Image pixels.
    pub pixels: u64,
    /// Pixels with valid ground truth.
    pub gt_pixels: u64,
    /// Pixels evaluated (ground truth and prediction valid).
    pub evaluated_pixels: u64,
    /// gt_pixels / pixels.
    pub gt_coverage: f64,
    /// evaluated_pixels / gt_pixels (0 without ground truth).
    pub prediction_density: f64,
    /// `None` when no pixel could be evaluated.
    pub metrics: Option<M>,
}

/// Evaluates one frame, returning its report and its sums for pooling.
pub fn evaluate_frame<S: PixelMetric>(
    frame: &str,
    pred: &Grid<f32>,
    gt: &Grid<f32>,
) -> Result<(FrameEvaluation<S::Metrics>, S), SizeMismatch> {
    if (pred.width, pred.height) != (gt.width, gt.height) {
        return Err(SizeMismatch(pred.width, pred.height, gt.width, gt.height));
    }
    let mut sums = S::default();
    let mut gt_pixels = 0u64;
    for (&p, &g) in pred.data.iter().zip(&gt.data) {
        if is_valid_gt(g) {
            gt_pixels += 1;
            if is_valid_pair(p, g) {
                sums.add(p as f64, g as f64);
            }
        }
    }
    let pixels = gt.data.len() as u64;
    let report = FrameEvaluation {
        frame: frame.to_string(),
        pixels,
        gt_pixels,
        evaluated_pixels: sums.count(),
        gt_coverage: gt_pixels as f64 / pixels.max(1) as f64,
        prediction_density: if gt_pixels == 0 {
            0.0
        } else {
            sums.count() as f64 / gt_pixels as f64
        },
        metrics: sums.metrics(),
    };
    Ok((report, sums))
}

/// Summary over frames; `pooled` and `mean_of_frames` are `None` when no
/// included frame had an evaluated pixel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary<M> {
    pub min_coverage: f64,
    /// All evaluated pixels of the included frames, pooled.
    pub pooled: Option<M>,
    /// Mean over included frames (with metrics) of each frame's metrics.
    pub mean_of_frames: Option<M>,
    /// Included frames that contributed metrics.
    pub frames_used: usize,
    /// Frames excluded for ground-truth coverage below `min_coverage`.
    pub excluded: Vec<String>,
    /// Every frame, included or not, in the order added.
    pub frames: Vec<FrameEvaluation<M>>,
}

/// Accumulates frames into a [`Summary`].
#[derive(Clone, Debug)]
pub struct Accumulator<S: PixelMetric> {
    min_coverage: f64,
    pooled: S,
    frames: Vec<FrameEvaluation<S::Metrics>>,
    used: Vec<S::Metrics>,
    excluded: Vec<String>,
}

/// Accumulates disparity metrics.
pub type DisparityAccumulator = Accumulator<DisparitySums>;
/// Accumulates depth metrics.
pub type DepthAccumulator = Accumulator<DepthSums>;

impl<S: PixelMetric> Accumulator<S> {
    /// `min_coverage` in [0, 1]: see [`DEFAULT_MIN_COVERAGE`].
    pub fn new(min_coverage: f64) -> Self {
        Accumulator {
            min_coverage,
            pooled: S::default(),
            frames: Vec::new(),
            used: Vec::new(),
            excluded: Vec::new(),
        }
    }

    /// Evaluates and records one frame; returns its report.
    pub fn add_frame(
        &mut self,
        frame: &str,
        pred: &Grid<f32>,
        gt: &Grid<f32>,
    ) -> Result<&FrameEvaluation<S::Metrics>, SizeMismatch> {
        let (report, sums) = evaluate_frame::<S>(frame, pred, gt)?;
        if report.gt_coverage < self.min_coverage {
            self.excluded.push(frame.to_string());
        } else if let Some(m) = &report.metrics {
            self.pooled.merge(&sums);
            self.used.push(m.clone());
        }
        self.frames.push(report);
        Ok(self.frames.last().expect("just pushed"))
    }

    pub fn summary(&self) -> Summary<S::Metrics> {
        Summary {
            min_coverage: self.min_coverage,
            pooled: self.pooled.metrics(),
            mean_of_frames: (!self.used.is_empty()).then(|| S::mean(&self.used)),
            frames_used: self.used.len(),
            excluded: self.excluded.clone(),
            frames: self.frames.clone(),
        }
    }
}

impl<S: PixelMetric> Default for Accumulator<S> {
    fn default() -> Self {
        Self::new(DEFAULT_MIN_COVERAGE)
    }
}

/// The "evaluate one disparity" utility: a predicted disparity file against
/// a ground-truth disparity file (0 or non-finite = invalid in either).
pub fn evaluate_disparity_files(
    pred: &Path,
    gt: &Path,
) -> anyhow::Result<FrameEvaluation<DisparityMetrics>> {
    let p = read_disparity(pred).context("cannot read predicted disparity")?;
    let g = read_disparity(gt).context("cannot read ground-truth disparity")?;
    let name = pred
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let (report, _) = evaluate_frame::<DisparitySums>(&name, &p, &g)
        .with_context(|| format!("cannot compare {} with {}", pred.display(), gt.display()))?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::formats::disparity_files::write_pfm;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    fn grid(v: &[f32]) -> Grid<f32> {
        Grid::from_vec(v.len() as u32, 1, v.to_vec())
    }

    #[test]
    fn disparity_metrics_by_hand() {
        // errors: 0.5, 1.5, 2.5, 4 (gt 100: 4 < 5 % of 100 -> not D1), 4 (gt 10 -> D1)
        let gt = grid(&[10.0, 10.0, 10.0, 100.0, 10.0]);
        let pred = grid(&[10.5, 8.5, 12.5, 104.0, 14.0]);
        let (r, _) = evaluate_frame::<DisparitySums>("f", &pred, &gt).unwrap();
        let m = r.metrics.unwrap();
        assert!(close(m.epe, (0.5 + 1.5 + 2.5 + 4.0 + 4.0) / 5.0));
        assert!(close(
            m.rmse,
            ((0.25 + 2.25 + 6.25 + 16.0 + 16.0) / 5.0f64).sqrt()
        ));
        assert!(close(m.bad1, 4.0 / 5.0));
        assert!(close(m.bad2, 3.0 / 5.0));
        assert!(close(m.bad3, 2.0 / 5.0));
        assert!(close(m.d1_kitti, 1.0 / 5.0));
    }

    #[test]
    fn errors_exactly_at_thresholds_are_not_bad() {
        let gt = grid(&[10.0, 10.0, 10.0]);
        let (r, _) = evaluate_frame::<DisparitySums>("f", &grid(&[11.0, 12.0, 13.0]), &gt).unwrap();
        let m = r.metrics.unwrap();
        // Errors 1, 2, 3: each equal to one threshold and above the lower ones.
        assert!(close(m.bad1, 2.0 / 3.0) && close(m.bad2, 1.0 / 3.0) && close(m.bad3, 0.0));
    }

    #[test]
    fn depth_metrics_by_hand() {
        let gt = grid(&[10.0, 20.0, 40.0]);
        let pred = grid(&[12.0, 15.0, 40.0]);
        let (r, _) = evaluate_frame::<DepthSums>("f", &pred, &gt).unwrap();
        let m = r.metrics.unwrap();
        assert!(close(m.abs_rel, (0.2 + 0.25 + 0.0) / 3.0));
        assert!(close(m.sq_rel, (4.0 / 10.0 + 25.0 / 20.0) / 3.0));
        assert!(close(m.rmse_mm, ((4.0 + 25.0) / 3.0f64).sqrt()));
        assert!(close(m.mae_mm, 7.0 / 3.0));
        let l = |p: f64, g: f64| (p.ln() - g.ln()).powi(2);
        assert!(close(
            m.rmse_log,
            ((l(12.0, 10.0) + l(15.0, 20.0)) / 3.0).sqrt()
        ));
        // ratios 1.2, 1.333, 1.0: < 1.25 for two, < 1.5625 for all.
        assert!(
            close(m.delta_1_25, 2.0 / 3.0)
                && close(m.delta_1_25_2, 1.0)
                && close(m.delta_1_25_3, 1.0)
        );
    }

    #[test]
    fn invalid_pixels_are_skipped_on_either_side() {
        let gt = grid(&[10.0, 0.0, f32::NAN, 10.0, 10.0, -1.0, 10.0]);
        let pred = grid(&[11.0, 5.0, 5.0, 0.0, f32::INFINITY, 5.0, -2.0]);
        let (r, _) = evaluate_frame::<DisparitySums>("f", &pred, &gt).unwrap();
        assert_eq!((r.pixels, r.gt_pixels, r.evaluated_pixels), (7, 4, 1));
        assert!(close(r.gt_coverage, 4.0 / 7.0) && close(r.prediction_density, 0.25));
        assert!(close(r.metrics.unwrap().epe, 1.0));
        let none = evaluate_frame::<DisparitySums>("f", &grid(&[0.0]), &grid(&[1.0]))
            .unwrap()
            .0;
        assert_eq!(none.metrics, None);
        assert_eq!(
            evaluate_frame::<DisparitySums>("f", &grid(&[1.0]), &grid(&[1.0, 2.0])).unwrap_err(),
            SizeMismatch(1, 1, 2, 1)
        );
    }

    #[test]
    fn pooled_and_mean_of_frames_differ_and_low_coverage_is_excluded() {
        let mut acc = DisparityAccumulator::new(0.5);
        // Frame a: 4 pixels, error 1 each. Frame b: 1 pixel of 2 valid, error 3 (coverage 0.5, kept).
        acc.add_frame(
            "a",
            &grid(&[2.0, 2.0, 2.0, 2.0]),
            &grid(&[1.0, 1.0, 1.0, 1.0]),
        )
        .unwrap();
        acc.add_frame(
            "b",
            &grid(&[4.0, 0.0, 0.0, 0.0]),
            &grid(&[1.0, 1.0, 0.0, 0.0]),
        )
        .unwrap();
        // Frame c: coverage 0.25 < 0.5, excluded although it has an error of 100.
        let c = acc
            .add_frame(
                "c",
                &grid(&[101.0, 0.0, 0.0, 0.0]),
                &grid(&[1.0, 0.0, 0.0, 0.0]),
            )
            .unwrap();
        assert!(close(c.gt_coverage, 0.25));
        let s = acc.summary();
        assert!(close(s.pooled.unwrap().epe, (4.0 + 3.0) / 5.0));
        assert!(close(s.mean_of_frames.unwrap().epe, (1.0 + 3.0) / 2.0));
        assert_eq!(s.frames_used, 2);
        assert_eq!(s.excluded, vec!["c".to_string()]);
        assert_eq!(s.frames.len(), 3);
        let json = serde_json::to_value(&s).unwrap();
        assert!(json["pooled"]["epe"].is_number() && json["mean_of_frames"]["bad3"].is_number());
        assert_eq!(DepthAccumulator::default().summary().pooled, None);
    }

    #[test]
    fn evaluate_files_reads_pfm_pairs() {
        let dir = tempfile::tempdir().unwrap();
        let (p, g) = (dir.path().join("pred.pfm"), dir.path().join("gt.pfm"));
        write_pfm(&p, &grid(&[10.0, 20.0, 0.0])).unwrap();
        write_pfm(&g, &grid(&[10.5, 20.0, 7.0])).unwrap();
        let r = evaluate_disparity_files(&p, &g).unwrap();
        assert_eq!(r.evaluated_pixels, 2);
        assert!(close(r.metrics.unwrap().epe, 0.25));
        let err = evaluate_disparity_files(&dir.path().join("nope.pfm"), &g).unwrap_err();
        assert!(format!("{err:#}").contains("nope.pfm"), "{err:#}");
    }
}
