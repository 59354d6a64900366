//! Synthetic SCARED datasets with ground truth.
//!
//! There is no public copy of SCARED, so the pipeline and its tests run on
//! synthetic sequences that match SCARED in every file-format detail and also
//! carry what SCARED lacks: the true pose and the true depth of every frame.
//!
//! Each sequence is an endoscope sweep ([`trajectory`]) over its own random
//! tissue surface textured with real SCARED images ([`scene`]), ray cast into
//! a stereo rig with a real per-dataset SCARED calibration and its distortion
//! ([`calibrations`], [`render`]). The keyframe gets a structured-light depth
//! with holes ([`structured_light`]); the video frames get kinematic poses =
//! true poses with a growing drift and jitter, and the keyframe depth
//! propagated with those poses by a point splat ([`splat`]): the misaligned
//! "original" depth that SCARED-C corrects.
//!
//! A sequence can be given a hard case ([`cases`]: textureless, short sweep,
//! low texture, specular glare, motion blur, an occluding instrument) that
//! makes it fail the way real endoscopic structure-from-motion fails; its
//! files and ground truth keep the layout below.
//!
//! # Dataset layout (as SCARED)
//! ```text
//! <dataset_root>/dataset_N/keyframe_M/
//!     endoscope_calibration.yaml        scaled to the rendered size
//!     Left_Image.png  Right_Image.png   keyframe images (not a video frame)
//!     left_depth_map.tiff               H x W x 3 float32 XYZ, left keyframe camera, NaN holes
//!     right_depth_map.tiff              the same in the right keyframe camera
//!     data/rgb.mp4                      frames stacked left on top of right, frame k = index k
//!     data/frame_data.tar.gz            frame_data%06d.json; camera-pose = KINEMATIC frame_from_kf
//!     data/scene_points.tar.gz          scene_points%06d.tiff, 2H x W x 3, left on top, unknown 0
//! ```
//! With `unpacked`, `data/frame_data/` and `data/scene_points/` directories
//! replace the two archives.
//!
//! # Ground-truth layout (read only by `eval`, never by the correction stages)
//! The truth travels with the dataset, inside each sequence directory, so it
//! can never be attached to another dataset's sequences: `truth.json` binds it
//! by content (blake3) to the sequence's files, checked before use
//! ([`crate::domain::dataset::truth`]).
//! ```text
//! <dataset_root>/synth_config.json           the SynthConfig used
//! <dataset_root>/synth_summary.json          the SynthSummary returned
//! <dataset_root>/dataset_N/keyframe_M/ground_truth/
//!     truth.json            the binding: sequence id and blake3 of its calibration,
//!                           keyframe image and depth, and rgb.mp4
//!     cam_from_world.json   true LEFT-camera poses, 4x4 row-major, mm: {"keyframe": M,
//!                           "frames": [{"frame": k, "cam_from_world": M}, ...]}; the world is
//!                           the tissue frame (surface z = f(x, y)); true frame_from_kf =
//!                           frames[k] * inverse(keyframe) (see read_ground_truth_poses)
//!     depth/depth%06d.exr   true depth (Z, mm) of frame k's left camera, 0 = no surface
//!     depth/keyframe.exr    true depth of the keyframe's left camera, without holes
//!     drift.json            {"frames": [{"frame": k, "kinematic_cam_from_true_cam": M,
//!                           "translation_mm": t, "rotation_deg": a}, ...]}: the kinematic
//!                           error, kinematic cam_from_world = M * true cam_from_world
//! ```
//!
//! Everything is a function of the config: the same seed gives the same
//! bytes (own RNG, sorted writes, per-pixel-pure parallel rendering, and a
//! lossless video codec). The dataset is written to a temporary directory
//! beside its root and renamed into place at the end, so a half-written
//! dataset never looks complete.
//!
//! Here: the config, the summary, the ground truth's file names and
//! readers, and [`generate`]; one sequence's rendering and writing is
//! `sequence.rs`.

pub mod archive;
pub mod calibrations;
pub mod cases;
pub mod render;
pub mod rng;
pub mod scan_error;
pub mod scene;
mod sequence;
pub mod splat;
pub mod structured_light;
pub mod trajectory;

use crate::domain::core::geometry::{Rigid3, StereoCalibration};
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::dataset::truth::TRUTH_DIR;
use anyhow::{Context, ensure};
pub use cases::HardCase;
use nalgebra::Matrix4;
pub use scan_error::ScanError;
use sequence::generate_sequence;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
pub use trajectory::{DriftConfig, MotionConfig};

