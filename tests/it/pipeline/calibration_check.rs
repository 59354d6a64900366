//! The per-sequence calibration check (issue 24) through the `keyframe`
//! stage, without COLMAP: every keyframe pair's own stereo matches against
//! its rows and its scan. A `bad_calibration` sequence (its written R and T
//! off by 1 degree and about 1 mm, the images from the true rig) is flagged
//! with its figures; no healthy sequence is, over two seeds and three
//! calibrations. The sweep over more seeds is `examples/stereo_witness_sweep`.

use crate::support::{Project, Synth};
use serde_json::Value;

const KEYFRAME_ONLY: &str = r#"
[pipeline]
dataset = "synthetic/dataset"

[stages.keyframe]
kind = "keyframe"
"#;

fn check(p: &Project, seq: &str) -> Value {
    let text = p.read(&format!("out/{seq}/keyframe/keyframe.json"));
    let v: Value = serde_json::from_str(&text).unwrap();
    v["calibration_check"].clone()
}

#[test]
fn bad_calibration_is_flagged_and_no_healthy_sequence_is_over_two_seeds() {
    for seed in [1, 2] {
        let mut synth = Synth::new("1,6,8", 2, 2).seed(seed);
        for d in [1, 6, 8] {
            synth = synth.case(&format!("dataset_{d}/keyframe_2=bad_calibration"));
        }
        let p = Project::synth(KEYFRAME_ONLY, synth);
        let run = p.run();
        assert_eq!(run.count("failed"), 0, "{}", run.0);
        for d in [1, 6, 8] {
            let healthy = check(&p, &format!("dataset_{d}/keyframe_1"));
            let bad = check(&p, &format!("dataset_{d}/keyframe_2"));
            println!("seed {seed} dataset {d}:\n healthy {healthy}\n bad {bad}");
            assert_eq!(
                healthy["passed"], true,
                "seed {seed} dataset {d}: {healthy}"
            );
            assert_eq!(healthy["reasons"], serde_json::json!([]));
            let ratio = healthy["scan"]["median_ratio"].as_f64().unwrap();
            assert!((ratio - 1.0).abs() < 0.02, "healthy scan / stereo {ratio}");
            assert!(healthy["matches"].as_u64().unwrap() >= 300, "{healthy}");
            assert_eq!(bad["passed"], false, "seed {seed} dataset {d}: {bad}");
            let reasons = bad["reasons"].as_array().unwrap();
            assert!(!reasons.is_empty());
            // The reasons carry the figures (|dy| in px, or the ratio).
            let text = reasons[0].as_str().unwrap();
            assert!(
                text.contains(" px ") || text.contains("scan / stereo"),
                "{text}"
            );
        }
    }
}
