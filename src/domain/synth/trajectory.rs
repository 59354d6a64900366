//! Camera trajectories of the synthetic sequences and their kinematic error.
//!
//! A sequence is an endoscope sweep over the tissue: the camera centre
//! follows a gently bent line (total travel `travel_mm`) while the view
//! direction turns by `rotation_deg` about a random axis. As in SCARED, the
//! structured-light keyframe was taken with the endoscope parked near the start
//! of the video but not at any video frame's pose.
//!
//! The da Vinci's cable-driven kinematics are modelled as the true pose with a
//! camera-frame error `kinematic_cam_from_true_cam = drift(s) * jitter`: a
//! drift that grows smoothly as `s^1.5` along the sequence (s = 0 at the first
//! frame, 1 at the last) up to `drift_mm` and `drift_deg`, plus independent
//! per-frame jitter. This is the error that misaligns SCARED's propagated depth.

use super::rng::SplitMix64;
use crate::domain::core::geometry::Rigid3;
use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Size of the camera motion of one sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Distance between the first and last camera centre (mm).
    pub travel_mm: f64,
    /// Rotation between the first and last view (degrees).
    pub rotation_deg: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            travel_mm: 24.0,
            rotation_deg: 4.0,
        }
    }
}

/// Size of the kinematic pose error.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriftConfig {
    /// Translation drift reached at the last frame (mm).
    pub drift_mm: f64,
    /// Rotation drift reached at the last frame (degrees).
    pub drift_deg: f64,
    /// Per-frame jitter, standard deviation per axis (mm).
    pub jitter_mm: f64,
    /// Per-frame jitter, standard deviation per axis (degrees).
    pub jitter_deg: f64,
}

impl Default for DriftConfig {
    fn default() -> Self {
        DriftConfig {
            drift_mm: 3.0,
            drift_deg: 1.0,
            jitter_mm: 0.08,
            jitter_deg: 0.04,
        }
    }
}

/// True left-camera poses of one sequence.
#[derive(Clone, Debug)]
pub struct Trajectory {
    pub keyframe_cam_from_world: Rigid3,
    /// Indexed by frame number.
    pub frames_cam_from_world: Vec<Rigid3>,
    /// The continuous motion the frames sample (frame i is at
    /// `s = i / (frames - 1)`), for poses between frames (motion blur).
    pub sweep: Sweep,
}

/// The camera path as a function of sequence time `s` (0 at the first
/// frame, 1 at the last; it extends smoothly beyond).
#[derive(Clone, Debug)]
pub struct Sweep {
    middle: Vector3<f64>,
    along: Vector3<f64>,
    across: Vector3<f64>,
    bend: f64,
    base: UnitQuaternion<f64>,
    turn_axis: Vector3<f64>,
    motion: MotionConfig,
    /// World-frame displacement of every camera centre (a hard case's
    /// stand-off), `None` for the path as drawn.
    shift: Option<Vector3<f64>>,
}

impl Sweep {
    /// True `cam_from_world` at sequence time `s`.
    pub fn at(&self, s: f64) -> Rigid3 {
        let centre = self.middle
            + self.along * (self.motion.travel_mm * (s - 0.5))
            + self.across * (self.bend * (std::f64::consts::PI * s).sin());
        let p = pose(
            self.base * rotation(self.turn_axis, self.motion.rotation_deg * (s - 0.5)),
            centre,
        );
        match self.shift {
            None => p,
            Some(d) => shifted(&p, &d),
        }
    }
}

/// `cam_from_world` of the same camera with its centre moved by `d` (world).
fn shifted(cam_from_world: &Rigid3, d: &Vector3<f64>) -> Rigid3 {
    *cam_from_world * Rigid3::from_rotation_translation(UnitQuaternion::identity(), -d)
}

impl Trajectory {
    /// Moves every camera (keyframe, frames, sweep) by `d` in the world frame.
    pub fn shift(&mut self, d: Vector3<f64>) {
        self.keyframe_cam_from_world = shifted(&self.keyframe_cam_from_world, &d);
        for f in &mut self.frames_cam_from_world {
            *f = shifted(f, &d);
        }
        self.sweep.shift = Some(self.sweep.shift.unwrap_or_default() + d);
    }
}

fn rotation(axis: Vector3<f64>, deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(axis.normalize() * deg.to_radians())
}

/// `cam_from_world` of a camera at `centre` whose axes are `world_from_cam_rot`.
fn pose(world_from_cam_rot: UnitQuaternion<f64>, centre: Vector3<f64>) -> Rigid3 {
    Rigid3::from_rotation_translation(world_from_cam_rot, centre).inverse()
}

