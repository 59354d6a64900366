//! Every published frame's labels against the frame's own stereo depth
//! (issue 24): the frame's calibrated pair is witnessed
//! (`domain::witness`: Bouguet rectification, Shi-Tomasi corners, ZNCC
//! matching with uniqueness and left-right checks, Lucas-Kanade sub-pixel,
//! Z = f B / d; Shi and Tomasi, CVPR 1994; Lucas and Kanade, IJCAI 1981;
//! Hartley and Zisserman, Multiple View Geometry, ch. 11), and the median
//! and robust spread of label / stereo over its matches are recorded for
//! the corrected and the original label (`frame_log.json`,
//! `stereo_agreement`).
//!
//! The stereo depth shares nothing with the structured-light scan or with
//! COLMAP, so it sees what the photometric score cannot: a label whose
//! shape is right and whose scale is off by a few percent.
//!
//! The test is **relative to the sequence's own reference**, not to the rig.
//! SCARED's calibrations are approximate: a baseline or focal error of 1-2 %
//! scales every stereo depth of a sequence by the same factor, so an
//! absolute test of label / stereo would exclude every frame of a healthy
//! sequence. The reference is the keyframe pair witnessed with the same
//! rectification: r_kf = median(scan / stereo) over its matches (the scan on
//! the raw left image, `LabelGrid::LeftXyz`), which carries the same rig
//! bias (`frame_log.json` `stereo_reference`). With `exclude` (on by
//! default) a frame is left out of the release when |ln(r_frame / r_kf)|
//! exceeds the bound `m`, reason `stereo_disagreement` with its figures.
//! That cancels the rig's bias and still catches a frame whose label is a
//! few percent off, or a whole sequence whose labels are off in scale
//! against its scan (every r_frame off, r_kf not). It does not catch a scan
//! that is itself off in scale: the keyframe stage's calibration check
//! (scan / stereo within 5 %) is the test for that.
//!
//! When the keyframe cannot testify (fewer than `min_samples` matches with
//! a scan sample: a textureless keyframe), the reference falls back to the
//! median of the testifying frames' corrected ratios when at least
//! [`MIN_TESTIFYING_FRAMES`] testify (a single frame still stands out; a
//! scale error common to the whole sequence no longer does), else to 1.0:
//! the rig taken at its word, the absolute test. The source used is
//! recorded. The bound `m` and its margins on both sides are measured
//! (`examples/stereo_witness_sweep`, docs/GUIDE.md "The stereo witness").

use std::path::PathBuf;

use anyhow::Context;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3, StereoCalibration};
use crate::domain::core::types::{FrameIndex, XyzImage};
use crate::domain::formats::rasters::{read_rgb_png, read_xyz_tiff};
use crate::domain::reproject::reprojector::Reprojector;
use crate::domain::stereo::rectify::RectifyOptions;
use crate::domain::witness::robust::{median, median_standard_error, sigma_mad};
use crate::domain::witness::{Agreement, LabelGrid, StereoWitness, label_agreement};

/// The `reproject` stage's `stereo_agreement` param (its fields are the keys).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StereoAgreementParams {
    /// Witness every registered frame's pair and record the agreement
    /// (off: nothing measured, nothing excluded for it).
    pub measure: bool,
    /// Exclude a frame whose corrected label disagrees beyond the bound.
    pub exclude: bool,
    /// The bound on |ln(r_frame / r_reference)|, r = corrected label /
    /// stereo depth (module doc).
    pub max_abs_log_ratio: f64,
    /// Fewer matches with a label (or, for the keyframe, scan) sample than
    /// this and the frame cannot testify: its figures are recorded, it is
    /// not excluded for them, and it is no reference.
    pub min_samples: usize,
}

/// The measured default bound: 1.5 % (|ln r| <= ln 1.015). docs/GUIDE.md
/// "The stereo witness" has the sweep and the margins on both sides.
pub const DEFAULT_MAX_RATIO: f64 = 1.015;

