//! Per-task overhead of the SLURM executor on the cluster at `SLURM_CONF`
//! (the test cluster of `scripts/start-slurm.sh`): the same trivial tasks
//! run locally and on SLURM, and the difference is what SLURM costs.
//!
//! - latency: a chain of `CHAIN` dependent tasks (one job in flight at a
//!   time), so each task pays submission, scheduling, `exec-task` start-up
//!   and the driver's polling in full;
//! - throughput: `FAN` independent tasks at once (the node runs as many as
//!   it has cores);
//! - the median `sbatch` call of the fan-out, as the driver measured it.
//!
//! Prints `slurm_latency_per_task_s=… slurm_throughput_per_task_s=…
//! sbatch_median_ms=…` and the raw wall times. Run with
//! `cargo bench --bench slurm_overhead`.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

const CHAIN: usize = 6;
const FAN: u32 = 20;

/// Runs `scaredc run` in `dir`, checks it executed `tasks` tasks, returns
/// (wall seconds, stderr).
fn timed_run(dir: &Path, extra: &[&str], tasks: u64) -> (f64, String) {
    let start = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .args(["run", "--json"])
        .args(extra)
        .current_dir(dir)
        .output()
        .expect("scaredc runs");
    let secs = start.elapsed().as_secs_f64();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "scaredc run {extra:?} failed:\n{stderr}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(summary["executed"], tasks, "{summary}");
    (secs, stderr)
}

/// The `sbatch … ms per job (median)` figure of the driver's closing line.
fn sbatch_ms(stderr: &str) -> f64 {
    let (before, _) = stderr
        .split_once(" ms per job (median)")
        .expect("the slurm driver prints its sbatch median");
    before.rsplit(' ').next().unwrap().parse().unwrap()
}

/// (local seconds, slurm seconds, sbatch median ms) for one pipeline.
fn compare(pipeline: &str, sequences: u32, tasks: u64) -> (f64, f64, f64) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    std::fs::write(dir.join("pipeline.toml"), pipeline).unwrap();
    for k in 1..=sequences {
        let seq = dir.join(format!("data/dataset_1/keyframe_{k}"));
        std::fs::create_dir_all(&seq).unwrap();
        std::fs::write(seq.join("src.txt"), format!("{k}\n")).unwrap();
    }
    let (local, _) = timed_run(
        dir,
        &["-j", "2", "--out", "out-local", "--cache", "c-local"],
        tasks,
    );
    let (slurm, stderr) = timed_run(dir, &["--executor", "slurm"], tasks);
    (local, slurm, sbatch_ms(&stderr))
}

fn main() {
    // A chain of once-tasks s0 -> s1 -> ... each copying its upstream.
    let mut chain = String::from("[pipeline]\ndataset = \"data\"\n");
    for i in 0..CHAIN {
        chain.push_str(&format!(
            "[stages.s{i}]\nkind = \"command\"\n{}[stages.s{i}.params]\nper = \"once\"\ncommand = \"{} > {{out}}/x.txt\"\n",
            if i == 0 { String::new() } else { format!("after = [\"s{}\"]\n", i - 1) },
            if i == 0 { "echo start".to_string() } else { format!("cat {{upstream.s{}}}", i - 1) },
        ));
    }
    let (chain_local, chain_slurm, _) = compare(&chain, 1, CHAIN as u64);

    let fan = "[pipeline]\ndataset = \"data\"\n[stages.fan]\nkind = \"command\"\n\
               [stages.fan.params]\ninputs = { src = \"src.txt\" }\n\
               command = \"cat {input.src} > {out}/x.txt\"\n";
    let (fan_local, fan_slurm, fan_sbatch) = compare(fan, FAN, u64::from(FAN));

    let latency = (chain_slurm - chain_local) / CHAIN as f64;
    let throughput = (fan_slurm - fan_local) / f64::from(FAN);
    println!(
        "chain of {CHAIN}: local {chain_local:.2} s, slurm {chain_slurm:.2} s; \
         fan-out of {FAN}: local {fan_local:.2} s, slurm {fan_slurm:.2} s"
    );
    println!(
        "slurm_latency_per_task_s={latency:.3} slurm_throughput_per_task_s={throughput:.3} \
         sbatch_median_ms={fan_sbatch:.0}"
    );
}
