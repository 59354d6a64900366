//! What a task is, as the engine sees it: an id, everything that goes into its
//! key, its resources, and an opaque [`Action`] that produces its outputs.
//!
//! This file is the contract between `engine/` and `stages/`. Stages build
//! [`TaskSpec`]s; the engine hashes, schedules, executes, caches and records
//! provenance. An action only ever sees a [`TaskContext`]: it reads inputs
//! through it, writes outputs into [`TaskContext::out_dir`] at their final
//! out-tree-relative paths, and runs external programs through
//! [`TaskContext::run_command`] so that they are logged and recorded.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

/// A task's stable, human-readable id: `stage/group` (`colmap/dataset_1/keyframe_2`)
/// or just `stage` for a task that runs once (`split`).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct TaskId(pub String);

impl TaskId {
    pub fn new(stage: &str, group: Option<&str>) -> Self {
        match group {
            Some(g) => TaskId(format!("{stage}/{g}")),
            None => TaskId(stage.to_string()),
        }
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Resources a task declares. The local scheduler admits tasks while the sum
/// of running `threads` fits `--jobs`; the SLURM executor maps them to
/// `--cpus-per-task`, `--mem`, `--time` and `--gres=gpu:N`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Resources {
    pub threads: u32,
    pub mem_mb: u64,
    pub time_min: u32,
    pub gpus: u32,
}

impl Default for Resources {
    fn default() -> Self {
        Resources {
            threads: 1,
            mem_mb: 1024,
            time_min: 60,
            gpus: 0,
        }
    }
}

/// Everything the engine needs to know about one task.
///
/// All fields except `action` and `resources` go into the task key (with the
/// content hashes of `inputs`, the output hashes of `deps`, the versions of
/// `tools` and the schema salt).
#[derive(Clone)]
pub struct TaskSpec {
    pub id: TaskId,
    /// The stage's name in `pipeline.toml`.
    pub stage: String,
    /// The group the task fans out over (a sequence id such as
    /// `dataset_1/keyframe_2`), or `None` for a once-per-pipeline task.
    pub group: Option<String>,
    /// Implementation version of the stage kind; a developer bumps it when the
    /// stage's code changes its output.
    pub version: u32,
    /// Resolved params (after per-group overrides). Must be a JSON object; the
    /// engine serialises it canonically (sorted keys).
    pub params: serde_json::Value,
    /// Params given as `"auto"` and what the stage resolved them to from
    /// the data at plan time (param path -> value and why). In the key, and
    /// shown by `explain` as `first_octave: auto -> 0 (image 1280x1024)`.
    pub resolved: BTreeMap<String, ResolvedParam>,
    /// Input files, relative to the dataset root, `/`-separated.
    pub inputs: Vec<String>,
    /// Upstream tasks whose outputs this task reads.
    pub deps: Vec<TaskId>,
    /// Names of external tools the task runs (`colmap`, `ffmpeg`); the engine
    /// probes each tool's version once per run.
    pub tools: Vec<String>,
    /// An aggregate task (a release-wide table, a split) runs once every
    /// dependency has settled, whether or not it succeeded: it reads the
    /// ones that did and is told which did not ([`TaskContext::incomplete`]).
    /// A plain task is skipped when a dependency fails.
    pub aggregate: bool,
    pub resources: Resources,
    pub action: Arc<dyn Action>,
}

impl fmt::Debug for TaskSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TaskSpec")
            .field("id", &self.id)
            .field("stage", &self.stage)
            .field("group", &self.group)
            .field("version", &self.version)
            .field("params", &self.params)
            .field("resolved", &self.resolved)
            .field("inputs", &self.inputs.len())
            .field("deps", &self.deps)
            .field("tools", &self.tools)
            .field("aggregate", &self.aggregate)
            .field("resources", &self.resources)
            .finish()
    }
}

/// An `auto` param resolved from the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResolvedParam {
    pub value: serde_json::Value,
    /// What in the data chose it (`image 1280x1024`).
    pub because: String,
}

/// The work of a task. Must be a pure function of what the task key covers:
/// it may read only its declared inputs and its deps' outputs.
pub trait Action: Send + Sync + 'static {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()>;
}

