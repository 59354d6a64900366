//! One sequence's evaluation end to end (SCARED-C §3.1, Tables 1 and 4):
//! the registered frames (the reprojection's frame log), every pair's
//! files, the prediction (the built-in matcher, or an external model run
//! once over every rectified pair, `domain::matcher::external`), the
//! per-pair scoring in pair order ([`evaluate_pairs`]) and the outputs:
//! `metrics.json` ([`SequenceMetrics`]) and the error maps.
//!
//! Where the files are is the `eval` stage's business: it hands over the
//! settings ([`EvalSettings`]), the resolved paths
//! ([`SequencePaths`]) and the upstream files per frame
//! ([`SequenceIo`]).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail, ensure};

use super::error_map::spread;
use super::pair::write_external_job;
use super::{
    ModelParam, PairEvaluator, PairFiles, PairId, Predictor, RectificationInfo,
    SequenceAccumulators, SequenceMetrics, SgmOptions, TruthFiles, evaluate_pairs,
};
use crate::domain::core::json::write_json;
use crate::domain::core::template::sh_command;
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::formats::opencv_yaml::read_calibration;
use crate::domain::formats::rasters::write_rgb_png;
use crate::domain::matcher::external::{command_script, job_dir};
use crate::domain::reproject::release::FrameLog;
use crate::domain::stereo::rectify::{RectifyOptions, StereoRectifier};
use crate::domain::synth::true_depth_path;

/// How one sequence is evaluated (known at plan time).
#[derive(Clone, Debug)]
pub struct EvalSettings {
    pub seq: SequenceId,
    /// The model as the pipeline names it (recorded in `metrics.json`).
    pub model_param: ModelParam,
    pub model: JobModel,
    pub min_coverage: f64,
    pub error_maps: u32,
    pub error_map_max_px: f32,
    /// Whether the frames are also scored against their true depth.
    pub truth: bool,
}

/// The model as the job runs it.
#[derive(Clone, Debug)]
pub enum JobModel {
    Sgm(SgmOptions),
    /// Run with `sh -c` in `cwd` (the pipeline file's directory).
    External {
        command: String,
        cwd: PathBuf,
    },
}

/// The files one sequence's evaluation reads and writes, resolved.
#[derive(Clone, Debug)]
pub struct SequencePaths {
    /// The extracted frames' size (`frames.json`).
    pub size: (u32, u32),
    /// The frames the frames stage extracted.
    pub extracted: Vec<FrameIndex>,
    /// `endoscope_calibration.yaml`.
    pub calibration: PathBuf,
    /// The reprojection's frame log (`None` without one: the keyframe pair only).
    pub frame_log: Option<PathBuf>,
    /// The keyframe's `Left_Image.png`, `Right_Image.png`, `left_depth_map.tiff`.
    pub keyframe: [PathBuf; 3],
    /// The external model's weights, and the threads it may use.
    pub weights: Option<PathBuf>,
    pub threads: usize,
    /// Where `metrics.json` goes.
    pub metrics: PathBuf,
}

/// A per-frame upstream file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameFile {
    Left,
    Right,
    /// The original scene points.
    Original,
    /// The corrected scene points.
    Corrected,
    TrueDepth,
}

/// The task's side of the evaluation: upstream files, outputs, the model's run.
pub trait SequenceIo {
    fn frame_file(&self, file: FrameFile, f: FrameIndex) -> anyhow::Result<PathBuf>;
    /// Where frame `f`'s error map goes.
    fn error_map(&self, f: FrameIndex) -> PathBuf;
    /// Runs the external model's command (its output logged).
    fn run_model(&mut self, cmd: &mut Command) -> anyhow::Result<()>;
}

