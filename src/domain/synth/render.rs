//! Ray casting of the synthetic tissue into distorted SCARED cameras.
//!
//! Each output pixel is undistorted to a ray exactly (Newton's method on
//! OpenCV's Brown-Conrady model), so the images carry the calibration's real
//! distortion. Rays are intersected with the height field by conservative
//! marching in the spirit of sphere tracing (Hart, "Sphere tracing", The Visual
//! Computer 1996): along a ray `p(t) = o + t d` the gap `g(t) = p_z - f(p_xy)`
//! changes no faster than `d_z + L |d_xy|` where `L` bounds the slope, so a
//! step of `-g / (d_z + L |d_xy|)` cannot cross the surface and the *first*
//! hit (the visible one at occlusion edges) is found. Near the surface a
//! Newton step and an Illinois regula-falsi bracket finish the root.
//!
//! Sub-pixel care: the texture is sampled through its mipmap at the pixel's
//! footprint from ray differentials (Igehy, "Tracing ray differentials",
//! SIGGRAPH 1999), and pixels at depth discontinuities are re-rendered with
//! 2x2 supersampling so occlusion edges are anti-aliased.
//!
//! The true depth of a pixel is the camera-frame Z of the surface hit by the
//! ray through the pixel centre. Rows render in parallel with rayon; every
//! pixel is a pure function of its inputs, so output does not depend on
//! scheduling.

use super::rng::hash_gaussian;
use super::scene::{Albedo, Gloss, Scene, Surface};
use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3};
use crate::domain::core::types::{DepthMap, Grid, RgbImage};
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

/// Undistorts OpenCV-normalised distorted coordinates (x_d, y_d) to the ideal
/// pinhole coordinates (x, y) with `distortion.distort(x, y) = (x_d, y_d)`.
///
/// Newton's method with the analytic Jacobian: SCARED's distortion is mild
/// (|k1| < 0.01), so three or four iterations reach machine precision.
pub fn undistort(distortion: &Distortion, xd: f64, yd: f64) -> (f64, f64) {
    let Distortion { k1, k2, p1, p2, k3 } = *distortion;
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let (fx, fy) = distortion.distort(x, y);
        let (ex, ey) = (fx - xd, fy - yd);
        if ex.abs().max(ey.abs()) < 1e-15 {
            break;
        }
        let r2 = x * x + y * y;
        let radial = 1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2;
        let dradial = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r2 * r2; // d radial / d r2
        let j11 = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x;
        let j12 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
        let j21 = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y;
        let j22 = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x;
        let det = j11 * j22 - j12 * j21;
        x -= (j22 * ex - j12 * ey) / det;
        y -= (j11 * ey - j21 * ex) / det;
    }
    (x, y)
}

/// A distorted camera: intrinsics, distortion and the precomputed ray of
/// every pixel centre (undistorted normalised coordinates, ray = (x, y, 1)).
/// (Not COLMAP's camera model, `domain::colmap::CameraModel`, which names
/// a parameterisation.)
pub struct RayCamera {
    pub intrinsics: PinholeIntrinsics,
    pub distortion: Distortion,
    rays: Vec<[f64; 2]>,
}

