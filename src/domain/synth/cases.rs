//! Hard cases: per-sequence options that make a synthetic sequence fail the
//! way real endoscopic structure-from-motion fails.
//!
//! SCARED has sequences that plain COLMAP cannot register, or registers
//! wrongly (the SCARED-C paper co-registered only 11 of 88 frames of dataset
//! 2 keyframe 1). A tool that decides whether to publish a sequence's labels
//! has to be tested on such sequences with known truth, so `synth` can turn
//! any generated sequence into one of these cases (`SynthConfig::cases`,
//! `scaredc synth --case dataset_N/keyframe_M=CASE`). The sequence keeps
//! its random streams (tissue, trajectory, drift, holes, noise), file layout
//! and ground truth; a case changes only what it says below, and only in the
//! sequence it is given to.
//!
//! | case | what changes | what it mimics |
//! |---|---|---|
//! | `textureless` | uniform tissue colour (the texture's mean), matte: smooth shading, fold lines and sensor noise only | fluid or smoke in front of the lens, or the tip close to uniform mucosa; SIFT finds a handful of features that match nothing, COLMAP must fail ("No images with matches") and the sequence must be refused |
//! | `short_sweep` | camera travel 8 mm (rotation at most 1.5 degrees), pulled back so the tissue is about 100 mm away | a nearly parked endoscope: a tiny baseline against the depth, weak triangulation; with sequential matching the mapper often finds no initial pair, and a model found with fixed intrinsics can be distorted |
//! | `low_texture` | texture contrast around its mean colour scaled to 15 % | pale, poorly vascularised tissue or a washed-out image: few, weak SIFT features, registrable at best with difficulty |
//! | `specular` | broad wet areas under a strong, sharp highlight (Blinn-Phong exponent 300) from the light at the endoscope tip | glare on wet mucosa: saturated blobs that move over the tissue with the light, so they make features and matches that are not on the tissue |
//! | `blur` | motion 2.5 times faster, each frame the mean of sub-frame renders over a full-frame exposure (noise added once) | fast endoscope motion under a long auto-exposure: blur of about 12 px per frame at 320x256 (dataset 6), blurred corners, poorer localisation; the keyframe is parked, so it stays sharp |
//! | `occluder` | an instrument shaft (a 5-8 mm capsule, dark grey) held still halfway between the camera and the tissue, entering from the image border to near the centre | a surgical instrument in view: a depth edge of about 40 mm, in the true depth and in the keyframe's structured-light depth too, whose parallax and occlusions punish misalignment |
//! | `bad_calibration` | the calibration written into `endoscope_calibration.yaml` and every `frame_data` has R rotated by 1 degree about a random axis (the case's stream) and (0.8, 0.35, -0.2) mm added to T; the images, scan and truth are rendered with the true rig | a public dataset-4 calibration, about 1 degree and 1 mm off the others (baseline (-3.32, 0.34, -0.22) mm against about (-4.2, 0, 0)): rectified rows off by pixels, stereo depth off by percent; the calibration check (issue 24) must flag it |

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use super::calibrations::scared_calibration;
use super::render::cast;
use super::rng::SplitMix64;
use super::scene::{Albedo, Appearance, Gloss, Instrument, Scene};
use super::trajectory::{MotionConfig, Trajectory};
use crate::domain::core::geometry::{Rigid3, StereoCalibration, camera_centre};

/// A failure mode of endoscopic SfM that a synthetic sequence can be given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HardCase {
    /// No usable texture: uniform albedo and no glints, only shading and noise.
    Textureless,
    /// At most 10 mm of camera travel at about 100 mm depth.
    ShortSweep,
    /// Texture contrast reduced to [`LOW_TEXTURE_CONTRAST`].
    LowTexture,
    /// Saturating glare that moves with the light.
    Specular,
    /// Fast motion with motion blur.
    Blur,
    /// An instrument shaft in front of the tissue.
    Occluder,
    /// The written calibration's R and T off the rig's, as dataset 4's.
    BadCalibration,
}

