//! The SLURM command line as scaredc uses it: `sbatch --parsable` submits,
//! `squeue -t all` reports job states, `scancel` cancels. No `sacct`: it
//! needs slurmdbd, which many clusters (and the test cluster) lack; `squeue
//! -t all` keeps finished jobs for `MinJobAge` (300 s by default), after which a
//! job is simply gone and the cache alone tells whether it succeeded.
//!
//! [`Watcher`] lets many worker threads wait on their jobs while one
//! `squeue` call per poll covers every job in flight, polling fast after a
//! change and backing off while nothing happens (so a long COLMAP run costs
//! the controller one query every few seconds, not one per job per second).

use std::collections::BTreeMap;
use std::fmt;
use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::{Deserialize, Serialize};

/// A SLURM job id (a plain job; scaredc submits no arrays).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct JobId(pub u64);

impl JobId {
    /// Parses `sbatch --parsable` output: `ID` or `ID;CLUSTER`.
    pub fn parse(s: &str) -> Option<JobId> {
        let id = s.trim().split(';').next()?;
        id.parse().ok().map(JobId)
    }
}

impl fmt::Display for JobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// A job's state and reason as `squeue` prints them (`%T`, `%r`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct JobStatus {
    pub state: String,
    pub reason: String,
}

impl JobStatus {
    /// Whether the job will not run (again) on its own. Unknown states
    /// count as not finished: waiting longer is safe, giving up early is not.
    pub fn finished(&self) -> bool {
        matches!(
            self.state.as_str(),
            "COMPLETED"
                | "FAILED"
                | "CANCELLED"
                | "TIMEOUT"
                | "NODE_FAIL"
                | "PREEMPTED"
                | "OUT_OF_MEMORY"
                | "BOOT_FAIL"
                | "DEADLINE"
                | "REVOKED"
                | "SPECIAL_EXIT"
        )
    }
}

impl JobStatus {
    /// Whether the job is pending for a reason waiting cannot cure: the
    /// request exceeds what its partition, account or QOS allows (SLURM
    /// accepts such jobs unless `EnforcePartLimits` is set, and keeps them
    /// pending forever). A reason that may clear (down nodes, priority,
    /// holds) does not count.
    pub fn never_starts(&self) -> bool {
        self.state == "PENDING"
            && (matches!(
                self.reason.as_str(),
                "BadConstraints"
                    | "PartitionConfig"
                    | "PartitionTimeLimit"
                    | "InvalidAccount"
                    | "InvalidQOS"
                    | "DependencyNeverSatisfied"
            ) || self.reason.contains("PerJob"))
    }
}

impl fmt::Display for JobStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.reason.is_empty() || self.reason == "None" {
            f.write_str(&self.state)
        } else {
            write!(f, "{} ({})", self.state, self.reason)
        }
    }
}

/// Whether a job is still pending or running (`None`: gone from `squeue`).
pub fn is_active(status: Option<&JobStatus>) -> bool {
    status.is_some_and(|s| !s.finished())
}