impl RayCamera {
    pub fn new(intrinsics: PinholeIntrinsics, distortion: Distortion) -> Self {
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        let mut rays = vec![[0.0; 2]; w * h];
        rays.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            for (u, r) in row.iter_mut().enumerate() {
                *r = Self::ray_at(&intrinsics, &distortion, u as f64, v as f64);
            }
        });
        RayCamera {
            intrinsics,
            distortion,
            rays,
        }
    }

    fn ray_at(k: &PinholeIntrinsics, d: &Distortion, u: f64, v: f64) -> [f64; 2] {
        let (x, y) = undistort(d, (u - k.cx) / k.fx, (v - k.cy) / k.fy);
        [x, y]
    }

    /// Ray (x, y, 1) of pixel centre (u, v): a point at depth Z is Z * ray.
    #[inline]
    pub fn ray(&self, u: u32, v: u32) -> Vector3<f64> {
        let [x, y] = self.rays[v as usize * self.intrinsics.width as usize + u as usize];
        Vector3::new(x, y, 1.0)
    }

    /// Ray through any sub-pixel position.
    pub fn ray_subpixel(&self, u: f64, v: f64) -> Vector3<f64> {
        let [x, y] = Self::ray_at(&self.intrinsics, &self.distortion, u, v);
        Vector3::new(x, y, 1.0)
    }

    /// Distorted pixel position of a camera-frame point (OpenCV's
    /// projectPoints), or `None` behind the camera.
    pub fn project(&self, x_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if x_in_cam.z <= 0.0 {
            return None;
        }
        let (xd, yd) = self
            .distortion
            .distort(x_in_cam.x / x_in_cam.z, x_in_cam.y / x_in_cam.z);
        let k = &self.intrinsics;
        Some(Vector2::new(k.fx * xd + k.cx, k.fy * yd + k.cy))
    }
}

/// Where a ray meets the surface.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Ray parameter: the hit is `origin + t * dir`.
    pub t: f64,
    pub point: Vector3<f64>,
    /// Unit normal on the side the ray came from.
    pub normal: Vector3<f64>,
    /// The hit is on the instrument shaft, not on the tissue.
    pub on_instrument: bool,
}

const MAX_STEPS: usize = 400;
/// Gap (mm) below which the ray is on the surface.
const HIT_EPS_MM: f64 = 1e-5;
/// Smallest step (mm): stops the march from crawling past a silhouette,
/// where the gap has a maximum just below zero; it can only miss slivers of
/// tissue thinner than this along the ray.
const MIN_STEP_MM: f64 = 2e-3;
/// Below this gap (mm) Newton steps take over from conservative ones.
const NEWTON_ZONE_MM: f64 = 0.3;

/// First intersection of the ray `origin + t dir` (t > 0) with the scene:
/// the tissue, or the instrument shaft in front of it when there is one.
/// `dir` must point forward into the scene (`dir.z > 0`); the tissue is a
/// height field seen from below.
pub fn cast(scene: &Scene, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
    let tissue = cast_tissue(scene, origin, dir);
    let Some(instrument) = &scene.instrument else {
        return tissue;
    };
    match (instrument.intersect(origin, dir), tissue) {
        (Some(t), tissue) if tissue.is_none_or(|h| t < h.t) => {
            let point = origin + dir * t;
            Some(Hit {
                t,
                point,
                normal: instrument.normal_at(&point),
                on_instrument: true,
            })
        }
        (_, tissue) => tissue,
    }
}

/// First intersection of the ray with the tissue surface alone.
fn cast_tissue(scene: &Scene, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
    if dir.z <= 0.0 {
        return None;
    }
    let dxy = Vector2::new(dir.x, dir.y);
    let dxy_norm = dxy.norm();
    let gap = |t: f64| {
        let p = origin + dir * t;
        let h = scene.height(Vector2::new(p.x, p.y));
        (p.z - h.z, dir.z - h.grad.dot(&dxy), p)
    };
    let mut t = ((scene.z_min() - origin.z) / dir.z).max(0.0);
    let (mut g, mut dg, mut p) = gap(t);
    if g >= 0.0 {
        // Origin under the surface: the camera is inside the tissue.
        return None;
    }
    let max_xy_step = if dxy_norm > 0.0 {
        Surface::SAFE_RADIUS_MM / dxy_norm
    } else {
        f64::INFINITY
    };
    for _ in 0..MAX_STEPS {
        if g > -HIT_EPS_MM {
            return Some(finish(scene, origin, dir, t));
        }
        // Two safe steps, both kept within the tile neighbourhood where the
        // bounds hold: by the slope bound, and straight to the lowest height.
        let b = scene.bounds(Vector2::new(p.x, p.y));
        let by_slope = -g / (dir.z + b.slope as f64 * dxy_norm);
        let by_height = (b.z_min as f64 - p.z) / dir.z;
        let safe = by_slope.max(by_height).min(max_xy_step).max(MIN_STEP_MM);
        let step = if -g < NEWTON_ZONE_MM && dg > 0.0 {
            (-g / dg).max(safe)
        } else {
            safe
        };
        let t_next = t + step;
        let (g_next, dg_next, p_next) = gap(t_next);
        if g_next >= 0.0 {
            return Some(finish(
                scene,
                origin,
                dir,
                illinois(&gap, t, g, t_next, g_next),
            ));
        }
        (t, g, dg, p) = (t_next, g_next, dg_next, p_next);
    }
    None
}