/// What to generate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SynthConfig {
    pub seed: u64,
    /// SCARED dataset numbers (1..=9); each gets its dataset's calibration.
    pub datasets: Vec<u32>,
    /// Keyframe sequences per dataset (`keyframe_1` ..).
    pub keyframes: u32,
    /// Video frames per sequence (at least 2).
    pub frames: u32,
    /// Image scale relative to SCARED's 1280x1024 (intrinsics scaled with it).
    pub scale: f64,
    /// `data/frame_data/` and `data/scene_points/` directories instead of `.tar.gz`.
    pub unpacked: bool,
    pub motion: MotionConfig,
    pub drift: DriftConfig,
    /// Sensor noise, standard deviation in 8-bit levels.
    pub noise_sigma: f64,
    /// The keyframe scan's error: SCARED's by default, [`ScanError::exact`]
    /// for the exact ray cast ([`scan_error`]).
    pub scan_error: ScanError,
    /// Video frame rate (frame_data timestamps follow it).
    pub fps: u32,
    /// Mild tissue deformation (off by default: SCARED's tissue is
    /// cadaveric). Left out of the JSON when off, so configs without it keep
    /// their bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub breathing: Option<Breathing>,
    /// Hard cases by sequence (`dataset_N/keyframe_M`), see [`cases`].
    /// Left out of the JSON when empty, so configs without cases keep their
    /// bytes (the recorded `synth_config.json` is compared by `synth`).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub cases: BTreeMap<String, HardCase>,
}

impl Default for SynthConfig {
    /// The main job's dataset: two calibrations, small enough for COLMAP on 2 cores.
    fn default() -> Self {
        SynthConfig {
            seed: 1,
            datasets: vec![1, 6],
            keyframes: 2,
            frames: 20,
            scale: 0.25,
            unpacked: false,
            motion: MotionConfig::default(),
            drift: DriftConfig::default(),
            noise_sigma: 1.5,
            scan_error: ScanError::default(),
            fps: 25,
            breathing: None,
            cases: BTreeMap::new(),
        }
    }
}

/// Breathing-like deformation of the tissue ([`scene::Bulge`]): a bulge
/// about 25 mm wide near the keyframe's view, rising and falling along z
/// as `amplitude_mm * sin(2 pi t / period_s + phase)`, with a random phase
/// per sequence. The keyframe is at t = 0 and frame k at k / fps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Breathing {
    /// Peak displacement (mm).
    pub amplitude_mm: f64,
    /// One breath (s); 4 s is 15 breaths a minute, a ventilator's rate.
    pub period_s: f64,
}

impl Breathing {
    /// Width (sigma, mm) of the bulge.
    const SIGMA_MM: f64 = 25.0;

    /// A bulge of `amplitude_mm` with the default period.
    pub fn with_amplitude(amplitude_mm: f64) -> Self {
        Breathing {
            amplitude_mm,
            period_s: 4.0,
        }
    }

    fn validate(&self) -> anyhow::Result<()> {
        ensure!(
            self.amplitude_mm.is_finite() && (0.0..=5.0).contains(&self.amplitude_mm),
            "synth breathing amplitude must be in [0, 5] mm, not {}",
            self.amplitude_mm
        );
        ensure!(
            self.period_s.is_finite() && self.period_s > 0.0,
            "synth breathing period must be positive, not {}",
            self.period_s
        );
        Ok(())
    }
}

/// The bulge's height at `t_s` seconds, for a sequence whose phase is `phase`.
fn heave_at(b: &Breathing, phase: f64, t_s: f64) -> f64 {
    b.amplitude_mm * (std::f64::consts::TAU * t_s / b.period_s + phase).sin()
}

