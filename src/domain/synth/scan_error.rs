//! The error model of the keyframe's structured-light depth: what a real
//! SCARED scan has and an exact ray cast does not.
//!
//! Every figure below is sized on real SCARED (the sources are in
//! `docs/GUIDE.md`, "Synthetic data"):
//! - **white noise** along the camera ray, relative standard deviation
//!   `white_rel`: a public SCARED depth frame has a local 7x7 plane-fit RMS
//!   of 0.45 mm (median; p90 0.60 mm) at a median depth of 65 mm, 0.69 %.
//!   It is applied per rendered pixel. At 320x256 that is pessimistic: a
//!   1280x1024 scan downsampled 4x would average it down.
//! - **a smooth bias**, relative standard deviation `bias_rel` over the
//!   image, zero-mean: a sum of a few random low-frequency plane waves
//!   (wavelengths `bias_wavelength` image widths and more), as a
//!   projector-camera calibration error bends a scan. The SCARED-C paper's
//!   stereo model agrees with the structured light only to AbsRel
//!   0.010-0.035, which bounds white noise, bias and the stereo error
//!   together. A zero-mean field: a global scale error is not modelled,
//!   since no keyframe-only check can see it (it moves the scale itself).
//! - **outliers**: `outlier_fraction` of the valid pixels off by a
//!   relative error uniform in +-[`outlier_min_rel`, `outlier_max_rel`]
//!   (decoding errors).
//! - **holes where the keyframe image is specular** (`specular_holes`):
//!   near-white pixels (V > 240 and S < 40, as measured on a real SCARED
//!   frame: 2.2 % of its pixels) cannot be decoded.
//!
//! [`ScanError::exact`] switches every term off (the exact ray cast, for
//! unit tests that need it). The error is a pure function of the pixel and
//! the seed, so the same config gives the same bytes.

use super::rng::{SplitMix64, hash_gaussian, mix64};
use crate::domain::core::types::{Grid, RgbImage, XyzImage};
use serde::{Deserialize, Serialize};

/// The error model (see the module docs for the figures).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanError {
    pub white_rel: f64,
    pub bias_rel: f64,
    /// Shortest wavelength of the bias field, in image widths.
    pub bias_wavelength: f64,
    pub outlier_fraction: f64,
    pub outlier_min_rel: f64,
    pub outlier_max_rel: f64,
    pub specular_holes: bool,
}

/// Real SCARED's white noise: 0.45 mm at 65 mm.
pub(super) const SCARED_WHITE_REL: f64 = 0.45 / 65.0;

impl Default for ScanError {
    /// SCARED's scan error (module docs).
    fn default() -> Self {
        ScanError {
            white_rel: SCARED_WHITE_REL,
            bias_rel: SCARED_WHITE_REL,
            bias_wavelength: 0.7,
            outlier_fraction: 0.005,
            outlier_min_rel: 0.03,
            outlier_max_rel: 0.2,
            specular_holes: true,
        }
    }
}

/// Plane waves of the bias field.
const BIAS_WAVES: usize = 4;

impl ScanError {
    /// No error at all: the exact ray cast.
    pub fn exact() -> Self {
        ScanError {
            white_rel: 0.0,
            bias_rel: 0.0,
            bias_wavelength: 0.7,
            outlier_fraction: 0.0,
            outlier_min_rel: 0.03,
            outlier_max_rel: 0.2,
            specular_holes: false,
        }
    }

    /// The realistic model with its white noise and bias at `rel` each (a
    /// sweep's noise level; 0 is the exact depth without holes or outliers).
    pub fn at_level(rel: f64) -> Self {
        if rel == 0.0 {
            return Self::exact();
        }
        ScanError {
            white_rel: rel,
            bias_rel: rel,
            ..Self::default()
        }
    }

    pub fn validate(&self) -> Result<(), String> {
        let finite_non_negative = [
            ("white_rel", self.white_rel),
            ("bias_rel", self.bias_rel),
            ("outlier_min_rel", self.outlier_min_rel),
            ("outlier_max_rel", self.outlier_max_rel),
        ];
        for (name, v) in finite_non_negative {
            if !(0.0..0.5).contains(&v) {
                return Err(format!("scan_error.{name} must be in [0, 0.5), not {v}"));
            }
        }
        if !(0.0..=0.2).contains(&self.outlier_fraction) {
            return Err(format!(
                "scan_error.outlier_fraction must be in [0, 0.2], not {}",
                self.outlier_fraction
            ));
        }
        if self.outlier_min_rel > self.outlier_max_rel {
            return Err("scan_error.outlier_min_rel must not exceed outlier_max_rel".into());
        }
        if !(self.bias_wavelength.is_finite() && self.bias_wavelength > 0.05) {
            return Err(format!(
                "scan_error.bias_wavelength must be above 0.05 image widths, not {}",
                self.bias_wavelength
            ));
        }
        Ok(())
    }

