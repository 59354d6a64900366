//! Stopping a run cleanly on SIGTERM, SIGINT or SIGHUP (SLURM's time limit
//! and `scancel`, a pre-emption, Ctrl-C, a lost ssh session).
//!
//! [`install`] (by `run` and `exec-task`) replaces the default disposition,
//! which ended the process at once: children (COLMAP, ffmpeg) ran on as
//! orphans, the run lock stayed behind and the COLMAP workspace with its
//! images and database stayed in the temp folder. Now:
//!
//! 1. the handler only records the signal and writes one byte to a pipe
//!    (all a handler may safely do);
//! 2. a watcher thread reading that pipe sends SIGTERM to the process group
//!    of every registered child ([`Children`]: each runs in a group of its
//!    own, so a shell's children are reached too), and SIGKILL to those
//!    still there after [`CHILD_GRACE`];
//! 3. the walk starts nothing new ([`received`]), the tasks whose children
//!    were stopped fail as *interrupted* (nothing committed, no failure
//!    marker), their scratch dirs and staging dirs are removed as they
//!    unwind, the locks are released by their owners' `Drop`, and the
//!    command exits with 128 + the signal, naming what was interrupted;
//! 4. if the process is still there after [`FORCE_AFTER`] (a long in-process
//!    computation that runs no child), or at a second signal, the watcher
//!    removes the registered lock files and scratch dirs
//!    ([`remove_on_forced_exit`]) and ends the process. What is half-done
//!    then is exactly what a `kill -9` leaves: nothing that looks complete.
//!
//! Children also get `PR_SET_PDEATHSIG` (SIGKILL): if the driver itself is
//! killed with SIGKILL, which no handler sees, its direct children die with
//! it instead of running on.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicI32, AtomicU64, Ordering};
use std::time::Duration;

/// The first signal received (0: none).
static SIGNAL: AtomicI32 = AtomicI32::new(0);
/// The write end of the watcher's pipe (-1: not installed).
static PIPE: AtomicI32 = AtomicI32::new(-1);
/// Process groups of the running children.
static CHILDREN: Mutex<BTreeMap<u64, i32>> = Mutex::new(BTreeMap::new());
/// Paths removed on a forced exit (lock files, scratch dirs).
static LEFTOVERS: Mutex<BTreeMap<u64, PathBuf>> = Mutex::new(BTreeMap::new());
static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// How long children get between SIGTERM and SIGKILL.
pub const CHILD_GRACE: Duration = Duration::from_secs(2);
/// How long after the first signal the process ends even if a task is still
/// busy (SLURM's default `KillWait` is 30 s, after which it sends SIGKILL).
pub const FORCE_AFTER: Duration = Duration::from_secs(10);

/// A signal that stopped the run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Signal(pub i32);

impl Signal {
    pub fn name(self) -> &'static str {
        signal_name(self.0)
    }

    /// The shell's exit status for a process ended by this signal.
    pub fn exit_code(self) -> u8 {
        (128 + self.0).clamp(0, 255) as u8
    }
}

impl std::fmt::Display for Signal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The conventional name of a signal number (`SIGKILL`), `signal N` for others.
pub fn signal_name(sig: i32) -> &'static str {
    match sig {
        libc::SIGHUP => "SIGHUP",
        libc::SIGINT => "SIGINT",
        libc::SIGQUIT => "SIGQUIT",
        libc::SIGILL => "SIGILL",
        libc::SIGABRT => "SIGABRT",
        libc::SIGBUS => "SIGBUS",
        libc::SIGFPE => "SIGFPE",
        libc::SIGKILL => "SIGKILL",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGPIPE => "SIGPIPE",
        libc::SIGTERM => "SIGTERM",
        libc::SIGXCPU => "SIGXCPU",
        libc::SIGXFSZ => "SIGXFSZ",
        _ => "another signal",
    }
}

/// The signal that interrupted this process, if one did.
pub fn received() -> Option<Signal> {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(Signal(s)),
    }
}

extern "C" fn on_signal(sig: libc::c_int) {
    let _ = SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
    let fd = PIPE.load(Ordering::SeqCst);
    if fd >= 0 {
        let b = sig as u8;
        // SAFETY: write(2) is async-signal-safe; one byte from a valid buffer.
        unsafe { libc::write(fd, (&b as *const u8).cast(), 1) };
    }
}

