//! Quick-look images of reprojected depth: a colour-mapped depth blended over
//! the frame with depth edges drawn, and a side-by-side kinematic | corrected
//! composite (the comparison of the SCARED-C paper's Fig. 1, where the
//! original depth visibly slides off the image). Returns [`RgbImage`]s;
//! writing PNGs is the caller's job.
//!
//! The colour map is Turbo (Mikhailov, "Turbo, an improved rainbow colormap
//! for visualization", Google AI blog, 2019) in its published polynomial
//! approximation (Ruofei Du, 2019). Near is red, far is blue. Both halves of
//! a composite share one depth range, so equal colours mean equal depths.

use serde::{Deserialize, Serialize};

use crate::domain::core::types::{DepthMap, Grid, RgbImage};

/// How overlays look (the overlay stage's `[params]`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OverlayParams {
    /// Opacity of the colour map over the image, in [0, 1].
    pub alpha: f32,
    /// A relative depth jump between 4-neighbours above this is drawn as an
    /// edge (0.05 = 5 %).
    pub edge_rel: f32,
    /// The colour range spans the `percentile`-th to the
    /// (100 - `percentile`)-th percentile of valid depth, so a few stray
    /// points do not flatten the map.
    pub percentile: f32,
    /// Width of the separator between the halves of a composite (px).
    pub separator_px: u32,
}

impl Default for OverlayParams {
    fn default() -> Self {
        OverlayParams {
            alpha: 0.5,
            edge_rel: 0.05,
            percentile: 2.0,
            separator_px: 2,
        }
    }
}

/// Depth mapped to the ends of the colour map (mm, near < far).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthRange {
    pub near: f32,
    pub far: f32,
}

/// Why an overlay could not be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum OverlayError {
    #[error("image is {image:?} px but depth is {depth:?} px")]
    SizeMismatch {
        image: (u32, u32),
        depth: (u32, u32),
    },
    #[error("images to put side by side have heights {0} and {1}")]
    HeightMismatch(u32, u32),
}

const EDGE_COLOUR: [u8; 3] = [255, 255, 255];
const SEPARATOR_COLOUR: [u8; 3] = [255, 255, 255];

/// Turbo colour of `x` in [0, 1] (clamped).
pub fn turbo(x: f32) -> [u8; 3] {
    const R: [f64; 6] = [
        0.13572138,
        4.61539260,
        -42.66032258,
        132.13108234,
        -152.94239396,
        59.28637943,
    ];
    const G: [f64; 6] = [
        0.09140261,
        2.19418839,
        4.84296658,
        -14.18503333,
        4.27729857,
        2.82956604,
    ];
    const B: [f64; 6] = [
        0.10667330,
        12.64194608,
        -60.58204836,
        110.36276771,
        -89.90310912,
        27.34824973,
    ];
    let x = x.clamp(0.0, 1.0) as f64;
    // Horner's rule for the degree-5 polynomial.
    let eval = |c: &[f64; 6]| c.iter().rev().fold(0.0, |acc, &k| acc * x + k);
    [R, G, B].map(|c| (eval(&c).clamp(0.0, 1.0) * 255.0).round() as u8)
}

fn is_valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// The colour range of the valid depths (> 0, finite) of all `depths`
/// together, or `None` if none is valid.
pub fn depth_range(depths: &[&DepthMap], percentile: f32) -> Option<DepthRange> {
    let mut valid: Vec<f32> = depths
        .iter()
        .flat_map(|d| d.data.iter().copied())
        .filter(|&z| is_valid(z))
        .collect();
    if valid.is_empty() {
        return None;
    }
    let p = percentile.clamp(0.0, 50.0) as f64 / 100.0;
    let last = valid.len() - 1;
    let lo_i = (p * last as f64).round() as usize;
    let hi_i = ((1.0 - p) * last as f64).round() as usize;
    let near = *valid.select_nth_unstable_by(lo_i, f32::total_cmp).1;
    let far = *valid.select_nth_unstable_by(hi_i, f32::total_cmp).1;
    Some(DepthRange { near, far })
}

