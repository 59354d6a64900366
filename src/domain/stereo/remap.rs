//! Bilinear remapping of an image through a per-pixel table of source
//! positions, as OpenCV's `remap(INTER_LINEAR, BORDER_CONSTANT)` with float
//! maps: how [`crate::domain::stereo::rectify`]'s undistort-rectify maps are applied
//! to images of any pixel type.

use crate::domain::core::types::Grid;
use rayon::prelude::*;

/// Per rectified pixel, the source pixel position (OpenCV convention) to
/// sample: OpenCV's `initUndistortRectifyMap` with `CV_32FC1` maps.
pub type RemapTable = Grid<[f32; 2]>;

/// A pixel type that [`remap_bilinear`] can interpolate.
pub trait RemapPixel: Copy + Send + Sync {
    /// The border value (OpenCV's BORDER_CONSTANT with 0).
    const ZERO: Self;
    /// Bilinear blend of `[p00, p10, p01, p11]` (x then y neighbours) at
    /// fractional offsets `ax`, `ay` in [0, 1).
    fn blend(p: [Self; 4], ax: f32, ay: f32) -> Self;
}

/// Two lerps along x, one along y, in f32 (as OpenCV's 4.11+/5.x remap).
#[inline]
fn lerp2(p: [f32; 4], ax: f32, ay: f32) -> f32 {
    let top = p[0] + ax * (p[1] - p[0]);
    let bottom = p[2] + ax * (p[3] - p[2]);
    top + ay * (bottom - top)
}

impl RemapPixel for f32 {
    const ZERO: Self = 0.0;
    fn blend(p: [f32; 4], ax: f32, ay: f32) -> f32 {
        lerp2(p, ax, ay)
    }
}

impl RemapPixel for u8 {
    const ZERO: Self = 0;
    fn blend(p: [u8; 4], ax: f32, ay: f32) -> u8 {
        // cvRound: round half to even.
        lerp2(p.map(f32::from), ax, ay)
            .round_ties_even()
            .clamp(0.0, 255.0) as u8
    }
}

impl RemapPixel for [u8; 3] {
    const ZERO: Self = [0; 3];
    fn blend(p: [[u8; 3]; 4], ax: f32, ay: f32) -> [u8; 3] {
        std::array::from_fn(|c| u8::blend([p[0][c], p[1][c], p[2][c], p[3][c]], ax, ay))
    }
}

/// Bilinear remap with a zero border, as OpenCV's `remap(INTER_LINEAR,
/// BORDER_CONSTANT)` with float maps. Sample positions are used exactly, as
/// OpenCV 4.11+/5.x does (older OpenCV snapped them to 1/32 pixel, which
/// changes 8-bit results by a grey level or two at sharp edges).
pub fn remap_bilinear<T: RemapPixel>(src: &Grid<T>, map: &RemapTable) -> Grid<T> {
    let (sw, sh) = (src.width as i64, src.height as i64);
    let fetch = |x: i64, y: i64| {
        if x < 0 || y < 0 || x >= sw || y >= sh {
            T::ZERO
        } else {
            *src.get(x as u32, y as u32)
        }
    };
    let mut data = vec![T::ZERO; map.data.len()];
    data.par_chunks_mut(map.width as usize)
        .zip(map.data.par_chunks(map.width as usize))
        .for_each(|(out, m)| {
            for (o, &[mx, my]) in out.iter_mut().zip(m) {
                // Far outside (or NaN): border value; also keeps the casts exact.
                if !(mx.abs() < 1e9 && my.abs() < 1e9) {
                    continue;
                }
                let (fx, fy) = (mx.floor(), my.floor());
                let (x, y) = (fx as i64, fy as i64);
                let p = [
                    fetch(x, y),
                    fetch(x + 1, y),
                    fetch(x, y + 1),
                    fetch(x + 1, y + 1),
                ];
                *o = T::blend(p, mx - fx, my - fy);
            }
        });
    Grid::from_vec(map.width, map.height, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn remap_is_float_bilinear_with_zero_border() {
        let src = Grid::from_vec(2, 2, vec![0u8, 255, 0, 100]);
        let at = |x: f32, y: f32| remap_bilinear(&src, &Grid::from_vec(1, 1, vec![[x, y]])).data[0];
        // 127.5 rounds half to even.
        assert_eq!(at(0.5, 0.0), 128);
        // No 1/32 snapping: 255 / 64 = 3.98 rounds to 4.
        assert_eq!(at(1.0 / 64.0, 0.0), 4);
        // x = 0.5, y = 0.5: (0 + 255 + 0 + 100) / 4 = 88.75.
        assert_eq!(at(0.5, 0.5), 89);
        // Half outside: the border contributes zeros.
        assert_eq!(at(1.5, 0.0), 128);
        assert_eq!(at(f32::NAN, 0.0), 0);
        assert_eq!(at(-3.0, 0.0), 0);
    }
}
