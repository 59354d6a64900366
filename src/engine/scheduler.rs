//! The scheduler: runs a session's graph. [`super::walk`] walks it (order,
//! thread budget, failure propagation, `--fail-fast`); the scheduler's
//! [`Visitor`] does each task: computes its key as soon as its dependencies
//! are done, serves a hit (materialising it), hands a miss to the
//! [`Executor`] and reads the result back from the cache, claims output
//! paths, keeps the out tree's failure markers and the progress bars.
//!
//! A task that completes with a refusal is cached like a success but counts
//! as `refused`. Failed and skipped tasks leave a marker in the out tree
//! (`OutTree::set_failure`), cleared when they next succeed.

use super::walk::{Status, TaskOutcome};
use std::collections::HashMap;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;

use super::executor::{Executor, Job};
use super::hash::ContentHash;
use super::key::TaskKey;
use super::outtree::FailureState;
use super::record::ActionRecord;
use super::session::{Session, Verdict, Wording};
use super::task::{IncompleteKind, Incompletes, OutputManifest, TaskSpec, Upstream, published};
use super::walk::{Cause, Runner, Settle, Visit, Visitor, walk};

#[derive(Clone, Copy, Debug, Default)]
pub struct RunOptions {
    pub fail_fast: bool,
    pub progress: bool,
}

/// The `run --json` summary.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    pub executed: usize,
    pub cached: usize,
    pub refused: usize,
    pub failed: usize,
    pub skipped: usize,
    /// Tasks running or not started when a signal interrupted the run.
    pub interrupted: usize,
    /// The signal that interrupted the run (`SIGTERM`), if one did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub interrupted_by: Option<String>,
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
            interrupted: count(Status::Interrupted),
            interrupted_by: super::interrupt::received().map(|s| s.name().to_string()),
            tasks,
        }
    }

    /// Whether every task ended executed or cached, without a refusal.
    pub fn ok(&self) -> bool {
        self.failed == 0 && self.skipped == 0 && self.refused == 0 && self.interrupted == 0
    }
}

/// Runs every task of `session` (hits served, misses executed by
/// `executor`). Returns the summary and each task's key hash (by position;
/// `None` for tasks that got none).
pub fn run(
    session: &Session,
    executor: &dyn Executor,
    opts: RunOptions,
) -> anyhow::Result<(RunSummary, Vec<Option<ContentHash>>)> {
    session.cache().clear_tmp()?;
    session.cache().add_root(session.out().root())?;
    session.prehash_inputs();
    // Saved now, not only at the end: `exec-task` processes (cluster jobs)
    // load it and so need not re-read every input to recompute their keys.
    if let Err(e) = session.stat().save() {
        tracing::warn!("cannot save the stat cache: {e}");
    }
    let n = session.tasks().len();
    let mut visitor = TaskVisitor {
        session,
        executor,
        decided: (0..n).map(|_| Slot::Open).collect(),
        results: vec![None; n],
        owners: HashMap::new(),
        bars: Progress::new(session, opts.progress),
    };
    let runner = Dispatch { session, executor };
    let outcomes = {
        let _span = tracing::debug_span!("walk").entered();
        walk(session.graph(), &mut visitor, &runner, opts.fail_fast)?
    };
    let _span = tracing::debug_span!("save_stat_cache").entered();
    if let Err(e) = session.stat().save() {
        tracing::warn!("cannot save the stat cache: {e}");
    }
    visitor.bars.finish();
    let keys = visitor
        .results
        .iter()
        .map(|r| r.as_ref().map(|(k, _)| *k))
        .collect();
    Ok((RunSummary::new(outcomes), keys))
}

/// A task's key, its hash and whether it must run.
type Decision = anyhow::Result<(TaskKey, ContentHash, Verdict)>;

fn decide(session: &Session, i: usize, upstream: &Upstream, incomplete: &Incompletes) -> Decision {
    let spec = &session.tasks()[i];
    let key = session.key_for(spec, upstream, incomplete)?;
    let kh = key.hash();
    let v = session.check(spec, &key, kh)?;
    Ok((key, kh, v))
}

/// Roots decided together, in parallel ([`TaskVisitor::decide_roots_from`]).
/// A bound, not a tuning: each holds its cached record until visited, and
/// deciding every root up front held all of them (+120 MB at 250,000
/// inputs); two cores need only a few at a time.
const ROOT_BATCH: usize = 32;

