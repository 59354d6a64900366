//! TUM RGB-D trajectory files (J. Sturm et al., "A benchmark for the
//! evaluation of RGB-D SLAM systems", IROS 2012; the format `evo` and the
//! TUM tools read): one pose per line, `timestamp tx ty tz qx qy qz qw`,
//! `#` comment lines on top.
//!
//! TUM poses are camera-to-world. Ours: the world is the sequence's
//! keyframe left camera (OpenCV axes, x right, y down, z forward), so each
//! line is `kf_from_frame = frame_from_kf^-1`, translation in mm; the
//! timestamp is SCARED's `frame_data` timestamp in seconds (microsecond
//! digits, exact). Quaternions are Hamilton, unit, with `qw >= 0`.

use std::path::Path;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::domain::core::geometry::Rigid3;
use crate::domain::formats::error::{FormatError, write_atomically};

/// One TUM line.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TumPose {
    /// Microseconds (SCARED's `timestamp`).
    pub timestamp_us: i64,
    /// Camera-to-world: here `kf_from_frame`, mm.
    pub world_from_cam: Rigid3,
}

/// What the header comment says about the poses.
pub const TUM_HEADER: &str = "# timestamp tx ty tz qx qy qz qw: camera-to-world, world = the keyframe's left camera (OpenCV axes: x right, y down, z forward), mm; timestamp = frame_data timestamp in s";

fn seconds(us: i64) -> String {
    let sign = if us < 0 { "-" } else { "" };
    let a = us.unsigned_abs();
    format!("{sign}{}.{:06}", a / 1_000_000, a % 1_000_000)
}

/// The file's text: `comment` (one `#` line), [`TUM_HEADER`], then the poses
/// in the given order.
pub fn tum_text(comment: &str, poses: &[TumPose]) -> String {
    let mut out = format!("# {comment}\n{TUM_HEADER}\n");
    for p in poses {
        let t = p.world_from_cam.translation();
        let mut q = *p.world_from_cam.0.rotation.quaternion();
        if q.w < 0.0 {
            q = -q;
        }
        out.push_str(&format!(
            "{} {} {} {} {} {} {} {}\n",
            seconds(p.timestamp_us),
            t.x,
            t.y,
            t.z,
            q.i,
            q.j,
            q.k,
            q.w
        ));
    }
    out
}

/// Writes [`tum_text`] atomically.
pub fn write_tum(path: &Path, comment: &str, poses: &[TumPose]) -> Result<(), FormatError> {
    let text = tum_text(comment, poses);
    write_atomically(path, |w| {
        std::io::Write::write_all(w, text.as_bytes()).map_err(|e| FormatError::io(path, e))
    })
}

/// Reads a TUM file: (timestamp in s, camera-to-world) per pose line.
pub fn read_tum(path: &Path) -> Result<Vec<(f64, Rigid3)>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| FormatError::invalid(path, format!("line {}: {e}", n + 1)))?;
        if v.len() != 8 {
            return Err(FormatError::invalid(
                path,
                format!("line {}: {} fields, expected 8", n + 1, v.len()),
            ));
        }
        let q = UnitQuaternion::from_quaternion(Quaternion::new(v[7], v[4], v[5], v[6]));
        let pose = Rigid3::from_rotation_translation(q, Vector3::new(v[1], v[2], v[3]));
        out.push((v[0], pose));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tum_lines_are_camera_to_world_and_round_trip() {
        let frame_from_kf = Rigid3::from_rotation_translation(
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.3),
            Vector3::new(1.5, -2.0, 0.25),
        );
        let pose = TumPose {
            timestamp_us: 1_566_350_071_557_156,
            world_from_cam: frame_from_kf.inverse(),
        };
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.txt");
        write_tum(&p, "corrected", &[pose]).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let line = text.lines().nth(2).unwrap();
        assert!(line.starts_with("1566350071.557156 "), "{line}");
        let back = read_tum(&p).unwrap();
        assert_eq!(back.len(), 1);
        assert_eq!(back[0].0, 1566350071.557156);
        // The translation is the frame camera's centre in the keyframe camera.
        let centre = frame_from_kf.inverse().translation();
        assert!((back[0].1.translation() - centre).norm() < 1e-12);
        assert!((back[0].1 * frame_from_kf).angle_deg() < 1e-9);
        let qw: f64 = line.split(' ').nth(7).unwrap().parse().unwrap();
        assert!(qw >= 0.0);
        assert_eq!(seconds(-1_500_000), "-1.500000");
        std::fs::write(&p, "1 2 3\n").unwrap();
        let e = read_tum(&p).unwrap_err().to_string();
        assert!(e.contains("line 1: 3 fields, expected 8"), "{e}");
    }
}
