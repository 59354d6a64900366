//! The `eval` stage's params (`[stages.eval.params]`, serialised into the
//! task key exactly as written) and what one sequence's evaluation is
//! planned from them: the model as the job runs it, the dataset-relative
//! inputs (keyframe, calibration, weights, the dataset's own true depth) and
//! the built-in matcher's `auto` values resolved from the image width
//! (SCARED-C §3.1: the matcher's disparity range follows the image size).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, ensure};
use serde::{Deserialize, Serialize};

use super::{BuiltinModel, EvalSettings, JobModel, ModelParam, SgmOptions, true_depth_files};
use crate::domain::core::paths::{rel, rel_or_up};
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::dataset::layout::Located;
use crate::domain::eval::metrics::DEFAULT_MIN_COVERAGE;
use crate::domain::matcher::external::check_command;

/// `[stages.eval.params]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalParams {
    pub model: ModelParam,
    /// Built-in matcher overrides (only with `model = "sgm"`).
    pub sgm: SgmOptions,
    /// Frames whose ground truth covers less of the image are excluded.
    pub min_coverage: f64,
    /// How many frames get an error map.
    pub error_maps: u32,
    /// |disparity error| shown at the red end of the error maps.
    pub error_map_max_px: f32,
    /// `"auto"`: score against the sequence's own ground truth when the
    /// dataset carries one (synthetic data; `domain::dataset::truth`), adding the
    /// `true` variant; `"off"`: never.
    pub truth: TruthParam,
    /// Removed: truth is a property of the dataset, not of the pipeline.
    /// Kept only to refuse old pipeline files with a clear message.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ground_truth: Option<String>,
}

/// Whether eval uses a dataset's own ground truth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TruthParam {
    #[default]
    Auto,
    Off,
}

impl Default for EvalParams {
    fn default() -> Self {
        EvalParams {
            model: ModelParam::Builtin(BuiltinModel::Sgm),
            sgm: SgmOptions::default(),
            min_coverage: DEFAULT_MIN_COVERAGE,
            error_maps: 3,
            error_map_max_px: 5.0,
            truth: TruthParam::Auto,
            ground_truth: None,
        }
    }
}

/// One sequence's evaluation as planned from the params and the dataset.
#[derive(Clone, Debug)]
pub struct SequencePlan {
    pub settings: EvalSettings,
    /// Dataset-relative inputs: the calibration, the keyframe's left and
    /// right images and depth, the weights, the true depth per frame.
    pub calibration: String,
    pub keyframe: [String; 3],
    pub weights: Option<String>,
    pub true_depth: Option<BTreeMap<FrameIndex, String>>,
    /// The matcher's `auto` values: (param, value, what in the data chose it).
    pub auto: Vec<(String, serde_json::Value, String)>,
}

impl SequencePlan {
    /// Every dataset-relative input, sorted and deduplicated (the task's).
    pub fn inputs(&self) -> Vec<String> {
        let mut inputs: Vec<String> = self
            .keyframe
            .iter()
            .chain([&self.calibration])
            .cloned()
            .collect();
        inputs.extend(
            self.weights
                .iter()
                .chain(self.true_depth.iter().flat_map(|m| m.values()))
                .cloned(),
        );
        inputs.sort();
        inputs.dedup();
        inputs
    }
}

impl EvalParams {
    pub fn validate(&self) -> anyhow::Result<()> {
        ensure!(
            self.ground_truth.is_none(),
            "ground_truth is no longer a param: a synthetic dataset carries its own truth \
             (dataset_N/keyframe_M/ground_truth/), used by `truth = \"auto\"` (the default); \
             remove the line"
        );
        ensure!(
            (0.0..=1.0).contains(&self.min_coverage),
            "min_coverage must be in [0, 1], got {}",
            self.min_coverage
        );
        ensure!(
            self.error_map_max_px.is_finite() && self.error_map_max_px > 0.0,
            "error_map_max_px must be positive, got {}",
            self.error_map_max_px
        );
        self.sgm.validate()?;
        if let ModelParam::External(m) = &self.model {
            ensure!(
                self.sgm == SgmOptions::default(),
                "sgm params apply to model = \"sgm\" only"
            );
            ensure!(!m.version.trim().is_empty(), "model.version is empty");
            check_command(&m.command, m.weights.is_some())?;
        }
        Ok(())
    }

    /// The model, and its weights as a task input relative to the dataset
    /// `root` (relative params are resolved against `pipeline_dir`).
    pub fn resolve_model(
        &self,
        root: &Path,
        pipeline_dir: &Path,
    ) -> anyhow::Result<(JobModel, Option<String>)> {
        let ModelParam::External(m) = &self.model else {
            return Ok((JobModel::Sgm(self.sgm), None));
        };
        let weights = m.weights.as_ref().map(|w| pipeline_dir.join(w));
        if let Some(path) = weights.as_ref().filter(|p| !p.is_file()) {
            bail!("weights file {} does not exist", path.display());
        }
        let (command, cwd) = (m.command.clone(), pipeline_dir.to_path_buf());
        let weights = weights.map(|p| rel_or_up(root, &p));
        Ok((JobModel::External { command, cwd }, weights))
    }

