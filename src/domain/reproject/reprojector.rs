//! Reprojection of a keyframe's metric depth into the other frames of its
//! sequence (SCARED-C, Han et al., "Method": "we reproject the associated
//! keyframe depth map into each frame to produce RGB-D pairs").
//!
//! # What it computes
//! The valid points of the keyframe's `left_depth_map.tiff` (an [`XyzImage`]
//! in the keyframe left camera, NaN = unknown) are gathered once per sequence
//! into a [`Reprojector`]. For each frame, every point is moved by
//! `frame_from_kf` (mm), projected with that frame's pinhole intrinsics and
//! splatted to the pixel whose centre is nearest (OpenCV convention, pixel
//! (i, j) covers [i-0.5, i+0.5): the projected position is *rounded*, as
//! [`PinholeIntrinsics::pixel_of`]; the published SCARED-C code used floor,
//! which shifts everything by half a pixel on average). A z-buffer (Catmull,
//! "A subdivision algorithm for computer display of curved surfaces", 1974)
//! keeps the nearest surface per pixel (a minimum, so the result does not
//! depend on the order of the points). Points behind the camera, outside
//! `[min_depth_mm, max_depth_mm]` or outside the image are dropped (there is
//! no wrap-around: a point left of column 0 never lands on the previous row).
//! The output is the frame's depth ([`DepthMap`], Z in mm, invalid = 0) and
//! its scene points ([`XyzImage`], frame left camera, invalid = all-zero).
//! The scene point of a pixel is the point at its depth on the ray through
//! the pixel centre, so the two outputs agree exactly (a reader unprojecting
//! the depth map gets the same points), and the z-buffer only has to carry
//! depth.
//!
//! # Holes, and the choice made about them
//! Splatting one point per keyframe pixel leaves pinholes wherever the frame
//! sees the surface larger (closer, or more oblique) than the keyframe did.
//! By default they stay invalid: a missing label is honest, an invented one
//! is not. With `fill = N > 0` a hole is closed only when it lies *inside* a
//! surface, judged on the splatted (unfilled) buffer so the result does not
//! depend on scan order:
//! - along a row, a column or a diagonal it must be bracketed by two valid
//!   pixels with at most `N` invalid pixels between them (a hole on the
//!   image border or at the rim of the reprojected surface stays a hole);
//! - every valid pixel found within `N` px in the eight directions must agree
//!   with the others within `edge` (mm or relative); a hole next to a depth
//!   jump therefore stays a hole, so filling never bridges an occlusion edge.
//!
//! The filled value interpolates the bracketing pixels linearly in *inverse*
//! depth, not in depth: 1/Z is affine in (u, v) across a plane seen by a
//! pinhole camera (perspective-correct interpolation, Heckbert & Moreton,
//! "Interpolation for polygon texture mapping and shading", 1991), so the fill
//! is exact for a locally planar surface.
//!
//! A splatted pixel keeps the depth of the nearest of the points that land
//! in it rather than a value resampled at its centre: that point lies within
//! half a pixel of the centre, which at fx ~ 1000 px moves depth by
//! tan(slope) / 2000 relative (0.09 % on a 60 degree slope), small against
//! the AbsRel <= 1 % the corrected data is held to; resampling would need
//! surface normals, which are unreliable exactly at the edges that matter.
//!
//! # Speed
//! The work is bound by memory traffic, so it is kept to one read of the
//! points and one write of each output: the keyframe points are stored once
//! as f32 structure-of-arrays (coordinates of ~100 mm keep ~1e-5 mm
//! precision); a frame is one pass over them with a 3x4 transform in f32
//! that touches only the depth buffer, then one sequential pass that writes
//! the scene points. Buffers are reused across frames ([`Reprojection`]);
//! [`Reprojector::reproject_each`] runs frames in parallel on the current
//! rayon pool with one buffer set per worker.

use std::sync::{Mutex, PoisonError};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use crate::domain::core::types::{DepthMap, FrameIndex, Grid, XyzImage, xyz_is_valid};

/// How far apart two depths may be and still count as one surface.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum EdgeThreshold {
    /// Absolute difference in mm.
    Mm(f32),
    /// Difference relative to the nearer depth (0.05 = 5 %).
    Relative(f32),
}

impl EdgeThreshold {
    /// Whether depths between `near` and `far` (near <= far) are one surface.
    #[inline]
    fn same_surface(&self, near: f32, far: f32) -> bool {
        match *self {
            EdgeThreshold::Mm(mm) => far - near <= mm,
            EdgeThreshold::Relative(r) => far - near <= r * near,
        }
    }
}

/// Parameters of [`Reprojector`] (the `reproject` stage's `[params]`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReprojectParams {
    /// Largest hole (px along a row, column or diagonal) that may be
    /// closed; 0 = holes stay invalid.
    pub fill: u32,
    /// Depth jump above which two pixels are on different surfaces (fill
    /// never interpolates across it).
    pub edge: EdgeThreshold,
    /// Points nearer than this to the frame camera are dropped (mm, > 0, so
    /// points behind the camera are always dropped).
    pub min_depth_mm: f32,
    /// Points farther than this are dropped (mm).
    pub max_depth_mm: f32,
}