/// `short_sweep`: camera travel (mm) and the largest rotation (degrees).
pub(super) const SHORT_SWEEP_TRAVEL_MM: f64 = 8.0;
pub(super) const SHORT_SWEEP_MAX_ROTATION_DEG: f64 = 1.5;
/// `short_sweep`: depth of the tissue on the middle frame's optical axis (mm).
pub(super) const SHORT_SWEEP_STANDOFF_MM: f64 = 100.0;
/// `low_texture`: what is left of the texture's contrast.
pub const LOW_TEXTURE_CONTRAST: f32 = 0.15;
/// `blur`: how much faster the camera moves than configured.
pub(super) const BLUR_SPEEDUP: f64 = 2.5;
/// `blur`: exposure time as a fraction of the frame interval.
pub(super) const BLUR_EXPOSURE: f64 = 1.0;
/// `blur`: sub-frame renders are at most this far apart in the image (px),
/// so the blur is smooth rather than a few ghost copies.
const BLUR_SUBFRAME_PX: f64 = 1.0;
const BLUR_MAX_SUBFRAMES: usize = 41;
/// `occluder`: the shaft's tip sits at this fraction of the tissue depth.
const OCCLUDER_DEPTH_FRACTION: f64 = 0.5;
/// `occluder`: the shaft rises towards the camera by this angle (degrees),
/// as an instrument entering through a trocar beside the endoscope does.
const OCCLUDER_TILT_DEG: f64 = 15.0;
const OCCLUDER_LENGTH_MM: f64 = 120.0;
/// `bad_calibration`: the written R's error (degrees) and T's (mm).
pub const BAD_CALIBRATION_ROTATION_DEG: f64 = 1.0;
pub const BAD_CALIBRATION_TRANSLATION_MM: [f64; 3] = [0.8, 0.35, -0.2];

impl HardCase {
    /// Every case, in documentation order.
    pub const ALL: [HardCase; 7] = [
        HardCase::Textureless,
        HardCase::ShortSweep,
        HardCase::LowTexture,
        HardCase::Specular,
        HardCase::Blur,
        HardCase::Occluder,
        HardCase::BadCalibration,
    ];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            HardCase::Textureless => "textureless",
            HardCase::ShortSweep => "short_sweep",
            HardCase::LowTexture => "low_texture",
            HardCase::Specular => "specular",
            HardCase::Blur => "blur",
            HardCase::Occluder => "occluder",
            HardCase::BadCalibration => "bad_calibration",
        }
    }

    /// How the tissue looks in this case.
    pub fn appearance(self) -> Appearance {
        match self {
            // Matte too: glints are texture (SIFT finds blobs on them, and
            // they match between neighbouring frames), so a sequence meant
            // to have none must not have them.
            HardCase::Textureless => Appearance {
                albedo: Albedo::Contrast(0.0),
                gloss: Gloss::Matte,
            },
            HardCase::LowTexture => Appearance {
                albedo: Albedo::Contrast(LOW_TEXTURE_CONTRAST),
                gloss: Gloss::WetPatches,
            },
            HardCase::Specular => Appearance {
                albedo: Albedo::Texture,
                gloss: Gloss::Glare,
            },
            HardCase::ShortSweep
            | HardCase::Blur
            | HardCase::Occluder
            | HardCase::BadCalibration => Appearance::default(),
        }
    }

    /// The camera motion of this case, given the configured one.
    pub fn motion(self, configured: &MotionConfig) -> MotionConfig {
        match self {
            HardCase::ShortSweep => MotionConfig {
                travel_mm: SHORT_SWEEP_TRAVEL_MM,
                rotation_deg: configured.rotation_deg.min(SHORT_SWEEP_MAX_ROTATION_DEG),
            },
            HardCase::Blur => MotionConfig {
                travel_mm: configured.travel_mm * BLUR_SPEEDUP,
                rotation_deg: configured.rotation_deg * BLUR_SPEEDUP,
            },
            _ => configured.clone(),
        }
    }

    /// Applies the case to a sequence's scene and trajectory, before any
    /// rendering. `rng` is the case's own stream, so the other streams
    /// (and the other sequences) are untouched.
    pub(super) fn prepare(self, scene: &mut Scene, traj: &mut Trajectory, rng: &mut SplitMix64) {
        scene.appearance = self.appearance();
        match self {
            HardCase::ShortSweep => {
                // Pull the whole sweep back along the middle view's axis
                // until the tissue there is at the stand-off depth.
                let (centre, axis) = view_axis(traj);
                if let Some(depth) = tissue_depth(scene, &centre, &axis) {
                    traj.shift(-axis * (SHORT_SWEEP_STANDOFF_MM - depth));
                }
            }
            HardCase::Occluder => scene.instrument = place_instrument(scene, traj, rng),
            _ => {}
        }
    }

    /// The calibration written into the sequence's files for a rig `rig`:
    /// the rig's own, or for `bad_calibration` R rotated by
    /// [`BAD_CALIBRATION_ROTATION_DEG`] about a random axis drawn from `rng`
    /// (R' = R_delta R) and [`BAD_CALIBRATION_TRANSLATION_MM`] added to T.
    pub fn written_calibration(
        self,
        rig: &StereoCalibration,
        rng: &mut SplitMix64,
    ) -> StereoCalibration {
        if self != HardCase::BadCalibration {
            return *rig;
        }
        let axis = nalgebra::Unit::new_normalize(rng.unit_vector());
        let delta =
            UnitQuaternion::from_axis_angle(&axis, BAD_CALIBRATION_ROTATION_DEG.to_radians());
        let r = &rig.right_from_left;
        StereoCalibration {
            right_from_left: Rigid3::from_rotation_translation(
                delta * r.0.rotation,
                r.translation() + Vector3::from(BAD_CALIBRATION_TRANSLATION_MM),
            ),
            ..*rig
        }
    }

    /// Sequence times (0 = first frame, 1 = last) of the sub-frame renders
    /// averaged into frame `index` of `frames`, the frame's own time in the
    /// middle; a single time for every case but `blur`. `dataset` gives the
    /// focal length that turns the motion into image blur.
    pub fn exposure_times(
        self,
        index: u32,
        frames: u32,
        motion: &MotionConfig,
        dataset: u32,
        scale: f64,
    ) -> anyhow::Result<Vec<f64>> {
        let step = 1.0 / (frames - 1) as f64;
        let at = index as f64 * step;
        if self != HardCase::Blur {
            return Ok(vec![at]);
        }
        // Image motion during the exposure: translation at the typical
        // 85 mm working distance plus rotation, in pixels of this size.
        let fx = scared_calibration(dataset)?.scaled(scale).left.fx;
        let mm = motion.travel_mm * step * BLUR_EXPOSURE;
        let rad = (motion.rotation_deg * step * BLUR_EXPOSURE).to_radians();
        let px = fx * (mm / 85.0 + rad);
        let n = ((px / BLUR_SUBFRAME_PX).ceil() as usize).clamp(3, BLUR_MAX_SUBFRAMES) | 1;
        let half = (n / 2) as f64;
        Ok((0..n)
            .map(|j| at + step * BLUR_EXPOSURE * 0.5 * (j as f64 - half) / half)
            .collect())
    }
}

