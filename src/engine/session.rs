//! A [`Session`]: one pipeline, sealed into a graph, with its cache, out
//! tree, stat cache and tool versions. It answers the questions every
//! command asks: what is a task's key, is its result cached, is it
//! materialised, and if not, why not.

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::Context;
use rayon::prelude::*;

use super::cache::{ActionRecord, Cache};
use super::config::PipelineConfig;
use super::graph::{SealedGraph, TaskGraph};
use super::hash::{ContentHash, StatCache};
use super::key::{SCHEMA_SALT, TaskKey, manifest_hash};
use super::outtree::OutTree;
use super::task::{Incomplete, IncompleteKind, Incompletes, OutputManifest, TaskId, TaskSpec};
use super::tools::ToolVersions;

pub struct Session {
    pub config: PipelineConfig,
    pub graph: SealedGraph,
    pub cache: Cache,
    pub out: OutTree,
    pub stat: StatCache,
    pub tools: ToolVersions,
}

/// The upstream results a task reads: task -> (key hash, manifest).
pub type Upstream = BTreeMap<TaskId, (ContentHash, OutputManifest)>;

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

/// One task as `status` and `run --dry-run` see it.
pub struct Evaluation {
    pub index: usize,
    /// `None` while an upstream task would run first (its output is unknown).
    pub key: Option<ContentHash>,
    pub state: EvalState,
}

pub enum EvalState {
    Fresh,
    Restore(usize),
    Stale(Vec<String>),
    Blocked(TaskId),
    /// Cached, and a refusal.
    Refused(String),
}

impl Session {
    /// Seals `tasks` into a graph and opens the stores. Does not lock.
    pub fn open(
        config: PipelineConfig,
        tasks: Vec<TaskSpec>,
        tool_probes: BTreeMap<String, Vec<String>>,
    ) -> anyhow::Result<Self> {
        let graph = TaskGraph::build(tasks)?.seal()?;
        let cache = Cache::open(&config.cache)?;
        let stat = StatCache::load(&cache.statcache_path());
        let out = OutTree::new(&config.out);
        Ok(Session {
            config,
            graph,
            cache,
            out,
            stat,
            tools: ToolVersions::new(tool_probes),
        })
    }

    /// Hashes every declared input of every task, in parallel (through the
    /// stat cache), so later key computations are lookups. Errors surface
    /// when the task's key is computed.
    pub fn prehash_inputs(&self) {
        let mut paths: Vec<&String> = self.graph.tasks().iter().flat_map(|t| &t.inputs).collect();
        paths.sort_unstable();
        paths.dedup();
        paths.par_iter().for_each(|p| {
            let _ = self.stat.hash(&self.config.dataset.join(p));
        });
    }

    /// The key of `spec`, given its dependencies' manifests (and, for an
    /// aggregate task, the dependencies that did not complete).
    pub fn key_for(
        &self,
        spec: &TaskSpec,
        upstream: &Upstream,
        incomplete: &Incompletes,
    ) -> anyhow::Result<TaskKey> {
        let inputs = spec
            .inputs
            .iter()
            .map(|rel| {
                let p = self.config.dataset.join(rel);
                let h = self
                    .stat
                    .hash(&p)
                    .with_context(|| format!("cannot read input {}", p.display()))?;
                Ok((rel.clone(), h))
            })
            .collect::<anyhow::Result<BTreeMap<_, _>>>()?;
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
        let restore = self.out.stale_entries(&record.manifest, &self.stat);
        // Serve nothing that is not intact: every object about to be linked
        // into the out tree is re-hashed.
        let broken: Vec<&String> = restore
            .par_iter()
            .filter(|rel| {
                let h = ContentHash::from_hex(&record.manifest[*rel].hash);
                !h.is_some_and(|h| self.cache.object_is_intact(&h))
            })
            .collect();
        if let Some(first) = broken.first() {
            for rel in &broken {
                if let Some(h) = ContentHash::from_hex(&record.manifest[*rel].hash) {
                    self.cache.quarantine(&h);
                }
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
            self.out.remove_files(
                old.manifest
                    .keys()
                    .filter(|p| !record.manifest.contains_key(*p)),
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
            let state = match self.check(spec, &key, kh)? {
                Verdict::Hit {
                    record,
                    restore,
                    materialised,
                } => {
                    results[i] = Some((kh, record.manifest.clone()));
                    refusals[i] = record.refused.clone();
                    if let Some(r) = &record.refused {
                        EvalState::Refused(r.clone())
                    } else if restore.is_empty() && materialised {
                        EvalState::Fresh
                    } else {
                        EvalState::Restore(restore.len())
                    }
                }
                Verdict::Run(reasons) => EvalState::Stale(reasons),
            };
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

    /// `exec-task`: recompute the key of one task from its dependencies'
    /// materialised results, check it is the one the driver computed, run
    /// the task and commit it to the cache (the driver materialises it).
    /// The caller holds the task's lock.
    pub fn exec_task(&self, id: &TaskId, expected: ContentHash) -> anyhow::Result<()> {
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
        super::exec::execute_and_commit(self, spec, &key, &upstream, &incomplete)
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
