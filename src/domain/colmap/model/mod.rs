//! COLMAP sparse models: reader and writer for the binary (`cameras.bin`,
//! `images.bin`, `points3D.bin`) and text (`cameras.txt`, `images.txt`,
//! `points3D.txt`) formats.
//!
//! The layouts follow COLMAP's `src/base/reconstruction.cc` (3.8) and were
//! checked byte for byte against models written by COLMAP 3.8 (see
//! `tests/fixtures/colmap/README.md`); they are unchanged in later versions.
//! All binary values are little-endian:
//!
//! - `cameras.bin`: `u64 n; n x { u32 camera_id, i32 model_id, u64 width,
//!   u64 height, f64 params[k] }`, k fixed by the camera model.
//! - `images.bin`: `u64 n; n x { u32 image_id, f64 qw qx qy qz, f64 tx ty tz,
//!   u32 camera_id, name (NUL-terminated), u64 n2d, n2d x { f64 x, f64 y,
//!   u64 point3D_id (u64::MAX = none) } }`.
//! - `points3D.bin`: `u64 n; n x { u64 point3D_id, f64 x y z, u8 r g b,
//!   f64 error, u64 track_len, track_len x { u32 image_id, u32 point2D_idx } }`.
//!
//! Poses are `cam_from_world` as COLMAP stores them (quaternion qw qx qy qz
//! and translation, in the model's arbitrary units); they are kept as the raw
//! numbers so that reading and writing a model is lossless, and converted
//! with [`Rigid3::from_colmap`] on demand. Image coordinates are in COLMAP's
//! convention (centre of the top-left pixel at (0.5, 0.5)); convert with
//! [`PinholeIntrinsics::from_colmap`] before using them inside scaredc.
//!
//! Records are held in `BTreeMap`s keyed by id, so writers emit them sorted
//! (COLMAP itself writes them in hash-map order). The types and the writers
//! are here, the readers in `read.rs`.

mod read;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use read::{
    read_cameras_bin, read_cameras_txt, read_images_bin, read_images_txt, read_points_bin,
    read_points_txt,
};

/// Why a model file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: file ends at byte {offset} in the middle of {what}")]
    Truncated {
        path: PathBuf,
        offset: usize,
        what: &'static str,
    },
    #[error("{path}: {extra} bytes after the last record")]
    TrailingBytes { path: PathBuf, extra: usize },
    #[error("{path}:{line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
}

/// COLMAP's camera models, with their ids and parameter counts
/// (`src/base/camera_models.h`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    OpenCv,
    OpenCvFisheye,
    FullOpenCv,
    Fov,
    SimpleRadialFisheye,
    RadialFisheye,
    ThinPrismFisheye,
    RadTanThinPrismFisheye,
}

const CAMERA_MODELS: [(CameraModel, i32, &str, usize); 12] = [
    (CameraModel::SimplePinhole, 0, "SIMPLE_PINHOLE", 3),
    (CameraModel::Pinhole, 1, "PINHOLE", 4),
    (CameraModel::SimpleRadial, 2, "SIMPLE_RADIAL", 4),
    (CameraModel::Radial, 3, "RADIAL", 5),
    (CameraModel::OpenCv, 4, "OPENCV", 8),
    (CameraModel::OpenCvFisheye, 5, "OPENCV_FISHEYE", 8),
    (CameraModel::FullOpenCv, 6, "FULL_OPENCV", 12),
    (CameraModel::Fov, 7, "FOV", 5),
    (
        CameraModel::SimpleRadialFisheye,
        8,
        "SIMPLE_RADIAL_FISHEYE",
        4,
    ),
    (CameraModel::RadialFisheye, 9, "RADIAL_FISHEYE", 5),
    (CameraModel::ThinPrismFisheye, 10, "THIN_PRISM_FISHEYE", 12),
    (
        CameraModel::RadTanThinPrismFisheye,
        11,
        "RAD_TAN_THIN_PRISM_FISHEYE",
        16,
    ),
];

impl CameraModel {
    fn entry(self) -> (CameraModel, i32, &'static str, usize) {
        *CAMERA_MODELS
            .iter()
            .find(|e| e.0 == self)
            .expect("every model is in the table")
    }

    pub fn from_id(id: i32) -> Option<Self> {
        CAMERA_MODELS.iter().find(|e| e.1 == id).map(|e| e.0)
    }