/// Fewer testifying frames than this and their median is no reference: with
/// 5, two outlying frames cannot move it (a median of 5 has breakdown 2).
pub const MIN_TESTIFYING_FRAMES: usize = 5;

impl Default for StereoAgreementParams {
    fn default() -> Self {
        StereoAgreementParams {
            measure: true,
            exclude: true,
            max_abs_log_ratio: DEFAULT_MAX_RATIO.ln(),
            min_samples: 50,
        }
    }
}

/// One frame's figures in `frame_log.json` (`stereo_agreement`), to 6
/// decimals.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameStereo {
    pub frame: FrameIndex,
    /// Corners detected and matched in the rectified pair.
    pub corners: usize,
    pub matches: usize,
    /// Median |y_right - y_left| of the matches (px).
    pub median_abs_dy_px: Option<f64>,
    /// Corrected label / stereo depth; `None` without a sample.
    pub corrected: Option<Agreement>,
    /// Original label / stereo depth; `None` without a sample.
    pub original: Option<Agreement>,
}

/// What the sequence's reference ratio was taken from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReferenceSource {
    /// The keyframe's scan / stereo depth (the normal case).
    Keyframe,
    /// The median of the testifying frames' corrected ratios.
    Frames,
    /// 1.0: the rig taken at its word (the absolute test).
    Rig,
}

impl ReferenceSource {
    /// Its name in `frame_log.json`.
    pub fn name(self) -> &'static str {
        match self {
            ReferenceSource::Keyframe => "keyframe",
            ReferenceSource::Frames => "frames",
            ReferenceSource::Rig => "rig",
        }
    }
}

/// The sequence's reference in `frame_log.json` (`stereo_reference`), to 6
/// decimals: what every frame's ratio is compared with.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StereoReference {
    pub source: ReferenceSource,
    /// Keyframe: its matches with a scan sample; frames: the testifying
    /// frames; rig: 0.
    pub count: usize,
    pub median_ratio: f64,
    /// Keyframe: 1.4826 MAD of ln(scan / stereo) over its matches; frames:
    /// of the frames' ln ratios; rig: 0.
    pub log_spread: f64,
    pub median_ratio_se: f64,
    /// The keyframe's matches with a scan sample, whichever the source (0:
    /// none, or no keyframe measured): why a fallback was taken.
    pub keyframe_samples: usize,
}

/// What was measured: the keyframe pair's scan / stereo and every frame.
#[derive(Clone, Debug, PartialEq)]
pub struct StereoMeasurement {
    /// `None`: no match of the keyframe pair has a scan sample.
    pub keyframe: Option<Agreement>,
    /// Sorted by frame.
    pub frames: Vec<FrameStereo>,
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

fn rounded(a: Agreement) -> Agreement {
    Agreement {
        count: a.count,
        median_ratio: round6(a.median_ratio),
        log_spread: round6(a.log_spread),
        median_ratio_se: round6(a.median_ratio_se),
    }
}

/// Where a frame's original label is.
#[derive(Clone, Copy, Debug)]
pub enum OriginalLabel<'a> {
    /// The keyframe depth through this (kinematic) pose, on the pinhole grid.
    Reprojected(&'a Rigid3),
    /// SCARED's shipped scene points as written to `original/` (XYZ on the
    /// raw image's pixels, invalid = 0).
    Shipped,
    None,
}

/// What the frames' labels and pairs are.
pub struct StereoFrames<'a> {
    pub calibration: &'a StereoCalibration,
    pub reprojector: &'a Reprojector,
    /// The grid the labels are projected on.
    pub intrinsics: &'a PinholeIntrinsics,
    /// The keyframe's pair and scan: the sequence's reference.
    pub keyframe: KeyframePair<'a>,
    /// Each frame: its corrected pose, its original label, its left and
    /// right images, and (shipped originals) the written scene points.
    pub frames: Vec<FrameSources<'a>>,
}