/// How an upstream task of an aggregate did not complete.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum IncompleteKind {
    /// Its action failed.
    Failed,
    /// One of its own dependencies failed or refused.
    Skipped,
    /// It completed with a refusal: its outputs (diagnostics) exist, but its
    /// dependents must not use them as a result.
    Refused,
}

impl IncompleteKind {
    pub fn name(self) -> &'static str {
        match self {
            IncompleteKind::Failed => "failed",
            IncompleteKind::Skipped => "skipped",
            IncompleteKind::Refused => "refused",
        }
    }
}

/// An upstream task of an aggregate that did not complete, and why.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Incomplete {
    pub kind: IncompleteKind,
    /// The task that failed or refused: the upstream itself, or for a
    /// skipped one the task its skip goes back to.
    pub cause: TaskId,
    /// `failed` or `refused`: what the cause did.
    pub cause_kind: IncompleteKind,
    /// The cause's error or refusal.
    pub reason: String,
}

impl Incomplete {
    /// As the task key holds it: `skipped (colmap/dataset_1/keyframe_1 failed): <reason>`.
    pub fn key_text(&self) -> String {
        format!(
            "{} ({} {}): {}",
            self.kind.name(),
            self.cause,
            self.cause_kind.name(),
            self.reason
        )
    }

    /// One line for people: `colmap/dataset_1/keyframe_1 failed: <first line of the reason>`.
    pub fn summary(&self) -> String {
        let first = self.reason.lines().next().unwrap_or("").trim();
        format!("{} {}: {first}", self.cause, self.cause_kind.name())
    }
}

/// Upstream tasks of an aggregate that did not complete.
pub type Incompletes = BTreeMap<TaskId, Incomplete>;

/// One file in an output manifest.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// blake3 of the content, lowercase hex.
    pub hash: String,
    pub size: u64,
}

/// The files a task produced, keyed by out-tree-relative path (sorted).
pub type OutputManifest = BTreeMap<String, OutputFile>;

/// Something a particular output file was made from (to narrow its
/// provenance record below "all of the task's inputs").
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum UsedRef {
    /// A dataset input, by dataset-relative path.
    Input(String),
    /// An upstream output, by task and out-tree-relative path.
    Upstream(TaskId, String),
}

/// An external command as run, for provenance.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CommandRecord {
    pub argv: Vec<String>,
    /// Only the variables the action set explicitly.
    pub env: BTreeMap<String, String>,
    pub exit_code: Option<i32>,
    /// Out-tree-relative path of the captured stdout+stderr log.
    pub log: String,
}

/// What an action sees while it runs.
pub struct TaskContext {
    pub(crate) id: TaskId,
    pub(crate) dataset_root: PathBuf,
    pub(crate) out_root: PathBuf,
    pub(crate) staging: PathBuf,
    pub(crate) threads: usize,
    pub(crate) params: serde_json::Value,
    pub(crate) upstream: BTreeMap<TaskId, OutputManifest>,
    pub(crate) commands: Vec<CommandRecord>,
    pub(crate) uses: BTreeMap<String, Vec<UsedRef>>,
    pub(crate) incomplete: Incompletes,
    pub(crate) refused: Option<String>,
}

impl TaskContext {
    /// A context for running an action outside the engine (unit tests of
    /// stage actions). `upstream` manifests must describe files that exist
    /// under `out_root`.
    pub fn new(
        id: TaskId,
        dataset_root: PathBuf,
        out_root: PathBuf,
        staging: PathBuf,
        threads: usize,
        params: serde_json::Value,
        upstream: BTreeMap<TaskId, OutputManifest>,
    ) -> Self {
        TaskContext {
            id,
            dataset_root,
            out_root,
            staging,
            threads,
            params,
            upstream,
            commands: Vec::new(),
            uses: BTreeMap::new(),
            incomplete: Incompletes::new(),
            refused: None,
        }
    }

    /// The same context for an aggregate task, told which upstream tasks did
    /// not complete (a refused one is also in the upstream manifests).
    pub fn with_incomplete(mut self, incomplete: Incompletes) -> Self {
        self.incomplete = incomplete;
        self
    }

    /// Upstream tasks that did not complete (aggregate tasks only; empty
    /// otherwise, since a plain task runs only when all of them did).
    pub fn incomplete(&self) -> &Incompletes {
        &self.incomplete
    }