    pub fn from_name(name: &str) -> Option<Self> {
        CAMERA_MODELS.iter().find(|e| e.2 == name).map(|e| e.0)
    }

    pub fn id(self) -> i32 {
        self.entry().1
    }

    /// The name COLMAP uses on the command line and in `cameras.txt`.
    pub fn name(self) -> &'static str {
        self.entry().2
    }

    pub fn num_params(self) -> usize {
        self.entry().3
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub camera_id: u32,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    /// In COLMAP's order and pixel convention (PINHOLE: fx fy cx cy).
    pub params: Vec<f64>,
}

impl Camera {
    /// The intrinsics in scaredc's (OpenCV) pixel convention, if this is a
    /// PINHOLE camera.
    pub fn pinhole(&self) -> Option<PinholeIntrinsics> {
        if self.model != CameraModel::Pinhole {
            return None;
        }
        let p = [
            self.params[0],
            self.params[1],
            self.params[2],
            self.params[3],
        ];
        Some(PinholeIntrinsics::from_colmap(
            p,
            u32::try_from(self.width).ok()?,
            u32::try_from(self.height).ok()?,
        ))
    }
}

/// One keypoint of an image; `point3d_id` is the triangulated point it
/// observes, if any.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point2D {
    /// COLMAP pixel convention (top-left pixel centre at (0.5, 0.5)).
    pub xy: [f64; 2],
    pub point3d_id: Option<u64>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub image_id: u32,
    /// `cam_from_world` rotation as COLMAP stores it: qw, qx, qy, qz.
    pub qvec: [f64; 4],
    /// `cam_from_world` translation (model units).
    pub tvec: [f64; 3],
    pub camera_id: u32,
    /// File name relative to the image folder COLMAP was given.
    pub name: String,
    pub points2d: Vec<Point2D>,
}

impl Image {
    pub fn cam_from_world(&self) -> Rigid3 {
        Rigid3::from_colmap(self.qvec, self.tvec)
    }

    /// Ids of the 3D points this image observes, sorted and deduplicated.
    pub fn observed_point_ids(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self.points2d.iter().filter_map(|p| p.point3d_id).collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }
}

/// One observation of a 3D point: image and index into its `points2d`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TrackElement {
    pub image_id: u32,
    pub point2d_idx: u32,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Point3D {
    pub point3d_id: u64,
    /// World coordinates (model units).
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
    /// Mean reprojection error over the track (px), as COLMAP computes it.
    pub error: f64,
    pub track: Vec<TrackElement>,
}

/// A sparse reconstruction: one `sparse/N` folder.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Model {
    pub cameras: BTreeMap<u32, Camera>,
    pub images: BTreeMap<u32, Image>,
    pub points3d: BTreeMap<u64, Point3D>,
}

const CAMERAS_BIN: &str = "cameras.bin";
const IMAGES_BIN: &str = "images.bin";
const POINTS_BIN: &str = "points3D.bin";
const CAMERAS_TXT: &str = "cameras.txt";
const IMAGES_TXT: &str = "images.txt";
const POINTS_TXT: &str = "points3D.txt";

impl Model {
    /// The same reconstruction with lengths multiplied by `s` (SCARED-C
    /// eq. 2 applied to the whole model): every image's `cam_from_world`
    /// translation and every point; rotations, cameras (pixels) and
    /// reprojection errors (pixels) are unchanged, so camera centres scale
    /// by `s` too.
    pub fn scaled(&self, s: f64) -> Model {
        let mut m = self.clone();
        for image in m.images.values_mut() {
            image.tvec = image.tvec.map(|t| t * s);
        }
        for p in m.points3d.values_mut() {
            p.xyz = p.xyz.map(|x| x * s);
        }
        m
    }

    /// Whether `dir` holds a binary model (the three `.bin` files).
    pub fn is_binary_model_dir(dir: &Path) -> bool {
        [CAMERAS_BIN, IMAGES_BIN, POINTS_BIN]
            .iter()
            .all(|f| dir.join(f).is_file())
    }

    pub fn image_by_name(&self, name: &str) -> Option<&Image> {
        self.images.values().find(|im| im.name == name)
    }

