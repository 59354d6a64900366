//! SCARED's per-sequence files (Allan et al., "Stereo correspondence and
//! reconstruction of endoscopic data challenge", 2021): the per-frame
//! `frame_data%06d.json`, the keyframe depth `left_depth_map.tiff`, the
//! stacked `scene_points%06d.tiff`, and where these live in
//! `dataset_N/keyframe_M/` (as files or inside `data/*.tar.gz`).
//!
//! In-memory convention: every XYZ reader here returns unknown points as NaN
//! (SCARED uses NaN in keyframe depth but 0 in scene points); writers of
//! SCARED's formats write 0 for unknown, as SCARED's scene points do.

use std::path::Path;

use nalgebra::Matrix4;
use serde_json::{Value, json};

use super::format_error::{FormatError, FormatErrorKind, write_atomically};
use super::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
use super::opencv_yaml::{ROTATION_TOLERANCE, rigid_from_parts, row_major3};

/// One `frame_data%06d.json`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameData {
    pub calibration: StereoCalibration,
    /// SCARED's `camera-pose`: takes keyframe-camera points to this frame's
    /// camera points (mm). Not the identity at frame 0 in general.
    pub frame_from_kf: Rigid3,
    /// Microseconds (SCARED's `timestamp`).
    pub timestamp_us: i64,
}

/// The JSON keys, as SCARED spells them.
const CALIBRATION_KEY: &str = "camera-calibration";
const POSE_KEY: &str = "camera-pose";
const TIMESTAMP_KEY: &str = "timestamp";

struct JsonDoc<'a> {
    path: &'a Path,
}

impl JsonDoc<'_> {
    fn err(&self, kind: FormatErrorKind) -> FormatError {
        FormatError::new(self.path, kind)
    }

    fn field<'v>(&self, v: &'v Value, parent: &str, key: &str) -> Result<&'v Value, FormatError> {
        v.get(key)
            .ok_or_else(|| self.err(FormatErrorKind::MissingKey(join_key(parent, key))))
    }

    /// A numeric matrix stored as nested lists (a flat list counts as one
    /// row), returned with its shape, row-major.
    fn matrix(&self, v: &Value, key: &str) -> Result<(usize, usize, Vec<f64>), FormatError> {
        let wrong = |found: &str| {
            self.err(FormatErrorKind::WrongValueType {
                key: key.to_string(),
                expected: "a matrix of numbers (nested lists)".to_string(),
                found: found.to_string(),
            })
        };
        let outer = v.as_array().ok_or_else(|| wrong(json_kind(v)))?;
        let rows: Vec<Vec<f64>> = if outer.iter().all(Value::is_number) {
            vec![
                outer
                    .iter()
                    .map(|x| x.as_f64().expect("is number"))
                    .collect(),
            ]
        } else {
            outer
                .iter()
                .map(|row| {
                    let row = row
                        .as_array()
                        .ok_or_else(|| wrong("a list mixing numbers and lists"))?;
                    row.iter()
                        .map(|x| x.as_f64().ok_or_else(|| wrong("a list with non-numbers")))
                        .collect()
                })
                .collect::<Result<_, _>>()?
        };
        let cols = rows.first().map_or(0, Vec::len);
        if rows.iter().any(|r| r.len() != cols) {
            return Err(wrong("a ragged list of lists"));
        }
        Ok((rows.len(), cols, rows.concat()))
    }

    fn matrix_sized(
        &self,
        v: &Value,
        key: &str,
        rows: usize,
        cols: usize,
    ) -> Result<Vec<f64>, FormatError> {
        let (r, c, data) = self.matrix(v, key)?;
        if (r, c) != (rows, cols) {
            return Err(self.err(FormatErrorKind::WrongMatrixSize {
                key: key.to_string(),
                expected: format!("{rows}x{cols}"),
                found_rows: r,
                found_cols: c,
            }));
        }
        Ok(data)
    }

    /// 1xn or nx1.
    fn vector(&self, v: &Value, key: &str, n: usize) -> Result<Vec<f64>, FormatError> {
        let (r, c, data) = self.matrix(v, key)?;
        if (r, c) != (1, n) && (r, c) != (n, 1) {
            return Err(self.err(FormatErrorKind::WrongMatrixSize {
                key: key.to_string(),
                expected: format!("1x{n} or {n}x1"),
                found_rows: r,
                found_cols: c,
            }));
        }
        Ok(data)
    }

    fn camera(
        &self,
        calib: &Value,
        key: &str,
        width: u32,
        height: u32,
    ) -> Result<PinholeIntrinsics, FormatError> {
        let full = join_key(CALIBRATION_KEY, key);
        let k = self.matrix_sized(self.field(calib, CALIBRATION_KEY, key)?, &full, 3, 3)?;
        if !(k[1] == 0.0
            && k[3] == 0.0
            && k[6] == 0.0
            && k[7] == 0.0
            && k[8] == 1.0
            && k[0] > 0.0
            && k[4] > 0.0)
        {
            return Err(FormatError::invalid(
                self.path,
                format!("`{full}` is not a pinhole camera matrix: {k:?}"),
            ));
        }
        Ok(PinholeIntrinsics::from_matrix(
            &nalgebra::Matrix3::from_row_slice(&k),
            width,
            height,
        ))
    }

    fn distortion(&self, calib: &Value, key: &str) -> Result<Distortion, FormatError> {
        let full = join_key(CALIBRATION_KEY, key);
        let d = self.vector(self.field(calib, CALIBRATION_KEY, key)?, &full, 5)?;
        Ok(Distortion::from_slice(&[d[0], d[1], d[2], d[3], d[4]]))
    }
}

