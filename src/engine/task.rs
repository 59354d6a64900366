//! What a task is, as the engine sees it: an id, everything that goes into its
//! key, its resources, and an opaque [`Action`] that produces its outputs.
//!
//! This file is the contract between `engine/` and `stages/`. Stages build
//! [`TaskSpec`]s; the engine hashes, schedules, executes, caches and records
//! provenance. An action only ever sees a [`TaskContext`]: it reads inputs
//! through it, writes outputs into [`TaskContext::out_dir`] at their final
//! out-tree-relative paths, and runs external programs through
//! [`TaskContext::run_command`] so that they are logged and recorded.
//!
//! The context enforces invariant 1 (a key covers every input): it hands
//! out the path of a declared input or of a declared upstream task's output
//! only, and refuses any other with an error naming it.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::hash::ContentHash;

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

#[cfg(test)]
impl TaskSpec {
    /// A task for engine unit tests: `id` is `stage/group`, version 1, no
    /// params, inputs or tools, default resources.
    pub(crate) fn for_test(
        id: &str,
        deps: &[&str],
        aggregate: bool,
        action: Arc<dyn Action>,
    ) -> Self {
        TaskSpec {
            id: TaskId(id.to_string()),
            stage: id.split('/').next().unwrap().to_string(),
            group: id.split_once('/').map(|(_, g)| g.to_string()),
            version: 1,
            params: serde_json::json!({}),
            resolved: BTreeMap::new(),
            inputs: vec![],
            deps: deps.iter().map(|d| TaskId(d.to_string())).collect(),
            tools: vec![],
            aggregate,
            resources: Resources::default(),
            action,
        }
    }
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
}

/// The first line of an error or refusal, trimmed: what one-line summaries
/// (skip reasons, `status`, the release summary) show of it.
pub fn first_line(text: &str) -> &str {
    text.lines().next().unwrap_or("").trim()
}

/// Upstream tasks of an aggregate that did not complete.
pub type Incompletes = BTreeMap<TaskId, Incomplete>;

/// The upstream results a task reads: task -> (key hash, manifest).
pub type Upstream = BTreeMap<TaskId, (ContentHash, OutputManifest)>;

/// One file in an output manifest.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// blake3 of the content (serialised as lowercase hex).
    pub hash: ContentHash,
    pub size: u64,
    /// Kept in the cache for downstream tasks only, never materialised in an
    /// out tree (written below [`TaskContext::cache_only_dir`]): an
    /// intermediate that the release leaves out, like the original labels
    /// the eval stage scores but a compact release does not publish.
    /// Left out of the serialised form when false, so the records (and the
    /// manifest hashes downstream keys see) of every task that has none are
    /// byte-identical to those written before the field existed.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub cache_only: bool,
}

impl OutputFile {
    /// A published output: materialised in the out tree.
    pub fn published(hash: ContentHash, size: u64) -> Self {
        OutputFile {
            hash,
            size,
            cache_only: false,
        }
    }
}

/// The files a task produced, keyed by out-tree-relative path (sorted).
pub type OutputManifest = BTreeMap<String, OutputFile>;

/// The entries of `manifest` that are materialised in the out tree (all but
/// the [`OutputFile::cache_only`] ones).
pub fn published(manifest: &OutputManifest) -> impl Iterator<Item = (&String, &OutputFile)> {
    manifest.iter().filter(|(_, f)| !f.cache_only)
}

/// The staging subdirectory for cache-only outputs: a file written at
/// `CACHE_ONLY_DIR/<rel>` becomes the cache-only output `<rel>`.
pub const CACHE_ONLY_DIR: &str = ".cache-only";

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
    /// What the command cost (wall, CPU, peak RSS); absent in records
    /// written before it was kept. Never part of a key.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub usage: Option<super::child::ChildUsage>,
}

/// What an action sees while it runs.
pub struct TaskContext {
    pub(crate) id: TaskId,
    pub(crate) dataset_root: PathBuf,
    pub(crate) out_root: PathBuf,
    pub(crate) staging: PathBuf,
    pub(crate) threads: usize,
    pub(crate) params: serde_json::Value,
    /// The task's declared dataset inputs (dataset-relative).
    pub(crate) inputs: BTreeSet<String>,
    pub(crate) upstream: BTreeMap<TaskId, OutputManifest>,
    pub(crate) commands: Vec<CommandRecord>,
    pub(crate) uses: BTreeMap<String, Vec<UsedRef>>,
    pub(crate) incomplete: Incompletes,
    pub(crate) refused: Option<String>,
    /// The cache's `objects/`, where upstream cache-only outputs are read
    /// from (`None` outside the engine: such a context cannot read them).
    pub(crate) objects: Option<PathBuf>,
    /// Scratch dirs handed out by [`TaskContext::scratch_dir`], removed
    /// with the context (or by a forced exit, `interrupt`).
    scratch: Vec<(tempfile::TempDir, super::interrupt::Leftover)>,
}

