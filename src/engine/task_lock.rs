//! Per-task locks in the shared cache, so that a task never runs twice at
//! once, whichever nodes its executions land on: `cache/locks/<task>.lock`,
//! created with `O_EXCL` (atomic on local filesystems and on NFSv3+), holding
//! the holder's SLURM job id (if any), host and pid.
//!
//! A held lock is waited for while its holder lives and broken once it is
//! dead. Liveness of a holder inside a SLURM job is asked of SLURM (the job
//! is pending or running in `squeue`), since its pid means nothing on
//! another node; a holder outside SLURM is checked by pid on its own host;
//! a holder outside SLURM on another host cannot be checked, and is refused
//! with the lock's path.
//!
//! Breaking is remove-then-create, as for `engine::dir_lock::DirLock`: two
//! executions breaking the same stale lock at the same moment could both
//! proceed. The driver's journal makes that case (two live jobs for one
//! task, one of them unjournaled) rare to begin with. A holder removes its
//! lock only while the file still holds what it wrote, so a holder whose
//! lock was broken while it was still ending leaves the new holder's alone.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::cache::Cache;
use super::dir_lock::pid_alive;
use super::slurm::queue::{self, JobId};
use super::task::TaskId;
use crate::util::hostname;

/// Who holds a task lock.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
struct Holder {
    job: Option<JobId>,
    host: String,
    pid: u32,
}

impl Holder {
    fn me() -> Holder {
        Holder {
            job: std::env::var("SLURM_JOB_ID")
                .ok()
                .and_then(|j| JobId::parse(&j)),
            host: hostname(),
            pid: std::process::id(),
        }
    }
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.job {
            Some(j) => write!(f, "slurm job {j} (pid {} on {})", self.pid, self.host),
            None => write!(f, "pid {} on {}", self.pid, self.host),
        }
    }
}

enum Liveness {
    Alive,
    Dead,
    Unknown,
}

/// A lock file that holders older than this and still unreadable are
/// assumed to have died between creating and writing it.
const UNREADABLE_GRACE: Duration = Duration::from_secs(10);
/// How often a waiting execution looks at the holder again.
const RECHECK: Duration = Duration::from_secs(1);

/// Removes the lock file when dropped, if it is still this holder's.
#[derive(Debug)]
pub struct TaskLock {
    path: PathBuf,
    /// What this holder wrote: the lock is removed only while it still says
    /// that ([`Drop`]).
    written: String,
    /// Removed by a forced exit after a signal too (`interrupt`).
    _leftover: super::interrupt::Leftover,
}

impl TaskLock {
    /// Takes the lock of `task`, waiting while a live execution holds it.
    pub fn acquire(cache: &Cache, task: &TaskId) -> anyhow::Result<TaskLock> {
        let path = cache.task_lock_path(task);
        let me = Holder::me();
        let mut waited_for: Option<Holder> = None;
        loop {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    // An empty lock (a full disk) would hold up the next
                    // execution until it is judged stale: remove it.
                    let holder = serde_json::to_string(&me).expect("holder serialises");
                    if let Err(e) = f.write_all(holder.as_bytes()) {
                        let _ = std::fs::remove_file(&path);
                        return Err(e)
                            .with_context(|| format!("cannot write lock {}", path.display()));
                    }
                    let _leftover = super::interrupt::remove_on_forced_exit(path.clone());
                    return Ok(TaskLock {
                        path,
                        written: holder,
                        _leftover,
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("cannot create lock {}", path.display()));
                }
            }
            let text = match std::fs::read_to_string(&path) {
                Ok(t) => t,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
                Err(e) => {
                    return Err(e).with_context(|| format!("cannot read lock {}", path.display()));
                }
            };
            let Ok(holder) = serde_json::from_str::<Holder>(&text) else {
                if age(&path).is_some_and(|a| a > UNREADABLE_GRACE) {
                    tracing::warn!("breaking unreadable task lock {}", path.display());
                    break_if_unchanged(&path, &text);
                } else {
                    // Being written by the execution that just created it.
                    std::thread::sleep(Duration::from_millis(50));
                }
                continue;
            };
            match liveness(&holder, &me).with_context(|| {
                format!(
                    "cannot tell whether {holder}, which holds {}, is still running",
                    path.display()
                )
            })? {
                Liveness::Dead => {
                    tracing::warn!("breaking stale lock of task {task} held by {holder}");
                    break_if_unchanged(&path, &text);
                }
                Liveness::Alive => {
                    if waited_for.as_ref() != Some(&holder) {
                        tracing::warn!("task {task} is running as {holder}; waiting for it");
                        waited_for = Some(holder);
                    }
                    std::thread::sleep(RECHECK);
                }
                Liveness::Unknown => anyhow::bail!(
                    "task {task} is locked by {holder}, outside SLURM on another host; \
                     if that process is gone, remove {}",
                    path.display()
                ),
            }
        }
    }
}

