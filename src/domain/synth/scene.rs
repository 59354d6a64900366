//! The synthetic tissue: a height-field surface `z = f(x, y)` in the scene
//! ("world") frame, textured with real SCARED images.
//!
//! The surface is a uniform bicubic B-spline over a 0.25 mm control grid
//! (de Boor, "A Practical Guide to Splines", 1978). Control points sample an
//! analytic mix of smooth tilt, long waves, Gaussian bumps and a few
//! *occluding folds* (steep tanh steps whose far side is deeper, facing away
//! from the optical axis, so they hide tissue behind them as overlapping
//! tissue lobes do). A B-spline is C2 (smooth shading, Newton-friendly) and
//! its derivative is a quadratic B-spline of control-point differences, so
//! the largest control difference bounds the slope exactly: per-tile slope
//! bounds make the ray marcher in `render.rs` both safe and fast.
//!
//! The albedo is a mosaic of the real keyframe and video images in
//! `tests/fixtures/scared/` (embedded at compile time), mapped onto the world
//! xy plane with a per-sequence rotation and offset and sampled through a
//! mipmap (Williams, "Pyramidal parametrics", SIGGRAPH 1983) so that sub-pixel
//! texture detail is filtered rather than aliased.

use super::rng::{SplitMix64, mix64};
use image::ImageFormat;
use nalgebra::{Matrix2, Vector2, Vector3};
use rayon::prelude::*;
use std::sync::{Arc, OnceLock};

/// Control-grid spacing (mm): fine enough for the 1 mm wide fold walls.
const SPACING_MM: f64 = 0.25;
/// World xy half-extents covered by control points (mm); beyond them the
/// surface is extended by clamping. Covers the whole field of view at the
/// far end of the depth range, from anywhere on the trajectory.
const HALF_EXTENT_MM: [f64; 2] = [150.0, 130.0];
/// Control cells per slope-bound tile (4 mm).
const TILE_CELLS: usize = 16;
/// All heights are squashed smoothly into (CENTRE - HALF, CENTRE + HALF) so
/// that with the trajectory's small depth changes every depth seen by a camera
/// stays inside SCARED's 40-150 mm.
const Z_CENTRE_MM: f64 = 90.0;
const Z_HALF_RANGE_MM: f64 = 38.0;

/// Size of one level-0 texel on the tissue (mm): 1280 texels span 115 mm, so
/// a full-resolution SCARED camera at 80 mm sees about one texel per pixel.
pub(super) const TEXEL_MM: f64 = 0.09;

/// A smooth step of height `amplitude` across a slightly bent line, fading out
/// along the line: a tissue lobe lying over deeper tissue.
#[derive(Clone, Debug)]
struct Fold {
    origin: Vector2<f64>,
    /// Unit, perpendicular to the fold line, pointing to the deep side.
    normal: Vector2<f64>,
    amplitude: f64,
    width: f64,
    half_length: f64,
    bend: f64,
    bend_wavenumber: f64,
}

#[derive(Clone, Debug)]
struct Bump {
    centre: Vector2<f64>,
    amplitude: f64,
    /// Inverse covariance of the anisotropic Gaussian.
    inv_cov: Matrix2<f64>,
}

#[derive(Clone, Debug)]
struct Wave {
    amplitude: f64,
    wavevector: Vector2<f64>,
    phase: f64,
}

/// The analytic shape sampled into the control grid.
#[derive(Clone, Debug)]
struct Shape {
    base: f64,
    tilt: Vector2<f64>,
    waves: Vec<Wave>,
    bumps: Vec<Bump>,
    folds: Vec<Fold>,
}

