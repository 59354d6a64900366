//! Bouguet stereo rectification, as OpenCV's `stereoRectify` and
//! `initUndistortRectifyMap`; [`StereoRectifier`] applies the maps with the
//! bilinear `remap` of [`crate::domain::stereo::remap`].
//!
//! Algorithm: J.-Y. Bouguet's Camera Calibration Toolbox for Matlab
//! (`rectify_stereo_pair.m`), as ported to OpenCV (`cvStereoRectify` in
//! calib3d/src/calibration.cpp, G. Bradski and A. Kaehler, *Learning OpenCV*,
//! 2008, ch. 12): split the rotation between the cameras in half, then rotate
//! both so the baseline is the new x (or y) axis; choose one focal length
//! (the mean vertical focal length) and principal points that centre the
//! undistorted image corners; finally scale the focal length between the
//! "all pixels valid" (`alpha = 0`) and "no source pixel lost" (`alpha = 1`)
//! rectangles found by undistorting a 9x9 grid of image points.
//!
//! This is a re-implementation, not a binding, and it follows OpenCV step for
//! step (including where OpenCV rounds intermediate points to `f32` and its
//! fixed five-iteration point undistortion), because the SCARED tooling and
//! the stereo networks evaluated on it rectify with OpenCV: agreeing with it
//! to 1e-6 keeps our ground-truth disparities on the same pixel grid as the
//! images those networks see. The test suite checks agreement against `cv2`.
//!
//! Conventions: pixel coordinates are OpenCV's (top-left pixel centre at
//! (0, 0)); `R1` maps points from the unrectified left camera to the
//! rectified left camera (`rect_left_from_left`), `P1`/`P2` project points
//! given in the *rectified left* frame (P2 carries the baseline as
//! `P2[0,3] = f * Tx`, `Tx < 0` for a right camera to the right).

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, StereoCalibration};
use crate::domain::core::types::Grid;
use crate::domain::stereo::remap::{RemapPixel, RemapTable, remap_bilinear};
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector2, Vector3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How to scale the rectified focal length (OpenCV's `alpha`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum RectifyScaling {
    /// OpenCV's default `alpha = -1`: keep the mean vertical focal length, no
    /// zoom (some invalid pixels, some source pixels lost).
    NoScaling,
    /// `alpha` in [0, 1]: 0 zooms in until only valid pixels remain, 1 zooms
    /// out until every source pixel is kept; values in between interpolate.
    /// Values above 1 are clamped to 1 (as OpenCV does).
    Alpha(f64),
}

/// Options of [`stereo_rectify`]; `Default` is OpenCV's default call
/// (`flags = CALIB_ZERO_DISPARITY`, `alpha = -1`, `newImageSize = imageSize`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RectifyOptions {
    pub scaling: RectifyScaling,
    /// `CALIB_ZERO_DISPARITY`: both rectified principal points equal, so a
    /// point at infinity has disparity 0 and Z = f B / d exactly.
    pub zero_disparity: bool,
    /// Size of the rectified images; `None` keeps the calibration size
    /// (OpenCV's `newImageSize = Size()`).
    pub new_size: Option<(u32, u32)>,
}

impl Default for RectifyOptions {
    fn default() -> Self {
        RectifyOptions {
            scaling: RectifyScaling::NoScaling,
            zero_disparity: true,
            new_size: None,
        }
    }
}

/// An integer pixel rectangle with cv::Rect semantics (x, y of the top-left
/// pixel; empty rectangles are all zero).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PixelRect {
    pub x: i32,
    pub y: i32,
    pub width: i32,
    pub height: i32,
}

impl PixelRect {
    /// cv::Rect's `&`: the intersection, or the all-zero rectangle.
    fn intersect(&self, other: &PixelRect) -> PixelRect {
        let x0 = self.x.max(other.x);
        let y0 = self.y.max(other.y);
        let x1 = (self.x + self.width).min(other.x + other.width);
        let y1 = (self.y + self.height).min(other.y + other.height);
        if x1 <= x0 || y1 <= y0 {
            return PixelRect {
                x: 0,
                y: 0,
                width: 0,
                height: 0,
            };
        }
        PixelRect {
            x: x0,
            y: y0,
            width: x1 - x0,
            height: y1 - y0,
        }
    }

    /// Whether pixel (x, y) lies at least `margin` pixels inside.
    pub fn contains_with_margin(&self, x: i32, y: i32, margin: i32) -> bool {
        x >= self.x + margin
            && y >= self.y + margin
            && x < self.x + self.width - margin
            && y < self.y + self.height - margin
    }
}

/// Output of [`stereo_rectify`]: OpenCV's R1 R2 P1 P2 Q and valid-pixel ROIs.
///
/// Serialises with the matrices as row-major nested arrays (nalgebra is
/// built without serde here).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(into = "RectificationRecord", from = "RectificationRecord")]
pub struct Rectification {
    /// `rect_left_from_left`.
    pub r1: Matrix3<f64>,
    /// `rect_right_from_right`.
    pub r2: Matrix3<f64>,
    pub p1: Matrix3x4<f64>,
    pub p2: Matrix3x4<f64>,
    /// Disparity-to-depth matrix: `Q [x y d 1]^T ~ [X Y Z 1]^T` in the
    /// rectified left frame.
    pub q: Matrix4<f64>,
    /// Rectified image size (width, height).
    pub size: (u32, u32),
    /// Rectangles of the rectified images in which every pixel is valid.
    pub valid_roi_left: PixelRect,
    pub valid_roi_right: PixelRect,
}

/// Serde form of [`Rectification`]: matrices as rows.
#[derive(Serialize, Deserialize)]
struct RectificationRecord {
    r1: [[f64; 3]; 3],
    r2: [[f64; 3]; 3],
    p1: [[f64; 4]; 3],
    p2: [[f64; 4]; 3],
    q: [[f64; 4]; 4],
    size: (u32, u32),
    valid_roi_left: PixelRect,
    valid_roi_right: PixelRect,
}

