//! One synthetic sequence rendered and written ([`generate_sequence`]): its
//! rig and scene from the config's seed, the keyframe with its
//! structured-light depth, every video frame with its true and kinematic
//! pose, the stacked video and the archives, and the ground truth beside
//! them, in the layouts [`super`]'s doc gives.

use std::path::Path;

use anyhow::{Context, bail};
use rayon::prelude::*;

use super::cases::HardCase;
use super::render::{RayCamera, Shading, View};
use super::rng::{SplitMix64, derive};
use super::scene::Scene;
use super::trajectory::MotionConfig;
use super::{
    Breathing, DEPTH_DIR, DRIFT_FILE, DriftFile, FrameDrift, FramePose, POSES_FILE, PosesFile,
    SequenceSummary, SynthConfig, create_dir, heave_at, rows, true_depth_path,
    true_keyframe_depth_path, truth_dir, write_json,
};
use super::{archive, render, scene, splat, structured_light, trajectory};
use crate::domain::core::geometry::{Rigid3, StereoCalibration, camera_centre};
use crate::domain::core::types::{DepthMap, FrameIndex, Grid, RgbImage, SequenceId, XyzImage};
use crate::domain::dataset::scared::{
    FrameData, PerFrameKind, write_frame_data, write_scene_points_stacked,
};
use crate::domain::formats::opencv_yaml::write_calibration;
use crate::domain::formats::rasters::{write_depth_exr, write_rgb_png, write_xyz_tiff};
use crate::domain::frames::video::{encode_stacked_video, frame_png_path};

/// RNG stream purposes, mixed into the seed with the sequence id.
const STREAM_SCENE: u64 = 1;
const STREAM_TRAJECTORY: u64 = 2;
const STREAM_DRIFT: u64 = 3;
const STREAM_HOLES: u64 = 4;
const STREAM_NOISE: u64 = 5;
/// A hard case's own randomness (see [`cases`]).
const STREAM_CASE: u64 = 6;
/// Where the breathing bulge sits and its phase.
const STREAM_BREATHING: u64 = 7;
/// The keyframe's slot in the noise stream (frames use their index).
pub(super) const KEYFRAME_SLOT: u64 = u64::MAX;

/// Microsecond timestamp of frame 0 of `seq` (SCARED's clock is Unix time).
fn first_timestamp_us(seq: SequenceId) -> i64 {
    1_566_350_071_557_156 + (seq.dataset as i64 * 10 + seq.keyframe as i64) * 3_600_000_000
}

/// The rig of one dataset: left and right camera models.
pub(super) struct Rig {
    /// The rig the images, scans and truth are rendered with.
    calibration: StereoCalibration,
    /// The calibration written into the sequence's files: `calibration`,
    /// except for the `bad_calibration` case ([`HardCase::written_calibration`]).
    written: StereoCalibration,
    left: RayCamera,
    right: RayCamera,
}

impl Rig {
    fn new(calibration: StereoCalibration) -> Self {
        Rig {
            left: RayCamera::new(calibration.left, calibration.left_distortion),
            right: RayCamera::new(calibration.right, calibration.right_distortion),
            written: calibration,
            calibration,
        }
    }

    /// Renders both eyes with the left camera at `cam_from_world`, lit from
    /// the endoscope tip (midway between the two camera centres).
    pub(super) fn render(
        &self,
        scene: &Scene,
        cam_from_world: &Rigid3,
        noise_key: u64,
        noise_sigma: f64,
    ) -> [View; 2] {
        let right_from_world = self.calibration.right_from_left * *cam_from_world;
        let light = 0.5 * (camera_centre(cam_from_world) + camera_centre(&right_from_world));
        let shading = |eye: u64| Shading {
            light,
            noise_key: derive(noise_key, &[eye]),
            noise_sigma,
        };
        let (l, r) = rayon::join(
            || render::render(scene, &self.left, cam_from_world, &shading(0)),
            || render::render(scene, &self.right, &right_from_world, &shading(1)),
        );
        [l, r]
    }

