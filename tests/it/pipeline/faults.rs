//! Faults a cluster run meets, through the real binary with real ffmpeg and
//! COLMAP: a COLMAP child killed with SIGKILL (as the OOM killer does), and
//! SIGTERM to the driver mid-mapper (SLURM's time limit,
//! `scancel`). Each ends with a rerun that completes and a clean `verify`;
//! nothing of the stopped task is committed or looks complete. (SIGINT,
//! Ctrl-C, takes the same path: `engine::faults` sends it to a run of shell
//! commands.)
//!
//! One project, three runs (the dataset, its frames and the second
//! sequence's COLMAP are made once), to keep the suite's time.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use crate::support::{self, Project, Run, wait_for};

/// frames and colmap only: the faults hit COLMAP, later stages add nothing.
const PIPELINE: &str = r#"
[pipeline]
dataset = "synthetic/dataset"

[stages.frames]
kind = "frames"

[stages.colmap]
kind = "colmap"
after = ["frames"]
threads = 1
[stages.colmap.params]
refine_focal = false
refine_principal_point = false
min_registered = 4
"#;

const SEQ1: &str = "colmap/dataset_1/keyframe_1";
const SEQ2: &str = "colmap/dataset_2/keyframe_1";

/// The pids of `parent`'s children running `colmap STEP`.
fn colmap_children(parent: u32, step: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        // pid (comm) state ppid ...: comm may hold spaces, so split after ')'.
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        let cmdline = std::fs::read(e.path().join("cmdline")).unwrap_or_default();
        let args: Vec<&[u8]> = cmdline.split(|&b| b == 0).collect();
        if ppid == Some(parent)
            && args.first().is_some_and(|a| a.ends_with(b"colmap"))
            && args.get(1) == Some(&step.as_bytes())
        {
            pids.push(pid);
        }
    }
    pids
}

/// Whether `pid` is still a live process (not gone, not a zombie).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(')')
            .is_some_and(|(_, r)| !r.trim_start().starts_with('Z'))
    })
}

/// The COLMAP scratch workspaces in `tmp` (the driver's TMPDIR).
fn workspaces(tmp: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(tmp)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with("scaredc-colmap-"))
        })
        .collect()
}

/// `run --json` started in the background with TMPDIR=`tmp`.
fn start_run(p: &Project, tmp: &Path) -> Child {
    p.cmd(&["run", "--json", "-j", "1"])
        .env("TMPDIR", tmp)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits for `child` (hang guard 60 s) and returns its exit code, the
/// parsed summary and its stderr.
fn finish(mut child: Child) -> (Option<i32>, Run, String) {
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "the run hangs");
        std::thread::sleep(Duration::from_millis(20));
    };
    let (mut out, mut err) = (String::new(), String::new());
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    let run = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}\n{err}"));
    (status.code(), Run(run), err)
}

/// The task ids with an action record in the cache.
fn committed(p: &Project) -> Vec<String> {
    let cache = scaredc::engine::cache::Cache::open(&p.path("cache")).unwrap();
    let mut ids: Vec<String> = (cache.list_actions().unwrap().iter())
        .filter_map(|k| cache.read_action(k).unwrap())
        .map(|r| r.key.task.to_string())
        .collect();
    ids.sort();
    ids
}

/// Every file below `dir` whose name marks an unfinished write or lock.
fn leftovers(dir: &Path) -> Vec<String> {
    let mut found: Vec<String> = support::files_below(dir)
        .into_iter()
        .filter(|f| {
            let name = f.file_name().unwrap().to_string_lossy();
            name.contains(".tmp.") || name == "lock" || name.ends_with(".lock")
        })
        .map(|f| f.display().to_string())
        .collect();
    found.sort();
    found
}

fn staging_log(p: &Project, step: &str) -> PathBuf {
    p.path(&format!(
        "cache/tmp/colmap+sdataset_1+skeyframe_1/logs/colmap/dataset_1/keyframe_1/attempt_0/{step}.log"
    ))
}

