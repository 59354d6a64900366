//! Pipeline stages: the bridge from `pipeline.toml` to engine tasks.
//!
//! A stage kind ([`StageKind`]) turns one `[stages.NAME]` declaration into
//! tasks, usually one per sequence found in the dataset root. [`plan`] plans
//! every stage in `after` order, so a stage can look up the tasks of the
//! stages it comes after through [`PlanContext`]. To add a kind, implement
//! [`StageKind`] and add one line to [`registry`].
//!
//! Stage `X.rs` plans step X (params, inputs, outputs, provenance); its
//! task's work is one call, `domain::X::run` (a user `command` stage runs
//! its shell command itself, filled in by `domain::command`). [`common`]
//! holds what every stage shares; [`report_inputs`], the report's upstream
//! files.

pub mod common;
pub mod command;
pub mod frames;
pub mod colmap;
pub mod scale;
pub mod reproject;
pub mod stereo;
pub mod keyframe;
pub mod split;
pub mod eval;
pub mod report;
pub mod report_inputs;
pub mod export;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use serde::de::DeserializeOwned;

use crate::domain::core::types::SequenceId;
use crate::domain::dataset::layout::{discover_sequences, no_sequences_message};
use crate::engine::config::{PipelineConfig, StageDecl};
use crate::engine::task::{Action, TaskId, TaskSpec};

/// The `kind = "..."` names of the builtin stage kinds: the one spelling
/// every stage (and `explain`) uses to find a kind among its `after`.
pub mod kinds {
    pub const COMMAND: &str = "command";
    pub const FRAMES: &str = "frames";
    pub const COLMAP: &str = "colmap";
    pub const SCALE: &str = "scale";
    pub const REPROJECT: &str = "reproject";
    pub const SPLIT: &str = "split";
    pub const EVAL: &str = "eval";
    pub const REPORT: &str = "report";
    pub const STEREO: &str = "stereo";
    pub const KEYFRAME: &str = "keyframe";
}

/// One kind of stage (`command`, `colmap`, ...).
pub trait StageKind: Send + Sync {
    /// The `kind = "..."` name in `pipeline.toml`.
    fn kind(&self) -> &'static str;

    /// Implementation version: bump it when the kind's code changes its
    /// output, so cached results of the old code are not reused.
    fn version(&self) -> u32;

    /// The tasks of one declared stage.
    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>>;

    /// Version probes (tool name -> argv) for tools this stage's tasks declare
    /// that are not in [`builtin_tool_probes`].
    fn tool_probes(
        &self,
        _decl: &StageDecl,
        _ctx: &PlanContext,
    ) -> anyhow::Result<BTreeMap<String, Vec<String>>> {
        Ok(BTreeMap::new())
    }
}

/// Every stage kind scaredc knows. Adding a kind is one line here.
pub fn registry() -> Vec<Box<dyn StageKind>> {
    vec![
        Box::new(command::CommandStage),
        Box::new(frames::FramesStage),
        Box::new(colmap::ColmapStage),
        Box::new(scale::ScaleStage),
        Box::new(reproject::ReprojectStage),
        Box::new(stereo::StereoStage),
        Box::new(keyframe::KeyframeStage),
        Box::new(split::SplitStage),
        Box::new(eval::EvalStage),
        Box::new(report::ReportStage),
    ]
}

/// Version probes of the external tools builtin stages run; the engine runs
/// each once per run (first non-empty output line) and keys tasks on it.
pub fn builtin_tool_probes() -> BTreeMap<String, Vec<String>> {
    let argv = |a: &[&str]| a.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    BTreeMap::from([
        ("colmap".to_string(), argv(&["colmap", "-h"])),
        ("ffmpeg".to_string(), argv(&["ffmpeg", "-version"])),
    ])
}

/// The planned pipeline: tasks (in stage order) and the tool probes they need.
pub struct Plan {
    pub tasks: Vec<TaskSpec>,
    pub tool_probes: BTreeMap<String, Vec<String>>,
}

/// What a stage sees while planning.
pub struct PlanContext<'a> {
    config: &'a PipelineConfig,
    sequences: &'a [SequenceId],
    planned: &'a BTreeMap<String, Vec<TaskSpec>>,
    /// Stages this one comes after, transitively: the only ones it may depend on.
    upstream_stages: BTreeSet<String>,
}

impl<'a> PlanContext<'a> {
    pub fn config(&self) -> &PipelineConfig {
        self.config
    }

    pub fn dataset_root(&self) -> &Path {
        &self.config.dataset
    }

    /// The sequences found in the dataset root, sorted.
    pub fn sequences(&self) -> &[SequenceId] {
        self.sequences
    }

    /// The stage's params for one sequence (or for a once-per-pipeline task
    /// with `None`), after overrides, as the stage's typed struct. Errors
    /// name the stage, key and line.
    pub fn params<T: DeserializeOwned>(
        &self,
        decl: &StageDecl,
        seq: Option<&SequenceId>,
    ) -> anyhow::Result<T> {
        self.config
            .stage_params(&decl.name, seq.map(|s| s.rel_dir()).as_deref())
    }

