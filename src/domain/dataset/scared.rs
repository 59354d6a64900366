//! SCARED's per-sequence files (Allan et al., "Stereo correspondence and
//! reconstruction of endoscopic data challenge", 2021): the per-frame
//! `frame_data%06d.json`, the keyframe depth `left_depth_map.tiff`, the
//! stacked `scene_points%06d.tiff`, and where these live in
//! `dataset_N/keyframe_M/` (as files or inside `data/*.tar.gz`).
//!
//! In-memory convention: every XYZ reader here returns unknown points as NaN
//! (SCARED uses NaN in keyframe depth but 0 in scene points); writers of
//! SCARED's formats write 0 for unknown, as SCARED's scene points do.

use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use serde_json::{Value, json};

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
use crate::domain::core::types::{FrameIndex, Grid, XyzImage, xyz_is_valid};
use crate::domain::formats::error::{FormatError, FormatErrorKind, write_atomically};
use crate::domain::formats::opencv_yaml::{
    ROTATION_TOLERANCE, check_shape, distortion_from, pinhole_from_row_major, rigid_from_parts,
    row_major3,
};
use crate::domain::formats::rasters::{read_xyz_tiff, read_xyz_tiff_bytes, write_xyz_tiff};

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
        check_shape(self.path, key, (r, c), &[(rows, cols)])?;
        Ok(data)
    }

    /// 1xn or nx1.
    fn vector(&self, v: &Value, key: &str, n: usize) -> Result<Vec<f64>, FormatError> {
        let (r, c, data) = self.matrix(v, key)?;
        check_shape(self.path, key, (r, c), &[(1, n), (n, 1)])?;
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
        pinhole_from_row_major(self.path, &full, &k, width, height)
    }

    fn distortion(&self, calib: &Value, key: &str) -> Result<Distortion, FormatError> {
        let full = join_key(CALIBRATION_KEY, key);
        Ok(distortion_from(&self.vector(
            self.field(calib, CALIBRATION_KEY, key)?,
            &full,
            5,
        )?))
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
pub(super) fn parse_frame_data(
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
pub(super) fn frame_data_json(fd: &FrameData) -> String {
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

/// The two kinds of per-frame file in a sequence's `data/` folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PerFrameKind {
    /// `frame_data%06d.json`, in `data/frame_data/` or `data/frame_data.tar.gz`.
    FrameData,
    /// `scene_points%06d.tiff`, in `data/scene_points/` or `data/scene_points.tar.gz`.
    ScenePoints,
}

impl PerFrameKind {
    fn stem(self) -> &'static str {
        match self {
            PerFrameKind::FrameData => "frame_data",
            PerFrameKind::ScenePoints => "scene_points",
        }
    }

    fn extension(self) -> &'static str {
        match self {
            PerFrameKind::FrameData => ".json",
            PerFrameKind::ScenePoints => ".tiff",
        }
    }

    /// `frame_data000042.json` / `scene_points000042.tiff`.
    pub fn file_name(self, index: FrameIndex) -> String {
        format!("{}{}{}", self.stem(), index.padded(), self.extension())
    }

    /// The frame index of a file name of this kind (any number of digits;
    /// SCARED uses 6). macOS `._` resource-fork files do not count.
    pub fn parse_name(self, name: &str) -> Option<FrameIndex> {
        let digits = name
            .strip_prefix(self.stem())?
            .strip_suffix(self.extension())?;
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        digits.parse().ok().map(FrameIndex)
    }
}

/// Where a sequence's per-frame files are: a directory of them (as users
/// often unpack SCARED), or SCARED's original `.tar.gz`.
///
/// Members of a tar are matched by file name wherever they sit inside the
/// archive. Reading streams the archive (gzip has no index, so any access is
/// a full pass): small members (`frame_data`) are parsed in memory without
/// touching the disk; large ones (`scene_points`, ~31 MB each) are unpacked
/// to a directory the caller chooses with [`FrameDataSource::materialize`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FrameDataSource {
    Dir(PathBuf),
    Tar(PathBuf),
}