/// Evaluates the sequence, writes `metrics.json` and the error maps, and
/// returns the metrics.
pub fn run(
    settings: &EvalSettings,
    paths: &SequencePaths,
    io: &mut impl SequenceIo,
) -> anyhow::Result<SequenceMetrics> {
    let (width, height) = paths.size;
    let calib = read_calibration(&paths.calibration, width, height)?;
    let rectifier = StereoRectifier::new(&calib, &RectifyOptions::default())
        .with_context(|| format!("cannot rectify with {}", paths.calibration.display()))?;
    ensure!(
        rectifier.rect.is_horizontal(),
        "{}: the stereo rig is not horizontal",
        paths.calibration.display()
    );
    let frames = registered_frames(paths)?;
    let pairs = pair_files(settings.truth, paths, io, &frames)?;
    // The external model's job directory lives until every pair is read back.
    let (predictor, _job) = match &settings.model {
        JobModel::Sgm(options) => (Predictor::Sgm(options.resolve(width)), None),
        JobModel::External { command, cwd } => {
            let dir = job_dir()?;
            let manifest = write_external_job(dir.path(), &pairs, &rectifier, paths.size)?;
            let weights = paths.weights.as_deref();
            let script = command_script(command, &manifest, weights, paths.threads)?;
            io.run_model(&mut sh_command(&script, cwd))?;
            (Predictor::External(dir.path().to_path_buf()), Some(dir))
        }
    };
    let evaluator = PairEvaluator::new(
        &rectifier,
        &calib,
        paths.size,
        &predictor,
        settings.truth,
        settings.error_map_max_px,
    );
    let mut acc = SequenceAccumulators::new(
        settings.min_coverage,
        paths.frame_log.is_some(),
        settings.truth,
    );
    let mapped = spread(&frames, settings.error_maps);
    evaluate_pairs(
        settings.seq,
        &evaluator,
        &pairs,
        &mapped,
        &mut acc,
        |f, img| {
            let path = io.error_map(f);
            std::fs::create_dir_all(path.parent().context("error map dir")?)?;
            Ok(write_rgb_png(&path, img)?)
        },
    )?;
    let (variants, depth_vs_true) = acc.finish();
    let metrics = SequenceMetrics {
        sequence: settings.seq.rel_dir(),
        model: settings.model_param.clone(),
        sgm: match &predictor {
            Predictor::Sgm(p) => Some(*p),
            Predictor::External(_) => None,
        },
        rectification: RectificationInfo::of(&rectifier.rect),
        min_coverage: settings.min_coverage,
        frames,
        variants,
        depth_vs_true,
    };
    write_json(&paths.metrics, &metrics)?;
    Ok(metrics)
}

/// The frames the reprojection published (none without its frame log).
fn registered_frames(paths: &SequencePaths) -> anyhow::Result<Vec<FrameIndex>> {
    let Some(path) = &paths.frame_log else {
        return Ok(Vec::new());
    };
    let registered = FrameLog::read(path)?.registered();
    let extracted: BTreeSet<FrameIndex> = paths.extracted.iter().copied().collect();
    if let Some(f) = registered.iter().find(|f| !extracted.contains(f)) {
        bail!(
            "{}: frame {f} is registered but the frames stage did not extract it",
            path.display()
        );
    }
    Ok(registered)
}

/// Every pair's files, sorted by label (frames, then the keyframe).
fn pair_files(
    truth: bool,
    paths: &SequencePaths,
    io: &impl SequenceIo,
    frames: &[FrameIndex],
) -> anyhow::Result<Vec<PairFiles>> {
    let mut pairs = Vec::with_capacity(frames.len() + 1);
    for &f in frames {
        let file = |file| io.frame_file(file, f);
        let true_depth = truth.then(|| file(FrameFile::TrueDepth)).transpose()?;
        pairs.push(PairFiles {
            id: PairId::Frame(f),
            left: file(FrameFile::Left)?,
            right: file(FrameFile::Right)?,
            truth: TruthFiles::Frame {
                original: file(FrameFile::Original)?,
                corrected: file(FrameFile::Corrected)?,
                true_depth,
            },
        });
    }
    let [left, right, depth] = paths.keyframe.clone();
    pairs.push(PairFiles {
        id: PairId::Keyframe,
        left,
        right,
        truth: TruthFiles::Keyframe(depth),
    });
    Ok(pairs)
}

/// The true depth files of `seq` (its ground truth bound, see
/// `domain::dataset::truth`), by frame.
pub fn true_depth_files(
    root: &Path,
    seq: SequenceId,
) -> anyhow::Result<BTreeMap<FrameIndex, PathBuf>> {
    let probe = true_depth_path(root, seq, FrameIndex(0));
    let dir = probe.parent().context("true depth path has a directory")?;
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("ground truth: cannot list {}", dir.display()))?;
    let mut found = BTreeMap::new();
    for entry in entries {
        let name = entry?.file_name();
        let name = name.to_string_lossy();
        let Some(f) = name
            .strip_prefix("depth")
            .and_then(|n| n.strip_suffix(".exr"))
            .filter(|n| n.len() == 6)
            .and_then(|n| n.parse().ok())
            .map(FrameIndex)
        else {
            continue;
        };
        found.insert(f, true_depth_path(root, seq, f));
    }
    Ok(found)
}