/// A task's decision, made ahead of its visit or not.
enum Slot {
    Open,
    Ready(Decision),
    Taken,
}

/// A miss picked to run, with what its execution needs.
struct Pending {
    index: usize,
    key: TaskKey,
    key_hash: ContentHash,
    upstream: Upstream,
    incomplete: Incompletes,
    reasons: Vec<String>,
}

/// What the scheduler does with each task the walk hands it.
struct TaskVisitor<'a> {
    session: &'a Session,
    executor: &'a dyn Executor,
    /// Decisions made ahead of their visits (roots: [`Self::decide_roots_from`]).
    decided: Vec<Slot>,
    /// Completed tasks' results (key hash, manifest), by position.
    results: Vec<Option<(ContentHash, OutputManifest)>>,
    /// Out-tree path -> the position of the task that produced it this run
    /// (a position, not a `TaskId`: no clone per output file).
    owners: HashMap<String, usize>,
    bars: Progress,
}

impl Visitor for TaskVisitor<'_> {
    type Job = Pending;

    fn visit(&mut self, i: usize, incomplete: &Incompletes) -> Visit<Pending> {
        let spec = &self.session.tasks()[i];
        let upstream = self.session.upstream_of(i, &self.results);
        if matches!(self.decided[i], Slot::Open) && self.session.graph().deps(i).is_empty() {
            self.decide_roots_from(i);
        }
        let decided = match std::mem::replace(&mut self.decided[i], Slot::Taken) {
            Slot::Ready(d) => d,
            _ => decide(self.session, i, &upstream, incomplete),
        };
        let settled = match decided {
            Err(e) => Settle::Failed(failure_message(&e)),
            Ok((key, key_hash, Verdict::Run(reasons))) => {
                let cost = self.executor.cost(&spec.resources);
                let job = Pending {
                    index: i,
                    key,
                    key_hash,
                    upstream,
                    incomplete: incomplete.clone(),
                    reasons,
                };
                return Visit::Run { job, cost };
            }
            Ok((_, _, hit)) => {
                let reason = hit.state().reasons(Wording::Run).join("; ");
                let Verdict::Hit {
                    record,
                    restore,
                    materialised,
                } = hit
                else {
                    unreachable!("a miss was matched above")
                };
                let link = !(restore.is_empty() && materialised);
                let link = link.then_some(restore.as_slice());
                self.settle(i, &record, link, Status::Cached, reason)
            }
        };
        self.bars.inc(&spec.stage);
        Visit::Settled(settled)
    }

    fn ran(&mut self, i: usize, job: &Pending, result: anyhow::Result<()>) -> Settle {
        let record = result.and_then(|()| {
            self.session
                .cache()
                .read_action(&job.key_hash)?
                .ok_or_else(|| {
                    anyhow::anyhow!("the executor reported success but the cache has no result")
                })
        });
        let settled = match record {
            Ok(record) => {
                let all: Vec<String> = published(&record.manifest)
                    .map(|(p, _)| p.clone())
                    .collect();
                let reason = job.reasons.join("; ");
                self.settle(i, &record, Some(&all), Status::Executed, reason)
            }
            Err(e) => Settle::Failed(failure_message(&e)),
        };
        self.bars.inc(&self.session.tasks()[i].stage);
        settled
    }

    fn did_not_complete(&mut self, i: usize, kind: IncompleteKind, cause: &Cause) {
        let spec = &self.session.tasks()[i];
        let marker = FailureState {
            task: spec.id.clone(),
            kind,
            cause: cause.task.clone(),
            cause_kind: cause.kind,
            reason: cause.detail.clone(),
        };
        if let Err(e) = self.session.out().set_failure(&marker) {
            tracing::warn!("cannot record the failure of {}: {e:#}", spec.id);
        }
    }
}