impl Shape {
    fn random(rng: &mut SplitMix64) -> Self {
        let base = rng.range(75.0, 100.0);
        let tilt = Vector2::new(rng.range(-0.12, 0.12), rng.range(-0.12, 0.12));
        let waves = (0..3)
            .map(|_| {
                let dir = rng.range(0.0, std::f64::consts::TAU);
                let k = std::f64::consts::TAU / rng.range(35.0, 90.0);
                Wave {
                    amplitude: rng.range(1.5, 4.0),
                    wavevector: Vector2::new(dir.cos(), dir.sin()) * k,
                    phase: rng.range(0.0, 6.3),
                }
            })
            .collect();
        let bumps = (0..12)
            .map(|_| {
                let (sa, sb, rot) = (
                    rng.range(5.0, 16.0),
                    rng.range(5.0, 16.0),
                    rng.range(0.0, 3.2),
                );
                let r = nalgebra::Rotation2::new(rot).into_inner();
                let inv_cov =
                    r * Matrix2::new(1.0 / (sa * sa), 0.0, 0.0, 1.0 / (sb * sb)) * r.transpose();
                Bump {
                    centre: Vector2::new(rng.range(-80.0, 80.0), rng.range(-65.0, 65.0)),
                    amplitude: rng.sign() * rng.range(2.5, 8.0),
                    inv_cov,
                }
            })
            .collect();
        let folds = (0..3)
            .map(|_| {
                // Between 18 and 45 mm off the optical axis, so at the 80-90 mm
                // working distance rays reach the wall at more than 12 degrees
                // and the steep (slope ~6) wall is hidden: an occlusion edge.
                let angle = rng.range(0.0, std::f64::consts::TAU);
                let normal = Vector2::new(angle.cos(), angle.sin());
                Fold {
                    origin: normal * rng.range(18.0, 45.0),
                    normal,
                    amplitude: rng.range(7.0, 13.0),
                    width: rng.range(0.8, 1.2),
                    half_length: rng.range(15.0, 30.0),
                    bend: rng.range(1.0, 4.0),
                    bend_wavenumber: std::f64::consts::TAU / rng.range(25.0, 50.0),
                }
            })
            .collect();
        Shape {
            base,
            tilt,
            waves,
            bumps,
            folds,
        }
    }

    fn height(&self, p: Vector2<f64>) -> f64 {
        let mut z = self.base + self.tilt.dot(&p);
        for w in &self.waves {
            z += w.amplitude * (w.wavevector.dot(&p) + w.phase).sin();
        }
        for b in &self.bumps {
            let d = p - b.centre;
            let m = d.dot(&(b.inv_cov * d));
            // Beyond 6 sigma the bump is below 1e-7 of its height.
            if m < 72.0 {
                z += b.amplitude * (-0.5 * m).exp();
            }
        }
        for f in &self.folds {
            let d = p - f.origin;
            let along = d.perp(&f.normal); // signed distance along the fold line
            let r = along / f.half_length;
            // exp(-r^4) < 1e-7 beyond r = 2.
            if r.abs() < 2.0 {
                let across = f.normal.dot(&d) + f.bend * (f.bend_wavenumber * along).sin();
                z += f.amplitude
                    * (-(r * r * r * r)).exp()
                    * 0.5
                    * (1.0 + (across / f.width).tanh());
            }
        }
        Z_CENTRE_MM + Z_HALF_RANGE_MM * ((z - Z_CENTRE_MM) / Z_HALF_RANGE_MM).tanh()
    }
}

/// The tissue surface: a bicubic B-spline height field with per-tile slope bounds.
pub struct Surface {
    origin: Vector2<f64>,
    nx: usize,
    ny: usize,
    control: Vec<f32>,
    tiles_x: usize,
    tiles_y: usize,
    /// Slope bound and lowest height over each tile and its 8 neighbours.
    tile_bounds: Vec<TileBounds>,
    /// Bounds of the surface (B-splines lie in the hull of their control points).
    pub z_min: f64,
    pub z_max: f64,
}

/// What is known of the surface near a point (see [`Surface::bounds`]).
#[derive(Clone, Copy, Debug)]
pub struct TileBounds {
    /// Upper bound of |grad f|.
    pub slope: f32,
    /// Lower bound of f.
    pub z_min: f32,
}

/// Height and gradient of the surface at one point.
#[derive(Clone, Copy, Debug)]
pub struct HeightSample {
    pub z: f64,
    pub grad: Vector2<f64>,
}

