//! The whole pipeline at full scale: one synthetic 1280x1024 sequence of 101
//! frames (by default) through the repo's `pipeline.toml`, stage by stage,
//! with the time, CPU time and peak memory of each stage, the release size
//! by file kind, and the pose and scale accuracy against the synthetic truth.
//!
//! How it measures (honestly, not from the engine's own records, which carry
//! no durations): stage `i` is run as its own `scaredc run` child process on
//! a pipeline holding stages `0..=i` (the file's stages in dependency order),
//! so each run executes only the new stage's tasks (the summary's `executed`
//! count is checked) and hits the cache for the rest. `wait4` gives that
//! child's wall time, user+sys CPU time (COLMAP and ffmpeg included: they are
//! waited-for descendants) and peak RSS (Linux: of the largest single
//! process of the tree, like `/usr/bin/time -v`). COLMAP's own per-step
//! times (wall) come from the closing `Elapsed time:` line of each step's log.
//!
//! Run: `cargo bench --bench full_sequence`. Environment:
//! - `FULL_SCALE_FRAMES` (101), `FULL_SCALE_SCALE` (1.0 = 1280x1024),
//!   `FULL_SCALE_SEQUENCES` (1: keyframe sequences of dataset 1),
//!   `FULL_SCALE_JOBS` (2): the data set and the cores;
//! - `FULL_SCALE_COLMAP`: TOML lines added to `[stages.colmap.params]`
//!   (e.g. `max_num_features = 2048`), for parameter studies;
//! - `FULL_SCALE_REPROJECT`: likewise for `[stages.reproject.params]`;
//! - `FULL_SCALE_EXECUTOR=slurm`: the whole pipeline in one run on SLURM
//!   (`SLURM_CONF` must point at a cluster, e.g. `scripts/start-slurm.sh`),
//!   reporting the driver's own CPU time as its overhead;
//! - `FULL_SCALE_UNTIL=scale`: stop after that stage (parameter studies
//!   of COLMAP need only `frames`, `colmap` and `scale`);
//! - `FULL_SCALE_COLMAP_THREADS`: the colmap stage's `threads` (2);
//! - `FULL_SCALE_LABEL`: names the run folder (default from the config);
//! - `FULL_SCALE_BIN`: another `scaredc` binary (to compare builds).
//!
//! The synthetic data set is cached in `target/bench-data/synth-<config>/`
//! (written to a temporary folder and renamed on success); each run starts
//! from an empty cache and out tree in `target/bench-data/run-<label>/`.
//!
//! Prints `full_scale stage=<name> seconds_per_frame=<x> cpu_seconds_per_frame=<c>
//! frames=<n> peak_rss_mb=<m> load=<l>` per stage, `full_scale colmap_step=…`,
//! `full_scale global_ba log=<mapper log> images=<n> solves=<s> iterations=<i>
//! seconds=<t>` per global bundle adjustment (COLMAP's solver time),
//! `full_scale kind=<file kind> mb_per_frame=<y>`, `full_scale accuracy …` per
//! sequence and `full_scale total_seconds_per_frame=<x> release_mb_per_frame=<y>`.

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use scaredc::domain::colmap::{
    GlobalAdjustment, global_adjustment_lines, global_adjustments_from_log,
};
use scaredc::domain::core::geometry::{Rigid3, camera_centre};
use scaredc::domain::core::types::SequenceId;
use scaredc::domain::eval::poses::{evaluate_poses, similarity_scale};
use scaredc::domain::scale::recover::MetricPoses;
use scaredc::domain::synth::read_ground_truth_poses;
use scaredc::engine::cache::Cache;
use scaredc::engine::child::wait_measured;
use scaredc::engine::record::ActionRecord;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}={v} is not valid"))
        })
        .unwrap_or(default)
}

/// The `scaredc` to measure: `FULL_SCALE_BIN`, else the one cargo built.
fn bin() -> String {
    std::env::var("FULL_SCALE_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_scaredc").to_string())
}

/// What one child process cost.
#[derive(Clone, Copy, Debug, Default)]
struct Cost {
    wall_s: f64,
    cpu_s: f64,
    peak_rss_mb: f64,
}