/// Centre and unit optical axis (world frame) of the middle of the sweep.
fn view_axis(traj: &Trajectory) -> (Vector3<f64>, Vector3<f64>) {
    let mid = traj.sweep.at(0.5);
    let axis = mid.inverse().rotation_matrix() * Vector3::z();
    (camera_centre(&mid), axis)
}

/// Distance along a unit `axis` from `centre` to the tissue.
fn tissue_depth(scene: &Scene, centre: &Vector3<f64>, axis: &Vector3<f64>) -> Option<f64> {
    cast(scene, centre, axis).map(|h| h.t)
}

/// An instrument shaft seen by the whole sweep: its rounded tip near the
/// middle view's optical axis, halfway to the tissue, the shaft leaving the
/// image towards a random side and rising towards the camera.
fn place_instrument(scene: &Scene, traj: &Trajectory, rng: &mut SplitMix64) -> Option<Instrument> {
    let (centre, axis) = view_axis(traj);
    let depth = tissue_depth(scene, &centre, &axis)?;
    let world_from_cam = traj.sweep.at(0.5).inverse().rotation_matrix();
    let angle = rng.range(0.0, std::f64::consts::TAU);
    let sideways = world_from_cam * Vector3::new(angle.cos(), angle.sin(), 0.0);
    let tip_depth = OCCLUDER_DEPTH_FRACTION * depth;
    let tilt = OCCLUDER_TILT_DEG.to_radians();
    Some(Instrument {
        // A little past the axis, so the tip is in view from both ends of the sweep.
        tip: centre + axis * tip_depth - sideways * (0.1 * tip_depth),
        axis: (sideways * tilt.cos() - axis * tilt.sin()).normalize(),
        length: OCCLUDER_LENGTH_MM,
        // da Vinci instruments are 5 or 8 mm across.
        radius: rng.range(2.5, 4.0),
    })
}

impl fmt::Display for HardCase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown case name.
#[derive(Debug, thiserror::Error)]
#[error("unknown hard case '{name}' (known: {known})")]
pub struct UnknownCase {
    pub name: String,
    known: String,
}