impl TaskVisitor<'_> {
    /// Decides root `i` and the next open roots after it, up to
    /// [`ROOT_BATCH`], in parallel. A root's key needs nothing the walk
    /// produces, and reading and checking each one's cached record is most
    /// of a no-op run's time when done one at a time (`cargo bench --bench
    /// noop_rebuild`: the bench's tasks are all roots, as a SCARED
    /// pipeline's frames tasks are). A tool two of them name is probed once
    /// (`ToolVersions`).
    fn decide_roots_from(&mut self, i: usize) {
        let (session, graph) = (self.session, self.session.graph());
        let batch: Vec<usize> = (i..self.decided.len())
            .filter(|&j| matches!(self.decided[j], Slot::Open) && graph.deps(j).is_empty())
            .take(ROOT_BATCH)
            .collect();
        let made: Vec<(usize, Decision)> = batch
            .par_iter()
            .map(|&j| {
                (
                    j,
                    decide(session, j, &Upstream::new(), &Incompletes::default()),
                )
            })
            .collect();
        for (j, d) in made {
            self.decided[j] = Slot::Ready(d);
        }
    }

    /// Claims and materialises a task's result (`link`: the files to link,
    /// `None` if the out tree already holds it), clears its failure marker.
    fn settle(
        &mut self,
        i: usize,
        record: &ActionRecord,
        link: Option<&[String]>,
        status: Status,
        reason: String,
    ) -> Settle {
        let tasks = self.session.tasks();
        let done = claim_outputs(&mut self.owners, i, record, tasks).and_then(|()| match link {
            Some(files) => self.session.materialise(record, files),
            None => Ok(()),
        });
        if let Err(e) = done {
            return Settle::Failed(failure_message(&e));
        }
        let spec = &self.session.tasks()[i];
        if let Err(e) = self.session.out().clear_failure(&spec.id) {
            tracing::warn!("cannot clear the failure marker of {}: {e:#}", spec.id);
        }
        self.results[i] = Some((record.key_hash, record.manifest.clone()));
        match &record.refused {
            Some(r) => Settle::Refused(r.clone()),
            None => Settle::Completed { status, reason },
        }
    }
}

/// Hands the walk's jobs to the executor, on the walk's worker threads.
struct Dispatch<'a> {
    session: &'a Session,
    executor: &'a dyn Executor,
}

impl Runner<Pending> for Dispatch<'_> {
    fn capacity(&self) -> u32 {
        self.executor.capacity()
    }

    fn interrupted(&self) -> Option<String> {
        super::interrupt::received().map(|s| s.name().to_string())
    }

    fn run(&self, p: &Pending) -> anyhow::Result<()> {
        let spec = &self.session.tasks()[p.index];
        tracing::info!("running {} ({})", spec.id, p.reasons.join("; "));
        self.executor.execute(&Job {
            spec,
            key: &p.key,
            key_hash: p.key_hash,
            upstream: &p.upstream,
            incomplete: &p.incomplete,
        })
    }
}

/// A task's error in full (`{:#}`), ending with what a full disk or quota
/// means when the error says so.
pub fn failure_message(e: &anyhow::Error) -> String {
    let text = format!("{e:#}");
    match crate::util::storage_full_hint(e.chain(), &text) {
        Some(hint) => format!("{text} ({hint})"),
        None => text,
    }
}