/// Runs `cmd` to completion and measures it with `wait4`; returns the cost
/// and the captured stdout (stderr goes to `log`).
fn measured(cmd: &mut Command, log: &Path) -> (Cost, String, bool) {
    let out_path = log.with_extension("stdout");
    cmd.stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(log).unwrap());
    let child = cmd.spawn().expect("scaredc starts");
    let (status, usage) = wait_measured(child, Instant::now()).expect("wait4");
    let cost = Cost {
        wall_s: usage.wall_s(),
        cpu_s: usage.cpu_s(),
        peak_rss_mb: usage.peak_rss_mb(),
    };
    let ok = status.success();
    (
        cost,
        std::fs::read_to_string(&out_path).unwrap_or_default(),
        ok,
    )
}

fn load() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .next()
        .unwrap_or("?")
        .to_string()
}

/// The synthetic data set for this config, generated once.
fn dataset(bench: &Path, scale: f64, frames: u32, sequences: u32) -> PathBuf {
    let dir = bench.join(format!("synth-s{scale}-f{frames}-k{sequences}-seed1"));
    if dir.join("dataset").is_dir() {
        return dir.join("dataset");
    }
    let tmp = bench.join(format!("tmp-synth-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let (cost, _, ok) = measured(
        Command::new(bin())
            .args(["synth", "--datasets", "1"])
            .args([
                "--out".to_string(),
                tmp.display().to_string(),
                "--keyframes".into(),
                sequences.to_string(),
                "--frames".into(),
                frames.to_string(),
                "--scale".into(),
                scale.to_string(),
            ]),
        &bench.join("synth.log"),
    );
    assert!(
        ok,
        "scaredc synth failed: see {}",
        bench.join("synth.log").display()
    );
    eprintln!("synthesised {} in {:.0} s", dir.display(), cost.wall_s);
    std::fs::rename(&tmp, &dir).unwrap();
    dir.join("dataset")
}

/// The pipeline's stage names in dependency order (file order among equals).
fn stage_order(stages: &toml::Table) -> Vec<String> {
    let after = |name: &str| -> Vec<String> {
        stages[name]
            .get("after")
            .and_then(|a| a.as_array())
            .map(|a| {
                a.iter()
                    .filter_map(|v| v.as_str().map(str::to_string))
                    .collect()
            })
            .unwrap_or_default()
    };
    let mut done: Vec<String> = Vec::new();
    let names: Vec<String> = stages.keys().cloned().collect();
    while done.len() < names.len() {
        let next = names
            .iter()
            .find(|n| !done.contains(n) && after(n).iter().all(|a| done.contains(a)))
            .expect("the pipeline's stages form a DAG")
            .clone();
        done.push(next);
    }
    done
}

/// The repo's pipeline with the study's param lines added.
fn pipeline(colmap_extra: &str, reproject_extra: &str) -> toml::Table {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("pipeline.toml"))
        .unwrap();
    let mut table: toml::Table = text.parse().unwrap();
    for (stage, extra) in [("colmap", colmap_extra), ("reproject", reproject_extra)] {
        if extra.trim().is_empty() {
            continue;
        }
        let add: toml::Table = extra
            .parse()
            .unwrap_or_else(|e| panic!("params for {stage}: {e}"));
        let params = table["stages"][stage]
            .as_table_mut()
            .unwrap()
            .entry("params")
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .unwrap();
        params.extend(add);
    }
    // `FULL_SCALE_COLMAP_THREADS`: the colmap tasks' declared threads (the
    // repo's 2 fill this machine's node, so one sequence's COLMAP runs at
    // a time; 1 lets two sequences' run side by side).
    if let Ok(t) = std::env::var("FULL_SCALE_COLMAP_THREADS") {
        let t: i64 = t.parse().expect("FULL_SCALE_COLMAP_THREADS is a number");
        table["stages"]["colmap"]
            .as_table_mut()
            .unwrap()
            .insert("threads".into(), toml::Value::Integer(t));
    }
    table
}

