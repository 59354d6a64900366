//! Waiting for a child process with what it cost: wall time, user+sys CPU
//! time and peak RSS from `wait4(2)`, which (unlike `Child::wait`) returns
//! the child's resource usage, its waited-for descendants included.
//! `run_command` records it per command (so COLMAP's steps have their CPU
//! time in the action record), and `benches/full_sequence.rs` measures its
//! `scaredc run` children with it.
//!
//! [`stopped`] tells a command stopped from outside (a signal the data
//! cannot cause, or the run's own interruption) from one that failed: the
//! former is a [`CommandStopped`] error, which no caller may judge as the
//! command's verdict on its input (the COLMAP ladder does not try its next
//! attempt on it).

use std::process::{Child, ExitStatus};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::interrupt::{self, Signal};

/// What one finished child process cost, in integers so records compare
/// exactly (milliseconds, KiB).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChildUsage {
    /// From `started` (given by the caller, just before the spawn) to the reap.
    pub wall_ms: u64,
    /// User plus system CPU time of the child and its waited-for descendants.
    pub cpu_ms: u64,
    /// Peak resident set of the largest single process of the tree (Linux
    /// `ru_maxrss`, as `/usr/bin/time -v` reports it).
    pub peak_rss_kib: u64,
}

impl ChildUsage {
    pub fn wall_s(&self) -> f64 {
        self.wall_ms as f64 / 1e3
    }

    pub fn cpu_s(&self) -> f64 {
        self.cpu_ms as f64 / 1e3
    }

    pub fn peak_rss_mb(&self) -> f64 {
        self.peak_rss_kib as f64 / 1024.0
    }
}

/// Reaps `child` with `wait4` and returns its exit status and usage. The
/// `Child` is consumed: it must not be waited for again.
pub fn wait_measured(child: Child, started: Instant) -> std::io::Result<(ExitStatus, ChildUsage)> {
    use std::os::unix::process::ExitStatusExt;
    let pid = child.id() as libc::pid_t;
    let mut status: libc::c_int = 0;
    // SAFETY: a zeroed rusage is a valid out-parameter for wait4.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: waits for our own child, whose pid we hold and which no
        // one else reaps (the `Child` is consumed here).
        let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
        if r == pid {
            break;
        }
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(err);
        }
    }
    // Reaped above; dropping a `Child` neither waits nor kills.
    drop(child);
    let ms = |t: libc::timeval| t.tv_sec as u64 * 1000 + t.tv_usec as u64 / 1000;
    let usage = ChildUsage {
        wall_ms: started.elapsed().as_millis() as u64,
        cpu_ms: ms(ru.ru_utime) + ms(ru.ru_stime),
        // ru_maxrss is in KiB on Linux.
        peak_rss_kib: ru.ru_maxrss.max(0) as u64,
    };
    Ok((ExitStatus::from_raw(status), usage))
}

/// A command that did not fail on its input but was stopped from outside:
/// killed by SIGKILL (the out-of-memory killer, a job's memory limit),
/// SIGTERM, SIGINT, SIGHUP, SIGQUIT, SIGXCPU or SIGXFSZ, or stopped because
/// this process was interrupted. Nothing of its task is committed; the task
/// reruns next time.
#[derive(Debug, thiserror::Error)]
pub enum CommandStopped {
    #[error("{program} was not started: the run was interrupted by {signal}")]
    NotStarted { program: String, signal: Signal },
    #[error("{program} {how}: {why} (log {log}):\n{tail}")]
    Stopped {
        program: String,
        /// `was killed by SIGKILL (signal 9)`, `exited with status 255`.
        how: String,
        why: String,
        log: String,
        tail: String,
    },
}

/// Signals that come from outside the command, never from its input.
const FROM_OUTSIDE: [i32; 7] = [
    libc::SIGKILL,
    libc::SIGTERM,
    libc::SIGINT,
    libc::SIGHUP,
    libc::SIGQUIT,
    libc::SIGXCPU,
    libc::SIGXFSZ,
];

