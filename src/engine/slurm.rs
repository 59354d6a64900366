//! The SLURM executor: each task that must run becomes one `sbatch` job
//! running the caller's [`WorkerCommand`] for it (for scaredc: `scaredc
//! exec-task <task> --key <hash>`, this very binary with absolute pipeline,
//! dataset, out and cache paths; the CLI builds it) on a filesystem shared by
//! the driver and the nodes. The driver keeps scheduling as for local runs
//! (hit or miss, early cutoff, failures stop only dependents); only
//! `execute` differs.
//!
//! - Resources map to `--cpus-per-task`, `--mem` (MB), `--time` (minutes)
//!   and `--gres=gpu:N`; `[executor]` adds partition, account, qos and
//!   extra options, and caps the jobs in flight (`max_jobs`).
//! - States are polled with `squeue` ([`queue::Watcher`]); a finished job's
//!   result is whatever the cache holds for its key, whatever its exit code
//!   says. A failed job's error carries the tail of its log.
//! - Every submission is journaled ([`journal`]): a driver started after a
//!   killed one re-attaches to the jobs still running for the same keys,
//!   cancels those whose key is no longer wanted, and resubmits only what
//!   ended without a result.
//! - Every execution holds its task's lock ([`super::task_lock::TaskLock`]), so a task never
//!   runs twice at once even if it was submitted twice (the driver killed
//!   between `sbatch` and its journal entry).
//!
//! Cache writes from the nodes are safe by construction: objects are renamed
//! into place under their content hash (two writers of one object write the
//! same bytes), the action record is written last with an atomic rename, and
//! temp names carry host and pid.

mod journal;
pub mod queue;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context;

use super::cache::escape_id;
use super::config::ExecutorConfig;
use super::executor::{Executor, Job, WorkerCommand};
use super::hash::ContentHash;
use super::provenance::rfc3339;
use super::session::Session;
use super::task::{Resources, TaskId};
use crate::util::shell_quote;
use journal::{Journal, Submission};
use queue::{JobId, JobStatus, Watcher};

/// Jobs in flight when `[executor] max_jobs` is not set.
pub const DEFAULT_MAX_JOBS: u32 = 100;
/// Lines of a failed job's log shown in its error.
const LOG_TAIL_LINES: usize = 25;

/// What the driver did, for its closing line and the overhead figures.
#[derive(Clone, Debug, Default)]
pub struct SlurmStats {
    pub submitted: usize,
    pub reattached: usize,
    /// Wall time of each `sbatch` call.
    pub sbatch_times: Vec<Duration>,
}

impl SlurmStats {
    pub fn summary(&self) -> String {
        let mut t = self.sbatch_times.clone();
        t.sort();
        let median = t.get(t.len() / 2).map_or(String::new(), |d| {
            format!("; sbatch {:.0} ms per job (median)", d.as_secs_f64() * 1e3)
        });
        format!(
            "slurm: {} jobs submitted, {} re-attached{median}",
            self.submitted, self.reattached
        )
    }
}

pub struct SlurmExecutor<'a> {
    session: &'a Session,
    settings: ExecutorConfig,
    /// The argv of a job (the caller's `exec-task` command).
    worker: WorkerCommand,
    journal: Journal,
    logs: PathBuf,
    watcher: Watcher,
    stats: Mutex<SlurmStats>,
}

impl<'a> SlurmExecutor<'a> {
    /// Checks that SLURM is reachable, and forgets journal entries of jobs
    /// that have ended (their results, if any, are in the cache).
    pub fn new(session: &'a Session, worker: WorkerCommand) -> anyhow::Result<Self> {
        let version = queue::probe()?;
        tracing::info!("slurm: {version}");
        let config = session.config();
        let logs = session.cache().root().join("slurm").join("logs");
        std::fs::create_dir_all(&logs)
            .with_context(|| format!("cannot create {}", logs.display()))?;
        let executor = SlurmExecutor {
            session,
            settings: config.executor.clone(),
            worker,
            journal: Journal::open(session.cache())?,
            logs,
            watcher: Watcher::new(Box::new(queue::squeue)),
            stats: Mutex::new(SlurmStats::default()),
        };
        executor.sweep_journal()?;
        Ok(executor)
    }

    /// After the run: forgets what is settled, returns what was done.
    pub fn finish(&self) -> anyhow::Result<SlurmStats> {
        self.sweep_journal()?;
        Ok(self.stats.lock().expect("stats poisoned").clone())
    }

    /// Forgets the journal entries nothing can be attached to: jobs that
    /// have ended, and jobs whose result is committed (they may still be
    /// exiting; their task is a cache hit and never reaches `execute`).
    fn sweep_journal(&self) -> anyhow::Result<()> {
        let entries = self.journal.all()?;
        let ids: Vec<JobId> = entries.iter().map(|s| s.job).collect();
        let states = queue::squeue(&ids)?;
        for s in &entries {
            if !queue::is_active(states.get(&s.job))
                || self.session.cache().read_action(&s.key)?.is_some()
            {
                self.journal.forget(&s.task)?;
            }
        }
        Ok(())
    }