impl FrameDataSource {
    /// `data/<stem>/` if it holds at least one file of `kind`, else
    /// `data/<stem>.tar.gz` if it exists.
    fn locate(data_dir: &Path, kind: PerFrameKind) -> Result<Option<FrameDataSource>, FormatError> {
        let dir = data_dir.join(kind.stem());
        if dir.is_dir() && !FrameDataSource::Dir(dir.clone()).indices(kind)?.is_empty() {
            return Ok(Some(FrameDataSource::Dir(dir)));
        }
        let tar = data_dir.join(format!("{}.tar.gz", kind.stem()));
        Ok(tar.is_file().then_some(FrameDataSource::Tar(tar)))
    }

    pub fn path(&self) -> &Path {
        match self {
            FrameDataSource::Dir(p) | FrameDataSource::Tar(p) => p,
        }
    }

    /// Calls `f(index, name_for_errors, reader)` for every file of `kind`, in
    /// directory order for a directory (sorted by index) and archive order
    /// for a tar. Two files with the same index are an error.
    pub fn for_each<F>(&self, kind: PerFrameKind, mut f: F) -> Result<(), FormatError>
    where
        F: FnMut(FrameIndex, &Path, &mut dyn Read) -> Result<(), FormatError>,
    {
        match self {
            FrameDataSource::Dir(dir) => {
                for index in self.indices(kind)? {
                    let p = dir.join(kind.file_name(index));
                    let mut file = std::fs::File::open(&p).map_err(|e| FormatError::io(&p, e))?;
                    f(index, &p, &mut file)?;
                }
                Ok(())
            }
            FrameDataSource::Tar(tar_path) => {
                let io = |e| FormatError::io(tar_path, e);
                let file = std::fs::File::open(tar_path).map_err(io)?;
                let mut archive =
                    tar::Archive::new(flate2::read::GzDecoder::new(std::io::BufReader::new(file)));
                let mut seen = std::collections::BTreeSet::new();
                for entry in archive.entries().map_err(io)? {
                    let mut entry = entry.map_err(io)?;
                    if !entry.header().entry_type().is_file() {
                        continue;
                    }
                    let member = entry.path().map_err(io)?.into_owned();
                    let Some(name) = member.file_name().and_then(|n| n.to_str()) else {
                        continue;
                    };
                    let Some(index) = kind.parse_name(name) else {
                        continue;
                    };
                    if !seen.insert(index) {
                        return Err(FormatError::invalid(
                            tar_path,
                            format!("two members for frame {index}"),
                        ));
                    }
                    f(index, &tar_path.join(&member), &mut entry)?;
                }
                Ok(())
            }
        }
    }

    /// The frame indices of the files of `kind`, sorted.
    pub fn indices(&self, kind: PerFrameKind) -> Result<Vec<FrameIndex>, FormatError> {
        let mut out = Vec::new();
        match self {
            FrameDataSource::Dir(dir) => {
                let io = |e| FormatError::io(dir, e);
                for entry in std::fs::read_dir(dir).map_err(io)? {
                    let name = entry.map_err(io)?.file_name();
                    out.extend(name.to_str().and_then(|n| kind.parse_name(n)));
                }
            }
            // Listing a tar means reading through it; member data is skipped
            // by the reader, not decoded into memory.
            FrameDataSource::Tar(_) => self.for_each(kind, |index, _, _| {
                out.push(index);
                Ok(())
            })?,
        }
        out.sort();
        if let Some(w) = out.windows(2).find(|w| w[0] == w[1]) {
            return Err(FormatError::invalid(
                self.path(),
                format!("two files for frame {}", w[0]),
            ));
        }
        Ok(out)
    }

