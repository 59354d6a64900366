//! Accuracy of estimated metric poses against ground truth (synthetic
//! sequences, where every camera pose is known).
//!
//! The estimate is anchored only by the keyframe, as the pipeline uses it:
//! no similarity or rigid fit is applied, so the errors include everything
//! scale recovery got wrong. With the true keyframe pose `kf_from_world`,
//! each frame's true `frame_from_kf = frame_from_world * world_from_kf` is
//! compared with the estimated one: the camera-centre error is the distance
//! between the two centres in the keyframe camera frame (mm), the rotation
//! error the angle of `R_est * R_true^T` (degrees). Frames without an
//! estimate count as unregistered.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::domain::core::geometry::{Rigid3, camera_centre};
use crate::domain::core::types::FrameIndex;

/// Errors of one registered frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FramePoseError {
    pub frame: FrameIndex,
    pub centre_error_mm: f64,
    pub rotation_error_deg: f64,
}

/// Summary over the registered frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseErrorStats {
    pub centre_rmse_mm: f64,
    pub centre_max_mm: f64,
    pub rotation_rmse_deg: f64,
    pub rotation_max_deg: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseAccuracy {
    /// Frames with ground truth.
    pub frames: usize,
    pub registered: usize,
    /// registered / frames.
    pub registration_rate: f64,
    /// `None` when no frame is registered.
    pub errors: Option<PoseErrorStats>,
    /// Sorted by frame.
    pub per_frame: Vec<FramePoseError>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoseEvalError {
    #[error("frame {0} has an estimate but no ground truth")]
    NoTruth(FrameIndex),
    #[error("there are no ground-truth frames")]
    NoFrames,
}

/// Compares `estimated_frame_from_kf` (metric, mm) with the true
/// `cam_from_world` of every frame, given the true keyframe pose.
pub fn evaluate_poses(
    estimated_frame_from_kf: &BTreeMap<FrameIndex, Rigid3>,
    true_cam_from_world: &BTreeMap<FrameIndex, Rigid3>,
    true_kf_cam_from_world: &Rigid3,
) -> Result<PoseAccuracy, PoseEvalError> {
    if true_cam_from_world.is_empty() {
        return Err(PoseEvalError::NoFrames);
    }
    if let Some(f) = estimated_frame_from_kf
        .keys()
        .find(|f| !true_cam_from_world.contains_key(f))
    {
        return Err(PoseEvalError::NoTruth(*f));
    }
    let world_from_kf = true_kf_cam_from_world.inverse();
    let per_frame: Vec<FramePoseError> = estimated_frame_from_kf
        .iter()
        .map(|(f, est)| {
            let truth = true_cam_from_world[f] * world_from_kf;
            FramePoseError {
                frame: *f,
                centre_error_mm: (camera_centre(est) - camera_centre(&truth)).norm(),
                rotation_error_deg: (*est * truth.inverse()).angle_deg(),
            }
        })
        .collect();
    let rms = |v: &mut dyn Iterator<Item = f64>| {
        let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        (sum / n as f64).sqrt()
    };
    let max = |v: &mut dyn Iterator<Item = f64>| v.fold(0.0f64, f64::max);
    let errors = (!per_frame.is_empty()).then(|| PoseErrorStats {
        centre_rmse_mm: rms(&mut per_frame.iter().map(|e| e.centre_error_mm)),
        centre_max_mm: max(&mut per_frame.iter().map(|e| e.centre_error_mm)),
        rotation_rmse_deg: rms(&mut per_frame.iter().map(|e| e.rotation_error_deg)),
        rotation_max_deg: max(&mut per_frame.iter().map(|e| e.rotation_error_deg)),
    });
    Ok(PoseAccuracy {
        frames: true_cam_from_world.len(),
        registered: per_frame.len(),
        registration_rate: per_frame.len() as f64 / true_cam_from_world.len() as f64,
        errors,
        per_frame,
    })
}

/// The scale of the best similarity transform taking `from` points onto `to`
/// points (Umeyama, "Least-squares estimation of transformation parameters
/// between two point patterns", PAMI 1991, eq. 42), or `None` for fewer than
/// three points or a degenerate configuration.
///
/// Used to define the *true* scale of a reconstruction independently of its
/// pose noise: for metric estimates it is true/estimated length, so a
/// recovered scale is off by `1 / similarity_scale - 1`.
pub fn similarity_scale(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> Option<f64> {
    if from.len() != to.len() || from.len() < 3 {
        return None;
    }
    let n = from.len() as f64;
    let mean = |v: &[Vector3<f64>]| v.iter().sum::<Vector3<f64>>() / n;
    let (mx, my) = (mean(from), mean(to));
    let mut cov = Matrix3::zeros();
    let mut var_x = 0.0;
    for (x, y) in from.iter().zip(to) {
        let (xc, yc) = (x - mx, y - my);
        cov += yc * xc.transpose();
        var_x += xc.norm_squared();
    }
    cov /= n;
    var_x /= n;
    if var_x <= f64::EPSILON {
        return None;
    }
    let svd = cov.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = if (u.determinant() * v_t.determinant()) < 0.0 {
        -1.0
    } else {
        1.0
    };
    let sv = svd.singular_values;
    Some((sv[0] + sv[1] + d * sv[2]) / var_x)
}

#[cfg(test)]
mod tests {
    #[test]
    fn similarity_scale_recovers_a_known_scale() {
        let from: Vec<Vector3<f64>> = (0..10)
            .map(|i| Vector3::new(i as f64, (i * i) as f64 * 0.1, (i as f64).sin()))
            .collect();
        let r = nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.9);
        let to: Vec<Vector3<f64>> = from
            .iter()
            .map(|x| r * x * 2.5 + Vector3::new(1.0, -2.0, 3.0))
            .collect();
        let s = super::similarity_scale(&from, &to).unwrap();
        assert!((s - 2.5).abs() < 1e-12, "{s}");
        assert!(super::similarity_scale(&from[..2], &to[..2]).is_none());
    }

    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn pose(rx: f64, ry: f64, t: [f64; 3]) -> Rigid3 {
        Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(rx, ry, 0.0),
            Vector3::from(t),
        )
    }

    /// A true trajectory in some world frame and its keyframe.
    fn truth() -> (BTreeMap<FrameIndex, Rigid3>, Rigid3) {
        let frames = (0..5)
            .map(|i| {
                (
                    FrameIndex(i),
                    pose(0.01 * i as f64, -0.02, [2.0 * i as f64, 1.0, 80.0]),
                )
            })
            .collect();
        (frames, pose(0.3, 0.1, [1.0, 0.5, 80.0]))
    }

    fn exact_estimate(
        frames: &BTreeMap<FrameIndex, Rigid3>,
        kf: &Rigid3,
    ) -> BTreeMap<FrameIndex, Rigid3> {
        frames
            .iter()
            .map(|(f, t)| (*f, *t * kf.inverse()))
            .collect()
    }

    #[test]
    fn exact_estimate_has_zero_error() {
        let (frames, kf) = truth();
        let acc = evaluate_poses(&exact_estimate(&frames, &kf), &frames, &kf).unwrap();
        let e = acc.errors.unwrap();
        assert!(
            e.centre_rmse_mm < 1e-9 && e.rotation_max_deg < 1e-6,
            "{e:?}"
        );
        assert_eq!(
            (acc.registered, acc.frames, acc.registration_rate),
            (5, 5, 1.0)
        );
    }

    #[test]
    fn independent_of_the_world_frame() {
        // The same motion expressed in another world frame gives the same
        // frame_from_kf, so the estimate stays exact.
        let (frames, kf) = truth();
        let est = exact_estimate(&frames, &kf);
        let world_from_other = pose(-0.4, 0.7, [10.0, -3.0, 5.0]);
        let moved: BTreeMap<FrameIndex, Rigid3> = frames
            .iter()
            .map(|(f, t)| (*f, *t * world_from_other))
            .collect();
        let acc = evaluate_poses(&est, &moved, &(kf * world_from_other)).unwrap();
        assert!(acc.errors.unwrap().centre_max_mm < 1e-9);
    }

    #[test]
    fn scale_error_shows_in_centres_not_rotations() {
        // A 2 % scale error moves each centre by 2 % of its distance to the
        // keyframe; no fitting hides it.
        let (frames, kf) = truth();
        let est: BTreeMap<FrameIndex, Rigid3> = exact_estimate(&frames, &kf)
            .into_iter()
            .map(|(f, t)| (f, t.with_scaled_translation(1.02)))
            .collect();
        let acc = evaluate_poses(&est, &frames, &kf).unwrap();
        for e in &acc.per_frame {
            let true_rel = frames[&e.frame] * kf.inverse();
            let expected = 0.02 * camera_centre(&true_rel).norm();
            assert!(
                (e.centre_error_mm - expected).abs() < 1e-9,
                "frame {}: {} vs {expected}",
                e.frame,
                e.centre_error_mm
            );
            assert!(e.rotation_error_deg < 1e-6);
        }
        let stats = acc.errors.unwrap();
        assert!(stats.centre_rmse_mm > 0.0 && stats.centre_max_mm >= stats.centre_rmse_mm);
    }

    #[test]
    fn rotation_error_in_degrees() {
        let (frames, kf) = truth();
        let mut est = exact_estimate(&frames, &kf);
        let f = FrameIndex(2);
        let tilt = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.0, 0.0, 1f64.to_radians()),
            Vector3::zeros(),
        );
        est.insert(f, tilt * est[&f]);
        let acc = evaluate_poses(&est, &frames, &kf).unwrap();
        let e = acc.per_frame.iter().find(|e| e.frame == f).unwrap();
        assert!((e.rotation_error_deg - 1.0).abs() < 1e-9);
        assert!((acc.errors.unwrap().rotation_max_deg - 1.0).abs() < 1e-9);
    }

    #[test]
    fn unregistered_frames_lower_the_rate() {
        let (frames, kf) = truth();
        let mut est = exact_estimate(&frames, &kf);
        est.remove(&FrameIndex(0));
        est.remove(&FrameIndex(3));
        let acc = evaluate_poses(&est, &frames, &kf).unwrap();
        assert_eq!((acc.registered, acc.frames), (3, 5));
        assert!((acc.registration_rate - 0.6).abs() < 1e-12);
        let none = evaluate_poses(&BTreeMap::new(), &frames, &kf).unwrap();
        assert_eq!((none.registration_rate, none.errors), (0.0, None));
    }

    #[test]
    fn estimate_without_truth_is_an_error() {
        let (frames, kf) = truth();
        let mut est = exact_estimate(&frames, &kf);
        est.insert(FrameIndex(99), Rigid3::identity());
        assert_eq!(
            evaluate_poses(&est, &frames, &kf),
            Err(PoseEvalError::NoTruth(FrameIndex(99)))
        );
        assert_eq!(
            evaluate_poses(&est, &BTreeMap::new(), &kf),
            Err(PoseEvalError::NoFrames)
        );
    }
}
