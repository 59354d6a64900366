//! The graph walk, apart from what a task does (turborepo's split: the
//! engine walks, a visitor does each task). [`walk`] owns the order, the
//! thread budget and what a failure means for the rest of the graph; a
//! [`Visitor`] decides and settles each task (in the scheduler: key, hit or
//! miss, materialisation), and a [`Runner`] runs what must run on a worker.
//!
//! - Tasks are visited in topological order as soon as every dependency has
//!   settled, and started while the sum of running costs fits the runner's
//!   capacity, without backfilling (a big task at the head of the queue is
//!   never starved by small ones). One task always may run, whatever its cost.
//! - A task that fails or refuses stops only its plain dependents: they are
//!   skipped at once and transitively, with a reason naming the cause. An
//!   aggregate dependent waits until every dependency has settled and is
//!   told which did not complete.
//! - With `fail_fast`, nothing new is visited after the first failure;
//!   whatever did not settle is skipped.
//! - Once the runner reports an interruption ([`Runner::interrupted`]: a
//!   SIGTERM, say), nothing new is visited either; the running tasks end
//!   (their commands are stopped), and those that did not complete, like
//!   those never started, are `interrupted`: no failure, no skipped
//!   dependents, nothing committed, they simply run next time.

use std::collections::hash_map::Entry;
use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::sync::mpsc;

use serde::Serialize;

use super::graph::SealedGraph;
use super::task::{Incomplete, IncompleteKind, Incompletes, TaskId, TaskSpec, first_line};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Executed,
    Cached,
    /// Completed (executed or cached) with a refusal.
    Refused,
    Failed,
    Skipped,
    /// Running or not started when the run was interrupted (a signal).
    Interrupted,
}

#[derive(Clone, Debug, Serialize)]
pub struct TaskOutcome {
    pub id: TaskId,
    pub stage: String,
    pub sequence: Option<String>,
    pub status: Status,
    pub reason: String,
}

impl TaskOutcome {
    pub fn new(spec: &TaskSpec, status: Status, reason: String) -> Self {
        TaskOutcome {
            id: spec.id.clone(),
            stage: spec.stage.clone(),
            sequence: spec.group.clone(),
            status,
            reason,
        }
    }
}

/// What a task that did not complete goes back to: the task that failed or
/// refused, which of the two, and its error or refusal.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cause {
    pub task: TaskId,
    pub kind: IncompleteKind,
    pub detail: String,
}

/// How a visited or run task settled.
#[derive(Debug)]
pub enum Settle {
    /// Completed: `status` is `Executed` or `Cached`, `reason` is shown.
    Completed { status: Status, reason: String },
    /// Completed with a refusal (its evidence committed like a result).
    Refused(String),
    /// Did not complete: the error, with its causes.
    Failed(String),
}

/// Why a task stopped by an interruption did not complete.
fn interrupted_reason(why: &str, error: &str) -> String {
    format!("interrupted ({why}) while running: {}", first_line(error))
}

/// What the visitor makes of a ready task.
pub enum Visit<J> {
    /// Settled without running (a cache hit, or an error deciding).
    Settled(Settle),
    /// Must run `job`, taking `cost` units of the runner's capacity.
    Run { job: J, cost: u32 },
}

/// Does each task, on the walk's (driver) thread.
pub trait Visitor {
    type Job: Send + Sync;

    /// Task `i` is ready: every dependency settled. `incomplete` lists the
    /// dependencies that did not complete (only an aggregate gets here
    /// with some).
    fn visit(&mut self, i: usize, incomplete: &Incompletes) -> Visit<Self::Job>;

    /// The job of task `i` ended (the runner's result).
    fn ran(&mut self, i: usize, job: &Self::Job, result: anyhow::Result<()>) -> Settle;

    /// Task `i` failed (`Failed`) or was skipped (`Skipped`) because of `cause`.
    fn did_not_complete(&mut self, _i: usize, _kind: IncompleteKind, _cause: &Cause) {}
}

/// Runs jobs on worker threads, concurrently for different tasks.
pub trait Runner<J>: Sync {
    /// Total capacity in cost units.
    fn capacity(&self) -> u32;

    fn run(&self, job: &J) -> anyhow::Result<()>;

    /// Why the run must stop now (`Some("SIGTERM")`), if it must: nothing
    /// new starts, and running jobs that fail are interrupted, not failed.
    fn interrupted(&self) -> Option<String> {
        None
    }
}