/// The keyframe's raw pair and its structured-light scan (XYZ on the raw
/// left image).
pub struct KeyframePair<'a> {
    pub left: PathBuf,
    pub right: PathBuf,
    pub scan: &'a XyzImage,
}

pub struct FrameSources<'a> {
    pub frame: FrameIndex,
    pub corrected: &'a Rigid3,
    pub original: OriginalLabel<'a>,
    pub left: PathBuf,
    pub right: PathBuf,
    pub shipped_points: Option<PathBuf>,
}

/// Witnesses the keyframe's pair and every frame's (in parallel, each pair
/// on its own, all with one rectification so they share the rig's bias)
/// and compares the scan and the labels with their stereo depth.
pub fn measure_frames(src: &StereoFrames) -> anyhow::Result<StereoMeasurement> {
    let witness = StereoWitness::new(src.calibration, &RectifyOptions::default())
        .context("the stereo witness cannot use the sequence's calibration")?;
    let (keyframe, frames) = rayon::join(
        || measure_keyframe(&witness, &src.keyframe),
        || {
            src.frames
                .par_iter()
                .map(|f| measure_frame(&witness, src, f))
                .collect::<anyhow::Result<Vec<_>>>()
        },
    );
    let mut frames = frames?;
    frames.sort_by_key(|s| s.frame);
    Ok(StereoMeasurement {
        keyframe: keyframe?,
        frames,
    })
}

/// The keyframe's scan / stereo depth over its pair's matches.
fn measure_keyframe(w: &StereoWitness, kf: &KeyframePair) -> anyhow::Result<Option<Agreement>> {
    let left = read_rgb_png(&kf.left)?;
    let right = read_rgb_png(&kf.right)?;
    let frame = w
        .measure(&left, &right)
        .with_context(|| format!("witnessing the keyframe pair {}", kf.left.display()))?;
    Ok(label_agreement(&frame, LabelGrid::LeftXyz(kf.scan)).map(rounded))
}

fn measure_frame(
    witness: &StereoWitness,
    src: &StereoFrames,
    f: &FrameSources,
) -> anyhow::Result<FrameStereo> {
    let k = src.intrinsics;
    let left = read_rgb_png(&f.left)?;
    let right = read_rgb_png(&f.right)?;
    let frame = witness
        .measure(&left, &right)
        .with_context(|| format!("witnessing {}", f.left.display()))?;
    let corrected = src.reprojector.reproject(f.corrected, k);
    let corrected = label_agreement(&frame, LabelGrid::Pinhole(&corrected.depth, k));
    let original = match (f.original, &f.shipped_points) {
        (OriginalLabel::Reprojected(pose), _) => {
            let r = src.reprojector.reproject(pose, k);
            label_agreement(&frame, LabelGrid::Pinhole(&r.depth, k))
        }
        (OriginalLabel::Shipped, Some(path)) => {
            let xyz: XyzImage = read_xyz_tiff(path)?;
            label_agreement(&frame, LabelGrid::LeftXyz(&xyz))
        }
        _ => None,
    };
    Ok(FrameStereo {
        frame: f.frame,
        corners: frame.summary.corners,
        matches: frame.summary.matches,
        median_abs_dy_px: frame.summary.median_abs_dy.map(round6),
        corrected: corrected.map(rounded),
        original: original.map(rounded),
    })
}

