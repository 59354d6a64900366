//! One stereo pair of a sequence's evaluation: the keyframe's
//! `Left_Image.png`/`Right_Image.png` or a video frame's extracted pair.
//!
//! Both images are rectified with the sequence's calibration (Bouguet, as
//! OpenCV, see `domain::stereo::rectify`). Ground-truth disparity comes from each
//! label's 3-D points projected through the rectification
//! (`domain::stereo::disparity`); depth from the predicted disparity uses the
//! rectified focal length and baseline of P2. The true depth of synthetic
//! data is turned into points through the distorted camera it was rendered
//! with (each pixel centre's exact undistorted ray), and the reprojected
//! depth maps are also compared with it directly (no stereo model involved).

use std::path::{Path, PathBuf};

use anyhow::{Context, ensure};
use nalgebra::Vector3;
use rayon::prelude::*;

use super::Variant;
use super::error_map::error_map;
use crate::domain::core::geometry::StereoCalibration;
use crate::domain::core::luma::grey_from_rgb;
use crate::domain::core::types::{DepthMap, FrameIndex, Grid, RgbImage, XyzImage, xyz_is_valid};
use crate::domain::dataset::scared::read_keyframe_depth;
use crate::domain::formats::rasters::{read_depth_exr, read_rgb_png, read_xyz_tiff};
use crate::domain::matcher::external::{ExternalPair, MANIFEST, read_outputs, write_job};
use crate::domain::matcher::sgm::{SgmParams, sgm_disparity};
use crate::domain::stereo::disparity::{
    GroundTruth, depth_from_disparity, ground_truth_from_points, ground_truth_from_xyz,
};
use crate::domain::stereo::rectify::StereoRectifier;
use crate::domain::synth::render::RayCamera;

/// A stereo pair: the keyframe's or a video frame's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairId {
    Keyframe,
    Frame(FrameIndex),
}

impl PairId {
    /// Label in the metrics and id in an external job.
    pub fn label(self) -> String {
        match self {
            PairId::Keyframe => "keyframe".to_string(),
            PairId::Frame(f) => f.padded(),
        }
    }
}

/// The files of one pair and of its ground truths.
pub struct PairFiles {
    pub id: PairId,
    pub left: PathBuf,
    pub right: PathBuf,
    pub truth: TruthFiles,
}

pub enum TruthFiles {
    /// Structured-light XYZ (NaN holes).
    Keyframe(PathBuf),
    Frame {
        original: PathBuf,
        corrected: PathBuf,
        true_depth: Option<PathBuf>,
    },
}

/// What predicts the disparities.
pub enum Predictor {
    Sgm(SgmParams),
    /// The job directory an external command wrote its outputs into
    /// ([`write_external_job`]).
    External(PathBuf),
}

/// What one pair contributes, before it is added (in pair order, so sums
/// are deterministic) to the accumulators.
pub struct PairOutcome {
    pub label: String,
    pub frame: Option<FrameIndex>,
    pub disparity: Grid<f32>,
    pub depth: DepthMap,
    pub truths: Vec<(Variant, GroundTruth)>,
    /// (variant, its reprojected depth, the true depth).
    pub vs_true: Vec<(Variant, DepthMap, DepthMap)>,
    pub error_map: Option<RgbImage>,
}

/// Evaluates pairs of one sequence: its rectification, image size and
/// model, and the camera its true depth was rendered with (with truth).
pub struct PairEvaluator<'a> {
    rectifier: &'a StereoRectifier,
    size: (u32, u32),
    predictor: &'a Predictor,
    camera: Option<RayCamera>,
    error_map_max_px: f32,
}

impl<'a> PairEvaluator<'a> {
    /// `size`: of the unrectified images; `with_truth`: the frames carry
    /// true depth, rendered through the calibration's left camera.
    pub fn new(
        rectifier: &'a StereoRectifier,
        calib: &StereoCalibration,
        size: (u32, u32),
        predictor: &'a Predictor,
        with_truth: bool,
        error_map_max_px: f32,
    ) -> Self {
        PairEvaluator {
            rectifier,
            size,
            predictor,
            camera: with_truth.then(|| RayCamera::new(calib.left, calib.left_distortion)),
            error_map_max_px,
        }
    }

    /// Predicts and scores one pair, with its error map if asked.
    pub fn evaluate(&self, p: &PairFiles, with_error_map: bool) -> anyhow::Result<PairOutcome> {
        let rect = &self.rectifier.rect;
        let needs_images = matches!(self.predictor, Predictor::Sgm(_)) || with_error_map;
        let rectified = if needs_images {
            Some(load_rectified(p, self.rectifier, self.size)?)
        } else {
            None
        };
        let label = p.id.label();
        let disparity = match (self.predictor, &rectified) {
            (Predictor::Sgm(params), Some((l, r))) => {
                sgm_disparity(&grey_from_rgb(l), &grey_from_rgb(r), params)?
            }
            (Predictor::External(job), _) => {
                let mut out = read_outputs(&job.join(&label).join(MANIFEST))?;
                out.pop().context("external job lists no pair")?.1
            }
            (Predictor::Sgm(_), None) => unreachable!("sgm pairs are always loaded"),
        };
        let depth = depth_from_disparity(&disparity, rect);
        let (truths, vs_true) = self.truths(&p.truth)?;
        let error_map = match (&rectified, with_error_map) {
            (Some((left, _)), true) => {
                let gt = |v: Variant| {
                    truths
                        .iter()
                        .find(|(t, _)| *t == v)
                        .map(|(_, g)| &g.disparity)
                        .context("error maps need original and corrected ground truth")
                };
                let (original, corrected) = (gt(Variant::Original)?, gt(Variant::Corrected)?);
                Some(error_map(
                    left,
                    &disparity,
                    original,
                    corrected,
                    self.error_map_max_px,
                )?)
            }
            _ => None,
        };
        Ok(PairOutcome {
            label,
            frame: match p.id {
                PairId::Frame(f) => Some(f),
                PairId::Keyframe => None,
            },
            disparity,
            depth,
            truths,
            vs_true,
            error_map,
        })
    }

