//! Disparity in rectified stereo: ground truth from 3-D points and depth
//! from a predicted disparity.
//!
//! Ground truth: points in the *unrectified* left camera (SCARED's keyframe
//! structured-light XYZ, depth reprojected into a frame, synthetic truth) are
//! rotated into the rectified left frame by R1 and projected by P1 and P2;
//! the nearest surface wins per rectified pixel (z-buffer; a point belongs to
//! the pixel whose centre is nearest, OpenCV convention); the disparity is
//! `x_left - x_right` of that point, in rectified pixels. Points that do not
//! project inside both rectified images are dropped (no matcher can find
//! them).
//!
//! Depth from disparity uses the *rectified* focal length and baseline from
//! P2 (`f = P2[0,0]`, `B = -P2[0,3] / P2[0,0]`): `Z = f B / (d - doffs)`,
//! where `doffs = cx_left - cx_right` is 0 for CALIB_ZERO_DISPARITY
//! rectification (then `Z = f B / d`). The published SCARED-C code used the
//! unrectified fx here, which is off by the rectification zoom. Z is along
//! the rectified left optical axis, the frame the ground truth's depth is in.
//!
//! Disparity files (PFM, float TIFF, EXR) are read and written by
//! [`crate::domain::formats::disparity_files`].

use crate::domain::core::types::{DepthMap, Grid, XyzImage, xyz_is_valid};
use crate::domain::stereo::rectify::Rectification;
use nalgebra::{Vector2, Vector3, Vector4};

/// Ground truth on the rectified left image grid.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// `x_left - x_right` in rectified pixels; 0 where no point landed.
    pub disparity: Grid<f32>,
    /// Z in the rectified left frame (mm); 0 where no point landed.
    pub depth: DepthMap,
}

/// Ground truth from points `x_in_left` (unrectified left camera, mm).
///
/// # Panics
/// If the rectification is not horizontal (SCARED's rigs all are).
pub fn ground_truth_from_points(
    points: impl IntoIterator<Item = Vector3<f64>>,
    rect: &Rectification,
) -> GroundTruth {
    assert!(
        rect.is_horizontal(),
        "ground truth needs a horizontal stereo rig"
    );
    let (w, h) = rect.size;
    let mut depth = Grid::filled(w, h, f32::INFINITY);
    let mut disparity = Grid::filled(w, h, 0f32);
    // Both rectified images share the left one's pixel grid.
    let grid = rect.rectified_left();
    for x_in_left in points {
        let x_in_rect = rect.r1 * x_in_left;
        if x_in_rect.z.is_nan() || x_in_rect.z <= 0.0 {
            continue;
        }
        let hp = Vector4::new(x_in_rect.x, x_in_rect.y, x_in_rect.z, 1.0);
        let (pl, pr) = (rect.p1 * hp, rect.p2 * hp);
        let (ul, vl, ur) = (pl.x / pl.z, pl.y / pl.z, pr.x / pr.z);
        let (Some((px, py)), Some(_)) = (
            grid.pixel_of(&Vector2::new(ul, vl)),
            grid.pixel_of(&Vector2::new(ur, vl)),
        ) else {
            continue;
        };
        let z = x_in_rect.z as f32;
        let cell = depth.get_mut(px, py);
        if z < *cell {
            *cell = z;
            *disparity.get_mut(px, py) = (ul - ur) as f32;
        }
    }
    depth
        .data
        .iter_mut()
        .filter(|z| z.is_infinite())
        .for_each(|z| *z = 0.0);
    GroundTruth { disparity, depth }
}

/// Ground truth from a per-pixel XYZ image in the unrectified left camera
/// (invalid points, NaN or all-zero, are skipped).
pub fn ground_truth_from_xyz(xyz: &XyzImage, rect: &Rectification) -> GroundTruth {
    ground_truth_from_points(
        xyz.data
            .iter()
            .filter(|p| xyz_is_valid(p))
            .map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)),
        rect,
    )
}