fn join_key(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key.to_string()
    } else {
        format!("{parent}.{key}")
    }
}

fn json_kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "an object",
    }
}

/// Parses the text of a `frame_data%06d.json`; `path` names it in errors.
/// `width`/`height` are the eye image size (the JSON does not store it).
pub fn parse_frame_data(
    text: &str,
    path: &Path,
    width: u32,
    height: u32,
) -> Result<FrameData, FormatError> {
    let doc = JsonDoc { path };
    let root: Value = serde_json::from_str(text).map_err(|e| match e.classify() {
        serde_json::error::Category::Eof => {
            FormatError::new(path, FormatErrorKind::Truncated(e.to_string()))
        }
        _ => FormatError::new(path, FormatErrorKind::Json(e)),
    })?;
    let calib = doc.field(&root, "", CALIBRATION_KEY)?;
    let r = doc.matrix_sized(
        doc.field(calib, CALIBRATION_KEY, "R")?,
        "camera-calibration.R",
        3,
        3,
    )?;
    let t = doc.vector(
        doc.field(calib, CALIBRATION_KEY, "T")?,
        "camera-calibration.T",
        3,
    )?;
    let calibration = StereoCalibration {
        left: doc.camera(calib, "KL", width, height)?,
        left_distortion: doc.distortion(calib, "DL")?,
        right: doc.camera(calib, "KR", width, height)?,
        right_distortion: doc.distortion(calib, "DR")?,
        right_from_left: rigid_from_parts(path, "camera-calibration.R", &r, &t)?,
    };
    let pose = doc.matrix_sized(doc.field(&root, "", POSE_KEY)?, POSE_KEY, 4, 4)?;
    let frame_from_kf = Rigid3::from_matrix4(&Matrix4::from_row_slice(&pose), ROTATION_TOLERANCE)
        .map_err(|e| {
        doc.err(FormatErrorKind::NotRigid {
            key: POSE_KEY.to_string(),
            reason: e.to_string(),
        })
    })?;
    let ts = doc.field(&root, "", TIMESTAMP_KEY)?;
    let timestamp_us = ts.as_i64().ok_or_else(|| {
        doc.err(FormatErrorKind::WrongValueType {
            key: TIMESTAMP_KEY.to_string(),
            expected: "an integer (microseconds)".to_string(),
            found: json_kind(ts).to_string(),
        })
    })?;
    Ok(FrameData {
        calibration,
        frame_from_kf,
        timestamp_us,
    })
}

