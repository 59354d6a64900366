//! Propagation of keyframe XYZ into another camera by a z-buffered point
//! splat: how SCARED made its (misaligned) `scene_points` from the keyframe
//! depth and the kinematic poses.
//!
//! Each point is moved into the destination camera, projected with the
//! distortion, rounded to the nearest pixel and kept if it is the nearest
//! point seen there. Deliberately simple (no hole filling): it reproduces
//! what the original dataset ships, not the production reprojection of
//! SCARED-C in `domain/reproject/reprojector.rs`.

use super::render::RayCamera;
use crate::domain::core::geometry::Rigid3;
use crate::domain::core::types::{Grid, XyzImage, xyz_is_valid};
use nalgebra::Vector3;

/// `points` (in the source camera, invalid = NaN or 0) seen from a camera
/// `dst_from_src` away; unknown pixels are all-zero, as in SCARED.
pub fn splat(points: &XyzImage, dst_from_src: &Rigid3, dst: &RayCamera) -> XyzImage {
    let k = &dst.intrinsics;
    let mut out: XyzImage = Grid::filled(k.width, k.height, [0.0; 3]);
    for p in points.data.iter().filter(|p| xyz_is_valid(p)) {
        let x = dst_from_src.transform_point(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64));
        let Some((u, v)) = dst.project(&x).and_then(|uv| k.pixel_of(&uv)) else {
            continue;
        };
        let cell = out.get_mut(u, v);
        // Strictly nearer wins, so ties keep the earlier point: deterministic.
        if cell[2] == 0.0 || (x.z as f32) < cell[2] {
            *cell = [x.x as f32, x.y as f32, x.z as f32];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::{Distortion, PinholeIntrinsics};
    use nalgebra::UnitQuaternion;

    fn camera() -> RayCamera {
        let k = PinholeIntrinsics {
            width: 40,
            height: 30,
            fx: 50.0,
            fy: 50.0,
            cx: 19.5,
            cy: 14.5,
        };
        RayCamera::new(
            k,
            Distortion {
                k1: -0.01,
                ..Default::default()
            },
        )
    }

    #[test]
    fn identity_splat_reproduces_the_points_and_nearer_points_win() {
        let cam = camera();
        let mut pts: XyzImage = Grid::filled(40, 30, [f32::NAN; 3]);
        for (u, v) in [(3u32, 4u32), (20, 15), (39, 29)] {
            let x = cam.ray(u, v) * 60.0;
            *pts.get_mut(u, v) = [x.x as f32, x.y as f32, x.z as f32];
        }
        let out = splat(&pts, &Rigid3::identity(), &cam);
        assert_eq!(out.data.iter().filter(|p| p[2] > 0.0).count(), 3);
        assert!((out.get(39, 29)[2] - 60.0).abs() < 1e-4);
        assert_eq!(*out.get(0, 0), [0.0; 3]);
        // A nearer point on the same ray replaces a farther one.
        let x = cam.ray(3, 4) * 30.0;
        *pts.get_mut(5, 5) = [x.x as f32, x.y as f32, x.z as f32];
        let out = splat(&pts, &Rigid3::identity(), &cam);
        assert!((out.get(3, 4)[2] - 30.0).abs() < 1e-4);
    }

    #[test]
    fn moved_camera_sees_points_in_its_own_frame() {
        let cam = camera();
        let mut pts: XyzImage = Grid::filled(40, 30, [0.0; 3]);
        *pts.get_mut(20, 15) = [0.0, 0.0, 50.0];
        let dst_from_src = Rigid3::from_rotation_translation(
            UnitQuaternion::identity(),
            Vector3::new(-1.0, 0.0, 5.0),
        );
        let out = splat(&pts, &dst_from_src, &cam);
        let hit: Vec<_> = out
            .data
            .iter()
            .enumerate()
            .filter(|(_, p)| p[2] > 0.0)
            .collect();
        assert_eq!(hit.len(), 1);
        assert_eq!(*hit[0].1, [-1.0, 0.0, 55.0]);
        // -1 mm at 55 mm is -0.909 px left of the centre column 19.5 (distortion is tiny there).
        assert_eq!(hit[0].0 % 40, 19);
    }
}
