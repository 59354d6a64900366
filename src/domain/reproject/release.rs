//! The SCARED-C release layout (Han et al., SCARED-C; the published dataset
//! on HuggingFace), per sequence directory:
//!
//! ```text
//! rgb_frames/frame%06d.png            left frames, 8-bit RGB
//! scene_points/scene_points%06d.tiff  XYZ float32, mm, that frame's left camera, invalid = 0
//! depth/depth%06d.exr                 single-channel float32 Z (mm), invalid = 0
//! frame_data/frame_data%06d.json      SCARED's keys, with corrected poses
//! intrinsics.yaml                     OpenCV FileStorage: the left camera
//! frame_log.json                      registered and excluded frames
//! ```
//!
//! Frame numbers are SCARED's 0-based video indices throughout.
//!
//! The release profile ([`ReleaseProfile`]) decides what is published. `full`
//! is the layout above plus `original/` (SCARED's or the kinematic labels in
//! the same formats). `compact`, the default, publishes no file that is
//! another form of a published one: `scene_points/` is its depth on the
//! pixel rays (`X = (u - cx)·Z/fx`, `Y = (v - cy)·Z/fy` in float32 with
//! `f32(1/fx)`, pixel centres at integer `u, v`: bit for bit what the
//! reprojector wrote, `domain::reproject::reprojector`), and `original/` is
//! made again from the user's own SCARED files. Both stay in the cache as
//! cache-only outputs, which the eval and stereo stages read.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics};
use crate::domain::core::types::{DepthMap, FrameIndex, Grid, XyzImage, xyz_is_valid};
use crate::domain::formats::error::{FormatError, FormatErrorKind, write_atomically};
use crate::domain::formats::opencv_yaml::{
    FileStorage, distortion_from, pinhole_from_row_major, row_major3,
};
use crate::domain::formats::rasters::{write_depth_exr, write_xyz_tiff_deflate};
use crate::domain::reproject::label_quality::PairedComparison;
use crate::domain::reproject::original_labels::OriginalLabels;
use crate::domain::reproject::stereo_agreement::{FrameStereo, StereoReference};

/// The paths of one sequence's release files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReleasePaths {
    root: PathBuf,
    /// Where `scene_points/` goes: `root`, or (a compact release) the same
    /// relative place below the task's cache-only outputs.
    scene_points_root: PathBuf,
}

impl ReleasePaths {
    pub fn new(sequence_dir: &Path) -> Self {
        ReleasePaths {
            root: sequence_dir.to_path_buf(),
            scene_points_root: sequence_dir.to_path_buf(),
        }
    }

    /// The same paths with `scene_points/` below `dir` instead of the root.
    pub fn with_scene_points_under(mut self, dir: &Path) -> Self {
        self.scene_points_root = dir.to_path_buf();
        self
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn rgb_frame(&self, i: FrameIndex) -> PathBuf {
        self.root
            .join("rgb_frames")
            .join(format!("frame{}.png", i.padded()))
    }

    pub fn scene_points(&self, i: FrameIndex) -> PathBuf {
        self.scene_points_root
            .join("scene_points")
            .join(format!("scene_points{}.tiff", i.padded()))
    }

    pub fn depth(&self, i: FrameIndex) -> PathBuf {
        self.root
            .join("depth")
            .join(format!("depth{}.exr", i.padded()))
    }

    pub fn frame_data(&self, i: FrameIndex) -> PathBuf {
        self.root
            .join("frame_data")
            .join(format!("frame_data{}.json", i.padded()))
    }

    pub fn intrinsics(&self) -> PathBuf {
        self.root.join("intrinsics.yaml")
    }

    pub fn frame_log(&self) -> PathBuf {
        self.root.join("frame_log.json")
    }

    /// Creates the root and its four per-frame directories.
    pub fn create_dirs(&self) -> Result<(), FormatError> {
        let dirs = ["rgb_frames", "depth", "frame_data"].map(|d| self.root.join(d));
        for p in dirs
            .iter()
            .chain([&self.scene_points_root.join("scene_points")])
        {
            std::fs::create_dir_all(p).map_err(|e| FormatError::io(p, e))?;
        }
        Ok(())
    }
}

/// Which files a release publishes (the `profile` param of the `reproject`
/// and `stereo` stages).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReleaseProfile {
    /// Nothing stored twice in another form: about 15 MB per 1280x1024
    /// frame (docs/GUIDE.md, "Full scale"); the rest is derived by a
    /// formula (`python/scaredc_data`) or kept in the cache.
    #[default]
    Compact,
    /// Every file a reader may want: scene points, `original/`, the stereo
    /// release's depth and rectified pair.
    Full,
}