    /// The field of multiplicative depth factors of one scan of a
    /// `width` x `height` image, drawn from `rng`.
    pub fn field(&self, width: u32, height: u32, rng: &mut SplitMix64) -> ScanField {
        let w = width as f64;
        // Random plane waves; their sum has variance BIAS_WAVES / 2, so each
        // amplitude sqrt(2 / BIAS_WAVES) gives the field unit variance.
        let waves = (0..BIAS_WAVES)
            .map(|_| {
                let wavelength = w * self.bias_wavelength * rng.range(1.0, 2.5);
                let angle = rng.range(0.0, std::f64::consts::TAU);
                let k = std::f64::consts::TAU / wavelength;
                [
                    k * angle.cos(),
                    k * angle.sin(),
                    rng.range(0.0, std::f64::consts::TAU),
                ]
            })
            .collect();
        ScanField {
            error: self.clone(),
            key: rng.next_u64(),
            waves,
            width,
            height,
        }
    }
}

/// One scan's error: a factor per pixel, or a hole.
pub struct ScanField {
    error: ScanError,
    key: u64,
    waves: Vec<[f64; 3]>,
    width: u32,
    height: u32,
}

/// What the scan makes of a pixel's depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScanPixel {
    /// Depth multiplied by this factor (1 = exact).
    Factor(f64),
    /// Not decoded.
    Hole,
}

impl ScanField {
    /// The bias at pixel (u, v), before its scaling by `bias_rel`: a
    /// zero-mean field with unit variance over random waves.
    fn unit_bias(&self, u: f64, v: f64) -> f64 {
        let amp = (2.0 / self.waves.len() as f64).sqrt();
        // Centred on the image, so the phase does not depend on the size.
        let (x, y) = (u - 0.5 * self.width as f64, v - 0.5 * self.height as f64);
        self.waves
            .iter()
            .map(|[kx, ky, phase]| amp * (kx * x + ky * y + phase).cos())
            .sum()
    }

    /// The error at pixel (u, v) of an image whose keyframe colour there is `rgb`.
    pub fn at(&self, u: u32, v: u32, rgb: [u8; 3]) -> ScanPixel {
        let e = &self.error;
        if e.specular_holes && is_specular(rgb) {
            return ScanPixel::Hole;
        }
        let i = (v as u64) * self.width as u64 + u as u64;
        let mut rel = e.white_rel * hash_gaussian(self.key, 2 * i)
            + e.bias_rel * self.unit_bias(u as f64, v as f64);
        let draw = mix64(self.key ^ mix64(2 * i + 1));
        let unit = (draw >> 11) as f64 / (1u64 << 53) as f64;
        if unit < e.outlier_fraction {
            // Reuse the draw's position below the fraction for the magnitude and sign.
            let t = unit / e.outlier_fraction.max(f64::MIN_POSITIVE);
            let magnitude = e.outlier_min_rel + (e.outlier_max_rel - e.outlier_min_rel) * t;
            rel += if draw & 1 == 0 { magnitude } else { -magnitude };
        }
        ScanPixel::Factor(1.0 + rel)
    }
}

impl ScanField {
    /// `exact` (a left keyframe XYZ map, NaN holes) as this scan measures
    /// it, with `image` the keyframe's left image: for sweeps that put
    /// several noise levels on one exact scan.
    pub fn apply(&self, exact: &XyzImage, image: &RgbImage) -> XyzImage {
        let w = exact.width;
        let data = (exact.data.iter().enumerate())
            .map(|(i, p)| {
                let (u, v) = (i as u32 % w, i as u32 / w);
                match self.at(u, v, *image.get(u, v)) {
                    ScanPixel::Factor(f) => p.map(|c| (c as f64 * f) as f32),
                    ScanPixel::Hole => [f32::NAN; 3],
                }
            })
            .collect();
        Grid::from_vec(w, exact.height, data)
    }
}