    /// Completes the task with a refusal: its outputs are committed (they
    /// are the evidence) and cached like any result, but the run reports it
    /// as refused, plain dependents are skipped and aggregates list it as
    /// incomplete. For results the task's own evidence contradicts.
    pub fn refuse(&mut self, reason: impl Into<String>) {
        self.refused = Some(reason.into());
    }

    /// The refusal, if [`TaskContext::refuse`] was called.
    pub fn refusal(&self) -> Option<&str> {
        self.refused.as_deref()
    }

    pub fn id(&self) -> &TaskId {
        &self.id
    }

    pub fn dataset_root(&self) -> &Path {
        &self.dataset_root
    }

    /// The out tree, where upstream outputs are materialised (read-only for actions).
    pub fn out_root(&self) -> &Path {
        &self.out_root
    }

    /// Absolute path of a declared dataset input.
    pub fn input_path(&self, rel: &str) -> PathBuf {
        self.dataset_root.join(rel)
    }

    /// The manifest of a declared upstream task.
    pub fn upstream(&self, dep: &TaskId) -> anyhow::Result<&OutputManifest> {
        self.upstream.get(dep).ok_or_else(|| {
            anyhow::anyhow!("task {} did not declare {} as a dependency", self.id, dep)
        })
    }

    /// Absolute path of one upstream output (materialised in the out tree).
    pub fn upstream_file(&self, dep: &TaskId, rel: &str) -> anyhow::Result<PathBuf> {
        let manifest = self.upstream(dep)?;
        if !manifest.contains_key(rel) {
            anyhow::bail!("upstream task {dep} has no output {rel}");
        }
        Ok(self.out_root.join(rel))
    }

    /// The staging directory: write outputs at their final out-tree-relative
    /// paths below it. The engine moves them into place only on success.
    pub fn out_dir(&self) -> &Path {
        &self.staging
    }

    /// Threads this task may use (its declared `threads`).
    pub fn threads(&self) -> usize {
        self.threads
    }

    pub fn params(&self) -> &serde_json::Value {
        &self.params
    }

    /// Runs an external command with stdout and stderr captured to `log`
    /// (out-tree-relative, kept with the outputs), records it for provenance,
    /// and fails with the log's tail if it exits non-zero.
    pub fn run_command(
        &mut self,
        cmd: &mut std::process::Command,
        log: &str,
    ) -> anyhow::Result<()> {
        use anyhow::Context;
        use std::process::Stdio;
        let log_path = self.staging.join(log);
        if let Some(parent) = log_path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        let mut log_file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .with_context(|| format!("opening log {}", log_path.display()))?;
        let mut argv = vec![cmd.get_program().to_string_lossy().into_owned()];
        argv.extend(cmd.get_args().map(|a| a.to_string_lossy().into_owned()));
        let env: BTreeMap<String, String> = cmd
            .get_envs()
            .filter_map(|(k, v)| {
                Some((
                    k.to_string_lossy().into_owned(),
                    v?.to_string_lossy().into_owned(),
                ))
            })
            .collect();
        {
            use std::io::Write;
            writeln!(log_file, "$ {}", argv.join(" "))?;
        }
        let out = log_file.try_clone()?;
        let status = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(log_file))
            .status()
            .with_context(|| format!("cannot start {}", argv[0]))?;
        self.commands.push(CommandRecord {
            argv: argv.clone(),
            env,
            exit_code: status.code(),
            log: log.to_string(),
        });
        if !status.success() {
            let text = std::fs::read_to_string(&log_path).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(15).collect();
            let tail: Vec<&str> = tail.into_iter().rev().collect();
            anyhow::bail!(
                "{} exited with {} (log {}):\n{}",
                argv[0],
                status
                    .code()
                    .map_or("a signal".to_string(), |c| format!("status {c}")),
                log,
                tail.join("\n")
            );
        }
        Ok(())
    }

    /// Narrows the provenance of one output to the inputs it was made from.
    /// Outputs without a note are recorded as using all of the task's inputs.
    pub fn note_uses(&mut self, output_rel: &str, used: Vec<UsedRef>) {
        let mut used = used;
        used.sort();
        used.dedup();
        self.uses.insert(output_rel.to_string(), used);
    }

    /// Commands run so far (for the engine's provenance record).
    pub fn commands(&self) -> &[CommandRecord] {
        &self.commands
    }
}
