//! The run-wide locks: an exclusive lock on a directory ([`DirLock`]: the
//! out tree a run writes, the cache `gc` and `clean` prune), and a run's
//! shared hold on a cache ([`SharedLock`]), so that several runs (several
//! users of a group, several out trees) use one cache at once while each
//! task is locked on its own (`task_lock`).
//!
//! The lock is a file created with `O_EXCL` holding `pid host`. A second run
//! is refused with a message naming the holder. A lock whose pid is gone on
//! this host is stale (its run was killed) and is broken automatically. (A pid
//! reused by an unrelated process keeps the lock until that process exits;
//! the message says which pid to check.)

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::util::hostname;

/// Removes the lock file when dropped.
#[derive(Debug)]
pub struct DirLock {
    path: PathBuf,
    /// Removed by a forced exit after a signal too (`interrupt`).
    _leftover: super::interrupt::Leftover,
}

impl DirLock {
    pub fn acquire(path: &Path) -> anyhow::Result<DirLock> {
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("cannot create {}", parent.display()))?;
        }
        let me = format!("{} {}\n", std::process::id(), hostname());
        // A few attempts: between seeing a stale lock and removing it,
        // another run may have broken and taken it.
        for _ in 0..5 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(path)
            {
                Ok(mut f) => {
                    // An empty lock left by a failed write (a full disk)
                    // would refuse every later run: remove it.
                    if let Err(e) = f.write_all(me.as_bytes()) {
                        let _ = std::fs::remove_file(path);
                        return Err(e)
                            .with_context(|| format!("cannot write lock {}", path.display()));
                    }
                    return Ok(DirLock {
                        path: path.to_path_buf(),
                        _leftover: super::interrupt::remove_on_forced_exit(path.to_path_buf()),
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(path).unwrap_or_default();
                    let mut parts = text.split_whitespace();
                    let pid: Option<i32> = parts.next().and_then(|p| p.parse().ok());
                    let host = parts.next().unwrap_or("");
                    match pid {
                        Some(pid) if host == hostname() && !pid_alive(pid) => {
                            tracing::warn!(
                                "breaking stale lock {} of dead process {pid}",
                                path.display()
                            );
                            let _ = std::fs::remove_file(path);
                        }
                        Some(pid) => anyhow::bail!(
                            "another scaredc run (pid {pid} on {host}) holds the lock {}; wait for it to finish",
                            path.display()
                        ),
                        // Being written by a run that just created it.
                        None => std::thread::sleep(std::time::Duration::from_millis(50)),
                    }
                }
                Err(e) => {
                    return Err(e)
                        .with_context(|| format!("cannot create lock {}", path.display()));
                }
            }
        }
        anyhow::bail!(
            "cannot take the lock {}: it keeps changing hands",
            path.display()
        )
    }
}

/// Where runs register their shared hold on a cache (`cache/runs/`).
pub fn runs_dir(cache_root: &Path) -> PathBuf {
    cache_root.join("runs")
}

/// `pid host` of a lock or registration file, if it parses.
fn holder(path: &Path) -> Option<(i32, String)> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut parts = text.split_whitespace();
    let pid = parts.next()?.parse().ok()?;
    Some((pid, parts.next().unwrap_or("").to_string()))
}

/// Whether the holder in `path` is gone: a dead pid on this host. A file
/// that does not parse is being written (or was left by a full disk) and
/// counts as live; one from another host cannot be checked and counts as live.
fn holder_is_gone(path: &Path) -> bool {
    holder(path).is_some_and(|(pid, host)| host == hostname() && !pid_alive(pid))
}

impl DirLock {
    /// The exclusive lock of a cache (`gc`, `clean`): taken only while no
    /// run holds the cache ([`SharedLock`]); a registration of a dead run on
    /// this host is removed.
    pub fn acquire_cache(cache_root: &Path) -> anyhow::Result<DirLock> {
        let lock = DirLock::acquire(&cache_root.join("lock"))?;
        // The lock is taken first, then the runs are looked at; a run
        // registers first, then looks at the lock: one of the two sees the
        // other.
        for e in std::fs::read_dir(runs_dir(cache_root))
            .into_iter()
            .flatten()
            .flatten()
        {
            let p = e.path();
            if holder_is_gone(&p) {
                tracing::warn!("removing the registration {} of a dead run", p.display());
                let _ = std::fs::remove_file(&p);
                continue;
            }
            let who = holder(&p).map_or("a run".to_string(), |(pid, host)| {
                format!("pid {pid} on {host}")
            });
            anyhow::bail!(
                "a scaredc run ({who}) is using the cache {} ({}); wait for it to finish",
                cache_root.display(),
                p.display()
            );
        }
        Ok(lock)
    }
}