/// Root of the gap in [a, b] with g(a) < 0 <= g(b) (Illinois regula falsi).
fn illinois(
    gap: &impl Fn(f64) -> (f64, f64, Vector3<f64>),
    mut a: f64,
    mut ga: f64,
    mut b: f64,
    mut gb: f64,
) -> f64 {
    let mut side = 0;
    for _ in 0..60 {
        let c = (a * gb - b * ga) / (gb - ga);
        let gc = gap(c).0;
        if gc.abs() < HIT_EPS_MM || (b - a).abs() < 1e-9 {
            return c;
        }
        if gc < 0.0 {
            (a, ga) = (c, gc);
            if side == -1 {
                gb *= 0.5;
            }
            side = -1;
        } else {
            (b, gb) = (c, gc);
            if side == 1 {
                ga *= 0.5;
            }
            side = 1;
        }
    }
    0.5 * (a + b)
}

fn finish(scene: &Scene, origin: &Vector3<f64>, dir: &Vector3<f64>, t: f64) -> Hit {
    let p = origin + dir * t;
    let h = scene.height(Vector2::new(p.x, p.y));
    // The surface z = f(x, y) seen from below: the camera-side normal.
    let normal = Vector3::new(h.grad.x, h.grad.y, -1.0).normalize();
    Hit {
        t,
        point: Vector3::new(p.x, p.y, h.z),
        normal,
        on_instrument: false,
    }
}

/// Lighting and sensor model.
#[derive(Clone, Copy, Debug)]
pub struct Shading {
    /// The endoscope's light source, in the world frame.
    pub light: Vector3<f64>,
    /// Per-image noise stream.
    pub noise_key: u64,
    /// Sensor noise standard deviation (8-bit levels).
    pub noise_sigma: f64,
}

// Endoscope light: Lambert diffuse plus a mild Blinn-Phong highlight (Blinn,
// "Models of light reflection for computer synthesized pictures", SIGGRAPH
// 1977), with a gentle falloff with distance (real endoscopes' auto exposure
// hides most of the inverse-square law).
const AMBIENT: f64 = 0.6;
const DIFFUSE: f64 = 0.45;
const SPECULAR: f64 = 350.0;
const SHININESS: i32 = 60;
const FALLOFF_REF_MM: f64 = 95.0;
const FALLOFF_EXP: f64 = 2.0;
// The `specular` hard case: wet tissue everywhere the broad wetness says,
// with a highlight strong enough to saturate the sensor in blobs (as glare
// on real mucosa under an endoscope light does). Sharp (exponent 300, about
// 8 degrees of saturation around the mirror direction), so that a few
// degrees of view change move the blobs to other tissue: with exponent 40
// half of the saturated tissue stayed saturated across a 24 mm sweep.
const GLARE_SPECULAR: f64 = 4000.0;
const GLARE_SHININESS: i32 = 300;
// The instrument shaft: dark grey plastic/metal with a broad sheen.
const INSTRUMENT_ALBEDO: [f64; 3] = [58.0, 60.0, 64.0];
const INSTRUMENT_SPECULAR: f64 = 70.0;
const INSTRUMENT_SHININESS: i32 = 30;