fn rows<const R: usize, const C: usize>(m: &nalgebra::SMatrix<f64, R, C>) -> [[f64; C]; R] {
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

fn from_rows<const R: usize, const C: usize>(r: &[[f64; C]; R]) -> nalgebra::SMatrix<f64, R, C> {
    nalgebra::SMatrix::from_fn(|i, j| r[i][j])
}

impl From<Rectification> for RectificationRecord {
    fn from(r: Rectification) -> Self {
        RectificationRecord {
            r1: rows(&r.r1),
            r2: rows(&r.r2),
            p1: rows(&r.p1),
            p2: rows(&r.p2),
            q: rows(&r.q),
            size: r.size,
            valid_roi_left: r.valid_roi_left,
            valid_roi_right: r.valid_roi_right,
        }
    }
}

impl From<RectificationRecord> for Rectification {
    fn from(r: RectificationRecord) -> Self {
        Rectification {
            r1: from_rows(&r.r1),
            r2: from_rows(&r.r2),
            p1: from_rows(&r.p1),
            p2: from_rows(&r.p2),
            q: from_rows(&r.q),
            size: r.size,
            valid_roi_left: r.valid_roi_left,
            valid_roi_right: r.valid_roi_right,
        }
    }
}

impl Rectification {
    /// Rectified focal length in pixels (equal for x and y, both cameras).
    pub fn focal_px(&self) -> f64 {
        self.p1[(0, 0)]
    }

    /// Baseline in mm, positive: `-P2[0,3] / P2[0,0]` (the rectified one;
    /// the unrectified `fx` and `|T|` are a slip to avoid).
    pub fn baseline_mm(&self) -> f64 {
        -self.p2[(0, 3)] / self.p2[(0, 0)]
    }

    /// Disparity of a point at infinity, `cx_left - cx_right` (0 with
    /// `zero_disparity`).
    pub fn disparity_offset(&self) -> f64 {
        self.p1[(0, 2)] - self.p2[(0, 2)]
    }

    /// Whether the baseline is horizontal (disparity along x), the only
    /// layout the stereo code here handles.
    pub fn is_horizontal(&self) -> bool {
        self.p2[(1, 3)] == 0.0
    }

    /// Pinhole model of the rectified left camera.
    pub fn rectified_left(&self) -> PinholeIntrinsics {
        let k: Matrix3<f64> = self.p1.fixed_view::<3, 3>(0, 0).into_owned();
        PinholeIntrinsics::from_matrix(&k, self.size.0, self.size.1)
    }
}

/// Why rectification is impossible.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RectifyError {
    #[error("stereo baseline is zero")]
    ZeroBaseline,
    #[error("calibration image sizes differ (left {0}x{1}, right {2}x{3})")]
    SizeMismatch(u32, u32, u32, u32),
}

/// OpenCV's `Rodrigues` for a 3x3 matrix: orthonormalise by SVD (R = U V^T),
/// then the axis-angle vector with `theta = acos((tr R - 1) / 2)`.
fn rotation_vector(r: &Matrix3<f64>) -> Vector3<f64> {
    let svd = r.svd(true, true);
    let r = svd.u.expect("u requested") * svd.v_t.expect("v_t requested");
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let s = (v.norm_squared() * 0.25).sqrt();
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = c.acos();
    if s >= 1e-5 {
        return v * (theta / (2.0 * s));
    }
    if c > 0.0 {
        return Vector3::zeros();
    }
    // Rotation by ~180 degrees: the axis comes from the diagonal, with signs
    // fixed from the off-diagonal terms exactly as OpenCV does.
    let mut axis = Vector3::new(
        ((r[(0, 0)] + 1.0) * 0.5).max(0.0).sqrt(),
        ((r[(1, 1)] + 1.0) * 0.5).max(0.0).sqrt() * if r[(0, 1)] < 0.0 { -1.0 } else { 1.0 },
        ((r[(2, 2)] + 1.0) * 0.5).max(0.0).sqrt() * if r[(0, 2)] < 0.0 { -1.0 } else { 1.0 },
    );
    if axis.x.abs() < axis.y.abs()
        && axis.x.abs() < axis.z.abs()
        && (r[(1, 2)] > 0.0) != (axis.y * axis.z > 0.0)
    {
        axis.z = -axis.z;
    }
    axis * (theta / axis.norm())
}

/// OpenCV's `Rodrigues` for a vector: `R = cos t I + (1 - cos t) r r^T + sin t [r]x`.
fn rotation_matrix(v: &Vector3<f64>) -> Matrix3<f64> {
    let theta = v.norm();
    if theta < f64::EPSILON {
        return Matrix3::identity();
    }
    let r = v / theta;
    let (s, c) = theta.sin_cos();
    Matrix3::identity() * c + r * r.transpose() * (1.0 - c) + r.cross_matrix() * s
}

/// OpenCV's `undistortPoints` to normalised coordinates with its default
/// fixed five fixed-point iterations (no convergence test), which is what
/// `stereoRectify` uses; OpenCV multiplies by `1/fx` rather than dividing.
fn undistort_normalised(k: &PinholeIntrinsics, d: &Distortion, u: f64, v: f64) -> Vector2<f64> {
    let x0 = (u - k.cx) * (1.0 / k.fx);
    let y0 = (v - k.cy) * (1.0 / k.fy);
    let (mut x, mut y) = (x0, y0);
    for _ in 0..5 {
        let r2 = x * x + y * y;
        let icdist = 1.0 / (1.0 + ((d.k3 * r2 + d.k2) * r2 + d.k1) * r2);
        let delta_x = 2.0 * d.p1 * x * y + d.p2 * (r2 + 2.0 * x * x);
        let delta_y = d.p1 * (r2 + 2.0 * y * y) + 2.0 * d.p2 * x * y;
        x = (x0 - delta_x) * icdist;
        y = (y0 - delta_y) * icdist;
    }
    Vector2::new(x, y)
}

