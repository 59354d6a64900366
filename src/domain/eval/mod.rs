//! The `eval` step, stereo evaluation of one sequence (SCARED-C §3.1,
//! Tables 1 and 4): a stereo model's disparity of rectified pairs scored
//! against each version of the ground truth. The model never sees the depth labels, so the better
//! the labels fit the images, the better the scores (the paper's argument
//! for its corrected depth).
//!
//! - [`pair`]: one pair: its files, its rectification, the prediction (the
//!   built-in matcher, or an external model's output read back), its ground
//!   truths ([`Variant`]) and, for a few frames, its error map;
//! - [`metrics`]: disparity and depth errors of one frame and over frames
//!   (EPE, Bad-n, D1; AbsRel, RMSE, delta);
//! - [`accumulate`]: the pairs' contributions added in pair order (so sums
//!   are deterministic) into pooled and mean-of-frames summaries
//!   ([`metrics`]);
//! - [`error_map`]: the |disparity error| panels and which frames get them;
//! - [`sgm_options`]: the built-in matcher's overrides, resolved from the
//!   image width;
//! - [`params`]: the `eval` stage's params and one sequence planned from
//!   them (model, dataset-relative inputs, `auto` values);
//! - [`sequence`]: one sequence end to end (its pairs, the model's run, the
//!   scoring, `metrics.json` and the error maps): [`run`], the `eval`
//!   stage's one call.
//!
//! Here too: the schema of a sequence's `metrics.json` ([`SequenceMetrics`]),
//! which the report's tables (`domain::report`) read back; and [`poses`],
//! estimated metric poses scored against synthetic ground truth (for tests,
//! benchmarks and examples: no stage runs it).

pub mod accumulate;
pub mod error_map;
pub mod metrics;
pub mod pair;
pub mod params;
pub mod poses;
pub mod sequence;
pub mod sgm_options;

use std::collections::{BTreeMap, BTreeSet};

use anyhow::Context;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::domain::core::types::{FrameIndex, RgbImage, SequenceId};
use crate::domain::eval::metrics::{DepthMetrics, DisparityMetrics, Summary};
use crate::domain::matcher::sgm::SgmParams;
use crate::domain::stereo::rectify::Rectification;

pub use accumulate::SequenceAccumulators;
pub use pair::{PairEvaluator, PairFiles, PairId, PairOutcome, Predictor, TruthFiles};
pub use params::{EvalParams, SequencePlan, TruthParam};
pub use sequence::{
    EvalSettings, FrameFile, JobModel, SequenceIo, SequencePaths, run, true_depth_files,
};
pub use sgm_options::SgmOptions;

/// The stereo model, as a pipeline names it (and `metrics.json` records it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(
    untagged,
    expecting = "`model` is \"sgm\" or a table { command = \"...\", version = \"...\", weights = \"...\" }"
)]
pub enum ModelParam {
    Builtin(BuiltinModel),
    External(ExternalModel),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BuiltinModel {
    /// [`crate::domain::matcher::sgm`].
    Sgm,
}

/// An external stereo model (a network behind a wrapper script).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalModel {
    /// Shell command run once per sequence in the pipeline file's directory;
    /// must use `{manifest}`, may use `{weights}` and `{threads}`.
    pub command: String,
    /// Version of the model and its wrapper, for the key: change it when
    /// either changes (scaredc cannot see inside the command).
    pub version: String,
    /// Weights file (relative to the pipeline file's directory, or
    /// absolute); hashed into the key.
    #[serde(default)]
    pub weights: Option<String>,
}

/// One version of the ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    Original,
    Corrected,
    Keyframes,
    True,
}

impl Variant {
    pub const ALL: [Variant; 4] = [
        Variant::Original,
        Variant::Corrected,
        Variant::Keyframes,
        Variant::True,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Variant::Original => "original",
            Variant::Corrected => "corrected",
            Variant::Keyframes => "keyframes",
            Variant::True => "true",
        }
    }
}

/// `SEQ/STAGE/metrics.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SequenceMetrics {
    /// `dataset_N/keyframe_M`.
    pub sequence: String,
    pub model: ModelParam,
    /// The built-in matcher's params as resolved for the image size (`None`
    /// for an external model).
    pub sgm: Option<SgmParams>,
    pub rectification: RectificationInfo,
    pub min_coverage: f64,
    /// The registered frames evaluated (the keyframe pair comes on top).
    pub frames: Vec<FrameIndex>,
    /// Stereo prediction against each ground truth. Per-frame entries are
    /// labelled by the padded frame index, the keyframe pair `keyframe`.
    pub variants: BTreeMap<Variant, VariantMetrics>,
    /// `original` and `corrected` reprojected depth against the true depth
    /// (empty without ground truth).
    pub depth_vs_true: BTreeMap<Variant, DepthVsTrue>,
}

/// The rectified geometry depth was computed with.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RectificationInfo {
    pub width: u32,
    pub height: u32,
    pub focal_px: f64,
    pub baseline_mm: f64,
}

impl RectificationInfo {
    pub fn of(rect: &Rectification) -> Self {
        RectificationInfo {
            width: rect.size.0,
            height: rect.size.1,
            focal_px: rect.focal_px(),
            baseline_mm: rect.baseline_mm(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VariantMetrics {
    /// Pixels in the pooled disparity metrics.
    pub pixels: u64,
    pub disparity: Summary<DisparityMetrics>,
    pub depth: Summary<DepthMetrics>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthVsTrue {
    /// Pixels in the pooled metrics.
    pub pixels: u64,
    pub depth: Summary<DepthMetrics>,
}

/// Evaluated pixels of the frames a summary's pooled metrics include.
pub fn pooled_pixels<M>(s: &Summary<M>) -> u64 {
    s.frames
        .iter()
        .filter(|f| !s.excluded.contains(&f.frame))
        .map(|f| f.evaluated_pixels)
        .sum()
}

/// Evaluates every pair of sequence `seq` (in parallel, in bounded batches:
/// each pair holds a dozen full-size grids) and adds each outcome to `acc`
/// in pair order, so equal inputs give equal sums. The frames in `mapped`
/// get an error map, handed to `write_map` (in order too).
pub fn evaluate_pairs(
    seq: SequenceId,
    evaluator: &PairEvaluator,
    pairs: &[PairFiles],
    mapped: &BTreeSet<FrameIndex>,
    acc: &mut SequenceAccumulators,
    mut write_map: impl FnMut(FrameIndex, &RgbImage) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let batch = 2 * rayon::current_num_threads().max(1);
    for chunk in pairs.chunks(batch) {
        let outcomes: Vec<PairOutcome> = chunk
            .par_iter()
            .map(|p| {
                let with_map = matches!(p.id, PairId::Frame(f) if mapped.contains(&f));
                evaluator
                    .evaluate(p, with_map)
                    .with_context(|| format!("{seq} pair {}", p.id.label()))
            })
            .collect::<anyhow::Result<_>>()?;
        for o in &outcomes {
            acc.add(o)?;
            if let (Some(img), Some(f)) = (&o.error_map, o.frame) {
                write_map(f, img)?;
            }
        }
    }
    Ok(())
}