#[inline]
fn bspline_weights(t: f64) -> ([f64; 4], [f64; 4]) {
    let (t2, t3, s) = (t * t, t * t * t, 1.0 - t);
    let w = [
        s * s * s / 6.0,
        (3.0 * t3 - 6.0 * t2 + 4.0) / 6.0,
        (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t3 / 6.0,
    ];
    let dw = [
        -s * s / 2.0,
        (3.0 * t2 - 4.0 * t) / 2.0,
        (-3.0 * t2 + 2.0 * t + 1.0) / 2.0,
        t2 / 2.0,
    ];
    (w, dw)
}

impl Surface {
    /// A random tissue surface.
    pub fn random(rng: &mut SplitMix64) -> Self {
        Self::from_shape(&Shape::random(rng))
    }

    fn from_shape(shape: &Shape) -> Self {
        let origin = Vector2::new(-HALF_EXTENT_MM[0], -HALF_EXTENT_MM[1]);
        let nx = (2.0 * HALF_EXTENT_MM[0] / SPACING_MM) as usize + 1;
        let ny = (2.0 * HALF_EXTENT_MM[1] / SPACING_MM) as usize + 1;
        let mut control = vec![0f32; nx * ny];
        control.par_chunks_mut(nx).enumerate().for_each(|(j, row)| {
            for (i, c) in row.iter_mut().enumerate() {
                let p = origin + Vector2::new(i as f64, j as f64) * SPACING_MM;
                *c = shape.height(p) as f32;
            }
        });
        let (z_min, z_max) = control.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &c| {
            (lo.min(c as f64), hi.max(c as f64))
        });
        let tiles_x = nx.div_ceil(TILE_CELLS);
        let tiles_y = ny.div_ceil(TILE_CELLS);
        // Largest control difference per tile, over the control points that
        // influence the tile (B-spline support: one cell before, two after).
        let mut own = vec![
            TileBounds {
                slope: 0.0,
                z_min: f32::MAX
            };
            tiles_x * tiles_y
        ];
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let (i0, i1) = (
                    (tx * TILE_CELLS).saturating_sub(1),
                    ((tx + 1) * TILE_CELLS + 2).min(nx - 1),
                );
                let (j0, j1) = (
                    (ty * TILE_CELLS).saturating_sub(1),
                    ((ty + 1) * TILE_CELLS + 2).min(ny - 1),
                );
                let (mut dx, mut dy, mut z_min) = (0f32, 0f32, f32::MAX);
                for j in j0..=j1 {
                    for i in i0..=i1 {
                        let c = control[j * nx + i];
                        z_min = z_min.min(c);
                        if i < i1 {
                            dx = dx.max((control[j * nx + i + 1] - c).abs());
                        }
                        if j < j1 {
                            dy = dy.max((control[(j + 1) * nx + i] - c).abs());
                        }
                    }
                }
                own[ty * tiles_x + tx] = TileBounds {
                    slope: dx.hypot(dy) / SPACING_MM as f32,
                    z_min,
                };
            }
        }
        let mut tile_bounds = own.clone();
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let mut m = TileBounds {
                    slope: 0.0,
                    z_min: f32::MAX,
                };
                for j in ty.saturating_sub(1)..=(ty + 1).min(tiles_y - 1) {
                    for i in tx.saturating_sub(1)..=(tx + 1).min(tiles_x - 1) {
                        let o = own[j * tiles_x + i];
                        m = TileBounds {
                            slope: m.slope.max(o.slope),
                            z_min: m.z_min.min(o.z_min),
                        };
                    }
                }
                tile_bounds[ty * tiles_x + tx] = m;
            }
        }
        Surface {
            origin,
            nx,
            ny,
            control,
            tiles_x,
            tiles_y,
            tile_bounds,
            z_min,
            z_max,
        }
    }

    /// Grid coordinates of `p`, clamped so the 4x4 support is inside the grid
    /// (clamping extends the surface constantly beyond its extent).
    #[inline]
    fn grid_coords(&self, p: Vector2<f64>) -> (usize, f64, usize, f64) {
        let u = ((p.x - self.origin.x) / SPACING_MM).clamp(1.0, (self.nx - 3) as f64 - 1e-9);
        let v = ((p.y - self.origin.y) / SPACING_MM).clamp(1.0, (self.ny - 3) as f64 - 1e-9);
        // u, v >= 1 after the clamp, so truncation is floor (and much cheaper
        // than libm's floor on baseline x86-64).
        let (i, j) = (u as usize, v as usize);
        (i, u - i as f64, j, v - j as f64)
    }

    /// Height and gradient at world `p` = (x, y).
    #[inline]
    pub fn sample(&self, p: Vector2<f64>) -> HeightSample {
        let (i, tx, j, ty) = self.grid_coords(p);
        let (wx, dwx) = bspline_weights(tx);
        let (wy, dwy) = bspline_weights(ty);
        let (mut z, mut gx, mut gy) = (0.0, 0.0, 0.0);
        for (b, (&wyb, &dwyb)) in wy.iter().zip(&dwy).enumerate() {
            let row = &self.control[(j + b - 1) * self.nx + i - 1..][..4];
            let (mut r, mut dr) = (0.0, 0.0);
            for a in 0..4 {
                let c = row[a] as f64;
                r += wx[a] * c;
                dr += dwx[a] * c;
            }
            z += wyb * r;
            gx += wyb * dr;
            gy += dwyb * r;
        }
        HeightSample {
            z,
            grad: Vector2::new(gx, gy) / SPACING_MM,
        }
    }

    /// Bounds of the surface's slope and height that hold within
    /// [`Self::SAFE_RADIUS_MM`] of `p` in x and in y (the point's tile and
    /// its neighbours).
    #[inline]
    pub fn bounds(&self, p: Vector2<f64>) -> TileBounds {
        let tile = SPACING_MM * TILE_CELLS as f64;
        let tx = (((p.x - self.origin.x) / tile).max(0.0) as usize).min(self.tiles_x - 1);
        let ty = (((p.y - self.origin.y) / tile).max(0.0) as usize).min(self.tiles_y - 1);
        self.tile_bounds[ty * self.tiles_x + tx]
    }

    /// How far from a point [`Self::bounds`] stay valid (one tile).
    pub const SAFE_RADIUS_MM: f64 = SPACING_MM * TILE_CELLS as f64;
}