/// An axis-aligned rectangle in continuous coordinates.
#[derive(Clone, Copy, Debug)]
struct RectF {
    x: f64,
    y: f64,
    width: f64,
    height: f64,
}

/// OpenCV's `getUndistortRectangles` (`icvGetRectangles`): undistort a 9x9
/// grid over the image, rectify by R and project by P; `inner` is bounded by
/// the grid's border rows/columns (all pixels valid), `outer` contains all
/// grid points (no pixel lost).
fn undistort_rectangles(
    k: &PinholeIntrinsics,
    d: &Distortion,
    r: &Matrix3<f64>,
    p: &Matrix3x4<f64>,
) -> (RectF, RectF) {
    const N: u32 = 9;
    let rr = p.fixed_view::<3, 3>(0, 0) * r;
    let (mut ix0, mut ix1, mut iy0, mut iy1) = (
        -f32::MAX as f64,
        f32::MAX as f64,
        -f32::MAX as f64,
        f32::MAX as f64,
    );
    let (mut ox0, mut ox1, mut oy0, mut oy1) = (
        f32::MAX as f64,
        -f32::MAX as f64,
        f32::MAX as f64,
        -f32::MAX as f64,
    );
    for gy in 0..N {
        for gx in 0..N {
            let u = gx as f64 * (k.width - 1) as f64 / (N - 1) as f64;
            let v = gy as f64 * (k.height - 1) as f64 / (N - 1) as f64;
            let n = undistort_normalised(k, d, u, v);
            let w = 1.0 / (rr[(2, 0)] * n.x + rr[(2, 1)] * n.y + rr[(2, 2)]);
            let px = (rr[(0, 0)] * n.x + rr[(0, 1)] * n.y + rr[(0, 2)]) * w;
            let py = (rr[(1, 0)] * n.x + rr[(1, 1)] * n.y + rr[(1, 2)]) * w;
            ox0 = ox0.min(px);
            ox1 = ox1.max(px);
            oy0 = oy0.min(py);
            oy1 = oy1.max(py);
            if gx == 0 {
                ix0 = ix0.max(px);
            }
            if gx == N - 1 {
                ix1 = ix1.min(px);
            }
            if gy == 0 {
                iy0 = iy0.max(py);
            }
            if gy == N - 1 {
                iy1 = iy1.min(py);
            }
        }
    }
    (
        RectF {
            x: ix0,
            y: iy0,
            width: ix1 - ix0,
            height: iy1 - iy0,
        },
        RectF {
            x: ox0,
            y: oy0,
            width: ox1 - ox0,
            height: oy1 - oy0,
        },
    )
}

/// Principal point that centres the four undistorted, rotated image corners
/// projected with focal `fc` (before the alpha scaling). OpenCV does this in
/// `f32` points; we round where it does so both agree to float precision.
fn centring_principal_point(
    k: &PinholeIntrinsics,
    d: &Distortion,
    r: &Matrix3<f64>,
    fc: f64,
) -> Vector2<f64> {
    let (nx, ny) = (k.width as f64, k.height as f64);
    let mut sum = Vector2::zeros();
    for (u, v) in [
        (0.0, 0.0),
        (nx - 1.0, 0.0),
        (0.0, ny - 1.0),
        (nx - 1.0, ny - 1.0),
    ] {
        let n = undistort_normalised(k, d, u as f32 as f64, v as f32 as f64);
        let x = Vector3::new(n.x as f32 as f64, n.y as f32 as f64, 1.0);
        let y = r * x;
        let iz = 1.0 / y.z;
        sum += Vector2::new(
            (fc * (y.x * iz)) as f32 as f64,
            (fc * (y.y * iz)) as f32 as f64,
        );
    }
    let avg = sum / 4.0;
    Vector2::new((nx - 1.0) / 2.0 - avg.x, (ny - 1.0) / 2.0 - avg.y)
}

/// Bouguet's rectifying rotations from the right camera's `r` and `t`
/// (`right_from_left`): half of the inverse rotation for each camera, then
/// both rotated so that the baseline is the x axis (horizontal rig, axis 0)
/// or the y axis (vertical, 1). Returns R1, R2 and that axis.
fn rectifying_rotations(
    r: &Matrix3<f64>,
    t_in: Vector3<f64>,
) -> Result<(Matrix3<f64>, Matrix3<f64>, usize), RectifyError> {
    // Half of the inverse rotation for each camera (Bouguet's averaging).
    let r_r = rotation_matrix(&(rotation_vector(r) * -0.5));
    let t = r_r * t_in;
    let idx = if t.x.abs() > t.y.abs() { 0 } else { 1 };
    let c = t[idx];
    let nt = t.norm();
    if nt <= 0.0 {
        return Err(RectifyError::ZeroBaseline);
    }
    let mut uu = Vector3::zeros();
    uu[idx] = if c > 0.0 { 1.0 } else { -1.0 };
    // Rotate the half-rotated baseline onto the x (or y) axis.
    let mut ww = t.cross(&uu);
    let nw = ww.norm();
    if nw > 0.0 {
        ww *= (c.abs() / nt).acos() / nw;
    }
    let w_r = rotation_matrix(&ww);
    Ok((w_r * r_r.transpose(), w_r * r_r, idx))
}