    /// Every `frame_data%06d.json`, parsed, sorted by index.
    pub fn read_all_frame_data(
        &self,
        width: u32,
        height: u32,
    ) -> Result<Vec<(FrameIndex, FrameData)>, FormatError> {
        let mut out = Vec::new();
        self.for_each(PerFrameKind::FrameData, |index, name, r| {
            let mut text = String::new();
            r.read_to_string(&mut text)
                .map_err(|e| FormatError::io(name, e))?;
            out.push((index, parse_frame_data(&text, name, width, height)?));
            Ok(())
        })?;
        out.sort_by_key(|(i, _)| *i);
        Ok(out)
    }

    /// Paths of all files of `kind`, sorted by index: the files themselves
    /// for a directory; for a tar, its members unpacked (each atomically) to
    /// `unpack_dir` under their SCARED names.
    pub fn materialize(
        &self,
        kind: PerFrameKind,
        unpack_dir: &Path,
    ) -> Result<Vec<(FrameIndex, PathBuf)>, FormatError> {
        let mut out = Vec::new();
        match self {
            FrameDataSource::Dir(dir) => {
                out.extend(
                    self.indices(kind)?
                        .into_iter()
                        .map(|i| (i, dir.join(kind.file_name(i)))),
                );
            }
            FrameDataSource::Tar(_) => {
                std::fs::create_dir_all(unpack_dir).map_err(|e| FormatError::io(unpack_dir, e))?;
                self.for_each(kind, |index, name, r| {
                    let dest = unpack_dir.join(kind.file_name(index));
                    write_atomically(&dest, |w| {
                        std::io::copy(r, w)
                            .map(drop)
                            .map_err(|e| FormatError::io(name, e))
                    })?;
                    out.push((index, dest));
                    Ok(())
                })?;
                out.sort();
            }
        }
        Ok(out)
    }
}

/// The files of one SCARED sequence directory `dataset_N/keyframe_M/`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SequenceFiles {
    pub dir: PathBuf,
    pub calibration: PathBuf,
    pub left_image: PathBuf,
    pub right_image: PathBuf,
    pub left_depth: PathBuf,
    pub right_depth: Option<PathBuf>,
    pub point_cloud: Option<PathBuf>,
    /// `data/rgb.mp4`; keyframe 5 of a dataset often has none.
    pub video: Option<PathBuf>,
    /// Present whenever `video` is.
    pub frame_data: Option<FrameDataSource>,
    pub scene_points: Option<FrameDataSource>,
}

impl SequenceFiles {
    /// Finds the files of `seq_dir`. The calibration, both keyframe images and
    /// the left keyframe depth are required (all missing ones are named in
    /// one error); a video without frame_data is an error too, since its
    /// frames could not be paired with poses.
    pub fn locate(seq_dir: &Path) -> Result<SequenceFiles, FormatError> {
        if !seq_dir.is_dir() {
            return Err(FormatError::new(seq_dir, FormatErrorKind::Missing));
        }
        let file = |name: &str| Some(seq_dir.join(name)).filter(|p| p.is_file());
        let required = [
            "endoscope_calibration.yaml",
            "Left_Image.png",
            "Right_Image.png",
            "left_depth_map.tiff",
        ];
        let missing: Vec<String> = required
            .iter()
            .filter(|n| file(n).is_none())
            .map(|n| n.to_string())
            .collect();
        if !missing.is_empty() {
            return Err(FormatError::new(
                seq_dir,
                FormatErrorKind::MissingFiles(missing),
            ));
        }
        let data = seq_dir.join("data");
        let files = SequenceFiles {
            dir: seq_dir.to_path_buf(),
            calibration: seq_dir.join(required[0]),
            left_image: seq_dir.join(required[1]),
            right_image: seq_dir.join(required[2]),
            left_depth: seq_dir.join(required[3]),
            right_depth: file("right_depth_map.tiff"),
            point_cloud: file("point_cloud.obj"),
            video: Some(data.join("rgb.mp4")).filter(|p| p.is_file()),
            frame_data: FrameDataSource::locate(&data, PerFrameKind::FrameData)?,
            scene_points: FrameDataSource::locate(&data, PerFrameKind::ScenePoints)?,
        };
        if files.video.is_some() && files.frame_data.is_none() {
            return Err(FormatError::new(
                seq_dir,
                FormatErrorKind::MissingFiles(vec![
                    "data/frame_data.tar.gz (or data/frame_data/)".to_string(),
                ]),
            ));
        }
        Ok(files)
    }