impl SynthConfig {
    fn validate(&self) -> anyhow::Result<()> {
        ensure!(!self.datasets.is_empty(), "synth config lists no datasets");
        let mut sorted = self.datasets.clone();
        sorted.sort();
        sorted.dedup();
        ensure!(
            sorted.len() == self.datasets.len(),
            "synth config lists a dataset twice: {:?}",
            self.datasets
        );
        for &d in &self.datasets {
            calibrations::scared_calibration(d)?;
        }
        ensure!(
            self.keyframes >= 1,
            "synth config needs at least one keyframe per dataset"
        );
        ensure!(
            self.frames >= 2,
            "synth config needs at least 2 frames per sequence, not {}",
            self.frames
        );
        ensure!(
            self.scale > 0.0 && self.scale <= 1.0,
            "synth scale must be in (0, 1], not {}",
            self.scale
        );
        ensure!(self.fps > 0, "synth fps must be positive");
        ensure!(
            self.noise_sigma >= 0.0,
            "synth noise_sigma must not be negative"
        );
        self.scan_error
            .validate()
            .map_err(|e| anyhow::anyhow!("synth config: {e}"))?;
        if let Some(b) = &self.breathing {
            b.validate()?;
        }
        let sequences = self.sequences();
        for name in self.cases.keys() {
            let seq = SequenceId::parse(name).filter(|s| s.rel_dir() == *name);
            ensure!(
                seq.is_some_and(|s| sequences.contains(&s)),
                "synth hard case for '{name}', which is not a generated sequence (generated: {})",
                sequences
                    .iter()
                    .map(|s| s.rel_dir())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        Ok(())
    }

    /// The hard case `seq` is given, if any.
    pub fn case_of(&self, seq: SequenceId) -> Option<HardCase> {
        self.cases.get(&seq.rel_dir()).copied()
    }

    /// The sequences to generate, sorted.
    pub fn sequences(&self) -> Vec<SequenceId> {
        let mut datasets = self.datasets.clone();
        datasets.sort();
        datasets
            .iter()
            .flat_map(|&d| (1..=self.keyframes).map(move |k| SequenceId::new(d, k)))
            .collect()
    }

    /// The rendered stereo calibration of `dataset`.
    pub fn calibration(&self, dataset: u32) -> anyhow::Result<StereoCalibration> {
        Ok(calibrations::scared_calibration(dataset)?.scaled(self.scale))
    }
}

/// What was generated, per sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SynthSummary {
    pub sequences: Vec<SequenceSummary>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceSummary {
    pub sequence: SequenceId,
    pub frames: u32,
    pub width: u32,
    pub height: u32,
    /// Range of the true depth over the keyframe and all frames (mm).
    pub depth_min_mm: f32,
    pub depth_max_mm: f32,
    /// Share of keyframe pixels with structured-light depth.
    pub keyframe_valid_fraction: f64,
    /// Distance between the first and last true camera centre (mm).
    pub travel_mm: f64,
    /// Rotation between the first and last true pose (degrees).
    pub rotation_deg: f64,
    /// Largest kinematic error over the frames.
    pub max_drift_mm: f64,
    pub max_drift_deg: f64,
    /// The hard case this sequence was given (absent for a normal sequence).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub case: Option<HardCase>,
}

/// The ground-truth directory of `seq` in a synthetic dataset.
pub fn truth_dir(dataset_root: &Path, seq: SequenceId) -> PathBuf {
    dataset_root.join(seq.rel_dir()).join(TRUTH_DIR)
}

/// Path of the true depth of `frame` of `seq` in the synthetic dataset at `dataset_root`.
pub fn true_depth_path(dataset_root: &Path, seq: SequenceId, frame: FrameIndex) -> PathBuf {
    truth_dir(dataset_root, seq)
        .join(DEPTH_DIR)
        .join(format!("depth{}.exr", frame.padded()))
}

/// Path of the true (hole-free) depth of the keyframe's left camera.
pub fn true_keyframe_depth_path(dataset_root: &Path, seq: SequenceId) -> PathBuf {
    truth_dir(dataset_root, seq)
        .join(DEPTH_DIR)
        .join("keyframe.exr")
}

/// True frame_from_kf (left cameras, mm) of every frame of `seq`: what a
/// perfect pose correction recovers.
pub fn read_ground_truth_poses(
    dataset_root: &Path,
    seq: SequenceId,
) -> anyhow::Result<BTreeMap<FrameIndex, Rigid3>> {
    let path = truth_dir(dataset_root, seq).join(POSES_FILE);
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let poses: PosesFile = serde_json::from_str(&text)
        .with_context(|| format!("invalid ground truth {}", path.display()))?;
    let kf = rigid_from_rows(&poses.keyframe)
        .with_context(|| format!("{}: keyframe pose", path.display()))?;
    let kf_from_world_inv = kf.inverse();
    poses
        .frames
        .iter()
        .map(|f| {
            let c = rigid_from_rows(&f.cam_from_world)
                .with_context(|| format!("{}: frame {}", path.display(), f.frame))?;
            Ok((f.frame, c * kf_from_world_inv))
        })
        .collect()
}

pub const POSES_FILE: &str = "cam_from_world.json";
pub const DEPTH_DIR: &str = "depth";
pub const DRIFT_FILE: &str = "drift.json";
/// The generator's config and summary, at the dataset root.
pub const CONFIG_FILE: &str = "synth_config.json";
pub const SUMMARY_FILE: &str = "synth_summary.json";

type Rows = [[f64; 4]; 4];

fn rows(r: &Rigid3) -> Rows {
    let m = r.to_matrix4();
    std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)]))
}