/// The focal-length zoom of OpenCV's `alpha` (clamped to 1) for a rectified
/// image of `new_size`: between the largest zoom that keeps each camera's
/// `inner` rectangle's edges outside the viewport (s0, `alpha = 0`) and the
/// smallest that keeps its `outer` one inside (s1, `alpha = 1`). `centres`
/// are each camera's (scaled, unscaled) principal points.
fn alpha_zoom(
    alpha: f64,
    new_size: (f64, f64),
    centres: [(&Vector2<f64>, &Vector2<f64>); 2],
    inner: [&RectF; 2],
    outer: [&RectF; 2],
) -> f64 {
    let alpha = alpha.min(1.0);
    let (new_wf, new_hf) = new_size;
    let ratios = |(c, c0): (&Vector2<f64>, &Vector2<f64>), r: &RectF| {
        [
            c.x / (c0.x - r.x),
            c.y / (c0.y - r.y),
            (new_wf - 1.0 - c.x) / (r.x + r.width - c0.x),
            (new_hf - 1.0 - c.y) / (r.y + r.height - c0.y),
        ]
    };
    let s0 = ratios(centres[0], inner[0])
        .into_iter()
        .chain(ratios(centres[1], inner[1]))
        .fold(f64::NEG_INFINITY, f64::max);
    let s1 = ratios(centres[0], outer[0])
        .into_iter()
        .chain(ratios(centres[1], outer[1]))
        .fold(f64::INFINITY, f64::min);
    s0 * (1.0 - alpha) + s1 * alpha
}

/// Bouguet rectification of a calibrated rig, as OpenCV's `stereoRectify`.
pub fn stereo_rectify(
    calib: &StereoCalibration,
    opts: &RectifyOptions,
) -> Result<Rectification, RectifyError> {
    let (kl, kr) = (&calib.left, &calib.right);
    if (kl.width, kl.height) != (kr.width, kr.height) {
        return Err(RectifyError::SizeMismatch(
            kl.width, kl.height, kr.width, kr.height,
        ));
    }
    let (nx, ny) = (kl.width as f64, kl.height as f64);
    let t_in = calib.right_from_left.translation();
    let (r1, r2, idx) = rectifying_rotations(&calib.right_from_left.rotation_matrix(), t_in)?;
    let t = r2 * t_in;

    let (new_w, new_h) = opts.new_size.unwrap_or((kl.width, kl.height));
    let (new_wf, new_hf) = (new_w as f64, new_h as f64);
    let ratio = if idx == 1 {
        new_wf / nx / 2.0
    } else {
        new_hf / ny / 2.0
    };
    // OpenCV takes the focal length across the baseline (fy for horizontal rigs).
    let (fl, fr) = if idx == 0 {
        (kl.fy, kr.fy)
    } else {
        (kl.fx, kr.fx)
    };
    let mut fc_new = (fl + fr) * ratio;

    let mut cc = [
        centring_principal_point(kl, &calib.left_distortion, &r1, fc_new),
        centring_principal_point(kr, &calib.right_distortion, &r2, fc_new),
    ];
    if opts.zero_disparity {
        let m = (cc[0] + cc[1]) * 0.5;
        cc = [m, m];
    } else {
        // Keep the coordinate across the baseline equal, or the epipolar
        // lines would not align.
        let other = 1 - idx;
        let m = (cc[0][other] + cc[1][other]) * 0.5;
        cc[0][other] = m;
        cc[1][other] = m;
    }
    let t_idx = t[idx];

    let projection = |f: f64, c: &Vector2<f64>, baseline_term: f64| {
        let mut p = Matrix3x4::zeros();
        p[(0, 0)] = f;
        p[(1, 1)] = f;
        p[(0, 2)] = c.x;
        p[(1, 2)] = c.y;
        p[(2, 2)] = 1.0;
        p[(idx, 3)] = baseline_term;
        p
    };
    let p1_0 = projection(fc_new, &cc[0], 0.0);
    let p2_0 = projection(fc_new, &cc[1], t_idx * fc_new);
    let (inner1, outer1) = undistort_rectangles(kl, &calib.left_distortion, &r1, &p1_0);
    let (inner2, outer2) = undistort_rectangles(kr, &calib.right_distortion, &r2, &p2_0);

    let c1_0 = cc[0];
    let c2_0 = cc[1];
    let c1 = Vector2::new(new_wf * c1_0.x / nx, new_hf * c1_0.y / ny);
    let c2 = Vector2::new(new_wf * c2_0.x / nx, new_hf * c2_0.y / ny);
    let s = match opts.scaling {
        RectifyScaling::NoScaling => 1.0,
        RectifyScaling::Alpha(alpha) => alpha_zoom(
            alpha,
            (new_wf, new_hf),
            [(&c1, &c1_0), (&c2, &c2_0)],
            [&inner1, &inner2],
            [&outer1, &outer2],
        ),
    };
    fc_new *= s;
    let p1 = projection(fc_new, &c1, 0.0);
    let p2 = projection(fc_new, &c2, t_idx * fc_new);
    let viewport = PixelRect {
        x: 0,
        y: 0,
        width: new_w as i32,
        height: new_h as i32,
    };
    let roi = |inner: &RectF, c0: &Vector2<f64>, c: &Vector2<f64>| {
        PixelRect {
            x: ((inner.x - c0.x) * s + c.x).ceil() as i32,
            y: ((inner.y - c0.y) * s + c.y).ceil() as i32,
            width: (inner.width * s).floor() as i32,
            height: (inner.height * s).floor() as i32,
        }
        .intersect(&viewport)
    };
    let dc = if idx == 0 { c1.x - c2.x } else { c1.y - c2.y };
    #[rustfmt::skip]
    let q = Matrix4::new(
        1.0, 0.0, 0.0, -c1.x,
        0.0, 1.0, 0.0, -c1.y,
        0.0, 0.0, 0.0, fc_new,
        0.0, 0.0, -1.0 / t_idx, dc / t_idx,
    );
    Ok(Rectification {
        r1,
        r2,
        p1,
        p2,
        q,
        size: (new_w, new_h),
        valid_roi_left: roi(&inner1, &c1_0, &c1),
        valid_roi_right: roi(&inner2, &c2_0, &c2),
    })
}