/// `rgb` with the colour-mapped `depth` blended on top and depth edges drawn;
/// pixels without depth keep the image.
pub(super) fn depth_overlay(
    rgb: &RgbImage,
    depth: &DepthMap,
    range: DepthRange,
    params: &OverlayParams,
) -> Result<RgbImage, OverlayError> {
    if (rgb.width, rgb.height) != (depth.width, depth.height) {
        return Err(OverlayError::SizeMismatch {
            image: (rgb.width, rgb.height),
            depth: (depth.width, depth.height),
        });
    }
    let (w, h) = (depth.width, depth.height);
    let a = params.alpha.clamp(0.0, 1.0);
    let mut out = rgb.clone();
    for y in 0..h {
        for x in 0..w {
            let z = *depth.get(x, y);
            if !is_valid(z) {
                continue;
            }
            let px = out.get_mut(x, y);
            if is_depth_edge(depth, x, y, params.edge_rel) {
                *px = EDGE_COLOUR;
                continue;
            }
            // A degenerate range (one depth) maps to the middle colour.
            let t = if range.far > range.near {
                (range.far - z) / (range.far - range.near)
            } else {
                0.5
            };
            let c = turbo(t);
            for k in 0..3 {
                px[k] = ((1.0 - a) * px[k] as f32 + a * c[k] as f32).round() as u8;
            }
        }
    }
    Ok(out)
}

/// Whether valid pixel (x, y) is on the near or far side of a jump of more
/// than `rel` (relative to the nearer depth) to a valid 4-neighbour.
fn is_depth_edge(depth: &DepthMap, x: u32, y: u32, rel: f32) -> bool {
    let z = *depth.get(x, y);
    let neighbours = [
        (x.wrapping_sub(1), y),
        (x + 1, y),
        (x, y.wrapping_sub(1)),
        (x, y + 1),
    ];
    neighbours.into_iter().any(|(nx, ny)| {
        if nx >= depth.width || ny >= depth.height {
            return false;
        }
        let n = *depth.get(nx, ny);
        is_valid(n) && (n - z).abs() > rel * n.min(z)
    })
}

/// `left | right` with a `separator_px` wide separator between them.
pub fn side_by_side(
    left: &RgbImage,
    right: &RgbImage,
    separator_px: u32,
) -> Result<RgbImage, OverlayError> {
    if left.height != right.height {
        return Err(OverlayError::HeightMismatch(left.height, right.height));
    }
    let width = left.width + separator_px + right.width;
    let mut data = Vec::with_capacity(width as usize * left.height as usize);
    for y in 0..left.height {
        data.extend_from_slice(left.row(y));
        data.extend(std::iter::repeat_n(SEPARATOR_COLOUR, separator_px as usize));
        data.extend_from_slice(right.row(y));
    }
    Ok(Grid::from_vec(width, left.height, data))
}