impl Default for ReprojectParams {
    /// Holes stay holes; 5 % is well above the depth change across the 2N
    /// px a small fill looks at on a 70 degree slope at fx ~ 1000 (0.3 %
    /// per px) and well below the jump at an instrument's silhouette; 1 mm to
    /// 1 m brackets every SCARED scene (30-300 mm) with margin.
    fn default() -> Self {
        ReprojectParams {
            fill: 0,
            edge: EdgeThreshold::Relative(0.05),
            min_depth_mm: 1.0,
            max_depth_mm: 1000.0,
        }
    }
}

/// Why a [`Reprojector`] could not be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ReprojectError {
    #[error("min_depth_mm must be positive and below max_depth_mm (got {min} and {max})")]
    DepthRange { min: f32, max: f32 },
    #[error("edge threshold must be finite and non-negative (got {0:?})")]
    Edge(EdgeThreshold),
    #[error("fill must be at most {max} px (got {got})")]
    Fill { got: u32, max: u32 },
    #[error("keyframe depth has no valid point")]
    NoValidPoints,
}

/// Largest accepted `fill`: beyond this, "a hole inside a surface" is no
/// longer a pinhole but missing data that should stay missing.
pub(super) const MAX_FILL: u32 = 64;

/// One frame to render: its pose relative to the keyframe and its camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameJob {
    pub frame: FrameIndex,
    pub frame_from_kf: Rigid3,
    pub intrinsics: PinholeIntrinsics,
}

/// The reprojected keyframe depth in one frame (and the scratch to make it).
///
/// Reuse one value across frames: [`Reprojector::reproject_into`] only
/// reallocates when the image size changes.
#[derive(Clone, Debug)]
pub struct Reprojection {
    /// Scene points in the frame's left camera (mm); invalid = [0, 0, 0].
    pub xyz: XyzImage,
    /// Z of `xyz` (mm); invalid = 0.
    pub depth: DepthMap,
    fills: Vec<(usize, f32)>,
}

impl Reprojection {
    pub fn new(width: u32, height: u32) -> Self {
        Reprojection {
            xyz: Grid::filled(width, height, [0.0; 3]),
            depth: Grid::filled(width, height, 0.0),
            fills: Vec::new(),
        }
    }

    fn reset(&mut self, width: u32, height: u32) {
        if (self.depth.width, self.depth.height) != (width, height) {
            *self = Reprojection::new(width, height);
        }
        // While splatting, the depth map is the z-buffer: +inf = nothing yet
        // (so the depth test needs no special case); `finish` makes it 0.
        self.depth.data.fill(f32::INFINITY);
    }

    /// Number of valid pixels.
    pub fn valid_count(&self) -> usize {
        self.depth.data.iter().filter(|&&z| z > 0.0).count()
    }
}

/// The keyframe's valid points (f32, structure of arrays) and validated
/// parameters: build once per sequence, render any number of frames.
#[derive(Clone, Debug)]
pub struct Reprojector {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    params: ReprojectParams,
}

impl Reprojector {
    /// Gathers the valid points of the keyframe's XYZ image (see
    /// [`xyz_is_valid`]; NaN and all-zero are unknown).
    pub fn new(kf_xyz: &XyzImage, params: ReprojectParams) -> Result<Self, ReprojectError> {
        let ReprojectParams {
            fill,
            edge,
            min_depth_mm: min,
            max_depth_mm: max,
        } = params;
        // Written so that NaN fails every test.
        if !(min > 0.0 && max > min) {
            return Err(ReprojectError::DepthRange { min, max });
        }
        let (EdgeThreshold::Mm(e) | EdgeThreshold::Relative(e)) = edge;
        if !(e.is_finite() && e >= 0.0) {
            return Err(ReprojectError::Edge(edge));
        }
        if fill > MAX_FILL {
            return Err(ReprojectError::Fill {
                got: fill,
                max: MAX_FILL,
            });
        }
        let n = kf_xyz.data.iter().filter(|p| xyz_is_valid(p)).count();
        if n == 0 {
            return Err(ReprojectError::NoValidPoints);
        }
        let (mut x, mut y, mut z) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        for p in kf_xyz.data.iter().filter(|p| xyz_is_valid(p)) {
            x.push(p[0]);
            y.push(p[1]);
            z.push(p[2]);
        }
        Ok(Reprojector { x, y, z, params })
    }

    /// Number of valid keyframe points.
    pub fn point_count(&self) -> usize {
        self.z.len()
    }

    pub fn params(&self) -> &ReprojectParams {
        &self.params
    }

    /// Renders the keyframe depth into a frame, reusing `out`'s buffers.
    pub fn reproject_into(
        &self,
        frame_from_kf: &Rigid3,
        intrinsics: &PinholeIntrinsics,
        out: &mut Reprojection,
    ) {
        let (w, h) = (intrinsics.width, intrinsics.height);
        out.reset(w, h);
        if w == 0 || h == 0 {
            return;
        }
        let zbuf = &mut out.depth.data;
        self.splat(frame_from_kf, intrinsics, zbuf);
        if self.params.fill > 0 {
            let p = &self.params;
            fill_holes(zbuf, &mut out.fills, w as usize, p.fill as usize, p.edge);
        }
        finish(intrinsics, &mut out.depth, &mut out.xyz);
    }