/// Walks `graph`, every task once, and returns how each ended (by position).
pub fn walk<V: Visitor>(
    graph: &SealedGraph,
    visitor: &mut V,
    runner: &impl Runner<V::Job>,
    fail_fast: bool,
) -> anyhow::Result<Vec<TaskOutcome>> {
    let n = graph.tasks().len();
    let mut board = Board {
        graph,
        fail_fast,
        causes: vec![None; n],
        outcomes: vec![None; n],
        waiting: (0..n).map(|i| graph.deps(i).len()).collect(),
        ready: VecDeque::new(),
        stopped: false,
        interrupted: None,
    };
    board.ready = (0..n).filter(|&i| board.waiting[i] == 0).collect();
    let capacity = runner.capacity().max(1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(capacity as usize)
        .thread_name(|i| format!("scaredc-worker-{i}"))
        .build()?;
    let (tx, rx) = mpsc::channel::<(usize, anyhow::Result<()>)>();
    // Visited tasks waiting for capacity or running: their job and cost.
    let mut pending: HashMap<usize, (Arc<V::Job>, u32)> = HashMap::new();
    let (mut running, mut running_cost) = (0usize, 0u32);

    pool.in_place_scope(|scope| {
        loop {
            if board.interrupted.is_none() {
                board.interrupted = runner.interrupted();
                board.stopped |= board.interrupted.is_some();
            }
            // Settle or start ready tasks, in order.
            while let Some(&i) = board.ready.front() {
                if board.stopped {
                    break;
                }
                if let Entry::Vacant(slot) = pending.entry(i) {
                    match visitor.visit(i, &board.incomplete_of(i)) {
                        Visit::Settled(s) => {
                            board.ready.pop_front();
                            board.settle(visitor, i, s);
                            continue;
                        }
                        Visit::Run { job, cost } => {
                            slot.insert((Arc::new(job), cost));
                        }
                    }
                }
                let (job, cost) = &pending[&i];
                if running > 0 && running_cost + cost > capacity {
                    break;
                }
                board.ready.pop_front();
                running += 1;
                running_cost += cost;
                let (job, tx) = (Arc::clone(job), tx.clone());
                scope.spawn(move |_| {
                    let r = runner.run(&job);
                    let _ = tx.send((i, r));
                });
            }
            if running == 0 {
                break;
            }
            let (i, r) = rx.recv().expect("workers hold a sender while running");
            let (job, cost) = pending.remove(&i).expect("running tasks are pending");
            running -= 1;
            running_cost -= cost;
            if board.interrupted.is_none() {
                board.interrupted = runner.interrupted();
                board.stopped |= board.interrupted.is_some();
            }
            if let (Some(why), Err(e)) = (&board.interrupted, &r) {
                let reason = interrupted_reason(why, &format!("{e:#}"));
                let spec = &graph.tasks()[i];
                board.outcomes[i] = Some(TaskOutcome::new(spec, Status::Interrupted, reason));
                continue;
            }
            let s = visitor.ran(i, &job, r);
            board.settle(visitor, i, s);
        }
    });

    // Whatever did not settle was stopped by an interruption or by
    // --fail-fast (failures skip their dependents as they happen).
    let tasks = graph.tasks();
    let interrupted = board.interrupted.clone();
    Ok(board
        .outcomes
        .into_iter()
        .enumerate()
        .map(|(i, o)| {
            o.unwrap_or_else(|| match &interrupted {
                Some(why) => {
                    let reason = format!("not started: the run was interrupted ({why})");
                    TaskOutcome::new(&tasks[i], Status::Interrupted, reason)
                }
                None => {
                    let reason = "run stopped after a failure (--fail-fast)".to_string();
                    TaskOutcome::new(&tasks[i], Status::Skipped, reason)
                }
            })
        })
        .collect())
}

/// The walk's bookkeeping, owned by the driver thread.
struct Board<'a> {
    graph: &'a SealedGraph,
    fail_fast: bool,
    /// Each task that did not complete: what it goes back to.
    causes: Vec<Option<Cause>>,
    outcomes: Vec<Option<TaskOutcome>>,
    /// Unfinished dependencies per task.
    waiting: Vec<usize>,
    ready: VecDeque<usize>,
    stopped: bool,
    /// Why the run was interrupted, once it was ([`Runner::interrupted`]).
    interrupted: Option<String>,
}

