//! The scheduler: walks the sealed graph, decides hit or miss for each task
//! as soon as its dependencies are done, materialises hits, and hands misses
//! to the [`Executor`] on a rayon pool while the sum of running task costs
//! (declared `threads`) fits the executor's capacity.
//!
//! Failure model: a failed task stops only its dependents (they are
//! `skipped`); independent tasks, such as other sequences, go on. With
//! `fail_fast`, no new task starts after the first failure. Tasks are
//! started in topological order without backfilling, so a big task at the
//! head of the queue is never starved by small ones.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::sync::mpsc;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;

use super::cache::ActionRecord;
use super::executor::{Executor, Job};
use super::hash::ContentHash;
use super::key::TaskKey;
use super::session::{Session, Upstream, Verdict};
use super::task::{OutputManifest, TaskId, TaskSpec};

#[derive(Clone, Copy, Debug, Default)]
pub struct RunOptions {
    pub fail_fast: bool,
    pub progress: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Executed,
    Cached,
    Failed,
    Skipped,
}

#[derive(Clone, Debug, Serialize)]
pub struct TaskOutcome {
    pub id: TaskId,
    pub stage: String,
    pub sequence: Option<String>,
    pub status: Status,
    pub reason: String,
}

/// The `run --json` summary.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    pub executed: usize,
    pub cached: usize,
    pub failed: usize,
    pub skipped: usize,
    pub tasks: Vec<TaskOutcome>,
}

impl RunSummary {
    fn new(tasks: Vec<TaskOutcome>) -> Self {
        let count = |s| tasks.iter().filter(|t| t.status == s).count();
        RunSummary {
            executed: count(Status::Executed),
            cached: count(Status::Cached),
            failed: count(Status::Failed),
            skipped: count(Status::Skipped),
            tasks,
        }
    }

    /// Whether every task ended executed or cached.
    pub fn ok(&self) -> bool {
        self.failed == 0 && self.skipped == 0
    }
}

/// A task picked to run, with what it needs.
struct Pending {
    key: TaskKey,
    key_hash: ContentHash,
    upstream: Upstream,
    reasons: Vec<String>,
}