/// A mipmapped RGB texture with mirrored-repeat addressing (mirror images are
/// not SIFT matches of each other, so repeats cannot fool COLMAP).
pub struct Texture {
    levels: Vec<Level>,
}

struct Level {
    width: usize,
    height: usize,
    texels: Vec<[f32; 3]>,
}

impl Level {
    #[inline]
    fn fetch(&self, i: i64, j: i64) -> [f32; 3] {
        fn mirror(i: i64, n: usize) -> usize {
            let n = n as i64;
            let m = i.rem_euclid(2 * n);
            (if m >= n { 2 * n - 1 - m } else { m }) as usize
        }
        self.texels[mirror(j, self.height) * self.width + mirror(i, self.width)]
    }

    /// Bilinear sample at level-local texel coordinates (texel centres at integers).
    #[inline]
    fn bilinear(&self, s: f64, t: f64) -> [f32; 3] {
        let (i, j) = (s.floor(), t.floor());
        let (fs, ft) = ((s - i) as f32, (t - j) as f32);
        let (i, j) = (i as i64, j as i64);
        let (a, b, c, d) = (
            self.fetch(i, j),
            self.fetch(i + 1, j),
            self.fetch(i, j + 1),
            self.fetch(i + 1, j + 1),
        );
        std::array::from_fn(|k| {
            (a[k] * (1.0 - fs) + b[k] * fs) * (1.0 - ft) + (c[k] * (1.0 - fs) + d[k] * fs) * ft
        })
    }

    fn halved(&self) -> Level {
        let (w, h) = ((self.width / 2).max(1), (self.height / 2).max(1));
        let texels = (0..w * h)
            .map(|k| {
                let (i, j) = ((k % w) as i64 * 2, (k / w) as i64 * 2);
                let q = [
                    self.fetch(i, j),
                    self.fetch(i + 1, j),
                    self.fetch(i, j + 1),
                    self.fetch(i + 1, j + 1),
                ];
                std::array::from_fn(|c| 0.25 * (q[0][c] + q[1][c] + q[2][c] + q[3][c]))
            })
            .collect();
        Level {
            width: w,
            height: h,
            texels,
        }
    }
}

impl Texture {
    fn from_level0(level0: Level) -> Self {
        let mut levels = vec![level0];
        while levels.last().is_some_and(|l| l.width > 1 || l.height > 1) {
            let next = levels.last().map(Level::halved).expect("non-empty");
            levels.push(next);
        }
        Texture { levels }
    }

    pub fn width(&self) -> usize {
        self.levels[0].width
    }

    pub fn height(&self) -> usize {
        self.levels[0].height
    }

    /// The mean colour: the coarsest (1x1) mipmap level.
    pub fn mean(&self) -> [f32; 3] {
        self.levels.last().expect("a texture has levels").texels[0]
    }

    /// Trilinear sample at level-0 texel coordinates (s, t) for a pixel
    /// footprint `footprint` texels wide.
    pub fn sample(&self, s: f64, t: f64, footprint: f64) -> [f32; 3] {
        let lod = footprint
            .max(1.0)
            .log2()
            .min((self.levels.len() - 1) as f64);
        let l0 = lod.floor() as usize;
        let frac = (lod - l0 as f64) as f32;
        let at = |l: usize| {
            let k = (1u64 << l) as f64;
            self.levels[l].bilinear((s + 0.5) / k - 0.5, (t + 0.5) / k - 0.5)
        };
        let a = at(l0);
        if frac == 0.0 || l0 + 1 >= self.levels.len() {
            return a;
        }
        let b = at(l0 + 1);
        std::array::from_fn(|c| a[c] * (1.0 - frac) + b[c] * frac)
    }
}

fn decode_png(bytes: &[u8]) -> image::RgbImage {
    image::load_from_memory_with_format(bytes, ImageFormat::Png)
        .expect("embedded fixture png decodes")
        .to_rgb8()
}

