//! Helpers shared by unit tests of several modules, in one place so that no
//! test reaches into another module's `tests`. Compiled for tests only.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use nalgebra::{UnitQuaternion, Vector3};

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
use crate::domain::core::types::{FrameIndex, GreyImage, Grid};
use crate::domain::eval::metrics::{DepthAccumulator, DisparityAccumulator};
use crate::domain::eval::{
    BuiltinModel, EvalParams, ModelParam, RectificationInfo, SequenceMetrics, Variant,
    VariantMetrics, pooled_pixels,
};

/// Label scores of frames `0..n`, `(corrected, original)` each.
pub(crate) fn label_scores(
    pairs: &[(Option<f64>, Option<f64>)],
) -> BTreeMap<FrameIndex, crate::domain::reproject::release::LabelQuality> {
    let score = |&(corrected, original)| crate::domain::reproject::release::LabelQuality {
        corrected,
        original,
    };
    (0u32..)
        .map(FrameIndex)
        .zip(pairs.iter().map(score))
        .collect()
}

/// Frames `0..n`.
pub(crate) fn frame_indices(n: u32) -> Vec<FrameIndex> {
    (0..n).map(FrameIndex).collect()
}

// External commands a test runs (ffmpeg, ffprobe), which must succeed.

/// Runs `c`; panics with its stderr unless it exits 0.
pub(crate) fn run_to_success(mut c: Command) {
    let out = c
        .output()
        .unwrap_or_else(|e| panic!("cannot run {c:?}: {e}"));
    assert!(
        out.status.success(),
        "{c:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

// OpenCV: the reference the formats are checked against.

/// Runs a python3 script (which imports cv2) with `arg` as `sys.argv[1]`
/// and returns its stdout; panics if python3 or cv2 is missing (CI
/// installs them: a missing OpenCV must fail the test, not skip it).
pub(crate) fn run_python_cv2(script: &str, arg: &Path) -> String {
    let out = std::process::Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(arg)
        .output()
        .expect("python3 must be installed");
    assert!(
        out.status.success(),
        "python3/cv2 failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

/// Dataset 8's calibration, from the real `frame_data000000.json`.
pub(crate) fn dataset8_calibration() -> StereoCalibration {
    let left = PinholeIntrinsics {
        width: 1280,
        height: 1024,
        fx: 1024.0877685546875,
        fy: 1023.894775390625,
        cx: 601.8067016601562,
        cy: 508.1316833496094,
    };
    let right = PinholeIntrinsics {
        fx: 1024.1983642578125,
        fy: 1023.9874877929688,
        cx: 696.7504272460938,
        cy: 507.4942626953125,
        ..left
    };
    StereoCalibration {
        left,
        left_distortion: Distortion::from_slice(&[
            -0.0025225754361599684,
            0.004385657142847776,
            0.0,
            0.0,
            9.215007594320923e-05,
        ]),
        right,
        right_distortion: Distortion::from_slice(&[
            -0.0032630646601319313,
            0.005700086709111929,
            0.0,
            0.0,
            7.573228504043072e-05,
        ]),
        right_from_left: Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(4.654e-5, -0.0011114, 1.26e-6),
            Vector3::new(
                -4.348184585571289,
                0.02836030162870884,
                -0.0009009637287817895,
            ),
        ),
    }
}

// Stereo pairs with known disparity, for the matcher and the rectification.

fn lattice(ix: i64, iy: i64, octave: u64) -> f64 {
    let mut z = (ix as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ (iy as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
        ^ octave.wrapping_mul(0x1656_67b1_9e37_79f9);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64 - 0.5
}

/// Broadband random texture defined at any real position: value noise
/// (hashed lattice values, smoothstep-interpolated) summed over lattice
/// spacings of 3 to 24 px, the kind of non-repeating detail tissue has.
pub(crate) fn value_noise(x: f64, y: f64) -> f32 {
    let mut v = 0.0;
    for (octave, (cell, amp)) in [(3.0, 30.0), (6.0, 40.0), (12.0, 40.0), (24.0, 30.0)]
        .into_iter()
        .enumerate()
    {
        let (gx, gy) = (x / cell, y / cell);
        let (fx, fy) = (gx.floor(), gy.floor());
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let (ax, ay) = (s(gx - fx), s(gy - fy));
        let (ix, iy) = (fx as i64, fy as i64);
        let l = |dx: i64, dy: i64| lattice(ix + dx, iy + dy, octave as u64);
        let top = l(0, 0) + ax * (l(1, 0) - l(0, 0));
        let bottom = l(0, 1) + ax * (l(1, 1) - l(0, 1));
        v += amp * (top + ay * (bottom - top));
    }
    (120.0 + v) as f32
}

/// Smooth random texture: a sum of random-phase sinusoids at several
/// scales, continuous so it can be sampled at subpixel positions.
pub(crate) struct Texture {
    waves: Vec<(f64, f64, f64, f64)>,
}

impl Texture {
    pub(crate) fn new(seed: u64) -> Texture {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        let waves = (0..40)
            .map(|i| {
                let f = 0.05 + 0.6 * (i as f64 / 40.0) * rnd();
                let a = rnd() * std::f64::consts::TAU;
                (
                    f * a.cos(),
                    f * a.sin(),
                    rnd() * std::f64::consts::TAU,
                    1.0 / (1.0 + 4.0 * f),
                )
            })
            .collect();
        Texture { waves }
    }

    pub(crate) fn at(&self, x: f64, y: f64) -> f32 {
        let v: f64 = self
            .waves
            .iter()
            .map(|&(fx, fy, ph, a)| a * (fx * x + fy * y + ph).sin())
            .sum();
        (128.0 + 25.0 * v).clamp(0.0, 255.0) as f32
    }
}

/// A rectified pair of a textured slanted plane with disparity
/// `d(x, y) = a x + b y + c` (no occlusions): the right image at x_r shows
/// the left pixel x with x - d(x, y) = x_r.
pub(crate) fn plane_pair(
    w: u32,
    h: u32,
    a: f64,
    b: f64,
    c: f64,
) -> (GreyImage, GreyImage, Grid<f32>) {
    let tex = Texture::new(7);
    let mut l = Grid::filled(w, h, 0f32);
    let mut r = l.clone();
    let mut d = l.clone();
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f64, y as f64);
            *l.get_mut(x, y) = tex.at(xf, yf);
            *d.get_mut(x, y) = (a * xf + b * yf + c) as f32;
            let xl = (xf + b * yf + c) / (1.0 - a);
            *r.get_mut(x, y) = tex.at(xl, yf);
        }
    }
    (l, r, d)
}

// Metrics fixtures: the eval stage's `metrics.json`, as the report reads it.

/// One frame of metrics fixtures: (prediction, ground truth).
pub(crate) type MetricsFrame<'a> = (&'a [f32], &'a [f32]);

/// Two frames of 4x1 pixels, fully covered.
pub(crate) const FRAMES_A: [MetricsFrame; 2] = [
    (&[11.0, 12.0, 10.0, 30.0], &[10.0, 10.0, 10.0, 20.0]),
    (&[5.0, 5.0, 0.0, 0.0], &[4.0, 9.0, 1.0, 0.0]),
];

fn row_grid(v: &[f32]) -> Grid<f32> {
    Grid::from_vec(v.len() as u32, 1, v.to_vec())
}

/// Feeds frames (prediction, ground truth) to `acc`s; the same values
/// serve as disparity (px) and depth (mm).
pub(crate) fn feed_frames(
    d: &mut DisparityAccumulator,
    z: &mut DepthAccumulator,
    frames: &[MetricsFrame],
    tag: &str,
) {
    for (i, (p, g)) in frames.iter().enumerate() {
        let name = format!("{tag}{i}");
        d.add_frame(&name, &row_grid(p), &row_grid(g)).unwrap();
        z.add_frame(&name, &row_grid(p), &row_grid(g)).unwrap();
    }
}

/// A variant's metrics over `frames` (min coverage 0.5).
pub(crate) fn variant_metrics(frames: &[MetricsFrame]) -> VariantMetrics {
    let (mut d, mut z) = (DisparityAccumulator::new(0.5), DepthAccumulator::new(0.5));
    feed_frames(&mut d, &mut z, frames, "f");
    let disparity = d.summary();
    VariantMetrics {
        pixels: pooled_pixels(&disparity),
        disparity,
        depth: z.summary(),
    }
}

/// A sequence's `metrics.json` with these variants (built-in SGM, a 4x1
/// rectified grid).
pub(crate) fn sequence_metrics(
    name: &str,
    variants: Vec<(Variant, VariantMetrics)>,
) -> SequenceMetrics {
    SequenceMetrics {
        sequence: name.to_string(),
        model: ModelParam::Builtin(BuiltinModel::Sgm),
        sgm: None,
        rectification: RectificationInfo {
            width: 4,
            height: 1,
            focal_px: 100.0,
            baseline_mm: 5.0,
        },
        min_coverage: 0.5,
        frames: Vec::new(),
        variants: variants.into_iter().collect(),
        depth_vs_true: BTreeMap::new(),
    }
}

/// The `eval` params as the pipeline file gives them, validated.
pub(crate) fn parse_eval_params(text: &str) -> anyhow::Result<EvalParams> {
    let p: EvalParams = toml::from_str(text)?;
    p.validate()?;
    Ok(p)
}
