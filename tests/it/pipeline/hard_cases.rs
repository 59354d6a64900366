//! The hard cases real data has (`scaredc synth --case`), with SCARED's
//! structured-light noise on the keyframe scans (the synth default), through
//! the repo's own `pipeline.toml` with real COLMAP, two seeds per case (two
//! datasets: each sequence draws its own tissue, path and noise). Each case
//! has its expected outcome, asserted for every seed:
//! - healthy, short sweep, specular, occluder: **published**, camera centres
//!   within 0.5 mm of the truth and below the kinematic error, corrected
//!   depth closer to the truth than the original;
//! - low texture, blur: published below the kinematic error, or refused
//!   (the keyframe evidence cannot tell their 0.2-1.1 mm models from healthy
//!   ones at real noise: docs/GUIDE.md, section 8);
//! - textureless: refused, no video frame published, its keyframe in the split.
//!
//! The figures printed are the ones the guide quotes
//! (`cargo test --test it hard_cases -- --nocapture`).

use crate::support;

use std::path::Path;
use std::process::Command;

use scaredc::domain::core::geometry::Rigid3;
use scaredc::domain::core::types::SequenceId;
use scaredc::domain::eval::poses::evaluate_poses;
use scaredc::domain::scale::recover::MetricPoses;
use scaredc::domain::synth::read_ground_truth_poses;
use serde_json::Value;

/// keyframe -> case; keyframe 7 is a healthy sequence.
const CASES: [(u32, &str); 7] = [
    (1, "short_sweep"),
    (2, "low_texture"),
    (3, "specular"),
    (4, "blur"),
    (5, "occluder"),
    (6, "textureless"),
    (7, "healthy"),
];
/// One sequence of each case per dataset: two seeds of every case.
const DATASETS: [u32; 2] = [1, 2];

#[derive(Clone, Copy, PartialEq, Debug)]
enum Expected {
    Published,
    PublishedOrRefused,
    Refused,
}

fn expected(case: &str) -> Expected {
    match case {
        "low_texture" | "blur" => Expected::PublishedOrRefused,
        "textureless" => Expected::Refused,
        _ => Expected::Published,
    }
}

fn json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