    /// The eye image size, from `Left_Image.png`'s header (SCARED: 1280x1024;
    /// synthetic data may be smaller, so never assume).
    pub fn image_size(&self) -> Result<(u32, u32), FormatError> {
        image::image_dimensions(&self.left_image).map_err(|e| match e {
            image::ImageError::IoError(io) => FormatError::io(&self.left_image, io),
            e => FormatError::new(&self.left_image, FormatErrorKind::Png(e)),
        })
    }

    /// Sorted frame_data indices; empty when the sequence has none.
    pub fn frame_data_indices(&self) -> Result<Vec<FrameIndex>, FormatError> {
        match &self.frame_data {
            Some(src) => src.indices(PerFrameKind::FrameData),
            None => Ok(Vec::new()),
        }
    }
}

/// Puts Z in channel 2, judging by the data: Z is the channel with the
/// largest positive mean over points that are finite and not all-zero (in an
/// endoscope's view everything is in front of the camera, while X and Y
/// straddle the optical axis). Some SCARED readers and writers go through
/// OpenCV's BGR order and store Z, Y, X; this undoes that. An image without
/// such points is left alone.
fn orient_xyz(path: &Path, img: &mut XyzImage) -> Result<(), FormatError> {
    let (mut sum, mut n) = ([0.0f64; 3], 0usize);
    for p in img
        .data
        .iter()
        .filter(|p| p.iter().all(|c| c.is_finite()) && p.iter().any(|&c| c != 0.0))
    {
        for c in 0..3 {
            sum[c] += p[c] as f64;
        }
        n += 1;
    }
    if n == 0 {
        return Ok(());
    }
    let mean = sum.map(|s| s / n as f64);
    let z = (0..3)
        .max_by(|&a, &b| mean[a].total_cmp(&mean[b]))
        .expect("three channels");
    let ambiguous = |why: String| FormatError::new(path, FormatErrorKind::AmbiguousChannels(why));
    if mean[z] <= 0.0 {
        return Err(ambiguous(format!(
            "no channel has a positive mean (means {mean:?})"
        )));
    }
    match z {
        2 => Ok(()),
        0 => {
            img.data.iter_mut().for_each(|p| p.swap(0, 2));
            Ok(())
        }
        _ => Err(ambiguous(format!(
            "the middle channel has the largest mean (means {mean:?})"
        ))),
    }
}

/// Marks every invalid point (non-finite, all-zero, or not in front of the
/// camera) as NaN, and returns the number of valid points.
fn invalid_to_nan(img: &mut XyzImage) -> usize {
    let mut valid = 0;
    for p in &mut img.data {
        if xyz_is_valid(p) {
            valid += 1;
        } else {
            *p = [f32::NAN; 3];
        }
    }
    valid
}

/// SCARED's keyframe depth `left_depth_map.tiff` / `right_depth_map.tiff`:
/// float32 H x W x 3, XYZ in that camera's frame (mm), unknown = NaN. Channel
/// order is checked by the data (see `orient_xyz`). A map without a single
/// valid point is an error.
pub fn read_keyframe_depth(path: &Path) -> Result<XyzImage, FormatError> {
    let mut img = read_xyz_tiff(path)?;
    orient_xyz(path, &mut img)?;
    if invalid_to_nan(&mut img) == 0 {
        return Err(FormatError::new(path, FormatErrorKind::NoValidDepth));
    }
    Ok(img)
}