/// A random sweep of `frames` frames (at least 2) over the tissue.
///
/// The world frame is the tissue's: the surface is `z = f(x, y)` around
/// z = 90 mm, and cameras look along +z from near the origin.
pub fn random_trajectory(rng: &mut SplitMix64, frames: u32, motion: &MotionConfig) -> Trajectory {
    assert!(frames >= 2, "a sequence needs at least two frames");
    let angle = rng.range(0.0, std::f64::consts::TAU);
    let along = Vector3::new(angle.cos(), angle.sin(), rng.range(-0.25, 0.25)).normalize();
    let across = Vector3::new(-angle.sin(), angle.cos(), 0.0);
    let bend = motion.travel_mm * rng.range(0.08, 0.2) * rng.sign();
    let middle = Vector3::new(
        rng.range(-5.0, 5.0),
        rng.range(-5.0, 5.0),
        rng.range(0.0, 5.0),
    );
    let tilt_axis = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 0.0);
    let base =
        rotation(tilt_axis, rng.range(1.0, 6.0)) * rotation(Vector3::z(), rng.range(-180.0, 180.0));
    let turn_axis = rng.unit_vector();
    let sweep = Sweep {
        middle,
        along,
        across,
        bend,
        base,
        turn_axis,
        motion: motion.clone(),
        shift: None,
    };
    let at = |s: f64| sweep.at(s);
    let frames_cam_from_world = (0..frames)
        .map(|i| at(i as f64 / (frames - 1) as f64))
        .collect();
    // The keyframe: parked near the first frame, 0.4-1 mm and 0.2-0.5 degrees off it.
    let offset = Rigid3::from_rotation_translation(
        rotation(rng.unit_vector(), rng.range(0.2, 0.5)),
        rng.unit_vector() * rng.range(0.4, 1.0),
    );
    let keyframe_cam_from_world = offset * at(0.0);
    Trajectory {
        keyframe_cam_from_world,
        frames_cam_from_world,
        sweep,
    }
}

/// The kinematic error `kinematic_cam_from_true_cam` of each of `frames` frames.
pub(super) fn kinematic_errors(
    rng: &mut SplitMix64,
    frames: u32,
    drift: &DriftConfig,
) -> Vec<Rigid3> {
    let drift_axis = rng.unit_vector();
    let drift_dir = rng.unit_vector();
    (0..frames)
        .map(|i| {
            let s = if frames > 1 {
                i as f64 / (frames - 1) as f64
            } else {
                0.0
            };
            let grow = s.powf(1.5);
            let slow = Rigid3::from_rotation_translation(
                UnitQuaternion::from_scaled_axis(
                    drift_axis * (drift.drift_deg * grow).to_radians(),
                ),
                drift_dir * (drift.drift_mm * grow),
            );
            let jitter_rot = Vector3::new(rng.normal(), rng.normal(), rng.normal())
                * drift.jitter_deg.to_radians();
            let jitter_t = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * drift.jitter_mm;
            slow * Rigid3::from_rotation_translation(
                UnitQuaternion::from_scaled_axis(jitter_rot),
                jitter_t,
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::geometry::camera_centre;

    #[test]
    fn trajectory_has_the_configured_size_and_is_smooth() {
        let motion = MotionConfig::default();
        for seed in 0..20 {
            let t = random_trajectory(&mut SplitMix64::new(seed), 20, &motion);
            let f = &t.frames_cam_from_world;
            let (c0, c1) = (camera_centre(&f[0]), camera_centre(&f[19]));
            let travel = (c1 - c0).norm();
            assert!((travel - motion.travel_mm).abs() < 1e-9, "travel {travel}");
            let turn = (f[19] * f[0].inverse()).angle_deg();
            assert!((turn - motion.rotation_deg).abs() < 1e-9, "turn {turn}");
            // Smooth: consecutive steps are similar, none is a jump.
            let steps: Vec<f64> = f
                .windows(2)
                .map(|w| (camera_centre(&w[1]) - camera_centre(&w[0])).norm())
                .collect();
            let (lo, hi) = steps
                .iter()
                .fold((f64::MAX, 0f64), |(a, b), &s| (a.min(s), b.max(s)));
            assert!(hi < 1.6 * lo && hi < 3.0, "steps {lo}..{hi}");
            // Looking into the tissue (+z), tilted by less than 12 degrees.
            let axis = f[0].inverse().rotation_matrix() * Vector3::z();
            assert!(axis.z > 12f64.to_radians().cos(), "view axis {axis:?}");
        }
    }

    #[test]
    fn keyframe_is_near_but_not_at_the_first_frame() {
        for seed in 0..20 {
            let t = random_trajectory(&mut SplitMix64::new(seed), 8, &MotionConfig::default());
            let rel = t.frames_cam_from_world[0] * t.keyframe_cam_from_world.inverse();
            let d = rel.translation().norm();
            assert!(d > 0.2 && d < 1.5, "keyframe offset {d} mm");
            let a = rel.angle_deg();
            assert!(a > 0.19 && a < 0.51, "keyframe rotation {a} deg");
        }
    }

    #[test]
    fn drift_grows_to_the_configured_size() {
        let cfg = DriftConfig::default();
        let e = kinematic_errors(&mut SplitMix64::new(5), 30, &cfg);
        let last = e[29];
        assert!(
            (last.translation().norm() - cfg.drift_mm).abs() < 0.5,
            "{}",
            last.translation().norm()
        );
        assert!(
            (last.angle_deg() - cfg.drift_deg).abs() < 0.2,
            "{}",
            last.angle_deg()
        );
        // The first frame has jitter only; drift grows on the whole.
        assert!(e[0].translation().norm() < 0.5);
        assert!(e[15].translation().norm() < e[29].translation().norm());
        let none = DriftConfig {
            drift_mm: 0.0,
            drift_deg: 0.0,
            jitter_mm: 0.0,
            jitter_deg: 0.0,
        };
        assert!(
            kinematic_errors(&mut SplitMix64::new(5), 4, &none)
                .iter()
                .all(|e| e.translation().norm() == 0.0)
        );
    }
}