    /// [`reproject_into`](Self::reproject_into) with fresh buffers.
    pub fn reproject(
        &self,
        frame_from_kf: &Rigid3,
        intrinsics: &PinholeIntrinsics,
    ) -> Reprojection {
        let mut out = Reprojection::new(intrinsics.width, intrinsics.height);
        self.reproject_into(frame_from_kf, intrinsics, &mut out);
        out
    }

    /// Renders every job in parallel on the current rayon pool and hands each
    /// result to `sink` (which typically writes it out); buffers are reused
    /// per worker, so memory stays at a few frames whatever the sequence
    /// length. After `sink` fails no new frame starts (frames in flight
    /// finish) and one of the errors is returned.
    pub fn reproject_each<E, F>(&self, jobs: &[FrameJob], sink: F) -> Result<(), E>
    where
        E: Send,
        F: Fn(FrameIndex, &Reprojection) -> Result<(), E> + Sync,
    {
        // A pool rather than rayon's `*_init`, which may call its init once
        // per split of the job list: fresh 21 MB buffers (page faults,
        // zeroing) cost as much as a frame's work. This keeps one per worker.
        let pool = Mutex::new(Vec::new());
        let take = || pool.lock().unwrap_or_else(PoisonError::into_inner).pop();
        jobs.par_iter().try_for_each(|job| {
            let mut out = take().unwrap_or_else(|| Reprojection::new(0, 0));
            self.reproject_into(&job.frame_from_kf, &job.intrinsics, &mut out);
            let result = sink(job.frame, &out);
            pool.lock()
                .unwrap_or_else(PoisonError::into_inner)
                .push(out);
            result
        })
    }

    /// The z-buffered splat (`zbuf` holds +inf on entry).
    ///
    /// Points go in chunks through two loops: the first computes each
    /// point's pixel without a branch (so it vectorises; a point that misses
    /// gets an index past the end), the second scatters with a branch-free
    /// minimum. A data-dependent branch per point is what dominated a
    /// straightforward loop: where the frame sees the surface smaller,
    /// several points compete for a pixel and the z test is a coin toss for
    /// the branch predictor (whether a point is in the image comes in long
    /// runs, so that test is cheap).
    fn splat(&self, frame_from_kf: &Rigid3, k: &PinholeIntrinsics, zbuf: &mut [f32]) {
        const CHUNK: usize = 512;
        let r = frame_from_kf.rotation_matrix().cast::<f32>();
        let t = frame_from_kf.translation().cast::<f32>();
        let (fx, fy) = (k.fx as f32, k.fy as f32);
        let (cx, cy) = (k.cx as f32, k.cy as f32);
        // Pixel i covers [i - 0.5, i + 0.5).
        let (u_end, v_end) = (k.width as f32 - 0.5, k.height as f32 - 0.5);
        let w = k.width;
        let (zmin, zmax) = (self.params.min_depth_mm, self.params.max_depth_mm);
        let mut pixel = [0u32; CHUNK];
        let mut depth = [0f32; CHUNK];
        let chunks = self
            .x
            .chunks(CHUNK)
            .zip(self.y.chunks(CHUNK))
            .zip(self.z.chunks(CHUNK));
        for ((xs, ys), zs) in chunks {
            let n = xs.len();
            let out = pixel[..n].iter_mut().zip(&mut depth[..n]);
            for (((&px, &py), &pz), (pi, di)) in xs.iter().zip(ys).zip(zs).zip(out) {
                let xc = r[(0, 0)] * px + r[(0, 1)] * py + r[(0, 2)] * pz + t[0];
                let yc = r[(1, 0)] * px + r[(1, 1)] * py + r[(1, 2)] * pz + t[1];
                let zc = r[(2, 0)] * px + r[(2, 1)] * py + r[(2, 2)] * pz + t[2];
                let inv = 1.0 / zc;
                let u = fx * xc * inv + cx;
                let v = fy * yc * inv + cy;
                // Non-short-circuit `&`: all the tests are cheap, and a
                // branch here would stop the loop vectorising. NaN fails all.
                let keep = (zc >= zmin)
                    & (zc <= zmax)
                    & (u >= -0.5)
                    & (u < u_end)
                    & (v >= -0.5)
                    & (v < v_end);
                let i = round_to_int(v)
                    .wrapping_mul(w)
                    .wrapping_add(round_to_int(u));
                *pi = if keep { i } else { u32::MAX };
                *di = zc;
            }
            for (&i, &z) in pixel[..n].iter().zip(&depth[..n]) {
                if let Some(best) = zbuf.get_mut(i as usize) {
                    *best = best.min(z);
                }
            }
        }
    }
}