    /// The job of an earlier driver that is running this very key, if any.
    /// A journaled job for another key is cancelled: its result is not wanted.
    fn running_job(&self, id: &TaskId, key: ContentHash) -> anyhow::Result<Option<Submission>> {
        let Some(prev) = self.journal.get(id)? else {
            return Ok(None);
        };
        let states = queue::squeue(&[prev.job])?;
        if queue::is_active(states.get(&prev.job)) {
            if prev.key == key {
                tracing::info!("re-attaching {id} to running slurm job {}", prev.job);
                return Ok(Some(prev));
            }
            tracing::info!(
                "cancelling slurm job {} of {id}: it computes key {}, no longer wanted",
                prev.job,
                prev.key.short()
            );
            queue::scancel(prev.job)?;
            self.watcher.wait(prev.job)?;
        }
        self.journal.forget(id)?;
        Ok(None)
    }

    fn submit(&self, job: &Job<'_>) -> anyhow::Result<(JobId, PathBuf)> {
        let id = &job.spec.id;
        let base = self.logs.join(escape_id(id)).to_string_lossy().into_owned();
        // In `--output`, `%j` is the job id and a literal `%` is `%%`.
        let log_pattern = format!("{}.%j.log", base.replace('%', "%%"));
        let args = sbatch_args(
            &self.settings,
            &job.spec.resources,
            id,
            &log_pattern,
            self.session.cache().root(),
        );
        let script = job_script(&self.worker.argv(id, job.key_hash));
        let start = Instant::now();
        let job_id =
            queue::sbatch(&args, &script).with_context(|| format!("cannot submit task {id}"))?;
        let took = start.elapsed();
        let log = PathBuf::from(format!("{base}.{job_id}.log"));
        self.journal.record(&Submission {
            task: id.clone(),
            key: job.key_hash,
            job: job_id,
            log: log.clone(),
            submitted: rfc3339(SystemTime::now()),
        })?;
        tracing::info!("submitted {id} as slurm job {job_id}");
        let mut st = self.stats.lock().expect("stats poisoned");
        st.submitted += 1;
        st.sbatch_times.push(took);
        Ok((job_id, log))
    }

    /// Removes the logs of a task's jobs once it has succeeded (a failed
    /// job's log stays until then, for inspection).
    fn remove_logs(&self, id: &TaskId) {
        let prefix = format!("{}.", escape_id(id));
        let Ok(dir) = std::fs::read_dir(&self.logs) else {
            return;
        };
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let is_job_log = name
                .strip_prefix(&prefix)
                .and_then(|rest| rest.strip_suffix(".log"))
                .is_some_and(|j| JobId::parse(j).is_some());
            if is_job_log {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }

    /// Whether the cache holds the result of `key`. A job that completed
    /// gets a few seconds' grace: on NFS, another node's new file can stay
    /// invisible until the client's attribute cache expires.
    fn committed(&self, key: ContentHash, end: Option<&JobStatus>) -> anyhow::Result<bool> {
        let may_lag = end.is_none_or(|s| s.state == "COMPLETED");
        let attempts = if may_lag { 10 } else { 1 };
        for i in 0..attempts {
            if i > 0 {
                std::thread::sleep(Duration::from_millis(500));
            }
            if self.session.cache().read_action(&key)?.is_some() {
                return Ok(true);
            }
        }
        Ok(false)
    }
}

impl Executor for SlurmExecutor<'_> {
    fn capacity(&self) -> u32 {
        self.settings.max_jobs.unwrap_or(DEFAULT_MAX_JOBS).max(1)
    }

    /// One job slot per task: the cluster, not the driver, allots cores.
    fn cost(&self, _resources: &Resources) -> u32 {
        1
    }

    fn execute(&self, job: &Job<'_>) -> anyhow::Result<()> {
        let id = &job.spec.id;
        let (job_id, log) = match self.running_job(id, job.key_hash)? {
            Some(prev) => {
                self.stats.lock().expect("stats poisoned").reattached += 1;
                (prev.job, prev.log)
            }
            None => self.submit(job)?,
        };
        let end = self.watcher.wait(job_id)?;
        if let Some(s) = end.as_ref().filter(|s| s.never_starts()) {
            queue::scancel(job_id)?;
            self.journal.forget(id)?;
            let r = job.spec.resources;
            anyhow::bail!(
                "slurm job {job_id} can never start ({s}), so it was cancelled; the task asks \
                 for {} cpus, {} MB, {} min, {} gpus (the stage's threads, mem_mb, time_min, \
                 gpus) in partition {}",
                r.threads,
                r.mem_mb,
                r.time_min,
                r.gpus,
                self.settings.partition.as_deref().unwrap_or("(default)")
            );
        }
        let ok = self.committed(job.key_hash, end.as_ref())?;
        self.journal.forget(id)?;
        if ok {
            self.remove_logs(id);
            return Ok(());
        }
        let how = match &end {
            Some(s) => format!("ended {s}"),
            None => "left the queue unseen".to_string(),
        };
        anyhow::bail!(
            "slurm job {job_id} {how} without committing a result; job log {}:\n{}",
            log.display(),
            log_tail(&log)
        )
    }
}