    pub fn read_binary(dir: &Path) -> Result<Model, ModelError> {
        let cameras = read_cameras_bin(&dir.join(CAMERAS_BIN))?;
        let images = read_images_bin(&dir.join(IMAGES_BIN))?;
        let points3d = read_points_bin(&dir.join(POINTS_BIN))?;
        let model = Model {
            cameras,
            images,
            points3d,
        };
        model.check_references(dir)?;
        Ok(model)
    }

    pub fn read_text(dir: &Path) -> Result<Model, ModelError> {
        let cameras = read_cameras_txt(&dir.join(CAMERAS_TXT))?;
        let images = read_images_txt(&dir.join(IMAGES_TXT))?;
        let points3d = read_points_txt(&dir.join(POINTS_TXT))?;
        let model = Model {
            cameras,
            images,
            points3d,
        };
        model.check_references(dir)?;
        Ok(model)
    }

    /// Writes `cameras.bin`, `images.bin` and `points3D.bin` into `dir`
    /// (created if missing), each through a temporary file renamed into place.
    pub fn write_binary(&self, dir: &Path) -> Result<(), ModelError> {
        self.check_names(dir)?;
        create_dir(dir)?;
        write_atomic(&dir.join(CAMERAS_BIN), &self.cameras_bin())?;
        write_atomic(&dir.join(IMAGES_BIN), &self.images_bin())?;
        write_atomic(&dir.join(POINTS_BIN), &self.points_bin())
    }

    /// Writes `cameras.txt`, `images.txt` and `points3D.txt` into `dir`
    /// (created if missing), each through a temporary file renamed into place.
    pub fn write_text(&self, dir: &Path) -> Result<(), ModelError> {
        self.check_names(dir)?;
        create_dir(dir)?;
        write_atomic(&dir.join(CAMERAS_TXT), self.cameras_txt().as_bytes())?;
        write_atomic(&dir.join(IMAGES_TXT), self.images_txt().as_bytes())?;
        write_atomic(&dir.join(POINTS_TXT), self.points_txt().as_bytes())
    }

    /// Cross-references COLMAP guarantees: every image's camera exists, every
    /// observed point exists, and every track element points back at a
    /// keypoint that observes that point. A model failing this was not
    /// written by COLMAP (or was cut short), and scale recovery would
    /// silently use the wrong points.
    fn check_references(&self, dir: &Path) -> Result<(), ModelError> {
        let invalid = |message: String| {
            Err(ModelError::Invalid {
                path: dir.to_path_buf(),
                message,
            })
        };
        for im in self.images.values() {
            if !self.cameras.contains_key(&im.camera_id) {
                return invalid(format!(
                    "image {} uses camera {} which is not in the model",
                    im.image_id, im.camera_id
                ));
            }
            for p in &im.points2d {
                if let Some(id) = p.point3d_id
                    && !self.points3d.contains_key(&id)
                {
                    return invalid(format!(
                        "image {} observes point {id} which is not in the model",
                        im.image_id
                    ));
                }
            }
        }
        for p in self.points3d.values() {
            for el in &p.track {
                let Some(im) = self.images.get(&el.image_id) else {
                    return invalid(format!(
                        "point {} has a track element in missing image {}",
                        p.point3d_id, el.image_id
                    ));
                };
                let kp = im.points2d.get(el.point2d_idx as usize);
                if kp.and_then(|k| k.point3d_id) != Some(p.point3d_id) {
                    return invalid(format!(
                        "point {} lists keypoint {} of image {} which does not observe it",
                        p.point3d_id, el.point2d_idx, el.image_id
                    ));
                }
            }
        }
        Ok(())
    }

    /// The text format separates fields by whitespace, so a name with
    /// whitespace would corrupt it; COLMAP's binary names are NUL-terminated.
    fn check_names(&self, dir: &Path) -> Result<(), ModelError> {
        for im in self.images.values() {
            if im.name.is_empty() || im.name.chars().any(|c| c.is_whitespace() || c == '\0') {
                return Err(ModelError::Invalid {
                    path: dir.to_path_buf(),
                    message: format!(
                        "image {} has a name COLMAP cannot store: {:?}",
                        im.image_id, im.name
                    ),
                });
            }
        }
        Ok(())
    }

