//! The release as a reader and a dataset host see it, on the repo's
//! `pipeline.toml` over a small synthetic dataset with one sequence that is
//! refused (textureless: no registration): the HTML report opened in real
//! headless Chromium (no console errors, every image loaded, every table
//! filled, every internal link resolving), and the Workflow Run RO-Crate
//! validated by `rocrate-validator` at the profile's REQUIRED level, read
//! back with `rocrate`, checked by `sha256sum -c`, and deterministic.
//!
//! Python, selenium, Chromium and the validators come from
//! `scripts/setup.sh`; a missing one fails the test saying so.
//! `SCAREDC_SCREENSHOT=path.png` also saves a screenshot of the page.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;

struct Fixture {
    project: support::Project,
    run: Value,
}

/// The repo's pipeline, run on `data/synthetic` (its default dataset).
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let pipeline = std::fs::read_to_string(support::repo().join("pipeline.toml")).unwrap();
        let project = support::Project::synth(
            &pipeline,
            support::Synth::new("1,6", 1, 12)
                .out("data/synthetic")
                .case("dataset_6/keyframe_1=textureless"),
        );
        let out = project.output(&["run", "--json", "-j", "2"]);
        let run: Value = serde_json::from_slice(&out.stdout).expect("run --json prints JSON");
        Fixture { project, run }
    })
}

fn python(script: &str, args: &[&Path]) -> String {
    let out = Command::new("python3")
        .arg(support::python_checker(script))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 ({e}): run scripts/setup.sh"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{script} failed (run scripts/setup.sh if a tool is missing):\nstdout:\n{stdout}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    stdout
}

fn last_json_line(text: &str) -> Value {
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .expect("a JSON line");
    serde_json::from_str(line).unwrap()
}

#[test]
fn the_run_publishes_one_sequence_and_refuses_the_textureless_one() {
    let f = fixture();
    assert_eq!(f.run["failed"], 0, "{}", f.run);
    assert_eq!(f.run["refused"], 1, "{}", f.run);
    let page = f.project.read("out/report/index.html");
    assert!(
        page.contains("dataset_6/keyframe_1</a></td><td>colmap refused: no registration passed")
    );
    assert!(page.contains("registered <b>12 of 12</b> frames"), "{page}");
    // The paper's frame counts beside ours: the synthetic sequences are none
    // of SCARED's, whatever their names (they carry their own ground truth).
    assert!(
        page.contains("published <b>12</b> frames (as the SCARED-C paper counts them); the paper's table: <b>not a SCARED sequence (synthetic)</b>"),
        "{page}"
    );
    let summary = f.project.read("out/summary.md");
    assert!(
        summary.contains("| Published (as the paper counts) | SCARED-C paper |"),
        "{summary}"
    );
    let json: Value = serde_json::from_str(&f.project.read("out/summary.json")).unwrap();
    let good = &json["sequences"][0];
    assert_eq!(good["sequence"], "dataset_1/keyframe_1", "{json}");
    assert_eq!(
        good["paper_note"], "not a SCARED sequence (synthetic)",
        "{json}"
    );
    assert!(good["paper_frames"].is_null(), "{json}");
    // The refused one too (it has no frame with ground truth, the dataset does).
    assert_eq!(
        json["sequences"][1]["paper_note"], "not a SCARED sequence (synthetic)",
        "{json}"
    );
}

/// The stereo witness on the repo's pipeline (issue 24): every registered
/// frame of the published sequence has its labels' stereo agreement in
/// `frame_log.json`, the corrected one within the default bound of the
/// keyframe's reference (`stereo_reference`, in the summary too) and of the
/// rig (none excluded for it: realistic scan error and sensor noise, a real
/// COLMAP scale); the calibration check passed for the healthy sequence and is in
/// the summary and on the page beside the photometric score.
#[test]
fn every_published_frame_agrees_with_its_stereo_depth_and_the_calibration_passes() {
    let f = fixture();
    let log: Value =
        serde_json::from_str(&f.project.read("out/dataset_1/keyframe_1/frame_log.json")).unwrap();
    let registered = log["registered"].as_array().unwrap();
    let stereo = log["stereo_agreement"].as_array().unwrap();
    assert_eq!(stereo.len(), registered.len(), "{log}");
    assert!(registered.len() >= 10, "{log}");
    let bound = 1.015f64.ln();
    // The reference every frame is judged against: the keyframe pair's
    // scan / stereo (the synthetic rig is true, so it is near 1 too).
    let reference = &log["stereo_reference"];
    assert_eq!(reference["source"], "keyframe", "{log}");
    assert!(reference["count"].as_u64().unwrap() >= 100, "{reference}");
    let r_kf = reference["median_ratio"].as_f64().unwrap();
    assert!(r_kf.ln().abs() <= bound, "{reference}");
    for s in stereo {
        let c = &s["corrected"];
        let r = c["median_ratio"].as_f64().unwrap();
        println!(
            "frame {}: corrected {c}, original {}",
            s["frame"], s["original"]
        );
        assert!(c["count"].as_u64().unwrap() >= 100, "{s}");
        assert!(
            r.ln().abs() <= bound,
            "frame {}: corrected / stereo {r}",
            s["frame"]
        );
        let relative = (r / r_kf).ln().abs();
        assert!(
            relative <= bound,
            "frame {}: {r} against {r_kf}",
            s["frame"]
        );
        assert!(s["original"]["median_ratio"].as_f64().is_some(), "{s}");
    }
    let excluded = log["excluded"].as_array().unwrap();
    assert!(
        excluded
            .iter()
            .all(|e| !e["reason"].as_str().unwrap().starts_with("stereo")),
        "{log}"
    );
    let kf: Value = serde_json::from_str(
        &f.project
            .read("out/dataset_1/keyframe_1/keyframe/keyframe.json"),
    )
    .unwrap();
    assert_eq!(kf["calibration_check"]["passed"], true, "{kf}");
    let summary = f.project.read("out/summary.md");
    assert!(summary.contains("## Stereo witness"), "{summary}");
    assert!(
        summary.contains("| dataset_1/keyframe_1 | passed |"),
        "{summary}"
    );
    assert!(
        summary.contains(&format!("| {r_kf:.4} (keyframe) |")),
        "{summary}"
    );
    let page = f.project.read("out/report/index.html");
    assert!(page.contains("Calibration check (keyframe pair"), "{page}");
    assert!(
        page.contains("Stereo agreement (label / the frame"),
        "{page}"
    );
}

