//! The hard cases real data has (`scaredc synth --case`), through the repo's
//! own `pipeline.toml` with real COLMAP: every sequence either gets camera
//! centres within 0.5 mm of the truth, with corrected labels better than
//! its kinematic ones, or is refused with a reason; none is published with
//! corrected labels worse than the kinematic ones. The figures printed are
//! the ones the guide quotes (`cargo test --test hard_cases -- --nocapture`).

mod common;

use std::path::Path;
use std::process::Command;

use scaredc::domain::geometry::Rigid3;
use scaredc::domain::pose_eval::evaluate_poses;
use scaredc::domain::scale::MetricPoses;
use scaredc::domain::synth::read_ground_truth_poses;
use scaredc::domain::types::SequenceId;
use serde_json::Value;

const CASES: [(u32, &str); 6] = [
    (1, "short_sweep"),
    (2, "low_texture"),
    (3, "specular"),
    (4, "blur"),
    (5, "occluder"),
    (6, "textureless"),
];

fn json(p: &Path) -> Value {
    let text = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&text).unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn every_hard_case_is_accurate_or_refused_and_never_worse_than_kinematic() {
    let tmp = tempfile::tempdir().unwrap();
    let gen_dir = tmp.path().join("gen");
    let mut args: Vec<String> = [
        "synth",
        "--out",
        gen_dir.to_str().unwrap(),
        "--datasets",
        "1",
        "--keyframes",
        "6",
        "--frames",
        "16",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for (k, case) in CASES {
        args.extend([
            "--case".to_string(),
            format!("dataset_1/keyframe_{k}={case}"),
        ]);
    }
    let out = Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .args(&args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dataset = gen_dir.join("dataset");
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

    println!(
        "| case | attempts | winner | centres (mm) | kinematic (mm) | spread | label score corrected / original | ladder s |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut refused = Vec::new();
    let mut problems: Vec<String> = Vec::new();
    for (k, case) in CASES {
        let seq = SequenceId::new(1, k);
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
                "| {case} | {} | refused | - | - | - | - | {ladder_s:.1} |",
                attempts.len()
            );
            println!("    refused: {why}");
            assert!(why.starts_with("refused: "), "{why}");
            assert!(
                incomplete.contains(&seq.rel_dir()),
                "{case}: refused but not listed as incomplete"
            );
            // Nothing that looks like a release.
            assert!(!dir.join("depth").exists(), "{case}: refused but has depth");
            refused.push(case);
            continue;
        }
        let poses = MetricPoses::read_json(&dir.join("scale/poses.json")).unwrap();
        let est = poses.frame_from_kf();
        let truth = read_ground_truth_poses(&dataset, seq).unwrap();
        let acc = evaluate_poses(&est, &truth, &Rigid3::identity()).unwrap();
        let e = acc.errors.expect("registered frames");
        let kin = evaluate_poses(
            &common::kinematic_poses(&dataset, seq),
            &truth,
            &Rigid3::identity(),
        )
        .unwrap()
        .errors
        .unwrap();
        let winner = reg["winner"].as_u64().unwrap() as usize;
        let spread = attempts[winner]["outcome"]["figures"]["scale_spread"]
            .as_f64()
            .unwrap();
        let log = json(&dir.join("frame_log.json"));
        let q = log["label_quality"].as_array().unwrap();
        let score = |key: &str| median(q.iter().filter_map(|f| f[key].as_f64()).collect());
        let (sc, so) = (score("corrected"), score("original"));
        println!(
            "| {case} | {} | {} | {:.3} | {:.3} | {spread:.4} | {sc:.3} / {so:.3} | {ladder_s:.1} |",
            attempts.len(),
            attempts[winner]["name"].as_str().unwrap(),
            e.centre_rmse_mm,
            kin.centre_rmse_mm,
        );
        if e.centre_rmse_mm >= 0.5 {
            problems.push(format!(
                "{case}: published with centres {:.3} mm from the truth",
                e.centre_rmse_mm
            ));
        }
        if e.centre_rmse_mm >= kin.centre_rmse_mm {
            problems.push(format!(
                "{case}: corrected poses {:.3} mm worse than kinematic {:.3} mm",
                e.centre_rmse_mm, kin.centre_rmse_mm
            ));
        }
        if sc < so {
            problems.push(format!(
                "{case}: corrected labels score {sc} < original {so}"
            ));
        }
        let acc_of = |v: &str| {
            release_summary["sequences"]
                .as_array()
                .unwrap()
                .iter()
                .find(|s| s["sequence"] == seq.rel_dir())
                .and_then(|s| s["depth_vs_true"][v]["abs_rel"].as_f64())
                .unwrap_or_else(|| panic!("{case}: no {v} depth accuracy"))
        };
        if acc_of("corrected") >= acc_of("original") {
            problems.push(format!(
                "{case}: corrected depth AbsRel {} not below original {}",
                acc_of("corrected"),
                acc_of("original")
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    assert!(
        refused.contains(&"textureless"),
        "the textureless sequence must be refused"
    );
}