    /// Both eyes exposed over the left-camera poses `poses` (a moving
    /// camera during one exposure), the light moving with the tip: the mean
    /// of the sub-frame radiances, then the sensor's noise once. Depth and
    /// incidence are those of the middle pose, the frame's own.
    fn render_exposure(
        &self,
        scene: &Scene,
        poses: &[Rigid3],
        noise_key: u64,
        noise_sigma: f64,
    ) -> [View; 2] {
        let eye = |e: usize, cam_from_world: &Rigid3| {
            let right_from_world = self.calibration.right_from_left * *cam_from_world;
            let light = 0.5 * (camera_centre(cam_from_world) + camera_centre(&right_from_world));
            let shading = Shading {
                light,
                noise_key: derive(noise_key, &[e as u64]),
                noise_sigma,
            };
            let (camera, pose) = match e {
                0 => (&self.left, *cam_from_world),
                _ => (&self.right, right_from_world),
            };
            (
                render::render_radiance(scene, camera, &pose, &shading),
                shading,
            )
        };
        let mid = poses.len() / 2;
        let view = |e: usize| {
            let (mut centre, shading) = eye(e, &poses[mid]);
            let mut sum = centre.rgb.clone();
            for (_, p) in poses.iter().enumerate().filter(|(j, _)| *j != mid) {
                for (acc, c) in sum.iter_mut().zip(&eye(e, p).0.rgb) {
                    (0..3).for_each(|k| acc[k] += c[k]);
                }
            }
            let n = poses.len() as f64;
            centre.rgb = sum.iter().map(|c| c.map(|x| x / n)).collect();
            View {
                rgb: render::expose(
                    &centre.rgb,
                    centre.depth.width,
                    centre.depth.height,
                    &shading,
                ),
                depth: centre.depth,
                cos_incidence: centre.cos_incidence,
            }
        };
        let (l, r) = rayon::join(|| view(0), || view(1));
        [l, r]
    }
}

fn stacked(left: &RgbImage, right: &RgbImage) -> RgbImage {
    let data = left.data.iter().chain(&right.data).copied().collect();
    Grid::from_vec(left.width, left.height + right.height, data)
}

fn depth_range(d: &DepthMap) -> (f32, f32) {
    d.data
        .iter()
        .filter(|&&z| z > 0.0)
        .fold((f32::MAX, f32::MIN), |(lo, hi), &z| (lo.min(z), hi.max(z)))
}

/// What one frame contributes to the summary.
struct FrameResult {
    depth: (f32, f32),
    drift: FrameDrift,
}

/// What a sequence is rendered from: its rig, tissue and camera path, with
/// its hard case applied.
pub(super) struct SequenceSetup {
    pub(super) rig: Rig,
    case: Option<HardCase>,
    /// The camera motion after the case (`cfg.motion` without one).
    pub(super) motion: MotionConfig,
    /// The tissue at rest ([`Self::scene_at`] gives it at a moment).
    pub(super) scene: Scene,
    pub(super) traj: trajectory::Trajectory,
    /// The breathing's phase (radians), when it breathes.
    phase: f64,
}

/// The tissue of `scene` at `t_s` seconds after the keyframe: itself when
/// the config has no breathing.
fn scene_at(cfg: &SynthConfig, scene: &Scene, phase: f64, t_s: f64) -> Scene {
    match &cfg.breathing {
        Some(b) => scene.at_heave(heave_at(b, phase, t_s)),
        None => scene.clone(),
    }
}

/// The RNG stream of `purpose` for `seq`.
fn stream(cfg: &SynthConfig, seq: SequenceId, purpose: u64) -> SplitMix64 {
    SplitMix64::new(derive(
        cfg.seed,
        &[seq.dataset as u64, seq.keyframe as u64, purpose],
    ))
}

/// The sensor-noise key of image `slot` (a frame index or [`KEYFRAME_SLOT`]) of `seq`.
pub(super) fn noise_key(cfg: &SynthConfig, seq: SequenceId, slot: u64) -> u64 {
    derive(
        cfg.seed,
        &[seq.dataset as u64, seq.keyframe as u64, STREAM_NOISE, slot],
    )
}

