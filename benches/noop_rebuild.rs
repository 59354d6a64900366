//! No-op rebuild cost: 50 sequences x 500 frames (25,000 input files) copied
//! by one `command` task per sequence (25,000 outputs). Runs the pipeline
//! once, then times a second `scaredc run` that must execute nothing, and
//! prints `noop_rebuild_seconds=<x> inputs=<n> outputs=<m>`.
//! Target (issue 2): under 1 s on a 2-core machine.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

const SEQUENCES: (u32, u32) = (10, 5); // datasets x keyframes = 50 sequences
const FRAMES: u32 = 500;

const PIPELINE: &str = r#"
[pipeline]
dataset = "data"

[stages.copy]
kind = "command"
[stages.copy.params]
inputs = { frames = "frames/*.txt" }
command = "cp {input.frames} {out}/"
"#;

fn scaredc(dir: &Path, args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("scaredc runs");
    assert!(
        out.status.success(),
        "scaredc {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("run --json prints JSON")
}

fn main() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    std::fs::write(dir.join("pipeline.toml"), PIPELINE).unwrap();
    let mut inputs = 0;
    for d in 1..=SEQUENCES.0 {
        for k in 1..=SEQUENCES.1 {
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
    }
    let first = scaredc(dir, &["run", "--json"]);
    assert_eq!(first["executed"], 50, "the first run builds everything");

    let start = Instant::now();
    let second = scaredc(dir, &["run", "--json"]);
    let seconds = start.elapsed().as_secs_f64();
    assert_eq!(second["executed"], 0, "the second run is a no-op");

    let outputs = walk_files(&dir.join("out/copy"));
    println!("noop_rebuild_seconds={seconds:.3} inputs={inputs} outputs={outputs}");
}

fn walk_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                walk_files(&e.path())
            } else {
                1
            }
        })
        .sum()
}