/// The sequence's reference (module doc): the keyframe when it testifies,
/// else the testifying frames' median when there are enough, else the rig.
pub fn stereo_reference(
    keyframe: Option<Agreement>,
    frames: &[FrameStereo],
    p: &StereoAgreementParams,
) -> StereoReference {
    let keyframe_samples = keyframe.map_or(0, |a| a.count);
    if let Some(a) = keyframe.filter(|a| a.count >= p.min_samples) {
        return StereoReference {
            source: ReferenceSource::Keyframe,
            count: a.count,
            median_ratio: a.median_ratio,
            log_spread: a.log_spread,
            median_ratio_se: a.median_ratio_se,
            keyframe_samples,
        };
    }
    let mut logs: Vec<f64> = frames
        .iter()
        .filter_map(|s| s.corrected)
        .filter(|a| a.count >= p.min_samples)
        .map(|a| a.median_ratio.ln())
        .collect();
    if logs.len() >= MIN_TESTIFYING_FRAMES {
        let centre = median(&mut logs).expect("at least 5 frames");
        let spread = sigma_mad(&logs, centre).expect("at least 5 frames");
        let ratio = centre.exp();
        return StereoReference {
            source: ReferenceSource::Frames,
            count: logs.len(),
            median_ratio: round6(ratio),
            log_spread: round6(spread),
            median_ratio_se: round6(ratio * median_standard_error(spread, logs.len())),
            keyframe_samples,
        };
    }
    StereoReference {
        source: ReferenceSource::Rig,
        count: 0,
        median_ratio: 1.0,
        log_spread: 0.0,
        median_ratio_se: 0.0,
        keyframe_samples,
    }
}