/// Mottling baked into the texture: +-MOTTLE relative brightness in blotches
/// of about 1 and 2.6 mm, so that at SCARED/4 resolution (0.33 mm per pixel)
/// the tissue still has SIFT-sized blobs where the real images' fine vessels
/// have been filtered away.
const MOTTLE: f64 = 0.22;
const MOTTLE_KEY: u64 = 0x5ca2_ed00_0000_0001;

/// Width of the cross-fade between mosaic tiles (texels): hides the seams.
const SEAM_BLEND_TEXELS: f64 = 96.0;

/// The shared tissue texture: a 2x2 mosaic of the real SCARED keyframe image
/// and video frame, the bottom row mirrored upside down (so one view never
/// contains the same unmirrored patch twice), tiles cross-faded at the seams.
pub(super) fn tissue_texture() -> &'static Texture {
    static TEXTURE: OnceLock<Texture> = OnceLock::new();
    TEXTURE.get_or_init(|| {
        let a = decode_png(include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/scared/Left_Image.png"
        )));
        let b = decode_png(include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/scared/frame_data000000_left.png"
        )));
        assert_eq!(
            a.dimensions(),
            b.dimensions(),
            "fixture images differ in size"
        );
        let (w, h) = (a.width() as i64, a.height() as i64);
        let mirror = |i: i64, n: i64| {
            if i < 0 {
                -1 - i
            } else if i >= n {
                2 * n - 1 - i
            } else {
                i
            }
        };
        // Tile (col, row): its image, and whether it is flipped upside down.
        let tile = |col: i64, row: i64, x: i64, y: i64| -> [f32; 3] {
            let (img, flip) = match (col, row) {
                (0, 0) => (&a, false),
                (1, 0) => (&b, false),
                (0, _) => (&b, true),
                _ => (&a, true),
            };
            let (lx, ly) = (mirror(x - col * w, w), mirror(y - row * h, h));
            let ly = if flip { h - 1 - ly } else { ly };
            img.get_pixel(lx as u32, ly as u32).0.map(|c| c as f32)
        };
        let weight = |t: i64, seam: i64| {
            smoothstep(((t as f64 + 0.5 - seam as f64) / SEAM_BLEND_TEXELS + 0.5).clamp(0.0, 1.0))
        };
        let mut texels = vec![[0f32; 3]; 4 * (w * h) as usize];
        texels
            .par_chunks_mut(2 * w as usize)
            .enumerate()
            .for_each(|(y, row)| {
                let y = y as i64;
                let wy = weight(y, h) as f32;
                for (x, t) in row.iter_mut().enumerate() {
                    let x = x as i64;
                    let wx = weight(x, w) as f32;
                    let mut acc = [0f32; 3];
                    for (col, row_, wt) in [
                        (0, 0, (1.0 - wx) * (1.0 - wy)),
                        (1, 0, wx * (1.0 - wy)),
                        (0, 1, (1.0 - wx) * wy),
                        (1, 1, wx * wy),
                    ] {
                        if wt > 0.0 {
                            let p = tile(col, row_, x, y);
                            (0..3).for_each(|c| acc[c] += wt * p[c]);
                        }
                    }
                    let q = Vector2::new(x as f64, y as f64);
                    let m = 1.0
                        + MOTTLE
                            * (value_noise(MOTTLE_KEY, ROTATE_37 * q / 11.0)
                                + value_noise(!MOTTLE_KEY, q / 29.0)
                                - 1.0);
                    *t = acc.map(|c| c * m as f32);
                }
            });
        Texture::from_level0(Level {
            width: 2 * w as usize,
            height: 2 * h as usize,
            texels,
        })
    })
}

/// Where the texture lies on the tissue: texel coordinates of a world point
/// are `tex_from_world * (x, y) + offset`.
#[derive(Clone, Copy, Debug)]
pub struct TextureMapping {
    pub tex_from_world: Matrix2<f64>,
    pub offset: Vector2<f64>,
}

impl TextureMapping {
    /// A random rotation and placement of `texture`, keeping the world origin
    /// (where the cameras look) well inside the mosaic.
    pub fn random(rng: &mut SplitMix64, texture: &Texture) -> Self {
        let r = nalgebra::Rotation2::new(rng.range(0.0, std::f64::consts::TAU)).into_inner();
        let centre = Vector2::new(texture.width() as f64, texture.height() as f64) * 0.5;
        let jitter = Vector2::new(rng.range(-150.0, 150.0), rng.range(-120.0, 120.0));
        TextureMapping {
            tex_from_world: r / TEXEL_MM,
            offset: centre + jitter,
        }
    }

