//! The `eval` and `report` stages through the real binary on a keyframe-only
//! sequence (SCARED's keyframe 5 often has no video): no COLMAP, no scale,
//! no reprojection, so only the keyframe pair is evaluated, and the report
//! says what the sequence lacks instead of dropping it.

use crate::support;

use serde_json::Value;

fn keyframe_only_project() -> support::Project {
    let p = support::Project::synth(
        &support::scared_pipeline("", support::EVAL_STAGES),
        support::Synth::new("1", 1, 2),
    );
    // No video, and so no truth either: its binding names the video.
    std::fs::remove_dir_all(p.path("synthetic/dataset/dataset_1/keyframe_1/data")).unwrap();
    std::fs::remove_dir_all(p.path("synthetic/dataset/dataset_1/keyframe_1/ground_truth")).unwrap();
    p
}

fn json(p: &support::Project, rel: &str) -> Value {
    serde_json::from_str(&p.read(rel)).unwrap()
}

#[test]
fn keyframe_only_sequence_is_evaluated_and_reported_as_incomplete() {
    let p = keyframe_only_project();
    let run = p.run();
    assert_eq!(
        run.executed(),
        [
            "eval/dataset_1/keyframe_1",
            "frames/dataset_1/keyframe_1",
            "report"
        ]
    );

    let headline = json(&p, "out/eval/headline.json");
    let rows = headline["rows"].as_array().unwrap();
    let variants: Vec<&str> = rows
        .iter()
        .map(|r| r["variant"].as_str().unwrap())
        .collect();
    // No frames, so no `true` rows; the paper's three rows are always there.
    assert_eq!(variants, ["original", "corrected", "keyframes"]);
    assert!(rows[0]["epe"].is_null() && rows[0]["pixels"] == 0);
    let kf = &rows[2];
    assert_eq!(kf["frames"], 1);
    assert!(kf["epe"].as_f64().unwrap() < 0.5, "{kf}");
    assert!(kf["delta1"].as_f64().unwrap() > 0.99, "{kf}");

    let per = json(&p, "out/eval/per_keyframe.json");
    assert_eq!(per["rows"][0]["sequence"], "dataset_1/keyframe_1");
    assert!(p.read("out/eval/per_keyframe.md").contains("| 1 / 1 |"));
    assert!(p.read("out/eval/headline.csv").starts_with("variant,epe,"));

    let summary = json(&p, "out/summary.json");
    assert_eq!(summary["incomplete"][0]["sequence"], "dataset_1/keyframe_1");
    let missing = summary["incomplete"][0]["missing"].to_string();
    assert!(
        missing.contains("no scale") && missing.contains("no reprojection"),
        "{missing}"
    );
    assert!(
        p.read("out/summary.md")
            .contains("- dataset_1/keyframe_1: no scale")
    );

    // Nothing changed: nothing reruns.
    assert!(p.run().executed().is_empty());
}

#[test]
fn missing_weights_of_an_external_model_stop_the_plan() {
    let p = keyframe_only_project();
    p.edit_pipeline(
        "truth = \"auto\"",
        "model = { command = \"net {manifest} {weights}\", version = \"1\", weights = \"w.pth\" }",
    );
    let out = p.output(&["run"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("w.pth does not exist"), "{err}");
}