pub fn read_frame_data(path: &Path, width: u32, height: u32) -> Result<FrameData, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse_frame_data(&text, path, width, height)
}

fn nested(data: &[f64], cols: usize) -> Value {
    Value::Array(data.chunks(cols).map(|row| json!(row)).collect())
}

/// The JSON text of `fd`, with SCARED's keys and nesting (DL/DR 1x5, KL/KR/R
/// 3x3, T 3x1, pose 4x4), indented by 4 as SCARED's files are.
pub fn frame_data_json(fd: &FrameData) -> String {
    let c = &fd.calibration;
    let pose: Vec<f64> = fd
        .frame_from_kf
        .to_matrix4()
        .transpose()
        .as_slice()
        .to_vec();
    // serde_json's map is sorted, and SCARED's key order happens to be sorted.
    let v = json!({
        CALIBRATION_KEY: {
            "DL": nested(&c.left_distortion.to_array(), 5),
            "DR": nested(&c.right_distortion.to_array(), 5),
            "KL": nested(&row_major3(&c.left.matrix()), 3),
            "KR": nested(&row_major3(&c.right.matrix()), 3),
            "R": nested(&row_major3(&c.right_from_left.rotation_matrix()), 3),
            "T": nested(c.right_from_left.translation().as_slice(), 1),
        },
        POSE_KEY: nested(&pose, 4),
        TIMESTAMP_KEY: fd.timestamp_us,
    });
    let mut out = Vec::new();
    let fmt = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut ser = serde_json::Serializer::with_formatter(&mut out, fmt);
    serde::Serialize::serialize(&v, &mut ser).expect("json values always serialise");
    String::from_utf8(out).expect("serde_json writes utf-8")
}

/// Writes `frame_data%06d.json` atomically. Reading it back gives `fd`
/// exactly except for rotations, which come back to ~1e-16 ([`Rigid3`] stores
/// a quaternion, and matrix -> quaternion -> matrix is not bit-exact).
pub fn write_frame_data(path: &Path, fd: &FrameData) -> Result<(), FormatError> {
    let text = frame_data_json(fd);
    write_atomically(path, |w| {
        std::io::Write::write_all(w, text.as_bytes()).map_err(|e| FormatError::io(path, e))
    })
}