    #[inline]
    pub fn apply(&self, p: Vector2<f64>) -> Vector2<f64> {
        self.tex_from_world * p + self.offset
    }
}

/// Everything the renderer needs about one sequence's tissue, at one moment
/// (see [`Scene::at_heave`]: a deforming scene is one `Scene` per frame,
/// sharing the surface).
#[derive(Clone)]
pub struct Scene {
    /// The tissue at rest.
    pub surface: Arc<Surface>,
    pub texture: &'static Texture,
    pub mapping: TextureMapping,
    /// Seed of the wet-patch pattern.
    wet_key: u64,
    /// How the tissue looks; the default is the textured, wet tissue (the
    /// hard cases of [`super::cases`] change it).
    pub appearance: Appearance,
    /// An instrument shaft between the camera and the tissue (the
    /// `occluder` hard case).
    pub instrument: Option<Instrument>,
    /// Breathing: a smooth bulge added to the surface at rest (none by
    /// default: the tissue is rigid).
    pub bulge: Option<Bulge>,
}

/// Mild tissue deformation, as breathing moves abdominal tissue under a
/// still endoscope: a Gaussian bulge of the surface along z, whose height
/// (`heave_mm`) changes from frame to frame while its shape stays. Real
/// SCARED sequences move by a fraction of a millimetre this way
/// (`../reference/real-data-figures.md`: "motion"); the scan and the frames
/// then see different tissue, which no rigid model can explain.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bulge {
    /// World xy of the bulge's peak.
    pub centre: Vector2<f64>,
    /// Its Gaussian width (mm).
    pub sigma_mm: f64,
    /// The peak's displacement along +z (away from the camera) at this moment (mm).
    pub heave_mm: f64,
}

impl Bulge {
    /// Displacement along z and its gradient at world `p`.
    #[inline]
    fn at(&self, p: Vector2<f64>) -> (f64, Vector2<f64>) {
        let d = p - self.centre;
        let s2 = self.sigma_mm * self.sigma_mm;
        let z = self.heave_mm * (-0.5 * d.norm_squared() / s2).exp();
        (z, -d * (z / s2))
    }

    /// Upper bound of the displacement's slope: |heave| e^(-1/2) / sigma, at
    /// one sigma from the centre.
    fn max_slope(&self) -> f64 {
        self.heave_mm.abs() * (-0.5f64).exp() / self.sigma_mm
    }
}

/// What a hard case may change in how the tissue reflects light.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Appearance {
    pub albedo: Albedo,
    pub gloss: Gloss,
}

/// Where the tissue's colour comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Albedo {
    /// The SCARED texture mosaic as it is.
    #[default]
    Texture,
    /// The texture's deviation from its mean colour scaled by this factor
    /// (0 = uniform tissue colour, 1 = the texture).
    Contrast(f32),
}

/// The specular part of the tissue's reflection.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Gloss {
    /// Small glints on wet patches (see [`Scene::wetness`]).
    #[default]
    WetPatches,
    /// None at all: a perfectly matte surface.
    Matte,
    /// Glare: broad wet areas ([`Scene::broad_wetness`]) under a strong,
    /// sharp highlight that saturates the sensor.
    Glare,
}

/// An instrument shaft in front of the tissue: a capsule (a cylinder with
/// a rounded tip) from `tip` along `axis` for `length` mm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Instrument {
    pub tip: Vector3<f64>,
    /// Unit, from the tip towards the far end of the shaft.
    pub axis: Vector3<f64>,
    pub length: f64,
    pub radius: f64,
}

impl Instrument {
    /// Ray parameter of the first hit of `origin + t dir` (t > 0), if any
    /// (ray-capsule intersection, after Quilez's "Intersectors" notes).
    pub fn intersect(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let len = dir.norm();
        let rd = dir / len;
        let ba = self.axis * self.length;
        let oa = origin - self.tip;
        let (baba, bard, baoa) = (ba.dot(&ba), ba.dot(&rd), ba.dot(&oa));
        let (rdoa, oaoa) = (rd.dot(&oa), oa.dot(&oa));
        let r2 = self.radius * self.radius;
        let a = baba - bard * bard;
        let b = baba * rdoa - baoa * bard;
        let c = baba * oaoa - baoa * baoa - r2 * baba;
        let h = b * b - a * c;
        if h < 0.0 {
            return None;
        }
        // The cylinder's side first, then the end spheres.
        let t = (-b - h.sqrt()) / a;
        let y = baoa + t * bard;
        let t = if y > 0.0 && y < baba {
            t
        } else {
            let oc = if y <= 0.0 {
                oa
            } else {
                origin - (self.tip + ba)
            };
            let b = rd.dot(&oc);
            let h = b * b - (oc.dot(&oc) - r2);
            if h <= 0.0 {
                return None;
            }
            -b - h.sqrt()
        };
        (t > 0.0).then_some(t / len)
    }