    fn cameras_bin(&self) -> Vec<u8> {
        let mut b = Vec::new();
        put_u64(&mut b, self.cameras.len() as u64);
        for c in self.cameras.values() {
            b.extend_from_slice(&c.camera_id.to_le_bytes());
            b.extend_from_slice(&c.model.id().to_le_bytes());
            put_u64(&mut b, c.width);
            put_u64(&mut b, c.height);
            c.params.iter().for_each(|v| put_f64(&mut b, *v));
        }
        b
    }

    fn images_bin(&self) -> Vec<u8> {
        let n2d: usize = self.images.values().map(|im| im.points2d.len()).sum();
        let mut b = Vec::with_capacity(8 + self.images.len() * 100 + n2d * 24);
        put_u64(&mut b, self.images.len() as u64);
        for im in self.images.values() {
            b.extend_from_slice(&im.image_id.to_le_bytes());
            im.qvec
                .iter()
                .chain(im.tvec.iter())
                .for_each(|v| put_f64(&mut b, *v));
            b.extend_from_slice(&im.camera_id.to_le_bytes());
            b.extend_from_slice(im.name.as_bytes());
            b.push(0);
            put_u64(&mut b, im.points2d.len() as u64);
            for p in &im.points2d {
                put_f64(&mut b, p.xy[0]);
                put_f64(&mut b, p.xy[1]);
                put_u64(&mut b, p.point3d_id.unwrap_or(u64::MAX));
            }
        }
        b
    }

    fn points_bin(&self) -> Vec<u8> {
        let mut b = Vec::new();
        put_u64(&mut b, self.points3d.len() as u64);
        for p in self.points3d.values() {
            put_u64(&mut b, p.point3d_id);
            p.xyz.iter().for_each(|v| put_f64(&mut b, *v));
            b.extend_from_slice(&p.rgb);
            put_f64(&mut b, p.error);
            put_u64(&mut b, p.track.len() as u64);
            for el in &p.track {
                b.extend_from_slice(&el.image_id.to_le_bytes());
                b.extend_from_slice(&el.point2d_idx.to_le_bytes());
            }
        }
        b
    }

    // Rust's `{}` for f64 prints the shortest decimal that parses back to the
    // same double, so the text format is as lossless as COLMAP's
    // (precision 17) and the files are smaller.

    fn cameras_txt(&self) -> String {
        let mut s = String::from(
            "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
        );
        let _ = writeln!(s, "# Number of cameras: {}", self.cameras.len());
        for c in self.cameras.values() {
            let _ = write!(
                s,
                "{} {} {} {}",
                c.camera_id,
                c.model.name(),
                c.width,
                c.height
            );
            c.params.iter().for_each(|v| {
                let _ = write!(s, " {v}");
            });
            s.push('\n');
        }
        s
    }

    fn images_txt(&self) -> String {
        let observations: usize = self
            .images
            .values()
            .map(|im| {
                im.points2d
                    .iter()
                    .filter(|p| p.point3d_id.is_some())
                    .count()
            })
            .sum();
        let mean = if self.images.is_empty() {
            0.0
        } else {
            observations as f64 / self.images.len() as f64
        };
        let mut s = String::from(
            "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
        );
        let _ = writeln!(
            s,
            "# Number of images: {}, mean observations per image: {mean}",
            self.images.len()
        );
        for im in self.images.values() {
            let [qw, qx, qy, qz] = im.qvec;
            let [tx, ty, tz] = im.tvec;
            let _ = writeln!(
                s,
                "{} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {} {}",
                im.image_id, im.camera_id, im.name
            );
            for (i, p) in im.points2d.iter().enumerate() {
                let sep = if i == 0 { "" } else { " " };
                match p.point3d_id {
                    Some(id) => write!(s, "{sep}{} {} {id}", p.xy[0], p.xy[1]),
                    None => write!(s, "{sep}{} {} -1", p.xy[0], p.xy[1]),
                }
                .expect("writing to a String cannot fail");
            }
            s.push('\n');
        }
        s
    }

    fn points_txt(&self) -> String {
        let total: usize = self.points3d.values().map(|p| p.track.len()).sum();
        let mean = if self.points3d.is_empty() {
            0.0
        } else {
            total as f64 / self.points3d.len() as f64
        };
        let mut s = String::from(
            "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
        );
        let _ = writeln!(
            s,
            "# Number of points: {}, mean track length: {mean}",
            self.points3d.len()
        );
        for p in self.points3d.values() {
            let [x, y, z] = p.xyz;
            let [r, g, b] = p.rgb;
            let _ = write!(s, "{} {x} {y} {z} {r} {g} {b} {}", p.point3d_id, p.error);
            for el in &p.track {
                let _ = write!(s, " {} {}", el.image_id, el.point2d_idx);
            }
            s.push('\n');
        }
        s
    }
}

