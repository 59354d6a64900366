//! The keyframe's structured-light depth, with holes where a real
//! structured-light scan has none.
//!
//! SCARED's keyframe depth comes from a structured-light projector beside the
//! endoscope; the maps are dense but have holes (Allan et al. 2021). Holes
//! here: rays that miss; grazing surfaces (pattern too foreshortened to
//! decode, incidence beyond 72 degrees); surface the projector cannot see
//! (its shadow behind occluding folds, cast from an offset projector);
//! a margin along the image border; and a few random blobs (specular or
//! low-albedo spots where decoding fails). The right map holds the right
//! camera's points with the same holes: a right pixel is valid only where
//! its surface point is valid in the left map.
//!
//! Then the scan's error ([`super::scan_error`]): white noise, a smooth
//! bias and outliers along each ray, and holes where the keyframe image is
//! specular. The right map holds the same erroneous points as the left (one
//! scan seen from two cameras).

use super::render::{RayCamera, View, cast};
use super::rng::SplitMix64;
use super::scan_error::{ScanError, ScanPixel};
use super::scene::Scene;
use crate::domain::core::geometry::Rigid3;
use crate::domain::core::types::{Grid, XyzImage};
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

/// Beyond this incidence angle the pattern cannot be decoded.
const MAX_INCIDENCE_DEG: f64 = 72.0;
/// Invalid margin along the image border, as a fraction of the width.
const BORDER_FRACTION: f64 = 0.015;
/// Projector offset from the left camera centre (mm).
const PROJECTOR_OFFSET_MM: f64 = 8.0;
/// Two points further apart than this are different surface points.
const SAME_POINT_MM: f64 = 0.3;

const NAN3: [f32; 3] = [f32::NAN; 3];

/// Camera-frame point of pixel (u, v) at depth `z`.
fn point(camera: &RayCamera, u: u32, v: u32, z: f32) -> Vector3<f64> {
    camera.ray(u, v) * z as f64
}

fn to_f32(x: &Vector3<f64>) -> [f32; 3] {
    [x.x as f32, x.y as f32, x.z as f32]
}

/// Pixels that are far enough from the border and outside every blob.
fn decodable_mask(width: u32, height: u32, rng: &mut SplitMix64) -> Grid<bool> {
    let margin = (BORDER_FRACTION * width as f64).round().max(1.0);
    let blobs: Vec<(Vector2<f64>, f64, f64, f64)> = (0..rng.range(3.0, 7.0) as usize)
        .map(|_| {
            let c = Vector2::new(rng.range(0.0, width as f64), rng.range(0.0, height as f64));
            let (a, b) = (
                rng.range(0.015, 0.05) * width as f64,
                rng.range(0.015, 0.05) * width as f64,
            );
            (c, a, b, rng.range(0.0, std::f64::consts::PI))
        })
        .collect();
    let data = (0..height)
        .flat_map(|v| (0..width).map(move |u| (u, v)))
        .map(|(u, v)| {
            let (x, y) = (u as f64, v as f64);
            let inside = x >= margin
                && y >= margin
                && x < width as f64 - margin
                && y < height as f64 - margin;
            inside
                && blobs.iter().all(|(c, a, b, rot)| {
                    let d = nalgebra::Rotation2::new(-rot) * (Vector2::new(x, y) - c);
                    (d.x / a).powi(2) + (d.y / b).powi(2) > 1.0
                })
        })
        .collect();
    Grid::from_vec(width, height, data)
}

/// Left and right keyframe XYZ maps (camera frames, mm, holes NaN) from the
/// rendered keyframe views.
pub fn keyframe_depth(
    scene: &Scene,
    cameras: [&RayCamera; 2],
    views: [&View; 2],
    kf_cam_from_world: &Rigid3,
    right_from_left: &Rigid3,
    scan_error: &ScanError,
    rng: &mut SplitMix64,
) -> [XyzImage; 2] {
    let [left_cam, right_cam] = cameras;
    let [left_view, right_view] = views;
    let (w, h) = (left_cam.intrinsics.width, left_cam.intrinsics.height);
    let decodable = decodable_mask(w, h, rng);
    let angle = rng.range(0.0, std::f64::consts::TAU);
    let field = scan_error.field(w, h, rng);
    let projector_in_cam = Vector3::new(angle.cos(), angle.sin(), 0.0) * PROJECTOR_OFFSET_MM;
    let world_from_cam = kf_cam_from_world.inverse();
    let projector = world_from_cam.transform_point(&projector_in_cam);
    let min_cos = MAX_INCIDENCE_DEG.to_radians().cos() as f32;
    let left: Vec<[f32; 3]> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (u, v) = (i % w, i / w);
            let z = *left_view.depth.get(u, v);
            if z <= 0.0 || *left_view.cos_incidence.get(u, v) < min_cos || !decodable.get(u, v) {
                return NAN3;
            }
            let x_in_cam = point(left_cam, u, v, z);
            let x = world_from_cam.transform_point(&x_in_cam);
            // In the projector's shadow if its ray meets the tissue first.
            let lit = cast(scene, &projector, &(x - projector))
                .is_some_and(|hit| (1.0 - hit.t) * (x - projector).norm() < SAME_POINT_MM);
            if lit { to_f32(&x_in_cam) } else { NAN3 }
        })
        .collect();
    let exact_left = Grid::from_vec(w, h, left);
    // The scan's error per left pixel (1 = exact; 0 = a hole).
    let factors: Vec<f64> = (0..w * h)
        .into_par_iter()
        .map(
            |i| match field.at(i % w, i / w, *left_view.rgb.get(i % w, i / w)) {
                ScanPixel::Factor(f) => f,
                ScanPixel::Hole => 0.0,
            },
        )
        .collect();
    let factors = Grid::from_vec(w, h, factors);
    let left = Grid::from_vec(
        w,
        h,
        (exact_left.data.iter().zip(&factors.data))
            .map(|(p, &f)| {
                if f > 0.0 {
                    p.map(|c| (c as f64 * f) as f32)
                } else {
                    NAN3
                }
            })
            .collect(),
    );
    let (rw, rh) = (right_cam.intrinsics.width, right_cam.intrinsics.height);
    let left_from_right = right_from_left.inverse();
    let right = (0..rw * rh)
        .into_par_iter()
        .map(|i| {
            let (u, v) = (i % rw, i / rw);
            let z = *right_view.depth.get(u, v);
            if z <= 0.0 || *right_view.cos_incidence.get(u, v) < min_cos {
                return NAN3;
            }
            let x_in_right = point(right_cam, u, v, z);
            let x_in_left = left_from_right.transform_point(&x_in_right);
            let seen = left_cam
                .project(&x_in_left)
                .and_then(|uv| left_cam.intrinsics.pixel_of(&uv));
            let valid = seen.filter(|&(lu, lv)| {
                let p = exact_left.get(lu, lv);
                p[2].is_finite()
                    && *factors.get(lu, lv) > 0.0
                    && ((p[2] as f64) - x_in_left.z).abs() < SAME_POINT_MM + 0.02 * x_in_left.z
            });
            match valid {
                // The same scanned point as the left pixel's, error included.
                Some((lu, lv)) => {
                    let scanned = x_in_left * *factors.get(lu, lv);
                    to_f32(&right_from_left.transform_point(&scanned))
                }
                None => NAN3,
            }
        })
        .collect();
    [left, Grid::from_vec(rw, rh, right)]
}