/// How a failed command ended, in words: `exited with status 3` or `was
/// killed by SIGSEGV (signal 11)`.
pub fn how_it_ended(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => format!("was killed by {} (signal {s})", interrupt::signal_name(s)),
        (None, None) => "ended abnormally".to_string(),
    }
}

/// The error of a command that ended with `status` (not a success), if it
/// was stopped from outside rather than failing; `log` and `tail` as the
/// failure message gives them.
pub fn stopped(program: &str, status: ExitStatus, log: &str, tail: &str) -> Option<CommandStopped> {
    use std::os::unix::process::ExitStatusExt;
    let why = if let Some(sig) = interrupt::received() {
        format!("the run was interrupted by {sig}")
    } else {
        match status.signal() {
            Some(libc::SIGKILL) => "killed from outside, as the out-of-memory killer or a job's memory limit does; the task reruns next time".to_string(),
            Some(libc::SIGXFSZ) => "the file size limit (ulimit -f) was reached".to_string(),
            Some(s) if FROM_OUTSIDE.contains(&s) => "a signal from outside the command; the task reruns next time".to_string(),
            _ => return None,
        }
    };
    Some(CommandStopped::Stopped {
        program: program.to_string(),
        how: how_it_ended(status),
        why,
        log: log.to_string(),
        tail: tail.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    #[test]
    fn a_busy_child_reports_its_cpu_time_and_exit_code() {
        // About 0.3 s of CPU in the child (a shell loop), then exit 3.
        let started = Instant::now();
        let child = Command::new("sh")
            .args([
                "-c",
                "i=0; while [ $i -lt 200000 ]; do i=$((i+1)); done; exit 3",
            ])
            .spawn()
            .unwrap();
        let (status, usage) = wait_measured(child, started).unwrap();
        assert_eq!(status.code(), Some(3));
        assert!(usage.cpu_s() > 0.01, "{usage:?}");
        assert!(usage.wall_s() >= usage.cpu_s() * 0.5, "{usage:?}");
        assert!(usage.peak_rss_mb() > 0.1, "{usage:?}");
    }

    #[test]
    fn a_child_killed_by_sigkill_is_stopped_not_failed() {
        let child = Command::new("sh")
            .args(["-c", "kill -9 $$"])
            .spawn()
            .unwrap();
        let (status, _) = wait_measured(child, Instant::now()).unwrap();
        assert_eq!(how_it_ended(status), "was killed by SIGKILL (signal 9)");
        let e = stopped("colmap", status, "logs/x.log", "tail")
            .unwrap()
            .to_string();
        assert!(e.starts_with("colmap was killed by SIGKILL (signal 9): killed from outside, as the out-of-memory killer"), "{e}");
        let child = Command::new("sh")
            .args(["-c", "kill -SEGV $$"])
            .spawn()
            .unwrap();
        let (status, _) = wait_measured(child, Instant::now()).unwrap();
        assert!(
            stopped("colmap", status, "l", "t").is_none(),
            "a crash is a failure"
        );
        let child = Command::new("sh").args(["-c", "exit 3"]).spawn().unwrap();
        let (status, _) = wait_measured(child, Instant::now()).unwrap();
        assert!(stopped("colmap", status, "l", "t").is_none());
        assert_eq!(how_it_ended(status), "exited with status 3");
    }

    #[test]
    fn a_sleeping_child_costs_wall_time_but_almost_no_cpu() {
        let started = Instant::now();
        let child = Command::new("sleep").arg("0.3").spawn().unwrap();
        let (status, usage) = wait_measured(child, started).unwrap();
        assert!(status.success());
        assert!(usage.wall_s() >= 0.29, "{usage:?}");
        assert!(usage.cpu_s() < 0.2, "{usage:?}");
    }
}