impl FromStr for HardCase {
    type Err = UnknownCase;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        HardCase::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| UnknownCase {
                name: s.to_string(),
                known: HardCase::ALL.map(HardCase::name).join(", "),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::{DepthMap, FrameIndex, RgbImage, SequenceId};
    use crate::domain::dataset::scared::read_keyframe_depth;
    use crate::domain::formats::rasters::{read_depth_exr, read_rgb_png};
    use crate::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
    use crate::domain::synth::render::{RayCamera, View};
    use crate::domain::synth::sequence::{KEYFRAME_SLOT, noise_key, sequence_setup};
    use crate::domain::synth::{
        SynthConfig, SynthSummary, generate, read_ground_truth_poses, true_depth_path,
        true_keyframe_depth_path,
    };
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};
    use std::sync::OnceLock;

    const FRAMES: u32 = 5;

    /// Sequence `dataset_8/keyframe_1` is normal; keyframe `i + 2` has case `ALL[i]`.
    fn normal() -> SequenceId {
        SequenceId::new(8, 1)
    }

    fn seq_of(case: HardCase) -> SequenceId {
        let i = HardCase::ALL.iter().position(|&c| c == case).unwrap();
        SequenceId::new(8, i as u32 + 2)
    }

    fn config() -> SynthConfig {
        SynthConfig {
            seed: 21,
            datasets: vec![8],
            keyframes: HardCase::ALL.len() as u32 + 1,
            frames: FRAMES,
            scale: 0.125,
            cases: HardCase::ALL
                .into_iter()
                .map(|c| (seq_of(c).rel_dir(), c))
                .collect(),
            // These tests check geometry against the truth: the exact scan.
            scan_error: crate::domain::synth::ScanError::exact(),
            ..SynthConfig::default()
        }
    }

    struct Generated {
        _dir: tempfile::TempDir,
        root: PathBuf,
        summary: SynthSummary,
    }