impl TaskContext {
    /// A context for running an action outside the engine (unit tests of
    /// stage actions). `upstream` manifests must describe files that exist
    /// under `out_root`. It declares no dataset inputs: add the task's with
    /// [`TaskContext::with_inputs`].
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
            inputs: BTreeSet::new(),
            upstream,
            commands: Vec::new(),
            uses: BTreeMap::new(),
            incomplete: Incompletes::new(),
            refused: None,
            objects: None,
            scratch: Vec::new(),
        }
    }

    /// The same context reading upstream cache-only outputs from a cache's
    /// `objects/` dir.
    pub fn with_objects(mut self, objects: PathBuf) -> Self {
        self.objects = Some(objects);
        self
    }

    /// A fresh scratch dir `scaredc-NAME-XXXXXX` in the temp folder, for
    /// working files that are not outputs (COLMAP's images and database).
    /// It is removed when the task ends, whether it succeeded, failed or was
    /// interrupted; a forced exit after a signal removes it too.
    pub fn scratch_dir(&mut self, name: &str) -> anyhow::Result<PathBuf> {
        use anyhow::Context;
        let dir = tempfile::Builder::new()
            .prefix(&format!("scaredc-{name}-"))
            .tempdir()
            .with_context(|| {
                format!("cannot create a scratch dir for {name} in the temp folder")
            })?;
        let path = dir.path().to_path_buf();
        let leftover = super::interrupt::remove_on_forced_exit(path.clone());
        self.scratch.push((dir, leftover));
        Ok(path)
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

    /// Declares the dataset inputs the action may open (the task's `inputs`).
    pub fn with_inputs(mut self, inputs: impl IntoIterator<Item = String>) -> Self {
        self.inputs.extend(inputs);
        self
    }

    pub fn id(&self) -> &TaskId {
        &self.id
    }

    /// The dataset root, for naming it to a command (`{dataset}`); an action
    /// reads files through [`TaskContext::input_path`], never below this.
    pub fn dataset_root(&self) -> &Path {
        &self.dataset_root
    }

    /// The out tree, where upstream outputs are materialised (read-only for
    /// actions, which read them through [`TaskContext::upstream_file`]).
    pub fn out_root(&self) -> &Path {
        &self.out_root
    }

    /// Absolute path of a declared dataset input; an undeclared one is refused.
    pub fn input_path(&self, rel: &str) -> anyhow::Result<PathBuf> {
        if !self.inputs.contains(rel) {
            anyhow::bail!(
                "task {} read {rel}, which is not one of its declared inputs",
                self.id
            );
        }
        Ok(self.dataset_root.join(rel))
    }

    /// Absolute path of a dataset directory whose every file is a declared
    /// input (a sequence's unpacked `frame_data/`): a file in it that is not
    /// declared, or a directory without any declared file, is refused.
    pub fn input_dir(&self, rel: &str) -> anyhow::Result<PathBuf> {
        use anyhow::Context;
        let dir = self.dataset_root.join(rel);
        let prefix = format!("{}/", rel.trim_end_matches('/'));
        let mut declared = 0;
        for e in
            std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))?
        {
            let e = e?;
            if !e.file_type()?.is_file() {
                continue;
            }
            let name = e.file_name();
            let file = format!("{prefix}{}", name.to_string_lossy());
            if !self.inputs.contains(&file) {
                anyhow::bail!(
                    "task {} read {file}, which is not one of its declared inputs",
                    self.id
                );
            }
            declared += 1;
        }
        if declared == 0 {
            anyhow::bail!(
                "task {} read {rel}, a directory holding none of its declared inputs",
                self.id
            );
        }
        Ok(dir)
    }

    /// The manifest of a declared upstream task.
    pub fn upstream(&self, dep: &TaskId) -> anyhow::Result<&OutputManifest> {
        self.upstream.get(dep).ok_or_else(|| {
            anyhow::anyhow!("task {} did not declare {} as a dependency", self.id, dep)
        })
    }

    /// Absolute path of one output of a declared upstream task (materialised
    /// in the out tree, or for a cache-only output its object in the cache,
    /// read-only); anything else is refused.
    pub fn upstream_file(&self, dep: &TaskId, rel: &str) -> anyhow::Result<PathBuf> {
        let Some(manifest) = self.upstream.get(dep) else {
            anyhow::bail!(
                "task {} read {rel} of {dep}, which is not one of its declared dependencies",
                self.id
            );
        };
        let Some(file) = manifest.get(rel) else {
            anyhow::bail!(
                "task {} read {rel}, which upstream task {dep} did not produce",
                self.id
            );
        };
        if file.cache_only {
            let Some(objects) = &self.objects else {
                anyhow::bail!(
                    "task {} read {rel}, a cache-only output of {dep}, without a cache",
                    self.id
                );
            };
            return Ok(super::hash::object_path(objects, &file.hash));
        }
        Ok(self.out_root.join(rel))
    }

    /// Whether a declared upstream task published `rel` in the out tree (a
    /// stage listing release files asks: which ones there are depends on
    /// the upstream's params, a compact or a full release).
    pub fn upstream_publishes(&self, dep: &TaskId, rel: &str) -> bool {
        self.upstream
            .get(dep)
            .and_then(|m| m.get(rel))
            .is_some_and(|f| !f.cache_only)
    }

    /// Where the action writes a cache-only output `rel`: kept in the cache
    /// for downstream tasks and never materialised ([`OutputFile::cache_only`]).
    pub fn cache_only_dir(&self) -> PathBuf {
        self.staging.join(CACHE_ONLY_DIR)
    }

    /// Absolute paths of the outputs `keep` accepts (by out-tree-relative
    /// path) of those of `deps` that completed (an aggregate task is handed
    /// the others too, as incomplete), in `deps` order and then path order.
    pub fn upstream_outputs(
        &self,
        deps: &[TaskId],
        keep: impl Fn(&str) -> bool,
    ) -> anyhow::Result<Vec<PathBuf>> {
        let mut files = Vec::new();
        for t in deps.iter().filter(|t| !self.incomplete.contains_key(*t)) {
            for rel in self.upstream(t)?.keys().filter(|r| keep(r)) {
                files.push(self.upstream_file(t, rel)?);
            }
        }
        Ok(files)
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
        if let Some(signal) = super::interrupt::received() {
            let program = argv[0].clone();
            return Err(super::child::CommandStopped::NotStarted { program, signal }.into());
        }
        let out = log_file.try_clone()?;
        let started = std::time::Instant::now();
        super::interrupt::prepare_child(cmd);
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(log_file))
            .spawn()
            .with_context(|| format!("cannot start {}", argv[0]))?;
        let registered = super::interrupt::Children::register(&child);
        let (status, usage) = super::child::wait_measured(child, started)
            .with_context(|| format!("waiting for {}", argv[0]))?;
        drop(registered);
        self.commands.push(CommandRecord {
            argv: argv.clone(),
            env,
            exit_code: status.code(),
            log: log.to_string(),
            usage: Some(usage),
        });
        if !status.success() {
            let text = std::fs::read_to_string(&log_path).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(15).collect();
            let tail: Vec<&str> = tail.into_iter().rev().collect();
            let tail = tail.join("\n");
            if let Some(e) = super::child::stopped(&argv[0], status, log, &tail) {
                return Err(e.into());
            }
            let how = super::child::how_it_ended(status);
            anyhow::bail!("{} {how} (log {log}):\n{tail}", argv[0]);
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

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx(dir: &Path) -> TaskContext {
        let up = TaskId("frames/dataset_1/keyframe_1".to_string());
        let mut manifest = OutputManifest::new();
        manifest.insert(
            "dataset_1/keyframe_1/frames.json".to_string(),
            OutputFile {
                cache_only: false,
                hash: ContentHash::of_bytes(b"{}"),
                size: 2,
            },
        );
        TaskContext::new(
            TaskId("scale/dataset_1/keyframe_1".to_string()),
            dir.join("data"),
            dir.join("out"),
            dir.join("staging"),
            1,
            serde_json::json!({}),
            BTreeMap::from([(up, manifest)]),
        )
        .with_inputs(["dataset_1/keyframe_1/left_depth_map.tiff".to_string()])
    }

    #[test]
    fn only_declared_inputs_are_handed_out() {
        let dir = tempfile::tempdir().unwrap();
        let c = ctx(dir.path());
        assert_eq!(
            c.input_path("dataset_1/keyframe_1/left_depth_map.tiff")
                .unwrap(),
            dir.path()
                .join("data/dataset_1/keyframe_1/left_depth_map.tiff")
        );
        let e = c
            .input_path("dataset_1/keyframe_1/endoscope_calibration.yaml")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "task scale/dataset_1/keyframe_1 read dataset_1/keyframe_1/endoscope_calibration.yaml, which is not one of its declared inputs"
        );
        // Not by a detour either.
        assert!(
            c.input_path("dataset_1/keyframe_1/../keyframe_1/left_depth_map.tiff")
                .is_err()
        );
    }

    #[test]
    fn only_outputs_of_declared_upstream_tasks_are_handed_out() {
        let dir = tempfile::tempdir().unwrap();
        let c = ctx(dir.path());
        let frames = TaskId("frames/dataset_1/keyframe_1".to_string());
        assert_eq!(
            c.upstream_file(&frames, "dataset_1/keyframe_1/frames.json")
                .unwrap(),
            dir.path().join("out/dataset_1/keyframe_1/frames.json")
        );
        let e = c
            .upstream_file(&frames, "dataset_1/keyframe_1/frames/right/000000.png")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dataset_1/keyframe_1/frames/right/000000.png")
                && e.contains("did not produce"),
            "{e}"
        );
        let colmap = TaskId("colmap/dataset_1/keyframe_1".to_string());
        let e = c
            .upstream_file(&colmap, "dataset_1/keyframe_1/colmap/registration.json")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("dataset_1/keyframe_1/colmap/registration.json")
                && e.contains("not one of its declared dependencies"),
            "{e}"
        );
    }

    #[test]
    fn upstream_outputs_are_the_kept_files_of_complete_tasks() {
        let dir = tempfile::tempdir().unwrap();
        let frames = TaskId("frames/dataset_1/keyframe_1".to_string());
        let mut c = ctx(dir.path());
        let log = "logs/frames/dataset_1/keyframe_1.log".to_string();
        let file = c.upstream[&frames]["dataset_1/keyframe_1/frames.json"].clone();
        c.upstream.get_mut(&frames).unwrap().insert(log, file);
        let not_log = |r: &str| !r.starts_with("logs/");
        assert_eq!(
            c.upstream_outputs(std::slice::from_ref(&frames), not_log)
                .unwrap(),
            [dir.path().join("out/dataset_1/keyframe_1/frames.json")]
        );
        assert_eq!(
            c.upstream_outputs(std::slice::from_ref(&frames), |_| true)
                .unwrap()
                .len(),
            2
        );
        let colmap = TaskId("colmap/dataset_1/keyframe_1".to_string());
        assert!(c.upstream_outputs(&[colmap], not_log).is_err());
        let failed = Incomplete {
            kind: IncompleteKind::Failed,
            cause: frames.clone(),
            cause_kind: IncompleteKind::Failed,
            reason: "boom".to_string(),
        };
        let c = c.with_incomplete(Incompletes::from([(frames.clone(), failed)]));
        assert!(c.upstream_outputs(&[frames], not_log).unwrap().is_empty());
    }

    #[test]
    fn an_input_dir_must_hold_only_declared_files() {
        let dir = tempfile::tempdir().unwrap();
        let fd = dir.path().join("data/dataset_1/keyframe_1/data/frame_data");
        std::fs::create_dir_all(&fd).unwrap();
        for f in ["frame_data000000.json", "frame_data000001.json"] {
            std::fs::write(fd.join(f), "{}").unwrap();
        }
        let rel = "dataset_1/keyframe_1/data/frame_data";
        let declared = |files: &[&str]| {
            ctx(dir.path()).with_inputs(files.iter().map(|f| format!("{rel}/{f}")))
        };
        let both = declared(&["frame_data000000.json", "frame_data000001.json"]);
        assert_eq!(both.input_dir(rel).unwrap(), fd);
        let e = declared(&["frame_data000000.json"])
            .input_dir(rel)
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("{rel}/frame_data000001.json")), "{e}");
        let e = ctx(dir.path()).input_dir(rel).unwrap_err().to_string();
        assert!(e.contains(rel), "{e}");
    }

    /// Reads its keyframe depth and, when asked to, a calibration it did not declare.
    struct Reader {
        undeclared: bool,
    }

    impl Action for Reader {
        fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
            let _ = ctx.input_path("dataset_1/keyframe_1/left_depth_map.tiff")?;
            if self.undeclared {
                let p = ctx.input_path("dataset_1/keyframe_1/endoscope_calibration.yaml")?;
                std::fs::read(p)?;
            }
            Ok(())
        }
    }

    #[test]
    fn an_undeclared_read_fails_the_action() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = ctx(dir.path());
        Reader { undeclared: false }.run(&mut c).unwrap();
        let e = Reader { undeclared: true }.run(&mut c).unwrap_err();
        assert!(
            e.to_string()
                .contains("dataset_1/keyframe_1/endoscope_calibration.yaml"),
            "{e}"
        );
    }
}