    /// The pair's ground truths, and (with true depth) its reprojected
    /// depth maps paired with the true depth.
    #[allow(clippy::type_complexity)]
    fn truths(
        &self,
        files: &TruthFiles,
    ) -> anyhow::Result<(
        Vec<(Variant, GroundTruth)>,
        Vec<(Variant, DepthMap, DepthMap)>,
    )> {
        let rect = &self.rectifier.rect;
        let mut truths = Vec::new();
        let mut vs_true = Vec::new();
        match files {
            TruthFiles::Keyframe(path) => {
                let xyz = read_keyframe_depth(path)?;
                truths.push((Variant::Keyframes, ground_truth_from_xyz(&xyz, rect)));
            }
            TruthFiles::Frame {
                original,
                corrected,
                true_depth,
            } => {
                let original = read_xyz_tiff(original)?;
                let corrected = read_xyz_tiff(corrected)?;
                truths.push((Variant::Original, ground_truth_from_xyz(&original, rect)));
                truths.push((Variant::Corrected, ground_truth_from_xyz(&corrected, rect)));
                if let Some(path) = true_depth {
                    let z = read_depth_exr(path)?;
                    let size = self.size;
                    ensure!(
                        (z.width, z.height) == size,
                        "{}: true depth is {}x{}, the frames are {}x{}",
                        path.display(),
                        z.width,
                        z.height,
                        size.0,
                        size.1
                    );
                    let camera = self
                        .camera
                        .as_ref()
                        .context("true depth needs the camera model")?;
                    truths.push((
                        Variant::True,
                        ground_truth_from_points(points_of_depth(&z, camera), rect),
                    ));
                    vs_true.push((Variant::Original, depth_of_points(&original), z.clone()));
                    vs_true.push((Variant::Corrected, depth_of_points(&corrected), z));
                }
            }
        }
        Ok((truths, vs_true))
    }
}

/// Writes every rectified pair into job directory `job` for an external
/// model, and returns the manifest listing them all (the one the command
/// gets). Each pair gets its own subdirectory and manifest, so that its
/// output can later be read back alone ([`Predictor::External`]).
pub fn write_external_job(
    job: &Path,
    pairs: &[PairFiles],
    rectifier: &StereoRectifier,
    size: (u32, u32),
) -> anyhow::Result<PathBuf> {
    let manifests: Vec<PathBuf> = pairs
        .par_iter()
        .map(|p| {
            let (l, r) = load_rectified(p, rectifier, size)?;
            let id = p.id.label();
            write_job(
                &job.join(&id),
                &[ExternalPair {
                    id: &id,
                    left: &l,
                    right: &r,
                }],
            )
        })
        .collect::<anyhow::Result<_>>()?;
    let mut all = String::new();
    for m in &manifests {
        all.push_str(
            &std::fs::read_to_string(m).with_context(|| format!("reading {}", m.display()))?,
        );
    }
    let manifest = job.join(MANIFEST);
    std::fs::write(&manifest, all).with_context(|| format!("writing {}", manifest.display()))?;
    Ok(manifest)
}

/// Reads an unrectified pair (checking its size against the calibration's)
/// and rectifies it.
fn load_rectified(
    p: &PairFiles,
    rectifier: &StereoRectifier,
    size: (u32, u32),
) -> anyhow::Result<(RgbImage, RgbImage)> {
    let load = |path: &Path| -> anyhow::Result<RgbImage> {
        let img = read_rgb_png(path)?;
        ensure!(
            (img.width, img.height) == size,
            "{}: image is {}x{}, the calibration is for {}x{}",
            path.display(),
            img.width,
            img.height,
            size.0,
            size.1
        );
        Ok(img)
    };
    Ok(rectifier.rectify_pair(&load(&p.left)?, &load(&p.right)?))
}

/// The camera-frame points of a depth map from a distorted camera (each
/// pixel centre's exact undistorted ray, scaled to its depth).
fn points_of_depth<'a>(
    z: &'a DepthMap,
    camera: &'a RayCamera,
) -> impl Iterator<Item = Vector3<f64>> + 'a {
    (0..z.height).flat_map(move |v| {
        (0..z.width).filter_map(move |u| {
            let d = *z.get(u, v);
            (d.is_finite() && d > 0.0).then(|| camera.ray(u, v) * d as f64)
        })
    })
}

/// The Z channel of valid points (a release scene-point image is its depth
/// map: each point lies on its pixel's ray at the pixel's depth).
fn depth_of_points(xyz: &XyzImage) -> DepthMap {
    Grid::from_vec(
        xyz.width,
        xyz.height,
        xyz.data
            .iter()
            .map(|p| if xyz_is_valid(p) { p[2] } else { 0.0 })
            .collect(),
    )
}