fn with_stages(full: &toml::Table, keep: &[String]) -> String {
    let mut t = full.clone();
    let stages = t["stages"].as_table_mut().unwrap();
    stages.retain(|k, _| keep.iter().any(|s| s == k));
    toml::to_string(&t).unwrap()
}

fn sequences(dataset: &Path) -> Vec<SequenceId> {
    let mut out = Vec::new();
    for d in std::fs::read_dir(dataset).unwrap().flatten() {
        let name = d.file_name().to_string_lossy().into_owned();
        let Some(dn) = name.strip_prefix("dataset_").and_then(|n| n.parse().ok()) else {
            continue;
        };
        for k in std::fs::read_dir(d.path()).unwrap().flatten() {
            let kn = k.file_name().to_string_lossy().into_owned();
            if let Some(kn) = kn.strip_prefix("keyframe_").and_then(|n| n.parse().ok()) {
                out.push(SequenceId::new(dn, kn));
            }
        }
    }
    out.sort();
    out
}

/// Release bytes by file kind (top-level kind folder below the sequence, or
/// the extension), each inode counted once (hardlinks are one file), and the
/// bytes of files whose content another file already holds (by blake3).
fn release_sizes(out: &Path) -> (BTreeMap<String, u64>, u64) {
    let mut sizes = BTreeMap::new();
    let mut seen = HashSet::new();
    let mut contents = HashSet::new();
    let mut duplicate = 0;
    let mut stack = vec![out.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let meta = std::fs::symlink_metadata(e.path()).unwrap();
            if meta.is_dir() {
                stack.push(e.path());
                continue;
            }
            if !meta.is_file() || !seen.insert((meta.dev(), meta.ino())) {
                continue;
            }
            let rel = e.path().strip_prefix(out).unwrap().to_path_buf();
            if !rel.starts_with("logs") {
                let hash = blake3::hash(&std::fs::read(e.path()).unwrap());
                if !contents.insert(hash) {
                    duplicate += meta.len();
                }
            }
            sizes
                .entry(kind_of(&rel))
                .and_modify(|s| *s += meta.len())
                .or_insert(meta.len());
        }
    }
    (sizes, duplicate)
}

/// `logs`, `<variant>/<folder>` (e.g. `corrected/depth`), or the extension.
fn kind_of(rel: &Path) -> String {
    let parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if parts[0] == "logs" || parts[0] == ".scaredc" {
        return parts[0].clone();
    }
    let ext = rel
        .extension()
        .map(|e| e.to_string_lossy().into_owned())
        .unwrap_or_default();
    // dataset_N/keyframe_M/<a>/<b>/file: name the two folders.
    if parts.len() >= 5 && parts[0].starts_with("dataset_") {
        return format!("{}/{} (.{ext})", parts[2], parts[3]);
    }
    if parts.len() >= 4 && parts[0].starts_with("dataset_") {
        return format!("{} (.{ext})", parts[2]);
    }
    format!("other (.{ext})")
}

/// The closing `Elapsed time: X [minutes]` of each COLMAP step log (wall
/// time), summed by step over sequences and ladder attempts.
fn colmap_steps(out: &Path) -> BTreeMap<String, f64> {
    let mut steps = BTreeMap::new();
    let mut stack = vec![out.join("logs/colmap")];
    while let Some(dir) = stack.pop() {
        let Ok(rd) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().and_then(|x| x.to_str()) != Some("log") {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            // The last timer is the whole command's (the mapper also times
            // loading the database first).
            let minutes: f64 = text
                .lines()
                .filter_map(|l| {
                    let (_, rest) = l.split_once("Elapsed time: ")?;
                    rest.split_whitespace().next()?.parse::<f64>().ok()
                })
                .next_back()
                .unwrap_or(0.0);
            let step = p.file_stem().unwrap().to_string_lossy().into_owned();
            *steps.entry(step).or_insert(0.0) += minutes * 60.0;
        }
    }
    steps
}