#[test]
fn every_hard_case_has_its_expected_outcome_on_noisy_scans_over_two_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    let mut synth = support::Synth::new("1,2", 7, 12).out("gen");
    for d in DATASETS {
        for (k, case) in CASES.iter().filter(|c| c.1 != "healthy") {
            synth = synth.case(&format!("dataset_{d}/keyframe_{k}={case}"));
        }
    }
    let dataset = synth.generate(tmp.path());
    let release = tmp.path().join("release");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let run = Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .arg("-p")
        .arg(repo.join("pipeline.toml"))
        .args(["run", "--json", "-j", "2"])
        .arg("--dataset")
        .arg(&dataset)
        .arg("--out")
        .arg(&release)
        .arg("--cache")
        .arg(tmp.path().join("cache"))
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    let summary: Value = serde_json::from_slice(&run.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {}\n{}",
            String::from_utf8_lossy(&run.stdout),
            String::from_utf8_lossy(&run.stderr)
        )
    });
    let status_of = |id: &str| -> (String, String) {
        let t = summary["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["id"] == id)
            .unwrap_or_else(|| panic!("no task {id}"));
        (
            t["status"].as_str().unwrap().to_string(),
            t["reason"].as_str().unwrap().to_string(),
        )
    };
    assert_eq!(summary["failed"], 0, "{summary:#}");
    let release_summary = json(&release.join("summary.json"));
    let incomplete: Vec<String> = release_summary["incomplete"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["sequence"].as_str().unwrap().to_string())
        .collect();

    let split_rows = std::fs::read_to_string(release.join("splits/train.csv")).unwrap()
        + &std::fs::read_to_string(release.join("splits/val.csv")).unwrap();

    println!(
        "| case | seq | attempts | winner | centres (mm) | kinematic (mm) | spread / excess | AbsRel corrected / original | ladder s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let mut problems: Vec<String> = Vec::new();
    let mut published = 0;
    for d in DATASETS {
        for (k, case) in CASES {
            let seq = SequenceId::new(d, k);
            let want = expected(case);
            let dir = release.join(seq.rel_dir());
            let reg = json(&dir.join("colmap/registration.json"));
            let attempts = reg["attempts"].as_array().unwrap();
            let timings =
                json(&release.join(format!("logs/colmap/{}/ladder_timings.json", seq.rel_dir())));
            let ladder_s: f64 = timings
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t["seconds"].as_f64().unwrap())
                .sum();
            // Every sequence's keyframe is published, refused or not, and
            // is a split row wherever the split takes the sequence (the
            // paper preset names SCARED's sequences only).
            if !dir.join("keyframe/depth.exr").is_file() {
                problems.push(format!("{case} {seq}: keyframe not published"));
            }
            let rows_of = |kind: &str| {
                (split_rows.lines())
                    .filter(|l| l.starts_with(&format!("{},", seq.rel_dir())) && l.ends_with(kind))
                    .count()
            };
            if rows_of(",video") > 0 && rows_of(",keyframe") != 1 {
                problems.push(format!(
                    "{case} {seq}: no keyframe row beside its video rows"
                ));
            }
            let (colmap_status, colmap_reason) = status_of(&format!("colmap/{}", seq.rel_dir()));
            let (reproject_status, reproject_reason) =
                status_of(&format!("reproject/{}", seq.rel_dir()));
            if colmap_status == "refused" || reproject_status == "refused" {
                let why = if colmap_status == "refused" {
                    colmap_reason
                } else {
                    reproject_reason
                };
                println!(
                    "| {case} | {seq} | {} | refused | - | - | - | - | {ladder_s:.1} |",
                    attempts.len()
                );
                println!("    refused: {why}");
                assert!(why.starts_with("refused: "), "{why}");
                assert!(
                    incomplete.contains(&seq.rel_dir()),
                    "{case}: refused but not listed as incomplete"
                );
                // Nothing that looks like a release of its video frames.
                assert!(!dir.join("depth").exists(), "{case}: refused but has depth");
                if want == Expected::Published {
                    problems.push(format!("{case} {seq}: refused, expected published: {why}"));
                }
                continue;
            }
            published += 1;
            if want == Expected::Refused {
                problems.push(format!("{case} {seq}: published, expected refused"));
            }
            let poses = MetricPoses::read_json(&dir.join("scale/poses.json")).unwrap();
            let est = poses.frame_from_kf();
            let truth = read_ground_truth_poses(&dataset, seq).unwrap();
            let acc = evaluate_poses(&est, &truth, &Rigid3::identity()).unwrap();
            let e = acc.errors.expect("registered frames");
            let kin = evaluate_poses(
                &support::kinematic_poses(&dataset, seq),
                &truth,
                &Rigid3::identity(),
            )
            .unwrap()
            .errors
            .unwrap();
            let winner = reg["winner"].as_u64().unwrap() as usize;
            let figures = &attempts[winner]["outcome"]["figures"];
            let spread = figures["scale_spread"].as_f64().unwrap();
            let excess = figures["evidence"]["excess_spread"].as_f64().unwrap();
            let acc_of = |v: &str| {
                release_summary["sequences"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|s| s["sequence"] == seq.rel_dir())
                    .and_then(|s| s["depth_vs_true"][v]["abs_rel"].as_f64())
                    .unwrap_or_else(|| panic!("{case}: no {v} depth accuracy"))
            };
            let (ac, ao) = (acc_of("corrected"), acc_of("original"));
            println!(
                "| {case} | {seq} | {} | {} | {:.3} | {:.3} | {spread:.4} / {excess:.4} | {ac:.4} / {ao:.4} | {ladder_s:.1} |",
                attempts.len(),
                attempts[winner]["name"].as_str().unwrap(),
                e.centre_rmse_mm,
                kin.centre_rmse_mm,
            );
            if want == Expected::Published && e.centre_rmse_mm >= 0.5 {
                problems.push(format!(
                    "{case} {seq}: published with centres {:.3} mm from the truth",
                    e.centre_rmse_mm
                ));
            }
            if e.centre_rmse_mm >= kin.centre_rmse_mm {
                problems.push(format!(
                    "{case} {seq}: corrected poses {:.3} mm not better than kinematic {:.3} mm",
                    e.centre_rmse_mm, kin.centre_rmse_mm
                ));
            }
            // A low-texture or blurred model is published for its poses
            // (below kinematic); its scale is 2-3 % off, so its depth may be
            // no better than the original's, but not clearly worse.
            let depth_bound = if want == Expected::Published {
                1.0
            } else {
                1.25
            };
            if ac >= depth_bound * ao {
                problems.push(format!(
                    "{case} {seq}: corrected depth AbsRel {ac} not below original {ao}"
                ));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    // Four cases of two seeds must be published: not a pass by refusing all.
    assert!(published >= 8, "only {published} sequences published");
}