/// SCARED's `scene_points%06d.tiff`: float32 2H x W x 3, the left camera's
/// points on top and the right camera's below, unknown = 0. Returns (left,
/// right) with Z in channel 2 (checked by the data) and unknown = NaN. A frame
/// with no valid point is returned as such, not rejected: the caller decides.
pub fn read_scene_points(path: &Path) -> Result<(XyzImage, XyzImage), FormatError> {
    split_scene_points(path, read_xyz_tiff(path)?)
}

/// [`read_scene_points`] of a file held in memory (an archive member);
/// `name` is what errors call it.
pub fn read_scene_points_bytes(
    name: &Path,
    bytes: &[u8],
) -> Result<(XyzImage, XyzImage), FormatError> {
    split_scene_points(name, read_xyz_tiff_bytes(name, bytes)?)
}

fn split_scene_points(path: &Path, mut img: XyzImage) -> Result<(XyzImage, XyzImage), FormatError> {
    if !img.height.is_multiple_of(2) {
        return Err(FormatError::new(
            path,
            FormatErrorKind::WrongShape {
                expected: "an even height (left points on top of right points)".to_string(),
                found: format!("{}x{}", img.width, img.height),
            },
        ));
    }
    orient_xyz(path, &mut img)?;
    invalid_to_nan(&mut img);
    let (w, h) = (img.width, img.height / 2);
    let right = img.data.split_off(w as usize * h as usize);
    Ok((Grid::from_vec(w, h, img.data), Grid::from_vec(w, h, right)))
}

