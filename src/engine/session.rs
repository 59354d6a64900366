//! A [`Session`]: one pipeline, sealed into a graph, with its cache, out
//! tree, stat cache and tool versions. It answers the questions every
//! command asks: what is a task's key, is its result cached, is it
//! materialised, and if not, why not. Its stores are private: commands ask
//! it (`lock`, `failure`, `pin_run`, ...) rather than reach into them.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, RwLock};

use anyhow::Context;
use rayon::prelude::*;

use super::cache::Cache;
use super::commit::{Workspace, execute_and_commit};
use super::config::PipelineConfig;
use super::dir_lock::{DirLock, SharedLock};
use super::graph::{SealedGraph, TaskGraph};
use super::hash::{ContentHash, StatCache};
use super::key::{SCHEMA_SALT, TaskKey, manifest_hash};
use super::outtree::{FailureState, OutTree};
use super::record::ActionRecord;
use super::task::{
    Incomplete, IncompleteKind, Incompletes, OutputManifest, TaskId, TaskSpec, Upstream, published,
};
use super::task_lock::TaskLock;
use super::tools::ToolVersions;

pub struct Session {
    config: PipelineConfig,
    graph: SealedGraph,
    cache: Cache,
    out: OutTree,
    stat: StatCache,
    tools: ToolVersions,
    /// What [`Session::prehash_inputs`] found, per task position and input
    /// (`None`: not hashed, or its error is left to [`Session::key_for`]):
    /// each input is stat'ed once per run, not once more per key.
    prehashed: RwLock<Vec<Vec<Option<ContentHash>>>>,
}

/// The cache and out-tree locks of a mutating command, released on drop.
pub struct RunLocks {
    _out: DirLock,
    /// Shared: other runs (other out trees) may use the cache at once.
    _cache: SharedLock,
}

/// Whether a task must run.
pub enum Verdict {
    /// The cache holds this result. `restore` lists out-tree files that are
    /// missing or modified (objects verified intact); empty and
    /// `materialised` means nothing to do.
    Hit {
        record: Arc<ActionRecord>,
        restore: Vec<String>,
        materialised: bool,
    },
    /// It must run, for these reasons.
    Run(Vec<String>),
}

impl Verdict {
    /// The verdict as an [`EvalState`] (what `status`, `run --dry-run`,
    /// `explain` and the run's own report word).
    pub fn state(&self) -> EvalState {
        match self {
            Verdict::Hit { record, .. } if record.refused.is_some() => {
                EvalState::Refused(record.refused.clone().unwrap_or_default())
            }
            Verdict::Hit {
                restore,
                materialised: true,
                ..
            } if restore.is_empty() => EvalState::Fresh,
            Verdict::Hit {
                record, restore, ..
            } => EvalState::Restore {
                missing: restore.len(),
                of: record.manifest.len(),
            },
            Verdict::Run(reasons) => EvalState::Stale(reasons.clone()),
        }
    }
}

/// One task as `status` and `run --dry-run` see it.
pub struct Evaluation {
    pub index: usize,
    /// `None` while an upstream task would run first (its output is unknown).
    pub key: Option<ContentHash>,
    pub state: EvalState,
}

pub enum EvalState {
    /// Cached and materialised.
    Fresh,
    /// Cached; `missing` of its `of` outputs are to be (re)linked into the
    /// out tree (0: all there, but the out tree records another result).
    Restore {
        missing: usize,
        of: usize,
    },
    Stale(Vec<String>),
    Blocked(TaskId),
    /// Cached, and a refusal.
    Refused(String),
}

/// Who words an [`EvalState`]: each command has said it its own way, and
/// scripts read these lines, so the wording is kept per command (in one place).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wording {
    /// `run`, after serving a hit.
    Run,
    /// `run --dry-run`.
    DryRun,
    /// `status`.
    Status,
    /// `explain`'s `state` line.
    Explain,
}

impl EvalState {
    /// Whether the cache serves this task (a hit).
    pub fn is_hit(&self) -> bool {
        matches!(
            self,
            EvalState::Fresh | EvalState::Restore { .. } | EvalState::Refused(_)
        )
    }