/// OpenCV's `initUndistortRectifyMap`: for each pixel of the new image, undo
/// P and R to a normalised ray, apply the distortion, project with K.
pub(super) fn undistort_rectify_map(
    k: &PinholeIntrinsics,
    d: &Distortion,
    r: &Matrix3<f64>,
    p: &Matrix3x4<f64>,
    size: (u32, u32),
) -> RemapTable {
    let (w, h) = size;
    let ir = (p.fixed_view::<3, 3>(0, 0) * r)
        .try_inverse()
        .expect("rectifying homography is invertible (R orthonormal, f > 0)");
    let mut data = vec![[0f32; 2]; w as usize * h as usize];
    data.par_chunks_mut(w as usize)
        .enumerate()
        .for_each(|(i, row)| {
            for (j, out) in row.iter_mut().enumerate() {
                let ray = ir * Vector3::new(j as f64, i as f64, 1.0);
                let iw = 1.0 / ray.z;
                let (xd, yd) = d.distort(ray.x * iw, ray.y * iw);
                *out = [(k.fx * xd + k.cx) as f32, (k.fy * yd + k.cy) as f32];
            }
        });
    Grid::from_vec(w, h, data)
}

/// Rectification plus the two remap tables, ready to rectify image pairs.
#[derive(Clone, Debug)]
pub struct StereoRectifier {
    pub rect: Rectification,
    pub left_map: RemapTable,
    pub right_map: RemapTable,
}

impl StereoRectifier {
    pub fn new(calib: &StereoCalibration, opts: &RectifyOptions) -> Result<Self, RectifyError> {
        let rect = stereo_rectify(calib, opts)?;
        let left_map = undistort_rectify_map(
            &calib.left,
            &calib.left_distortion,
            &rect.r1,
            &rect.p1,
            rect.size,
        );
        let right_map = undistort_rectify_map(
            &calib.right,
            &calib.right_distortion,
            &rect.r2,
            &rect.p2,
            rect.size,
        );
        Ok(StereoRectifier {
            rect,
            left_map,
            right_map,
        })
    }