fn put_u64(b: &mut Vec<u8>, v: u64) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn put_f64(b: &mut Vec<u8>, v: f64) {
    b.extend_from_slice(&v.to_le_bytes());
}

fn create_dir(dir: &Path) -> Result<(), ModelError> {
    std::fs::create_dir_all(dir).map_err(|source| ModelError::Write {
        path: dir.to_path_buf(),
        source,
    })
}

/// Writes through the one atomic write ([`crate::util::write_atomic`]), so a
/// crash never leaves a half-written file under the final name.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ModelError> {
    crate::util::write_atomic(path, bytes).map_err(|source| ModelError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    /// A model written by COLMAP 3.8 (see tests/fixtures/colmap/README.md).
    fn fixture_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/colmap/sparse/0")
    }

    fn fixture() -> Model {
        Model::read_binary(&fixture_dir()).unwrap()
    }

    fn model_converter(input: &Path, output: &Path, output_type: &str) {
        std::fs::create_dir_all(output).unwrap();
        let out = Command::new("colmap")
            .args(["model_converter", "--input_path"])
            .arg(input)
            .arg("--output_path")
            .arg(output)
            .args(["--output_type", output_type])
            .output()
            .expect("colmap is installed");
        assert!(
            out.status.success(),
            "model_converter failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    #[test]
    fn reads_the_colmap_fixture() {
        let m = fixture();
        assert_eq!(m.cameras.len(), 1);
        let cam = &m.cameras[&1];
        assert_eq!(
            (cam.model, cam.width, cam.height),
            (CameraModel::Pinhole, 320, 256)
        );
        // The fixture was seeded with fx = fy = 300 and the focal length
        // was held fixed, so it is exactly the seed.
        assert_eq!(&cam.params[..2], &[300.0, 300.0]);
        assert_eq!(m.images.len(), 8);
        let mut names: Vec<&str> = m.images.values().map(|im| im.name.as_str()).collect();
        names.sort();
        assert_eq!(names[0], "frame000000.png");
        assert!(m.points3d.len() > 50, "{} points", m.points3d.len());
        for im in m.images.values() {
            let q = im.qvec;
            assert!(((q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) - 1.0).abs() < 1e-9);
            assert!(im.points2d.len() > 50);
        }
        assert!(
            m.points3d
                .values()
                .all(|p| p.track.len() >= 2 && p.error >= 0.0)
        );
    }

    #[test]
    fn binary_reader_matches_colmap_text_export() {
        let dir = tempfile::tempdir().unwrap();
        model_converter(&fixture_dir(), dir.path(), "TXT");
        let from_text = Model::read_text(dir.path()).unwrap();
        // COLMAP writes text with 17 significant digits, which round-trips
        // doubles exactly, so the two readers must agree bit for bit.
        assert_eq!(from_text, fixture());
    }

    #[test]
    fn colmap_reads_our_binary_writer() {
        let m = fixture();
        let dir = tempfile::tempdir().unwrap();
        let ours = dir.path().join("ours");
        m.write_binary(&ours).unwrap();
        let txt = dir.path().join("txt");
        model_converter(&ours, &txt, "TXT");
        assert_eq!(Model::read_text(&txt).unwrap(), m);
    }

    #[test]
    fn colmap_reads_our_text_writer() {
        let m = fixture();
        let dir = tempfile::tempdir().unwrap();
        let ours = dir.path().join("ours");
        m.write_text(&ours).unwrap();
        let bin = dir.path().join("bin");
        model_converter(&ours, &bin, "BIN");
        assert_eq!(Model::read_binary(&bin).unwrap(), m);
    }

    #[test]
    fn binary_round_trip_is_byte_exact_for_sorted_records() {
        let m = fixture();
        let dir = tempfile::tempdir().unwrap();
        m.write_binary(dir.path()).unwrap();
        let again = Model::read_binary(dir.path()).unwrap();
        assert_eq!(again, m);
        let first = std::fs::read(dir.path().join(IMAGES_BIN)).unwrap();
        again.write_binary(dir.path()).unwrap();
        assert_eq!(std::fs::read(dir.path().join(IMAGES_BIN)).unwrap(), first);
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert!(
            names.iter().all(|n| !n.contains(".tmp")),
            "no temp file left: {names:?}"
        );
    }

    #[test]
    fn text_round_trip_keeps_images_without_keypoints() {
        let mut m = fixture();
        let id = *m.images.keys().next().unwrap();
        // Drop the keypoints of one image and the track elements that used them.
        m.images.get_mut(&id).unwrap().points2d.clear();
        for p in m.points3d.values_mut() {
            p.track.retain(|el| el.image_id != id);
        }
        let dir = tempfile::tempdir().unwrap();
        m.write_text(dir.path()).unwrap();
        assert_eq!(Model::read_text(dir.path()).unwrap(), m);
    }

    #[test]
    fn truncated_binary_names_file_and_offset() {
        let dir = tempfile::tempdir().unwrap();
        fixture().write_binary(dir.path()).unwrap();
        let path = dir.path().join(POINTS_BIN);
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let err = Model::read_binary(dir.path()).unwrap_err();
        assert!(
            matches!(err, ModelError::Truncated { ref path, .. } if path.ends_with(POINTS_BIN)),
            "{err}"
        );
        assert!(err.to_string().contains("points3D.bin"));
    }

    #[test]
    fn corrupt_count_does_not_allocate() {
        let dir = tempfile::tempdir().unwrap();
        fixture().write_binary(dir.path()).unwrap();
        let path = dir.path().join(IMAGES_BIN);
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        assert!(matches!(
            Model::read_binary(dir.path()),
            Err(ModelError::Truncated { .. })
        ));
    }

    #[test]
    fn dangling_point_reference_is_rejected() {
        let mut m = fixture();
        let victim = *m.points3d.keys().next().unwrap();
        m.points3d.remove(&victim);
        let dir = tempfile::tempdir().unwrap();
        m.write_binary(dir.path()).unwrap();
        let err = Model::read_binary(dir.path()).unwrap_err();
        assert!(matches!(err, ModelError::Invalid { .. }), "{err}");
        assert!(
            err.to_string().contains(&format!("point {victim}")),
            "{err}"
        );
    }

    #[test]
    fn text_parse_error_names_line() {
        let dir = tempfile::tempdir().unwrap();
        fixture().write_text(dir.path()).unwrap();
        let path = dir.path().join(CAMERAS_TXT);
        std::fs::write(&path, "# c\n1 PINHOLE 320 256 300 300 160\n").unwrap();
        let err = Model::read_text(dir.path()).unwrap_err();
        assert!(matches!(err, ModelError::Parse { line: 2, .. }), "{err}");
        std::fs::write(&path, "1 NOT_A_MODEL 320 256 1 2 3 4\n").unwrap();
        assert!(
            Model::read_text(dir.path())
                .unwrap_err()
                .to_string()
                .contains("NOT_A_MODEL")
        );
    }

    #[test]
    fn writer_rejects_names_with_spaces() {
        let mut m = fixture();
        m.images.values_mut().next().unwrap().name = "a b.png".into();
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            m.write_text(dir.path()),
            Err(ModelError::Invalid { .. })
        ));
    }

    #[test]
    fn pinhole_intrinsics_convert_to_opencv_convention() {
        let cam = Camera {
            camera_id: 1,
            model: CameraModel::Pinhole,
            width: 320,
            height: 256,
            params: vec![300.0, 301.0, 160.0, 128.0],
        };
        let k = cam.pinhole().unwrap();
        assert_eq!((k.cx, k.cy, k.fy), (159.5, 127.5, 301.0));
        let radial = Camera {
            model: CameraModel::SimpleRadial,
            ..cam
        };
        assert!(radial.pinhole().is_none());
    }

    #[test]
    fn camera_model_table_is_consistent() {
        for (m, id, name, n) in CAMERA_MODELS {
            assert_eq!(CameraModel::from_id(id), Some(m));
            assert_eq!(CameraModel::from_name(name), Some(m));
            assert_eq!((m.id(), m.name(), m.num_params()), (id, name, n));
        }
        assert_eq!(CameraModel::from_id(99), None);
    }
}