/// Checks that the SLURM client tools can be run at all.
pub fn probe() -> anyhow::Result<String> {
    let out = Command::new("sbatch")
        .arg("--version")
        .stdin(Stdio::null())
        .output()
        .context("cannot run sbatch: is the SLURM client installed and on PATH?")?;
    if !out.status.success() {
        anyhow::bail!(
            "sbatch --version failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Submits a batch script (given on stdin) with these `sbatch` options.
pub fn sbatch(args: &[String], script: &str) -> anyhow::Result<JobId> {
    let mut child = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot run sbatch")?;
    child
        .stdin
        .take()
        .expect("piped stdin")
        .write_all(script.as_bytes())
        .context("cannot write the job script to sbatch")?;
    let out = child.wait_with_output().context("sbatch did not finish")?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        anyhow::bail!(
            "sbatch failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    JobId::parse(&stdout)
        .ok_or_else(|| anyhow::anyhow!("sbatch printed no job id: {:?}", stdout.trim()))
}

/// States of these jobs; a job missing from the map is gone (finished
/// longer ago than `MinJobAge`, or never known to this controller).
pub fn squeue(ids: &[JobId]) -> anyhow::Result<BTreeMap<JobId, JobStatus>> {
    if ids.is_empty() {
        return Ok(BTreeMap::new());
    }
    let list: Vec<String> = ids.iter().map(ToString::to_string).collect();
    let out = Command::new("squeue")
        .args(["-h", "-t", "all", "-o", "%i|%T|%r", "-j", &list.join(",")])
        .stdin(Stdio::null())
        .output()
        .context("cannot run squeue")?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        // squeue refuses a list in which no id is known, rather than
        // printing nothing: that means every job is gone.
        if stderr.contains("Invalid job id") {
            return Ok(BTreeMap::new());
        }
        anyhow::bail!("squeue failed ({}): {}", out.status, stderr.trim());
    }
    Ok(parse_squeue(&String::from_utf8_lossy(&out.stdout)))
}

fn parse_squeue(text: &str) -> BTreeMap<JobId, JobStatus> {
    text.lines()
        .filter_map(|line| {
            let mut f = line.trim().splitn(3, '|');
            let id = f.next()?.parse().ok().map(JobId)?;
            let state = f.next()?.to_string();
            let reason = f.next().unwrap_or("").to_string();
            Some((id, JobStatus { state, reason }))
        })
        .collect()
}

pub fn scancel(id: JobId) -> anyhow::Result<()> {
    let out = Command::new("scancel")
        .arg(id.to_string())
        .stdin(Stdio::null())
        .output()
        .context("cannot run scancel")?;
    if !out.status.success() {
        anyhow::bail!(
            "scancel {id} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

/// How to look up job states (`squeue`, or a fake in tests).
pub type QueryFn = dyn Fn(&[JobId]) -> anyhow::Result<BTreeMap<JobId, JobStatus>> + Send + Sync;

/// Poll interval right after a submission or a state change: SLURM
/// schedules about once a second, so faster polling only costs the controller.
const POLL_MIN: Duration = Duration::from_millis(250);
/// Poll interval after a long quiet time.
const POLL_MAX: Duration = Duration::from_secs(5);
/// `squeue` failing for this long (controller down) fails the waiting tasks.
const GIVE_UP_AFTER: Duration = Duration::from_secs(600);

/// Shared job-state polling for the jobs in flight.
pub struct Watcher {
    query: Box<QueryFn>,
    state: Mutex<WatchState>,
    polled: Condvar,
}

#[derive(Clone, Debug, PartialEq)]
enum Seen {
    /// Registered after the last poll started.
    NotYet,
    Status(JobStatus),
    Gone,
}

struct WatchState {
    jobs: BTreeMap<JobId, Seen>,
    /// A thread is running the query (the others wait for its result).
    polling: bool,
    last_poll: Option<Instant>,
    interval: Duration,
    failing_since: Option<Instant>,
    last_error: String,
}

impl Watcher {
    pub fn new(query: Box<QueryFn>) -> Self {
        Watcher {
            query,
            state: Mutex::new(WatchState {
                jobs: BTreeMap::new(),
                polling: false,
                last_poll: None,
                interval: POLL_MIN,
                failing_since: None,
                last_error: String::new(),
            }),
            polled: Condvar::new(),
        }
    }

    /// Blocks until the job has finished or [never starts](JobStatus::never_starts);
    /// its last status, or `None` if it left `squeue` unseen in a final state.
    pub fn wait(&self, id: JobId) -> anyhow::Result<Option<JobStatus>> {
        let mut st = self.state.lock().expect("watcher poisoned");
        st.jobs.insert(id, Seen::NotYet);
        st.interval = POLL_MIN;
        loop {
            match &st.jobs[&id] {
                Seen::Status(s) if s.finished() || s.never_starts() => {
                    let s = s.clone();
                    st.jobs.remove(&id);
                    return Ok(Some(s));
                }
                Seen::Gone => {
                    st.jobs.remove(&id);
                    return Ok(None);
                }
                _ => {}
            }
            // The driver was told to stop: the job is left to run (its
            // journal entry stays, so the next run re-attaches to it).
            if let Some(sig) = crate::engine::interrupt::received() {
                st.jobs.remove(&id);
                anyhow::bail!(
                    "the driver was interrupted by {sig}; slurm job {id} keeps running \
                     (the next run re-attaches to it; `scancel {id}` stops it)"
                );
            }
            if let Some(since) = st.failing_since
                && since.elapsed() > GIVE_UP_AFTER
            {
                st.jobs.remove(&id);
                anyhow::bail!(
                    "cannot query SLURM for {} s (job {id} may still run): {}",
                    GIVE_UP_AFTER.as_secs(),
                    st.last_error
                );
            }
            let due = st
                .last_poll
                .map_or(Duration::ZERO, |t| st.interval.saturating_sub(t.elapsed()));
            if !st.polling && due.is_zero() {
                st = self.poll(st);
            } else {
                let wait = if st.polling { POLL_MAX } else { due };
                st = self
                    .polled
                    .wait_timeout(st, wait)
                    .expect("watcher poisoned")
                    .0;
            }
        }
    }

    /// One query for every watched job, without holding the lock meanwhile.
    fn poll<'a>(
        &'a self,
        mut st: std::sync::MutexGuard<'a, WatchState>,
    ) -> std::sync::MutexGuard<'a, WatchState> {
        st.polling = true;
        let ids: Vec<JobId> = st.jobs.keys().copied().collect();
        drop(st);
        let result = (self.query)(&ids);
        let mut st = self.state.lock().expect("watcher poisoned");
        st.polling = false;
        st.last_poll = Some(Instant::now());
        match result {
            Ok(mut states) => {
                st.failing_since = None;
                let mut changed = false;
                for id in ids {
                    let new = states.remove(&id).map_or(Seen::Gone, Seen::Status);
                    if let Some(old) = st.jobs.get_mut(&id)
                        && *old != new
                    {
                        if let Seen::Status(s) = &new {
                            tracing::debug!("slurm job {id}: {s}");
                        }
                        *old = new;
                        changed = true;
                    }
                }
                st.interval = if changed {
                    POLL_MIN
                } else {
                    st.interval.mul_f64(1.5).min(POLL_MAX)
                };
            }
            Err(e) => {
                tracing::warn!("cannot query job states: {e:#}");
                st.failing_since.get_or_insert_with(Instant::now);
                st.last_error = format!("{e:#}");
            }
        }
        self.polled.notify_all();
        st
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};

    fn status(state: &str) -> JobStatus {
        JobStatus {
            state: state.to_string(),
            reason: "None".to_string(),
        }
    }

    #[test]
    fn sbatch_output_and_squeue_lines_parse() {
        assert_eq!(JobId::parse("1234\n"), Some(JobId(1234)));
        assert_eq!(JobId::parse("77;cluster2"), Some(JobId(77)));
        assert_eq!(JobId::parse("Submitted batch job 5"), None);
        let m = parse_squeue("12|RUNNING|None\n13|PENDING|Resources\n14_2|PENDING|x\n");
        assert_eq!(m.len(), 2, "array job lines are not ours");
        assert_eq!(m[&JobId(13)].reason, "Resources");
        assert!(is_active(m.get(&JobId(12))));
        assert!(!is_active(None));
        assert!(status("OUT_OF_MEMORY").finished());
        assert!(!status("COMPLETING").finished());
        assert!(!status("SOMETHING_NEW").finished());
        let pending = |reason: &str| JobStatus {
            state: "PENDING".into(),
            reason: reason.into(),
        };
        assert!(pending("PartitionConfig").never_starts());
        assert!(pending("QOSMaxCpuPerJobLimit").never_starts());
        assert!(!pending("Resources").never_starts());
        assert!(!pending("ReqNodeNotAvail").never_starts());
    }

    #[test]
    fn many_waiters_share_polls_and_see_final_states() {
        let polls = Arc::new(AtomicUsize::new(0));
        let p = Arc::clone(&polls);
        // Job 1 completes at the third poll, job 2 fails at the second, job 3 is never known.
        let w = Watcher::new(Box::new(move |ids: &[JobId]| {
            let n = p.fetch_add(1, Ordering::SeqCst) + 1;
            Ok(ids
                .iter()
                .filter(|id| id.0 != 3)
                .map(|&id| {
                    let s = match (id.0, n) {
                        (1, n) if n >= 3 => "COMPLETED",
                        (2, n) if n >= 2 => "FAILED",
                        _ => "RUNNING",
                    };
                    (id, status(s))
                })
                .collect())
        }));
        let results: Vec<_> = std::thread::scope(|s| {
            let hs: Vec<_> = [1, 2, 3]
                .map(|i| {
                    let w = &w;
                    s.spawn(move || w.wait(JobId(i)).unwrap())
                })
                .into_iter()
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(results[0], Some(status("COMPLETED")));
        assert_eq!(results[1], Some(status("FAILED")));
        assert_eq!(results[2], None);
        assert!(
            polls.load(Ordering::SeqCst) <= 6,
            "three waiters share polls ({} polls)",
            polls.load(Ordering::SeqCst)
        );
    }
}