/// One rendered camera view.
pub struct View {
    pub rgb: RgbImage,
    /// Camera-frame Z (mm) at each pixel centre, 0 where the ray misses.
    pub depth: DepthMap,
    /// Cosine between the surface normal and the reversed ray (0 on a miss).
    pub cos_incidence: Grid<f32>,
}

/// A pixel before noise: colour (0-255 floats), depth, incidence.
#[derive(Clone, Copy)]
struct Sample {
    rgb: [f64; 3],
    depth: f64,
    cos_incidence: f64,
}

const MISS: Sample = Sample {
    rgb: [0.0; 3],
    depth: 0.0,
    cos_incidence: 0.0,
};

/// Relative depth jump to a 4-neighbour that marks a pixel for supersampling.
const EDGE_JUMP: f64 = 0.02;

/// Renders `camera` at pose `cam_from_world`.
pub fn render(
    scene: &Scene,
    camera: &RayCamera,
    cam_from_world: &Rigid3,
    shading: &Shading,
) -> View {
    let r = render_radiance(scene, camera, cam_from_world, shading);
    View {
        rgb: expose(&r.rgb, r.depth.width, r.depth.height, shading),
        depth: r.depth,
        cos_incidence: r.cos_incidence,
    }
}

/// A view before the sensor: colours as 0-255 floats, neither noisy nor
/// clipped (a sensor integrates light over the exposure, then clips).
pub struct Radiance {
    pub rgb: Vec<[f64; 3]>,
    pub depth: DepthMap,
    pub cos_incidence: Grid<f32>,
}

/// The sensor: adds `shading`'s noise to `colours`, rounds and clips to 8 bits.
pub(super) fn expose(colours: &[[f64; 3]], width: u32, height: u32, shading: &Shading) -> RgbImage {
    let rgb = colours
        .par_iter()
        .enumerate()
        .map(|(i, c)| {
            std::array::from_fn(|ch| {
                let n = shading.noise_sigma * hash_gaussian(shading.noise_key, (i * 3 + ch) as u64);
                (c[ch] + n).round().clamp(0.0, 255.0) as u8
            })
        })
        .collect();
    Grid::from_vec(width, height, rgb)
}

/// Renders `camera` at pose `cam_from_world` up to the sensor (`shading`'s
/// light only; its noise is [`expose`]'s).
pub(super) fn render_radiance(
    scene: &Scene,
    camera: &RayCamera,
    cam_from_world: &Rigid3,
    shading: &Shading,
) -> Radiance {
    let k = camera.intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    let world_from_cam = cam_from_world.inverse();
    let rot = world_from_cam.rotation_matrix();
    let origin = world_from_cam.translation();
    // Pixel steps of the (x, y, 1) ray in the world frame, for ray differentials.
    let du = rot * Vector3::new(1.0 / k.fx, 0.0, 0.0);
    let dv = rot * Vector3::new(0.0, 1.0 / k.fy, 0.0);
    let shade = |ray_cam: Vector3<f64>, footprint_scale: f64| -> Sample {
        let dir = rot * ray_cam;
        match cast(scene, &origin, &dir) {
            None => MISS,
            Some(hit) => shade_hit(
                scene,
                &origin,
                &dir,
                &hit,
                &du,
                &dv,
                footprint_scale,
                shading,
            ),
        }
    };
    let mut samples = vec![MISS; w * h];
    samples.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        for (u, s) in row.iter_mut().enumerate() {
            *s = shade(camera.ray(u as u32, v as u32), 1.0);
        }
    });
    // Anti-alias occlusion edges: average four sub-pixel samples where a
    // neighbour's depth jumps (the centre sample keeps defining the depth).
    let is_edge = |u: usize, v: usize| {
        let z = samples[v * w + u].depth;
        let nb = [
            (u.wrapping_sub(1), v),
            (u + 1, v),
            (u, v.wrapping_sub(1)),
            (u, v + 1),
        ];
        nb.iter().any(|&(a, b)| {
            a < w && b < h && (samples[b * w + a].depth - z).abs() > EDGE_JUMP * z.max(1.0)
        })
    };
    let colours: Vec<[f64; 3]> = (0..h)
        .into_par_iter()
        .flat_map_iter(|v| {
            let (samples, shade, is_edge) = (&samples, &shade, &is_edge);
            (0..w).map(move |u| {
                if !is_edge(u, v) {
                    return samples[v * w + u].rgb;
                }
                let mut acc = [0.0; 3];
                for (a, b) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)] {
                    let s = shade(camera.ray_subpixel(u as f64 + a, v as f64 + b), 0.5);
                    (0..3).for_each(|c| acc[c] += 0.25 * s.rgb[c]);
                }
                acc
            })
        })
        .collect();
    Radiance {
        rgb: colours,
        depth: Grid::from_vec(
            k.width,
            k.height,
            samples.iter().map(|s| s.depth as f32).collect(),
        ),
        cos_incidence: Grid::from_vec(
            k.width,
            k.height,
            samples.iter().map(|s| s.cos_incidence as f32).collect(),
        ),
    }
}