pub(super) fn sequence_setup(cfg: &SynthConfig, seq: SequenceId) -> anyhow::Result<SequenceSetup> {
    let mut rig = Rig::new(cfg.calibration(seq.dataset)?);
    let case = cfg.case_of(seq);
    if let Some(c) = case {
        // Its own derivation of the case's stream: `prepare` draws from the
        // case stream too, and the two must not shift each other.
        let mut rng = SplitMix64::new(derive(
            cfg.seed,
            &[seq.dataset as u64, seq.keyframe as u64, STREAM_CASE, 1],
        ));
        rig.written = c.written_calibration(&rig.calibration, &mut rng);
    }
    let motion = case.map_or_else(|| cfg.motion.clone(), |c| c.motion(&cfg.motion));
    let mut scene = Scene::random(&mut stream(cfg, seq, STREAM_SCENE));
    let mut traj = trajectory::random_trajectory(
        &mut stream(cfg, seq, STREAM_TRAJECTORY),
        cfg.frames,
        &motion,
    );
    if let Some(c) = case {
        c.prepare(&mut scene, &mut traj, &mut stream(cfg, seq, STREAM_CASE));
    }
    let mut phase = 0.0;
    if cfg.breathing.is_some() {
        // Near where the keyframe looks: its camera centre's xy (the tissue
        // lies along +z), within a few millimetres.
        let mut rng = stream(cfg, seq, STREAM_BREATHING);
        let c = camera_centre(&traj.keyframe_cam_from_world);
        scene.bulge = Some(scene::Bulge {
            centre: nalgebra::Vector2::new(c.x + rng.range(-8.0, 8.0), c.y + rng.range(-8.0, 8.0)),
            sigma_mm: Breathing::SIGMA_MM,
            heave_mm: 0.0,
        });
        phase = rng.range(0.0, std::f64::consts::TAU);
    }
    Ok(SequenceSetup {
        rig,
        case,
        motion,
        scene,
        traj,
        phase,
    })
}

/// The keyframe of `seq`: its rendered pair and structured-light depth
/// (left, right), written with the calibration into its sequence dir below
/// `data_root`; its true depth into the ground truth.
fn write_keyframe(
    cfg: &SynthConfig,
    seq: SequenceId,
    rig: &Rig,
    scene: &Scene,
    kf: &Rigid3,
    data_root: &Path,
) -> anyhow::Result<([View; 2], [XyzImage; 2])> {
    let seq_dir = data_root.join(seq.rel_dir());
    let kf_views = rig.render(
        scene,
        kf,
        noise_key(cfg, seq, KEYFRAME_SLOT),
        cfg.noise_sigma,
    );
    let [kf_left, kf_right] = structured_light::keyframe_depth(
        scene,
        [&rig.left, &rig.right],
        [&kf_views[0], &kf_views[1]],
        kf,
        &rig.calibration.right_from_left,
        &cfg.scan_error,
        &mut stream(cfg, seq, STREAM_HOLES),
    );
    write_calibration(&seq_dir.join("endoscope_calibration.yaml"), &rig.written)?;
    write_rgb_png(&seq_dir.join("Left_Image.png"), &kf_views[0].rgb)?;
    write_rgb_png(&seq_dir.join("Right_Image.png"), &kf_views[1].rgb)?;
    write_xyz_tiff(&seq_dir.join("left_depth_map.tiff"), &kf_left)?;
    write_xyz_tiff(&seq_dir.join("right_depth_map.tiff"), &kf_right)?;
    write_depth_exr(
        &true_keyframe_depth_path(data_root, seq),
        &kf_views[0].depth,
    )?;
    Ok((kf_views, [kf_left, kf_right]))
}