impl Board<'_> {
    fn settle(&mut self, visitor: &mut impl Visitor, i: usize, s: Settle) {
        let spec = &self.graph.tasks()[i];
        match s {
            Settle::Completed { status, reason } => {
                self.outcomes[i] = Some(TaskOutcome::new(spec, status, reason));
                self.release(visitor, i, true);
            }
            Settle::Refused(r) => {
                let reason = format!("refused: {r}");
                self.causes[i] = Some(Cause {
                    task: spec.id.clone(),
                    kind: IncompleteKind::Refused,
                    detail: r,
                });
                self.outcomes[i] = Some(TaskOutcome::new(spec, Status::Refused, reason));
                self.release(visitor, i, false);
            }
            Settle::Failed(reason) => {
                tracing::debug!("{reason}");
                self.causes[i] = Some(Cause {
                    task: spec.id.clone(),
                    kind: IncompleteKind::Failed,
                    detail: reason.clone(),
                });
                self.mark(visitor, i, Status::Failed, reason);
                self.stopped |= self.fail_fast;
                self.release(visitor, i, false);
            }
        }
    }

    /// Records a failed or skipped outcome (its cause already set).
    fn mark(&mut self, visitor: &mut impl Visitor, i: usize, status: Status, reason: String) {
        let kind = match status {
            Status::Failed => IncompleteKind::Failed,
            _ => IncompleteKind::Skipped,
        };
        let cause = self.causes[i].as_ref().expect("cause set before marking");
        visitor.did_not_complete(i, kind, cause);
        self.outcomes[i] = Some(TaskOutcome::new(&self.graph.tasks()[i], status, reason));
    }

    /// Task `i` settled: its dependents may become ready. If it did not
    /// complete (`ok` false), its plain dependents are skipped, transitively.
    fn release(&mut self, visitor: &mut impl Visitor, i: usize, ok: bool) {
        let tasks = self.graph.tasks();
        for &d in self.graph.dependents(i) {
            if self.outcomes[d].is_some() {
                continue;
            }
            if ok || tasks[d].aggregate {
                self.waiting[d] -= 1;
                if self.waiting[d] == 0 {
                    self.ready.push_back(d);
                }
                continue;
            }
            let cause = self.causes[i]
                .clone()
                .expect("a task that did not complete has a cause");
            let reason = skip_reason(&tasks[i].id, &cause);
            self.causes[d] = Some(cause);
            self.mark(visitor, d, Status::Skipped, reason);
            self.release(visitor, d, false);
        }
    }

    /// The dependencies of (aggregate) task `i` that did not complete.
    fn incomplete_of(&self, i: usize) -> Incompletes {
        let mut out = Incompletes::new();
        for &d in self.graph.deps(i) {
            let Some(o) = &self.outcomes[d] else { continue };
            let kind = match o.status {
                Status::Failed => IncompleteKind::Failed,
                Status::Skipped => IncompleteKind::Skipped,
                Status::Refused => IncompleteKind::Refused,
                _ => continue,
            };
            let Some(c) = self.causes[d].clone() else {
                continue;
            };
            let inc = Incomplete {
                kind,
                cause: c.task,
                cause_kind: c.kind,
                reason: c.detail,
            };
            out.insert(o.id.clone(), inc);
        }
        out
    }
}

/// Why a plain dependent of `upstream` (which did not complete because of
/// `cause`) is skipped.
fn skip_reason(upstream: &TaskId, cause: &Cause) -> String {
    let how = match cause.kind {
        IncompleteKind::Refused => "refused its result",
        _ => "failed",
    };
    let first = first_line(&cause.detail);
    if cause.task == *upstream {
        format!("upstream task {} {how}: {first}", cause.task)
    } else {
        format!(
            "upstream task {upstream} was skipped (task {} {how}: {first})",
            cause.task
        )
    }
}

#[cfg(test)]
mod tests {
    //! The walk alone, against a fake visitor (scripted outcomes) and a
    //! fake runner (sleeps, and records what ran at once).
    use super::*;
    use crate::engine::graph::TaskGraph;
    use crate::engine::task::{Action, TaskContext};
    use std::sync::Mutex;
    use std::time::{Duration, Instant};

    struct Noop;