/// Near-white: HSV value above 240 and saturation below 40 (0-255 scales).
pub fn is_specular(rgb: [u8; 3]) -> bool {
    let max = *rgb.iter().max().unwrap() as f64;
    let min = *rgb.iter().min().unwrap() as f64;
    let saturation = if max > 0.0 {
        255.0 * (max - min) / max
    } else {
        0.0
    };
    max > 240.0 && saturation < 40.0
}

/// Share of the pixels of `image` that are specular ([`is_specular`]).
pub fn specular_fraction(image: &RgbImage) -> f64 {
    let n = image.data.iter().filter(|c| is_specular(**c)).count();
    n as f64 / image.data.len().max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field(e: ScanError) -> ScanField {
        e.field(320, 256, &mut SplitMix64::new(7))
    }

    fn factors(f: &ScanField) -> Vec<f64> {
        (0..256)
            .flat_map(|v| (0..320).map(move |u| (u, v)))
            .filter_map(|(u, v)| match f.at(u, v, [120, 60, 50]) {
                ScanPixel::Factor(x) => Some(x - 1.0),
                ScanPixel::Hole => None,
            })
            .collect()
    }

    fn std(x: &[f64]) -> f64 {
        let m = x.iter().sum::<f64>() / x.len() as f64;
        (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
    }

    #[test]
    fn exact_scan_changes_nothing() {
        let f = field(ScanError::exact());
        assert!(factors(&f).iter().all(|&e| e == 0.0));
        assert_eq!(f.at(3, 4, [255, 255, 255]), ScanPixel::Factor(1.0));
    }

    #[test]
    fn white_noise_has_the_configured_size() {
        let e = ScanError {
            bias_rel: 0.0,
            outlier_fraction: 0.0,
            ..ScanError::default()
        };
        let s = std(&factors(&field(e)));
        assert!((s / SCARED_WHITE_REL - 1.0).abs() < 0.02, "std {s}");
    }

    #[test]
    fn the_bias_is_smooth_and_of_the_configured_size_over_seeds() {
        let e = ScanError {
            white_rel: 0.0,
            outlier_fraction: 0.0,
            ..ScanError::default()
        };
        // Over seeds, the field's standard deviation averages to bias_rel.
        let stds: Vec<f64> = (0..40)
            .map(|s| std(&factors(&e.field(320, 256, &mut SplitMix64::new(s)))))
            .collect();
        let mean = stds.iter().sum::<f64>() / stds.len() as f64;
        assert!(
            (mean / SCARED_WHITE_REL - 1.0).abs() < 0.3,
            "mean std {mean}"
        );
        // Smooth: neighbouring pixels differ by far less than the field's size.
        let f = e.field(320, 256, &mut SplitMix64::new(3));
        let a = |u, v| match f.at(u, v, [0, 0, 0]) {
            ScanPixel::Factor(x) => x,
            ScanPixel::Hole => unreachable!(),
        };
        assert!((a(100, 100) - a(101, 100)).abs() < 0.02 * SCARED_WHITE_REL);
    }

    #[test]
    fn outliers_have_the_configured_share_and_size() {
        let e = ScanError {
            white_rel: 0.0,
            bias_rel: 0.0,
            ..ScanError::default()
        };
        let x = factors(&field(e.clone()));
        let out: Vec<f64> = x.iter().copied().filter(|v| *v != 0.0).collect();
        let share = out.len() as f64 / x.len() as f64;
        assert!(
            (share / e.outlier_fraction - 1.0).abs() < 0.15,
            "share {share}"
        );
        assert!(out.iter().all(|v| (0.03..=0.2).contains(&v.abs())));
        assert!(out.iter().any(|v| *v > 0.0) && out.iter().any(|v| *v < 0.0));
    }

    #[test]
    fn specular_pixels_are_holes() {
        let f = field(ScanError::default());
        assert_eq!(f.at(5, 5, [250, 248, 245]), ScanPixel::Hole);
        // Saturated red tissue is not specular.
        assert!(matches!(f.at(5, 5, [255, 120, 90]), ScanPixel::Factor(_)));
    }

    #[test]
    fn invalid_params_are_refused_with_their_name() {
        let e = ScanError {
            white_rel: -0.1,
            ..ScanError::default()
        };
        assert!(e.validate().unwrap_err().contains("white_rel"));
        assert!(ScanError::default().validate().is_ok());
    }
}