/// The nearest integer to `x` (ties to even) for |x| < 2^22, as u32 bits;
/// garbage outside that range.
///
/// Adding 1.5 * 2^23 leaves no fraction bits, so the FPU's own
/// round-to-nearest does the rounding and the integer sits in the low
/// mantissa bits (the well-known "magic number" conversion, as in Lua 5.1's
/// `lua_number2int` with 1.5 * 2^52 for doubles). Unlike `as`, which
/// saturates, it vectorises. Ties differ from [`PinholeIntrinsics::pixel_of`] (which rounds
/// them up) only for a point exactly on a pixel edge.
#[inline]
fn round_to_int(x: f32) -> u32 {
    const MAGIC: f32 = 12_582_912.0;
    (x + MAGIC).to_bits().wrapping_sub(MAGIC.to_bits())
}

/// The lines through a hole along which it may be bracketed: the row, the
/// column and both diagonals. Diagonals matter where the frame magnifies the
/// surface: splatting then skips whole rows (or columns), and a pixel of a
/// skipped row has no bracket along it.
const LINES: [(isize, isize); 4] = [(1, 0), (0, 1), (1, 1), (1, -1)];

/// Closes holes of at most `max_hole` px that lie inside one surface (see the
/// module doc), in a z-buffer of rows of `w` (invalid = +inf).
fn fill_holes(
    zbuf: &mut [f32],
    fills: &mut Vec<(usize, f32)>,
    w: usize,
    max_hole: usize,
    edge: EdgeThreshold,
) {
    let h = zbuf.len() / w;
    fills.clear();
    // Nearest valid pixel from (x, y) walking (dx, dy), within max_hole
    // steps: (steps, depth).
    let probe = |x: usize, y: usize, (dx, dy): (isize, isize)| -> Option<(usize, f32)> {
        let (mut xi, mut yi) = (x as isize, y as isize);
        for step in 1..=max_hole {
            xi += dx;
            yi += dy;
            if xi < 0 || yi < 0 || xi >= w as isize || yi >= h as isize {
                return None;
            }
            let z = zbuf[yi as usize * w + xi as usize];
            if z.is_finite() {
                return Some((step, z));
            }
        }
        None
    };
    for y in 0..h {
        for x in 0..w {
            if zbuf[y * w + x].is_finite() {
                continue;
            }
            let found = LINES.map(|(dx, dy)| [probe(x, y, (-dx, -dy)), probe(x, y, (dx, dy))]);
            let bracket = |[a, b]: [Option<(usize, f32)>; 2]| match (a, b) {
                (Some(a), Some(b)) if a.0 + b.0 - 1 <= max_hole => Some((a, b)),
                _ => None,
            };
            if found.iter().all(|&pair| bracket(pair).is_none()) {
                continue;
            }
            let (mut near, mut far) = (f32::INFINITY, 0.0f32);
            for &(_, z) in found.iter().flatten().flatten() {
                near = near.min(z);
                far = far.max(z);
            }
            if !edge.same_surface(near, far) {
                continue;
            }
            // Perspective-correct: average the inverse depth interpolated
            // along each bracket.
            let (mut inv_sum, mut count) = (0.0f32, 0u32);
            for ((da, za), (db, zb)) in found.into_iter().filter_map(bracket) {
                inv_sum += (db as f32 / za + da as f32 / zb) / (da + db) as f32;
                count += 1;
            }
            fills.push((y * w + x, count as f32 / inv_sum));
        }
    }
    for &(i, z) in fills.iter() {
        zbuf[i] = z;
    }
}