    /// The tasks of an upstream stage (one this stage is `after`, directly
    /// or transitively).
    pub fn upstream_tasks(&self, stage: &str) -> anyhow::Result<&'a [TaskSpec]> {
        if !self.upstream_stages.contains(stage) {
            anyhow::bail!("stage `{stage}` is not upstream of this stage; add it to `after`");
        }
        Ok(self.planned.get(stage).map(Vec::as_slice).unwrap_or(&[]))
    }

    /// The id of `stage`'s task for `seq` (or its once task with `None`),
    /// checking that the task exists.
    pub fn upstream_task(&self, stage: &str, seq: Option<&SequenceId>) -> anyhow::Result<TaskId> {
        let group = seq.map(SequenceId::rel_dir);
        let id = TaskId::new(stage, group.as_deref());
        if !self.upstream_tasks(stage)?.iter().any(|t| t.id == id) {
            anyhow::bail!("upstream stage `{stage}` has no task {id}");
        }
        Ok(id)
    }

    /// The stage of kind `kind` among `decl.after`, if one is listed (an
    /// optional upstream: a report without a `scale`, a split without a
    /// `stereo`); several of that kind is an error, as for `after_of_kind`.
    pub fn optional_after_of_kind(
        &self,
        decl: &StageDecl,
        kind: &str,
    ) -> anyhow::Result<Option<String>> {
        let listed = decl
            .after
            .iter()
            .any(|a| self.config.stage(a).is_some_and(|s| s.kind == kind));
        Ok(if listed {
            Some(self.after_of_kind(decl, kind)?.name.clone())
        } else {
            None
        })
    }

    /// The one stage of kind `kind` among `decl.after` (how a builtin stage
    /// finds, say, its `colmap` upstream whatever the user named it).
    pub fn after_of_kind(&self, decl: &StageDecl, kind: &str) -> anyhow::Result<&'a StageDecl> {
        let found: Vec<&StageDecl> = decl
            .after
            .iter()
            .filter_map(|a| self.config.stage(a))
            .filter(|s| s.kind == kind)
            .collect();
        match found.as_slice() {
            [one] => Ok(one),
            [] => anyhow::bail!(
                "stage `{}` needs a stage of kind `{kind}` in its `after`",
                decl.name
            ),
            _ => anyhow::bail!(
                "stage `{}` has several stages of kind `{kind}` in its `after`",
                decl.name
            ),
        }
    }

    /// The default dependencies of a task for `group`: for each stage in
    /// `decl.after`, its task for the same group, else its once task, else
    /// (for a once task) all of its tasks.
    pub fn after_deps(&self, decl: &StageDecl, group: Option<&str>) -> Vec<TaskId> {
        let mut deps = Vec::new();
        for a in &decl.after {
            let tasks = self.planned.get(a).map(Vec::as_slice).unwrap_or(&[]);
            let same: Vec<&TaskSpec> = tasks
                .iter()
                .filter(|t| t.group.as_deref() == group && group.is_some())
                .collect();
            let once: Vec<&TaskSpec> = tasks.iter().filter(|t| t.group.is_none()).collect();
            let chosen = if !same.is_empty() {
                same
            } else if !once.is_empty() {
                once
            } else if group.is_none() {
                tasks.iter().collect()
            } else {
                Vec::new()
            };
            deps.extend(chosen.into_iter().map(|t| t.id.clone()));
        }
        deps
    }

    /// A task of `decl` with its id, stage, version and resources filled in;
    /// the caller adds inputs, deps and tools.
    pub fn task(
        &self,
        decl: &StageDecl,
        version: u32,
        group: Option<&SequenceId>,
        params: serde_json::Value,
        action: Arc<dyn Action>,
    ) -> TaskSpec {
        let group = group.map(SequenceId::rel_dir);
        TaskSpec {
            id: TaskId::new(&decl.name, group.as_deref()),
            stage: decl.name.clone(),
            group,
            version,
            params,
            resolved: BTreeMap::new(),
            inputs: Vec::new(),
            deps: Vec::new(),
            tools: Vec::new(),
            aggregate: false,
            resources: decl.resources,
            action,
        }
    }
}

/// Plans the whole pipeline over the sequences in the dataset root.
pub fn plan(config: &PipelineConfig) -> anyhow::Result<Plan> {
    let sequences = discover_sequences(&config.dataset)?;
    if sequences.is_empty() {
        anyhow::bail!("{}", no_sequences_message(&config.dataset));
    }
    let groups: Vec<String> = sequences.iter().map(SequenceId::rel_dir).collect();
    config.check_overrides_match(&groups)?;
    let kinds = registry();
    let mut planned: BTreeMap<String, Vec<TaskSpec>> = BTreeMap::new();
    let mut tool_probes = builtin_tool_probes();
    let mut order = Vec::new();
    for decl in config.stages_in_order() {
        let Some(kind) = kinds.iter().find(|k| k.kind() == decl.kind) else {
            let known: Vec<&str> = kinds.iter().map(|k| k.kind()).collect();
            anyhow::bail!(
                "{}:{}: stages.{}.kind: unknown stage kind `{}` (known: {})",
                config.path.display(),
                decl.line,
                decl.name,
                decl.kind,
                known.join(", ")
            );
        };
        let ctx = PlanContext {
            config,
            sequences: &sequences,
            planned: &planned,
            upstream_stages: config.upstream_of(decl),
        };
        let tasks = kind
            .plan(decl, &ctx)
            .with_context(|| format!("planning stage `{}`", decl.name))?;
        if let Some(t) = tasks.iter().find(|t| t.stage != decl.name) {
            anyhow::bail!(
                "stage `{}` planned task {} for another stage",
                decl.name,
                t.id
            );
        }
        tool_probes.extend(kind.tool_probes(decl, &ctx)?);
        order.push(decl.name.clone());
        planned.insert(decl.name.clone(), tasks);
    }
    let tasks = order
        .into_iter()
        .flat_map(|s| planned.remove(&s).unwrap_or_default())
        .collect();
    Ok(Plan { tasks, tool_probes })
}
