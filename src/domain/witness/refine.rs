//! Sub-pixel refinement of a window match by Lucas-Kanade alignment with a
//! gain and offset (B. D. Lucas and T. Kanade, "An iterative image
//! registration technique with an application to stereo vision", IJCAI
//! 1981; the photometric terms as in S. Baker and I. Matthews, "Lucas-Kanade
//! 20 years on", IJCV 2004, §3.4).
//!
//! Why not the vertex of the ZNCC peak: fitting a parabola or quadratic to
//! a correlation peak sampled at integer shifts is biased towards the
//! integers ("pixel locking", M. Shimizu and M. Okutomi, IJCV 2005), by up
//! to a tenth of a pixel on smooth tissue texture. The witness's figures are
//! medians of dy (whose healthy value is a fraction of a pixel) and of
//! depth f B / d (at the synthetic 320 px, d ~ 12 px: 0.1 px is 0.8 % of
//! scale), so the bias would be its largest error. Gauss-Newton on the
//! window's intensities has no such bias: it minimises
//! sum (T(i, j) - a R(x + i + p_x, y + j + p_y) - b)^2 over the shift p and
//! the gain/offset (a, b), with R sampled bilinearly and its gradient by
//! central differences of the samples.

use super::zncc::Plane;
use nalgebra::{Matrix4, Vector4};

/// Bilinear sample of `plane` at (x, y); the caller keeps it inside.
fn sample(plane: &Plane, x: f64, y: f64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as u32, fy as u32);
    let (ax, ay) = (x - fx, y - fy);
    let img = &plane.img;
    let p = |dx: u32, dy: u32| *img.get(ix + dx, iy + dy) as f64;
    let top = p(0, 0) + ax * (p(1, 0) - p(0, 0));
    let bottom = p(0, 1) + ax * (p(1, 1) - p(0, 1));
    top + ay * (bottom - top)
}

/// Refines the match of the left window centred at (x, y) (half-size
/// `half`) from the right position (xr, yr): returns the sub-pixel right
/// centre, or `None` when the iteration leaves the image, does not converge
/// in 20 steps, or wanders more than one pixel from the start (then the
/// integer match was not the basin it converged in).
pub fn refine_match(
    left: &Plane,
    right: &Plane,
    (x, y): (i32, i32),
    (xr, yr): (i32, i32),
    half: i32,
) -> Option<(f64, f64)> {
    if !left.contains(x, y, half) {
        return None;
    }
    let template: Vec<f64> = (-half..=half)
        .flat_map(|j| (-half..=half).map(move |i| (i, j)))
        .map(|(i, j)| *left.img.get((x + i) as u32, (y + j) as u32) as f64)
        .collect();
    let (mut px, mut py) = (0.0f64, 0.0f64);
    let (mut gain, mut offset) = (1.0f64, 0.0f64);
    // One pixel of slack for the shift and one for the central differences.
    let r = (half + 2) as f64;
    let inside = |cx: f64, cy: f64| {
        cx - r >= 0.0
            && cy - r >= 0.0
            && cx + r < right.width() as f64 - 1.0
            && cy + r < right.height() as f64 - 1.0
    };
    for _ in 0..20 {
        let (cx, cy) = (xr as f64 + px, yr as f64 + py);
        if !inside(cx, cy) {
            return None;
        }
        let mut h = Matrix4::zeros();
        let mut g = Vector4::zeros();
        let mut k = 0;
        for j in -half..=half {
            for i in -half..=half {
                let (sx, sy) = (cx + i as f64, cy + j as f64);
                let v = sample(right, sx, sy);
                let gx = 0.5 * (sample(right, sx + 1.0, sy) - sample(right, sx - 1.0, sy));
                let gy = 0.5 * (sample(right, sx, sy + 1.0) - sample(right, sx, sy - 1.0));
                // Residual T - (a R + b) and its Jacobian in (px, py, a, b).
                let e = template[k] - (gain * v + offset);
                let jac = Vector4::new(gain * gx, gain * gy, v, 1.0);
                h += jac * jac.transpose();
                g += jac * e;
                k += 1;
            }
        }
        let step = h.try_inverse()? * g;
        px += step[0];
        py += step[1];
        gain += step[2];
        offset += step[3];
        if px.abs() > 1.0 || py.abs() > 1.0 || gain.is_nan() || gain <= 0.0 {
            return None;
        }
        if step[0].abs() < 1e-3 && step[1].abs() < 1e-3 {
            return Some((xr as f64 + px, yr as f64 + py));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::Grid;
    use crate::domain::test_support::value_noise as texture;

    /// A sub-pixel shift under a gain and offset is recovered to 0.02 px
    /// from the integer start nearest to it, for shifts across the pixel
    /// (where peak-vertex fits lock to the integers).
    #[test]
    fn lucas_kanade_recovers_sub_pixel_shifts_without_locking() {
        let (w, h) = (96u32, 96u32);
        let left = Plane::new(Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| texture((i % w) as f64, (i / w) as f64))
                .collect(),
        ));
        for (sx, sy) in [
            (0.0, 0.0),
            (0.1, -0.2),
            (0.25, 0.45),
            (-0.4, 0.33),
            (0.5, -0.5),
        ] {
            // right(x, y) = 0.8 left(x - 5 - sx, y + 2 - sy) + 10: the left's
            // (48, 48) is at (53 + sx, 46 + sy) in the right.
            let right = Plane::new(Grid::from_vec(
                w,
                h,
                (0..w * h)
                    .map(|i| {
                        0.8 * texture((i % w) as f64 - 5.0 - sx, (i / w) as f64 + 2.0 - sy) + 10.0
                    })
                    .collect(),
            ));
            let (xr, yr) = refine_match(&left, &right, (48, 48), (53, 46), 7).unwrap();
            assert!(
                (xr - 53.0 - sx).abs() < 0.02 && (yr - 46.0 - sy).abs() < 0.02,
                "{sx} {sy}: {xr} {yr}"
            );
        }
    }
}