/// A run's shared hold on a cache: the file `cache/runs/HOST.PID` (holding
/// `pid host`), removed when dropped. Any number of runs may hold a cache
/// at once; none while `gc` or `clean` holds its exclusive lock
/// ([`DirLock::acquire_cache`]), and those wait for no run.
#[derive(Debug)]
pub struct SharedLock {
    path: PathBuf,
    _leftover: super::interrupt::Leftover,
}

impl SharedLock {
    pub fn acquire(cache_root: &Path) -> anyhow::Result<SharedLock> {
        let dir = runs_dir(cache_root);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        let path = dir.join(format!("{}.{}", hostname(), std::process::id()));
        crate::util::write_atomic(
            &path,
            format!("{} {}\n", std::process::id(), hostname()).as_bytes(),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
        let me = SharedLock {
            _leftover: super::interrupt::remove_on_forced_exit(path.clone()),
            path,
        };
        // Registrations of runs killed on this host are garbage.
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            if e.path() != me.path && holder_is_gone(&e.path()) {
                let _ = std::fs::remove_file(e.path());
            }
        }
        let lock = cache_root.join("lock");
        if lock.exists() {
            if holder_is_gone(&lock) {
                tracing::warn!("breaking stale lock {} of a dead process", lock.display());
                let _ = std::fs::remove_file(&lock);
            } else {
                let who = holder(&lock).map_or("gc or clean".to_string(), |(pid, host)| {
                    format!("pid {pid} on {host}")
                });
                anyhow::bail!(
                    "another scaredc command ({who}: gc or clean) holds the lock {}; wait for it to finish",
                    lock.display()
                );
            }
        }
        Ok(me)
    }
}

impl Drop for SharedLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether a process with this pid exists on this host.
pub(crate) fn pid_alive(pid: i32) -> bool {
    // SAFETY: kill with signal 0 only checks whether the process exists.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_held_lock_is_refused_and_released_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("lock");
        let l = DirLock::acquire(&p).unwrap();
        let e = DirLock::acquire(&p).unwrap_err().to_string();
        assert!(e.contains("another scaredc run"), "{e}");
        drop(l);
        assert!(DirLock::acquire(&p).is_ok());
    }

    #[test]
    fn runs_share_a_cache_and_gc_waits_for_none_of_them() {
        let dir = tempfile::tempdir().unwrap();
        let cache = dir.path();
        let a = SharedLock::acquire(cache).unwrap();
        let b = SharedLock::acquire(cache);
        assert!(b.is_ok(), "two holds of one process share the file: {b:?}");
        let e = DirLock::acquire_cache(cache).unwrap_err().to_string();
        assert!(e.contains("is using the cache"), "{e}");
        assert!(!cache.join("lock").exists(), "the refused gc left its lock");
        drop((a, b));
        let gc = DirLock::acquire_cache(cache).unwrap();
        let e = SharedLock::acquire(cache).unwrap_err().to_string();
        assert!(
            e.contains("gc or clean") && e.contains("holds the lock"),
            "{e}"
        );
        assert_eq!(std::fs::read_dir(runs_dir(cache)).unwrap().count(), 0);
        drop(gc);
        // A dead run's registration does not stop gc.
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        std::fs::write(
            runs_dir(cache).join("x"),
            format!("{dead} {}\n", hostname()),
        )
        .unwrap();
        assert!(DirLock::acquire_cache(cache).is_ok());
    }

    #[test]
    fn a_lock_of_a_dead_pid_is_broken() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("lock");
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        std::fs::write(&p, format!("{dead} {}\n", hostname())).unwrap();
        assert!(DirLock::acquire(&p).is_ok());
    }
}