/// Each `mapper.log`'s global bundle adjustments, by the log's path below
/// `logs/colmap` (one per sequence and ladder attempt), sorted.
fn global_adjustments(out: &Path) -> BTreeMap<String, Vec<GlobalAdjustment>> {
    let mut found = BTreeMap::new();
    let root = out.join("logs/colmap");
    let mut stack = vec![root.clone()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().is_some_and(|n| n == "mapper.log") {
                let text = std::fs::read_to_string(&p).unwrap_or_default();
                let rel = p
                    .strip_prefix(&root)
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                found.insert(rel, global_adjustments_from_log(&text));
            }
        }
    }
    found
}

/// Every action record in the run's cache (through the engine's own reader).
fn action_records(cache: &Path) -> Vec<ActionRecord> {
    let cache = Cache::open(cache).expect("the run's cache opens");
    let keys = cache.list_actions().expect("the cache lists its records");
    keys.iter()
        .filter_map(|k| cache.read_action(k).expect("a record reads"))
        .collect()
}

/// Each COLMAP step's CPU time (user+sys, from the `usage` that
/// `run_command` records per command in the colmap tasks' action records),
/// summed by step (the log's file stem) over sequences and ladder attempts.
fn colmap_step_cpu(records: &[ActionRecord]) -> BTreeMap<String, f64> {
    let mut steps = BTreeMap::new();
    for rec in records.iter().filter(|r| r.key.stage == "colmap") {
        for c in &rec.run.commands {
            let (Some(stem), Some(usage)) = (Path::new(&c.log).file_stem(), c.usage) else {
                continue;
            };
            *steps
                .entry(stem.to_string_lossy().into_owned())
                .or_insert(0.0) += usage.cpu_s();
        }
    }
    steps
}

/// Seconds since the epoch of an engine timestamp (`YYYY-MM-DDTHH:MM:SSZ`).
fn epoch_s(t: &str) -> i64 {
    let n = |a: usize, b: usize| t[a..b].parse::<i64>().unwrap();
    let (y, m, d) = (n(0, 4), n(5, 7), n(8, 10));
    // Days from civil (H. Hinnant's algorithm).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (if m > 2 { m - 3 } else { m + 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    days * 86_400 + n(11, 13) * 3600 + n(14, 16) * 60 + n(17, 19)
}

/// Every executed task's (task id, start, end) from the action records.
fn task_intervals(records: &[ActionRecord]) -> Vec<(String, i64, i64)> {
    let mut out: Vec<_> = records
        .iter()
        .map(|r| {
            let id = r.key.task.as_str().to_string();
            (id, epoch_s(&r.run.started), epoch_s(&r.run.ended))
        })
        .collect();
    out.sort();
    out
}

/// How the SLURM run spread: the most tasks running at once, and each
/// sequence's span (first start to last end, from the earliest start).
fn print_concurrency(records: &[ActionRecord], seqs: &[SequenceId]) {
    let tasks = task_intervals(records);
    let t0 = tasks.iter().map(|t| t.1).min().unwrap_or(0);
    let mut events: Vec<(i64, i32)> = Vec::new();
    for (_, a, b) in &tasks {
        events.push((*a, 1));
        events.push((*b, -1)); // an end at t sorts before a start at t
    }
    events.sort();
    let (mut now, mut max) = (0, 0);
    for (_, d) in events {
        now += d;
        max = max.max(now);
    }
    println!(
        "full_scale executor=slurm tasks={} max_tasks_at_once={max}",
        tasks.len()
    );
    let mut spans = Vec::new();
    for seq in seqs {
        let dir = seq.rel_dir();
        let mine: Vec<_> = tasks.iter().filter(|t| t.0.ends_with(&dir)).collect();
        let (Some(a), Some(b)) = (
            mine.iter().map(|t| t.1).min(),
            mine.iter().map(|t| t.2).max(),
        ) else {
            continue;
        };
        spans.push((a, b));
        println!(
            "full_scale executor=slurm seq={seq} tasks={} start_s={} end_s={}",
            mine.len(),
            a - t0,
            b - t0
        );
    }
    // Seconds during which at least two sequences had started and not ended.
    let mut overlap = 0;
    for (i, x) in spans.iter().enumerate() {
        for y in &spans[i + 1..] {
            overlap += (x.1.min(y.1) - x.0.max(y.0)).max(0);
        }
    }
    println!("full_scale executor=slurm sequences_overlap_s={overlap}");
    // Which nodes ran what: from each record's SLURM placement.
    let mut per_node: BTreeMap<String, (usize, BTreeSet<String>)> = BTreeMap::new();
    for r in records {
        let node = r.run.slurm.as_ref().map_or("none", |p| p.node.as_str());
        let e = per_node.entry(node.to_string()).or_default();
        e.0 += 1;
        if let Some(g) = &r.group {
            e.1.insert(g.clone());
        }
    }
    for (node, (n, groups)) in &per_node {
        let groups: Vec<_> = groups.iter().map(String::as_str).collect();
        println!(
            "full_scale executor=slurm node={node} tasks={n} sequences={}",
            groups.join(",")
        );
    }
}