fn rigid_from_rows(rows: &Rows) -> anyhow::Result<Rigid3> {
    let m = Matrix4::from_fn(|i, j| rows[i][j]);
    Ok(Rigid3::from_matrix4(&m, 1e-9)?)
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PosesFile {
    keyframe: Rows,
    frames: Vec<FramePose>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FramePose {
    frame: FrameIndex,
    cam_from_world: Rows,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct DriftFile {
    frames: Vec<FrameDrift>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameDrift {
    frame: FrameIndex,
    kinematic_cam_from_true_cam: Rows,
    translation_mm: f64,
    rotation_deg: f64,
}

fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value).context("json serialisation")?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

fn create_dir(path: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(path).with_context(|| format!("cannot create {}", path.display()))
}

/// A fresh temporary directory beside `target`, to be renamed onto it.
fn staging_dir(target: &Path) -> anyhow::Result<tempfile::TempDir> {
    if target.exists() {
        let empty = target.is_dir()
            && std::fs::read_dir(target)
                .with_context(|| format!("cannot list {}", target.display()))?
                .next()
                .is_none();
        ensure!(
            empty,
            "{} already exists and is not an empty directory",
            target.display()
        );
    }
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    create_dir(parent)?;
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    tempfile::Builder::new()
        .prefix(&format!(".{name}.partial-"))
        .tempdir_in(parent)
        .with_context(|| {
            format!(
                "cannot create a temporary directory in {}",
                parent.display()
            )
        })
}

fn publish(staged: tempfile::TempDir, target: &Path) -> anyhow::Result<()> {
    let path = staged.keep();
    // rename(2) replaces an empty directory.
    std::fs::rename(&path, target)
        .with_context(|| format!("cannot move {} to {}", path.display(), target.display()))
}

/// Writes a synthetic SCARED dataset, with each sequence's ground truth
/// inside it, to `dataset_root` (which must not exist, or be empty).
pub fn generate(cfg: &SynthConfig, dataset_root: &Path) -> anyhow::Result<SynthSummary> {
    cfg.validate()?;
    let data_stage = staging_dir(dataset_root)?;
    let mut sequences = Vec::new();
    for seq in cfg.sequences() {
        tracing::info!(sequence = %seq, frames = cfg.frames, "rendering synthetic sequence");
        let summary = generate_sequence(cfg, seq, data_stage.path())
            .with_context(|| format!("cannot generate synthetic {seq}"))?;
        sequences.push(summary);
    }
    let summary = SynthSummary { sequences };
    write_json(&data_stage.path().join(CONFIG_FILE), cfg)?;
    write_json(&data_stage.path().join(SUMMARY_FILE), &summary)?;
    publish(data_stage, dataset_root)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::render::RayCamera;
    use super::*;
    use crate::domain::core::types::{RgbImage, XyzImage, xyz_is_valid};
    use crate::domain::dataset::scared::{
        PerFrameKind, SequenceFiles, read_keyframe_depth, read_scene_points,
    };
    use crate::domain::formats::opencv_yaml::read_calibration;
    use crate::domain::formats::rasters::{read_depth_exr, read_rgb_png};
    use crate::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
    use nalgebra::Vector3;
    use std::sync::OnceLock;

    fn tiny_config(seed: u64) -> SynthConfig {
        SynthConfig {
            seed,
            datasets: vec![8],
            keyframes: 1,
            frames: 5,
            scale: 0.125,
            // These tests check geometry against the truth: the exact scan.
            scan_error: crate::domain::synth::ScanError::exact(),
            ..SynthConfig::default()
        }
    }

    struct Generated {
        _dir: tempfile::TempDir,
        data: PathBuf,
        truth: PathBuf,
        summary: SynthSummary,
    }

    fn generate_tiny(cfg: &SynthConfig) -> Generated {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("scared");
        let truth = data.clone();
        let summary = generate(cfg, &data).unwrap();
        Generated {
            _dir: dir,
            data,
            truth,
            summary,
        }
    }

    /// One tiny dataset shared by the read-back tests.
    fn shared() -> &'static Generated {
        static G: OnceLock<Generated> = OnceLock::new();
        G.get_or_init(|| generate_tiny(&tiny_config(7)))
    }

    const SEQ: SequenceId = SequenceId {
        dataset: 8,
        keyframe: 1,
    };

    fn run(mut c: std::process::Command) {
        let out = c.output().unwrap();
        assert!(
            out.status.success(),
            "{c:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// The decoded left video frames of `SEQ`.
    fn video_frames(g: &Generated, files: &SequenceFiles) -> Vec<RgbImage> {
        let video = files.video.as_ref().expect("rgb.mp4");
        let info = probe_video(video).unwrap();
        let out = tempfile::tempdir().unwrap();
        let (l, r) = (out.path().join("l"), out.path().join("r"));
        create_dir(&l).unwrap();
        create_dir(&r).unwrap();
        run(extract_stereo_frames(video, &info, &l, &r));
        let n = g.summary.sequences[0].frames;
        (0..n)
            .map(|i| read_rgb_png(&frame_png_path(&l, FrameIndex(i))).unwrap())
            .collect()
    }

    fn grey(p: [u8; 3]) -> f64 {
        0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
    }

    fn bilinear_grey(img: &RgbImage, u: f64, v: f64) -> Option<f64> {
        let (x, y) = (u.floor(), v.floor());
        if x < 0.0 || y < 0.0 || x + 1.0 >= img.width as f64 || y + 1.0 >= img.height as f64 {
            return None;
        }
        let (fx, fy) = (u - x, v - y);
        let (x, y) = (x as u32, y as u32);
        let g = |a, b| grey(*img.get(a, b));
        Some(
            (g(x, y) * (1.0 - fx) + g(x + 1, y) * fx) * (1.0 - fy)
                + (g(x, y + 1) * (1.0 - fx) + g(x + 1, y + 1) * fx) * fy,
        )
    }

    /// Mean absolute grey difference between the keyframe image at its valid
    /// depth pixels and `frame` where those points land under `frame_from_kf`.
    fn photometric_error(
        kf: &RgbImage,
        kf_xyz: &XyzImage,
        frame: &RgbImage,
        frame_from_kf: &Rigid3,
        cam: &RayCamera,
    ) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for (i, p) in kf_xyz
            .data
            .iter()
            .enumerate()
            .filter(|(_, p)| xyz_is_valid(p))
        {
            let x =
                frame_from_kf.transform_point(&Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64));
            if let Some(g) = cam
                .project(&x)
                .and_then(|uv| bilinear_grey(frame, uv.x, uv.y))
            {
                sum += (g - grey(kf.data[i])).abs();
                n += 1;
            }
        }
        assert!(n > 1000, "only {n} keyframe points land in the frame");
        sum / n as f64
    }

    #[test]
    fn true_poses_are_photometrically_and_geometrically_consistent_kinematic_ones_are_not() {
        let g = shared();
        let files = SequenceFiles::locate(&g.data.join(SEQ.rel_dir())).unwrap();
        let (w, h) = files.image_size().unwrap();
        assert_eq!((w, h), (160, 128));
        let cfg = tiny_config(7);
        let calib = read_calibration(&files.calibration, w, h).unwrap();
        let expected = cfg.calibration(8).unwrap();
        assert_eq!(calib.left, expected.left);
        assert!(
            (calib.right_from_left.to_matrix4() - expected.right_from_left.to_matrix4())
                .abs()
                .max()
                < 1e-12
        );
        let kf_xyz = read_keyframe_depth(&files.left_depth).unwrap();
        let kf_img = read_rgb_png(&files.left_image).unwrap();
        let kinematic = files
            .frame_data
            .as_ref()
            .unwrap()
            .read_all_frame_data(w, h)
            .unwrap();
        let truth = read_ground_truth_poses(&g.truth, SEQ).unwrap();
        assert_eq!(kinematic.len(), 5);
        assert_eq!(
            truth.keys().copied().collect::<Vec<_>>(),
            kinematic.iter().map(|(i, _)| *i).collect::<Vec<_>>()
        );
        let frames = video_frames(g, &files);
        let cam = RayCamera::new(calib.left, calib.left_distortion);
        let sp = files.scene_points.as_ref().unwrap();
        let sp_dir = tempfile::tempdir().unwrap();
        let scene_points = sp
            .materialize(PerFrameKind::ScenePoints, sp_dir.path())
            .unwrap();
        let drift: DriftFile = serde_json::from_str(
            &std::fs::read_to_string(truth_dir(&g.truth, SEQ).join(DRIFT_FILE)).unwrap(),
        )
        .unwrap();
        let (mut true_photo, mut kin_photo, mut true_geo, mut kin_geo) = (0.0, 0.0, 0.0, 0.0);
        for (((index, fd), (_, sp_path)), d) in
            kinematic.iter().zip(&scene_points).zip(&drift.frames)
        {
            assert_eq!(fd.calibration.left, calib.left);
            let frame = &frames[index.0 as usize];
            let t = photometric_error(&kf_img, &kf_xyz, frame, &truth[index], &cam);
            let k = photometric_error(&kf_img, &kf_xyz, frame, &fd.frame_from_kf, &cam);
            // Geometry: keyframe depth moved with the true pose matches the
            // frame's true depth; SCARED-style scene points (kinematic) do not.
            let true_depth = read_depth_exr(&true_depth_path(&g.truth, SEQ, *index)).unwrap();
            let depth_error = |pts: &XyzImage| {
                let errs: Vec<f64> = (pts.data.iter().zip(&true_depth.data))
                    .filter(|(p, z)| xyz_is_valid(p) && **z > 0.0)
                    .map(|(p, z)| (p[2] as f64 - *z as f64).abs())
                    .collect();
                assert!(errs.len() > 1000, "{index}: {} points", errs.len());
                errs.iter().sum::<f64>() / errs.len() as f64
            };
            let moved_true = splat::splat(&kf_xyz, &truth[index], &cam);
            let (original_left, _) = read_scene_points(sp_path).unwrap();
            let (tg, kg) = (depth_error(&moved_true), depth_error(&original_left));
            println!(
                "frame {index}: photometric error true {t:.2} kinematic {k:.2} (grey levels); depth error true {tg:.3} kinematic {kg:.3} mm"
            );
            // Where the drift moves points by a few pixels (at 1/8 scale, 1 mm
            // at 85 mm is 1.5 px), it must show; early frames have little drift.
            if d.translation_mm > 1.0 {
                // Raw intensities: the light moves with the tip and falls
                // off as 1/r^2, and glints move with the view, so even the
                // true pose leaves an error (the label score uses local
                // ZNCC for that reason).
                assert!(
                    t < 0.75 * k,
                    "frame {index}: true pose error {t} not well below kinematic {k}"
                );
                assert!(
                    tg < 0.3 * kg,
                    "frame {index}: depth error true {tg} vs kinematic {kg}"
                );
            }
            assert!(
                t < 25.0,
                "frame {index}: photometric error {t} with the true pose"
            );
            assert!(tg < 0.5, "frame {index}: true-pose depth error {tg} mm");
            (true_photo, kin_photo, true_geo, kin_geo) =
                (true_photo + t, kin_photo + k, true_geo + tg, kin_geo + kg);
        }
        println!(
            "mean over frames: photometric true {:.2} kinematic {:.2}; depth true {:.3} kinematic {:.3} mm",
            true_photo / 5.0,
            kin_photo / 5.0,
            true_geo / 5.0,
            kin_geo / 5.0
        );
    }

    #[test]
    fn kinematic_poses_are_true_poses_with_the_recorded_drift() {
        let g = shared();
        let files = SequenceFiles::locate(&g.data.join(SEQ.rel_dir())).unwrap();
        let kinematic = files
            .frame_data
            .as_ref()
            .unwrap()
            .read_all_frame_data(160, 128)
            .unwrap();
        let truth = read_ground_truth_poses(&g.truth, SEQ).unwrap();
        let text = std::fs::read_to_string(truth_dir(&g.truth, SEQ).join(DRIFT_FILE)).unwrap();
        let drift: DriftFile = serde_json::from_str(&text).unwrap();
        for ((index, fd), d) in kinematic.iter().zip(&drift.frames) {
            assert_eq!(*index, d.frame);
            let e = rigid_from_rows(&d.kinematic_cam_from_true_cam).unwrap();
            let expected = e * truth[index];
            assert!(
                (fd.frame_from_kf.to_matrix4() - expected.to_matrix4())
                    .abs()
                    .max()
                    < 1e-9
            );
            assert!((d.translation_mm - e.translation().norm()).abs() < 1e-12);
        }
        // Timestamps advance at the frame rate (microseconds).
        assert_eq!(
            kinematic[1].1.timestamp_us - kinematic[0].1.timestamp_us,
            40_000
        );
    }

    #[test]
    fn magnitudes_are_in_the_stated_ranges_and_keyframe_is_no_video_frame() {
        let g = shared();
        let s = &g.summary.sequences[0];
        let cfg = tiny_config(7);
        assert!(
            (s.travel_mm - cfg.motion.travel_mm).abs() < 1e-6,
            "travel {}",
            s.travel_mm
        );
        assert!(
            (s.rotation_deg - cfg.motion.rotation_deg).abs() < 1e-6,
            "rotation {}",
            s.rotation_deg
        );
        assert!(
            s.max_drift_mm > 0.7 * cfg.drift.drift_mm && s.max_drift_mm < 1.3 * cfg.drift.drift_mm,
            "{s:?}"
        );
        assert!(
            s.max_drift_deg > 0.7 * cfg.drift.drift_deg
                && s.max_drift_deg < 1.3 * cfg.drift.drift_deg,
            "{s:?}"
        );
        assert!(s.depth_min_mm >= 40.0 && s.depth_max_mm <= 150.0, "{s:?}");
        assert!(s.depth_max_mm - s.depth_min_mm > 15.0, "{s:?}");
        assert!(
            s.keyframe_valid_fraction > 0.5 && s.keyframe_valid_fraction < 0.97,
            "{s:?}"
        );
        let files = SequenceFiles::locate(&g.data.join(SEQ.rel_dir())).unwrap();
        let kf = read_rgb_png(&files.left_image).unwrap();
        for (i, f) in video_frames(g, &files).iter().enumerate() {
            let mad = kf
                .data
                .iter()
                .zip(&f.data)
                .map(|(a, b)| (grey(*a) - grey(*b)).abs())
                .sum::<f64>()
                / kf.data.len() as f64;
            assert!(
                mad > 2.0,
                "keyframe image is (nearly) video frame {i}: {mad}"
            );
        }
        let kf_depth = read_depth_exr(&true_keyframe_depth_path(&g.truth, SEQ)).unwrap();
        assert!(kf_depth.data.iter().all(|&z| (40.0..=150.0).contains(&z)));
        // Keyframe depth has holes (NaN) but mostly valid points.
        let xyz = read_keyframe_depth(&files.left_depth).unwrap();
        let right = read_keyframe_depth(files.right_depth.as_ref().unwrap()).unwrap();
        let valid = |m: &XyzImage| {
            m.data.iter().filter(|p| xyz_is_valid(p)).count() as f64 / m.data.len() as f64
        };
        assert!((valid(&xyz) - s.keyframe_valid_fraction).abs() < 1e-9);
        assert!(
            valid(&right) > 0.4,
            "right keyframe depth valid {}",
            valid(&right)
        );
    }

    fn file_hashes(root: &Path) -> BTreeMap<String, blake3::Hash> {
        fn walk(dir: &Path, root: &Path, out: &mut BTreeMap<String, blake3::Hash>) {
            for e in std::fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(&p, root, out);
                } else {
                    let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                    out.insert(rel, blake3::hash(&std::fs::read(&p).unwrap()));
                }
            }
        }
        let mut out = BTreeMap::new();
        walk(root, root, &mut out);
        out
    }

    #[test]
    fn same_seed_gives_identical_files_and_another_seed_different_ones() {
        let a = shared();
        let b = generate_tiny(&tiny_config(7));
        let c = generate_tiny(&tiny_config(8));
        for (x, y) in [(&a.data, &b.data), (&a.truth, &b.truth)] {
            let (hx, hy) = (file_hashes(x), file_hashes(y));
            assert!(hx.len() >= 8, "{hx:?}");
            assert_eq!(hx, hy);
        }
        let (ha, hc) = (file_hashes(&a.data), file_hashes(&c.data));
        assert_eq!(ha.keys().collect::<Vec<_>>(), hc.keys().collect::<Vec<_>>());
        for (name, h) in &ha {
            // Only the calibration is seed-independent (it is the dataset's).
            if !name.ends_with("endoscope_calibration.yaml") {
                assert_ne!(*h, hc[name], "{name} does not depend on the seed");
            }
        }
    }

    #[test]
    fn unpacked_layout_has_directories_and_two_calibrations() {
        let cfg = SynthConfig {
            datasets: vec![6, 1],
            frames: 2,
            scale: 0.0625,
            unpacked: true,
            ..tiny_config(3)
        };
        let g = generate_tiny(&cfg);
        let seqs: Vec<SequenceId> = g.summary.sequences.iter().map(|s| s.sequence).collect();
        assert_eq!(seqs, vec![SequenceId::new(1, 1), SequenceId::new(6, 1)]);
        let data = g.data.join("dataset_1/keyframe_1/data");
        assert!(data.join("frame_data/frame_data000001.json").is_file());
        assert!(data.join("scene_points/scene_points000001.tiff").is_file());
        assert!(!data.join("frame_data.tar.gz").exists() && !data.join(".frames").exists());
        let k1 = read_calibration(
            &g.data
                .join("dataset_1/keyframe_1/endoscope_calibration.yaml"),
            80,
            64,
        )
        .unwrap();
        let k6 = read_calibration(
            &g.data
                .join("dataset_6/keyframe_1/endoscope_calibration.yaml"),
            80,
            64,
        )
        .unwrap();
        assert_ne!(k1.left.fx, k6.left.fx);
        assert!((k1.left.fx - 1035.30811 * 0.0625).abs() < 1e-9);
        // Nothing is left behind beside the root.
        let names: Vec<_> = std::fs::read_dir(g.data.parent().unwrap())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
    }

    #[test]
    fn bad_configs_and_occupied_roots_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().join("d");
        let err = |cfg: SynthConfig| generate(&cfg, &d).unwrap_err().to_string();
        assert!(
            err(SynthConfig {
                datasets: vec![12],
                ..tiny_config(1)
            })
            .contains("not 12")
        );
        assert!(
            err(SynthConfig {
                datasets: vec![1, 1],
                ..tiny_config(1)
            })
            .contains("twice")
        );
        assert!(
            err(SynthConfig {
                frames: 1,
                ..tiny_config(1)
            })
            .contains("at least 2 frames")
        );
        assert!(
            err(SynthConfig {
                scale: 0.0,
                ..tiny_config(1)
            })
            .contains("scale")
        );
        create_dir(&d).unwrap();
        std::fs::write(d.join("x"), "").unwrap();
        assert!(err(tiny_config(1)).contains("not an empty directory"));
    }

    #[test]
    fn cases_must_name_generated_sequences_and_are_left_out_of_json_when_empty() {
        let dir = tempfile::tempdir().unwrap();
        for key in [
            "dataset_8/keyframe_2",
            "dataset_9/keyframe_1",
            "8_1",
            "keyframe_1",
        ] {
            let cfg = SynthConfig {
                cases: [(key.to_string(), HardCase::Textureless)].into(),
                ..tiny_config(1)
            };
            let err = generate(&cfg, &dir.path().join("d"))
                .unwrap_err()
                .to_string();
            assert!(
                err.contains(&format!("'{key}'")) && err.contains("dataset_8/keyframe_1"),
                "{err}"
            );
        }
        // The default config's JSON is what it was before cases existed.
        let json = serde_json::to_string(&SynthConfig::default()).unwrap();
        assert!(!json.contains("cases"), "{json}");
        let with: SynthConfig =
            toml::from_str("[cases]\n\"dataset_1/keyframe_2\" = \"textureless\"\n").unwrap();
        assert_eq!(
            with.case_of(SequenceId::new(1, 2)),
            Some(HardCase::Textureless)
        );
        assert_eq!(with.case_of(SequenceId::new(1, 1)), None);
        let bad = toml::from_str::<SynthConfig>("[cases]\n\"dataset_1/keyframe_2\" = \"glossy\"\n");
        assert!(bad.is_err());
    }

    /// `--breathing`: the true depth follows the bulge (by up to its
    /// amplitude, differently per frame); the keyframe scan is of the tissue
    /// at the keyframe's moment; off by default, and left out of the JSON then.
    #[test]
    fn breathing_moves_the_true_depth_by_its_amplitude_and_is_off_by_default() {
        let amplitude = 0.5;
        let cfg = SynthConfig {
            // Half a breath over the 5 frames (0.16 s), so heights differ.
            breathing: Some(Breathing {
                amplitude_mm: amplitude,
                period_s: 0.32,
            }),
            ..tiny_config(7)
        };
        let rigid = shared();
        let moving = generate_tiny(&cfg);
        let mut largest = Vec::new();
        for k in 0..5 {
            let path = |g: &Generated| true_depth_path(&g.truth, SEQ, FrameIndex(k));
            let (a, b) = (
                read_depth_exr(&path(rigid)).unwrap(),
                read_depth_exr(&path(&moving)).unwrap(),
            );
            let mut moved: Vec<f64> = (a.data.iter().zip(&b.data))
                .filter(|(x, y)| **x > 0.0 && **y > 0.0)
                .map(|(x, y)| (y - x).abs() as f64)
                .collect();
            moved.sort_by(f64::total_cmp);
            // A z shift moves the depth of a view at incidence theta by about
            // shift / cos(theta), and without bound at fold walls and
            // silhouettes: the 99th percentile stays within 1.3x.
            let moved = moved[moved.len() * 99 / 100];
            assert!(moved <= 1.3 * amplitude, "frame {k}: moved {moved} mm");
            largest.push(moved);
        }
        let (lo, hi) = largest
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &m| (l.min(m), h.max(m)));
        assert!(hi > 0.5 * amplitude, "the tissue hardly moved: {largest:?}");
        assert!(
            hi - lo > 0.1 * amplitude,
            "every frame moved alike: {largest:?}"
        );
        let json = serde_json::to_string(&SynthConfig::default()).unwrap();
        assert!(!json.contains("breathing"), "{json}");
        let text = serde_json::to_string(&cfg).unwrap();
        assert_eq!(serde_json::from_str::<SynthConfig>(&text).unwrap(), cfg);
        let bad = SynthConfig {
            breathing: Some(Breathing::with_amplitude(f64::NAN)),
            ..tiny_config(7)
        };
        let err = generate(&bad, &tempfile::tempdir().unwrap().path().join("d")).unwrap_err();
        assert!(err.to_string().contains("breathing amplitude"), "{err}");
    }

    #[test]
    fn config_round_trips_through_toml_with_defaults() {
        let cfg: SynthConfig = toml::from_str("seed = 5\nframes = 8\n[drift]\ndrift_mm = 2.0\ndrift_deg = 0.5\njitter_mm = 0.0\njitter_deg = 0.0\n").unwrap();
        assert_eq!(cfg.seed, 5);
        assert_eq!(cfg.frames, 8);
        assert_eq!(cfg.datasets, vec![1, 6]);
        assert_eq!(cfg.drift.drift_mm, 2.0);
        assert!(toml::from_str::<SynthConfig>("sed = 5").is_err());
    }
}
