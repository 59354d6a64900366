//! The scheduler: walks the sealed graph, decides hit or miss for each task
//! as soon as its dependencies are done, materialises hits, and hands misses
//! to the [`Executor`] on a rayon pool while the sum of running task costs
//! (declared `threads`) fits the executor's capacity.
//!
//! Failure model: a failed task stops only its plain dependents (they are
//! `skipped`, at once and transitively); independent tasks, such as other
//! sequences, go on. An aggregate task waits until every dependency has
//! settled and runs with those that succeeded, told which did not. A task
//! that completes with a refusal is cached like a success but counts as
//! `refused`: plain dependents are skipped, aggregates list it. Failed and
//! skipped tasks leave a marker in the out tree (`OutTree::set_failure`),
//! cleared when they next succeed. With `fail_fast`, no new task starts
//! after the first failure. Tasks are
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
use super::outtree::FailureState;
use super::session::{Session, Upstream, Verdict};
use super::task::{
    Incomplete, IncompleteKind, Incompletes, OutputManifest, TaskId, TaskSpec, first_line,
};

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
    /// Completed (executed or cached) with a refusal.
    Refused,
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
    pub refused: usize,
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
            refused: count(Status::Refused),
            failed: count(Status::Failed),
            skipped: count(Status::Skipped),
            tasks,
        }
    }

    /// Whether every task ended executed or cached, without a refusal.
    pub fn ok(&self) -> bool {
        self.failed == 0 && self.skipped == 0 && self.refused == 0
    }
}