    /// Outward unit normal at a point of the surface.
    pub fn normal_at(&self, p: &Vector3<f64>) -> Vector3<f64> {
        let along = (p - self.tip).dot(&self.axis).clamp(0.0, self.length);
        (p - (self.tip + self.axis * along)).normalize()
    }
}

/// Size of the wet patches that make specular glints (mm).
const WET_CELL_MM: f64 = 1.5;
/// A 37 degree rotation (cos, sin) for the second noise octave.
const ROTATE_37: Matrix2<f64> = Matrix2::new(
    0.798_635_510_047_292_8,
    -0.601_815_023_152_048_3,
    0.601_815_023_152_048_3,
    0.798_635_510_047_292_8,
);

#[inline]
fn smoothstep(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Lattice value noise in [0, 1] with smoothstep interpolation, one lattice
/// cell per unit of `q`.
fn value_noise(key: u64, q: Vector2<f64>) -> f64 {
    let (i, j) = (q.x.floor(), q.y.floor());
    let (fu, fv) = (smoothstep(q.x - i), smoothstep(q.y - j));
    let lattice = |a: f64, b: f64| {
        let h = mix64(key ^ mix64((a as i64) as u64) ^ mix64((b as i64) as u64).rotate_left(32));
        (h >> 11) as f64 / (1u64 << 53) as f64
    };
    (lattice(i, j) * (1.0 - fu) + lattice(i + 1.0, j) * fu) * (1.0 - fv)
        + (lattice(i, j + 1.0) * (1.0 - fu) + lattice(i + 1.0, j + 1.0) * fu) * fv
}

impl Scene {
    pub fn random(rng: &mut SplitMix64) -> Self {
        let texture = tissue_texture();
        let surface = Surface::random(rng);
        let mapping = TextureMapping::random(rng, texture);
        Scene {
            surface: Arc::new(surface),
            texture,
            mapping,
            wet_key: rng.next_u64(),
            appearance: Appearance::default(),
            instrument: None,
            bulge: None,
        }
    }

    /// The same scene with its bulge (if any) at height `heave_mm`: cheap
    /// (the surface is shared), so a deforming sequence makes one per frame.
    pub fn at_heave(&self, heave_mm: f64) -> Scene {
        let mut s = self.clone();
        if let Some(b) = &mut s.bulge {
            b.heave_mm = heave_mm;
        }
        s
    }

    /// Height and gradient of the tissue as it is now (rest surface plus bulge).
    #[inline]
    pub fn height(&self, p: Vector2<f64>) -> HeightSample {
        let mut h = self.surface.sample(p);
        if let Some(b) = &self.bulge {
            let (z, g) = b.at(p);
            h.z += z;
            h.grad += g;
        }
        h
    }

    /// [`Surface::bounds`] widened by the bulge's largest slope and depth.
    #[inline]
    pub fn bounds(&self, p: Vector2<f64>) -> TileBounds {
        let mut b = self.surface.bounds(p);
        if let Some(bulge) = &self.bulge {
            b.slope += bulge.max_slope() as f32;
            b.z_min -= bulge.heave_mm.abs() as f32;
        }
        b
    }

    /// Lowest height of the tissue anywhere.
    pub fn z_min(&self) -> f64 {
        self.surface.z_min - self.bulge.map_or(0.0, |b| b.heave_mm.abs())
    }

    /// How wet (glossy) the tissue is at world `p`, in [0, 1]: smooth value
    /// noise (Perlin, "An image synthesizer", SIGGRAPH 1985, lattice variant)
    /// thresholded so that glints appear in small patches, as on real mucosa,
    /// rather than as one broad Phong highlight.
    pub fn wetness(&self, p: Vector2<f64>) -> f64 {
        // Two octaves on rotated lattices, so the lattice's squares do not show.
        let n = 0.6 * value_noise(self.wet_key, p / WET_CELL_MM)
            + 0.4 * value_noise(mix64(self.wet_key), ROTATE_37 * p / (0.55 * WET_CELL_MM));
        smoothstep(((n - 0.55) / 0.2).clamp(0.0, 1.0))
    }

    /// Wetness of the `specular` hard case: the same noise with a lower
    /// threshold, so that most of the tissue is wet and glare forms blobs
    /// several millimetres across.
    pub fn broad_wetness(&self, p: Vector2<f64>) -> f64 {
        let n = 0.6 * value_noise(self.wet_key, p / WET_CELL_MM)
            + 0.4 * value_noise(mix64(self.wet_key), ROTATE_37 * p / (0.55 * WET_CELL_MM));
        smoothstep(((n - 0.35) / 0.2).clamp(0.0, 1.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn surface() -> Surface {
        Surface::random(&mut SplitMix64::new(3))
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let s = surface();
        let mut rng = SplitMix64::new(1);
        for _ in 0..200 {
            let p = Vector2::new(rng.range(-100.0, 100.0), rng.range(-90.0, 90.0));
            let h = 1e-5;
            let g = s.sample(p).grad;
            let fx = (s.sample(p + Vector2::new(h, 0.0)).z - s.sample(p - Vector2::new(h, 0.0)).z)
                / (2.0 * h);
            let fy = (s.sample(p + Vector2::new(0.0, h)).z - s.sample(p - Vector2::new(0.0, h)).z)
                / (2.0 * h);
            assert!(
                (g.x - fx).abs() < 1e-4 && (g.y - fy).abs() < 1e-4,
                "{g:?} vs ({fx}, {fy})"
            );
        }
    }

    #[test]
    fn tile_bounds_hold_and_surface_has_steep_folds() {
        let s = surface();
        let mut rng = SplitMix64::new(2);
        let mut steepest: f64 = 0.0;
        for _ in 0..100_000 {
            let p = Vector2::new(rng.range(-120.0, 120.0), rng.range(-100.0, 100.0));
            let g = s.sample(p).grad.norm();
            steepest = steepest.max(g);
            // Anywhere within the safe radius the bound must hold.
            let q = p + Vector2::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0))
                * Surface::SAFE_RADIUS_MM
                * 0.7;
            let b = s.bounds(q);
            assert!(g <= b.slope as f64 + 1e-6, "slope {g} > bound {}", b.slope);
            assert!(
                s.sample(p).z >= b.z_min as f64 - 1e-4,
                "height below bound {}",
                b.z_min
            );
        }
        assert!(
            steepest > 3.0,
            "no occluding folds (steepest slope {steepest})"
        );
    }

    #[test]
    fn heights_stay_in_the_squashed_range() {
        let s = surface();
        assert!(s.z_min > Z_CENTRE_MM - Z_HALF_RANGE_MM && s.z_max < Z_CENTRE_MM + Z_HALF_RANGE_MM);
        assert!(
            s.z_max - s.z_min > 15.0,
            "surface too flat: {} .. {}",
            s.z_min,
            s.z_max
        );
    }

    #[test]
    fn texture_is_mirrored_mosaic_and_mipmap_averages() {
        let t = tissue_texture();
        assert_eq!((t.width(), t.height()), (2560, 2048));
        let l0 = &t.levels[0];
        // Mirrored addressing: the texel left of the mosaic is texel 0.
        assert_eq!(l0.fetch(-1, 5), l0.fetch(0, 5));
        // Away from the seams a texel is its source pixel times one mottle
        // factor (the same for all channels); the bottom row mirrors the top
        // row's other image.
        let a = decode_png(include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/scared/Left_Image.png"
        )));
        let b = decode_png(include_bytes!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/scared/frame_data000000_left.png"
        )));
        for ((x, y), src) in [
            ((5, 5), a.get_pixel(5, 5)),
            ((2000, 2047), a.get_pixel(720, 0)),
            ((1500, 300), b.get_pixel(220, 300)),
        ] {
            let t = l0.fetch(x, y);
            let ratios: Vec<f32> = (0..3).map(|c| t[c] / src.0[c].max(1) as f32).collect();
            assert!(
                ratios.iter().all(|r| (r - ratios[0]).abs() < 1e-3),
                "({x}, {y}): {t:?} vs {src:?}"
            );
            assert!(
                (ratios[0] as f64 - 1.0).abs() <= MOTTLE,
                "({x}, {y}): mottle {}",
                ratios[0]
            );
        }
        let mean =
            |l: &Level| l.texels.iter().map(|p| p[1] as f64).sum::<f64>() / l.texels.len() as f64;
        assert!((mean(&t.levels[0]) - mean(&t.levels[3])).abs() < 0.5);
        // A point sample at an integer texel returns that texel.
        assert_eq!(t.sample(10.0, 20.0, 1.0), l0.fetch(10, 20));
    }
}