/// Writes a SCARED-style stacked `scene_points%06d.tiff` (left on top, XYZ
/// order, invalid points as 0).
pub fn write_scene_points_stacked(
    path: &Path,
    left: &XyzImage,
    right: &XyzImage,
) -> Result<(), FormatError> {
    if (left.width, left.height) != (right.width, right.height) {
        return Err(FormatError::new(
            path,
            FormatErrorKind::WrongShape {
                expected: format!("right points {}x{} like the left", left.width, left.height),
                found: format!("{}x{}", right.width, right.height),
            },
        ));
    }
    let data = left
        .data
        .iter()
        .chain(&right.data)
        .map(|p| if xyz_is_valid(p) { *p } else { [0.0; 3] })
        .collect();
    write_xyz_tiff(path, &Grid::from_vec(left.width, 2 * left.height, data))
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

    fn xyz(w: u32, h: u32, z0: f32) -> XyzImage {
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = (
                    (i % w) as f32 - w as f32 / 2.0,
                    (i / w) as f32 - h as f32 / 2.0,
                );
                [x * 0.1, y * 0.1, z0 + i as f32 * 0.01]
            })
            .collect();
        Grid::from_vec(w, h, data)
    }

    fn flat(img: &XyzImage) -> Vec<u32> {
        img.data
            .iter()
            .flatten()
            .map(|v| if v.is_nan() { u32::MAX } else { v.to_bits() })
            .collect()
    }

    #[test]
    fn keyframe_depth_reads_nan_unknown() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("left_depth_map.tiff");
        let mut img = xyz(8, 6, 50.0);
        img.data[3] = [f32::NAN; 3];
        img.data[4] = [0.0; 3];
        write_xyz_tiff(&p, &img).unwrap();
        let back = read_keyframe_depth(&p).unwrap();
        assert!(
            back.data[3][2].is_nan() && back.data[4][2].is_nan(),
            "zero must become nan"
        );
        assert_eq!(back.data[5], img.data[5]);
        assert_eq!(back.data.iter().filter(|p| xyz_is_valid(p)).count(), 46);
    }

    #[test]
    fn all_nan_depth_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("left_depth_map.tiff");
        write_xyz_tiff(&p, &Grid::filled(8, 6, [f32::NAN; 3])).unwrap();
        let e = read_keyframe_depth(&p).unwrap_err();
        assert!(matches!(e.kind, FormatErrorKind::NoValidDepth), "{e}");
        assert!(
            e.to_string()
                .contains("left_depth_map.tiff: depth map has no valid pixel"),
            "{e}"
        );
    }

    /// Regression test: readers that go through OpenCV's BGR order get Z
    /// first; we detect it by the data instead of trusting the order.
    #[test]
    fn reversed_channels_are_detected_by_data() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scene_points000000.tiff");
        let (left, right) = (xyz(6, 4, 40.0), xyz(6, 4, 45.0));
        let mut stacked: Vec<[f32; 3]> = left
            .data
            .iter()
            .chain(&right.data)
            .map(|p| [p[2], p[1], p[0]])
            .collect();
        stacked[0] = [0.0; 3];
        write_xyz_tiff(&p, &Grid::from_vec(6, 8, stacked)).unwrap();
        let (l, r) = read_scene_points(&p).unwrap();
        assert!(l.data[0][2].is_nan(), "0 is unknown in scene points");
        assert_eq!(l.data[1..], left.data[1..]);
        assert_eq!(r.data, right.data);
        // Z in the middle cannot be told apart from a broken file.
        let mid: Vec<[f32; 3]> = left.data.iter().map(|p| [p[0], p[2], p[1]]).collect();
        write_xyz_tiff(&p, &Grid::from_vec(6, 4, mid)).unwrap();
        let e = read_keyframe_depth(&p).unwrap_err();
        assert!(
            matches!(e.kind, FormatErrorKind::AmbiguousChannels(_)),
            "{e}"
        );
    }

    /// A depth map written the way SCARED-era python code writes one
    /// (`cv2.imwrite` of an H x W x 3 float32 XYZ array, which OpenCV stores
    /// in its BGR order): we must recover X, Y, Z.
    #[test]
    fn reads_depth_written_by_opencv() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("left_depth_map.tiff");
        crate::domain::test_support::run_python_cv2(
            r#"
import sys, cv2, numpy as np
ys, xs = np.mgrid[0:6, 0:8].astype(np.float32)
a = np.dstack([xs - 4, ys - 3, 50 + xs + ys * 8]).astype(np.float32)
a[0, 0] = np.nan
assert cv2.imwrite(sys.argv[1], a)
"#,
            &p,
        );
        let d = read_keyframe_depth(&p).unwrap();
        assert_eq!((d.width, d.height), (8, 6));
        assert!(d.get(0, 0)[2].is_nan());
        assert_eq!(*d.get(3, 2), [3.0 - 4.0, 2.0 - 3.0, 50.0 + 3.0 + 16.0]);
    }

    #[test]
    fn scene_points_round_trip_and_shape_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("scene_points000001.tiff");
        let (mut left, right) = (xyz(6, 4, 40.0), xyz(6, 4, 45.0));
        left.data[2] = [f32::NAN; 3];
        write_scene_points_stacked(&p, &left, &right).unwrap();
        let raw = read_xyz_tiff(&p).unwrap();
        assert_eq!((raw.width, raw.height), (6, 8));
        assert_eq!(
            raw.data[2], [0.0; 3],
            "unknown is written as 0, as SCARED does"
        );
        let (l, r) = read_scene_points(&p).unwrap();
        assert_eq!(flat(&l), flat(&left));
        assert_eq!(flat(&r), flat(&right));
        let e = write_scene_points_stacked(&p, &left, &xyz(6, 3, 1.0)).unwrap_err();
        assert!(matches!(e.kind, FormatErrorKind::WrongShape { .. }));
        write_xyz_tiff(&p, &xyz(6, 5, 40.0)).unwrap();
        let e = read_scene_points(&p).unwrap_err();
        assert!(
            e.to_string().contains("even height") && e.to_string().contains("6x5"),
            "{e}"
        );
    }

    /// A fake sequence: required files (images are tiny PNGs), frame_data as
    /// a directory or a tar.gz with `n` frames.
    fn make_sequence(root: &Path, n: u32, as_tar: bool) -> PathBuf {
        let seq = root.join("dataset_8").join("keyframe_1");
        let data = seq.join("data");
        std::fs::create_dir_all(&data).unwrap();
        crate::domain::formats::opencv_yaml::write_calibration(
            &seq.join("endoscope_calibration.yaml"),
            &crate::domain::test_support::dataset8_calibration(),
        )
        .unwrap();
        let png = crate::domain::core::types::Grid::filled(64, 48, [1u8, 2, 3]);
        crate::domain::formats::rasters::write_rgb_png(&seq.join("Left_Image.png"), &png).unwrap();
        crate::domain::formats::rasters::write_rgb_png(&seq.join("Right_Image.png"), &png).unwrap();
        write_xyz_tiff(&seq.join("left_depth_map.tiff"), &xyz(64, 48, 50.0)).unwrap();
        let fd = read_frame_data(&fixture("frame_data000000.json"), 1280, 1024).unwrap();
        let json = |k: u32| {
            frame_data_json(&FrameData {
                timestamp_us: fd.timestamp_us + k as i64 * 40_000,
                ..fd
            })
        };
        if as_tar {
            let f = std::fs::File::create(data.join("frame_data.tar.gz")).unwrap();
            let mut b = tar::Builder::new(flate2::write::GzEncoder::new(
                f,
                flate2::Compression::fast(),
            ));
            let mut add = |name: String, body: &[u8]| {
                let mut h = tar::Header::new_gnu();
                h.set_size(body.len() as u64);
                h.set_mode(0o644);
                h.set_cksum();
                b.append_data(&mut h, name, body).unwrap();
            };
            // Reverse order and a leading directory, as archives come; plus
            // junk that must be ignored.
            for k in (0..n).rev() {
                add(
                    format!("frame_data/frame_data{k:06}.json"),
                    json(k).as_bytes(),
                );
            }
            add("frame_data/._frame_data000000.json".to_string(), b"junk");
            add("frame_data/notes.txt".to_string(), b"junk");
            b.into_inner().unwrap().finish().unwrap();
        } else {
            std::fs::create_dir(data.join("frame_data")).unwrap();
            for k in 0..n {
                std::fs::write(
                    data.join("frame_data")
                        .join(format!("frame_data{k:06}.json")),
                    json(k),
                )
                .unwrap();
            }
        }
        seq
    }

    #[test]
    fn locates_sequence_files_with_frame_data_dir_or_tar() {
        let dir = tempfile::tempdir().unwrap();
        let from_dir =
            SequenceFiles::locate(&make_sequence(&dir.path().join("a"), 3, false)).unwrap();
        let from_tar =
            SequenceFiles::locate(&make_sequence(&dir.path().join("b"), 3, true)).unwrap();
        assert!(
            matches!(&from_dir.frame_data, Some(FrameDataSource::Dir(p)) if p.ends_with("data/frame_data"))
        );
        assert!(
            matches!(&from_tar.frame_data, Some(FrameDataSource::Tar(p)) if p.ends_with("frame_data.tar.gz"))
        );
        assert_eq!(from_tar.video, None);
        assert_eq!(from_tar.right_depth, None);
        assert_eq!(from_tar.scene_points, None);
        assert_eq!(from_tar.image_size().unwrap(), (64, 48));
        let want: Vec<FrameIndex> = (0..3).map(FrameIndex).collect();
        assert_eq!(from_dir.frame_data_indices().unwrap(), want);
        assert_eq!(from_tar.frame_data_indices().unwrap(), want);
        let a = from_dir
            .frame_data
            .as_ref()
            .unwrap()
            .read_all_frame_data(64, 48)
            .unwrap();
        let b = from_tar
            .frame_data
            .as_ref()
            .unwrap()
            .read_all_frame_data(64, 48)
            .unwrap();
        assert_eq!(a, b);
        assert_eq!(
            a.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
            want,
            "sorted although the tar is reversed"
        );
        assert_eq!(a[2].1.timestamp_us - a[0].1.timestamp_us, 80_000);
        // Unpacking to disk gives the same files under SCARED's names.
        let out = dir.path().join("unpacked");
        let files = from_tar
            .frame_data
            .as_ref()
            .unwrap()
            .materialize(PerFrameKind::FrameData, &out)
            .unwrap();
        assert_eq!(files[1], (FrameIndex(1), out.join("frame_data000001.json")));
        assert_eq!(read_frame_data(&files[1].1, 64, 48).unwrap(), a[1].1);
        assert_eq!(
            std::fs::read_dir(&out).unwrap().count(),
            3,
            "junk members not unpacked"
        );
    }

    #[test]
    fn bad_member_in_tar_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let seq = make_sequence(dir.path(), 2, false);
        let fd_dir = seq.join("data/frame_data");
        let text = std::fs::read_to_string(fd_dir.join("frame_data000001.json")).unwrap();
        let v: Value = serde_json::from_str(&text).unwrap();
        let mut v = v.as_object().unwrap().clone();
        v.remove("camera-pose");
        std::fs::write(
            fd_dir.join("frame_data000001.json"),
            Value::Object(v).to_string(),
        )
        .unwrap();
        let files = SequenceFiles::locate(&seq).unwrap();
        let e = files
            .frame_data
            .unwrap()
            .read_all_frame_data(64, 48)
            .unwrap_err();
        assert!(
            e.to_string()
                .contains("frame_data000001.json: missing key `camera-pose`"),
            "{e}"
        );
    }

    #[test]
    fn truncated_tar_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let seq = make_sequence(dir.path(), 20, true);
        let tar = seq.join("data/frame_data.tar.gz");
        let bytes = std::fs::read(&tar).unwrap();
        std::fs::write(&tar, &bytes[..bytes.len() / 2]).unwrap();
        let e = SequenceFiles::locate(&seq)
            .unwrap()
            .frame_data_indices()
            .unwrap_err();
        assert!(e.to_string().contains("frame_data.tar.gz"), "{e}");
    }

    #[test]
    fn missing_required_files_are_all_named() {
        let dir = tempfile::tempdir().unwrap();
        let seq = make_sequence(dir.path(), 1, false);
        std::fs::remove_file(seq.join("Right_Image.png")).unwrap();
        std::fs::remove_file(seq.join("left_depth_map.tiff")).unwrap();
        let e = SequenceFiles::locate(&seq).unwrap_err().to_string();
        assert!(
            e.ends_with("missing required files: Right_Image.png, left_depth_map.tiff"),
            "{e}"
        );
        let seq = make_sequence(&dir.path().join("v"), 1, false);
        std::fs::remove_dir_all(seq.join("data/frame_data")).unwrap();
        std::fs::write(seq.join("data/rgb.mp4"), b"").unwrap();
        let e = SequenceFiles::locate(&seq).unwrap_err().to_string();
        assert!(e.contains("data/frame_data.tar.gz"), "{e}");
    }

    #[test]
    fn per_frame_names_parse_and_format() {
        let k = PerFrameKind::ScenePoints;
        assert_eq!(k.file_name(FrameIndex(42)), "scene_points000042.tiff");
        assert_eq!(
            k.parse_name("scene_points000042.tiff"),
            Some(FrameIndex(42))
        );
        assert_eq!(k.parse_name("scene_points.tiff"), None);
        assert_eq!(k.parse_name("scene_points0000x2.tiff"), None);
        assert_eq!(
            PerFrameKind::FrameData.parse_name("scene_points000042.tiff"),
            None
        );
        assert_eq!(
            PerFrameKind::FrameData.parse_name("._frame_data000001.json"),
            None
        );
    }
}