/// A task picked to run, with what it needs.
struct Pending {
    key: TaskKey,
    key_hash: ContentHash,
    upstream: Upstream,
    incomplete: Incompletes,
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
        causes: vec![None; n],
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
                    let incomplete = board.incomplete_of(i);
                    let decided = session
                        .key_for(spec, &upstream, &incomplete)
                        .and_then(|key| {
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
                                incomplete,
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
                        incomplete: &p.incomplete,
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

    // Whatever did not settle was stopped by --fail-fast (failures skip
    // their dependents as they happen).
    let Board {
        results,
        mut outcomes,
        ..
    } = board;
    for i in 0..n {
        if outcomes[i].is_none() {
            let reason = "run stopped after a failure (--fail-fast)".to_string();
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
    /// Each task that did not complete: what it goes back to (the task that
    /// failed or refused, what it did, and its error or refusal).
    causes: Vec<Option<(TaskId, IncompleteKind, String)>>,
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
        let reason = format!("{e:#}");
        let id = self.session.graph.tasks()[i].id.clone();
        self.causes[i] = Some((id, IncompleteKind::Failed, reason.clone()));
        self.mark(i, Status::Failed, reason);
        self.stopped |= self.fail_fast;
        self.release(i, false);
    }

    /// Records a failed or skipped outcome (its cause already set), in the
    /// run and in the out tree.
    fn mark(&mut self, i: usize, status: Status, reason: String) {
        let spec = &self.session.graph.tasks()[i];
        let kind = match status {
            Status::Failed => IncompleteKind::Failed,
            _ => IncompleteKind::Skipped,
        };
        let (cause, cause_kind, detail) = self.causes[i].clone().expect("cause set before marking");
        let marker = FailureState {
            task: spec.id.clone(),
            kind,
            cause,
            cause_kind,
            reason: detail,
        };
        if let Err(e) = self.session.out.set_failure(&marker) {
            tracing::warn!("cannot record the failure of {}: {e:#}", spec.id);
        }
        self.outcomes[i] = Some(outcome(spec, status, reason));
    }

    /// Task `i` settled: its dependents may become ready. If it did not
    /// complete (`ok` false), its plain dependents are skipped, transitively.
    fn release(&mut self, i: usize, ok: bool) {
        let tasks = self.session.graph.tasks();
        for &d in self.session.graph.dependents(i) {
            if self.outcomes[d].is_some() {
                continue;
            }
            if ok || tasks[d].aggregate {
                self.waiting[d] -= 1;
                if self.waiting[d] == 0 {
                    self.ready.push_back(d);
                }
            } else {
                let cause = self.causes[i]
                    .clone()
                    .expect("a task that did not complete has a cause");
                let how = match cause.1 {
                    IncompleteKind::Refused => "refused its result",
                    _ => "failed",
                };
                let first = first_line(&cause.2);
                let reason = if cause.0 == tasks[i].id {
                    format!("upstream task {} {how}: {first}", cause.0)
                } else {
                    format!(
                        "upstream task {} was skipped (task {} {how}: {first})",
                        tasks[i].id, cause.0
                    )
                };
                self.causes[d] = Some(cause);
                self.mark(d, Status::Skipped, reason);
                self.release(d, false);
            }
        }
    }

    /// The dependencies of (aggregate) task `i` that did not complete.
    fn incomplete_of(&self, i: usize) -> Incompletes {
        let mut out = Incompletes::new();
        for &d in self.session.graph.deps(i) {
            let Some(o) = &self.outcomes[d] else { continue };
            let kind = match o.status {
                Status::Failed => IncompleteKind::Failed,
                Status::Skipped => IncompleteKind::Skipped,
                Status::Refused => IncompleteKind::Refused,
                _ => continue,
            };
            let Some((cause, cause_kind, reason)) = self.causes[d].clone() else {
                continue;
            };
            out.insert(
                o.id.clone(),
                Incomplete {
                    kind,
                    cause,
                    cause_kind,
                    reason,
                },
            );
        }
        out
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
        let spec = &self.session.graph.tasks()[i];
        if let Err(e) = self.session.out.clear_failure(&spec.id) {
            tracing::warn!("cannot clear the failure marker of {}: {e:#}", spec.id);
        }
        self.results[i] = Some((record.key_hash, record.manifest.clone()));
        let (status, reason) = match &record.refused {
            Some(r) => (Status::Refused, format!("refused: {r}")),
            None => (status, reason),
        };
        if let Some(r) = &record.refused {
            self.causes[i] = Some((spec.id.clone(), IncompleteKind::Refused, r.clone()));
        }
        self.outcomes[i] = Some(outcome(spec, status, reason));
        self.release(i, record.refused.is_none());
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

#[cfg(test)]
mod tests {
    //! The walk alone: hand-made tasks with test actions, a real session
    //! (cache and out tree in a temp dir) and the local executor.
    use super::*;
    use crate::engine::config::{DirOverrides, PipelineConfig};
    use crate::engine::executor::LocalExecutor;
    use crate::engine::task::{Action, Resources, TaskContext};
    use std::collections::BTreeMap;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// What a test task does: write its id, fail, or refuse.
    #[derive(Clone, Copy)]
    enum Does {
        Write,
        Fail,
        Refuse,
    }

    struct TestAction {
        does: Does,
        runs: Arc<AtomicUsize>,
    }

    impl Action for TestAction {
        fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
            self.runs.fetch_add(1, Ordering::SeqCst);
            let id = ctx.id().to_string();
            let file = ctx.out_dir().join(id.replace('/', "_") + ".txt");
            // What an aggregate saw: the upstreams it read and the ones it was told of.
            let read: Vec<String> = ctx.upstream.keys().map(|t| t.to_string()).collect();
            let told: Vec<String> = ctx
                .incomplete()
                .iter()
                .map(|(t, i)| format!("{t}={}:{}", i.kind.name(), i.cause))
                .collect();
            std::fs::write(&file, format!("read {read:?} told {told:?}\n"))?;
            match self.does {
                Does::Write => Ok(()),
                Does::Fail => anyhow::bail!("{id} broke"),
                Does::Refuse => {
                    ctx.refuse("the evidence contradicts it: spread 0.498 > 0.05");
                    Ok(())
                }
            }
        }
    }

    struct Fixture {
        dir: tempfile::TempDir,
        runs: Arc<AtomicUsize>,
    }

    impl Fixture {
        fn new() -> Self {
            let dir = tempfile::tempdir().unwrap();
            std::fs::create_dir_all(dir.path().join("data")).unwrap();
            Fixture {
                dir,
                runs: Arc::new(AtomicUsize::new(0)),
            }
        }

        fn task(&self, id: &str, deps: &[&str], does: Does, aggregate: bool) -> TaskSpec {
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
                action: Arc::new(TestAction {
                    does,
                    runs: Arc::clone(&self.runs),
                }),
            }
        }

        /// a/1 -> b/1, a/2 -> b/2 (a/2 does `a2`), report after both b's.
        fn graph(&self, a2: Does, report_aggregates: bool) -> Vec<TaskSpec> {
            vec![
                self.task("a/1", &[], Does::Write, false),
                self.task("a/2", &[], a2, false),
                self.task("b/1", &["a/1"], Does::Write, false),
                self.task("b/2", &["a/2"], Does::Write, false),
                self.task("report", &["b/1", "b/2"], Does::Write, report_aggregates),
            ]
        }

        fn run(&self, tasks: Vec<TaskSpec>, fail_fast: bool) -> RunSummary {
            let path = self.dir.path().join("pipeline.toml");
            let text = "[pipeline]\ndataset = \"data\"\n".to_string();
            let config = PipelineConfig::parse(&path, text, &DirOverrides::default()).unwrap();
            let session = Session::open(config, tasks, BTreeMap::new()).unwrap();
            let executor = LocalExecutor {
                session: &session,
                cores: 2,
            };
            let opts = RunOptions {
                fail_fast,
                progress: false,
            };
            run(&session, &executor, opts).unwrap().0
        }

        fn out(&self, rel: &str) -> String {
            std::fs::read_to_string(self.dir.path().join("out").join(rel)).unwrap_or_default()
        }
    }

    fn status_of(s: &RunSummary, id: &str) -> (Status, String) {
        let t = s.tasks.iter().find(|t| t.id.as_str() == id).unwrap();
        (t.status, t.reason.clone())
    }

    #[test]
    fn a_failure_skips_plain_dependents_transitively() {
        let f = Fixture::new();
        let s = f.run(f.graph(Does::Fail, false), false);
        assert_eq!(status_of(&s, "a/2").0, Status::Failed);
        let (st, why) = status_of(&s, "b/2");
        assert_eq!(st, Status::Skipped);
        assert!(
            why.starts_with("upstream task a/2 failed: a/2 broke"),
            "{why}"
        );
        let (st, why) = status_of(&s, "report");
        assert_eq!(st, Status::Skipped);
        assert!(
            why.contains("upstream task b/2 was skipped (task a/2 failed"),
            "{why}"
        );
        // The other sequence went on.
        assert_eq!(status_of(&s, "b/1").0, Status::Executed);
        assert!(!s.ok());
    }

    #[test]
    fn an_aggregate_runs_with_what_succeeded_and_is_told_what_did_not() {
        let f = Fixture::new();
        let s = f.run(f.graph(Does::Fail, true), false);
        assert_eq!(status_of(&s, "report").0, Status::Executed);
        assert_eq!(
            f.out("report.txt"),
            "read [\"b/1\"] told [\"b/2=skipped:a/2\"]\n"
        );
        assert_eq!((s.failed, s.skipped, s.executed), (1, 1, 3));
        // The failure is recorded in the out tree, with its cause.
        let m = crate::engine::outtree::OutTree::new(&f.dir.path().join("out"));
        let marker = m.failure(&TaskId("b/2".into())).unwrap();
        assert_eq!(marker.cause, TaskId("a/2".into()));
        assert!(marker.reason.contains("a/2 broke"));
    }

    #[test]
    fn fixing_the_failed_upstream_reruns_the_aggregate_and_clears_the_markers() {
        let f = Fixture::new();
        f.run(f.graph(Does::Fail, true), false);
        let s = f.run(f.graph(Does::Write, true), false);
        assert!(s.ok(), "{:?}", s.tasks);
        assert_eq!(status_of(&s, "report").0, Status::Executed);
        assert_eq!(f.out("report.txt"), "read [\"b/1\", \"b/2\"] told []\n");
        let m = crate::engine::outtree::OutTree::new(&f.dir.path().join("out"));
        assert!(m.failure(&TaskId("b/2".into())).is_none());
        assert!(m.failure(&TaskId("a/2".into())).is_none());
        // And now nothing changes: all cached.
        let s = f.run(f.graph(Does::Write, true), false);
        assert_eq!(s.cached, 5);
    }

    #[test]
    fn a_refusal_is_cached_skips_plain_dependents_and_is_listed_by_aggregates() {
        let f = Fixture::new();
        let s = f.run(f.graph(Does::Refuse, true), false);
        let (st, why) = status_of(&s, "a/2");
        assert_eq!(st, Status::Refused);
        assert!(why.contains("spread 0.498"), "{why}");
        let (st, why) = status_of(&s, "b/2");
        assert_eq!(st, Status::Skipped);
        assert!(why.contains("a/2 refused its result"), "{why}");
        assert_eq!(
            f.out("report.txt"),
            "read [\"b/1\"] told [\"b/2=skipped:a/2\"]\n"
        );
        // The refused task's evidence is in the out tree.
        assert!(f.out("a_2.txt").starts_with("read"));
        assert!(!s.ok());
        let runs = f.runs.load(Ordering::SeqCst);
        // A second run recomputes nothing: the refusal is a cached result.
        let s = f.run(f.graph(Does::Refuse, true), false);
        assert_eq!(status_of(&s, "a/2").0, Status::Refused);
        assert_eq!(status_of(&s, "b/2").0, Status::Skipped);
        assert_eq!(status_of(&s, "report").0, Status::Cached);
        // Nothing ran: the refusal was served from the cache, b/2 skipped.
        assert_eq!(f.runs.load(Ordering::SeqCst), runs);
    }

    #[test]
    fn fail_fast_starts_nothing_after_the_first_failure() {
        let f = Fixture::new();
        let tasks = vec![
            f.task("a/1", &[], Does::Fail, false),
            f.task("z/1", &["a/1"], Does::Write, false),
            f.task("y/2", &[], Does::Write, false),
            f.task("y/3", &["y/2"], Does::Write, false),
        ];
        // One core: a/1 runs first (sorted), fails, and stops the run.
        let path = f.dir.path().join("pipeline.toml");
        let text = "[pipeline]\ndataset = \"data\"\n".to_string();
        let config = PipelineConfig::parse(&path, text, &DirOverrides::default()).unwrap();
        let session = Session::open(config, tasks, BTreeMap::new()).unwrap();
        let executor = LocalExecutor {
            session: &session,
            cores: 1,
        };
        let opts = RunOptions {
            fail_fast: true,
            progress: false,
        };
        let s = run(&session, &executor, opts).unwrap().0;
        assert_eq!(status_of(&s, "a/1").0, Status::Failed);
        let (st, why) = status_of(&s, "y/3");
        assert_eq!(st, Status::Skipped);
        assert!(why.contains("--fail-fast"), "{why}");
        assert_eq!(f.runs.load(Ordering::SeqCst), 1);
    }
}
