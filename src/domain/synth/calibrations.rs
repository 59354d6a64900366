//! The real per-dataset SCARED stereo calibrations (1280x1024, OpenCV pixel
//! convention, mm), so that synthetic datasets carry the same calibration
//! differences between datasets as SCARED does.
//!
//! Sources (public facts):
//! - Left camera matrix M1 (fx, fy, cx, cy) and stereo translation T of every
//!   dataset, as hard-coded per dataset in public SCARED toolkits (tabulated in
//!   the team's reference note `scared-calibrations.md`; the M1 values also
//!   appear verbatim in public depth-estimation code that reads SCARED's
//!   `endoscope_calibration.yaml`).
//! - The complete calibration of dataset 8 (M1, M2, D1, D2, R, T) from the
//!   real `frame_data000000.json` in `tests/fixtures/scared/` (repository
//!   LauraCruciani/TUTORIAL_CVDL, see `SOURCE.txt`).
//!
//! DERIVED, NOT PUBLISHED: for datasets other than 8 only M1 and T are public.
//! Their M2, D1, D2 and R are modelled on dataset 8: the right focal lengths
//! equal the left ones, the right principal point is the left one shifted by
//! dataset 8's offset (+94.94 px in x, -0.64 px in y; SCARED's pairs are
//! unrectified and need Bouguet rectification), and D1, D2, R are dataset 8's
//! (R is a ~0.064 degree rotation about y). This is plausible, not real.

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
use anyhow::bail;
use nalgebra::{Matrix3, Matrix4, Vector3};

/// SCARED's full image size.
pub(super) const SCARED_WIDTH: u32 = 1280;
pub(super) const SCARED_HEIGHT: u32 = 1024;

/// Published left intrinsics (fx, fy, cx, cy) and T (mm) of one dataset group.
struct Published {
    m1: [f64; 4],
    t: [f64; 3],
}

fn published(dataset: u32) -> Option<Published> {
    let p = |m1, t| Some(Published { m1, t });
    match dataset {
        1..=3 => p(
            [1035.30811, 1035.08765, 596.955017, 520.410034],
            [-4.14339, -0.02382, -0.00191],
        ),
        4 | 5 => p(
            [1073.64844, 1073.43433, 577.499695, 524.40979],
            [-4.36338, 0.02114, -0.04787],
        ),
        6 | 7 => p(
            [1086.97437, 1086.76831, 586.080322, 512.475891],
            [-4.36411, 0.02145, -0.00381],
        ),
        8 => p(D8_M1, D8_T),
        9 => p(
            [1023.42310, 1023.22693, 595.927734, 510.647095],
            [-4.13235, -0.04209, -0.00262],
        ),
        _ => None,
    }
}

// Dataset 8, from the real frame_data000000.json (float32 values as stored).
const D8_M1: [f64; 4] = [
    1024.0877685546875,
    1023.894775390625,
    601.8067016601562,
    508.1316833496094,
];
const D8_T: [f64; 3] = [
    -4.348184585571289,
    0.02836030162870884,
    -0.0009009637287817895,
];
const D8_M2: [f64; 4] = [
    1024.1983642578125,
    1023.9874877929688,
    696.7504272460938,
    507.4942626953125,
];
const D8_D1: [f64; 5] = [
    -0.0025225754361599684,
    0.004385657142847776,
    0.0,
    0.0,
    9.215007594320923e-05,
];
const D8_D2: [f64; 5] = [
    -0.0032630646601319313,
    0.005700086709111929,
    0.0,
    0.0,
    7.573228504043072e-05,
];
const D8_R: [[f64; 3]; 3] = [
    [
        0.9999994039535522,
        -1.2409035434757243e-06,
        -0.0011114212684333324,
    ],
    [1.292630486204871e-06, 1.0, 4.6540535549866036e-05],
    [
        0.0011114212684333324,
        -4.654194344766438e-05,
        0.9999994039535522,
    ],
];

/// The stereo calibration of SCARED dataset `dataset` (1..=9) at full
/// resolution; see the module doc for which parts are published and which
/// are derived.
pub fn scared_calibration(dataset: u32) -> anyhow::Result<StereoCalibration> {
    let Some(p) = published(dataset) else {
        bail!("scared has datasets 1 to 9, not {dataset}");
    };
    let [fx, fy, cx, cy] = p.m1;
    let left = PinholeIntrinsics {
        width: SCARED_WIDTH,
        height: SCARED_HEIGHT,
        fx,
        fy,
        cx,
        cy,
    };
    let right = if dataset == 8 {
        let [fx, fy, cx, cy] = D8_M2;
        PinholeIntrinsics {
            width: SCARED_WIDTH,
            height: SCARED_HEIGHT,
            fx,
            fy,
            cx,
            cy,
        }
    } else {
        PinholeIntrinsics {
            cx: cx + (D8_M2[2] - D8_M1[2]),
            cy: cy + (D8_M2[3] - D8_M1[3]),
            ..left
        }
    };
    let r = Matrix3::from_fn(|i, j| D8_R[i][j]);
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::from(p.t));
    // The stored R is float32, orthonormal to ~1e-7.
    let right_from_left = Rigid3::from_matrix4(&m, 1e-6)?;
    Ok(StereoCalibration {
        left,
        left_distortion: Distortion::from_slice(&D8_D1),
        right,
        right_distortion: Distortion::from_slice(&D8_D2),
        right_from_left,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dataset_8_is_the_real_frame_data_calibration() {
        let c = scared_calibration(8).unwrap();
        assert_eq!(c.left.fx, 1024.0877685546875);
        assert_eq!(c.right.cx, 696.7504272460938);
        assert_eq!(c.left_distortion.k1, -0.0025225754361599684);
        assert!((c.right_from_left.angle_deg() - 0.0637).abs() < 1e-3);
    }

    #[test]
    fn datasets_differ_and_have_scared_like_baselines() {
        let c1 = scared_calibration(1).unwrap();
        let c6 = scared_calibration(6).unwrap();
        assert_ne!(c1.left, c6.left);
        for d in 1..=9 {
            let c = scared_calibration(d).unwrap();
            let b = c.baseline_mm();
            assert!((4.1..4.4).contains(&b), "dataset {d}: baseline {b}");
            assert!(c.right_from_left.translation().x < 0.0);
            // Derived right principal points keep dataset 8's ~95 px offset.
            assert!((c.right.cx - c.left.cx - 94.94).abs() < 0.01);
        }
        assert_eq!(scared_calibration(2).unwrap(), c1);
    }

    #[test]
    fn unknown_dataset_is_an_error() {
        let e = scared_calibration(10).unwrap_err().to_string();
        assert!(e.contains("not 10"), "{e}");
        assert!(scared_calibration(0).is_err());
    }
}
