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
use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::{DepthMap, Grid, XyzImage};
use serde::{Deserialize, Serialize};

/// A depth label and the image grid it is on.
#[derive(Clone, Copy, Debug)]
pub enum LabelGrid<'a> {
    /// Z (mm) on the witness's rectified left grid; 0 or non-finite = none.
    Rectified(&'a DepthMap),
    /// Z (mm) on the unrectified (distorted) left image, pixel (u, v) the
    /// point seen at pixel (u, v) of the raw image (SCARED's convention);
    /// 0 or non-finite = none.
    Left(&'a DepthMap),
    /// Z (mm) on a pinhole grid of the left camera: pixel (u, v) holds the
    /// point on the ray K^-1 (u, v, 1) of the given K, distortion not
    /// applied. scaredc's reprojected video-frame labels are on this grid
    /// (their `intrinsics.yaml` says so); 0 or non-finite = none.
    Pinhole(&'a DepthMap, &'a PinholeIntrinsics),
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
            let (k, (xd, yd)) = match label {
                LabelGrid::Pinhole(_, k) => (k, (p.x / p.z, p.y / p.z)),
                _ => (&rig.left, rig.left_distortion.distort(p.x / p.z, p.y / p.z)),
            };
            let (x, y) = (k.fx * xd + k.cx, k.fy * yd + k.cy);
            let l = match label {
                LabelGrid::Left(d) | LabelGrid::Pinhole(d, _) => bilinear(d, x, y, |v| valid_z(*v)),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
    use crate::domain::stereo::rectify::RectifyOptions;
    use crate::domain::witness::matcher::{RawMatch, RejectCounts};
    use crate::domain::witness::{StereoWitness, frame_from_matches};
    use nalgebra::{Matrix3, UnitQuaternion, Vector3};

    /// A rig whose cameras are 3 degrees apart (so rectification rotates
    /// the left camera by about 1.5 degrees, tens of pixels), no distortion,
    /// and a slanted plane Z = 80 + 0.2 X in the left camera: the matches
    /// such a pair would give, and the plane's depth on both grids.
    struct Scene {
        frame: WitnessFrame,
        left_depth: DepthMap,
        rect_depth: DepthMap,
    }

    fn z_on_plane(ray: Vector3<f64>) -> f64 {
        // P = t ray with P.z = 80 + 0.2 P.x.
        80.0 * ray.z / (ray.z - 0.2 * ray.x)
    }

    fn scene() -> Scene {
        let k = PinholeIntrinsics {
            width: 320,
            height: 256,
            fx: 260.0,
            fy: 260.0,
            cx: 160.0,
            cy: 128.0,
        };
        let calib = StereoCalibration {
            left: k,
            left_distortion: Distortion::default(),
            right: PinholeIntrinsics { cx: 170.0, ..k },
            right_distortion: Distortion::default(),
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::from_euler_angles(0.0, 3f64.to_radians(), 0.0),
                Vector3::new(-4.2, 0.0, 0.0),
            ),
        };
        let w = StereoWitness::new(&calib, &RectifyOptions::default()).unwrap();
        let rig = *w.rig();
        let r1 = Matrix3::from_fn(|i, j| rig.rect_left_from_left[i][j]);
        let raw: Vec<RawMatch> = (0..12)
            .flat_map(|j| (0..16).map(move |i| (20 + 18 * i, 20 + 18 * j)))
            .map(|(x, y)| {
                let ray_rect = Vector3::new(
                    (x as f64 - rig.cx) / rig.focal_px,
                    (y as f64 - rig.cy) / rig.focal_px,
                    1.0,
                );
                let ray_left = r1.transpose() * ray_rect;
                let p = ray_left * (z_on_plane(ray_left) / ray_left.z);
                let z_rect = (r1 * p).z;
                RawMatch {
                    x,
                    y,
                    disparity: rig.focal_px * rig.baseline_mm / z_rect + rig.disparity_offset,
                    dy: 0.0,
                    score: 1.0,
                }
            })
            .collect();
        let frame = frame_from_matches(&rig, w.params(), raw.len(), &raw, RejectCounts::default());
        let left_depth = Grid::from_vec(
            k.width,
            k.height,
            (0..k.width * k.height)
                .map(|i| {
                    let ray = Vector3::new(
                        ((i % k.width) as f64 - k.cx) / k.fx,
                        ((i / k.width) as f64 - k.cy) / k.fy,
                        1.0,
                    );
                    z_on_plane(ray) as f32
                })
                .collect(),
        );
        let (rw, rh) = rig.size;
        let rect_depth = Grid::from_vec(
            rw,
            rh,
            (0..rw * rh)
                .map(|i| {
                    let ray_rect = Vector3::new(
                        ((i % rw) as f64 - rig.cx) / rig.focal_px,
                        ((i / rw) as f64 - rig.cy) / rig.focal_px,
                        1.0,
                    );
                    let ray_left = r1.transpose() * ray_rect;
                    let p = ray_left * (z_on_plane(ray_left) / ray_left.z);
                    (r1 * p).z as f32
                })
                .collect(),
        );
        Scene {
            frame,
            left_depth,
            rect_depth,
        }
    }

    /// The true depth on either grid agrees to 1e-4; 2 % more is read as
    /// 1.02; holes are skipped, not blended. Reading the unrectified label
    /// at the rectified pixel instead (no R1^T, no re-projection) would be
    /// off by the plane's slant over ~20 px, several tenths of a percent.
    #[test]
    fn true_depth_agrees_on_both_grids_and_a_scale_is_read_back() {
        let s = scene();
        let n = s.frame.matches.len();
        for label in [
            LabelGrid::Left(&s.left_depth),
            LabelGrid::Rectified(&s.rect_depth),
        ] {
            let a = label_agreement(&s.frame, label).unwrap();
            assert_eq!(a.count, n);
            assert!((a.median_ratio - 1.0).abs() < 1e-4, "{label:?}: {a:?}");
            assert!(a.log_spread < 1e-4 && a.median_ratio_se < 1e-4, "{a:?}");
        }
        let mut scaled = s.left_depth.clone();
        scaled.data.iter_mut().for_each(|z| *z *= 1.02);
        let a = label_agreement(&s.frame, LabelGrid::Left(&scaled)).unwrap();
        assert!((a.median_ratio - 1.02).abs() < 1e-4, "{a:?}");
        // The naive reading, for contrast: the unrectified map at (u, v).
        let mut naive: Vec<f64> = s
            .frame
            .matches
            .iter()
            .map(|m| *s.left_depth.get(m.u as u32, m.v as u32) as f64 / m.depth_mm.unwrap())
            .collect();
        let naive = crate::domain::witness::robust::median(&mut naive).unwrap();
        assert!((naive - 1.0).abs() > 2e-3, "naive ratio {naive}");
        // XYZ with NaN holes: the matches next to a hole drop out.
        let xyz: XyzImage = Grid::from_vec(
            s.left_depth.width,
            s.left_depth.height,
            s.left_depth
                .data
                .iter()
                .enumerate()
                .map(|(i, &z)| {
                    if (i as u32 % s.left_depth.width) < 160 {
                        [f32::NAN; 3]
                    } else {
                        [0.0, 0.0, z]
                    }
                })
                .collect(),
        );
        let a = label_agreement(&s.frame, LabelGrid::LeftXyz(&xyz)).unwrap();
        assert!(a.count > n / 4 && a.count < 3 * n / 4, "{} of {n}", a.count);
        assert!((a.median_ratio - 1.0).abs() < 1e-4, "{a:?}");
        let ratios = label_ratios(&s.frame, LabelGrid::LeftXyz(&xyz));
        assert_eq!(ratios.len(), n);
        assert!(ratios.iter().any(Option::is_none));
    }
}