fn main() {
    let frames: u32 = env_or("FULL_SCALE_FRAMES", 101);
    let scale: f64 = env_or("FULL_SCALE_SCALE", 1.0);
    let nseq: u32 = env_or("FULL_SCALE_SEQUENCES", 1);
    let jobs: u32 = env_or("FULL_SCALE_JOBS", 2);
    let executor: String = env_or("FULL_SCALE_EXECUTOR", "local".to_string());
    let colmap_extra: String = env_or("FULL_SCALE_COLMAP", String::new());
    let reproject_extra: String = env_or("FULL_SCALE_REPROJECT", String::new());
    let label: String = env_or(
        "FULL_SCALE_LABEL",
        format!("s{scale}-f{frames}-k{nseq}-{executor}"),
    );

    let bench = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&bench).unwrap();
    let data = dataset(&bench, scale, frames, nseq);
    let run = bench.join(format!("run-{label}"));
    let _ = std::fs::remove_dir_all(&run);
    std::fs::create_dir_all(&run).unwrap();
    let (out, cache) = (run.join("out"), run.join("cache"));
    let full = pipeline(&colmap_extra, &reproject_extra);
    let mut order = stage_order(full["stages"].as_table().unwrap());
    if let Ok(until) = std::env::var("FULL_SCALE_UNTIL") {
        let i = order
            .iter()
            .position(|s| *s == until)
            .unwrap_or_else(|| panic!("FULL_SCALE_UNTIL={until}: no such stage in {order:?}"));
        order.truncate(i + 1);
    }
    let seqs = sequences(&data);
    let total_frames = frames as f64 * seqs.len() as f64;
    eprintln!(
        "full_scale: {} sequence(s) x {frames} frames at scale {scale}, stages {order:?}, \
         colmap params {colmap_extra:?}, reproject params {reproject_extra:?}, load {}",
        seqs.len(),
        load()
    );

    let scaredc_run = |pipeline_file: &Path, extra: &[&str], log: &Path| {
        let mut cmd = Command::new(bin());
        cmd.arg("-p")
            .arg(pipeline_file)
            .args(["run", "--json", "--dataset"])
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .arg("--cache")
            .arg(&cache)
            .args(extra);
        let (cost, stdout, ok) = measured(&mut cmd, log);
        assert!(ok, "scaredc run failed: see {}", log.display());
        let summary: serde_json::Value = serde_json::from_str(&stdout)
            .unwrap_or_else(|e| panic!("--json summary: {e}: {stdout}"));
        (cost, summary)
    };

    let mut total = Cost::default();
    let jobs_s = jobs.to_string();
    if executor == "slurm" {
        let file = run.join("pipeline.toml");
        let mut t = full.clone();
        let executor: toml::Table = "kind = \"slurm\"".parse().unwrap();
        t.insert("executor".into(), toml::Value::Table(executor));
        std::fs::write(&file, toml::to_string(&t).unwrap()).unwrap();
        let (cost, summary) = scaredc_run(&file, &[], &run.join("slurm.log"));
        assert_eq!(summary["failed"], 0, "{summary}");
        println!(
            "full_scale executor=slurm wall_s={:.1} driver_cpu_s={:.2} driver_overhead_pct={:.2} \
             driver_peak_rss_mb={:.0} tasks={} frames={total_frames} load={}",
            cost.wall_s,
            cost.cpu_s,
            100.0 * cost.cpu_s / cost.wall_s,
            cost.peak_rss_mb,
            summary["executed"],
            load()
        );
        print_concurrency(&action_records(&cache), &seqs);
        total = cost;
    } else {
        let mut seen = BTreeSet::new();
        for (i, stage) in order.iter().enumerate() {
            let file = run.join(format!("pipeline-{i}-{stage}.toml"));
            std::fs::write(&file, with_stages(&full, &order[..=i])).unwrap();
            let l0 = load();
            let (cost, summary) = scaredc_run(
                &file,
                &["-j", &jobs_s],
                &run.join(format!("{i}-{stage}.log")),
            );
            assert_eq!(summary["failed"], 0, "{stage}: {summary}");
            seen.insert(stage.clone());
            println!(
                "full_scale stage={stage} seconds_per_frame={:.3} cpu_seconds_per_frame={:.3} \
                 frames={total_frames} peak_rss_mb={:.0} executed={} load={l0}..{}",
                cost.wall_s / total_frames,
                cost.cpu_s / total_frames,
                cost.peak_rss_mb,
                summary["executed"],
                load()
            );
            total.wall_s += cost.wall_s;
            total.cpu_s += cost.cpu_s;
            total.peak_rss_mb = total.peak_rss_mb.max(cost.peak_rss_mb);
        }
    }

    let step_cpu = colmap_step_cpu(&action_records(&cache));
    for (step, s) in colmap_steps(&out) {
        println!(
            "full_scale colmap_step={step} seconds_per_frame={:.3} cpu_seconds_per_frame={:.3} \
             (wall: COLMAP's own elapsed time; CPU: the action record's usage)",
            s / total_frames,
            step_cpu.get(&step).copied().unwrap_or(f64::NAN) / total_frames
        );
    }
    for (log, adjustments) in global_adjustments(&out) {
        for line in global_adjustment_lines(&adjustments) {
            println!("full_scale global_ba log={log} {line}");
        }
    }
    for seq in &seqs {
        let poses_file = out.join(seq.rel_dir()).join("scale/poses.json");
        let Ok(est) = MetricPoses::read_json(&poses_file) else {
            println!("full_scale accuracy seq={seq} refused_or_failed");
            continue;
        };
        let truth = read_ground_truth_poses(&data, *seq).unwrap();
        let acc = evaluate_poses(&est.frame_from_kf(), &truth, &Rigid3::identity()).unwrap();
        let mut from = vec![camera_centre(&Rigid3::identity())];
        let mut to = from.clone();
        for (frame, p) in &est.frames {
            from.push(camera_centre(&p.frame_from_kf));
            to.push(camera_centre(&truth[frame]));
        }
        let c = similarity_scale(&from, &to).unwrap();
        let e = acc.errors.unwrap();
        println!(
            "full_scale accuracy seq={seq} registered={}/{} centre_rmse_mm={:.4} \
             rotation_rmse_deg={:.4} scale_error_pct={:+.4}",
            acc.registered,
            acc.frames,
            e.centre_rmse_mm,
            e.rotation_rmse_deg,
            100.0 * (1.0 / c - 1.0)
        );
    }
    let (sizes, duplicate) = release_sizes(&out);
    let mb = |b: u64| b as f64 / 1e6 / total_frames;
    let mut release = 0;
    for (kind, bytes) in &sizes {
        println!("full_scale kind={kind:?} mb_per_frame={:.3}", mb(*bytes));
        if kind != "logs" {
            release += bytes;
        }
    }
    println!(
        "full_scale total_seconds_per_frame={:.3} total_cpu_seconds_per_frame={:.3} \
         release_mb_per_frame={:.3} duplicate_mb_per_frame={:.3} peak_rss_mb={:.0} \
         frames={total_frames} load={}",
        total.wall_s / total_frames,
        total.cpu_s / total_frames,
        mb(release),
        mb(duplicate),
        total.peak_rss_mb,
        load()
    );
}