/// Encodes the extracted frames in `frames_dir` into `video` (removing
/// them) and, unless `cfg.unpacked`, packs each per-frame dir into a tar.gz.
fn encode_and_pack(
    cfg: &SynthConfig,
    frames_dir: &Path,
    video: &Path,
    per_frame: [&Path; 2],
) -> anyhow::Result<()> {
    let mut encode = encode_stacked_video(frames_dir, video, cfg.fps);
    let out = encode
        .output()
        .with_context(|| format!("cannot run {encode:?}"))?;
    if !out.status.success() {
        bail!(
            "{encode:?} failed: {}",
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    std::fs::remove_dir_all(frames_dir)
        .with_context(|| format!("cannot remove {}", frames_dir.display()))?;
    if !cfg.unpacked {
        for dir in per_frame {
            archive::write_tar_gz(dir, &dir.with_extension("tar.gz"))?;
            std::fs::remove_dir_all(dir)
                .with_context(|| format!("cannot remove {}", dir.display()))?;
        }
    }
    Ok(())
}

/// The true poses file of a trajectory.
fn true_poses(traj: &trajectory::Trajectory) -> PosesFile {
    PosesFile {
        keyframe: rows(&traj.keyframe_cam_from_world),
        frames: traj
            .frames_cam_from_world
            .iter()
            .enumerate()
            .map(|(i, c)| FramePose {
                frame: FrameIndex(i as u32),
                cam_from_world: rows(c),
            })
            .collect(),
    }
}

/// The largest kinematic drift over `frames`: (translation mm, rotation deg).
fn max_drift(frames: &[FrameResult]) -> (f64, f64) {
    frames.iter().fold((0.0, 0.0), |(mm, deg), f| {
        (
            f64::max(mm, f.drift.translation_mm),
            f64::max(deg, f.drift.rotation_deg),
        )
    })
}

/// Video frame `i`'s stereo views: one render at its true pose, or (the
/// blur case) the mean of the exposure's sub-frames along the sweep.
fn render_frame(
    cfg: &SynthConfig,
    seq: SequenceId,
    (rig, case, motion, scene, traj): (
        &Rig,
        Option<HardCase>,
        &MotionConfig,
        &Scene,
        &trajectory::Trajectory,
    ),
    i: u32,
    noise_key: u64,
) -> anyhow::Result<[View; 2]> {
    let truth = traj.frames_cam_from_world[i as usize];
    Ok(match case {
        Some(c @ HardCase::Blur) => {
            let times = c.exposure_times(i, cfg.frames, motion, seq.dataset, cfg.scale)?;
            // The middle sub-frame is the frame itself, exactly.
            let mid = times.len() / 2;
            let poses: Vec<Rigid3> = (times.iter().enumerate())
                .map(|(j, &t)| if j == mid { truth } else { traj.sweep.at(t) })
                .collect();
            rig.render_exposure(scene, &poses, noise_key, cfg.noise_sigma)
        }
        _ => rig.render(scene, &truth, noise_key, cfg.noise_sigma),
    })
}

pub(super) fn generate_sequence(
    cfg: &SynthConfig,
    seq: SequenceId,
    data_root: &Path,
) -> anyhow::Result<SequenceSummary> {
    let gt_root = data_root;
    let (seq_dir, gt_dir) = (data_root.join(seq.rel_dir()), truth_dir(data_root, seq));
    let SequenceSetup {
        rig,
        case,
        motion,
        scene,
        traj,
        phase,
    } = sequence_setup(cfg, seq)?;
    let stream = |purpose: u64| stream(cfg, seq, purpose);
    let noise_key = |slot: u64| noise_key(cfg, seq, slot);
    let errors = trajectory::kinematic_errors(&mut stream(STREAM_DRIFT), cfg.frames, &cfg.drift);
    let data_dir = seq_dir.join("data");
    let [fd_dir, sp_dir, frames_dir] =
        ["frame_data", "scene_points", ".frames"].map(|d| data_dir.join(d));
    for d in [&fd_dir, &sp_dir, &frames_dir, &gt_dir.join(DEPTH_DIR)] {
        create_dir(d)?;
    }

    let kf = traj.keyframe_cam_from_world;
    let kf_scene = scene_at(cfg, &scene, phase, 0.0);
    let (kf_views, [kf_left, kf_right]) =
        write_keyframe(cfg, seq, &rig, &kf_scene, &kf, data_root)?;
    let valid = kf_left.data.iter().filter(|p| p[2].is_finite()).count();

    // The video frames.
    let right_from_left = rig.calibration.right_from_left;
    let left_from_right = right_from_left.inverse();
    let t0 = first_timestamp_us(seq);
    let frames: Vec<FrameResult> = (0..cfg.frames)
        .into_par_iter()
        .map(|i| -> anyhow::Result<FrameResult> {
            let index = FrameIndex(i);
            let truth = traj.frames_cam_from_world[i as usize];
            // The blur case's sub-frames share their frame's moment.
            let scene = scene_at(cfg, &scene, phase, i as f64 / cfg.fps as f64);
            let setup = (&rig, case, &motion, &scene, &traj);
            let views = render_frame(cfg, seq, setup, i, noise_key(i as u64))?;
            write_rgb_png(
                &frame_png_path(&frames_dir, index),
                &stacked(&views[0].rgb, &views[1].rgb),
            )?;
            write_depth_exr(&true_depth_path(gt_root, seq, index), &views[0].depth)?;
            let error = errors[i as usize];
            let kinematic_frame_from_kf = error * truth * kf.inverse();
            let fd = FrameData {
                calibration: rig.written,
                frame_from_kf: kinematic_frame_from_kf,
                timestamp_us: t0 + (i as i64 * 1_000_000) / cfg.fps as i64,
            };
            write_frame_data(&fd_dir.join(PerFrameKind::FrameData.file_name(index)), &fd)?;
            let left_points: XyzImage = splat::splat(&kf_left, &kinematic_frame_from_kf, &rig.left);
            let right_points = splat::splat(
                &kf_right,
                &(right_from_left * kinematic_frame_from_kf * left_from_right),
                &rig.right,
            );
            write_scene_points_stacked(
                &sp_dir.join(PerFrameKind::ScenePoints.file_name(index)),
                &left_points,
                &right_points,
            )?;
            Ok(FrameResult {
                depth: depth_range(&views[0].depth),
                drift: FrameDrift {
                    frame: index,
                    kinematic_cam_from_true_cam: rows(&error),
                    translation_mm: error.translation().norm(),
                    rotation_deg: error.angle_deg(),
                },
            })
        })
        .collect::<anyhow::Result<_>>()?;

    encode_and_pack(
        cfg,
        &frames_dir,
        &data_dir.join("rgb.mp4"),
        [&fd_dir, &sp_dir],
    )?;
    write_json(&gt_dir.join(POSES_FILE), &true_poses(&traj))?;
    let (lo, hi) = (frames.iter()).fold(depth_range(&kf_views[0].depth), |(lo, hi), f| {
        (lo.min(f.depth.0), hi.max(f.depth.1))
    });
    let (max_drift_mm, max_drift_deg) = max_drift(&frames);
    write_json(
        &gt_dir.join(DRIFT_FILE),
        &DriftFile {
            frames: frames.into_iter().map(|f| f.drift).collect(),
        },
    )?;
    crate::domain::dataset::truth::write_binding(&seq_dir, seq)?;
    let (first, last) = (
        traj.frames_cam_from_world[0],
        traj.frames_cam_from_world[cfg.frames as usize - 1],
    );
    Ok(SequenceSummary {
        sequence: seq,
        frames: cfg.frames,
        width: rig.calibration.left.width,
        height: rig.calibration.left.height,
        depth_min_mm: lo,
        depth_max_mm: hi,
        keyframe_valid_fraction: valid as f64 / kf_left.data.len() as f64,
        travel_mm: (camera_centre(&last) - camera_centre(&first)).norm(),
        rotation_deg: (last * first.inverse()).angle_deg(),
        max_drift_mm,
        max_drift_deg,
        case,
    })
}