#[allow(clippy::too_many_arguments)]
fn shade_hit(
    scene: &Scene,
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    hit: &Hit,
    du: &Vector3<f64>,
    dv: &Vector3<f64>,
    footprint_scale: f64,
    shading: &Shading,
) -> Sample {
    if hit.on_instrument {
        return shade_instrument(origin, dir, hit, shading);
    }
    let n = hit.normal;
    let n_dot_d = n.dot(dir);
    // Ray differentials: where the neighbouring pixels' rays meet the
    // tangent plane (Igehy 1999, eq. for a transfer to a plane).
    let transfer = |dd: &Vector3<f64>| (dd - dir * (n.dot(dd) / n_dot_d)) * hit.t;
    let (dp_du, dp_dv) = (transfer(du), transfer(dv));
    let m = &scene.mapping.tex_from_world;
    let tu = m * Vector2::new(dp_du.x, dp_du.y);
    let tv = m * Vector2::new(dp_dv.x, dp_dv.y);
    let footprint = tu.norm().max(tv.norm()) * footprint_scale;
    let st = scene.mapping.apply(Vector2::new(hit.point.x, hit.point.y));
    let albedo = match scene.appearance.albedo {
        Albedo::Texture => scene.texture.sample(st.x, st.y, footprint),
        // Not sampled at all: a uniform colour must not carry mipmap detail.
        Albedo::Contrast(0.0) => scene.texture.mean(),
        Albedo::Contrast(c) => {
            let (a, m) = (
                scene.texture.sample(st.x, st.y, footprint),
                scene.texture.mean(),
            );
            std::array::from_fn(|k| m[k] + c * (a[k] - m[k]))
        }
    };
    let to_light = shading.light - hit.point;
    let dist = to_light.norm();
    let l = to_light / dist;
    let view = (origin - hit.point).normalize();
    let half = (l + view).normalize();
    let diffuse = n.dot(&l).max(0.0);
    let phong = n.dot(&half).max(0.0).powi(SHININESS);
    let spec = match scene.appearance.gloss {
        // Wetness only matters where a glint could be visible (saves the noise).
        Gloss::WetPatches if phong > 1e-4 => {
            SPECULAR * phong * scene.wetness(Vector2::new(hit.point.x, hit.point.y))
        }
        Gloss::WetPatches | Gloss::Matte => 0.0,
        Gloss::Glare => {
            GLARE_SPECULAR
                * n.dot(&half).max(0.0).powi(GLARE_SHININESS)
                * scene.broad_wetness(Vector2::new(hit.point.x, hit.point.y))
        }
    };
    let falloff = (FALLOFF_REF_MM / dist).powf(FALLOFF_EXP);
    let gain = (AMBIENT + DIFFUSE * diffuse) * falloff;
    let rgb = std::array::from_fn(|c| albedo[c] as f64 * gain + spec * falloff);
    // The camera-frame ray is (x, y, 1), so the ray parameter is the depth Z.
    Sample {
        rgb,
        depth: hit.t,
        cos_incidence: -n_dot_d / dir.norm(),
    }
}

