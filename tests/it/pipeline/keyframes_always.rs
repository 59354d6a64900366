//! Keyframes always (issue 23, point 4), through the real binary: among a
//! good sequence, one whose COLMAP the gate refuses (textureless) and one
//! with no video at all, every keyframe is published below `SEQ/keyframe/`,
//! is a `kind = keyframe` row of the split (counted as the paper counts
//! it), is counted by the summary and evaluated; the refused sequence
//! publishes no video frame. Real ffmpeg and COLMAP.

use crate::support;

use std::path::Path;
use std::process::Command;

use serde_json::Value;

const GOOD: &str = "dataset_1/keyframe_1";
const REFUSED: &str = "dataset_1/keyframe_2";
const KEYFRAME_ONLY: &str = "dataset_1/keyframe_3";

/// The SCARED stages with the release, the keyframe stage, the split and
/// the report after them, as in the repo's pipeline.toml.
const STAGES: &str = r#"
[stages.stereo]
kind = "stereo"
after = ["frames", "reproject"]

[stages.keyframe]
kind = "keyframe"

[stages.split]
kind = "split"
after = ["reproject", "stereo", "keyframe"]

[stages.eval]
kind = "eval"
after = ["frames", "reproject"]
[stages.eval.params]
truth = "auto"

[stages.report]
kind = "report"
after = ["eval", "scale", "reproject", "colmap", "keyframe"]
"#;

fn json(p: &support::Project, rel: &str) -> Value {
    serde_json::from_str(&p.read(rel)).unwrap()
}

