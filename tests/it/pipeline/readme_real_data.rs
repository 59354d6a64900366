//! The README's real-data command, replayed as a new user would run it: the
//! repo's own `pipeline.toml`, unchanged, on a SCARED-layout dataset in
//! another directory, without ground truth, from another working directory.
//! Real ffmpeg and COLMAP.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// The real-data line of README.md, as words.
fn readme_command() -> Vec<String> {
    let readme = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md"))
        .expect("README.md");
    let line = readme
        .lines()
        .find(|l| l.starts_with("scaredc ") && l.contains("--dataset /data/SCARED "))
        .expect("README.md has a `scaredc ... --dataset /data/SCARED ...` line");
    line.split_whitespace().map(str::to_string).collect()
}

struct Replay {
    _tmp: tempfile::TempDir,
    dataset: PathBuf,
    out: PathBuf,
    cache: PathBuf,
    elsewhere: PathBuf,
}

impl Replay {
    /// A synthetic dataset of `keyframes` sequences of dataset 1 with the
    /// hard `cases` (`--case` values), its truth removed.
    fn new(keyframes: u32, cases: &[&str]) -> Self {
        let tmp = tempfile::tempdir().unwrap();
        let synth = (cases.iter()).fold(
            support::Synth::new("1", keyframes, 16).out("gen"),
            |s, c| s.case(c),
        );
        let dataset = synth.generate(tmp.path());
        // A real dataset has no truth.
        for k in 1..=keyframes {
            let truth = dataset.join(format!("dataset_1/keyframe_{k}/ground_truth"));
            std::fs::remove_dir_all(&truth).unwrap();
        }
        let elsewhere = tmp.path().join("elsewhere");
        std::fs::create_dir_all(&elsewhere).unwrap();
        Replay {
            dataset,
            out: tmp.path().join("release"),
            cache: tmp.path().join("scaredc-cache"),
            elsewhere,
            _tmp: tmp,
        }
    }

    /// The README's words with its placeholder paths replaced by ours.
    fn args(&self) -> Vec<String> {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        let words = readme_command();
        assert_eq!(words[0], "scaredc");
        words[1..]
            .iter()
            .map(|w| match w.as_str() {
                "scaredc/pipeline.toml" => repo.join("pipeline.toml").display().to_string(),
                "/data/SCARED" => self.dataset.display().to_string(),
                "/data/SCARED-C" => self.out.display().to_string(),
                "/data/scaredc-cache" => self.cache.display().to_string(),
                other => {
                    assert!(!other.starts_with('/'), "README path {other} not replayed");
                    other.to_string()
                }
            })
            .collect()
    }

    fn scaredc(&self, args: &[String]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_scaredc"))
            .args(args)
            .current_dir(&self.elsewhere)
            .env_remove("RUST_LOG")
            .output()
            .unwrap()
    }

    /// `scaredc -p PIPELINE <cmd...> --dataset D --out O --cache C`.
    fn tool(&self, cmd: &[&str]) -> std::process::Output {
        let run = self.args();
        let pos = run.iter().position(|w| w == "run").unwrap();
        let mut args: Vec<String> = run[..pos].to_vec();
        args.extend(cmd.iter().map(|s| s.to_string()));
        for flag in ["--dataset", "--out", "--cache"] {
            let i = run.iter().position(|w| w == flag).unwrap();
            args.extend([run[i].clone(), run[i + 1].clone()]);
        }
        self.scaredc(&args)
    }

    fn json(&self, rel: &str) -> Value {
        let p = self.out.join(rel);
        let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        serde_json::from_str(&text).unwrap()
    }
}

fn text(o: &std::process::Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn readme_real_data_command_builds_a_complete_release_without_truth() {
    let r = Replay::new(2, &[]);
    let out = r.scaredc(&r.args());
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(" 0 refused, 0 failed, 0 skipped"),
        "{}",
        text(&out)
    );
    // Nothing was written beside the repo's pipeline file or in the cwd.
    assert_eq!(std::fs::read_dir(&r.elsewhere).unwrap().count(), 0);

    let summary = r.json("summary.json");
    assert_eq!(summary["incomplete"], serde_json::json!([]), "{summary:#}");
    let seqs = summary["sequences"].as_array().unwrap();
    assert_eq!(seqs.len(), 2);
    for s in seqs {
        assert_eq!(s["frames_registered"], 16, "{s}");
        assert_eq!(s["depth_vs_true"], serde_json::json!({}), "{s}");
    }
    let headline = r.json("eval/headline.json");
    let variants: Vec<&str> = headline["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| row["variant"].as_str().unwrap())
        .collect();
    assert_eq!(variants, ["original", "corrected", "keyframes"]);
    let split = r.json("splits/report.json");
    assert_eq!(split["incomplete"], serde_json::json!([]));
    let pairs = split["train_pairs"].as_u64().unwrap() + split["val_pairs"].as_u64().unwrap();
    assert_eq!(pairs, 32, "{split}");

    // The data chose the SIFT octave, and explain says so.
    let ex = r.tool(&["explain", "colmap/dataset_1/keyframe_1"]);
    assert!(ex.status.success(), "{}", text(&ex));
    let ex = String::from_utf8_lossy(&ex.stdout);
    assert!(
        ex.contains("first_octave: auto -> -1 (image 320x256)"),
        "{ex}"
    );
    assert!(
        ex.contains("max_image_size: auto -> 1280 (image 320x256)"),
        "{ex}"
    );
    // The cost params keep the thorough set below 960 px (GUIDE section 8).
    for line in [
        "overlap: auto -> 10 (image 320x256)",
        "max_num_features: auto -> 4096 (image 320x256)",
        "ba_global_max_refinements: auto -> \"colmap's default\" (image 320x256)",
        "ba_global_function_tolerance: auto -> \"colmap's default\" (image 320x256)",
        // Resolved from the frame count when the task runs (GUIDE section 10).
        "map_every: auto -> \"1 below 300 frames, 3 from 300\" (the frame count, when the task runs)",
    ] {
        assert!(ex.contains(line), "{line} in {ex}");
    }
    // Which attempt of the ladder won, and why.
    assert!(
        ex.contains("result    attempt 0 (as configured): registered 16 of 16, scale-ratio spread"),
        "{ex}"
    );
    assert!(ex.contains(": passed <- published"), "{ex}");
    let ex = r.tool(&["explain", "eval/dataset_1/keyframe_1"]);
    let ex = String::from_utf8_lossy(&ex.stdout);
    assert!(
        ex.contains("sgm.max_disp: auto -> 64 (image 320x256)"),
        "{ex}"
    );
    assert!(
        ex.contains("sgm.scale: auto -> 1.0 (image 320x256)"),
        "{ex}"
    );

    // Run again: everything is cached.
    let again = r.scaredc(&r.args());
    assert!(again.status.success(), "{}", text(&again));
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("0 executed"),
        "{}",
        text(&again)
    );
}