#[test]
fn the_report_loads_cleanly_in_headless_chromium() {
    let f = fixture();
    let index = f.project.path("out/report/index.html");
    let shot = std::env::var_os("SCAREDC_SCREENSHOT").map(PathBuf::from);
    let mut args = vec![index.as_path()];
    if let Some(s) = &shot {
        args.push(s.as_path());
    }
    let summary = last_json_line(&python("check_report.py", &args));
    // 3 overlays and 3 error maps of the one published sequence.
    assert_eq!(summary["images"], 6, "{summary}");
    // Headline, per keyframe, the registration ladder, incomplete sequences.
    assert_eq!(summary["tables"].as_array().unwrap().len(), 4, "{summary}");
    assert!(
        summary["links_checked"].as_u64().unwrap() >= 30,
        "{summary}"
    );
    assert_eq!(summary["console_errors"], 0);
    // The figure boxes were measured (the overlap check is in check_report.py):
    // the published sequence's four panels, the refused one's, the thumbnails.
    assert!(summary["boxes_checked"].as_u64().unwrap() >= 8, "{summary}");
    if let Some(s) = shot {
        assert!(
            std::fs::metadata(&s).unwrap().len() > 10_000,
            "{}",
            s.display()
        );
    }
}

#[test]
fn the_crate_validates_reads_back_and_its_checksums_hold() {
    let f = fixture();
    let out = f.project.path("out");
    let cache = tempfile::tempdir().unwrap();
    let text = python("validate_rocrate.py", &[&out, &cache.path().join("http")]);
    assert!(
        text.contains("RO-Crate is a valid workflow-run-crate-0.5"),
        "{text}"
    );
    let read_back = last_json_line(&text);
    assert_eq!(read_back["main_entity"], "pipeline.toml");
    // The release plus one per materialised task (refused ones included).
    let tasks = std::fs::read_dir(out.join(".scaredc/tasks"))
        .unwrap()
        .count() as u64;
    assert_eq!(read_back["create_actions"].as_u64().unwrap(), tasks + 1);

    let sums = Command::new("sha256sum")
        .args(["-c", "--quiet", "SHA256SUMS"])
        .current_dir(&out)
        .output()
        .unwrap();
    assert!(
        sums.status.success(),
        "{}",
        String::from_utf8_lossy(&sums.stdout)
    );
    let listed = f.project.read("out/SHA256SUMS").lines().count();
    assert!(listed > 100, "{listed} files in SHA256SUMS");
}

#[test]
fn release_metadata_is_deterministic_and_in_no_task_key() {
    let f = fixture();
    let before = f.project.read("out/ro-crate-metadata.json");
    let sums = f.project.read("out/SHA256SUMS");
    // A rerun executes nothing (the metadata entered no key) and writes the
    // same bytes; so does `provenance --format ro-crate`.
    let out = f.project.output(&["run", "--json", "-j", "2"]);
    let rerun: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(rerun["executed"], 0, "{rerun}");
    assert_eq!(f.project.read("out/ro-crate-metadata.json"), before);
    let printed = f.project.ok(&["provenance", "--format", "ro-crate", "out"]);
    let printed: Value = serde_json::from_str(&printed).unwrap();
    assert_eq!(printed, serde_json::from_str::<Value>(&before).unwrap());
    assert_eq!(f.project.read("out/SHA256SUMS"), sums);
    assert!(!sums.contains("ro-crate-metadata.json"));
}
