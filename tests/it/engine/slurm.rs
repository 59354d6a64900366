//! The SLURM executor against a real SLURM (the two-node cluster of
//! `scripts/start-slurm.sh`, which `scripts/test` starts before `cargo
//! test` with `SLURM_NODES=2`): same outputs as the local executor, a no-op
//! rerun submits nothing, a failed job is reported with its log and stops
//! only its dependents, a killed driver restarted re-attaches to its jobs,
//! a task lock held by a live job is waited for, and concurrent jobs spread
//! over the nodes with each record naming its job and node.
//!
//! Jobs are counted from `squeue` itself (each job's comment names its
//! cache), not from what the driver says it did.

use crate::support;

use std::collections::BTreeMap;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Command, Output};

use crate::support::{CHAIN, Project, Run, files_below, hash_of, wait_for};
use serde_json::Value;

/// `run --json --executor slurm`, asserting the exit status; (summary, stderr).
fn slurm_run(p: &Project, expect_ok: bool) -> (Run, String) {
    let out = p.output(&["run", "--json", "--executor", "slurm"]);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(
        out.status.success(),
        expect_ok,
        "scaredc run --executor slurm ({}):\nstdout:\n{}\nstderr:\n{stderr}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
    );
    let run = serde_json::from_slice(&out.stdout).expect("run --json prints JSON");
    (Run(run), stderr)
}

/// The ids and states of every job submitted for this project's cache.
fn jobs_of(p: &Project) -> Vec<(u64, String)> {
    let out: Output = Command::new("squeue")
        .args(["-h", "-t", "all", "-o", "%i|%T|%k"])
        .output()
        .expect("squeue runs (is SLURM up? scripts/start-slurm.sh)");
    assert!(
        out.status.success(),
        "squeue failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let comment = format!("scaredc {}", p.path("cache").display());
    let mut jobs: Vec<(u64, String)> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let mut f = l.splitn(3, '|');
            let id = f.next()?.parse().ok()?;
            let state = f.next()?.to_string();
            (f.next()? == comment).then_some((id, state))
        })
        .collect();
    jobs.sort();
    jobs
}

/// blake3 of every file of an out tree except logs (which name absolute
/// paths) and the engine's state, by out-tree path.
fn tree_hashes(root: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut dirs = vec![root.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let rel = e
                .path()
                .strip_prefix(root)
                .unwrap()
                .to_string_lossy()
                .into_owned();
            // The release-level metadata names hosts and times of the runs.
            if rel == "logs"
                || rel == ".scaredc"
                || scaredc::engine::rocrate::RELEASE_FILES.contains(&rel.as_str())
            {
                continue;
            }
            if e.file_type().unwrap().is_dir() {
                dirs.push(e.path());
            } else {
                out.insert(rel, hash_of(&e.path()));
            }
        }
    }
    out
}

