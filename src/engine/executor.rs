//! Executors: where a task that must run actually runs. The scheduler
//! decides what runs when; an executor only runs a task to completion and
//! commits it (through [`super::commit::execute_and_commit`], directly or in a
//! `scaredc exec-task` process). Executors never compute hashes or decide
//! hits: the driver reads the committed result back from the cache. Every
//! execution holds its task's lock ([`TaskLock`]). The SLURM executor is in
//! `super::slurm` (which depends on this file, not the other way round).

use super::commit::execute_and_commit;
use super::hash::ContentHash;
use super::key::TaskKey;
use super::session::Session;
use super::task::{Incompletes, Resources, TaskId, TaskSpec, Upstream};
use super::task_lock::TaskLock;

/// How another process runs one task (a SLURM job, say): the argv for a
/// task and the key the driver computed. The caller builds it, since only
/// the program on top knows its own command line (scaredc's is
/// `scaredc -p … --dataset … --out … --cache … exec-task TASK --key HASH`);
/// the engine only asks it for one task's argv.
pub struct WorkerCommand(Box<dyn Fn(&TaskId, ContentHash) -> Vec<String> + Send + Sync>);

impl WorkerCommand {
    pub fn new(argv: impl Fn(&TaskId, ContentHash) -> Vec<String> + Send + Sync + 'static) -> Self {
        WorkerCommand(Box::new(argv))
    }

    /// The argv that runs `task` under `key`.
    pub fn argv(&self, task: &TaskId, key: ContentHash) -> Vec<String> {
        (self.0)(task, key)
    }
}

/// One task to run, with the key the driver computed for it.
pub struct Job<'a> {
    pub spec: &'a TaskSpec,
    pub key: &'a TaskKey,
    pub key_hash: ContentHash,
    pub upstream: &'a Upstream,
    /// Aggregate tasks: the dependencies that did not complete.
    pub incomplete: &'a Incompletes,
}

pub trait Executor: Sync {
    /// Total capacity in cost units (local: cores given by `--jobs`).
    fn capacity(&self) -> u32;

    /// Cost of a task in capacity units; never more than the capacity, so
    /// every task can eventually run.
    fn cost(&self, resources: &Resources) -> u32 {
        resources.threads.clamp(1, self.capacity())
    }

    /// Runs the task and commits its result to the cache, blocking until
    /// done. Called from a worker thread, concurrently for different tasks.
    fn execute(&self, job: &Job<'_>) -> anyhow::Result<()>;
}

/// Runs tasks in this process on the scheduler's rayon pool.
pub struct LocalExecutor<'a> {
    pub session: &'a Session,
    pub cores: u32,
}

impl Executor for LocalExecutor<'_> {
    fn capacity(&self) -> u32 {
        self.cores.max(1)
    }

    fn execute(&self, job: &Job<'_>) -> anyhow::Result<()> {
        // A SLURM job of an earlier, killed driver may still run this task.
        let ws = self.session.workspace();
        let _lock = TaskLock::acquire(ws.cache, &job.spec.id)?;
        execute_and_commit(ws, job.spec, job.key, job.upstream, job.incomplete)
    }
}