/// Two tasks may not write the same out-tree path (`i`: the position of
/// `record`'s task in `tasks`).
fn claim_outputs(
    owners: &mut HashMap<String, usize>,
    i: usize,
    record: &ActionRecord,
    tasks: &[TaskSpec],
) -> anyhow::Result<()> {
    for path in record.manifest.keys() {
        if let Some(&other) = owners.get(path)
            && other != i
        {
            anyhow::bail!("output {path} is also produced by task {}", tasks[other].id);
        }
    }
    for path in record.manifest.keys() {
        owners.insert(path.clone(), i);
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
        for decl in session.config().stages_in_order() {
            let len = session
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
    //! What the visitor does per task: hand-made tasks with test actions, a
    //! real session (cache and out tree in a temp dir), the local executor
    //! or a counting fake. (The walk alone is tested in `walk`.)
    use super::*;
    use crate::engine::config::{DirOverrides, PipelineConfig};
    use crate::engine::executor::LocalExecutor;
    use crate::engine::task::{Action, TaskContext, TaskId};
    use std::collections::BTreeMap;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// What a test task does: write its id, fail, refuse, or write `NAME`
    /// with the same bytes whatever its inputs.
    #[derive(Clone, Copy)]
    enum Does {
        Write,
        Fail,
        Refuse,
        WriteFixed(&'static str),
    }

    struct TestAction {
        does: Does,
        runs: Arc<AtomicUsize>,
    }

    impl Action for TestAction {
        fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
            self.runs.fetch_add(1, Ordering::SeqCst);
            if let Does::WriteFixed(name) = self.does {
                std::fs::write(ctx.out_dir().join(name), "fixed\n")?;
                return Ok(());
            }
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
                Does::Write | Does::WriteFixed(_) => Ok(()),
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
            let action = Arc::new(TestAction {
                does,
                runs: Arc::clone(&self.runs),
            });
            TaskSpec::for_test(id, deps, aggregate, action)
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

        fn session(&self, tasks: Vec<TaskSpec>) -> Session {
            let path = self.dir.path().join("pipeline.toml");
            let text = "[pipeline]\ndataset = \"data\"\n".to_string();
            let config = PipelineConfig::parse(&path, text, &DirOverrides::default()).unwrap();
            Session::open(config, tasks, BTreeMap::new()).unwrap()
        }

        fn run(&self, tasks: Vec<TaskSpec>, fail_fast: bool) -> RunSummary {
            let session = self.session(tasks);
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
        let session = f.session(tasks);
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

    /// Runs every job in-process, one at a time, and records which ran.
    struct Counting<'a> {
        session: &'a Session,
        ran: std::sync::Mutex<Vec<String>>,
    }

    impl Executor for Counting<'_> {
        fn capacity(&self) -> u32 {
            1
        }

        fn execute(&self, job: &Job<'_>) -> anyhow::Result<()> {
            self.ran.lock().unwrap().push(job.spec.id.to_string());
            let ws = self.session.workspace();
            super::super::commit::execute_and_commit(
                ws,
                job.spec,
                job.key,
                job.upstream,
                job.incomplete,
            )
        }
    }

    fn run_counting(session: &Session) -> (RunSummary, Vec<String>) {
        let executor = Counting {
            session,
            ran: Default::default(),
        };
        let s = run(session, &executor, RunOptions::default()).unwrap().0;
        (s, executor.ran.into_inner().unwrap())
    }

    #[test]
    fn a_second_task_writing_the_same_out_path_fails_naming_the_first() {
        let f = Fixture::new();
        let tasks = vec![
            f.task("x", &[], Does::WriteFixed("same.txt"), false),
            f.task("y", &[], Does::WriteFixed("same.txt"), false),
            f.task("z", &["y"], Does::Write, false),
        ];
        let (s, ran) = run_counting(&f.session(tasks));
        assert_eq!(ran, ["x", "y"]);
        assert_eq!(status_of(&s, "x").0, Status::Executed);
        let (st, why) = status_of(&s, "y");
        assert_eq!(st, Status::Failed);
        assert_eq!(why, "output same.txt is also produced by task x");
        assert_eq!(status_of(&s, "z").0, Status::Skipped);
        // The claim holds for cache hits too: the rerun serves x, fails y again.
        let tasks = vec![
            f.task("x", &[], Does::WriteFixed("same.txt"), false),
            f.task("y", &[], Does::WriteFixed("same.txt"), false),
        ];
        let (s, _) = run_counting(&f.session(tasks));
        assert_eq!(status_of(&s, "x").0, Status::Cached);
        assert_eq!(status_of(&s, "y").0, Status::Failed);
    }

    #[test]
    fn an_upstream_rerun_with_the_same_output_leaves_its_dependents_cached() {
        let f = Fixture::new();
        let src = f.dir.path().join("data/src.txt");
        std::fs::write(&src, "one\n").unwrap();
        let tasks = || {
            let mut a = f.task("a", &[], Does::WriteFixed("a.txt"), false);
            a.inputs = vec!["src.txt".to_string()];
            vec![a, f.task("b", &["a"], Does::Write, false)]
        };
        let (s, ran) = run_counting(&f.session(tasks()));
        assert_eq!((s.executed, ran.len()), (2, 2));
        std::fs::write(&src, "two\n").unwrap();
        let (s, ran) = run_counting(&f.session(tasks()));
        assert_eq!(ran, ["a"], "b's key holds a's output, not a's key");
        let (st, why) = status_of(&s, "a");
        assert_eq!(st, Status::Executed);
        assert!(why.contains("src.txt"), "{why}");
        assert_eq!(status_of(&s, "b"), (Status::Cached, "up to date".into()));
    }
}