pub fn run(
    session: &Session,
    executor: &dyn Executor,
    opts: RunOptions,
) -> anyhow::Result<(RunSummary, Vec<Option<ContentHash>>)> {
    session.cache.clear_tmp()?;
    session.cache.add_root(session.out.root())?;
    session.prehash_inputs();
    // Saved now, not only at the end: `exec-task` processes (cluster jobs)
    // load it and so need not re-read every input to recompute their keys.
    if let Err(e) = session.stat.save() {
        tracing::warn!("cannot save the stat cache: {e}");
    }
    let tasks = session.graph.tasks();
    let n = tasks.len();
    let bars = Progress::new(session, opts.progress);

    let mut board = Board {
        session,
        fail_fast: opts.fail_fast,
        results: vec![None; n],
        outcomes: vec![None; n],
        waiting: (0..n).map(|i| session.graph.deps(i).len()).collect(),
        ready: VecDeque::new(),
        owners: HashMap::new(),
        stopped: false,
    };
    board.ready = (0..n).filter(|&i| board.waiting[i] == 0).collect();
    let mut pending: HashMap<usize, Arc<Pending>> = HashMap::new();

    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(executor.capacity() as usize)
        .thread_name(|i| format!("scaredc-worker-{i}"))
        .build()?;
    let (tx, rx) = mpsc::channel::<(usize, anyhow::Result<()>)>();
    let mut running_cost = 0u32;
    let mut running = 0usize;

    pool.in_place_scope(|scope| {
        loop {
            // Settle or start ready tasks, in order.
            while let Some(&i) = board.ready.front() {
                if board.stopped {
                    break;
                }
                let spec = &tasks[i];
                if let std::collections::hash_map::Entry::Vacant(slot) = pending.entry(i) {
                    let upstream = session.upstream_of(i, &board.results);
                    let decided = session.key_for(spec, &upstream).and_then(|key| {
                        let kh = key.hash();
                        let v = session.check(spec, &key, kh)?;
                        Ok((key, kh, v))
                    });
                    match decided {
                        Err(e) => {
                            board.ready.pop_front();
                            board.fail(i, &e);
                            bars.inc(&spec.stage);
                            continue;
                        }
                        Ok((
                            _,
                            _,
                            Verdict::Hit {
                                record,
                                restore,
                                materialised,
                            },
                        )) => {
                            board.ready.pop_front();
                            let reason = match (restore.len(), materialised) {
                                (0, true) => "up to date".to_string(),
                                (0, false) => "result found in cache".to_string(),
                                (k, _) => format!(
                                    "restored {k} of {} outputs from cache",
                                    record.manifest.len()
                                ),
                            };
                            let link = !(restore.is_empty() && materialised);
                            board.settle(
                                i,
                                &record,
                                link.then_some(restore.as_slice()),
                                Status::Cached,
                                reason,
                            );
                            bars.inc(&spec.stage);
                            continue;
                        }
                        Ok((key, key_hash, Verdict::Run(reasons))) => {
                            slot.insert(Arc::new(Pending {
                                key,
                                key_hash,
                                upstream,
                                reasons,
                            }));
                        }
                    }
                }
                let cost = executor.cost(&spec.resources);
                if running > 0 && running_cost + cost > executor.capacity() {
                    break;
                }
                board.ready.pop_front();
                running += 1;
                running_cost += cost;
                let p = Arc::clone(&pending[&i]);
                let tx = tx.clone();
                tracing::info!("running {} ({})", spec.id, p.reasons.join("; "));
                scope.spawn(move |_| {
                    let job = Job {
                        spec,
                        key: &p.key,
                        key_hash: p.key_hash,
                        upstream: &p.upstream,
                    };
                    let r = executor.execute(&job);
                    let _ = tx.send((i, r));
                });
            }
            if running == 0 {
                break;
            }
            let (i, r) = rx.recv().expect("workers hold a sender while running");
            running -= 1;
            running_cost -= executor.cost(&tasks[i].resources);
            let p = pending.remove(&i).expect("running tasks are pending");
            let record = r.and_then(|()| {
                session.cache.read_action(&p.key_hash)?.ok_or_else(|| {
                    anyhow::anyhow!("the executor reported success but the cache has no result")
                })
            });
            match record {
                Ok(record) => {
                    let all: Vec<String> = record.manifest.keys().cloned().collect();
                    board.settle(
                        i,
                        &record,
                        Some(&all),
                        Status::Executed,
                        p.reasons.join("; "),
                    );
                }
                Err(e) => board.fail(i, &e),
            }
            bars.inc(&tasks[i].stage);
        }
    });
    if let Err(e) = session.stat.save() {
        tracing::warn!("cannot save the stat cache: {e}");
    }

    // Whatever did not run was blocked by a failure (or a fail-fast stop).
    let Board {
        results,
        mut outcomes,
        ..
    } = board;
    for i in 0..n {
        if outcomes[i].is_none() {
            let cause = session.graph.deps(i).iter().find_map(|&d| {
                outcomes[d]
                    .as_ref()
                    .filter(|o| matches!(o.status, Status::Failed | Status::Skipped))
                    .map(|o| (o.id.clone(), o.status))
            });
            let reason = match cause {
                Some((d, Status::Failed)) => format!("upstream task {d} failed"),
                Some((d, _)) => format!("upstream task {d} was skipped"),
                None => "run stopped after a failure (--fail-fast)".to_string(),
            };
            outcomes[i] = Some(outcome(&tasks[i], Status::Skipped, reason));
        }
    }
    bars.finish();
    let keys = results
        .iter()
        .map(|r| r.as_ref().map(|(k, _)| *k))
        .collect();
    Ok((
        RunSummary::new(
            outcomes
                .into_iter()
                .map(|o| o.expect("every task settled"))
                .collect(),
        ),
        keys,
    ))
}