/// The split CSV's rows as maps from column to value.
fn csv(p: &support::Project, split: &str) -> Vec<std::collections::BTreeMap<String, String>> {
    let text = p.read(&format!("out/splits/{split}.csv"));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            let fields: Vec<&str> = l.split(',').collect();
            assert_eq!(fields.len(), header.len(), "{l}");
            header
                .iter()
                .zip(fields)
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

#[test]
fn every_keyframe_is_published_split_counted_and_evaluated() {
    let p = support::Project::synth(
        &support::scared_pipeline("", STAGES),
        support::Synth::new("1", 3, 12).case(&format!("{REFUSED}=textureless")),
    );
    // No video (and so no truth: its binding names the video).
    let seq = p.path(&format!("synthetic/dataset/{KEYFRAME_ONLY}"));
    std::fs::remove_dir_all(seq.join("data")).unwrap();
    std::fs::remove_dir_all(seq.join("ground_truth")).unwrap();

    let out = p.output(&["run", "--json", "-j", "2"]);
    let run = support::Run(serde_json::from_slice(&out.stdout).unwrap());
    assert_eq!(out.status.code(), Some(1), "the refusal makes the status 1");
    assert_eq!(
        run.ids("refused"),
        [format!("colmap/{REFUSED}")],
        "{}",
        run.0
    );
    assert_eq!(run.count("failed"), 0, "{}", run.0);
    let executed = run.executed();
    for seq in [GOOD, REFUSED, KEYFRAME_ONLY] {
        for stage in ["keyframe", "eval"] {
            let id = format!("{stage}/{seq}");
            assert!(executed.contains(&id), "{id} did not run: {executed:?}");
        }
    }

    // Every keyframe's files are there; the refused sequence has no video frame.
    let kf_files = [
        "left.png",
        "right.png",
        "depth.exr",
        "scene_points.tiff",
        "intrinsics.yaml",
        "keyframe.json",
        "stereo/left.png",
        "stereo/right.png",
        "stereo/disparity.tiff",
        "stereo/depth.tiff",
        "stereo/mask.png",
        "stereo/rectification.yaml",
    ];
    for seq in [GOOD, REFUSED, KEYFRAME_ONLY] {
        for f in kf_files {
            let path = p.path(&format!("out/{seq}/keyframe/{f}"));
            assert!(path.is_file(), "{} is missing", path.display());
        }
    }
    for absent in [
        "frame_log.json",
        "rgb_frames",
        "depth",
        "stereo",
        "frame_data",
    ] {
        let path = p.path(&format!("out/{REFUSED}/{absent}"));
        assert!(!path.exists(), "{} exists", path.display());
    }
    assert!(p.path(&format!("out/{GOOD}/frame_log.json")).is_file());
    // The keyframe's depth is SCARED's structured light, valid where it is.
    let summary: Value = json(&p, &format!("out/{REFUSED}/keyframe/keyframe.json"));
    assert!(
        summary["valid_points"].as_u64().unwrap() > 1000,
        "{summary}"
    );
    assert!(
        summary["stereo"]["coverage"].as_f64().unwrap() > 0.3,
        "{summary}"
    );

    // The split: each keyframe a `keyframe` row, video rows of the good one only.
    let mut rows = csv(&p, "train");
    rows.extend(csv(&p, "val"));
    for seq in [GOOD, REFUSED, KEYFRAME_ONLY] {
        let kf: Vec<_> = rows
            .iter()
            .filter(|r| r["sequence"] == seq && r["kind"] == "keyframe")
            .collect();
        assert_eq!(kf.len(), 1, "{seq}: {kf:?}");
        assert_eq!(kf[0]["image"], format!("{seq}/keyframe/left.png"));
        assert_eq!(kf[0]["frame"], "000000");
        for col in [
            "left",
            "right",
            "depth",
            "disparity",
            "mask",
            "release_depth",
        ] {
            assert!(p.path(&format!("out/{}", kf[0][col])).is_file(), "{col}");
        }
        let video = rows
            .iter()
            .filter(|r| r["sequence"] == seq && r["kind"] == "video")
            .count();
        assert_eq!(video > 0, seq == GOOD, "{seq}: {video} video rows");
    }
    assert!(
        rows.iter()
            .all(|r| r["kind"] == "keyframe" || r["kind"] == "video")
    );
    // The plain lists hold the same rows, in the same order.
    let plain = p.read("out/splits/train.txt") + &p.read("out/splits/val.txt");
    let images: Vec<&str> = plain
        .lines()
        .map(|l| l.split(' ').nth(2).unwrap())
        .collect();
    let csv_images: Vec<&str> = rows.iter().map(|r| r["image"].as_str()).collect();
    assert_eq!(images, csv_images);
    // Counts as the paper's table: a sequence with no video frame counts its keyframe.
    let counts = p.read("out/splits/counts.csv");
    assert!(counts.contains("\n1_3,1,train\n"), "{counts}");
    assert!(counts.contains("\n1_2,1,val\n"), "{counts}");
    let report = json(&p, "out/splits/report.json");
    let incomplete = report["incomplete"].as_array().unwrap();
    assert_eq!(incomplete.len(), 1, "{report:#}");
    assert_eq!(incomplete[0]["sequence"], REFUSED);
    assert_eq!(incomplete[0]["part"], "video");
    assert_eq!(report["val_keyframes"], 1, "{report:#}");
    assert_eq!(report["train_keyframes"], 2, "{report:#}");

    // The summary: the refused sequence is incomplete, its keyframe counted.
    let summary = json(&p, "out/summary.json");
    let seqs = summary["sequences"].as_array().unwrap();
    for s in seqs {
        assert_eq!(s["keyframes"], 1, "{s}");
    }
    assert_eq!(summary["totals"]["keyframes"], 3, "{summary:#}");
    let refused = summary["incomplete"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["sequence"] == REFUSED)
        .expect("the refused sequence is listed");
    assert_eq!(refused["causes"][0]["status"], "refused", "{refused}");
    assert!(
        !refused["missing"].to_string().contains("keyframe"),
        "{refused}"
    );
    assert!(
        p.read("out/summary.md")
            .contains("video frames and 3 keyframes")
    );

    // Eval: the refused sequence's keyframe pair is scored (no video frame;
    // SGM is poor on a textureless image, so only that it was scored).
    let metrics = json(&p, &format!("out/{REFUSED}/eval/metrics.json"));
    assert_eq!(metrics["frames"].as_array().unwrap().len(), 0, "{metrics}");
    let kf = &metrics["variants"]["keyframes"]["disparity"];
    assert_eq!(kf["frames_used"], 1, "{kf}");
    assert_eq!(kf["frames"][0]["frame"], "keyframe", "{kf}");
    assert!(
        kf["frames"][0]["evaluated_pixels"].as_u64().unwrap() > 1000,
        "{kf}"
    );
    assert!(kf["pooled"]["epe"].as_f64().unwrap().is_finite(), "{kf}");
    // On the textured keyframes the matcher agrees with the structured light.
    for seq in [GOOD, KEYFRAME_ONLY] {
        let m = json(&p, &format!("out/{seq}/eval/metrics.json"));
        let epe = m["variants"]["keyframes"]["disparity"]["pooled"]["epe"].as_f64();
        assert!(epe.unwrap() < 1.0, "{seq}: keyframe EPE {epe:?}");
    }
    let per = json(&p, "out/eval/per_keyframe.json");
    let listed: Vec<&str> = per["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|r| r["sequence"].as_str())
        .collect();
    for seq in [GOOD, REFUSED, KEYFRAME_ONLY] {
        assert!(listed.contains(&seq), "{seq} not in {listed:?}");
    }

    // Provenance: the keyframe's depth goes back to the structured-light map alone.
    let prov: Value = serde_json::from_str(&p.ok(&[
        "provenance",
        &format!("out/{REFUSED}/keyframe/depth.exr"),
        "--json",
    ]))
    .unwrap();
    let root = &prov["records"][0];
    let inputs: Vec<&String> = root["inputs"].as_object().unwrap().keys().collect();
    assert_eq!(
        inputs,
        [&format!("{REFUSED}/left_depth_map.tiff")],
        "{prov:#}"
    );

    // The Python loader reads the keyframe rows (identity pose, no scores).
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("python");
    let loader = Command::new("python3")
        .arg(support::python_checker("test_loader.py"))
        .args([p.path("out"), python.clone()])
        .env("PYTHONPATH", &python)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&loader.stdout);
    assert!(
        loader.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&loader.stderr)
    );
    assert_eq!(stdout.trim(), format!("ok {} keyframes 3", rows.len()));

    // Nothing changed: nothing reruns.
    let again = p.output(&["run", "--json", "-j", "2"]);
    let again = support::Run(serde_json::from_slice(&again.stdout).unwrap());
    assert!(again.executed().is_empty(), "{:?}", again.executed());
}