/// Installs the handlers and the watcher thread (once; later calls do nothing).
pub fn install() -> std::io::Result<()> {
    if PIPE.load(Ordering::SeqCst) >= 0 {
        return Ok(());
    }
    let mut fds = [0 as libc::c_int; 2];
    // SAFETY: pipe2 fills the two-element array on success.
    if unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    PIPE.store(fds[1], Ordering::SeqCst);
    let read_fd = fds[0];
    std::thread::Builder::new()
        .name("scaredc-signals".into())
        .spawn(move || watch(read_fd))?;
    // A file size limit (`ulimit -f`) is a full disk by another name: with
    // SIGXFSZ ignored, the write fails with EFBIG and the error says so
    // (`util::storage_full_hint`), instead of the process being killed with
    // a core dump and no word. Children inherit the ignored disposition.
    // SAFETY: setting a standard signal to SIG_IGN.
    unsafe { libc::signal(libc::SIGXFSZ, libc::SIG_IGN) };
    for sig in [libc::SIGTERM, libc::SIGINT, libc::SIGHUP] {
        // SAFETY: a zeroed sigaction with a plain handler and SA_RESTART is
        // valid; the handler only touches atomics and write(2).
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            if libc::sigaction(sig, &sa, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
    }
    Ok(())
}

/// The watcher: stops the children at the first signal, ends the process
/// at the second or after [`FORCE_AFTER`].
fn watch(fd: libc::c_int) {
    let mut seen = 0;
    loop {
        let mut b = 0u8;
        // SAFETY: reads one byte into a valid buffer from our own pipe.
        let n = unsafe { libc::read(fd, (&mut b as *mut u8).cast(), 1) };
        if n <= 0 {
            if n < 0 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
                continue;
            }
            return;
        }
        seen += 1;
        let sig = received().unwrap_or(Signal(b as i32));
        if seen > 1 {
            forced_exit(sig, "a second signal");
        }
        eprintln!("scaredc: {sig} received: stopping the running commands; nothing new starts");
        signal_children(libc::SIGTERM);
        std::thread::spawn(move || {
            std::thread::sleep(CHILD_GRACE);
            signal_children(libc::SIGKILL);
            std::thread::sleep(FORCE_AFTER.saturating_sub(CHILD_GRACE));
            forced_exit(sig, "a task still busy");
        });
    }
}

fn signal_children(sig: i32) {
    let groups: Vec<i32> = lock(&CHILDREN).values().copied().collect();
    for g in groups {
        // SAFETY: signals a process group we created for our own child.
        unsafe { libc::kill(-g, sig) };
    }
}

/// Removes what no `Drop` will remove now, and ends the process.
fn forced_exit(sig: Signal, why: &str) -> ! {
    signal_children(libc::SIGKILL);
    let paths: Vec<PathBuf> = lock(&LEFTOVERS).values().cloned().collect();
    for p in &paths {
        if p.is_dir() {
            let _ = std::fs::remove_dir_all(p);
        } else {
            let _ = std::fs::remove_file(p);
        }
    }
    eprintln!(
        "scaredc: {sig}: exiting now ({why}); unfinished tasks rerun next time, nothing half-written was committed"
    );
    // SAFETY: ends the process without running destructors of other threads
    // (which hold what was removed above); stdio is unbuffered here.
    unsafe { libc::_exit(sig.exit_code() as i32) }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A path removed if the process is ended by [`forced_exit`]; forgotten
/// when dropped (its owner removes it then).
#[derive(Debug)]
pub struct Leftover(u64);

/// Registers `path` (a lock file or a scratch dir) for removal on a forced exit.
pub fn remove_on_forced_exit(path: PathBuf) -> Leftover {
    let id = NEXT_ID.fetch_add(1, Ordering::SeqCst);
    lock(&LEFTOVERS).insert(id, path);
    Leftover(id)
}

impl Drop for Leftover {
    fn drop(&mut self) {
        lock(&LEFTOVERS).remove(&self.0);
    }
}

/// A running child, registered so that a signal to this process reaches it.
#[derive(Debug)]
pub struct Children(u64);

impl Children {
    /// Registers `child` (spawned by [`prepare_child`], in its own process
    /// group). If a signal arrived meanwhile, the child is stopped at once:
    /// the watcher may have signalled the groups before this one was listed.
    pub fn register(child: &std::process::Child) -> Children {
        let id = NEXT_ID.fetch_add(1, Ordering::SeqCst);
        let pid = child.id() as i32;
        lock(&CHILDREN).insert(id, pid);
        if received().is_some() {
            // SAFETY: signals the process group of our own child.
            unsafe { libc::kill(-pid, libc::SIGTERM) };
        }
        Children(id)
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        lock(&CHILDREN).remove(&self.0);
    }
}

/// Makes `cmd` start in a process group of its own (so the whole tree of a
/// shell command can be signalled) that dies with the thread that started
/// it if this process is killed outright.
pub fn prepare_child(cmd: &mut std::process::Command) {
    use std::os::unix::process::CommandExt;
    // SAFETY: the closure calls only async-signal-safe functions (prctl,
    // getppid) between fork and exec.
    let parent = std::process::id() as libc::pid_t;
    unsafe {
        cmd.process_group(0).pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent died before the prctl: nobody will reap us.
            if libc::getppid() != parent {
                return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
            }
            Ok(())
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signal_names_and_exit_codes_are_the_shells() {
        assert_eq!(Signal(libc::SIGTERM).name(), "SIGTERM");
        assert_eq!(Signal(libc::SIGTERM).exit_code(), 143);
        assert_eq!(Signal(libc::SIGINT).exit_code(), 130);
        assert_eq!(signal_name(libc::SIGKILL), "SIGKILL");
    }

    #[test]
    fn a_prepared_child_runs_in_a_group_of_its_own() {
        let mut cmd = std::process::Command::new("sh");
        cmd.args(["-c", "cut -d' ' -f5 /proc/$$/stat"]);
        prepare_child(&mut cmd);
        let child = cmd.stdout(std::process::Stdio::piped()).spawn().unwrap();
        let pid = child.id();
        let out = child.wait_with_output().unwrap();
        let pgid: u32 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
        assert_eq!(pgid, pid, "the child leads its own process group");
    }
}