/// A path under the repo's test fixtures (for tests of this and other modules).
#[cfg(test)]
pub(crate) fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/scared")
        .join(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_real_frame_data() {
        let fd = read_frame_data(&fixture("frame_data000000.json"), 1280, 1024).unwrap();
        let c = &fd.calibration;
        assert_eq!(c.left.fx, 1024.0877685546875);
        assert_eq!(c.left.cy, 508.1316833496094);
        assert_eq!(c.right.cx, 696.7504272460938);
        assert_eq!(c.left_distortion.k1, -0.0025225754361599684);
        assert_eq!(c.right_distortion.k3, 7.573228504043072e-05);
        assert_eq!(c.right_from_left.translation().x, -4.348184585571289);
        assert!((c.baseline_mm() - 4.3483).abs() < 1e-3);
        assert_eq!(fd.timestamp_us, 1566350071557156);
        // The frame-0 pose is not the identity: ~0.26 degrees, ~0.08 mm.
        let t = fd.frame_from_kf.translation();
        assert!(
            (t.x + 0.0569487561701294).abs() < 1e-12 && (t.z - 0.01572035765070723).abs() < 1e-12
        );
        assert!(fd.frame_from_kf.angle_deg() > 0.2 && fd.frame_from_kf.angle_deg() < 0.3);
    }

    #[test]
    fn frame_data_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let fd = read_frame_data(&fixture("frame_data000000.json"), 1280, 1024).unwrap();
        let p = dir.path().join("frame_data000000.json");
        write_frame_data(&p, &fd).unwrap();
        let back = read_frame_data(&p, 1280, 1024).unwrap();
        assert_eq!(back.calibration.left, fd.calibration.left);
        assert_eq!(
            back.calibration.right_distortion,
            fd.calibration.right_distortion
        );
        assert_eq!(back.timestamp_us, fd.timestamp_us);
        let d = (back.frame_from_kf.to_matrix4() - fd.frame_from_kf.to_matrix4())
            .abs()
            .max();
        assert!(d < 1e-15, "pose changed by {d}");
        // Same keys and nesting as SCARED's own file.
        let ours: Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        let theirs: Value = serde_json::from_str(
            &std::fs::read_to_string(fixture("frame_data000000.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(shape(&ours), shape(&theirs));
    }

    /// The structure of a JSON value with the numbers erased.
    fn shape(v: &Value) -> Value {
        match v {
            Value::Number(_) => Value::Null,
            Value::Array(a) => Value::Array(a.iter().map(shape).collect()),
            Value::Object(o) => {
                Value::Object(o.iter().map(|(k, v)| (k.clone(), shape(v))).collect())
            }
            other => other.clone(),
        }
    }

    fn edited(f: impl FnOnce(&mut Value)) -> String {
        let mut v: Value = serde_json::from_str(
            &std::fs::read_to_string(fixture("frame_data000000.json")).unwrap(),
        )
        .unwrap();
        f(&mut v);
        v.to_string()
    }

    #[test]
    fn json_without_camera_pose_is_an_error() {
        let text = edited(|v| {
            v.as_object_mut().unwrap().remove("camera-pose");
        });
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frame_data000007.json");
        std::fs::write(&p, text).unwrap();
        let e = read_frame_data(&p, 1280, 1024).unwrap_err();
        assert!(
            matches!(&e.kind, FormatErrorKind::MissingKey(k) if k == "camera-pose"),
            "{e}"
        );
        assert!(
            e.to_string()
                .contains("frame_data000007.json: missing key `camera-pose`"),
            "{e}"
        );
    }

    #[test]
    fn bad_frame_data_values_are_errors() {
        let p = Path::new("/d/frame_data000001.json");
        let text = edited(|v| v["camera-calibration"]["KL"] = json!([[1.0, 0.0], [0.0, 1.0]]));
        let e = parse_frame_data(&text, p, 1280, 1024).unwrap_err();
        assert!(
            e.to_string()
                .contains("`camera-calibration.KL` is 2x2, expected 3x3"),
            "{e}"
        );
        let text = edited(|v| {
            v["camera-calibration"]
                .as_object_mut()
                .unwrap()
                .remove("DR");
        });
        let e = parse_frame_data(&text, p, 1280, 1024).unwrap_err();
        assert!(
            e.to_string()
                .contains("missing key `camera-calibration.DR`"),
            "{e}"
        );
        let text = edited(|v| v["camera-pose"][0][0] = json!(3.0));
        let e = parse_frame_data(&text, p, 1280, 1024).unwrap_err();
        assert!(matches!(e.kind, FormatErrorKind::NotRigid { .. }), "{e}");
        let text = edited(|v| v["timestamp"] = json!("soon"));
        assert!(
            parse_frame_data(&text, p, 1280, 1024)
                .unwrap_err()
                .to_string()
                .contains("`timestamp` is a string")
        );
        let text = std::fs::read_to_string(fixture("frame_data000000.json")).unwrap();
        let e = parse_frame_data(&text[..text.len() / 2], p, 1280, 1024).unwrap_err();
        assert!(matches!(e.kind, FormatErrorKind::Truncated(_)), "{e}");
        // A row-vector T and a flat distortion list are accepted.
        let text = edited(|v| {
            v["camera-calibration"]["T"] = json!([[-4.0, 0.0, 0.0]]);
            v["camera-calibration"]["DL"] = json!([0.1, 0.0, 0.0, 0.0, 0.0]);
        });
        let fd = parse_frame_data(&text, p, 1280, 1024).unwrap();
        assert_eq!(fd.calibration.right_from_left.translation().x, -4.0);
        assert_eq!(fd.calibration.left_distortion.k1, 0.1);
    }
}