    /// `status`'s name for the state.
    pub fn name(&self) -> &'static str {
        match self {
            EvalState::Fresh => "fresh",
            EvalState::Restore { .. } => "restore",
            EvalState::Stale(_) | EvalState::Blocked(_) => "stale",
            EvalState::Refused(_) => "refused",
        }
    }

    /// The reasons a command gives for this state: the one place a verdict
    /// becomes text.
    pub fn reasons(&self, wording: Wording) -> Vec<String> {
        use EvalState as S;
        use Wording as W;
        let one = |s: String| vec![s];
        match (self, wording) {
            (S::Stale(r), _) => r.clone(),
            (S::Blocked(d), _) => one(format!("upstream task {d} will run first")),
            (_, W::Explain) => one("cached".to_string()),
            (S::Fresh, W::Status) => vec![],
            (S::Fresh, _) => one("up to date".to_string()),
            (S::Restore { missing, .. }, W::Status) => one(format!(
                "{missing} outputs missing or modified in the out tree"
            )),
            (S::Restore { missing: 0, .. }, _) => one("result found in cache".to_string()),
            (S::Restore { missing, .. }, W::DryRun) => {
                one(format!("{missing} outputs to restore from cache"))
            }
            (S::Restore { missing, of }, W::Run) => {
                one(format!("restored {missing} of {of} outputs from cache"))
            }
            (S::Refused(r), W::Status) => one(r.clone()),
            (S::Refused(r), W::DryRun) => one(format!("refused (cached): {r}")),
            (S::Refused(r), W::Run) => one(format!("refused: {r}")),
        }
    }
}

impl Session {
    /// Seals `tasks` into a graph and opens the stores. Does not lock.
    pub fn open(
        config: PipelineConfig,
        tasks: Vec<TaskSpec>,
        tool_probes: BTreeMap<String, Vec<String>>,
    ) -> anyhow::Result<Self> {
        let graph = {
            let _span = tracing::debug_span!("seal_graph").entered();
            TaskGraph::build(tasks)?.seal()?
        };
        let cache = Cache::open(&config.cache)?;
        let stat = {
            let _span = tracing::debug_span!("load_stat_cache").entered();
            StatCache::load(&cache.statcache_path())
        };
        let out = OutTree::new(&config.out);
        Ok(Session {
            config,
            graph,
            cache,
            out,
            stat,
            tools: ToolVersions::new(tool_probes),
            prehashed: RwLock::new(Vec::new()),
        })
    }

    /// Brings the release-level metadata (RO-Crate, preview, `SHA256SUMS`)
    /// up to what the out tree holds now, writing nothing when nothing it
    /// describes changed; see `engine::rocrate::refresh_release_metadata`.
    pub fn write_release_metadata(&self, pipeline: &std::path::Path) -> anyhow::Result<bool> {
        super::rocrate::refresh_release_metadata(&self.out, &self.cache, pipeline)
    }

    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    pub fn graph(&self) -> &SealedGraph {
        &self.graph
    }

    /// The tasks in topological order (positions are the graph's indices).
    pub fn tasks(&self) -> &[TaskSpec] {
        self.graph.tasks()
    }

    pub(super) fn cache(&self) -> &Cache {
        &self.cache
    }

    pub(super) fn out(&self) -> &OutTree {
        &self.out
    }

    pub(super) fn stat(&self) -> &StatCache {
        &self.stat
    }