/// Depth (mm, rectified left frame) of a rectified-left disparity; 0 where
/// the disparity is invalid (0, negative after the offset, or non-finite).
///
/// # Panics
/// If the rectification is not horizontal.
pub fn depth_from_disparity(disparity: &Grid<f32>, rect: &Rectification) -> DepthMap {
    assert!(
        rect.is_horizontal(),
        "depth from disparity needs a horizontal stereo rig"
    );
    let fb = rect.focal_px() * rect.baseline_mm();
    let doffs = rect.disparity_offset();
    Grid::from_vec(
        disparity.width,
        disparity.height,
        disparity
            .data
            .iter()
            .map(|&d| {
                let shifted = d as f64 - doffs;
                if d.is_finite() && d > 0.0 && shifted > 0.0 {
                    (fb / shifted) as f32
                } else {
                    0.0
                }
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
    use crate::domain::stereo::rectify::{RectifyOptions, stereo_rectify};
    use nalgebra::UnitQuaternion;

    fn rig() -> Rectification {
        let k = PinholeIntrinsics {
            width: 80,
            height: 60,
            fx: 100.0,
            fy: 100.0,
            cx: 39.5,
            cy: 29.5,
        };
        let calib = StereoCalibration {
            left: k,
            left_distortion: Distortion::default(),
            right: k,
            right_distortion: Distortion::default(),
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::identity(),
                Vector3::new(-5.0, 0.0, 0.0),
            ),
        };
        stereo_rectify(&calib, &RectifyOptions::default()).unwrap()
    }

    #[test]
    fn ground_truth_keeps_nearest_point_and_rounds_to_pixel_centres() {
        let rect = rig();
        // Both points project to (u, v) = (70.6, 30.2): pixel (71, 30) by
        // rounding (flooring would give 70); the far one at z = 20 loses.
        let near = Vector3::new(3.11, 0.07, 10.0);
        let far = Vector3::new(6.22, 0.14, 20.0);
        let gt = ground_truth_from_points([far, near], &rect);
        let (px, py) = (71, 30);
        assert!((gt.depth.get(px, py) - 10.0).abs() < 1e-6);
        // d = f B / Z = 100 * 5 / 10.
        assert!((gt.disparity.get(px, py) - 50.0).abs() < 1e-4);
        assert_eq!(gt.disparity.data.iter().filter(|&&d| d > 0.0).count(), 1);
        assert_eq!(gt.depth.data.iter().filter(|&&z| z > 0.0).count(), 1);
    }

    #[test]
    fn ground_truth_drops_points_outside_the_right_image_or_behind() {
        let rect = rig();
        // Near the left border at disparity 50: x_right = u - 50 < -0.5.
        let x = (2.0 - 39.5) / 100.0 * 10.0;
        let gt = ground_truth_from_points(
            [Vector3::new(x, 0.0, 10.0), Vector3::new(0.0, 0.0, -5.0)],
            &rect,
        );
        assert!(gt.disparity.data.iter().all(|&d| d == 0.0));
    }

    #[test]
    fn xyz_ground_truth_skips_invalid_points() {
        let rect = rig();
        let xyz = Grid::from_vec(
            3,
            1,
            vec![[0.0, 0.0, 50.0], [f32::NAN, 0.0, 50.0], [0.0, 0.0, 0.0]],
        );
        let gt = ground_truth_from_xyz(&xyz, &rect);
        assert_eq!(gt.depth.data.iter().filter(|&&z| z > 0.0).count(), 1);
    }

    #[test]
    fn depth_round_trips_through_disparity() {
        let rect = rig();
        let gt = ground_truth_from_points([Vector3::new(0.3, -0.2, 42.0)], &rect);
        let z = depth_from_disparity(&gt.disparity, &rect);
        let i = gt.depth.data.iter().position(|&v| v > 0.0).unwrap();
        assert!((z.data[i] - 42.0).abs() < 1e-3, "{}", z.data[i]);
        assert_eq!(z.data.iter().filter(|&&v| v > 0.0).count(), 1);
        let special = Grid::from_vec(3, 1, vec![0.0, f32::NAN, -1.0]);
        assert_eq!(depth_from_disparity(&special, &rect).data, vec![0.0; 3]);
    }

    /// The rectified focal length differs from the unrectified fx when
    /// rectification zooms; depth must use the rectified one.
    #[test]
    fn depth_uses_rectified_focal_and_offset() {
        let mut rect = rig();
        rect.p1[(0, 0)] = 80.0;
        rect.p2[(0, 0)] = 80.0;
        rect.p2[(0, 3)] = -80.0 * 5.0;
        rect.p2[(0, 2)] = rect.p1[(0, 2)] - 3.0;
        // d = f B / Z + doffs = 80 * 5 / 20 + 3 = 23.
        let z = depth_from_disparity(&Grid::from_vec(1, 1, vec![23.0]), &rect);
        assert!((z.data[0] - 20.0).abs() < 1e-5, "{}", z.data[0]);
    }
}
