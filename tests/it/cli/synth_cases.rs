//! `scaredc synth --case`: hard cases from the command line are recorded in
//! the dataset's config, keep `synth` idempotent, and bad values are errors
//! that name the flag value. Tiny sizes, no COLMAP.

use crate::support;

/// `synth` of dataset 6's two sequences, 2 frames at 1/16 of SCARED's
/// size, into `hard/`, with a `--case` per value of `cases`.
fn synth(p: &support::Project, cases: &[&str]) -> std::process::Output {
    let synth = (cases.iter()).fold(
        support::Synth::new("6", 2, 2).out("hard").scale("0.0625"),
        |s, c| s.case(c),
    );
    let args = synth.args();
    p.output(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn case_flags_are_recorded_and_synth_stays_idempotent() {
    let p = support::Project::new("", &[]);
    let first = synth(&p, &["dataset_6/keyframe_2=textureless"]);
    assert!(first.status.success(), "{}", stderr(&first));
    let config: serde_json::Value =
        serde_json::from_str(&p.read("hard/dataset/synth_config.json")).unwrap();
    assert_eq!(
        config["cases"],
        serde_json::json!({"dataset_6/keyframe_2": "textureless"})
    );
    let summary: serde_json::Value =
        serde_json::from_str(&p.read("hard/dataset/synth_summary.json")).unwrap();
    let cases: Vec<&serde_json::Value> = summary["sequences"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| &s["case"])
        .collect();
    assert_eq!(
        cases,
        vec![&serde_json::Value::Null, &serde_json::json!("textureless")]
    );
    // The same cases (in another spelling): up to date.
    let again = synth(&p, &["6_2=textureless"]);
    assert!(
        again.status.success() && stderr(&again).contains("up to date"),
        "{}",
        stderr(&again)
    );
    // Without the case, or with another one: a different config.
    for other in [&[][..], &["dataset_6/keyframe_1=textureless"][..]] {
        let o = synth(&p, other);
        assert!(
            !o.status.success() && stderr(&o).contains("different config"),
            "{other:?}: {}",
            stderr(&o)
        );
    }
    // The truth binding was written after the case's files.
    assert!(
        p.path("hard/dataset/dataset_6/keyframe_2/ground_truth/truth.json")
            .is_file()
    );
}

#[test]
fn bad_case_flags_are_errors_naming_the_value() {
    let p = support::Project::new("", &[]);
    for (value, expected) in [
        (
            "dataset_9/keyframe_1=textureless",
            "--case dataset_9/keyframe_1=textureless: 'dataset_9/keyframe_1' is not a generated sequence",
        ),
        (
            "dataset_6/keyframe_1=glossy",
            "--case dataset_6/keyframe_1=glossy: unknown hard case 'glossy' (known: textureless, short_sweep, low_texture, specular, blur, occluder, bad_calibration)",
        ),
    ] {
        let o = synth(&p, &[value]);
        assert!(!o.status.success(), "{value} was accepted");
        assert!(stderr(&o).contains(expected), "{value}: {}", stderr(&o));
        assert!(
            !p.path("hard/dataset").exists(),
            "{value}: a dataset was written"
        );
    }
}