    /// What an execution of a task of this session reads and writes.
    pub(super) fn workspace(&self) -> Workspace<'_> {
        Workspace {
            cache: &self.cache,
            dataset: &self.config.dataset,
            out: &self.config.out,
        }
    }

    /// Locks the cache and the out tree for a mutating command (`run`).
    pub fn lock(&self) -> anyhow::Result<RunLocks> {
        Ok(RunLocks {
            _out: DirLock::acquire(&self.out.lock_path())?,
            _cache: SharedLock::acquire(self.cache.root())?,
        })
    }

    /// How the last attempt of `task` failed, if it did (its out-tree marker).
    pub fn failure(&self, task: &TaskId) -> Option<FailureState> {
        self.out.failure(task)
    }

    /// Where the staging dir of `task`'s last failed attempt is kept.
    pub fn failed_dir(&self, task: &TaskId) -> std::path::PathBuf {
        self.cache.failed_dir(task)
    }

    /// An out-tree-relative path in this session's out tree.
    pub fn out_path(&self, rel: &str) -> std::path::PathBuf {
        self.out.path_of(rel)
    }

    /// Pins a run's keys (`keys[i]`: task `i`'s key, `None` if it has none)
    /// under `name`, so gc keeps them.
    pub fn pin_run(&self, name: &str, keys: &[Option<ContentHash>]) -> anyhow::Result<()> {
        let pinned: BTreeMap<TaskId, ContentHash> = self
            .tasks()
            .iter()
            .zip(keys)
            .filter_map(|(t, k)| k.map(|k| (t.id.clone(), k)))
            .collect();
        self.cache.pin(name, &pinned)
    }

    /// Hashes every declared input of every task, in parallel (through the
    /// stat cache), and keeps the hashes for [`Session::key_for`]: later key
    /// computations are lookups, with no second stat. The keys of a run are
    /// of its inputs as they were here. Errors surface when the task's key
    /// is computed.
    pub fn prehash_inputs(&self) {
        let _span = tracing::debug_span!("prehash_inputs").entered();
        let tasks = self.graph.tasks();
        // Each distinct input gets one slot, in the order the tasks name
        // them (sorted within a task, so the stat cache's next-line hint
        // holds): a map, not a sort and a binary search per input, whose
        // string comparisons showed in a no-op's profile at 25,000 inputs.
        let mut slot_of: HashMap<&str, usize> = HashMap::new();
        let mut paths: Vec<&str> = Vec::new();
        let slots: Vec<Vec<usize>> = tasks
            .iter()
            .map(|t| {
                (t.inputs.iter())
                    .map(|p| {
                        *slot_of.entry(p.as_str()).or_insert_with(|| {
                            paths.push(p);
                            paths.len() - 1
                        })
                    })
                    .collect()
            })
            .collect();
        let hashes: Vec<Option<ContentHash>> = paths
            .par_iter()
            .map(|p| self.stat.hash(&self.config.dataset.join(p)).ok())
            .collect();
        let rows = (slots.iter())
            .map(|row| row.iter().map(|&i| hashes[i]).collect())
            .collect();
        *self.prehashed.write().expect("prehashed poisoned") = rows;
    }

    /// The key of `spec`, given its dependencies' manifests (and, for an
    /// aggregate task, the dependencies that did not complete).
    pub fn key_for(
        &self,
        spec: &TaskSpec,
        upstream: &Upstream,
        incomplete: &Incompletes,
    ) -> anyhow::Result<TaskKey> {
        let prehashed = self.prehashed.read().expect("prehashed poisoned");
        let row = self.graph.position(&spec.id).and_then(|i| prehashed.get(i));
        let inputs = spec
            .inputs
            .iter()
            .enumerate()
            .map(|(j, rel)| {
                if let Some(h) = row.and_then(|r| r.get(j).copied().flatten()) {
                    return Ok((rel.clone(), h));
                }
                let p = self.config.dataset.join(rel);
                let h = self
                    .stat
                    .hash(&p)
                    .with_context(|| format!("cannot read input {}", p.display()))?;
                Ok((rel.clone(), h))
            })
            .collect::<anyhow::Result<BTreeMap<_, _>>>()?;
        drop(prehashed);
        let tools = spec
            .tools
            .iter()
            .map(|t| Ok((t.clone(), self.tools.version(t)?)))
            .collect::<anyhow::Result<BTreeMap<_, _>>>()?;
        let mut upstream_hashes = BTreeMap::new();
        let mut incomplete_texts = BTreeMap::new();
        for d in &spec.deps {
            let missing = spec.aggregate.then(|| incomplete.get(d)).flatten();
            if let Some(m) = missing {
                incomplete_texts.insert(d.clone(), m.key_text());
            }
            match upstream.get(d) {
                Some((_, m)) => {
                    upstream_hashes.insert(d.clone(), manifest_hash(m));
                }
                None if missing.is_some() => {}
                None => anyhow::bail!("no result for upstream task {d}"),
            }
        }
        Ok(TaskKey {
            schema: SCHEMA_SALT.to_string(),
            task: spec.id.clone(),
            stage: spec.stage.clone(),
            version: spec.version,
            params: spec.params.clone(),
            inputs,
            upstream: upstream_hashes,
            tools,
            incomplete: incomplete_texts,
            resolved: spec.resolved.clone(),
        })
    }

    /// The result currently materialised in the out tree for `task`.
    pub fn current(&self, task: &TaskId) -> anyhow::Result<Option<ActionRecord>> {
        match self.out.state(task) {
            Some(k) => self.cache.read_action(&k),
            None => Ok(None),
        }
    }

    /// Decides whether a task with this key must run.
    pub fn check(
        &self,
        spec: &TaskSpec,
        key: &TaskKey,
        key_hash: ContentHash,
    ) -> anyhow::Result<Verdict> {
        let Some(record) = self.cache.read_action(&key_hash)? else {
            return Ok(Verdict::Run(self.reasons(spec, key)));
        };
        // Downstream tasks read cache-only outputs straight from the cache.
        if let Some((rel, _)) = record
            .manifest
            .iter()
            .find(|(_, f)| f.cache_only && !self.cache.object_path(&f.hash).is_file())
        {
            return Ok(Verdict::Run(vec![format!(
                "cached result is damaged: the object of cache-only output {rel} is missing"
            )]));
        }
        let restore = self.out.stale_entries(&record.manifest, &self.stat);
        if let Some(e) = (restore.iter())
            .find_map(|rel| self.cache.unreadable_object(&record.manifest[rel].hash))
        {
            return Err(e);
        }
        // Serve nothing that is not intact: every object about to be linked
        // into the out tree is re-hashed.
        let broken: Vec<&String> = restore
            .par_iter()
            .filter(|rel| !self.cache.object_is_intact(&record.manifest[*rel].hash))
            .collect();
        if let Some(first) = broken.first() {
            for rel in &broken {
                self.cache.quarantine(&record.manifest[*rel].hash);
            }
            return Ok(Verdict::Run(vec![format!(
                "cached result is damaged: the object of {first} is missing or corrupt ({} of {} outputs)",
                broken.len(),
                record.manifest.len()
            )]));
        }
        let materialised = self.out.state(&spec.id) == Some(key_hash);
        Ok(Verdict::Hit {
            record: Arc::new(record),
            restore,
            materialised,
        })
    }

    /// Why a task without a cached result must run: its key's differences
    /// from the result last materialised.
    fn reasons(&self, spec: &TaskSpec, key: &TaskKey) -> Vec<String> {
        match self.current(&spec.id) {
            Ok(Some(old)) => {
                let d = key.diff(&old.key);
                if d.is_empty() {
                    vec!["cached result missing".to_string()]
                } else {
                    d
                }
            }
            Ok(None) if self.out.state(&spec.id).is_some() => {
                vec!["previous result no longer in the cache".to_string()]
            }
            Ok(None) => vec!["never run".to_string()],
            Err(e) => vec![format!("previous result unreadable: {e:#}")],
        }
    }

    /// Makes `record` the materialised result of its task: links missing
    /// files, removes files the previous result had and this one lacks, then
    /// records the state (last, so the tree never claims a partial result).
    pub fn materialise(&self, record: &ActionRecord, restore: &[String]) -> anyhow::Result<()> {
        let id = &record.key.task;
        if let Ok(Some(old)) = self.current(id)
            && old.key_hash != record.key_hash
        {
            // A path the new result keeps only in the cache (a compact
            // release after a full one) leaves the tree too.
            self.out.remove_files(
                published(&old.manifest)
                    .map(|(p, _)| p)
                    .filter(|p| !record.manifest.get(*p).is_some_and(|f| !f.cache_only)),
            )?;
        }
        self.out
            .materialise(&self.cache, &record.manifest, restore, &self.stat)?;
        self.out.set_state(id, record.key_hash)
    }

    /// Status of every task without running anything: what `status` and
    /// `run --dry-run` print.
    pub fn evaluate(&self) -> anyhow::Result<Vec<Evaluation>> {
        self.prehash_inputs();
        let tasks = self.graph.tasks();
        let mut results: Vec<Option<(ContentHash, OutputManifest)>> = vec![None; tasks.len()];
        let mut refusals: Vec<Option<String>> = vec![None; tasks.len()];
        let mut out = Vec::with_capacity(tasks.len());
        for (i, spec) in tasks.iter().enumerate() {
            // A plain task behind a refusal is blocked by it; an aggregate
            // reads the refused result and lists it.
            let blocked = self
                .graph
                .deps(i)
                .iter()
                .find(|&&d| results[d].is_none() || (!spec.aggregate && refusals[d].is_some()));
            if let Some(&d) = blocked {
                out.push(Evaluation {
                    index: i,
                    key: None,
                    state: EvalState::Blocked(tasks[d].id.clone()),
                });
                continue;
            }
            let upstream = self.upstream_of(i, &results);
            let incomplete: Incompletes = self
                .graph
                .deps(i)
                .iter()
                .filter_map(|&d| {
                    let reason = refusals[d].clone()?;
                    let kind = IncompleteKind::Refused;
                    let cause = tasks[d].id.clone();
                    let inc = Incomplete {
                        kind,
                        cause: cause.clone(),
                        cause_kind: kind,
                        reason,
                    };
                    Some((cause, inc))
                })
                .collect();
            let key = match self.key_for(spec, &upstream, &incomplete) {
                Ok(k) => k,
                Err(e) => {
                    out.push(Evaluation {
                        index: i,
                        key: None,
                        state: EvalState::Stale(vec![format!("{e:#}")]),
                    });
                    continue;
                }
            };
            let kh = key.hash();
            let verdict = self.check(spec, &key, kh)?;
            if let Verdict::Hit { record, .. } = &verdict {
                results[i] = Some((kh, record.manifest.clone()));
                refusals[i] = record.refused.clone();
            }
            let state = verdict.state();
            out.push(Evaluation {
                index: i,
                key: Some(kh),
                state,
            });
        }
        Ok(out)
    }

    /// The upstream map of task `i` from per-position results.
    pub fn upstream_of(
        &self,
        i: usize,
        results: &[Option<(ContentHash, OutputManifest)>],
    ) -> Upstream {
        self.graph
            .deps(i)
            .iter()
            .filter_map(|&d| {
                results[d]
                    .clone()
                    .map(|r| (self.graph.tasks()[d].id.clone(), r))
            })
            .collect()
    }

    /// `exec-task`: under the task's lock, recompute the key of one task
    /// from its dependencies' materialised results, check it is the one the
    /// driver computed, run the task and commit it to the cache (the driver
    /// materialises it).
    pub fn exec_task(&self, id: &TaskId, expected: ContentHash) -> anyhow::Result<()> {
        let _lock = TaskLock::acquire(&self.cache, id)?;
        let i = self
            .graph
            .position(id)
            .ok_or_else(|| anyhow::anyhow!("no task {id} in this pipeline"))?;
        let spec = &self.graph.tasks()[i];
        let (upstream, incomplete) = self.materialised_upstream(i)?;
        let key = self.key_for(spec, &upstream, &incomplete)?;
        let kh = key.hash();
        if kh != expected {
            anyhow::bail!(
                "task {id}: key {} differs from the driver's {}; inputs changed during the run",
                kh.short(),
                expected.short()
            );
        }
        // A job owns the cores SLURM gave it (`--cpus-per-task`: the stage's
        // threads), whatever the cluster's task plugin lets it see: the
        // task's own parallel loops (eval's pairs, the matcher, the
        // reprojection) run on a pool of that many threads, so that neither
        // its CPU use nor its memory (eval holds one pair per thread) grows
        // with the node's core count.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(spec.resources.threads.max(1) as usize)
            .build()?;
        pool.install(|| execute_and_commit(self.workspace(), spec, &key, &upstream, &incomplete))
    }

    /// The upstream results of task `i` as materialised in the out tree (what
    /// a cluster job sees), and for an aggregate task the dependencies whose
    /// last attempt failed, was skipped or refused.
    pub fn materialised_upstream(&self, i: usize) -> anyhow::Result<(Upstream, Incompletes)> {
        let spec = &self.graph.tasks()[i];
        let mut upstream = Upstream::new();
        let mut incomplete = Incompletes::new();
        for &d in self.graph.deps(i) {
            let dep = &self.graph.tasks()[d].id;
            if spec.aggregate
                && let Some(f) = self.out.failure(dep)
            {
                incomplete.insert(
                    dep.clone(),
                    Incomplete {
                        kind: f.kind,
                        cause: f.cause,
                        cause_kind: f.cause_kind,
                        reason: f.reason,
                    },
                );
                continue;
            }
            let rec = self
                .current(dep)?
                .ok_or_else(|| anyhow::anyhow!("upstream task {dep} has no materialised result"))?;
            if let Some(reason) = &rec.refused {
                anyhow::ensure!(
                    spec.aggregate,
                    "upstream task {dep} refused its result: {reason}"
                );
                incomplete.insert(
                    dep.clone(),
                    Incomplete {
                        kind: IncompleteKind::Refused,
                        cause: dep.clone(),
                        cause_kind: IncompleteKind::Refused,
                        reason: reason.clone(),
                    },
                );
            }
            upstream.insert(dep.clone(), (rec.key_hash, rec.manifest));
        }
        Ok((upstream, incomplete))
    }
}