/// Writes release scene points: XYZ float32 TIFF (Deflate, lossless) with
/// every invalid point (NaN, zero, behind the camera) stored as 0, SCARED's
/// convention.
pub fn write_release_scene_points(path: &Path, xyz: &XyzImage) -> Result<(), FormatError> {
    let data = xyz
        .data
        .iter()
        .map(|p| if xyz_is_valid(p) { *p } else { [0.0; 3] })
        .collect();
    write_xyz_tiff_deflate(path, &Grid::from_vec(xyz.width, xyz.height, data))
}

/// Writes a release depth map: EXR channel `Y`, every invalid depth (NaN,
/// infinite, not positive) stored as 0.
pub fn write_release_depth(path: &Path, depth: &DepthMap) -> Result<(), FormatError> {
    let data = depth
        .data
        .iter()
        .map(|&z| if z.is_finite() && z > 0.0 { z } else { 0.0 })
        .collect();
    write_depth_exr(path, &Grid::from_vec(depth.width, depth.height, data))
}

/// What happened to one frame of a sequence.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FrameStatus {
    /// Has a corrected pose and depth in the release.
    Registered,
    /// Left out, and why (e.g. "not registered by colmap").
    Excluded(String),
}

/// A frame logged twice.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error("frame {0} is already in the frame log")]
pub struct FrameLogConflict(pub FrameIndex);

/// `frame_log.json`: every frame of a sequence, registered or excluded with
/// a reason. Kept sorted by frame, so the file is deterministic.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FrameLog {
    frames: BTreeMap<FrameIndex, FrameStatus>,
    quality: BTreeMap<FrameIndex, LabelQuality>,
    /// Where the original labels came from (and how far the kinematic
    /// reprojection is from shipped ones).
    pub original_labels: Option<OriginalLabels>,
    /// The paired test of corrected against original label scores.
    pub label_comparison: Option<PairedComparison>,
    /// Every measured frame's labels against its own stereo depth, by frame.
    pub stereo_agreement: Vec<FrameStereo>,
    /// What those are judged against (the keyframe's scan / stereo, or a
    /// fallback); `None` when nothing was measured.
    pub stereo_reference: Option<StereoReference>,
}

/// A frame's label quality without ground truth: the photometric score
/// (`domain::reproject::label_quality`, local ZNCC, 1 = perfect) of its corrected and
/// of its original depth label (SCARED's shipped scene points, or the
/// kinematic reprojection where none ship: `FrameLog::original_labels`);
/// `None` where it cannot be scored.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelQuality {
    pub corrected: Option<f64>,
    pub original: Option<f64>,
}