    impl Action for Noop {
        fn run(&self, _ctx: &mut TaskContext) -> anyhow::Result<()> {
            Ok(())
        }
    }

    /// Tasks given as (id, deps, aggregate).
    fn graph(tasks: &[(&str, &[&str], bool)]) -> SealedGraph {
        let specs = tasks
            .iter()
            .map(|(id, deps, aggregate)| TaskSpec::for_test(id, deps, *aggregate, Arc::new(Noop)))
            .collect();
        TaskGraph::build(specs).unwrap().seal().unwrap()
    }

    /// What the fake visitor does with a task.
    #[derive(Clone, Copy, PartialEq, Eq, Debug)]
    enum Plan {
        Hit,
        Run(u32),
        RunAndFail(u32),
        Refuse,
        FailToDecide,
    }

    struct Fake<'a> {
        graph: &'a SealedGraph,
        plans: HashMap<&'static str, Plan>,
        visited: Vec<String>,
        told: HashMap<String, Vec<String>>,
        markers: Vec<String>,
    }

    impl<'a> Fake<'a> {
        fn new(graph: &'a SealedGraph, plans: &[(&'static str, Plan)]) -> Self {
            Fake {
                graph,
                plans: plans.iter().copied().collect(),
                visited: vec![],
                told: HashMap::new(),
                markers: vec![],
            }
        }
        fn id(&self, i: usize) -> String {
            self.graph.tasks()[i].id.to_string()
        }
    }

    impl Visitor for Fake<'_> {
        type Job = (String, bool);

        fn visit(&mut self, i: usize, incomplete: &Incompletes) -> Visit<Self::Job> {
            let id = self.id(i);
            self.visited.push(id.clone());
            let told = incomplete
                .iter()
                .map(|(t, c)| format!("{t}={}:{}", c.kind.name(), c.cause));
            self.told.insert(id.clone(), told.collect());
            match self.plans.get(id.as_str()).copied().unwrap_or(Plan::Run(1)) {
                Plan::Hit => Visit::Settled(Settle::Completed {
                    status: Status::Cached,
                    reason: "up to date".into(),
                }),
                Plan::Refuse => Visit::Settled(Settle::Refused("spread 0.498 > 0.05".into())),
                Plan::FailToDecide => Visit::Settled(Settle::Failed("cannot read input".into())),
                Plan::Run(cost) => Visit::Run {
                    job: (id, false),
                    cost,
                },
                Plan::RunAndFail(cost) => Visit::Run {
                    job: (id, true),
                    cost,
                },
            }
        }

        fn ran(&mut self, _i: usize, _job: &Self::Job, result: anyhow::Result<()>) -> Settle {
            match result {
                Ok(()) => Settle::Completed {
                    status: Status::Executed,
                    reason: "never run".into(),
                },
                Err(e) => Settle::Failed(format!("{e:#}")),
            }
        }

        fn did_not_complete(&mut self, i: usize, kind: IncompleteKind, cause: &Cause) {
            self.markers
                .push(format!("{}={}:{}", self.id(i), kind.name(), cause.task));
        }
    }

    /// Cost in flight, its maximum, and each job's (start, end).
    type RunnerState = (u32, u32, HashMap<String, (Instant, Instant)>);

    /// Sleeps per job and records a [`RunnerState`].
    struct FakeRunner {
        capacity: u32,
        costs: HashMap<String, u32>,
        state: Mutex<RunnerState>,
    }

    impl FakeRunner {
        fn new(capacity: u32, costs: &[(&str, u32)]) -> Self {
            FakeRunner {
                capacity,
                costs: costs.iter().map(|(t, c)| (t.to_string(), *c)).collect(),
                state: Mutex::new((0, 0, HashMap::new())),
            }
        }
        fn max_in_flight(&self) -> u32 {
            self.state.lock().unwrap().1
        }
        fn started(&self) -> Vec<String> {
            let mut ids: Vec<String> = self.state.lock().unwrap().2.keys().cloned().collect();
            ids.sort();
            ids
        }
        fn span(&self, id: &str) -> (Instant, Instant) {
            self.state.lock().unwrap().2[id]
        }
    }

    impl Runner<(String, bool)> for FakeRunner {
        fn capacity(&self) -> u32 {
            self.capacity
        }

        fn run(&self, (id, fail): &(String, bool)) -> anyhow::Result<()> {
            let cost = self.costs.get(id).copied().unwrap_or(1);
            let start = Instant::now();
            {
                let mut s = self.state.lock().unwrap();
                s.0 += cost;
                s.1 = s.1.max(s.0);
            }
            // A failing job ends first (the fail-fast test relies on it).
            std::thread::sleep(Duration::from_millis(if *fail { 5 } else { 50 }));
            let mut s = self.state.lock().unwrap();
            s.0 -= cost;
            s.2.insert(id.clone(), (start, Instant::now()));
            anyhow::ensure!(!fail, "{id} broke");
            Ok(())
        }
    }

    /// A runner whose failing job stands for a command stopped by a
    /// signal: from its end on, the runner reports the interruption.
    struct Interrupting {
        inner: FakeRunner,
        hit: std::sync::atomic::AtomicBool,
    }

    impl Runner<(String, bool)> for Interrupting {
        fn capacity(&self) -> u32 {
            self.inner.capacity
        }

        fn run(&self, job: &(String, bool)) -> anyhow::Result<()> {
            let r = self.inner.run(job);
            if job.1 {
                self.hit.store(true, std::sync::atomic::Ordering::SeqCst);
            }
            r
        }

        fn interrupted(&self) -> Option<String> {
            let hit = self.hit.load(std::sync::atomic::Ordering::SeqCst);
            hit.then(|| "SIGTERM".to_string())
        }
    }

    #[test]
    fn an_interruption_starts_nothing_new_and_fails_nothing() {
        let g = graph(&[
            ("a", &[], false),
            ("b", &[], false),
            ("c", &["b"], false),
            ("r", &["a", "b"], true),
        ]);
        let mut v = Fake::new(&g, &[("a", Plan::RunAndFail(1))]);
        let r = Interrupting {
            inner: FakeRunner::new(2, &[]),
            hit: Default::default(),
        };
        let out = walk(&g, &mut v, &r, false).unwrap();
        assert_eq!(
            status(&out, "a"),
            (
                Status::Interrupted,
                "interrupted (SIGTERM) while running: a broke".into()
            )
        );
        assert_eq!(status(&out, "b").0, Status::Executed, "it ran to its end");
        for t in ["c", "r"] {
            let want = "not started: the run was interrupted (SIGTERM)";
            assert_eq!(status(&out, t), (Status::Interrupted, want.into()));
        }
        assert!(!v.visited.contains(&"c".to_string()), "{:?}", v.visited);
        assert!(v.markers.is_empty(), "no failure marker: {:?}", v.markers);
    }

    fn status(outcomes: &[TaskOutcome], id: &str) -> (Status, String) {
        let o = outcomes.iter().find(|o| o.id.as_str() == id).unwrap();
        (o.status, o.reason.clone())
    }

    #[test]
    fn running_costs_never_exceed_the_capacity_and_nothing_backfills() {
        let g = graph(&[
            ("a", &[], false),
            ("b", &[], false),
            ("c", &[], false),
            ("d", &[], false),
        ]);
        let costs = [("a", 2), ("b", 2), ("c", 1), ("d", 1)];
        let plans: Vec<_> = costs.iter().map(|&(t, c)| (t, Plan::Run(c))).collect();
        let mut v = Fake::new(&g, &plans);
        let r = FakeRunner::new(3, &costs);
        let out = walk(&g, &mut v, &r, false).unwrap();
        assert!(out.iter().all(|o| o.status == Status::Executed));
        assert_eq!(r.max_in_flight(), 3, "b (2) ran beside c (1)");
        // b (2) does not fit beside a (2); c and d, which would, wait behind
        // b rather than start before it.
        assert!(r.span("b").0 >= r.span("a").1, "b started before a ended");
        assert!(r.span("c").0 >= r.span("a").1, "c backfilled beside a");
        assert!(r.span("d").0 >= r.span("a").1, "d backfilled beside a");
    }

    #[test]
    fn a_task_costing_more_than_the_capacity_runs_alone() {
        let g = graph(&[("big", &[], false), ("small", &[], false)]);
        let costs = [("big", 5), ("small", 1)];
        let plans: Vec<_> = costs.iter().map(|&(t, c)| (t, Plan::Run(c))).collect();
        let mut v = Fake::new(&g, &plans);
        let r = FakeRunner::new(2, &costs);
        let out = walk(&g, &mut v, &r, false).unwrap();
        assert!(out.iter().all(|o| o.status == Status::Executed));
        assert_eq!(r.max_in_flight(), 5, "big ran, and alone");
    }

    #[test]
    fn a_failure_skips_plain_dependents_transitively_and_aggregates_are_told() {
        let g = graph(&[
            ("a/1", &[], false),
            ("a/2", &[], false),
            ("b/1", &["a/1"], false),
            ("b/2", &["a/2"], false),
            ("c/2", &["b/2"], false),
            ("report", &["b/1", "b/2"], true),
        ]);
        let mut v = Fake::new(&g, &[("a/2", Plan::RunAndFail(1)), ("a/1", Plan::Hit)]);
        let out = walk(&g, &mut v, &FakeRunner::new(2, &[]), false).unwrap();
        assert_eq!(status(&out, "a/1").0, Status::Cached);
        assert_eq!(status(&out, "a/2"), (Status::Failed, "a/2 broke".into()));
        assert_eq!(
            status(&out, "b/2"),
            (
                Status::Skipped,
                "upstream task a/2 failed: a/2 broke".into()
            )
        );
        assert_eq!(
            status(&out, "c/2"),
            (
                Status::Skipped,
                "upstream task b/2 was skipped (task a/2 failed: a/2 broke)".into()
            )
        );
        assert_eq!(status(&out, "b/1").0, Status::Executed);
        assert_eq!(status(&out, "report").0, Status::Executed);
        assert_eq!(v.told["report"], ["b/2=skipped:a/2"]);
        assert!(
            !v.visited.contains(&"b/2".to_string()),
            "skipped, never visited"
        );
        assert_eq!(
            v.markers,
            ["a/2=failed:a/2", "b/2=skipped:a/2", "c/2=skipped:a/2"]
        );
    }

    #[test]
    fn a_refusal_skips_plain_dependents_without_a_failure_marker() {
        let g = graph(&[("a", &[], false), ("b", &["a"], false), ("r", &["a"], true)]);
        let mut v = Fake::new(&g, &[("a", Plan::Refuse)]);
        let out = walk(&g, &mut v, &FakeRunner::new(1, &[]), false).unwrap();
        assert_eq!(
            status(&out, "a"),
            (Status::Refused, "refused: spread 0.498 > 0.05".into())
        );
        let (st, why) = status(&out, "b");
        assert_eq!(st, Status::Skipped);
        assert!(
            why.starts_with("upstream task a refused its result: spread"),
            "{why}"
        );
        assert_eq!(v.told["r"], ["a=refused:a"]);
        assert_eq!(
            v.markers,
            ["b=skipped:a"],
            "a refusal is a result, not a failure"
        );
    }

    #[test]
    fn fail_fast_visits_nothing_after_the_first_failure() {
        let g = graph(&[("a", &[], false), ("b", &[], false), ("c", &["b"], false)]);
        let mut v = Fake::new(&g, &[("a", Plan::FailToDecide)]);
        let out = walk(&g, &mut v, &FakeRunner::new(1, &[]), true).unwrap();
        assert_eq!(status(&out, "a").0, Status::Failed);
        for t in ["b", "c"] {
            let (st, why) = status(&out, t);
            assert_eq!(st, Status::Skipped);
            assert_eq!(why, "run stopped after a failure (--fail-fast)");
        }
        assert_eq!(v.visited, ["a"]);
        // Without it, the independent tasks go on.
        let mut v = Fake::new(&g, &[("a", Plan::FailToDecide)]);
        let out = walk(&g, &mut v, &FakeRunner::new(1, &[]), false).unwrap();
        assert_eq!(status(&out, "c").0, Status::Executed);
    }

    #[test]
    fn fail_fast_lets_running_tasks_finish_and_starts_none() {
        let g = graph(&[("a", &[], false), ("b", &[], false), ("c", &[], false)]);
        let mut v = Fake::new(&g, &[("a", Plan::RunAndFail(1))]);
        let r = FakeRunner::new(2, &[]);
        let out = walk(&g, &mut v, &r, true).unwrap();
        assert_eq!(status(&out, "a").0, Status::Failed);
        assert_eq!(status(&out, "b").0, Status::Executed, "already running");
        assert_eq!(status(&out, "c").0, Status::Skipped);
        assert_eq!(r.started(), ["a", "b"], "c never started");
    }
}