#[test]
fn a_textureless_sequence_among_good_ones_is_refused_alone_and_listed() {
    let r = Replay::new(3, &["dataset_1/keyframe_3=textureless"]);
    let out = r.scaredc(&r.args());
    // The release is incomplete, and the exit status says so.
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let bad = "colmap/dataset_1/keyframe_3";
    let refused_line = stdout
        .lines()
        .find(|l| l.starts_with(&format!("REFUSED  {bad}:")))
        .unwrap_or_else(|| panic!("{bad} not refused:\n{}", text(&out)));
    assert!(
        refused_line.contains("no registration passed the quality gate"),
        "{refused_line}"
    );
    assert!(stdout.contains(" 1 refused, 0 failed, "), "{}", text(&out));
    // Only the bad sequence's tasks were skipped; the rest of the release is there.
    for line in stdout.lines().filter(|l| l.starts_with("skipped")) {
        assert!(line.contains("dataset_1/keyframe_3"), "{line}");
    }
    let summary = r.json("summary.json");
    let incomplete = summary["incomplete"].as_array().unwrap();
    assert_eq!(incomplete.len(), 1, "{summary:#}");
    assert_eq!(incomplete[0]["sequence"], "dataset_1/keyframe_3");
    let cause = &incomplete[0]["causes"][0];
    assert_eq!(cause["stage"], "colmap", "{cause}");
    assert_eq!(cause["status"], "refused", "{cause}");
    let md = std::fs::read_to_string(r.out.join("summary.md")).unwrap();
    assert!(
        md.contains("- dataset_1/keyframe_3: colmap refused: no registration passed"),
        "{md}"
    );
    let good: Vec<&Value> = summary["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|s| s["frames_registered"] == 16)
        .collect();
    assert_eq!(good.len(), 2, "{summary:#}");
    assert!(r.out.join("eval/headline.json").is_file());
    let split = r.json("splits/report.json");
    assert_eq!(split["incomplete"][0]["sequence"], "dataset_1/keyframe_3");
    assert_eq!(split["incomplete"][0]["cause"]["stage"], "colmap");
    // 16 + 16 video frames, and the refused sequence's keyframe (it needs
    // no pose) counts 1, as the paper counts a sequence without video frames.
    assert_eq!(
        split["train_pairs"].as_u64().unwrap() + split["val_pairs"].as_u64().unwrap(),
        33
    );
    assert_eq!(split["incomplete"][0]["part"], "video");
    assert!(
        r.out
            .join("dataset_1/keyframe_3/keyframe/depth.exr")
            .is_file()
    );
    // The evidence of the refusal is published; no model, no labels.
    let reg = r.json("dataset_1/keyframe_3/colmap/registration.json");
    assert_eq!(reg["winner"], Value::Null);
    assert!(reg["attempts"].as_array().unwrap().len() >= 2, "{reg:#}");
    assert!(!r.out.join("dataset_1/keyframe_3/colmap/sparse/0").exists());
    assert!(!r.out.join("dataset_1/keyframe_3/depth").exists());

    let ex = r.tool(&["explain", bad]);
    let ex = String::from_utf8_lossy(&ex.stdout);
    assert!(
        ex.contains("result    refused: no registration passed"),
        "{ex}"
    );
    assert!(
        ex.contains("result    attempt 0 (as configured): failed: "),
        "{ex}"
    );
    assert!(
        ex.contains("result    no attempt published: the sequence is refused"),
        "{ex}"
    );

    // A rerun recomputes nothing (the refusal is cached) and still says 1.
    let again = r.scaredc(&r.args());
    assert_eq!(again.status.code(), Some(1), "{}", text(&again));
    assert!(
        String::from_utf8_lossy(&again.stdout).contains("0 executed"),
        "{}",
        text(&again)
    );
}
