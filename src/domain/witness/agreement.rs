//! How well a depth map agrees with the stereo witness's depth: the median
//! of label / stereo over the matches, its robust spread and its standard
//! error.
//!
//! The comparison is made on the rays of the matches. A match at rectified
//! left pixel (u, v) with depth Z = f B / d is the point Z (u - cx, v - cy,
//! f) / f of the rectified left camera; R1^T takes it to the unrectified
//! left camera, where SCARED's depth (and every scaredc depth label) lives.
//! Projecting it with the left intrinsics and distortion gives the label
//! pixel, whose depth is read bilinearly from its four neighbours (all four
//! must be valid: a hole's edge, or a depth edge, gives no sample rather
//! than a blend). The ratio is of depths along the camera's z axis, which
//! for one ray equals the ratio of ranges. A label on the witness's own
//! rectified grid is read at (u, v) directly.
//!
//! Statistics on the log ratio (scale errors multiply): the median, the
//! normalised MAD as the spread, and the median's large-sample standard
//! error ([`super::robust`]), so a frame's ratio is reported as
//! `median_ratio +- median_ratio_se`. The standard error treats the matches
//! as independent; neighbouring matches share texture and label error, so
//! it is a lower bound, and it says nothing about errors common to the
//! whole frame (a wrong baseline scales every stereo depth alike).

use super::WitnessFrame;
use super::robust::{median, median_standard_error, sigma_mad};
use crate::domain::core::types::{DepthMap, Grid, XyzImage};
use serde::{Deserialize, Serialize};

/// A depth label and the image grid it is on.
#[derive(Clone, Copy, Debug)]
pub enum LabelGrid<'a> {
    /// Z (mm) on the witness's rectified left grid; 0 or non-finite = none.
    Rectified(&'a DepthMap),
    /// Z (mm) on the unrectified (distorted) left image: SCARED's frame and
    /// that of scaredc's depth labels; 0 or non-finite = none.
    Left(&'a DepthMap),
    /// XYZ (mm) in the unrectified left camera, as SCARED's
    /// `left_depth_map.tiff` ([`crate::domain::dataset::scared::read_keyframe_depth`]);
    /// NaN or all-zero = none.
    LeftXyz(&'a XyzImage),
}

/// Agreement of a label with the stereo depth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Agreement {
    /// Matches with both a stereo depth and a label sample.
    pub count: usize,
    /// Median of label / stereo.
    pub median_ratio: f64,
    /// 1.4826 MAD of ln(label / stereo): the relative spread.
    pub log_spread: f64,
    /// Standard error of `median_ratio` (module doc).
    pub median_ratio_se: f64,
}

impl Agreement {
    /// |ln median_ratio|: the scale disagreement, symmetric in either direction.
    pub fn abs_log_ratio(&self) -> f64 {
        self.median_ratio.ln().abs()
    }
}

fn valid_z(z: f32) -> Option<f64> {
    (z.is_finite() && z > 0.0).then_some(z as f64)
}

/// Bilinear sample of `z_of` at (x, y) when all four neighbours are valid.
fn bilinear<T>(grid: &Grid<T>, x: f64, y: f64, z_of: impl Fn(&T) -> Option<f64>) -> Option<f64> {
    let (fx, fy) = (x.floor(), y.floor());
    if !(fx >= 0.0 && fy >= 0.0 && fx + 1.0 < grid.width as f64 && fy + 1.0 < grid.height as f64) {
        return None;
    }
    let (ix, iy) = (fx as u32, fy as u32);
    let z00 = z_of(grid.get(ix, iy))?;
    let z10 = z_of(grid.get(ix + 1, iy))?;
    let z01 = z_of(grid.get(ix, iy + 1))?;
    let z11 = z_of(grid.get(ix + 1, iy + 1))?;
    let (ax, ay) = (x - fx, y - fy);
    let top = z00 + ax * (z10 - z00);
    let bottom = z01 + ax * (z11 - z01);
    Some(top + ay * (bottom - top))
}

/// label / stereo for each match (in the frame's match order), `None`
/// where either is missing.
pub fn label_ratios(frame: &WitnessFrame, label: LabelGrid) -> Vec<Option<f64>> {
    let rig = &frame.rig;
    frame
        .matches
        .iter()
        .map(|m| {
            let z = m.depth_mm?;
            if let LabelGrid::Rectified(d) = label {
                return bilinear(d, m.u, m.v, |v| valid_z(*v)).map(|l| l / z);
            }
            let p = rig.left_point(m.u, m.v, z);
            if p.z <= 0.0 {
                return None;
            }
            let (xd, yd) = rig.left_distortion.distort(p.x / p.z, p.y / p.z);
            let (x, y) = (
                rig.left.fx * xd + rig.left.cx,
                rig.left.fy * yd + rig.left.cy,
            );
            let l = match label {
                LabelGrid::Left(d) => bilinear(d, x, y, |v| valid_z(*v)),
                LabelGrid::LeftXyz(xyz) => bilinear(xyz, x, y, |p| {
                    if p.iter().all(|c| c.is_finite()) {
                        valid_z(p[2])
                    } else {
                        None
                    }
                }),
                LabelGrid::Rectified(_) => unreachable!("handled above"),
            }?;
            Some(l / p.z)
        })
        .collect()
}

/// The agreement of `label` with the frame's stereo depth; `None` when no
/// match has both.
pub fn label_agreement(frame: &WitnessFrame, label: LabelGrid) -> Option<Agreement> {
    let mut logs: Vec<f64> = label_ratios(frame, label)
        .into_iter()
        .flatten()
        .map(f64::ln)
        .collect();
    let centre = median(&mut logs)?;
    let spread = sigma_mad(&logs, centre)?;
    let ratio = centre.exp();
    Some(Agreement {
        count: logs.len(),
        median_ratio: ratio,
        log_spread: spread,
        median_ratio_se: ratio * median_standard_error(spread, logs.len()),
    })
}