/// The file form: `{"registered": [..], "excluded": [{"frame", "reason"}],
/// "label_quality": [{"frame", "corrected", "original"}], "original_labels":
/// {..}, "label_comparison": {..}, "stereo_agreement": [{"frame", "corners",
/// "matches", "median_abs_dy_px", "corrected", "original"}], "stereo_reference":
/// {"source", "count", "median_ratio", "log_spread", "median_ratio_se",
/// "keyframe_samples"}}` (the last five left out when empty; `corrected`/`original`
/// of the stereo agreement are `{"count", "median_ratio", "log_spread",
/// "median_ratio_se"}`: label / stereo depth over the frame's matches, judged
/// relative to the reference, `domain::reproject::stereo_agreement`).
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameLogFile {
    registered: Vec<FrameIndex>,
    excluded: Vec<ExcludedFrame>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    label_quality: Vec<FrameQuality>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    original_labels: Option<OriginalLabels>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    label_comparison: Option<PairedComparison>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    stereo_agreement: Vec<FrameStereo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    stereo_reference: Option<StereoReference>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameQuality {
    frame: FrameIndex,
    corrected: Option<f64>,
    original: Option<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExcludedFrame {
    frame: FrameIndex,
    reason: String,
}

impl FrameLog {
    pub fn new() -> Self {
        FrameLog::default()
    }

    pub fn register(&mut self, frame: FrameIndex) -> Result<(), FrameLogConflict> {
        self.insert(frame, FrameStatus::Registered)
    }

    pub fn exclude(&mut self, frame: FrameIndex, reason: &str) -> Result<(), FrameLogConflict> {
        self.insert(frame, FrameStatus::Excluded(reason.to_string()))
    }

    fn insert(&mut self, frame: FrameIndex, status: FrameStatus) -> Result<(), FrameLogConflict> {
        if self.frames.contains_key(&frame) {
            return Err(FrameLogConflict(frame));
        }
        self.frames.insert(frame, status);
        Ok(())
    }

    /// Records the label quality of a frame.
    pub fn set_quality(&mut self, frame: FrameIndex, q: LabelQuality) {
        self.quality.insert(frame, q);
    }

    /// Label quality by frame, ascending.
    pub fn quality(&self) -> &BTreeMap<FrameIndex, LabelQuality> {
        &self.quality
    }

    pub fn status(&self, frame: FrameIndex) -> Option<&FrameStatus> {
        self.frames.get(&frame)
    }

    /// Registered frames, ascending.
    pub fn registered(&self) -> Vec<FrameIndex> {
        self.frames
            .iter()
            .filter(|(_, s)| **s == FrameStatus::Registered)
            .map(|(f, _)| *f)
            .collect()
    }

    /// Excluded frames with their reasons, ascending.
    pub fn excluded(&self) -> Vec<(FrameIndex, &str)> {
        self.frames
            .iter()
            .filter_map(|(f, s)| match s {
                FrameStatus::Excluded(r) => Some((*f, r.as_str())),
                FrameStatus::Registered => None,
            })
            .collect()
    }

    pub fn to_json(&self) -> String {
        let file = FrameLogFile {
            registered: self.registered(),
            excluded: self
                .excluded()
                .into_iter()
                .map(|(frame, reason)| ExcludedFrame {
                    frame,
                    reason: reason.to_string(),
                })
                .collect(),
            label_quality: self
                .quality
                .iter()
                .map(|(f, q)| FrameQuality {
                    frame: *f,
                    corrected: q.corrected,
                    original: q.original,
                })
                .collect(),
            original_labels: self.original_labels.clone(),
            label_comparison: self.label_comparison.clone(),
            stereo_agreement: self.stereo_agreement.clone(),
            stereo_reference: self.stereo_reference,
        };
        serde_json::to_string_pretty(&file).expect("frame log serialises")
    }

    pub fn write(&self, path: &Path) -> Result<(), FormatError> {
        let text = self.to_json();
        write_atomically(path, |w| {
            std::io::Write::write_all(w, text.as_bytes()).map_err(|e| FormatError::io(path, e))
        })
    }

    /// Reads `frame_log.json`; a frame listed twice is an error.
    pub fn read(path: &Path) -> Result<FrameLog, FormatError> {
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        let file: FrameLogFile = serde_json::from_str(&text)
            .map_err(|e| FormatError::new(path, FormatErrorKind::Json(e)))?;
        let mut log = FrameLog::new();
        let conflict =
            |FrameLogConflict(f)| FormatError::invalid(path, format!("frame {f} is listed twice"));
        for f in file.registered {
            log.register(f).map_err(conflict)?;
        }
        for e in file.excluded {
            log.exclude(e.frame, &e.reason).map_err(conflict)?;
        }
        for q in file.label_quality {
            let quality = LabelQuality {
                corrected: q.corrected,
                original: q.original,
            };
            log.set_quality(q.frame, quality);
        }
        log.original_labels = file.original_labels;
        log.label_comparison = file.label_comparison;
        log.stereo_agreement = file.stereo_agreement;
        log.stereo_reference = file.stereo_reference;
        Ok(log)
    }
}

/// Keys of `intrinsics.yaml` (the names OpenCV's calibration sample writes).
const WIDTH_KEY: &str = "image_width";
const HEIGHT_KEY: &str = "image_height";
const CAMERA_KEY: &str = "camera_matrix";
const DISTORTION_KEY: &str = "distortion_coefficients";
const CONVENTION_KEY: &str = "pixel_convention";
const CONVENTION: &str = "opencv: the centre of the top-left pixel is at (0, 0)";

/// The comment at the top of `intrinsics.yaml`: how the labels relate to
/// the camera (the images are raw, distorted video; the labels are not).
pub const INTRINSICS_COMMENT: [&str; 3] = [
    "The depth and scene-point labels were projected with camera_matrix alone, without",
    "distortion: label pixel (u, v) holds the point on the ray K^-1 (u, v, 1). The RGB",
    "frames are the raw (distorted) video; distortion_coefficients describe them.",
];

/// Writes `intrinsics.yaml`: image size, 3x3 camera matrix and 1x5
/// distortion (k1 k2 p1 p2 k3), in OpenCV's pixel convention, readable with
/// `cv2.FileStorage`, with [`INTRINSICS_COMMENT`] on top.
pub fn write_intrinsics_yaml(
    path: &Path,
    camera: &PinholeIntrinsics,
    distortion: &Distortion,
) -> Result<(), FormatError> {
    write_intrinsics_yaml_commented(path, camera, distortion, &INTRINSICS_COMMENT)
}

/// [`write_intrinsics_yaml`] with another comment on top (the keyframe's
/// labels relate to the camera differently: `domain::keyframe::release`).
pub fn write_intrinsics_yaml_commented(
    path: &Path,
    camera: &PinholeIntrinsics,
    distortion: &Distortion,
    comment: &[&str],
) -> Result<(), FormatError> {
    let mut fs = FileStorage::new();
    for c in comment {
        fs.add_comment(c);
    }
    fs.set_int(WIDTH_KEY, camera.width.into());
    fs.set_int(HEIGHT_KEY, camera.height.into());
    fs.set_matrix(CAMERA_KEY, 3, 3, &row_major3(&camera.matrix()));
    fs.set_matrix(DISTORTION_KEY, 1, 5, &distortion.to_array());
    fs.set_string(CONVENTION_KEY, CONVENTION);
    fs.write(path)
}

/// Reads what [`write_intrinsics_yaml`] writes.
pub fn read_intrinsics_yaml(path: &Path) -> Result<(PinholeIntrinsics, Distortion), FormatError> {
    let fs = FileStorage::read(path)?;
    let size = |key: &str| -> Result<u32, FormatError> {
        let v = fs.int(key)?;
        u32::try_from(v).ok().filter(|&v| v > 0).ok_or_else(|| {
            FormatError::invalid(path, format!("`{key}` is {v}, not a positive image size"))
        })
    };
    let (w, h) = (size(WIDTH_KEY)?, size(HEIGHT_KEY)?);
    let camera = pinhole_from_row_major(path, CAMERA_KEY, &fs.matrix(CAMERA_KEY, 3, 3)?, w, h)?;
    Ok((camera, distortion_from(&fs.vector(DISTORTION_KEY, 5)?)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::formats::rasters::{read_depth_exr, read_xyz_tiff};
    use crate::domain::test_support::run_python_cv2;

    #[test]
    fn release_paths_are_zero_based_scared_c_names() {
        let r = ReleasePaths::new(Path::new("/out/dataset_1/keyframe_2"));
        let i = FrameIndex(0);
        assert_eq!(
            r.rgb_frame(i),
            Path::new("/out/dataset_1/keyframe_2/rgb_frames/frame000000.png")
        );
        assert_eq!(
            r.scene_points(FrameIndex(12)),
            Path::new("/out/dataset_1/keyframe_2/scene_points/scene_points000012.tiff")
        );
        assert_eq!(
            r.depth(i),
            Path::new("/out/dataset_1/keyframe_2/depth/depth000000.exr")
        );
        assert_eq!(
            r.frame_data(i),
            Path::new("/out/dataset_1/keyframe_2/frame_data/frame_data000000.json")
        );
        assert_eq!(
            r.intrinsics(),
            Path::new("/out/dataset_1/keyframe_2/intrinsics.yaml")
        );
        assert_eq!(
            r.frame_log(),
            Path::new("/out/dataset_1/keyframe_2/frame_log.json")
        );
    }

    #[test]
    fn release_rasters_store_invalid_as_zero_and_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let r = ReleasePaths::new(dir.path());
        r.create_dirs().unwrap();
        let xyz = Grid::from_vec(
            3,
            1,
            vec![[1.0, 2.0, 50.0], [f32::NAN; 3], [1.0, 1.0, -3.0]],
        );
        write_release_scene_points(&r.scene_points(FrameIndex(4)), &xyz).unwrap();
        let back = read_xyz_tiff(&r.scene_points(FrameIndex(4))).unwrap();
        assert_eq!(back.data, vec![[1.0, 2.0, 50.0], [0.0; 3], [0.0; 3]]);
        let d = Grid::from_vec(4, 1, vec![51.25, f32::NAN, -1.0, f32::INFINITY]);
        write_release_depth(&r.depth(FrameIndex(4)), &d).unwrap();
        assert_eq!(
            read_depth_exr(&r.depth(FrameIndex(4))).unwrap().data,
            vec![51.25, 0.0, 0.0, 0.0]
        );
        // Already-normalised data round-trips exactly.
        write_release_depth(
            &r.depth(FrameIndex(5)),
            &Grid::from_vec(2, 1, vec![0.0, 1e-3]),
        )
        .unwrap();
        assert_eq!(
            read_depth_exr(&r.depth(FrameIndex(5))).unwrap().data,
            vec![0.0, 1e-3]
        );
    }

    #[test]
    fn frame_log_is_sorted_round_trips_and_rejects_conflicts() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frame_log.json");
        let mut log = FrameLog::new();
        log.register(FrameIndex(5)).unwrap();
        log.exclude(FrameIndex(2), "not registered by colmap")
            .unwrap();
        log.register(FrameIndex(0)).unwrap();
        assert_eq!(
            log.register(FrameIndex(2)),
            Err(FrameLogConflict(FrameIndex(2)))
        );
        assert_eq!(log.registered(), vec![FrameIndex(0), FrameIndex(5)]);
        assert_eq!(
            log.excluded(),
            vec![(FrameIndex(2), "not registered by colmap")]
        );
        log.write(&p).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(
            v,
            serde_json::json!({"registered": [0, 5], "excluded": [{"frame": 2, "reason": "not registered by colmap"}]})
        );
        assert_eq!(FrameLog::read(&p).unwrap(), log);
        std::fs::write(&p, r#"{"registered": [1, 1], "excluded": []}"#).unwrap();
        let e = FrameLog::read(&p).unwrap_err().to_string();
        assert!(
            e.contains("frame_log.json") && e.contains("frame 1 is listed twice"),
            "{e}"
        );
    }

    fn camera() -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: 1280,
            height: 1024,
            fx: 1035.25,
            fy: 1035.0625,
            cx: 596.955017,
            cy: 520.410034,
        }
    }

    #[test]
    fn intrinsics_yaml_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("intrinsics.yaml");
        let d = Distortion::from_slice(&[-0.0025, 0.0044, 0.0, 0.0, 9.2e-5]);
        write_intrinsics_yaml(&p, &camera(), &d).unwrap();
        assert_eq!(read_intrinsics_yaml(&p).unwrap(), (camera(), d));
        let text = std::fs::read_to_string(&p)
            .unwrap()
            .replace("image_width: 1280", "image_width: -3");
        std::fs::write(&p, text).unwrap();
        assert!(
            read_intrinsics_yaml(&p)
                .unwrap_err()
                .to_string()
                .contains("`image_width` is -3")
        );
    }

    #[test]
    fn intrinsics_yaml_is_readable_by_opencv() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("intrinsics.yaml");
        write_intrinsics_yaml(&p, &camera(), &Distortion::default()).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(
            text.contains("# The depth and scene-point labels were projected with camera_matrix alone, without\n# distortion"),
            "{text}"
        );
        let out = run_python_cv2(
            r#"
import sys, cv2
fs = cv2.FileStorage(sys.argv[1], cv2.FILE_STORAGE_READ)
k = fs.getNode("camera_matrix").mat()
d = fs.getNode("distortion_coefficients").mat()
assert d.shape == (1, 5) and not d.any()
print(int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()), repr(float(k[0, 0])), repr(float(k[1, 2])))
"#,
            &p,
        );
        let f: Vec<f64> = out.split_whitespace().map(|v| v.parse().unwrap()).collect();
        assert_eq!(f, vec![1280.0, 1024.0, camera().fx, camera().cy]);
    }
}
