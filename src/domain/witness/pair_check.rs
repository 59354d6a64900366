//! The calibration check of one pair given as files (what `scaredc
//! check-calibration` runs): read the calibration, the two images and the
//! optional scan, witness the pair, compare the scan, decide.
//!
//! The rectification is Bouguet's with OpenCV's alpha 0 (every rectified
//! pixel valid), the usual choice for SCARED and the one the OpenCV
//! reference figures of `docs/witness.md` were made with.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::{
    Agreement, CalibrationThresholds, CalibrationVerdict, LabelGrid, ScanEvidence, StereoWitness,
    WitnessError, WitnessFrame, WitnessSummary, check_calibration, label_agreement, read_rig,
};
use crate::domain::dataset::scared::read_keyframe_depth;
use crate::domain::formats::error::FormatError;
use crate::domain::formats::rasters::read_rgb_png;
use crate::domain::stereo::rectify::{RectifyOptions, RectifyScaling};

/// OpenCV's `alpha` of the check's rectification (module doc).
pub const CHECK_ALPHA: f64 = 0.0;

/// Why a pair could not be checked (as opposed to failing the check).
#[derive(Debug, thiserror::Error)]
pub enum PairCheckError {
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error("{left} is {lw}x{lh} but {right} is {rw}x{rh}")]
    PairSize {
        left: PathBuf,
        right: PathBuf,
        lw: u32,
        lh: u32,
        rw: u32,
        rh: u32,
    },
    #[error("{path} is {w}x{h}, the images are {iw}x{ih}")]
    DepthSize {
        path: PathBuf,
        w: u32,
        h: u32,
        iw: u32,
        ih: u32,
    },
    #[error("cannot use the calibration {path}: {source}")]
    Witness {
        path: PathBuf,
        #[source]
        source: WitnessError,
    },
}

/// The rectification the check ran in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RigFigures {
    pub alpha: f64,
    pub focal_px: f64,
    pub baseline_mm: f64,
}

/// A checked pair: the inputs, the figures, the limits and the verdict
/// (serialised as `check-calibration --json` prints it; the matches are
/// kept for callers but not serialised).
#[derive(Clone, Debug, Serialize)]
pub struct PairCheck {
    pub calibration: PathBuf,
    pub left: PathBuf,
    pub right: PathBuf,
    pub depth: Option<PathBuf>,
    pub size: (u32, u32),
    pub rectification: RigFigures,
    pub summary: WitnessSummary,
    /// Scan / stereo, when a scan was given and a match had a scan sample.
    pub scan: Option<Agreement>,
    pub thresholds: CalibrationThresholds,
    pub verdict: CalibrationVerdict,
    #[serde(skip)]
    pub frame: WitnessFrame,
}

/// Reads and checks one pair; `depth` is a SCARED `left_depth_map.tiff`.
pub fn check_pair_files(
    calibration: &Path,
    left: &Path,
    right: &Path,
    depth: Option<&Path>,
    thresholds: &CalibrationThresholds,
) -> Result<PairCheck, PairCheckError> {
    let l = read_rgb_png(left)?;
    let r = read_rgb_png(right)?;
    if (l.width, l.height) != (r.width, r.height) {
        return Err(PairCheckError::PairSize {
            left: left.to_path_buf(),
            right: right.to_path_buf(),
            lw: l.width,
            lh: l.height,
            rw: r.width,
            rh: r.height,
        });
    }
    let calib = read_rig(calibration, l.width, l.height)?;
    let options = RectifyOptions {
        scaling: RectifyScaling::Alpha(CHECK_ALPHA),
        ..RectifyOptions::default()
    };
    let witness_err = |source| PairCheckError::Witness {
        path: calibration.to_path_buf(),
        source,
    };
    let witness = StereoWitness::new(&calib, &options).map_err(witness_err)?;
    let frame = witness.measure(&l, &r).map_err(witness_err)?;
    let scan = match depth {
        Some(path) => {
            let xyz = read_keyframe_depth(path)?;
            if (xyz.width, xyz.height) != (l.width, l.height) {
                return Err(PairCheckError::DepthSize {
                    path: path.to_path_buf(),
                    w: xyz.width,
                    h: xyz.height,
                    iw: l.width,
                    ih: l.height,
                });
            }
            Some(label_agreement(&frame, LabelGrid::LeftXyz(&xyz)))
        }
        None => None,
    };
    let evidence = match &scan {
        Some(a) => ScanEvidence::Scan(a.as_ref()),
        None => ScanEvidence::None,
    };
    let verdict = check_calibration(&frame, evidence, thresholds);
    Ok(PairCheck {
        calibration: calibration.to_path_buf(),
        left: left.to_path_buf(),
        right: right.to_path_buf(),
        depth: depth.map(Path::to_path_buf),
        size: (l.width, l.height),
        rectification: RigFigures {
            alpha: CHECK_ALPHA,
            focal_px: frame.rig.focal_px,
            baseline_mm: frame.rig.baseline_mm,
        },
        summary: frame.summary,
        scan: scan.flatten(),
        thresholds: *thresholds,
        verdict,
        frame,
    })
}