    /// One tiny dataset with a normal sequence and every case, shared.
    fn shared() -> &'static Generated {
        static G: OnceLock<Generated> = OnceLock::new();
        G.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let root = dir.path().join("scared");
            let summary = generate(&config(), &root).unwrap();
            Generated {
                _dir: dir,
                root,
                summary,
            }
        })
    }

    /// The keyframe image and the decoded left video frames of `seq`.
    fn images(seq: SequenceId) -> (RgbImage, Vec<RgbImage>) {
        let seq_dir = shared().root.join(seq.rel_dir());
        let kf = read_rgb_png(&seq_dir.join("Left_Image.png")).unwrap();
        let video = seq_dir.join("data/rgb.mp4");
        let info = probe_video(&video).unwrap();
        let out = tempfile::tempdir().unwrap();
        let (l, r) = (out.path().join("l"), out.path().join("r"));
        std::fs::create_dir(&l).unwrap();
        std::fs::create_dir(&r).unwrap();
        let mut c = extract_stereo_frames(&video, &info, &l, &r);
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let frames = (0..FRAMES)
            .map(|i| read_rgb_png(&frame_png_path(&l, FrameIndex(i))).unwrap())
            .collect();
        (kf, frames)
    }

    fn grey(img: &RgbImage) -> Vec<f64> {
        img.data
            .iter()
            .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
            .collect()
    }

    /// Robust standard deviation (1.4826 MAD) of the grey image minus its
    /// 5x5 box mean, over the interior: the local detail SIFT feeds on,
    /// without the smooth shading and without the few thin fold lines.
    fn detail_sigma(img: &RgbImage) -> f64 {
        let (w, h) = (img.width as usize, img.height as usize);
        let g = grey(img);
        let mut d = Vec::new();
        for v in 2..h - 2 {
            for u in 2..w - 2 {
                let mut m = 0.0;
                for b in v - 2..=v + 2 {
                    for a in u - 2..=u + 2 {
                        m += g[b * w + a];
                    }
                }
                d.push(g[v * w + u] - m / 25.0);
            }
        }
        let median = |x: &mut Vec<f64>| {
            x.sort_by(f64::total_cmp);
            x[x.len() / 2]
        };
        let m = median(&mut d);
        let mut dev: Vec<f64> = d.iter().map(|x| (x - m).abs()).collect();
        1.4826 * median(&mut dev)
    }

    fn global_sigma(img: &RgbImage) -> f64 {
        let g = grey(img);
        let mean = g.iter().sum::<f64>() / g.len() as f64;
        (g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / g.len() as f64).sqrt()
    }

    fn truth_is_bound(root: &Path, seq: SequenceId) {
        let dir = crate::domain::dataset::truth::locate(root, seq)
            .unwrap_or_else(|e| panic!("{seq}: {e}"))
            .unwrap_or_else(|| panic!("{seq}: no ground truth"));
        assert!(dir.join(crate::domain::synth::POSES_FILE).is_file());
    }

    #[test]
    fn every_sequence_records_its_case_and_keeps_bound_truth() {
        let g = shared();
        let recorded: BTreeMap<SequenceId, Option<HardCase>> = g
            .summary
            .sequences
            .iter()
            .map(|s| (s.sequence, s.case))
            .collect();
        assert_eq!(recorded[&normal()], None);
        for c in HardCase::ALL {
            assert_eq!(recorded[&seq_of(c)], Some(c));
        }
        for seq in recorded.keys() {
            truth_is_bound(&g.root, *seq);
        }
        // The recorded config carries the cases (synth compares it).
        let text = std::fs::read_to_string(g.root.join(crate::domain::synth::CONFIG_FILE)).unwrap();
        let back: SynthConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, config());
    }

    #[test]
    fn textureless_images_are_shading_and_noise_only() {
        let (kf, frames) = images(seq_of(HardCase::Textureless));
        let (nkf, nframes) = images(normal());
        let normal_detail = detail_sigma(&nkf);
        for (i, img) in std::iter::once(&kf).chain(&frames).enumerate() {
            let (d, s) = (detail_sigma(img), global_sigma(img));
            println!(
                "textureless image {i}: detail sigma {d:.3}, global sigma {s:.3} (grey levels)"
            );
            // Sensor noise alone gives 1.5 * 0.67 = 1.0 grey level of detail
            // (minus a little: the box mean contains the pixel).
            assert!(d < 1.2, "image {i}: detail sigma {d}");
            // The 1/r^2 falloff over the tissue's depth range shades the
            // image broadly (about 17 grey levels); the detail stays noise.
            assert!(s < 22.0, "image {i}: global sigma {s}");
        }
        for img in std::iter::once(&nkf).chain(&nframes) {
            assert!(
                detail_sigma(img) > 4.0,
                "normal detail {}",
                detail_sigma(img)
            );
        }
        println!(
            "normal keyframe: detail sigma {normal_detail:.3}, global sigma {:.3}",
            global_sigma(&nkf)
        );
    }

    fn summary_of(seq: SequenceId) -> &'static crate::domain::synth::SequenceSummary {
        shared()
            .summary
            .sequences
            .iter()
            .find(|s| s.sequence == seq)
            .unwrap()
    }

    /// The keyframe of `seq` rendered again, with `appearance` instead of
    /// the case's and the generator's noise (0: none).
    fn rerender_keyframe(seq: SequenceId, appearance: Appearance, noise: f64) -> View {
        let cfg = config();
        let mut s = sequence_setup(&cfg, seq).unwrap();
        s.scene.appearance = appearance;
        let kf = s.traj.keyframe_cam_from_world;
        let [left, _] = s
            .rig
            .render(&s.scene, &kf, noise_key(&cfg, seq, KEYFRAME_SLOT), noise);
        left
    }

    /// Centre distance along the true path of `seq` (mm), frame to frame.
    fn path_length(seq: SequenceId) -> f64 {
        let poses = read_ground_truth_poses(&shared().root, seq).unwrap();
        let centres: Vec<_> = poses.values().map(camera_centre).collect();
        centres.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
    }

    fn median(mut x: Vec<f64>) -> f64 {
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    }

    /// Largest depth difference between 4-neighbours that both see something (mm).
    fn largest_step(d: &DepthMap) -> f64 {
        let (w, h) = (d.width, d.height);
        let mut step: f64 = 0.0;
        for v in 0..h {
            for u in 0..w {
                let z = *d.get(u, v) as f64;
                for (a, b) in [(u + 1, v), (u, v + 1)] {
                    if a < w && b < h && z > 0.0 && *d.get(a, b) > 0.0 {
                        step = step.max((*d.get(a, b) as f64 - z).abs());
                    }
                }
            }
        }
        step
    }

    #[test]
    fn short_sweep_travels_at_most_10_mm_at_about_100_mm() {
        let seq = seq_of(HardCase::ShortSweep);
        let s = summary_of(seq);
        let path = path_length(seq);
        let mid = read_depth_exr(&true_depth_path(
            &shared().root,
            seq,
            FrameIndex(FRAMES / 2),
        ))
        .unwrap();
        let depth = median(
            mid.data
                .iter()
                .filter(|&&z| z > 0.0)
                .map(|&z| z as f64)
                .collect(),
        );
        println!(
            "short_sweep: travel {:.2} mm (path {path:.2} mm), rotation {:.2} deg, median depth {depth:.1} mm; normal travel {:.1} mm",
            s.travel_mm,
            s.rotation_deg,
            summary_of(normal()).travel_mm
        );
        assert!(s.travel_mm <= 10.0 && path <= 10.0, "{s:?}, path {path}");
        assert!(s.rotation_deg <= SHORT_SWEEP_MAX_ROTATION_DEG + 1e-9);
        assert!((90.0..=112.0).contains(&depth), "median depth {depth}");
        assert!(summary_of(normal()).travel_mm > 20.0);
    }

    #[test]
    fn low_texture_keeps_a_fraction_of_the_detail() {
        let seq = seq_of(HardCase::LowTexture);
        let (kf, _) = images(seq);
        // The generator's image is this scene's render.
        let cfg = config();
        let same = rerender_keyframe(seq, HardCase::LowTexture.appearance(), cfg.noise_sigma);
        assert_eq!(same.rgb, kf);
        // Without noise, the detail left of the full texture's.
        let low = detail_sigma(&rerender_keyframe(seq, HardCase::LowTexture.appearance(), 0.0).rgb);
        let full = detail_sigma(&rerender_keyframe(seq, Appearance::default(), 0.0).rgb);
        let ratio = low / full;
        println!(
            "low_texture: detail sigma {low:.3} vs {full:.3} with the full texture (ratio {ratio:.3}); with noise {:.3}",
            detail_sigma(&kf)
        );
        assert!((0.08..=0.25).contains(&ratio), "detail ratio {ratio}");
        // Above the noise: some texture is left to register on.
        assert!(detail_sigma(&kf) > 1.4, "{}", detail_sigma(&kf));
    }

    fn saturated(img: &RgbImage) -> Vec<bool> {
        img.data.iter().map(|p| p.contains(&255)).collect()
    }

    fn fraction(mask: &[bool]) -> f64 {
        mask.iter().filter(|&&m| m).count() as f64 / mask.len() as f64
    }

    #[test]
    fn specular_glare_saturates_blobs_that_move_over_the_tissue() {
        let g = shared();
        let seq = seq_of(HardCase::Specular);
        let (kf, frames) = images(seq);
        let matte = rerender_keyframe(seq, Appearance::default(), config().noise_sigma);
        let (f_kf, f_default) = (fraction(&saturated(&kf)), fraction(&saturated(&matte.rgb)));
        let per_frame: Vec<f64> = frames.iter().map(|f| fraction(&saturated(f))).collect();
        println!(
            "specular: saturated fraction keyframe {f_kf:.4} (same view, default gloss {f_default:.4}), frames {per_frame:.4?}"
        );
        for f in std::iter::once(f_kf).chain(per_frame.iter().copied()) {
            assert!((0.005..=0.2).contains(&f), "saturated fraction {f}");
        }
        // The default glints saturate too (SCARED's 2 % of near-white
        // pixels, more on a glossy view like this one's 5 %): less.
        assert!(f_default < f_kf, "{f_default} vs {f_kf}");
        // Move the tissue seen in frame 0 into the last frame with the true
        // depth and poses: saturated tissue points mostly are not saturated
        // there (view-dependent), while dark (texture) points stay dark.
        let cfg = config();
        let calib = cfg.calibration(8).unwrap();
        let cam = RayCamera::new(calib.left, calib.left_distortion);
        let poses = read_ground_truth_poses(&g.root, seq).unwrap();
        let last = FrameIndex(FRAMES - 1);
        let last_from_first = poses[&last] * poses[&FrameIndex(0)].inverse();
        let depth0 = read_depth_exr(&true_depth_path(&g.root, seq, FrameIndex(0))).unwrap();
        let (sat0, sat1) = (
            saturated(&frames[0]),
            saturated(&frames[FRAMES as usize - 1]),
        );
        let grey0 = grey(&frames[0]);
        let grey1 = grey(&frames[FRAMES as usize - 1]);
        let dark = median(grey0.clone()) * 0.5;
        let (mut kept, mut moved, mut dark_kept, mut dark_seen) = (0usize, 0usize, 0usize, 0usize);
        let w = depth0.width;
        for (i, &z) in depth0.data.iter().enumerate() {
            let (u, v) = (i as u32 % w, i as u32 / w);
            let x = last_from_first.transform_point(&(cam.ray(u, v) * z as f64));
            let Some((a, b)) = cam.project(&x).and_then(|uv| calib.left.pixel_of(&uv)) else {
                continue;
            };
            let j = (b * w + a) as usize;
            if z > 0.0 && sat0[i] {
                moved += 1;
                kept += sat1[j] as usize;
            }
            if z > 0.0 && grey0[i] < dark {
                dark_seen += 1;
                dark_kept += (grey1[j] < 1.5 * dark) as usize;
            }
        }
        let (persist, dark_persist) = (
            kept as f64 / moved as f64,
            dark_kept as f64 / dark_seen as f64,
        );
        println!(
            "specular: {moved} saturated points of frame 0 in view of frame {last}: {persist:.3} still saturated; dark points still dark {dark_persist:.3}"
        );
        assert!(moved > 50 && dark_seen > 50, "{moved} {dark_seen}");
        // Under the 1/r^2 falloff near tissue also saturates diffusely, and
        // that stays (as on real SCARED frames, 12 % of whose pixels have a
        // channel at 250 or above): so less than half, not a third.
        assert!(persist < 0.5, "highlight stays on the tissue: {persist}");
        assert!(dark_persist > 0.6, "the warp is wrong: {dark_persist}");
    }

    /// Mean squared grey difference between horizontal and vertical neighbours.
    fn gradient_energy(img: &RgbImage) -> f64 {
        let (w, h) = (img.width as usize, img.height as usize);
        let g = grey(img);
        let mut e = 0.0;
        for v in 0..h - 1 {
            for u in 0..w - 1 {
                let c = g[v * w + u];
                e += (g[v * w + u + 1] - c).powi(2) + (g[(v + 1) * w + u] - c).powi(2);
            }
        }
        e / ((w - 1) * (h - 1)) as f64
    }

    #[test]
    fn blur_frames_have_less_gradient_energy_than_sharp_ones_at_the_same_pose() {
        let seq = seq_of(HardCase::Blur);
        let cfg = config();
        let s = sequence_setup(&cfg, seq).unwrap();
        let (kf, frames) = images(seq);
        let summary = summary_of(seq);
        assert!(
            (summary.travel_mm - BLUR_SPEEDUP * cfg.motion.travel_mm).abs() < 1e-6,
            "{summary:?}"
        );
        let times = HardCase::Blur
            .exposure_times(2, FRAMES, &s.motion, 8, cfg.scale)
            .unwrap();
        assert!(times.len() >= 9 && times.len() % 2 == 1, "{times:?}");
        assert_eq!(times[times.len() / 2], 0.5);
        for (i, blurred) in frames.iter().enumerate() {
            let pose = s.traj.frames_cam_from_world[i];
            let [sharp, _] = s.rig.render(
                &s.scene,
                &pose,
                noise_key(&cfg, seq, i as u64),
                cfg.noise_sigma,
            );
            let (b, e) = (gradient_energy(blurred), gradient_energy(&sharp.rgb));
            println!(
                "blur frame {i}: gradient energy {b:.1} vs {e:.1} sharp (ratio {:.3})",
                b / e
            );
            assert!(b < 0.5 * e, "frame {i}: {b} vs sharp {e}");
            // The true depth is the sharp frame's (the middle of the exposure).
            let depth = read_depth_exr(&true_depth_path(&shared().root, seq, FrameIndex(i as u32)))
                .unwrap();
            assert_eq!(depth, sharp.depth);
        }
        // The keyframe is taken parked: sharp.
        let parked = rerender_keyframe(seq, Appearance::default(), cfg.noise_sigma);
        assert_eq!(parked.rgb, kf);
    }

    #[test]
    fn occluder_makes_a_depth_edge_in_true_and_structured_light_depth() {
        let g = shared();
        let seq = seq_of(HardCase::Occluder);
        let kf_true = read_depth_exr(&true_keyframe_depth_path(&g.root, seq)).unwrap();
        let tissue = rerender_keyframe(seq, Appearance::default(), 0.0);
        // Re-rendered without the instrument: which pixels it covers.
        let cfg = config();
        let mut s = sequence_setup(&cfg, seq).unwrap();
        let instrument = s.scene.instrument.expect("an instrument");
        s.scene.instrument = None;
        let [bare, _] = s
            .rig
            .render(&s.scene, &s.traj.keyframe_cam_from_world, 0, 0.0);
        assert_ne!(tissue.depth, bare.depth);
        let covered: Vec<bool> = (kf_true.data.iter().zip(&bare.depth.data))
            .map(|(z, t)| *z > 0.0 && *z < t - 1.0)
            .collect();
        let cover = fraction(&covered);
        let step = largest_step(&kf_true);
        let normal_step =
            largest_step(&read_depth_exr(&true_keyframe_depth_path(&g.root, normal())).unwrap());
        // The structured light sees the shaft too.
        let sl =
            read_keyframe_depth(&g.root.join(seq.rel_dir()).join("left_depth_map.tiff")).unwrap();
        let on_shaft = (sl.data.iter().zip(&covered))
            .filter(|(p, c)| **c && p[2].is_finite())
            .count() as f64
            / covered.iter().filter(|&&c| c).count() as f64;
        println!(
            "occluder: radius {:.2} mm, covers {cover:.3} of the keyframe, largest depth step {step:.1} mm (normal sequence {normal_step:.1} mm), structured light valid on {on_shaft:.3} of the shaft",
            instrument.radius
        );
        assert!((0.03..=0.4).contains(&cover), "cover {cover}");
        assert!(step >= 25.0, "step {step}");
        assert!(normal_step < 20.0, "normal step {normal_step}");
        assert!(on_shaft > 0.5, "{on_shaft}");
        // Every frame sees the edge.
        for i in 0..FRAMES {
            let d = read_depth_exr(&true_depth_path(&g.root, seq, FrameIndex(i))).unwrap();
            assert!(largest_step(&d) >= 25.0, "frame {i}: {}", largest_step(&d));
        }
    }

    /// `bad_calibration` writes a calibration 1 degree and
    /// |(0.8, 0.35, -0.2)| = 0.90 mm off the rig, in the YAML and in every
    /// frame_data alike, while the images come from the true rig (the
    /// normal sequence's written calibration is the rig's own).
    #[test]
    fn bad_calibration_writes_a_perturbed_rig_and_renders_with_the_true_one() {
        use crate::domain::formats::opencv_yaml::read_calibration;
        let g = shared();
        let seq = seq_of(HardCase::BadCalibration);
        let truth = g_config_calibration();
        let dir = g.root.join(seq.rel_dir());
        let (w, h) = (truth.left.width, truth.left.height);
        let written = read_calibration(&dir.join("endoscope_calibration.yaml"), w, h).unwrap();
        let d = written.right_from_left * truth.right_from_left.inverse();
        let dt = written.right_from_left.translation() - truth.right_from_left.translation();
        println!("bad_calibration: {:.4} deg, dT {dt:?}", d.angle_deg());
        assert!((d.angle_deg() - 1.0).abs() < 1e-6, "{}", d.angle_deg());
        assert!((dt - Vector3::from(BAD_CALIBRATION_TRANSLATION_MM)).norm() < 1e-9);
        assert_eq!(written.left, truth.left);
        assert_eq!(written.right, truth.right);
        let normal_dir = g.root.join(normal().rel_dir());
        let normal = read_calibration(&normal_dir.join("endoscope_calibration.yaml"), w, h);
        assert!(
            (normal.unwrap().right_from_left * truth.right_from_left.inverse()).angle_deg() < 1e-9
        );
        // frame_data carries the same written rig.
        let src = crate::domain::dataset::scared::FrameDataSource::Tar(
            dir.join("data/frame_data.tar.gz"),
        );
        let all = src.read_all_frame_data(w, h).unwrap();
        let (_, fd) = all.first().unwrap();
        let e = fd.calibration.right_from_left * written.right_from_left.inverse();
        assert!(e.angle_deg() < 1e-6 && e.translation().norm() < 1e-6);
        // The images are the true rig's: the keyframe renders of the case
        // equal a render of the same scene with the true rig.
        let kf = read_rgb_png(&dir.join("Left_Image.png")).unwrap();
        let setup = sequence_setup(&config(), seq).unwrap();
        let views = setup.rig.render(
            &setup.scene,
            &setup.traj.keyframe_cam_from_world,
            noise_key(&config(), seq, KEYFRAME_SLOT),
            config().noise_sigma,
        );
        assert!(views[0].rgb == kf);
    }

    fn g_config_calibration() -> crate::domain::core::geometry::StereoCalibration {
        config().calibration(8).unwrap()
    }

    #[test]
    fn the_same_config_gives_the_same_bytes_for_every_case() {
        // Regenerate the two cases with their own randomness or sub-frames.
        let mut cfg = config();
        cfg.cases
            .retain(|_, c| matches!(c, HardCase::Occluder | HardCase::Blur));
        cfg.keyframes = HardCase::ALL.len() as u32 + 1;
        let dir = tempfile::tempdir().unwrap();
        generate(&cfg, &dir.path().join("d")).unwrap();
        for c in [HardCase::Occluder, HardCase::Blur] {
            let rel = format!("{}/data/rgb.mp4", seq_of(c).rel_dir());
            let a = std::fs::read(shared().root.join(&rel)).unwrap();
            let b = std::fs::read(dir.path().join("d").join(&rel)).unwrap();
            assert!(a == b, "{c}: {rel} differs");
        }
    }
}