/// The instrument shaft: uniform dark grey, lit like the tissue, with its
/// own broad sheen.
fn shade_instrument(
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    hit: &Hit,
    shading: &Shading,
) -> Sample {
    let n = hit.normal;
    let to_light = shading.light - hit.point;
    let dist = to_light.norm();
    let l = to_light / dist;
    let half = (l + (origin - hit.point).normalize()).normalize();
    let diffuse = n.dot(&l).max(0.0);
    let spec = INSTRUMENT_SPECULAR * n.dot(&half).max(0.0).powi(INSTRUMENT_SHININESS);
    let falloff = (FALLOFF_REF_MM / dist).powf(FALLOFF_EXP);
    let gain = (AMBIENT + DIFFUSE * diffuse) * falloff;
    Sample {
        rgb: INSTRUMENT_ALBEDO.map(|a| a * gain + spec * falloff),
        // The camera-frame ray is (x, y, 1), so the ray parameter is the depth Z.
        depth: hit.t,
        cos_incidence: -n.dot(dir) / dir.norm(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::synth::calibrations::scared_calibration;
    use crate::domain::synth::rng::SplitMix64;
    use nalgebra::UnitQuaternion;

    fn scene() -> Scene {
        Scene::random(&mut SplitMix64::new(11))
    }

    #[test]
    fn undistort_inverts_opencv_distortion() {
        let scared = scared_calibration(8).unwrap().left_distortion;
        let strong = Distortion {
            k1: -0.25,
            k2: 0.08,
            p1: 0.002,
            p2: -0.0015,
            k3: -0.01,
        };
        for d in [scared, strong] {
            for i in -7..=7 {
                for j in -6..=6 {
                    let (x, y) = (i as f64 * 0.09, j as f64 * 0.09);
                    let (xd, yd) = d.distort(x, y);
                    let (ux, uy) = undistort(&d, xd, yd);
                    assert!(
                        (ux - x).abs() < 1e-12 && (uy - y).abs() < 1e-12,
                        "{d:?} at ({x}, {y}): ({ux}, {uy})"
                    );
                }
            }
        }
    }

    #[test]
    fn pixel_rays_project_back_to_their_pixels() {
        let c = scared_calibration(1).unwrap().scaled(0.125);
        let cam = RayCamera::new(c.left, c.left_distortion);
        for (u, v) in [(0u32, 0u32), (159, 127), (80, 3), (17, 100)] {
            let uv = cam.project(&(cam.ray(u, v) * 73.0)).unwrap();
            assert!(
                (uv.x - u as f64).abs() < 1e-9 && (uv.y - v as f64).abs() < 1e-9,
                "{u} {v}: {uv:?}"
            );
        }
        let sub = cam.project(&cam.ray_subpixel(10.25, 20.75)).unwrap();
        assert!((sub.x - 10.25).abs() < 1e-9 && (sub.y - 20.75).abs() < 1e-9);
    }

    /// The default scene with a breathing bulge under the test rays, 3 mm
    /// high (ten times the mild option, so its slope matters to the marcher).
    fn breathing_scene() -> Scene {
        let mut s = scene();
        s.bulge = Some(crate::domain::synth::scene::Bulge {
            centre: Vector2::new(2.0, -3.0),
            sigma_mm: 25.0,
            heave_mm: 0.0,
        });
        s.at_heave(-3.0)
    }

    #[test]
    fn cast_finds_the_first_crossing_of_the_surface() {
        cast_finds_the_first_crossing_of(&scene());
    }

    /// The ray marcher's safe steps hold on a deformed surface too (the
    /// bulge widens the tile bounds, `Scene::bounds`).
    #[test]
    fn cast_finds_the_first_crossing_of_a_breathing_surface() {
        cast_finds_the_first_crossing_of(&breathing_scene());
    }

    #[test]
    fn a_bulge_moves_the_tissue_at_its_peak_by_its_heave() {
        let rigid = scene();
        let breathing = breathing_scene();
        let (o, d) = (Vector3::new(2.0, -3.0, 0.0), Vector3::new(0.0, 0.0, 1.0));
        let (a, b) = (
            cast(&rigid, &o, &d).unwrap(),
            cast(&breathing, &o, &d).unwrap(),
        );
        assert!((b.point.z - a.point.z + 3.0).abs() < 1e-4, "{a:?} {b:?}");
        // Far from the bulge (8 sigma) the tissue has not moved.
        let o = Vector3::new(202.0, -3.0, 0.0);
        let (a, b) = (
            cast(&rigid, &o, &d).unwrap(),
            cast(&breathing, &o, &d).unwrap(),
        );
        assert!((b.point.z - a.point.z).abs() < 1e-4, "{a:?} {b:?}");
    }

    fn cast_finds_the_first_crossing_of(scene: &Scene) {
        let gap = |o: &Vector3<f64>, d: &Vector3<f64>, t: f64| {
            let p = o + d * t;
            p.z - scene.height(Vector2::new(p.x, p.y)).z
        };
        let mut rng = SplitMix64::new(4);
        let mut grazing = 0;
        for _ in 0..400 {
            let o = Vector3::new(
                rng.range(-10.0, 10.0),
                rng.range(-10.0, 10.0),
                rng.range(0.0, 5.0),
            );
            let d = Vector3::new(rng.range(-0.7, 0.7), rng.range(-0.6, 0.6), 1.0);
            let hit = cast(scene, &o, &d).expect("every forward ray meets the tissue");
            assert!(gap(&o, &d, hit.t).abs() < 1e-4, "not on the surface");
            // Brute force: no crossing before the reported one.
            let step = 0.01;
            let mut t = (scene.z_min() - o.z) / d.z;
            while t < hit.t - step {
                assert!(
                    gap(&o, &d, t) < 0.0,
                    "missed an earlier crossing at t = {t} (hit at {})",
                    hit.t
                );
                t += step;
            }
            if hit.normal.dot(&d.normalize()).abs() < 0.3 {
                grazing += 1;
            }
        }
        assert!(grazing > 0, "no grazing ray was tested");
    }

    #[test]
    fn depth_is_the_camera_z_of_the_hit_and_rendering_ignores_thread_count() {
        let scene = scene();
        let c = scared_calibration(6).unwrap().scaled(0.0625);
        let cam = RayCamera::new(c.left, c.left_distortion);
        let cam_from_world = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.03, -0.02, 0.5),
            Vector3::new(1.0, -2.0, -3.0),
        );
        let shading = Shading {
            light: camera_centre_of(&cam_from_world),
            noise_key: 9,
            noise_sigma: 1.5,
        };
        let in_pool = |n: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap();
            pool.install(|| render(&scene, &cam, &cam_from_world, &shading))
        };
        let (one, two) = (in_pool(1), in_pool(2));
        assert_eq!(one.rgb, two.rgb);
        assert_eq!(one.depth, two.depth);
        let world_from_cam = cam_from_world.inverse();
        for (u, v) in [(0u32, 0u32), (40, 32), (79, 63)] {
            let dir = world_from_cam.rotation_matrix() * cam.ray(u, v);
            let hit = cast(&scene, &world_from_cam.translation(), &dir).unwrap();
            let z = cam_from_world.transform_point(&hit.point).z;
            assert!(
                (*one.depth.get(u, v) as f64 - z).abs() < 1e-3,
                "({u}, {v}): {} vs {z}",
                one.depth.get(u, v)
            );
        }
    }

    fn camera_centre_of(cam_from_world: &Rigid3) -> Vector3<f64> {
        crate::domain::core::geometry::camera_centre(cam_from_world)
    }
}
