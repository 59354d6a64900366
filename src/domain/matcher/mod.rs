//! Stereo matchers: models that turn a rectified pair into a left-image
//! disparity, for the `eval` step and `scaredc stereo`. Not a pipeline
//! step: the `stereo` step, which builds the stereo release, is
//! [`crate::domain::stereo`].
//!
//! Two kinds: [`sgm`], the built-in CPU semi-global matcher, and
//! [`external`], the protocol by which an external command (e.g. a
//! FoundationStereo wrapper) is handed rectified pairs and returns float
//! disparities. Both produce `Grid<f32>` disparities in rectified left-image
//! pixels (`x_left - x_right`), 0 or non-finite where invalid.
//!
//! Also here: the domain side of the "match one pair" utility command
//! ([`match_png_pair`]). The matchers see grey images made with
//! [`crate::domain::core::luma`].

pub mod external;
pub mod sgm;

use crate::domain::core::luma::grey_from_rgb;
use crate::domain::core::types::{Grid, RgbImage};
use crate::domain::formats::disparity_files::write_pfm;
use anyhow::Context;
use std::path::Path;

/// Reads an 8- or 16-bit PNG (grey, grey+alpha, RGB or RGBA) as RGB.
pub fn read_png_rgb(path: &Path) -> anyhow::Result<RgbImage> {
    let img = crate::domain::formats::rasters::decode_png(path)?.to_rgb8();
    let (w, h) = img.dimensions();
    Ok(Grid::from_vec(w, h, img.pixels().map(|p| p.0).collect()))
}

/// The "match one pair" utility: runs the built-in matcher on a rectified
/// PNG pair and writes the disparity as PFM (invalid = 0), atomically.
pub fn match_png_pair(
    left: &Path,
    right: &Path,
    output: &Path,
    params: &sgm::SgmParams,
) -> anyhow::Result<()> {
    let l = grey_from_rgb(&read_png_rgb(left)?);
    let r = grey_from_rgb(&read_png_rgb(right)?);
    let disp = sgm::sgm_disparity(&l, &r, params)
        .with_context(|| format!("cannot match {} with {}", left.display(), right.display()))?;
    write_pfm(output, &disp)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::GreyImage;

    /// The point of the matcher in scaredc: on synthetic data, its depth
    /// must tell correct ground truth from one with a 5 % scale error (the
    /// kind of error SCARED-C corrects).
    #[test]
    fn sgm_depth_separates_true_from_scale_error_ground_truth() {
        use crate::domain::core::geometry::{
            Distortion, PinholeIntrinsics, Rigid3, StereoCalibration,
        };
        use crate::domain::eval::metrics::{DepthSums, evaluate_frame};
        use crate::domain::stereo::disparity::depth_from_disparity;
        use crate::domain::stereo::rectify::{RectifyOptions, stereo_rectify};
        let k = PinholeIntrinsics {
            width: 160,
            height: 120,
            fx: 200.0,
            fy: 200.0,
            cx: 79.5,
            cy: 59.5,
        };
        let rect = stereo_rectify(
            &StereoCalibration {
                left: k,
                left_distortion: Distortion::default(),
                right: k,
                right_distortion: Distortion::default(),
                right_from_left: Rigid3::from_rotation_translation(
                    nalgebra::UnitQuaternion::identity(),
                    nalgebra::Vector3::new(-4.0, 0.0, 0.0),
                ),
            },
            &RectifyOptions::default(),
        )
        .unwrap();
        // Disparity 8..20 px: depth 40..100 mm.
        let (l, r, mut truth) = crate::domain::test_support::plane_pair(160, 120, 0.05, 0.03, 8.0);
        // As ground_truth_from_points: no truth where the match falls off the right image.
        for (i, d) in truth.data.iter_mut().enumerate() {
            if ((i % 160) as f32) - *d < -0.5 {
                *d = 0.0;
            }
        }
        let est = sgm::sgm_disparity(
            &l,
            &r,
            &sgm::SgmParams {
                max_disp: 32,
                scale: 1.0,
                ..Default::default()
            },
        )
        .unwrap();
        let depth = depth_from_disparity(&est, &rect);
        let true_depth = depth_from_disparity(&truth, &rect);
        let wrong_depth =
            Grid::from_vec(160, 120, true_depth.data.iter().map(|z| z * 1.05).collect());
        let score = |gt: &Grid<f32>| {
            evaluate_frame::<DepthSums>("f", &depth, gt)
                .unwrap()
                .0
                .metrics
                .unwrap()
        };
        let (good, bad) = (score(&true_depth), score(&wrong_depth));
        println!("sgm depth vs true: {good:?}\nsgm depth vs 5 % scaled: {bad:?}");
        assert!(good.abs_rel < 0.01, "{good:?}");
        assert!(bad.abs_rel > 0.04, "{bad:?}");
        assert!(good.delta_1_25 > 0.98);
    }

    #[test]
    fn match_png_pair_writes_pfm_disparity() {
        let (l, r, truth) = crate::domain::test_support::plane_pair(96, 64, 0.0, 0.0, 6.0);
        let dir = tempfile::tempdir().unwrap();
        let save = |g: &GreyImage, name: &str| {
            let p = dir.path().join(name);
            let img = image::GrayImage::from_vec(
                g.width,
                g.height,
                g.data.iter().map(|&v| v.round() as u8).collect(),
            )
            .unwrap();
            img.save(&p).unwrap();
            p
        };
        let (lp, rp) = (save(&l, "l.png"), save(&r, "r.png"));
        let out = dir.path().join("d.pfm");
        match_png_pair(
            &lp,
            &rp,
            &out,
            &sgm::SgmParams {
                max_disp: 16,
                scale: 1.0,
                ..Default::default()
            },
        )
        .unwrap();
        let d = crate::domain::formats::disparity_files::read_pfm(&out).unwrap();
        assert_eq!((d.width, d.height), (96, 64));
        let v = *d.get(50, 30);
        assert!((v - truth.get(50, 30)).abs() < 0.5, "disparity {v}");
        let err = match_png_pair(
            &dir.path().join("missing.png"),
            &rp,
            &out,
            &Default::default(),
        )
        .unwrap_err();
        assert!(format!("{err:#}").contains("missing.png"), "{err:#}");
    }
}