/// Why a frame is excluded for its stereo agreement, if it is: its
/// corrected label testifies (at least `min_samples`) and its ratio
/// relative to the sequence's reference is outside the bound.
pub fn disagreement(
    s: &FrameStereo,
    reference: &StereoReference,
    p: &StereoAgreementParams,
) -> Option<String> {
    let a = s.corrected?;
    let relative = a.median_ratio / reference.median_ratio;
    if !p.exclude || a.count < p.min_samples || relative.ln().abs() <= p.max_abs_log_ratio {
        return None;
    }
    let source = match reference.source {
        ReferenceSource::Keyframe => "keyframe scan",
        ReferenceSource::Frames => "frames' median",
        ReferenceSource::Rig => "rig, no reference",
    };
    Some(format!(
        "stereo_disagreement: corrected label / stereo depth {:.4} +- {:.4} (spread {:.1} %, {} \
         samples) against the reference {:.4} +- {:.4} ({source}): relative {:.4} outside \
         [{:.4}, {:.4}]",
        a.median_ratio,
        a.median_ratio_se,
        100.0 * a.log_spread,
        a.count,
        reference.median_ratio,
        reference.median_ratio_se,
        relative,
        (-p.max_abs_log_ratio).exp(),
        p.max_abs_log_ratio.exp()
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::SequenceId;
    use crate::domain::dataset::scared::read_keyframe_depth;
    use crate::domain::formats::opencv_yaml::read_calibration;
    use crate::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
    use crate::domain::reproject::reprojector::ReprojectParams;
    use crate::domain::synth::{SynthConfig, generate, read_ground_truth_poses};
    use std::collections::BTreeMap;

    /// A synthetic sequence (dataset 8, seed 5, 320 x 256, SCARED-like scan
    /// error and sensor noise) with `frames` video frames extracted as the
    /// frames stage does, and the true frame_from_kf of each.
    struct Sequence {
        _dir: tempfile::TempDir,
        seq: PathBuf,
        frames: PathBuf,
        calib: StereoCalibration,
        scan: XyzImage,
        truth: BTreeMap<FrameIndex, Rigid3>,
    }

    fn sequence(frames: u32) -> Sequence {
        let dir = tempfile::tempdir().unwrap();
        let cfg = SynthConfig {
            seed: 5,
            datasets: vec![8],
            keyframes: 1,
            frames,
            ..SynthConfig::default()
        };
        let root = dir.path().join("d");
        generate(&cfg, &root).unwrap();
        let seq = root.join("dataset_8/keyframe_1");
        let calib = read_calibration(&seq.join("endoscope_calibration.yaml"), 320, 256).unwrap();
        let scan = read_keyframe_depth(&seq.join("left_depth_map.tiff")).unwrap();
        let truth = read_ground_truth_poses(&root, SequenceId::new(8, 1)).unwrap();
        let out = dir.path().join("frames");
        let video = seq.join("data/rgb.mp4");
        let info = probe_video(&video).unwrap();
        let (l, r) = (out.join("l"), out.join("r"));
        std::fs::create_dir_all(&l).unwrap();
        std::fs::create_dir_all(&r).unwrap();
        crate::domain::test_support::run_to_success(extract_stereo_frames(&video, &info, &l, &r));
        Sequence {
            _dir: dir,
            seq,
            frames: out,
            calib,
            scan,
            truth,
        }
    }

    impl Sequence {
        fn keyframe(&self) -> KeyframePair<'_> {
            KeyframePair {
                left: self.seq.join("Left_Image.png"),
                right: self.seq.join("Right_Image.png"),
                scan: &self.scan,
            }
        }

        /// The video frames `which`, labelled with `points` reprojected
        /// through the true pose, witnessed with `calib`.
        fn measure(
            &self,
            calib: &StereoCalibration,
            points: &XyzImage,
            which: &[FrameIndex],
        ) -> StereoMeasurement {
            let reprojector = Reprojector::new(points, ReprojectParams::default()).unwrap();
            let frames = which
                .iter()
                .map(|f| FrameSources {
                    frame: *f,
                    corrected: &self.truth[f],
                    original: OriginalLabel::None,
                    left: frame_png_path(&self.frames.join("l"), *f),
                    right: frame_png_path(&self.frames.join("r"), *f),
                    shipped_points: None,
                })
                .collect();
            measure_frames(&StereoFrames {
                calibration: calib,
                reprojector: &reprojector,
                intrinsics: &calib.left,
                keyframe: self.keyframe(),
                frames,
            })
            .unwrap()
        }
    }

    fn scaled(xyz: &XyzImage, s: f32) -> XyzImage {
        let mut out = xyz.clone();
        out.data
            .iter_mut()
            .for_each(|p| p.iter_mut().for_each(|c| *c *= s));
        out
    }

    /// The rig taken at its word: the reference with nothing to go on.
    fn absolute(p: &StereoAgreementParams) -> StereoReference {
        stereo_reference(None, &[], p)
    }

    /// The keyframe pair as a frame: its label the scan reprojected through
    /// the identity pose, as the release would publish it. That label
    /// agrees with the keyframe's reference and is kept; a sequence whose
    /// labels are all 3 % off against its scan (the scan's points times
    /// 1.03 before the reprojection, the reference from the true scan) is
    /// excluded, its ratio read back as about 1.03. The original label
    /// (here the same reprojection) is recorded too.
    #[test]
    fn a_sequence_whose_labels_are_scaled_by_three_percent_is_excluded_and_the_true_one_kept() {
        let s = sequence(2);
        let identity = Rigid3::identity();
        let p = StereoAgreementParams::default();
        let mut ratios = Vec::new();
        for (points, should_exclude) in [(s.scan.clone(), false), (scaled(&s.scan, 1.03), true)] {
            let reprojector = Reprojector::new(&points, ReprojectParams::default()).unwrap();
            let src = StereoFrames {
                calibration: &s.calib,
                reprojector: &reprojector,
                intrinsics: &s.calib.left,
                keyframe: s.keyframe(),
                frames: vec![FrameSources {
                    frame: FrameIndex(0),
                    corrected: &identity,
                    original: OriginalLabel::Reprojected(&identity),
                    left: s.seq.join("Left_Image.png"),
                    right: s.seq.join("Right_Image.png"),
                    shipped_points: None,
                }],
            };
            let m = measure_frames(&src).unwrap();
            println!("{m:?}");
            let reference = stereo_reference(m.keyframe, &m.frames, &p);
            assert_eq!(reference.source, ReferenceSource::Keyframe, "{reference:?}");
            let c = m.frames[0].corrected.unwrap();
            assert!(c.count > 300, "{c:?}");
            assert_eq!(m.frames[0].original, m.frames[0].corrected);
            let why = disagreement(&m.frames[0], &reference, &p);
            assert_eq!(why.is_some(), should_exclude, "{c:?} {reference:?}");
            ratios.push(c.median_ratio / reference.median_ratio);
        }
        assert!((ratios[0] - 1.0).abs() < 0.01, "{ratios:?}");
        assert!((ratios[1] / ratios[0] - 1.03).abs() < 0.002, "{ratios:?}");
    }

    /// SCARED's calibrations are approximate: the witness's rig with its
    /// baseline 2 % long (T x 1.02; the rendering and the labels from the
    /// true rig) reads every stereo depth 2 % deep, so every healthy
    /// frame's label / stereo is about 0.98. The absolute test excludes
    /// every frame for it; judged against the keyframe's scan / stereo,
    /// which carries the same bias, none is. A single frame whose label is
    /// 3 % off is still excluded under that rig, by the keyframe reference
    /// and, with the keyframe unable to testify, by the frames' median.
    #[test]
    fn a_rig_with_a_two_percent_baseline_error_excludes_no_healthy_frame_but_a_three_percent_label()
    {
        let s = sequence(5);
        let p = StereoAgreementParams::default();
        let mut biased = s.calib;
        biased.right_from_left = biased.right_from_left.with_scaled_translation(1.02);
        let which: Vec<FrameIndex> = s.truth.keys().copied().collect();
        assert_eq!(which.len(), 5);
        let m = s.measure(&biased, &s.scan, &which);
        let reference = stereo_reference(m.keyframe, &m.frames, &p);
        println!("{reference:?}\n{:#?}", m.frames);
        assert_eq!(reference.source, ReferenceSource::Keyframe);
        assert!(
            (reference.median_ratio * 1.02 - 1.0).abs() < 0.005,
            "{reference:?}"
        );
        for f in &m.frames {
            assert_eq!(disagreement(f, &reference, &p), None, "{f:?}");
            let why = disagreement(f, &absolute(&p), &p);
            assert!(
                why.is_some_and(|w| w.contains("(rig, no reference)")),
                "{f:?}"
            );
        }

        // Frame 2's label 3 % off, the others true.
        let odd = which[2];
        let off = s.measure(&biased, &scaled(&s.scan, 1.03), &[odd]);
        let mut frames = m.frames.clone();
        frames[2] = off.frames[0];
        let excluded = |r: &StereoReference| -> Vec<FrameIndex> {
            frames
                .iter()
                .filter(|f| disagreement(f, r, &p).is_some())
                .map(|f| f.frame)
                .collect()
        };
        assert_eq!(excluded(&reference), vec![odd]);
        let why = disagreement(&frames[2], &reference, &p).unwrap();
        let relative = frames[2].corrected.unwrap().median_ratio / reference.median_ratio;
        let healthy = m.frames[2].corrected.unwrap().median_ratio / reference.median_ratio;
        assert!(
            (relative / healthy - 1.03).abs() < 0.002,
            "{relative} {healthy}"
        );
        assert!(
            why.contains(&format!("(keyframe scan): relative {relative:.4}")),
            "{why}"
        );
        let by_frames = stereo_reference(None, &frames, &p);
        assert_eq!(by_frames.source, ReferenceSource::Frames);
        assert_eq!(excluded(&by_frames), vec![odd]);
    }

    fn frame(ratio: f64, count: usize) -> FrameStereo {
        FrameStereo {
            frame: FrameIndex(3),
            corners: 900,
            matches: 800,
            median_abs_dy_px: Some(0.1),
            corrected: Some(Agreement {
                count,
                median_ratio: ratio,
                log_spread: 0.01,
                median_ratio_se: 0.0005,
            }),
            original: None,
        }
    }

    /// Either direction beyond the bound (relative to the reference) is
    /// excluded with its figures; a frame within it, one with too few
    /// samples, or with `exclude` off is kept. A label scaled by 3 % is
    /// beyond the default bound; against a reference of 0.98 (a rig 2 %
    /// off), 0.98 x 1.03 is, 0.98 is not.
    #[test]
    fn a_frame_is_excluded_beyond_the_bound_relative_to_the_reference_in_either_direction() {
        let p = StereoAgreementParams::default();
        for (ref_ratio, count) in [(1.0, 0), (0.98, 900)] {
            let reference = StereoReference {
                source: ReferenceSource::Keyframe,
                count,
                median_ratio: ref_ratio,
                log_spread: 0.01,
                median_ratio_se: 0.0004,
                keyframe_samples: count,
            };
            for r in [1.03, 1.0 / 1.03, 1.016] {
                let why = disagreement(&frame(r * ref_ratio, 800), &reference, &p).unwrap();
                assert!(why.starts_with("stereo_disagreement: corrected label / stereo depth"));
                assert!(
                    why.contains("800 samples") && why.contains("[0.9852, 1.0150]"),
                    "{why}"
                );
                let expect = format!("reference {ref_ratio:.4} +- 0.0004 (keyframe scan)");
                assert!(why.contains(&expect), "{why}");
                assert!(why.contains(&format!("relative {r:.4}")), "{why}");
            }
            for r in [1.0, 1.014, 1.0 / 1.014] {
                let f = frame(r * ref_ratio, 800);
                assert_eq!(disagreement(&f, &reference, &p), None, "{r}");
            }
            let few = frame(1.03 * ref_ratio, 49);
            assert_eq!(disagreement(&few, &reference, &p), None);
            let off = StereoAgreementParams {
                exclude: false,
                ..p
            };
            let f = frame(1.03 * ref_ratio, 800);
            assert_eq!(disagreement(&f, &reference, &off), None);
        }
    }

    /// The fallback chain: a keyframe with `min_samples` scan samples is
    /// the reference; one with fewer (or none) gives way to the median of
    /// the frames that testify when there are 5 of them (a frame with too
    /// few samples does not count, and one outlier does not move the
    /// median); with 4, to the rig's 1.0. Each records its source and the
    /// keyframe's sample count.
    #[test]
    fn the_reference_falls_back_from_keyframe_to_frames_to_the_rig() {
        let p = StereoAgreementParams::default();
        let kf = |count| Agreement {
            count,
            median_ratio: 0.981,
            log_spread: 0.009,
            median_ratio_se: 0.0003,
        };
        let mut frames: Vec<FrameStereo> = [0.978, 0.979, 0.980, 0.982, 1.01]
            .iter()
            .map(|&r| frame(r, 800))
            .collect();
        frames.push(frame(0.5, 49));

        let r = stereo_reference(Some(kf(50)), &frames, &p);
        assert_eq!(
            (r.source, r.count, r.median_ratio),
            (ReferenceSource::Keyframe, 50, 0.981)
        );
        assert_eq!(r.keyframe_samples, 50);

        let r = stereo_reference(Some(kf(49)), &frames, &p);
        assert_eq!(
            (r.source, r.count, r.keyframe_samples),
            (ReferenceSource::Frames, 5, 49)
        );
        assert!((r.median_ratio - 0.980).abs() < 1e-9, "{r:?}");
        assert!(r.log_spread > 0.0 && r.median_ratio_se > 0.0, "{r:?}");
        let none = stereo_reference(None, &frames, &p);
        assert_eq!(
            (none.source, none.median_ratio, none.keyframe_samples),
            (r.source, r.median_ratio, 0)
        );
        let outlier = frames[4];
        let why = disagreement(&outlier, &r, &p).unwrap();
        assert!(why.contains("(frames' median)"), "{why}");

        let r = stereo_reference(Some(kf(49)), &frames[1..], &p);
        assert_eq!(r.source, ReferenceSource::Rig);
        assert_eq!(
            (r.count, r.median_ratio, r.log_spread, r.median_ratio_se),
            (0, 1.0, 0.0, 0.0)
        );
        assert_eq!(r.keyframe_samples, 49);
        let why = disagreement(&frames[1], &r, &p).unwrap();
        assert!(why.contains("(rig, no reference)"), "{why}");
    }
}