/// The task -> key files of an out tree.
fn task_keys(root: &Path) -> BTreeMap<String, String> {
    std::fs::read_dir(root.join(".scaredc/tasks"))
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let v: Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
            (
                v["task"].as_str().unwrap().to_string(),
                v["key"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

/// CHAIN plus a stage whose output is the same bytes for every sequence,
/// so that jobs store the same cache object at the same time.
fn chain_with_same_object() -> String {
    format!(
        "{CHAIN}\n[stages.same]\nkind = \"command\"\n[stages.same.params]\n\
         command = \"echo identical > {{out}}/same.txt\"\n"
    )
}

const SEQS: &[(u32, u32)] = &[(1, 1), (1, 2), (2, 1)];

#[test]
fn command_pipeline_on_slurm_matches_local_and_a_noop_rerun_submits_nothing() {
    let p = Project::new(&chain_with_same_object(), SEQS);
    p.ok(&["run", "--out", "out-local", "--cache", "cache-local"]);
    let (r, stderr) = slurm_run(&p, true);
    let tasks = 3 * SEQS.len() + 1;
    assert_eq!(r.count("executed") as usize, tasks, "{:?}", r.0);
    assert!(
        stderr.contains(&format!("slurm: {tasks} jobs submitted")),
        "{stderr}"
    );
    let jobs = jobs_of(&p);
    assert_eq!(jobs.len(), tasks, "one job per task: {jobs:?}");
    assert!(jobs.iter().all(|(_, s)| s == "COMPLETED"), "{jobs:?}");

    let local = p.path("out-local");
    let slurm = p.path("out");
    assert_eq!(tree_hashes(&slurm), tree_hashes(&local));
    assert_eq!(task_keys(&slurm), task_keys(&local));
    assert!(tree_hashes(&slurm).contains_key("same/dataset_2/keyframe_1/same.txt"));
    p.ok(&["verify"]);
    assert!(
        std::fs::read_dir(p.path("cache/slurm/logs"))
            .unwrap()
            .next()
            .is_none(),
        "logs of successful jobs are removed"
    );

    let (r, stderr) = slurm_run(&p, true);
    assert_eq!(r.count("executed"), 0);
    assert_eq!(r.count("cached") as usize, tasks);
    assert!(stderr.contains("slurm: 0 jobs submitted"), "{stderr}");
    assert_eq!(jobs_of(&p).len(), tasks, "the no-op rerun submitted a job");
}

#[test]
fn a_failed_slurm_job_is_reported_with_its_log_and_stops_only_its_dependents() {
    let pipeline = CHAIN.replace(
        "command = \"cat {input.src} > {out}/a.txt;",
        "command = \"if [ {sequence} = dataset_1/keyframe_1 ]; then echo boom-in-a >&2; exit 3; fi; cat {input.src} > {out}/a.txt;",
    );
    // And a task asking for more cores than any node has: SLURM accepts it
    // and would keep it pending forever.
    let pipeline = format!(
        "{pipeline}\n[stages.huge]\nkind = \"command\"\nthreads = 64\n\
         [stages.huge.params]\nper = \"once\"\ncommand = \"true\"\n"
    );
    let p = Project::new(&pipeline, &[(1, 1), (1, 2)]);
    let (r, _) = slurm_run(&p, false);
    assert_eq!(
        r.ids("failed"),
        support::strs(&["a/dataset_1/keyframe_1", "huge"])
    );
    let huge = r.reason("huge");
    assert!(
        huge.contains("can never start") && huge.contains("64 cpus"),
        "{huge}"
    );
    assert_eq!(
        r.ids("skipped"),
        support::strs(&["b/dataset_1/keyframe_1", "c"])
    );
    assert_eq!(
        r.executed(),
        support::strs(&["a/dataset_1/keyframe_2", "b/dataset_1/keyframe_2"])
    );
    let reason = r.reason("a/dataset_1/keyframe_1");
    assert!(
        reason.contains("FAILED") && reason.contains("job log") && reason.contains("boom-in-a"),
        "the failure names the job state and shows its log: {reason}"
    );
    let b = r.reason("b/dataset_1/keyframe_1");
    assert!(
        b.starts_with("upstream task a/dataset_1/keyframe_1 failed: slurm job ")
            && b.contains("ended FAILED"),
        "{b}"
    );
    // The failed job's log stays for inspection.
    let logs: Vec<_> = std::fs::read_dir(p.path("cache/slurm/logs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        logs.iter()
            .any(|l| l.starts_with("a+sdataset_1+skeyframe_1.")),
        "{logs:?}"
    );
    assert!(
        !logs
            .iter()
            .any(|l| l.starts_with("a+sdataset_1+skeyframe_2.")),
        "{logs:?}"
    );
    let jobs = jobs_of(&p);
    assert_eq!(jobs.len(), 4, "nothing was submitted for skipped tasks");
    assert!(
        jobs.iter().all(|(_, s)| s != "PENDING"),
        "the stuck job was cancelled: {jobs:?}"
    );
}

/// Each task appends a line to `runs.txt` (outside the cache: it counts
/// executions), then sleeps, so that a kill lands while jobs run. All four
/// are submitted at once, so the kill cannot land inside an `sbatch` call
/// (a job submitted but not yet journaled would be submitted again; its
/// second job would wait on the task lock and find the result committed,
/// but this test counts jobs).
const SLOW: &str = r#"
[pipeline]
dataset = "data"
[stages.slow]
kind = "command"
[stages.slow.params]
inputs = { src = "src.txt" }
command = "echo {sequence} >> {dataset}/../runs.txt; case {sequence} in *_1) sleep 1;; *) sleep 8;; esac; cat {input.src} > {out}/x.txt"
"#;

/// SLOW's sequences: keyframe_1 takes 1 s and the others 8 s, so that when
/// the first result lands the others still run, whether the cluster runs
/// two of them at once (one node) or all four (`SLURM_NODES=2`).
const SLOW_SEQS: &[(u32, u32)] = &[(1, 1), (1, 2), (1, 3), (1, 4)];

fn count_entries(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.count())
}

fn action_records(p: &Project) -> usize {
    std::fs::read_dir(p.path("cache/actions")).map_or(0, |d| {
        d.map(|s| std::fs::read_dir(s.unwrap().path()).unwrap().count())
            .sum()
    })
}

#[test]
fn a_killed_driver_restarted_reattaches_to_its_jobs_and_runs_each_task_once() {
    let p = Project::new(SLOW, SLOW_SEQS);
    let mut driver = p
        .cmd(&["run", "--executor", "slurm"])
        .process_group(0)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill once one task has finished and another is mid-action (its
    // staging dir exists): the new driver must neither rerun the first nor
    // wipe the second's staging dir.
    wait_for("a finished task and a running one", || {
        action_records(&p) >= 1 && count_entries(&p.path("cache/tmp")) >= 1
    });
    // SAFETY: signalling the driver's own process group; its jobs run
    // under slurmd and live on.
    unsafe { libc::kill(-(driver.id() as i32), libc::SIGKILL) };
    driver.wait().unwrap();

    let before = jobs_of(&p);
    let active = before
        .iter()
        .filter(|(_, s)| s == "RUNNING" || s == "PENDING")
        .count();
    assert!(active >= 1, "the kill landed while jobs ran: {before:?}");
    let finished = action_records(&p);
    assert!(finished < SLOW_SEQS.len(), "the kill landed mid-run");

    let (r, stderr) = slurm_run(&p, true);
    let after = jobs_of(&p);
    assert_eq!(
        after.len(),
        SLOW_SEQS.len(),
        "one job per task over both drivers: before {before:?}, after {after:?}"
    );
    assert!(
        stderr.contains(&format!(
            "slurm: {} jobs submitted",
            SLOW_SEQS.len() - before.len()
        )),
        "{stderr}"
    );
    assert!(
        !stderr.contains(" 0 re-attached"),
        "running jobs are re-attached: {stderr}"
    );
    assert_eq!(
        (r.count("executed") + r.count("cached")) as usize,
        SLOW_SEQS.len()
    );
    assert!(r.count("cached") as usize >= finished);
    let runs = p.read("runs.txt");
    let mut runs: Vec<&str> = runs.lines().collect();
    runs.sort();
    assert_eq!(
        runs,
        [
            "dataset_1/keyframe_1",
            "dataset_1/keyframe_2",
            "dataset_1/keyframe_3",
            "dataset_1/keyframe_4"
        ],
        "each task ran exactly once"
    );
    for &(d, k) in SLOW_SEQS {
        assert_eq!(
            p.read(&format!("out/slow/dataset_{d}/keyframe_{k}/x.txt")),
            format!("seq {d} {k}\n")
        );
    }
    assert!(
        std::fs::read_dir(p.path("cache/slurm/jobs"))
            .unwrap()
            .next()
            .is_none(),
        "the journal is empty after a complete run"
    );
}

/// `work` of dataset_1/keyframe_2 writes a partial output, says it has
/// started and sleeps, while `hold` exists (the test removes it before the
/// rerun); the other sequences' `work` and every `after` are quick.
const CANCELLED: &str = r#"
[pipeline]
dataset = "data"
[stages.work]
kind = "command"
[stages.work.params]
inputs = { src = "src.txt" }
outputs = ["x.txt"]
command = "if [ {sequence} = dataset_1/keyframe_2 ] && [ -e {dataset}/../hold ]; then echo partial > {out}/x.txt; touch {dataset}/../started; sleep 30; fi; cat {input.src} > {out}/x.txt"
[stages.after]
kind = "command"
after = ["work"]
[stages.after.params]
command = "cat {upstream.work} > {out}/y.txt"
"#;

/// The id of this project's job named `scaredc:<task>`, if `squeue` shows it running.
fn running_job_of(p: &Project, task: &str) -> Option<u64> {
    let out = Command::new("squeue")
        .args(["-h", "-t", "all", "-o", "%i|%T|%j|%k"])
        .output()
        .expect("squeue runs");
    let comment = format!("scaredc {}", p.path("cache").display());
    let name = format!("scaredc:{task}");
    String::from_utf8_lossy(&out.stdout).lines().find_map(|l| {
        let f: Vec<&str> = l.splitn(4, '|').collect();
        (f.len() == 4 && f[1] == "RUNNING" && f[2] == name && f[3] == comment)
            .then(|| f[0].parse().ok())
            .flatten()
    })
}

/// `scancel` of a job mid-task (as a user stopping one job, or a
/// pre-emption): the driver reports that task failed with the job's id and
/// state (not as a success, not as a hang), commits nothing of its partial
/// output, skips only its dependent, completes the other sequences and
/// exits non-zero; the rerun completes the task and `verify` is clean.
#[test]
fn a_job_cancelled_with_scancel_mid_task_fails_that_task_alone_and_the_rerun_completes_it() {
    const TASK: &str = "work/dataset_1/keyframe_2";
    let p = Project::new(CANCELLED, &[(1, 1), (1, 2), (1, 3)]);
    p.write("hold", "");
    let driver = p
        .cmd(&["run", "--json", "--executor", "slurm"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_for("the job of the slow task to run its command", || {
        p.path("started").exists()
    });
    let job = running_job_of(&p, TASK).expect("the slow task's job runs");
    let out = Command::new("scancel")
        .arg(job.to_string())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = driver.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(1),
        "a run with a failed task exits 1: {stderr}"
    );
    let r = Run(serde_json::from_slice(&out.stdout).expect("run --json prints JSON"));
    assert_eq!(r.ids("failed"), [TASK]);
    let reason = r.reason(TASK);
    assert!(
        reason.contains(&format!("slurm job {job} ended CANCELLED"))
            && reason.contains("without committing a result"),
        "the failure names the job and its state: {reason}"
    );
    assert_eq!(r.ids("skipped"), ["after/dataset_1/keyframe_2"]);
    assert_eq!(
        r.executed(),
        support::strs(&[
            "after/dataset_1/keyframe_1",
            "after/dataset_1/keyframe_3",
            "work/dataset_1/keyframe_1",
            "work/dataset_1/keyframe_3",
        ])
    );
    // Nothing of the cancelled task looks complete: no out-tree file or
    // state, no record, no object of its partial output, no staging dir,
    // lock or journal entry.
    assert!(!p.path("out/work/dataset_1/keyframe_2").exists());
    assert!(!task_keys(&p.path("out")).contains_key(TASK));
    let cache = scaredc::engine::cache::Cache::open(&p.path("cache")).unwrap();
    let recorded: Vec<String> = cache
        .list_actions()
        .unwrap()
        .iter()
        .map(|k| cache.read_action(k).unwrap().unwrap().key.task.0)
        .collect();
    assert_eq!(recorded.len(), 4, "{recorded:?}");
    assert!(!recorded.iter().any(|t| t == TASK), "{recorded:?}");
    let objects = files_below(&p.path("cache/objects"));
    assert!(!objects.is_empty());
    // The partial output is at most where a failed attempt's files are kept
    // for inspection (`cache/failed/<task>/`), never among the objects.
    // Whether it is kept depends on the order in which `scancel` signals
    // the job's processes: the command first (it fails, and its files are
    // kept) or `exec-task` first (interrupted: its staging is removed). Seen
    // both ways: kept in a run alone, not kept in one under load.
    let partial: Vec<_> = files_below(&p.path("cache"))
        .into_iter()
        .filter(|f| std::fs::read(f).unwrap() == b"partial\n")
        .collect();
    let kept = p.path("cache/failed/work+sdataset_1+skeyframe_2/work/dataset_1/keyframe_2/x.txt");
    assert!(
        partial.iter().all(|f| *f == kept),
        "the partial output is outside cache/failed/: {partial:?}"
    );
    for dir in ["cache/tmp", "cache/locks", "cache/slurm/jobs"] {
        assert_eq!(count_entries(&p.path(dir)), 0, "{dir} is not empty");
    }

    std::fs::remove_file(p.path("hold")).unwrap();
    let (r, _) = slurm_run(&p, true);
    assert_eq!(
        r.executed(),
        support::strs(&["after/dataset_1/keyframe_2", TASK])
    );
    assert_eq!(r.count("cached"), 4);
    assert_eq!(p.read("out/work/dataset_1/keyframe_2/x.txt"), "seq 1 2\n");
    assert_eq!(p.read("out/after/dataset_1/keyframe_2/y.txt"), "seq 1 2\n");
    p.ok(&["verify"]);
}

/// frames, colmap, scale and reproject on one tiny synthetic sequence, with
/// the COLMAP settings of the repo's `pipeline.toml` (intrinsics fixed).
const SYNTH_PIPELINE: &str = r#"
[pipeline]
dataset = "gen/dataset"

[stages.frames]
kind = "frames"

[stages.colmap]
kind = "colmap"
after = ["frames"]
threads = 1
[stages.colmap.params]
min_registered = 4
refine_focal = false
refine_principal_point = false

[stages.scale]
kind = "scale"
after = ["colmap"]

[stages.reproject]
kind = "reproject"
after = ["scale"]
[stages.reproject.params]
fill = 0
profile = "full"
"#;

const SEQ: &str = "dataset_1/keyframe_1";

/// Outputs made from COLMAP's model: the model itself, the scale and poses,
/// and everything reprojected through the corrected poses. The rest
/// (frames, the release's rgb frames, intrinsics and frame log, the
/// `original/` variant through the kinematic poses, the registration list)
/// must be byte-identical.
fn colmap_derived(rel: &str) -> bool {
    let Some(rest) = rel.strip_prefix(&format!("{SEQ}/")) else {
        return false;
    };
    // registration.json holds the gate's figures of COLMAP's model, and
    // frame_log.json and label_quality.json the label scores under its poses.
    [
        "colmap/sparse/",
        "colmap/registration.json",
        "frame_log.json",
        "label_quality.json",
        "scale/",
        "poses/colmap/",
        "poses/trajectory_corrected.txt",
        "depth/",
        "scene_points/",
        "frame_data/",
        "overlays/",
    ]
    .iter()
    .any(|d| rest.starts_with(d))
}

fn read_json(root: &Path, rel: &str) -> Value {
    serde_json::from_slice(&std::fs::read(root.join(rel)).unwrap()).unwrap()
}

/// Frame number -> translation of `frame_from_kf` (mm).
fn translations(poses: &Value) -> BTreeMap<u64, [f64; 3]> {
    poses["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            let m = &f["frame_from_kf"];
            let t = |r: usize| m[r][3].as_f64().unwrap();
            (f["frame"].as_u64().unwrap(), [t(0), t(1), t(2)])
        })
        .collect()
}

/// (pixels valid in both, median |difference| in mm over them, pixels valid in either).
fn depth_difference(a: &Path, b: &Path) -> (usize, f32, usize) {
    let read = |p: &Path| scaredc::domain::formats::rasters::read_depth_exr(p).unwrap();
    let (a, b) = (read(a), read(b));
    assert_eq!((a.width, a.height), (b.width, b.height));
    let valid = |z: f32| z.is_finite() && z > 0.0;
    let mut diffs: Vec<f32> = a
        .data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| valid(**x) && valid(**y))
        .map(|(x, y)| (x - y).abs())
        .collect();
    let either = a
        .data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| valid(**x) || valid(**y))
        .count();
    diffs.sort_by(f32::total_cmp);
    let median = diffs.get(diffs.len() / 2).copied().unwrap_or(f32::INFINITY);
    (diffs.len(), median, either)
}

/// Deterministic stages must give byte-identical outputs on SLURM and
/// locally. COLMAP does not, whatever its settings: with one thread and a
/// fixed `--random_seed`, COLMAP 3.8's CPU matcher still gives different
/// raw matches from run to run (checked by hashing the `matches` table of
/// two runs on identical features), and three local runs of this very
/// pipeline differ by 0.3% in scale and 0.07 mm in frame translations.
/// So what COLMAP's model feeds is compared within tolerances: scale within
/// 2%, translations within 0.5 mm, corrected depth maps with a median
/// difference under 0.5 mm on at least 90% of their valid pixels.
#[test]
fn synthetic_pipeline_on_slurm_matches_local_exactly_where_deterministic() {
    let p = Project::synth(
        SYNTH_PIPELINE,
        support::Synth::new("1", 1, 10).out("gen").scale("0.25"),
    );
    p.ok(&["run", "--out", "out-local", "--cache", "cache-local"]);
    let (r, _) = slurm_run(&p, true);
    assert_eq!(r.count("executed"), 4, "{:?}", r.0);
    let (local, slurm) = (p.path("out-local"), p.path("out"));
    let (lh, sh) = (tree_hashes(&local), tree_hashes(&slurm));
    assert_eq!(
        lh.keys().collect::<Vec<_>>(),
        sh.keys().collect::<Vec<_>>(),
        "the same files"
    );

    let exact: Vec<&String> = lh.keys().filter(|k| !colmap_derived(k)).collect();
    for dir in [
        "frames/left/",
        "rgb_frames/",
        "original/depth/",
        "original/scene_points/",
    ] {
        assert!(
            exact.iter().filter(|k| k.contains(dir)).count() >= 10,
            "{dir} is compared exactly: {exact:?}"
        );
    }
    for k in exact {
        assert_eq!(sh[k], lh[k], "{k} differs between local and SLURM");
    }
    let key = |root: &Path, t: &str| task_keys(root)[&format!("{t}/{SEQ}")].clone();
    assert_eq!(key(&slurm, "frames"), key(&local, "frames"));

    let scale = |root: &Path| {
        read_json(root, &format!("{SEQ}/scale/scale.json"))["scale"]
            .as_f64()
            .unwrap()
    };
    let (ls, ss) = (scale(&local), scale(&slurm));
    assert!(
        ls > 0.0 && (ss - ls).abs() <= 0.02 * ls,
        "scale local {ls}, slurm {ss}"
    );
    let poses = format!("{SEQ}/scale/poses.json");
    let (lt, st) = (
        translations(&read_json(&local, &poses)),
        translations(&read_json(&slurm, &poses)),
    );
    assert_eq!(lt.keys().collect::<Vec<_>>(), st.keys().collect::<Vec<_>>());
    let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(
        lt.values().any(|&v| norm(v) > 5.0),
        "the camera moves: {lt:?}"
    );
    for (f, l) in &lt {
        let s = st[f];
        let d = norm([s[0] - l[0], s[1] - l[1], s[2] - l[2]]);
        assert!(
            d <= 0.5,
            "frame {f}: local {l:?}, slurm {s:?} ({d} mm apart)"
        );
    }
    let depths: Vec<&String> = lh
        .keys()
        .filter(|k| k.contains(&format!("{SEQ}/depth/")))
        .collect();
    assert_eq!(depths.len(), 10, "{depths:?}");
    for k in depths {
        let (both, median, either) = depth_difference(&local.join(k), &slurm.join(k));
        assert!(
            both as f64 >= 0.9 * either as f64 && median <= 0.5,
            "{k}: {both} of {either} pixels valid in both, median difference {median} mm"
        );
    }
}

/// A task whose lock is held by a SLURM job (on whatever node) waits for
/// that job to end, then breaks the lock and runs: here a local run, as
/// after a killed SLURM driver whose job still runs the task.
#[test]
fn a_task_lock_held_by_a_live_job_is_waited_for_then_broken() {
    let p = Project::new(CHAIN, &[(1, 1)]);
    let out = Command::new("sbatch")
        .args(["--parsable", "--output=/dev/null", "--wrap", "sleep 2"])
        .output()
        .expect("sbatch runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let job: u64 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
    p.write(
        "cache/locks/a+sdataset_1+skeyframe_1.lock",
        &format!(r#"{{"job":{job},"host":"some-other-node","pid":1}}"#),
    );
    let r = p.run();
    assert_eq!(r.count("executed"), 3);
    let state = Command::new("squeue")
        .args(["-h", "-t", "all", "-o", "%T", "-j", &job.to_string()])
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&state.stdout).trim(),
        "COMPLETED",
        "the task ran only after the lock's job had ended"
    );
    assert!(!p.path("cache/locks/a+sdataset_1+skeyframe_1.lock").exists());
}

/// The compute nodes of the test cluster, as `sinfo` names them.
fn cluster_nodes() -> Vec<String> {
    let out = Command::new("sinfo")
        .args(["-h", "-N", "-o", "%N"])
        .output()
        .expect("sinfo runs (is SLURM up? scripts/start-slurm.sh)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut nodes: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| l.trim().to_string())
        .filter(|l| !l.is_empty())
        .collect();
    nodes.sort();
    nodes.dedup();
    nodes
}

/// `scripts/test` starts a two-node cluster (`SLURM_NODES=2`): four
/// sequences' tasks submitted together spread over both nodes (the
/// cluster places a job on its least loaded node, as a real one can be
/// told to), and every action record, and the provenance of every output,
/// names the SLURM job and node that ran it.
#[test]
fn concurrent_jobs_spread_over_the_nodes_and_each_record_names_its_job_and_node() {
    let nodes = cluster_nodes();
    assert!(
        nodes.len() >= 2,
        "the test cluster has two nodes (scripts/test: SLURM_NODES=2): {nodes:?}"
    );
    let pipeline = "[pipeline]\ndataset = \"data\"\n\n[stages.a]\nkind = \"command\"\n\
                    [stages.a.params]\ninputs = { src = \"src.txt\" }\n\
                    command = \"sleep 3; cat {input.src} > {out}/a.txt\"\n";
    let p = Project::new(pipeline, SLOW_SEQS);
    let (r, _) = slurm_run(&p, true);
    assert_eq!(r.count("executed") as usize, SLOW_SEQS.len(), "{:?}", r.0);
    let jobs: Vec<String> = jobs_of(&p).iter().map(|(id, _)| id.to_string()).collect();
    assert_eq!(jobs.len(), SLOW_SEQS.len(), "{jobs:?}");

    let cache = scaredc::engine::cache::Cache::open(&p.path("cache")).unwrap();
    let mut used = std::collections::BTreeSet::new();
    for key in cache.list_actions().unwrap() {
        let rec = cache
            .read_action(&key)
            .unwrap()
            .expect("a listed record reads");
        let placed = rec
            .run
            .slurm
            .as_ref()
            .unwrap_or_else(|| panic!("{} has no slurm placement", rec.key.task));
        assert!(jobs.contains(&placed.job_id), "{placed:?} not in {jobs:?}");
        assert!(nodes.contains(&placed.node), "{placed:?} not in {nodes:?}");
        used.insert(placed.node.clone());
    }
    assert!(
        used.len() >= 2,
        "all four jobs ran on {used:?} of {nodes:?}"
    );

    let prov: Value =
        serde_json::from_str(&p.ok(&["provenance", "a/dataset_1/keyframe_2/a.txt", "--json"]))
            .expect("provenance --json prints JSON");
    let placed = &prov["records"][0]["slurm"];
    assert!(
        jobs.contains(&placed["job_id"].as_str().unwrap_or_default().to_string())
            && nodes.contains(&placed["node"].as_str().unwrap_or_default().to_string()),
        "{prov}"
    );
    // The RO-Crate's page says where each task ran, as GUIDE section 7 shows.
    let page = std::fs::read_to_string(p.path("out/ro-crate-preview.html")).unwrap();
    let shown = format!(
        "(slurm job {}, node {})",
        placed["job_id"].as_str().unwrap(),
        placed["node"].as_str().unwrap()
    );
    assert!(page.contains(&shown), "{shown} not in the RO-Crate page");
}
