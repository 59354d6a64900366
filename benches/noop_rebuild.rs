//! No-op rebuild cost against the stat floor, at two sizes.
//!
//! Per size: `S` sequences x 500 frames of input files, copied by one
//! `command` task per sequence (as many outputs). Runs the pipeline once,
//! then, interleaved three times: a second `scaredc run` that must execute
//! nothing (a child process: wall time, and its own peak RSS from
//! `wait4(2)`'s rusage, `ru_maxrss` of that child alone), and a bare walk
//! of the same trees in this process (`read_dir` + `symlink_metadata` of
//! every entry of `data/` and `out/`: the inputs, the outputs and the
//! out tree's state files). Prints per size
//!
//! `noop_rebuild inputs=N outputs=M noop_seconds=X stat_walk_seconds=Y ratio=X/Y noop_peak_rss_mb=R`
//!
//! (medians of the three; RSS the largest), then `noop_linearity` (the
//! no-op time per input at the large size over that at the small one: 1.0
//! is linear). Goals (issue 28): ratio <= 2, RSS <= 64 MB at 25,000 inputs,
//! linear to 250,000. `NOOP_SIZES=50,500` sets the sequence counts.

use std::io::Read as _;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

const FRAMES: u32 = 500;
/// Keyframes per dataset: sequences are `dataset_{d}/keyframe_{k}`.
const KEYFRAMES: u32 = 5;
const ROUNDS: usize = 3;

const PIPELINE: &str = r#"
[pipeline]
dataset = "data"

[stages.copy]
kind = "command"
[stages.copy.params]
inputs = { frames = "frames/*.txt" }
command = "cp {input.frames} {out}/"
"#;

/// A `scaredc` child: its stdout, wall seconds and peak RSS (MB).
fn scaredc(dir: &Path, args: &[&str]) -> (serde_json::Value, f64, f64) {
    let err_path = dir.join("bench-stderr.txt");
    let start = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .expect("scaredc runs");
    let mut stdout = Vec::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_end(&mut stdout)
        .unwrap();
    // wait4, not Child::wait: its rusage is this child's alone (the
    // RUSAGE_CHILDREN maximum would include the first, full run).
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value, and wait4 writes it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: the pid is our unreaped child; both pointers are valid.
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    let seconds = start.elapsed().as_secs_f64();
    assert_eq!(pid, child.id() as i32, "wait4 failed");
    assert!(
        libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0,
        "scaredc {args:?} failed:\n{}",
        std::fs::read_to_string(&err_path).unwrap_or_default()
    );
    let json = serde_json::from_slice(&stdout).expect("run --json prints JSON");
    // ru_maxrss is in KiB on Linux.
    (json, seconds, usage.ru_maxrss as f64 / 1024.0)
}

/// `read_dir` + `symlink_metadata` of every entry below `dir`; returns the
/// number of files.
fn stat_walk(dir: &Path) -> usize {
    let mut files = 0;
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let m = std::fs::symlink_metadata(&p).unwrap();
            if m.is_dir() {
                stack.push(p);
            } else {
                files += 1;
            }
        }
    }
    files
}

fn make_dataset(dir: &Path, sequences: u32) -> usize {
    std::fs::write(dir.join("pipeline.toml"), PIPELINE).unwrap();
    let mut inputs = 0;
    for s in 0..sequences {
        let (d, k) = (s / KEYFRAMES + 1, s % KEYFRAMES + 1);
        let frames = dir.join(format!("data/dataset_{d}/keyframe_{k}/frames"));
        std::fs::create_dir_all(&frames).unwrap();
        for f in 0..FRAMES {
            std::fs::write(
                frames.join(format!("{f:06}.txt")),
                format!("dataset {d} keyframe {k} frame {f}\n"),
            )
            .unwrap();
            inputs += 1;
        }
    }
    inputs
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One size: (inputs, no-op seconds).
fn bench(sequences: u32) -> (usize, f64) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let inputs = make_dataset(dir, sequences);
    let (first, _, _) = scaredc(dir, &["run", "--json"]);
    assert_eq!(
        first["executed"], sequences,
        "the first run builds everything"
    );

    let (mut noop, mut walk, mut rss) = (Vec::new(), Vec::new(), 0f64);
    let mut outputs = 0;
    for _ in 0..ROUNDS {
        let (second, seconds, mb) = scaredc(dir, &["run", "--json"]);
        assert_eq!(second["executed"], 0, "the second run is a no-op");
        noop.push(seconds);
        rss = rss.max(mb);
        let start = Instant::now();
        let walked = stat_walk(&dir.join("data")) + stat_walk(&dir.join("out"));
        walk.push(start.elapsed().as_secs_f64());
        assert!(walked > 2 * inputs, "{walked} files walked");
        outputs = stat_walk(&dir.join("out/copy"));
    }
    let (noop, walk) = (median(noop), median(walk));
    println!(
        "noop_rebuild inputs={inputs} outputs={outputs} noop_seconds={noop:.3} \
stat_walk_seconds={walk:.3} ratio={:.2} noop_peak_rss_mb={rss:.1}",
        noop / walk
    );
    (inputs, noop)
}

fn main() {
    let sizes: Vec<u32> = std::env::var("NOOP_SIZES")
        .unwrap_or_else(|_| "50,500".into())
        .split(',')
        .map(|s| s.trim().parse().expect("NOOP_SIZES: sequence counts"))
        .collect();
    let results: Vec<(usize, f64)> = sizes.iter().map(|&s| bench(s)).collect();
    if let (Some(small), Some(large)) = (results.first(), results.last())
        && large.0 > small.0
    {
        let per = |r: &(usize, f64)| r.1 / r.0 as f64;
        println!(
            "noop_linearity inputs={}..{} per_input_ratio={:.2}",
            small.0,
            large.0,
            per(large) / per(small)
        );
    }
}