    /// Sequence `seq`'s evaluation, or the problem with its files.
    pub fn plan_sequence(
        &self,
        root: &Path,
        seq: SequenceId,
        (model, weights): (JobModel, Option<String>),
    ) -> anyhow::Result<SequencePlan> {
        let files = Located::find(root, seq)?.files;
        // The matcher's unset params are `auto`: resolved from the image
        // width here, so that the key and `explain` show them.
        let mut auto = Vec::new();
        let model = match model {
            JobModel::Sgm(o) => {
                let (w, h) = files.image_size()?;
                let (options, resolved) = o.with_auto_resolved(w);
                for (name, value) in resolved {
                    auto.push((name, value, format!("image {w}x{h}")));
                }
                JobModel::Sgm(options)
            }
            m => m,
        };
        let true_depth: Option<BTreeMap<FrameIndex, String>> = match self.truth {
            TruthParam::Auto if crate::domain::dataset::truth::locate(root, seq)?.is_some() => {
                let found = true_depth_files(root, seq)?;
                Some(found.into_iter().map(|(f, p)| (f, rel(root, &p))).collect())
            }
            _ => None,
        };
        let keyframe =
            [&files.left_image, &files.right_image, &files.left_depth].map(|p| rel(root, p));
        let settings = EvalSettings {
            seq,
            model_param: self.model.clone(),
            model,
            min_coverage: self.min_coverage,
            error_maps: self.error_maps,
            error_map_max_px: self.error_map_max_px,
            truth: true_depth.is_some(),
        };
        Ok(SequencePlan {
            settings,
            calibration: rel(root, &files.calibration),
            keyframe,
            weights,
            true_depth,
            auto,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::test_support::parse_eval_params;

    #[test]
    fn params_take_the_builtin_or_an_external_model() {
        assert_eq!(parse_eval_params("").unwrap(), EvalParams::default());
        let p = parse_eval_params("model = \"sgm\"\nsgm = { max_disp = 96 }").unwrap();
        assert_eq!(p.sgm.max_disp, Some(96));
        let p = parse_eval_params(
            "model = { command = \"run {manifest} --ckpt {weights}\", version = \"fs-1\", weights = \"w.pth\" }",
        )
        .unwrap();
        let ModelParam::External(m) = &p.model else {
            panic!("{p:?}")
        };
        assert_eq!(
            (m.version.as_str(), m.weights.as_deref()),
            ("fs-1", Some("w.pth"))
        );
        // The key holds the model as written.
        let json = serde_json::to_value(&p).unwrap();
        assert_eq!(json["model"]["command"], "run {manifest} --ckpt {weights}");
        let default = serde_json::to_value(EvalParams::default()).unwrap();
        assert_eq!(default["model"], "sgm");
    }

    #[test]
    fn params_reject_bad_models_and_values() {
        let err = |text: &str| format!("{:#}", parse_eval_params(text).unwrap_err());
        assert!(err("model = \"raft\"").contains("`model` is \"sgm\" or a table"));
        assert!(err("modle = \"sgm\"").contains("unknown field"));
        let ext = |cmd: &str, extra: &str| {
            err(&format!(
                "model = {{ command = \"{cmd}\", version = \"1\" }}\n{extra}"
            ))
        };
        assert!(ext("net {manifest}", "sgm = { scale = 0.5 }").contains("model = \"sgm\" only"));
        assert!(ext("net", "").contains("{manifest}"));
        assert!(ext("net {manifest} {gpu}", "").contains("unknown placeholder {gpu}"));
        assert!(ext("net {manifest} {weights}", "").contains("weights is not set"));
        assert!(err("min_coverage = 1.5").contains("min_coverage"));
        assert!(err("sgm = { scale = 0.0 }").contains("sgm.scale"));
    }

    #[test]
    fn resolve_model_refuses_missing_weights_and_names_them_relative_to_the_root() {
        let dir = tempfile::tempdir().unwrap();
        let (root, pipeline) = (dir.path().join("dataset"), dir.path().to_path_buf());
        let p = parse_eval_params("model = { command = \"net {manifest} {weights}\", version = \"1\", weights = \"w.pth\" }").unwrap();
        let err = format!("{:#}", p.resolve_model(&root, &pipeline).unwrap_err());
        assert!(
            err.contains("weights file") && err.contains("w.pth does not exist"),
            "{err}"
        );
        std::fs::write(dir.path().join("w.pth"), b"w").unwrap();
        let (model, weights) = p.resolve_model(&root, &pipeline).unwrap();
        assert!(matches!(model, JobModel::External { cwd, .. } if cwd == pipeline));
        assert_eq!(weights.as_deref(), Some("../w.pth"));
        let (model, weights) = EvalParams::default()
            .resolve_model(&root, &pipeline)
            .unwrap();
        assert!(matches!(model, JobModel::Sgm(o) if o == SgmOptions::default()));
        assert_eq!(weights, None);
    }
}