/// The kinematic | corrected comparison of one frame: both depths over the
/// same image, in one shared colour range. `None` if neither depth has a
/// valid pixel.
pub(super) fn kinematic_vs_corrected(
    rgb: &RgbImage,
    kinematic: &DepthMap,
    corrected: &DepthMap,
    params: &OverlayParams,
) -> Result<Option<RgbImage>, OverlayError> {
    let Some(range) = depth_range(&[kinematic, corrected], params.percentile) else {
        return Ok(None);
    };
    let left = depth_overlay(rgb, kinematic, range, params)?;
    let right = depth_overlay(rgb, corrected, range, params)?;
    side_by_side(&left, &right, params.separator_px).map(Some)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn argmax(c: [u8; 3]) -> usize {
        (0..3).max_by_key(|&i| c[i]).unwrap()
    }

    #[test]
    fn turbo_runs_blue_green_red() {
        assert_eq!(argmax(turbo(0.15)), 2);
        assert_eq!(argmax(turbo(0.5)), 1);
        assert_eq!(argmax(turbo(0.9)), 0);
        // Clamped outside [0, 1].
        assert_eq!(turbo(-3.0), turbo(0.0));
        assert_eq!(turbo(7.0), turbo(1.0));
        // Published mid value of the approximation: (0.64, 0.99, 0.23) or so.
        let mid = turbo(0.5);
        assert!(
            mid[1] > 240 && mid[0] > 120 && mid[0] < 200 && mid[2] < 100,
            "{mid:?}"
        );
    }

    fn grey(w: u32, h: u32) -> RgbImage {
        Grid::filled(w, h, [100, 100, 100])
    }

    #[test]
    fn overlay_blends_valid_pixels_keeps_invalid_and_draws_edges() {
        // Left half 50 mm, right half 100 mm, one invalid pixel.
        let mut depth = Grid::from_vec(
            8,
            4,
            (0..32)
                .map(|i| if i % 8 < 4 { 50.0 } else { 100.0 })
                .collect(),
        );
        *depth.get_mut(1, 1) = 0.0;
        let range = DepthRange {
            near: 50.0,
            far: 100.0,
        };
        let p = OverlayParams {
            alpha: 1.0,
            ..OverlayParams::default()
        };
        let out = depth_overlay(&grey(8, 4), &depth, range, &p).unwrap();
        assert_eq!(*out.get(1, 1), [100, 100, 100], "no depth, image kept");
        assert_eq!(*out.get(0, 0), turbo(1.0), "near is the red end");
        assert_eq!(*out.get(7, 0), turbo(0.0), "far is the blue end");
        for y in 0..4 {
            assert_eq!(*out.get(3, y), EDGE_COLOUR);
            assert_eq!(*out.get(4, y), EDGE_COLOUR);
            assert_ne!(*out.get(2, y), EDGE_COLOUR);
        }
        let half = OverlayParams { alpha: 0.5, ..p };
        let out = depth_overlay(&grey(8, 4), &depth, range, &half).unwrap();
        let c = turbo(1.0);
        let want = c.map(|v| ((100.0 + v as f32) / 2.0).round() as u8);
        assert_eq!(*out.get(0, 0), want);
        assert_eq!(
            depth_overlay(&grey(7, 4), &depth, range, &half),
            Err(OverlayError::SizeMismatch {
                image: (7, 4),
                depth: (8, 4)
            })
        );
    }

    #[test]
    fn depth_range_ignores_invalid_and_outliers() {
        let mut data: Vec<f32> = (0..100).map(|i| 50.0 + i as f32).collect();
        data.extend([0.0, f32::NAN, 0.0]);
        data[7] = 10_000.0;
        let d = Grid::from_vec(103, 1, data);
        let r = depth_range(&[&d], 2.0).unwrap();
        assert!(r.near >= 51.0 && r.near <= 53.0, "{r:?}");
        assert!(r.far >= 146.0 && r.far <= 149.0, "{r:?}");
        let full = depth_range(&[&d], 0.0).unwrap();
        assert_eq!((full.near, full.far), (50.0, 10_000.0));
        assert_eq!(depth_range(&[&Grid::filled(3, 3, 0.0)], 2.0), None);
    }

    #[test]
    fn composite_has_separator_and_shared_colours() {
        let kinematic = Grid::filled(5, 3, 60.0f32);
        let mut corrected = Grid::filled(5, 3, 60.0f32);
        *corrected.get_mut(0, 0) = 90.0;
        *corrected.get_mut(4, 2) = 30.0;
        let p = OverlayParams {
            percentile: 0.0,
            edge_rel: 10.0,
            ..OverlayParams::default()
        };
        let out = kinematic_vs_corrected(&grey(5, 3), &kinematic, &corrected, &p)
            .unwrap()
            .unwrap();
        assert_eq!((out.width, out.height), (5 + 2 + 5, 3));
        for y in 0..3 {
            assert_eq!(*out.get(5, y), SEPARATOR_COLOUR);
            assert_eq!(*out.get(6, y), SEPARATOR_COLOUR);
        }
        // 60 mm has the same colour in both halves.
        assert_eq!(*out.get(2, 1), *out.get(7 + 2, 1));
        assert_ne!(*out.get(7, 0), *out.get(2, 1));
        let none = kinematic_vs_corrected(
            &grey(5, 3),
            &Grid::filled(5, 3, 0.0),
            &Grid::filled(5, 3, 0.0),
            &p,
        );
        assert_eq!(none, Ok(None));
        assert_eq!(
            side_by_side(&grey(2, 2), &grey(2, 3), 1),
            Err(OverlayError::HeightMismatch(2, 3))
        );
    }

    #[test]
    fn params_parse_from_toml() {
        let p: OverlayParams = toml::from_str("alpha = 0.7\n").unwrap();
        assert_eq!(
            p,
            OverlayParams {
                alpha: 0.7,
                ..OverlayParams::default()
            }
        );
        assert!(toml::from_str::<OverlayParams>("opacity = 0.7\n").is_err());
    }
}