/// Sends `sig` to the driver once sequence 1's mapper runs; checks what the
/// interrupted run left.
fn interrupt_mid_mapper(p: &Project, tmp: &Path, sig: i32, name: &str) {
    // The failure marker of the earlier SIGKILL stays as it was: an
    // interruption is no failure and writes none.
    let marker = p.path("out/.scaredc/failed/colmap+sdataset_1+skeyframe_1.json");
    let marker_before = std::fs::read(&marker).ok();
    let child = start_run(p, tmp);
    let driver = child.id();
    wait_for("sequence 1's mapper", || {
        !colmap_children(driver, "mapper").is_empty()
    });
    let mappers = colmap_children(driver, "mapper");
    assert_eq!(workspaces(tmp).len(), 1, "the workspace is where we look");
    // SAFETY: signals the driver we started.
    unsafe { libc::kill(driver as i32, sig) };
    let (code, run, err) = finish(child);
    assert_eq!(code, Some(128 + sig), "{err}");
    assert_eq!(run.0["interrupted_by"], name, "{:#}", run.0);
    assert_eq!(run.ids("interrupted"), [SEQ1], "{:#}", run.0);
    assert_eq!(run.count("failed"), 0, "an interruption is no failure");
    let reason = run.reason(SEQ1);
    assert!(
        reason.contains(&format!("interrupted ({name}) while running"))
            && reason.contains("COLMAP's mapper step"),
        "{reason}"
    );
    // The mapper ended with the driver; its workspace, the locks and the
    // staging dir are gone; nothing of the task is committed or in out/.
    assert!(
        mappers.iter().all(|&m| !alive(m)),
        "a mapper outlived the run"
    );
    assert_eq!(workspaces(tmp), Vec::<PathBuf>::new());
    assert_eq!(leftovers(&p.path("cache")), Vec::<String>::new());
    assert_eq!(leftovers(&p.path("out")), Vec::<String>::new());
    assert!(!committed(p).contains(&SEQ1.to_string()));
    assert!(!p.path("out/dataset_1/keyframe_1/colmap").exists());
    assert_eq!(
        std::fs::read(&marker).ok(),
        marker_before,
        "an interruption wrote a failure marker"
    );
}

#[test]
fn a_sigkilled_colmap_fails_its_task_and_a_sigterm_stops_the_run_cleanly() {
    let p = support::Project::synth(PIPELINE, support::Synth::new("1,2", 1, 8));
    let tmp = p.path("tmp");
    std::fs::create_dir_all(&tmp).unwrap();

    // 1. The OOM killer's SIGKILL to sequence 1's mapper: that task fails,
    // naming the step and the signal; sequence 2 goes on.
    let child = start_run(&p, &tmp);
    let driver = child.id();
    wait_for("sequence 1's mapper", || {
        staging_log(&p, "mapper").exists() && !colmap_children(driver, "mapper").is_empty()
    });
    for m in colmap_children(driver, "mapper") {
        // SAFETY: kills the mapper our driver started.
        unsafe { libc::kill(m as i32, libc::SIGKILL) };
    }
    let (code, run, err) = finish(child);
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(run.ids("failed"), [SEQ1], "{:#}", run.0);
    let reason = run.reason(SEQ1);
    assert!(
        reason.contains("COLMAP's mapper step")
            && reason.contains("was killed by SIGKILL (signal 9)")
            && reason.contains("out-of-memory killer")
            && reason.contains("no attempt is judged on a stopped step"),
        "{reason}"
    );
    assert!(run.executed().contains(&SEQ2.to_string()), "{:#}", run.0);
    assert!(
        !committed(&p).contains(&SEQ1.to_string()),
        "no refusal cached"
    );
    assert_eq!(workspaces(&tmp), Vec::<PathBuf>::new());

    // 2. SIGTERM to the driver mid-mapper (SIGINT takes the same path:
    // `engine::faults` sends it to a run of shell commands, cheaper).
    interrupt_mid_mapper(&p, &tmp, libc::SIGTERM, "SIGTERM");

    // 3. The rerun completes what was stopped, and only that.
    let run = p.run();
    assert_eq!(run.executed(), [SEQ1], "{:#}", run.0);
    assert_eq!(run.count("failed") + run.count("interrupted"), 0);
    assert!(
        p.path("out/dataset_1/keyframe_1/colmap/registration.json")
            .is_file()
    );
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
    assert_eq!(leftovers(&p.path("cache")), Vec::<String>::new());
}