impl Drop for TaskLock {
    /// Removes the lock unless it changed hands: a holder judged dead while
    /// still ending (a SLURM job after `scancel`: `squeue` no longer lists
    /// it, its processes are still stopping) may find its lock broken and
    /// taken by the next execution, and removing that one would let a third
    /// run beside it.
    fn drop(&mut self) {
        break_if_unchanged(&self.path, &self.written);
    }
}

fn liveness(holder: &Holder, me: &Holder) -> anyhow::Result<Liveness> {
    let pid_alive_here =
        || holder.host == me.host && i32::try_from(holder.pid).is_ok_and(pid_alive);
    if let Some(job) = holder.job {
        // Our own job: another process of it on this host (a local run
        // inside an allocation), or an earlier run of this very job before
        // SLURM requeued it (elsewhere, or with its processes gone).
        if me.job == Some(job) {
            return Ok(if pid_alive_here() {
                Liveness::Alive
            } else {
                Liveness::Dead
            });
        }
        let states = queue::squeue(&[job])?;
        return Ok(if queue::is_active(states.get(&job)) {
            Liveness::Alive
        } else {
            Liveness::Dead
        });
    }
    if holder.host != me.host {
        return Ok(Liveness::Unknown);
    }
    Ok(if pid_alive_here() {
        Liveness::Alive
    } else {
        Liveness::Dead
    })
}

fn age(path: &Path) -> Option<Duration> {
    std::fs::metadata(path)
        .ok()?
        .modified()
        .ok()?
        .elapsed()
        .ok()
}

/// Removes a stale lock unless it changed hands since it was read.
fn break_if_unchanged(path: &Path, seen: &str) {
    if std::fs::read_to_string(path).is_ok_and(|now| now == seen) {
        let _ = std::fs::remove_file(path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_holder(cache: &Cache, task: &TaskId, h: &Holder) {
        std::fs::write(cache.task_lock_path(task), serde_json::to_vec(h).unwrap()).unwrap();
    }

    #[test]
    fn a_lock_is_released_on_drop_and_a_dead_local_holder_is_broken() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let task = TaskId("a/dataset_1/keyframe_1".into());
        let l = TaskLock::acquire(&cache, &task).unwrap();
        assert!(cache.task_lock_path(&task).exists());
        drop(l);
        assert!(!cache.task_lock_path(&task).exists());

        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        write_holder(
            &cache,
            &task,
            &Holder {
                job: None,
                host: hostname(),
                pid: dead,
            },
        );
        let _l = TaskLock::acquire(&cache, &task).unwrap();
    }

    #[test]
    fn a_lock_that_changed_hands_is_left_to_its_new_holder_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let task = TaskId("a".into());
        let l = TaskLock::acquire(&cache, &task).unwrap();
        // Broken and taken while this holder was ending.
        let next = Holder {
            job: Some(JobId::parse("4242").unwrap()),
            host: hostname(),
            pid: 1,
        };
        std::fs::remove_file(cache.task_lock_path(&task)).unwrap();
        write_holder(&cache, &task, &next);
        drop(l);
        let text = std::fs::read_to_string(cache.task_lock_path(&task)).unwrap();
        assert_eq!(serde_json::from_str::<Holder>(&text).unwrap(), next);
    }

    #[test]
    fn a_holder_on_another_host_outside_slurm_is_refused_naming_the_lock() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let task = TaskId("a".into());
        write_holder(
            &cache,
            &task,
            &Holder {
                job: None,
                host: "elsewhere-node".into(),
                pid: 1,
            },
        );
        let e = TaskLock::acquire(&cache, &task).unwrap_err().to_string();
        assert!(e.contains("elsewhere-node") && e.contains("a.lock"), "{e}");
    }

    #[test]
    fn a_lock_held_by_a_live_process_is_waited_for() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let task = TaskId("a".into());
        let mut child = std::process::Command::new("sleep")
            .arg("1.5")
            .spawn()
            .unwrap();
        write_holder(
            &cache,
            &task,
            &Holder {
                job: None,
                host: hostname(),
                pid: child.id(),
            },
        );
        let reaper = std::thread::spawn(move || child.wait().unwrap());
        let start = std::time::Instant::now();
        let _l = TaskLock::acquire(&cache, &task).unwrap();
        assert!(
            start.elapsed() >= Duration::from_millis(1400),
            "acquired while the holder lived"
        );
        reaper.join().unwrap();
    }
}