    /// Rectifies an unrectified (distorted) left/right pair.
    pub fn rectify_pair<T: RemapPixel>(
        &self,
        left: &Grid<T>,
        right: &Grid<T>,
    ) -> (Grid<T>, Grid<T>) {
        (
            remap_bilinear(left, &self.left_map),
            remap_bilinear(right, &self.right_map),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::Rigid3;
    use crate::domain::core::types::GreyImage;
    use crate::domain::stereo::alignment::measure_vertical_offset;
    use nalgebra::{Rotation3, UnitQuaternion};

    #[test]
    fn rodrigues_round_trips_including_half_turn() {
        for v in [
            Vector3::new(0.01, -0.02, 0.3),
            Vector3::new(0.0, std::f64::consts::PI, 0.0),
            Vector3::zeros(),
        ] {
            let m = rotation_matrix(&v);
            let back = rotation_vector(&m);
            assert!(
                (rotation_matrix(&back) - m).abs().max() < 1e-12,
                "{v:?} -> {back:?}"
            );
        }
        let m = Rotation3::from_euler_angles(0.1, 0.2, -0.3).into_inner();
        assert!((rotation_matrix(&rotation_vector(&m)) - m).abs().max() < 1e-12);
    }

    #[test]
    fn undistort_inverts_distort() {
        let k = PinholeIntrinsics {
            width: 640,
            height: 480,
            fx: 500.0,
            fy: 510.0,
            cx: 320.0,
            cy: 240.0,
        };
        let d = Distortion {
            k1: -0.05,
            k2: 0.01,
            p1: 0.001,
            p2: -0.0005,
            k3: 0.0,
        };
        let (xd, yd) = d.distort(0.2, -0.15);
        let n = undistort_normalised(&k, &d, k.fx * xd + k.cx, k.fy * yd + k.cy);
        assert!(
            (n.x - 0.2).abs() < 1e-8 && (n.y + 0.15).abs() < 1e-8,
            "{n:?}"
        );
    }

    /// An ideal rig (no distortion, identical cameras, pure x baseline) is
    /// already rectified: R1 = R2 = I and the pair is a shifted copy.
    #[test]
    fn ideal_rig_rectifies_to_identity() {
        let k = PinholeIntrinsics {
            width: 64,
            height: 48,
            fx: 50.0,
            fy: 50.0,
            cx: 31.5,
            cy: 23.5,
        };
        let calib = StereoCalibration {
            left: k,
            left_distortion: Distortion::default(),
            right: k,
            right_distortion: Distortion::default(),
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::identity(),
                Vector3::new(-4.0, 0.0, 0.0),
            ),
        };
        let rect = stereo_rectify(&calib, &RectifyOptions::default()).unwrap();
        assert!((rect.r1 - Matrix3::identity()).abs().max() < 1e-12);
        assert!((rect.r2 - Matrix3::identity()).abs().max() < 1e-12);
        assert!((rect.focal_px() - 50.0).abs() < 1e-9);
        assert!((rect.baseline_mm() - 4.0).abs() < 1e-9);
        assert!(rect.is_horizontal() && rect.disparity_offset() == 0.0);
        let map = undistort_rectify_map(&k, &Distortion::default(), &rect.r1, &rect.p1, rect.size);
        let [mx, my] = *map.get(10, 20);
        assert!((mx - 10.0).abs() < 1e-3 && (my - 20.0).abs() < 1e-3);
    }

    /// The real dataset-8 calibration of tests/fixtures/scared (SCARED's
    /// `frame_data000000.json`), read minimally here; the full frame_data
    /// reader lives elsewhere.
    pub(crate) fn scared_calibration() -> StereoCalibration {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/scared/frame_data000000.json"
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let c = &v["camera-calibration"];
        let m = |key: &str| -> Vec<Vec<f64>> { serde_json::from_value(c[key].clone()).unwrap() };
        let k = |key: &str| {
            let k = m(key);
            PinholeIntrinsics {
                width: 1280,
                height: 1024,
                fx: k[0][0],
                fy: k[1][1],
                cx: k[0][2],
                cy: k[1][2],
            }
        };
        let d = |key: &str| Distortion::from_slice(&m(key)[0].clone().try_into().unwrap());
        let (r, t) = (m("R"), m("T"));
        let mut rt = Matrix4::identity();
        for i in 0..3 {
            for j in 0..3 {
                rt[(i, j)] = r[i][j];
            }
            rt[(i, 3)] = t[i][0];
        }
        StereoCalibration {
            left: k("KL"),
            left_distortion: d("DL"),
            right: k("KR"),
            right_distortion: d("DR"),
            right_from_left: Rigid3::from_matrix4(&rt, 1e-6).unwrap(),
        }
    }

    pub(crate) fn load_rgb(path: &std::path::Path) -> Grid<[u8; 3]> {
        let img = image::open(path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .to_rgb8();
        let (w, h) = img.dimensions();
        Grid::from_vec(w, h, img.pixels().map(|p| p.0).collect())
    }

    fn fixture(name: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/scared")
            .join(name)
    }

    fn synthetic_wide() -> StereoCalibration {
        StereoCalibration {
            left: PinholeIntrinsics {
                width: 640,
                height: 480,
                fx: 800.0,
                fy: 805.0,
                cx: 330.0,
                cy: 235.0,
            },
            left_distortion: Distortion {
                k1: -0.25,
                k2: 0.08,
                p1: 0.001,
                p2: -0.0005,
                k3: 0.0,
            },
            right: PinholeIntrinsics {
                width: 640,
                height: 480,
                fx: 790.0,
                fy: 798.0,
                cx: 310.0,
                cy: 250.0,
            },
            right_distortion: Distortion {
                k1: -0.2,
                k2: 0.05,
                p1: -0.001,
                p2: 0.0008,
                k3: 0.01,
            },
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::from_euler_angles(0.02, -0.05, 0.01),
                Vector3::new(-60.0, 1.5, 2.0),
            ),
        }
    }

    fn synthetic_vertical() -> StereoCalibration {
        StereoCalibration {
            left: PinholeIntrinsics {
                width: 320,
                height: 400,
                fx: 420.0,
                fy: 418.0,
                cx: 161.0,
                cy: 197.0,
            },
            left_distortion: Distortion {
                k1: 0.05,
                k2: -0.01,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
            right: PinholeIntrinsics {
                width: 320,
                height: 400,
                fx: 425.0,
                fy: 421.0,
                cx: 158.0,
                cy: 205.0,
            },
            right_distortion: Distortion {
                k1: 0.03,
                k2: 0.0,
                p1: 0.0005,
                p2: 0.0,
                k3: 0.0,
            },
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::from_euler_angles(-0.03, 0.01, 0.04),
                Vector3::new(1.0, -50.0, 3.0),
            ),
        }
    }

    fn case_json(
        name: &str,
        calib: &StereoCalibration,
        opts: &RectifyOptions,
    ) -> serde_json::Value {
        let k = |k: &PinholeIntrinsics| {
            let m = k.matrix();
            (0..3)
                .map(|i| (0..3).map(|j| m[(i, j)]).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        };
        let r = calib.right_from_left.rotation_matrix();
        let alpha = match opts.scaling {
            RectifyScaling::NoScaling => -1.0,
            RectifyScaling::Alpha(a) => a,
        };
        serde_json::json!({
            "name": name,
            "K1": k(&calib.left), "D1": calib.left_distortion.to_array(),
            "K2": k(&calib.right), "D2": calib.right_distortion.to_array(),
            "R": (0..3).map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "T": calib.right_from_left.translation().as_slice(),
            "size": [calib.left.width, calib.left.height],
            "alpha": alpha,
            "zero_disparity": opts.zero_disparity,
            "new_size": opts.new_size.map_or([0, 0], |(w, h)| [w, h]),
        })
    }

    fn json_matrix(v: &serde_json::Value) -> nalgebra::DMatrix<f64> {
        let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
        nalgebra::DMatrix::from_fn(rows.len(), rows[0].len(), |i, j| rows[i][j])
    }

    /// Max |ours - opencv| relative to max |opencv| over the matrix.
    fn rel_diff<R: nalgebra::Dim, C: nalgebra::Dim, S: nalgebra::RawStorage<f64, R, C>>(
        ours: &nalgebra::Matrix<f64, R, C, S>,
        cv: &nalgebra::DMatrix<f64>,
    ) -> f64 {
        assert_eq!((ours.nrows(), ours.ncols()), cv.shape());
        let diff = (0..cv.nrows())
            .flat_map(|i| (0..cv.ncols()).map(move |j| (i, j)))
            .map(|(i, j)| (ours[(i, j)] - cv[(i, j)]).abs())
            .fold(0.0, f64::max);
        diff / cv.abs().max()
    }

    fn json_rect(v: &serde_json::Value) -> PixelRect {
        let r: [i32; 4] = serde_json::from_value(v.clone()).unwrap();
        PixelRect {
            x: r[0],
            y: r[1],
            width: r[2],
            height: r[3],
        }
    }

    fn run_opencv(request: &serde_json::Value, dir: &std::path::Path) -> serde_json::Value {
        let req_path = dir.join("request.json");
        std::fs::write(&req_path, serde_json::to_vec(request).unwrap()).unwrap();
        let script = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/python/rectify_reference.py"
        );
        let out = std::process::Command::new("python3")
            .arg(script)
            .arg(&req_path)
            .output()
            .expect(
                "python3 must be installed (with opencv-python-headless and numpy) for this test",
            );
        assert!(
            out.status.success(),
            "opencv reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice(&out.stdout).unwrap()
    }

    fn read_map(path: &std::path::Path, w: u32, h: u32) -> RemapTable {
        let bytes = std::fs::read(path).unwrap();
        let v: Vec<[f32; 2]> = bytes
            .chunks_exact(8)
            .map(|c| {
                [
                    f32::from_le_bytes(c[0..4].try_into().unwrap()),
                    f32::from_le_bytes(c[4..8].try_into().unwrap()),
                ]
            })
            .collect();
        Grid::from_vec(w, h, v)
    }

    /// R1 R2 P1 P2 Q and the ROIs agree with cv2.stereoRectify to 1e-6
    /// (relative to each matrix's largest entry) on the real dataset-8 rig
    /// with several alphas and on two synthetic rigs covering strong
    /// distortion, no CALIB_ZERO_DISPARITY, a vertical baseline and a new
    /// image size; the remap tables and the rectified real frame agree too.
    #[test]
    fn rectification_agrees_with_opencv() {
        let scared = scared_calibration();
        let cases: Vec<(&str, StereoCalibration, RectifyOptions)> = vec![
            ("scared_d8_default", scared, RectifyOptions::default()),
            (
                "scared_d8_alpha0",
                scared,
                RectifyOptions {
                    scaling: RectifyScaling::Alpha(0.0),
                    ..Default::default()
                },
            ),
            (
                "scared_d8_alpha_half_nonzero",
                scared,
                RectifyOptions {
                    scaling: RectifyScaling::Alpha(0.5),
                    zero_disparity: false,
                    new_size: None,
                },
            ),
            (
                "synthetic_wide_alpha0",
                synthetic_wide(),
                RectifyOptions {
                    scaling: RectifyScaling::Alpha(0.0),
                    zero_disparity: false,
                    new_size: None,
                },
            ),
            (
                "synthetic_vertical_alpha1_resized",
                synthetic_vertical(),
                RectifyOptions {
                    scaling: RectifyScaling::Alpha(1.0),
                    zero_disparity: true,
                    new_size: Some((480, 600)),
                },
            ),
        ];
        let dir = tempfile::tempdir().unwrap();
        let p = |n: &str| dir.path().join(n).to_string_lossy().into_owned();
        let request = serde_json::json!({
            "cases": cases.iter().map(|(n, c, o)| case_json(n, c, o)).collect::<Vec<_>>(),
            "remap": [
                {"case": "scared_d8_default", "camera": 1, "input": fixture("frame_data000000_left.png"),
                 "output": p("left.png"), "map_out": p("left.map")},
                {"case": "scared_d8_default", "camera": 2, "input": fixture("frame_data000000_right.png"),
                 "output": p("right.png"), "map_out": p("right.map")},
            ],
        });
        let answer = run_opencv(&request, dir.path());
        println!("opencv {}", answer["opencv"]);
        let mut worst: f64 = 0.0;
        let mut rects = std::collections::BTreeMap::new();
        for (name, calib, opts) in &cases {
            let ours = stereo_rectify(calib, opts).unwrap();
            let cv = &answer["cases"][name];
            let diffs = [
                ("R1", rel_diff(&ours.r1, &json_matrix(&cv["R1"]))),
                ("R2", rel_diff(&ours.r2, &json_matrix(&cv["R2"]))),
                ("P1", rel_diff(&ours.p1, &json_matrix(&cv["P1"]))),
                ("P2", rel_diff(&ours.p2, &json_matrix(&cv["P2"]))),
                ("Q", rel_diff(&ours.q, &json_matrix(&cv["Q"]))),
            ];
            println!("{name}: relative differences {diffs:?}");
            for (m, d) in diffs {
                assert!(d < 1e-6, "{name} {m} differs from opencv by {d:e} relative");
                worst = worst.max(d);
            }
            assert_eq!(ours.valid_roi_left, json_rect(&cv["roi1"]), "{name} roi1");
            assert_eq!(ours.valid_roi_right, json_rect(&cv["roi2"]), "{name} roi2");
            rects.insert(*name, ours);
        }
        println!("worst relative difference over all matrices: {worst:e}");

        let rectifier = StereoRectifier::new(&scared, &RectifyOptions::default()).unwrap();
        assert_eq!(rectifier.rect, rects["scared_d8_default"]);
        let (w, h) = rectifier.rect.size;
        for (ours, cv) in [
            (&rectifier.left_map, "left.map"),
            (&rectifier.right_map, "right.map"),
        ] {
            let cv = read_map(&dir.path().join(cv), w, h);
            let d = ours
                .data
                .iter()
                .zip(&cv.data)
                .map(|(a, b)| (a[0] - b[0]).abs().max((a[1] - b[1]).abs()))
                .fold(0.0, f32::max);
            println!("remap table max |ours - opencv| = {d:e} px");
            assert!(d < 1e-3, "remap tables differ by {d} px");
        }
        let left = load_rgb(&fixture("frame_data000000_left.png"));
        let right = load_rgb(&fixture("frame_data000000_right.png"));
        let (rl, rr) = rectifier.rectify_pair(&left, &right);
        for (ours, cv, roi) in [
            (&rl, "left.png", rectifier.rect.valid_roi_left),
            (&rr, "right.png", rectifier.rect.valid_roi_right),
        ] {
            let cv = load_rgb(&dir.path().join(cv));
            let (mut max_diff, mut differing, mut sum, mut n) = (0u8, 0usize, 0u64, 0u64);
            for y in 0..h {
                for x in 0..w {
                    if !roi.contains_with_margin(x as i32, y as i32, 2) {
                        continue;
                    }
                    let (a, b) = (ours.get(x, y), cv.get(x, y));
                    let d = (0..3).map(|c| a[c].abs_diff(b[c])).max().unwrap();
                    max_diff = max_diff.max(d);
                    differing += (d > 0) as usize;
                    sum += d as u64;
                    n += 1;
                }
            }
            let mean = sum as f64 / n.max(1) as f64;
            println!(
                "rectified image vs opencv inside the valid roi: max {max_diff} grey levels, {differing} pixels differ, mean {mean:.3}"
            );
            // OpenCV 4's remap interpolates bilinearly in fixed point (1/32 px
            // weights, INTER_BITS = 5), ours in floating point: up to 2 grey
            // levels apart on strong gradients, well under one on average. A
            // geometric error (a map off by a fraction of a pixel) shows as
            // tens of levels at edges and a mean far above these bounds.
            let four = answer["opencv"]
                .as_str()
                .is_some_and(|v| v.starts_with("4."));
            let (max_allowed, mean_allowed) = if four { (2, 0.5) } else { (1, 0.01) };
            assert!(
                max_diff <= max_allowed && mean <= mean_allowed,
                "rectified image differs from opencv {}: max {max_diff} grey levels, mean {mean:.3}",
                answer["opencv"]
            );
        }

        // Row alignment of the real frame, ours and OpenCV's. This fixture's
        // stored calibration leaves ~0.9 px (rectified disparities ~150 px
        // make dy = d * dTy / B sensitive to 0.01 mm of T_y); the figure is
        // printed, and ours must equal OpenCV's.
        use crate::domain::core::luma::grey_from_rgb;
        let max_disp = 256;
        let ours = measure_vertical_offset(&grey_from_rgb(&rl), &grey_from_rgb(&rr), max_disp);
        let cv = measure_vertical_offset(
            &grey_from_rgb(&load_rgb(&dir.path().join("left.png"))),
            &grey_from_rgb(&load_rgb(&dir.path().join("right.png"))),
            max_disp,
        );
        let raw = measure_vertical_offset(&grey_from_rgb(&left), &grey_from_rgb(&right), max_disp);
        println!(
            "real frame vertical offset: unrectified {raw:?}; rectified ours {ours:?}; rectified opencv {cv:?}"
        );
        assert!(ours.matches >= 100, "only {} matches", ours.matches);
        assert!(
            (ours.median_abs_dy - cv.median_abs_dy).abs() < 0.02,
            "ours {ours:?} opencv {cv:?}"
        );
    }

    /// Renders a textured plane `n . x_in_left = dist` through a distorted
    /// camera whose pose is `cam_from_left`: exact ground truth for a rig.
    fn render_plane(k: &PinholeIntrinsics, d: &Distortion, cam_from_left: &Rigid3) -> GreyImage {
        let tex = crate::domain::test_support::Texture::new(3);
        let n = Vector3::new(0.15, -0.1, 1.0).normalize();
        let dist = 50.0;
        // Texture axes in the plane, scaled to ~1 texture unit per pixel at 50 mm.
        let e1 = n.cross(&Vector3::y()).normalize() * 6.0;
        let e2 = n.cross(&e1).normalize() * 6.0;
        let left_from_cam = cam_from_left.inverse();
        let centre = left_from_cam.translation();
        let rot = left_from_cam.rotation_matrix();
        let mut img = Grid::filled(k.width, k.height, 0f32);
        for v in 0..k.height {
            for u in 0..k.width {
                let ray = undistort_normalised(k, d, u as f64, v as f64);
                let dir = rot * Vector3::new(ray.x, ray.y, 1.0);
                let x = centre + dir * ((dist - n.dot(&centre)) / n.dot(&dir));
                *img.get_mut(u, v) = tex.at(e1.dot(&x), e2.dot(&x));
            }
        }
        img
    }

    /// On a synthetic distorted, rotated rig with a 0.15 mm vertical baseline
    /// component, rows are misaligned by pixels before rectification and
    /// aligned to well under 0.5 px after it.
    #[test]
    fn synthetic_rig_rectification_aligns_rows() {
        let calib = StereoCalibration {
            left: PinholeIntrinsics {
                width: 320,
                height: 256,
                fx: 300.0,
                fy: 300.0,
                cx: 160.0,
                cy: 128.0,
            },
            left_distortion: Distortion {
                k1: -0.08,
                k2: 0.01,
                p1: 0.0,
                p2: 0.0,
                k3: 0.0,
            },
            right: PinholeIntrinsics {
                width: 320,
                height: 256,
                fx: 302.0,
                fy: 301.0,
                cx: 165.0,
                cy: 125.0,
            },
            right_distortion: Distortion {
                k1: -0.06,
                k2: 0.0,
                p1: 0.001,
                p2: 0.0,
                k3: 0.0,
            },
            right_from_left: Rigid3::from_rotation_translation(
                UnitQuaternion::from_euler_angles(0.004, -0.01, 0.006),
                Vector3::new(-4.3, 0.15, 0.05),
            ),
        };
        let left = render_plane(&calib.left, &calib.left_distortion, &Rigid3::identity());
        let right = render_plane(
            &calib.right,
            &calib.right_distortion,
            &calib.right_from_left,
        );
        let raw = measure_vertical_offset(&left, &right, 64);
        let (rl, rr) = StereoRectifier::new(&calib, &RectifyOptions::default())
            .unwrap()
            .rectify_pair(&left, &right);
        let rect = measure_vertical_offset(&rl, &rr, 64);
        println!("synthetic rig: unrectified {raw:?}, rectified {rect:?}");
        assert!(
            raw.median_abs_dy > 1.0,
            "unrectified |dy| {}",
            raw.median_abs_dy
        );
        assert!(rect.matches >= 50, "only {} matches", rect.matches);
        assert!(
            rect.median_abs_dy < 0.1,
            "rectified |dy| {}",
            rect.median_abs_dy
        );
    }
}