fn outcome(spec: &TaskSpec, status: Status, reason: String) -> TaskOutcome {
    TaskOutcome {
        id: spec.id.clone(),
        stage: spec.stage.clone(),
        sequence: spec.group.clone(),
        status,
        reason,
    }
}

/// The scheduler's bookkeeping, owned by the driver thread.
struct Board<'a> {
    session: &'a Session,
    fail_fast: bool,
    results: Vec<Option<(ContentHash, OutputManifest)>>,
    outcomes: Vec<Option<TaskOutcome>>,
    /// Unfinished dependencies per task.
    waiting: Vec<usize>,
    ready: VecDeque<usize>,
    /// Out-tree path -> the task that produced it this run.
    owners: HashMap<String, TaskId>,
    stopped: bool,
}

impl Board<'_> {
    fn fail(&mut self, i: usize, e: &anyhow::Error) {
        tracing::debug!("{e:#}");
        self.outcomes[i] = Some(outcome(
            &self.session.graph.tasks()[i],
            Status::Failed,
            format!("{e:#}"),
        ));
        self.stopped |= self.fail_fast;
    }

    /// Materialises a task's result (`link`: the files to link, `None` if the
    /// out tree already holds it), records the outcome and releases its dependents.
    fn settle(
        &mut self,
        i: usize,
        record: &ActionRecord,
        link: Option<&[String]>,
        status: Status,
        reason: String,
    ) {
        let done = claim_outputs(&mut self.owners, record).and_then(|()| match link {
            Some(files) => self.session.materialise(record, files),
            None => Ok(()),
        });
        if let Err(e) = done {
            return self.fail(i, &e);
        }
        self.results[i] = Some((record.key_hash, record.manifest.clone()));
        self.outcomes[i] = Some(outcome(&self.session.graph.tasks()[i], status, reason));
        for &d in self.session.graph.dependents(i) {
            self.waiting[d] -= 1;
            if self.waiting[d] == 0 {
                self.ready.push_back(d);
            }
        }
    }
}

/// Two tasks may not write the same out-tree path.
fn claim_outputs(
    owners: &mut HashMap<String, TaskId>,
    record: &ActionRecord,
) -> anyhow::Result<()> {
    for path in record.manifest.keys() {
        if let Some(other) = owners.get(path)
            && *other != record.key.task
        {
            anyhow::bail!("output {path} is also produced by task {other}");
        }
    }
    for path in record.manifest.keys() {
        owners.insert(path.clone(), record.key.task.clone());
    }
    Ok(())
}

/// One progress bar per stage, on stderr (hidden when not wanted).
struct Progress {
    multi: MultiProgress,
    bars: HashMap<String, ProgressBar>,
}

impl Progress {
    fn new(session: &Session, enabled: bool) -> Self {
        let target = if enabled {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        };
        let multi = MultiProgress::with_draw_target(target);
        let style = ProgressStyle::with_template("{prefix:>12} [{bar:30}] {pos}/{len}")
            .expect("template")
            .progress_chars("=> ");
        let mut bars = HashMap::new();
        for decl in session.config.stages_in_order() {
            let len = session
                .graph
                .tasks()
                .iter()
                .filter(|t| t.stage == decl.name)
                .count() as u64;
            let bar = multi.add(
                ProgressBar::new(len)
                    .with_style(style.clone())
                    .with_prefix(decl.name.clone()),
            );
            bars.insert(decl.name.clone(), bar);
        }
        Progress { multi, bars }
    }

    fn inc(&self, stage: &str) {
        if let Some(b) = self.bars.get(stage) {
            b.inc(1);
        }
    }

    fn finish(&self) {
        for b in self.bars.values() {
            b.finish();
        }
        let _ = self.multi.clear();
    }
}