/// Turns the z-buffer (`depth`) into the outputs: +inf becomes 0, and every
/// valid pixel gets its scene point on the ray through its centre.
fn finish(k: &PinholeIntrinsics, depth: &mut DepthMap, xyz: &mut XyzImage) {
    let w = k.width as usize;
    let (cx, cy) = (k.cx as f32, k.cy as f32);
    let (inv_fx, inv_fy) = ((1.0 / k.fx) as f32, (1.0 / k.fy) as f32);
    let rows = depth
        .data
        .chunks_exact_mut(w)
        .zip(xyz.data.chunks_exact_mut(w));
    for (v, (zs, ps)) in rows.enumerate() {
        let ray_y = (v as f32 - cy) * inv_fy;
        for (u, (z, p)) in zs.iter_mut().zip(ps).enumerate() {
            let ray_x = (u as f32 - cx) * inv_fx;
            let valid = z.is_finite();
            *p = if valid {
                [ray_x * *z, ray_y * *z, *z]
            } else {
                [0.0; 3]
            };
            *z = if valid { *z } else { 0.0 };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn k(width: u32, height: u32) -> PinholeIntrinsics {
        PinholeIntrinsics {
            width,
            height,
            fx: 400.0,
            fy: 401.0,
            cx: width as f64 / 2.0 - 3.3,
            cy: height as f64 / 2.0 + 2.7,
        }
    }

    /// A plane n . x = d (unit n, frame of the camera) seen through the
    /// centre of pixel (u, v): the point, or None if the ray misses it.
    fn plane_point(
        k: &PinholeIntrinsics,
        n: &Vector3<f64>,
        d: f64,
        u: f64,
        v: f64,
    ) -> Option<Vector3<f64>> {
        let ray = k.unproject(u, v, 1.0);
        let z = d / n.dot(&ray);
        (z > 0.0).then(|| ray * z)
    }

    /// The keyframe XYZ image of a plane, as SCARED stores it (NaN = none).
    fn plane_keyframe(k: &PinholeIntrinsics, n: &Vector3<f64>, d: f64) -> XyzImage {
        let mut g = Grid::filled(k.width, k.height, [f32::NAN; 3]);
        for v in 0..k.height {
            for u in 0..k.width {
                if let Some(p) = plane_point(k, n, d, u as f64, v as f64) {
                    *g.get_mut(u, v) = [p.x as f32, p.y as f32, p.z as f32];
                }
            }
        }
        g
    }

    /// Keyframe of a fronto-parallel surface whose depth is `z(u, v)`.
    fn depth_keyframe(k: &PinholeIntrinsics, z: impl Fn(u32, u32) -> f32) -> XyzImage {
        let mut g = Grid::filled(k.width, k.height, [f32::NAN; 3]);
        for v in 0..k.height {
            for u in 0..k.width {
                let p = k.unproject(u as f64, v as f64, z(u, v) as f64);
                *g.get_mut(u, v) = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
        g
    }

    fn pose(rx: f64, ry: f64, rz: f64, t: [f64; 3]) -> Rigid3 {
        Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(rx, ry, rz),
            Vector3::from(t),
        )
    }

    fn params(fill: u32) -> ReprojectParams {
        ReprojectParams {
            fill,
            ..ReprojectParams::default()
        }
    }

    /// Renders the keyframe plane (n . x = d, keyframe camera) into the frame
    /// analytically and checks `out` against it. Every valid pixel's depth
    /// must lie within the range the plane spans over the pixel's footprint
    /// (its nearest point may have landed anywhere in it), widened by `slack`
    /// (relative); XYZ must be the point at that depth on the pixel's ray.
    /// Returns the fraction of valid pixels among those off the frame's
    /// border whose plane point the keyframe saw at least 2 px inside its own.
    fn check_against_plane(
        out: &Reprojection,
        k: &PinholeIntrinsics,
        frame_from_kf: &Rigid3,
        n: &Vector3<f64>,
        d: f64,
        slack: f64,
    ) -> f64 {
        let nf = frame_from_kf.rotation_matrix() * n;
        let df = d + nf.dot(&frame_from_kf.translation());
        let kf_from_frame = frame_from_kf.inverse();
        let (mut valid, mut seen) = (0usize, 0usize);
        for v in 0..k.height {
            for u in 0..k.width {
                let centre = plane_point(k, &nf, df, u as f64, v as f64).unwrap();
                let in_kf = k.project(&kf_from_frame.transform_point(&centre)).unwrap();
                // Border pixels of the frame can have no bracket for fill.
                let inside = u > 0 && v > 0 && u + 1 < k.width && v + 1 < k.height;
                let kf_saw = inside
                    && in_kf.x >= 2.0
                    && in_kf.y >= 2.0
                    && in_kf.x <= k.width as f64 - 3.0
                    && in_kf.y <= k.height as f64 - 3.0;
                let z = *out.depth.get(u, v) as f64;
                let p = out.xyz.get(u, v);
                if kf_saw {
                    seen += 1;
                    valid += (z > 0.0) as usize;
                }
                if z == 0.0 {
                    assert_eq!(*p, [0.0; 3]);
                    continue;
                }
                let corners =
                    [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)].map(|(du, dv)| {
                        plane_point(k, &nf, df, u as f64 + du, v as f64 + dv)
                            .unwrap()
                            .z
                    });
                let lo =
                    corners.iter().cloned().fold(f64::INFINITY, f64::min) * (1.0 - slack - 1e-6);
                let hi = corners.iter().cloned().fold(0.0, f64::max) * (1.0 + slack + 1e-6);
                assert!(
                    z >= lo && z <= hi,
                    "pixel ({u}, {v}): depth {z} outside [{lo}, {hi}]"
                );
                let want = k.unproject(u as f64, v as f64, z);
                assert_eq!(p[2] as f64, z);
                assert!(
                    (p[0] as f64 - want.x).abs() < 1e-5 * z
                        && (p[1] as f64 - want.y).abs() < 1e-5 * z,
                    "pixel ({u}, {v}): xyz {p:?} off its ray"
                );
            }
        }
        valid as f64 / seen as f64
    }

    #[test]
    fn tilted_plane_matches_analytic_render() {
        let k = k(320, 256);
        let n = Vector3::new(0.2, -0.3, -1.0).normalize();
        let d = -80.0;
        let rep = Reprojector::new(&plane_keyframe(&k, &n, d), params(0)).unwrap();
        // Moves back 15 mm (the frame sees the plane smaller, so no pinholes)
        // with a few degrees of rotation and some sideways motion.
        let frame_from_kf = pose(0.03, -0.04, 0.05, [1.5, -2.0, 15.0]);
        let out = rep.reproject(&frame_from_kf, &k);
        let coverage = check_against_plane(&out, &k, &frame_from_kf, &n, d, 0.0);
        assert!(coverage > 0.999, "coverage {coverage}");
    }

    #[test]
    fn identity_pose_reproduces_keyframe_exactly() {
        let k = k(64, 48);
        let kf = depth_keyframe(&k, |u, v| 50.0 + 0.37 * u as f32 + 0.11 * (v * v) as f32);
        let out = Reprojector::new(&kf, params(0))
            .unwrap()
            .reproject(&Rigid3::identity(), &k);
        // Depth bit for bit; XYZ to f32 rounding (it is recomputed on the
        // pixel's ray, which is where the keyframe points lie).
        for (i, p) in kf.data.iter().enumerate() {
            assert_eq!(out.depth.data[i], p[2]);
            let q = out.xyz.data[i];
            assert!(
                (0..3).all(|c| (q[c] - p[c]).abs() <= 1e-6 * p[2]),
                "pixel {i}: {q:?} vs {p:?}"
            );
        }
    }

    /// The published SCARED-C code took floor() of the projected position,
    /// so a point projecting 0.4 px left of a pixel centre landed one pixel
    /// to the left. Rounding keeps it, and only a shift past half a pixel
    /// moves it.
    #[test]
    fn floor_rounding_bias_regression() {
        let k = k(40, 30);
        // Depth tags each point with its keyframe column.
        let tag = |u: u32| 100.0 + 0.01 * u as f32;
        let rep = Reprojector::new(&depth_keyframe(&k, |u, _| tag(u)), params(0)).unwrap();
        // A sideways move by t mm shifts a fronto-parallel surface at depth
        // z by fx t / z px.
        let shifted =
            |px: f64| rep.reproject(&pose(0.0, 0.0, 0.0, [px * 100.0 / k.fx, 0.0, 0.0]), &k);
        for px in [-0.4, 0.4] {
            let out = shifted(px);
            for v in 0..k.height {
                for u in 0..k.width {
                    assert!(
                        (*out.depth.get(u, v) - tag(u)).abs() < 1e-4,
                        "shift {px} moved pixel ({u}, {v})"
                    );
                }
            }
        }
        // Past half a pixel every point moves one pixel right, leaving
        // column 0 empty.
        let out = shifted(0.6);
        assert!((0..k.height).all(|v| *out.depth.get(0, v) == 0.0));
        assert!((1..k.width).all(|u| (*out.depth.get(u, 7) - tag(u - 1)).abs() < 1e-4));
    }

    #[test]
    fn points_behind_the_camera_are_dropped() {
        let k = k(60, 40);
        // Left half at 10 mm, right half at 100 mm; moving the camera 50 mm
        // forward puts the left half 40 mm behind it, where a projection that
        // ignored the sign of Z would mirror it into the image.
        let kf = depth_keyframe(&k, |u, _| if u < 30 { 10.0 } else { 100.0 });
        let rep = Reprojector::new(&kf, params(0)).unwrap();
        let out = rep.reproject(&pose(0.0, 0.0, 0.0, [0.0, 0.0, -50.0]), &k);
        assert!(out.valid_count() > 0);
        assert!(
            out.depth
                .data
                .iter()
                .all(|&z| z == 0.0 || (z - 50.0).abs() < 1e-3)
        );
        // No points in front either when the whole scene is behind.
        let out = rep.reproject(&pose(0.0, 0.0, 0.0, [0.0, 0.0, -150.0]), &k);
        assert_eq!(out.valid_count(), 0);
        assert!(out.xyz.data.iter().all(|p| *p == [0.0; 3]));
    }

    #[test]
    fn depth_range_drops_points_outside_it() {
        let k = k(20, 10);
        let kf = depth_keyframe(&k, |u, _| 10.0 + 10.0 * u as f32);
        let p = ReprojectParams {
            min_depth_mm: 45.0,
            max_depth_mm: 95.0,
            ..params(0)
        };
        let out = Reprojector::new(&kf, p)
            .unwrap()
            .reproject(&Rigid3::identity(), &k);
        assert!(
            out.depth
                .data
                .iter()
                .all(|&z| z == 0.0 || (45.0..=95.0).contains(&z))
        );
        assert_eq!(out.valid_count(), 5 * 10);
    }

    #[test]
    fn zbuffer_keeps_the_nearest_of_two_layers() {
        let k = k(30, 20);
        // Top rows hold the far layer, bottom rows the near one, both on the
        // rays of the same pixels, so every pixel of the top half gets two
        // points, the far one first.
        let kf = {
            let mut g = Grid::filled(k.width, k.height, [f32::NAN; 3]);
            for v in 0..k.height {
                for u in 0..k.width {
                    let (src_v, z) = if v < 10 { (v, 90.0) } else { (v - 10, 60.0) };
                    let p = k.unproject(u as f64, src_v as f64, z);
                    *g.get_mut(u, v) = [p.x as f32, p.y as f32, p.z as f32];
                }
            }
            g
        };
        let out = Reprojector::new(&kf, params(0))
            .unwrap()
            .reproject(&Rigid3::identity(), &k);
        for v in 0..k.height {
            for u in 0..k.width {
                let want = if v < 10 { 60.0 } else { 0.0 };
                assert!(
                    (*out.depth.get(u, v) - want).abs() < 1e-4,
                    "pixel ({u}, {v})"
                );
            }
        }
        // The same with the near layer first.
        let mut flipped = kf.clone();
        flipped.data.rotate_left(10 * 30);
        let out = Reprojector::new(&flipped, params(0))
            .unwrap()
            .reproject(&Rigid3::identity(), &k);
        assert!((0..10).all(|v| (*out.depth.get(3, v) - 60.0).abs() < 1e-4));
    }

    #[test]
    fn no_wrap_around_at_the_image_border() {
        let k = k(16, 8);
        let kf = depth_keyframe(&k, |_, _| 50.0);
        // Two pixels left: the first two columns leave the image and must not
        // reappear at the end of the previous row.
        let out = Reprojector::new(&kf, params(0))
            .unwrap()
            .reproject(&pose(0.0, 0.0, 0.0, [-2.0 * 50.0 / k.fx, 0.0, 0.0]), &k);
        for v in 0..k.height {
            assert_eq!(*out.depth.get(14, v), 0.0);
            assert_eq!(*out.depth.get(15, v), 0.0);
            assert!(*out.depth.get(13, v) > 0.0);
        }
    }

    /// Keyframe of a plane with NaN at `holes`.
    fn with_holes(mut kf: XyzImage, holes: &[(u32, u32)]) -> XyzImage {
        for &(u, v) in holes {
            *kf.get_mut(u, v) = [f32::NAN; 3];
        }
        kf
    }

    #[test]
    fn fill_closes_a_pinhole_inside_a_surface_but_not_at_a_depth_edge() {
        let k = k(40, 30);
        // Depth 50 left of column 20, 80 from it on (a 60 % jump).
        let kf = depth_keyframe(&k, |u, v| if u < 20 { 50.0 + 0.1 * v as f32 } else { 80.0 });
        let kf = with_holes(kf, &[(10, 10), (20, 15), (0, 0)]);
        let id = Rigid3::identity();
        let off = Reprojector::new(&kf, params(0)).unwrap().reproject(&id, &k);
        assert_eq!(*off.depth.get(10, 10), 0.0, "holes stay invalid by default");
        let out = Reprojector::new(&kf, params(1)).unwrap().reproject(&id, &k);
        let z = *out.depth.get(10, 10);
        assert!((z - 51.0).abs() < 1e-3, "filled with {z}");
        let want = k.unproject(10.0, 10.0, 51.0);
        let p = out.xyz.get(10, 10);
        assert!((p[0] as f64 - want.x).abs() < 1e-3 && (p[1] as f64 - want.y).abs() < 1e-3);
        assert_eq!(
            *out.depth.get(20, 15),
            0.0,
            "hole at a depth edge stays a hole"
        );
        assert_eq!(
            *out.depth.get(0, 0),
            0.0,
            "hole in the corner has no bracket"
        );
        assert_eq!(out.valid_count(), off.valid_count() + 1);
    }

    #[test]
    fn fill_respects_the_maximum_hole_size() {
        let k = k(30, 20);
        // A 3x3 hole: its corners are bracketed across 1 px (diagonally), the
        // middles of its sides across 2 px, its centre only across 3 px.
        let block: Vec<(u32, u32)> = (10..13).flat_map(|u| (5..8).map(move |v| (u, v))).collect();
        let kf = with_holes(depth_keyframe(&k, |_, _| 70.0), &block);
        let render = |fill| {
            Reprojector::new(&kf, params(fill))
                .unwrap()
                .reproject(&Rigid3::identity(), &k)
        };
        let filled = |out: &Reprojection| {
            block
                .iter()
                .filter(|&&(u, v)| *out.depth.get(u, v) > 0.0)
                .count()
        };
        assert_eq!(filled(&render(1)), 4);
        let two = render(2);
        assert_eq!(filled(&two), 8);
        assert_eq!(*two.depth.get(11, 6), 0.0);
        let three = render(3);
        assert_eq!(filled(&three), 9);
        assert!(
            block
                .iter()
                .all(|&(u, v)| (*three.depth.get(u, v) - 70.0).abs() < 1e-4)
        );
    }

    #[test]
    fn fill_interpolates_inverse_depth_exactly_on_a_plane() {
        let k = k(40, 20);
        // 1/Z affine in u is a plane; steep (1.7 % per px at u = 20), where
        // interpolating Z itself would be off by ~3e-4.
        let inv_z = |u: u32| 0.02 + 0.0005 * u as f32;
        let kf = with_holes(
            depth_keyframe(&k, |u, _| 1.0 / inv_z(u)),
            &[(19, 10), (20, 10), (21, 10)],
        );
        let p = ReprojectParams {
            fill: 3,
            edge: EdgeThreshold::Relative(0.2),
            ..params(0)
        };
        let out = Reprojector::new(&kf, p)
            .unwrap()
            .reproject(&Rigid3::identity(), &k);
        for u in 19..22 {
            let (got, want) = (*out.depth.get(u, 10), 1.0 / inv_z(u));
            assert!(
                (got - want).abs() < 1e-5 * want,
                "pixel ({u}, 10): {got} vs {want}"
            );
        }
    }

    #[test]
    fn fill_closes_pinholes_of_a_closer_frame_accurately() {
        let k = k(320, 256);
        let n = Vector3::new(-0.1, 0.25, -1.0).normalize();
        let d = -90.0;
        let kf = plane_keyframe(&k, &n, d);
        // 20 mm closer: the plane is magnified ~1.3x and splatting alone
        // leaves a regular pattern of pinholes.
        let frame_from_kf = pose(-0.02, 0.03, 0.0, [1.0, 0.5, -20.0]);
        let bare = Reprojector::new(&kf, params(0))
            .unwrap()
            .reproject(&frame_from_kf, &k);
        let bare_cov = check_against_plane(&bare, &k, &frame_from_kf, &n, d, 0.0);
        assert!(bare_cov < 0.9, "expected pinholes, coverage {bare_cov}");
        let filled = Reprojector::new(&kf, params(2))
            .unwrap()
            .reproject(&frame_from_kf, &k);
        // Interpolated pixels come from neighbours' nearest points, each up
        // to half a pixel off its centre: allow the depth change of one more
        // pixel (~0.2 % on this plane).
        let cov = check_against_plane(&filled, &k, &frame_from_kf, &n, d, 0.002);
        assert!(cov > 0.999, "coverage after fill {cov}");
    }

    #[test]
    fn reproject_each_matches_one_by_one_and_reuses_buffers() {
        let k = k(48, 32);
        let kf = depth_keyframe(&k, |u, v| 60.0 + u as f32 * 0.2 - v as f32 * 0.1);
        let rep = Reprojector::new(&kf, params(1)).unwrap();
        let jobs: Vec<FrameJob> = (0..6)
            .map(|i| FrameJob {
                frame: FrameIndex(i),
                frame_from_kf: pose(0.01 * i as f64, 0.0, 0.0, [0.3 * i as f64, 0.0, -1.0]),
                intrinsics: k,
            })
            .collect();
        let seen = std::sync::Mutex::new(Vec::new());
        rep.reproject_each(&jobs, |frame, out| {
            seen.lock().unwrap().push((frame, out.depth.clone()));
            Ok::<_, ()>(())
        })
        .unwrap();
        let mut seen = seen.into_inner().unwrap();
        seen.sort_by_key(|(f, _)| *f);
        assert_eq!(seen.len(), jobs.len());
        for (job, (frame, depth)) in jobs.iter().zip(&seen) {
            assert_eq!(job.frame, *frame);
            assert_eq!(
                *depth,
                rep.reproject(&job.frame_from_kf, &job.intrinsics).depth
            );
        }
        let err = rep.reproject_each(&jobs, |frame, _| {
            if frame == FrameIndex(3) {
                Err(frame)
            } else {
                Ok(())
            }
        });
        assert_eq!(err, Err(FrameIndex(3)));
    }

    #[test]
    fn an_empty_image_gives_empty_outputs() {
        let kf = depth_keyframe(&k(4, 4), |_, _| 50.0);
        let out = Reprojector::new(&kf, params(2))
            .unwrap()
            .reproject(&Rigid3::identity(), &k(0, 3));
        assert!(out.depth.data.is_empty() && out.xyz.data.is_empty());
    }

    #[test]
    fn bad_params_and_empty_keyframes_are_rejected() {
        let kf = depth_keyframe(&k(4, 4), |_, _| 50.0);
        let bad = |p: ReprojectParams| Reprojector::new(&kf, p).unwrap_err();
        assert!(matches!(
            bad(ReprojectParams {
                min_depth_mm: 0.0,
                ..params(0)
            }),
            ReprojectError::DepthRange { .. }
        ));
        assert!(matches!(
            bad(ReprojectParams {
                max_depth_mm: 0.5,
                ..params(0)
            }),
            ReprojectError::DepthRange { .. }
        ));
        assert!(matches!(
            bad(ReprojectParams {
                edge: EdgeThreshold::Mm(f32::NAN),
                ..params(0)
            }),
            ReprojectError::Edge(_)
        ));
        assert!(matches!(
            bad(params(MAX_FILL + 1)),
            ReprojectError::Fill { .. }
        ));
        let empty = Grid::filled(4, 4, [f32::NAN; 3]);
        assert_eq!(
            Reprojector::new(&empty, params(0)).unwrap_err(),
            ReprojectError::NoValidPoints
        );
    }

    #[test]
    fn params_parse_from_toml_and_reject_unknown_fields() {
        let p: ReprojectParams = toml::from_str("fill = 2\nedge = { mm = 1.5 }\n").unwrap();
        assert_eq!(
            p,
            ReprojectParams {
                fill: 2,
                edge: EdgeThreshold::Mm(1.5),
                ..ReprojectParams::default()
            }
        );
        let p: ReprojectParams = toml::from_str("").unwrap();
        assert_eq!(p, ReprojectParams::default());
        assert!(toml::from_str::<ReprojectParams>("fil = 2\n").is_err());
        assert!(toml::from_str::<ReprojectParams>("edge = { percent = 2 }\n").is_err());
    }
}
