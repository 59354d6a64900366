//! The one luma formula: every RGB image turned grey (for the matchers, the
//! label-quality correlation, the dimmed background of error maps) goes
//! through [`luma`].

use crate::domain::core::types::{GreyImage, Grid, RgbImage};

/// Luma of an RGB pixel, with OpenCV's `cvtColor(RGB2GRAY)` weights (ITU-R
/// BT.601: 0.299 R + 0.587 G + 0.114 B), as f32 in [0, 255].
#[inline]
pub fn luma(p: &[u8; 3]) -> f32 {
    0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32
}

/// [`luma`] of every pixel of an RGB image.
pub fn grey_from_rgb(img: &RgbImage) -> GreyImage {
    Grid::from_vec(img.width, img.height, img.data.iter().map(luma).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grey_uses_bt601_weights() {
        let img = Grid::from_vec(3, 1, vec![[255, 0, 0], [0, 255, 0], [0, 0, 255]]);
        let g = grey_from_rgb(&img);
        assert!((g.data[0] - 76.245).abs() < 1e-3 && (g.data[1] - 149.685).abs() < 1e-3);
        assert!((g.data[2] - 29.07).abs() < 1e-3);
    }
}
