//! An exclusive lock on a directory (the cache and the out tree), held by a
//! run for its whole duration.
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
                    f.write_all(me.as_bytes())
                        .with_context(|| format!("cannot write lock {}", path.display()))?;
                    return Ok(DirLock {
                        path: path.to_path_buf(),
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