/// The `sbatch` options for one task. User `extra_args` come last, so they
/// can override anything.
fn sbatch_args(
    settings: &ExecutorConfig,
    r: &Resources,
    task: &TaskId,
    log_pattern: &str,
    cache: &Path,
) -> Vec<String> {
    let mut a = vec![
        format!("--job-name=scaredc:{task}"),
        // Which project a job belongs to, for `squeue -o %k`.
        format!("--comment=scaredc {}", cache.display()),
        format!("--output={log_pattern}"),
        // The cache is on the shared filesystem; the driver's cwd may not be.
        format!("--chdir={}", cache.display()),
        format!("--cpus-per-task={}", r.threads),
        format!("--mem={}", r.mem_mb),
        format!("--time={}", r.time_min),
    ];
    if r.gpus > 0 {
        a.push(format!("--gres=gpu:{}", r.gpus));
    }
    for (flag, v) in [
        ("partition", &settings.partition),
        ("account", &settings.account),
        ("qos", &settings.qos),
    ] {
        if let Some(v) = v {
            a.push(format!("--{flag}={v}"));
        }
    }
    a.extend(settings.extra_args.iter().cloned());
    a
}

/// The batch script: `exec` so that SLURM's signals reach the worker.
fn job_script(argv: &[String]) -> String {
    let words: Vec<String> = argv.iter().map(|s| shell_quote(s)).collect();
    format!("#!/bin/sh\nexec {}\n", words.join(" "))
}

fn log_tail(log: &Path) -> String {
    match std::fs::read_to_string(log) {
        Ok(text) => {
            let lines: Vec<&str> = text.lines().collect();
            lines[lines.len().saturating_sub(LOG_TAIL_LINES)..].join("\n")
        }
        Err(e) => format!("(cannot read the log: {e})"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resources_and_settings_map_to_sbatch_options() {
        let settings = ExecutorConfig {
            partition: Some("gpu".into()),
            qos: Some("short".into()),
            extra_args: vec!["--constraint=avx2".into()],
            ..ExecutorConfig::default()
        };
        let r = Resources {
            threads: 4,
            mem_mb: 8000,
            time_min: 90,
            gpus: 1,
        };
        let a = sbatch_args(
            &settings,
            &r,
            &TaskId("colmap/dataset_1/keyframe_1".into()),
            "/c/slurm/logs/x.%j.log",
            Path::new("/c"),
        );
        for want in [
            "--job-name=scaredc:colmap/dataset_1/keyframe_1",
            "--cpus-per-task=4",
            "--mem=8000",
            "--time=90",
            "--gres=gpu:1",
            "--partition=gpu",
            "--qos=short",
            "--output=/c/slurm/logs/x.%j.log",
            "--chdir=/c",
        ] {
            assert!(a.iter().any(|x| x == want), "{want} missing from {a:?}");
        }
        assert!(!a.iter().any(|x| x.starts_with("--account")));
        assert_eq!(a.last().unwrap(), "--constraint=avx2");
        let no_gpu = sbatch_args(
            &settings,
            &Resources::default(),
            &TaskId("a".into()),
            "/l",
            Path::new("/c"),
        );
        assert!(!no_gpu.iter().any(|x| x.starts_with("--gres")));
    }

    #[test]
    fn the_job_script_quotes_every_argument_for_sh() {
        let key = ContentHash::of_bytes(b"k");
        let worker = WorkerCommand::new(|task, key| {
            [
                "/opt/it's here/scaredc",
                "-p",
                "exec-task",
                task.as_str(),
                "--key",
                &key.to_hex(),
            ]
            .map(str::to_string)
            .to_vec()
        });
        let s = job_script(&worker.argv(&TaskId("a/b c".into()), key));
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg(format!(
                "printf '%s\\n' {}",
                s.lines().nth(1).unwrap().strip_prefix("exec ").unwrap()
            ))
            .output()
            .unwrap();
        let words: Vec<String> = String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect();
        assert_eq!(
            words,
            [
                "/opt/it's here/scaredc",
                "-p",
                "exec-task",
                "a/b c",
                "--key",
                &key.to_hex()
            ]
        );
    }
}
