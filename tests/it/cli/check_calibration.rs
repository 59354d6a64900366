//! `scaredc check-calibration` through the real binary: the real dataset-8
//! pair with its own calibration passes with OpenCV's figures, a copy
//! perturbed the way a public dataset-4 calibration differs is flagged,
//! a synthetic keyframe passes with its scan and fails with a perturbed
//! calibration, and bad inputs are refused naming the file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::{Unit, UnitQuaternion, Vector3};
use scaredc::domain::core::geometry::Rigid3;
use scaredc::domain::formats::opencv_yaml::{read_calibration, write_calibration};

fn scaredc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .args(args)
        .output()
        .expect("scaredc runs")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn fixture(name: &str) -> String {
    crate::support::repo()
        .join("tests/fixtures/scared")
        .join(name)
        .to_string_lossy()
        .into_owned()
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(o)))
}

/// The dataset-4-like error: R rotated by 1 degree about a fixed axis (one of
/// the random axes of the threshold sweep) and (0.8, 0.35, -0.2) mm added to T.
fn perturb(rig: &Rigid3) -> Rigid3 {
    let axis = Unit::new_normalize(Vector3::new(0.364, 0.864, 0.348));
    let d_rot = UnitQuaternion::from_axis_angle(&axis, 1f64.to_radians());
    Rigid3::from_rotation_translation(
        d_rot * rig.0.rotation,
        rig.translation() + Vector3::new(0.8, 0.35, -0.2),
    )
}

/// The real pair and its own calibration: exit 0, and OpenCV's figures on
/// the same pair (SIFT, stereoRectify alpha 0: median dy -0.93 px with dy =
/// y_right - y_left, median |dy| 0.95 px; measured by
/// tests/python/witness_reference.py, checked live by the unit test
/// `domain::witness::tests::real_pair_agrees_with_opencv_sift`).
#[test]
fn real_pair_passes_with_opencvs_figures() {
    let args = [
        "check-calibration",
        "--calibration",
        &fixture("frame_data000000.json"),
        "--left",
        &fixture("frame_data000000_left.png"),
        "--right",
        &fixture("frame_data000000_right.png"),
    ];
    let o = scaredc(&args);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("PASS") && out.contains("median |dy|"), "{out}");
    let j = json(&scaredc(&[&args[..], &["--json"]].concat()));
    let s = &j["summary"];
    let f = |k: &str| s[k].as_f64().unwrap();
    assert!(s["matches"].as_u64().unwrap() >= 300, "{s}");
    assert!((f("median_dy") + 0.93).abs() < 0.2, "{s}");
    assert!((f("median_abs_dy") - 0.95).abs() < 0.2, "{s}");
    assert!((j["rectification"]["focal_px"].as_f64().unwrap() - 1112.84).abs() < 0.01);
    assert_eq!(j["verdict"]["passed"], true);
}

/// The same pair with the calibration perturbed inside a copy of its
/// frame_data JSON: flagged (exit 1) on the rows, with the figures.
#[test]
fn perturbed_real_calibration_is_flagged() {
    let dir = tempfile::tempdir().unwrap();
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("frame_data000000.json")).unwrap())
            .unwrap();
    let c = &v["camera-calibration"];
    let r: Vec<Vec<f64>> = serde_json::from_value(c["R"].clone()).unwrap();
    let t: Vec<Vec<f64>> = serde_json::from_value(c["T"].clone()).unwrap();
    let mut m = nalgebra::Matrix4::identity();
    for i in 0..3 {
        for j in 0..3 {
            m[(i, j)] = r[i][j];
        }
        m[(i, 3)] = t[i][0];
    }
    let bad = perturb(&Rigid3::from_matrix4(&m, 1e-6).unwrap());
    let (br, bt) = (bad.rotation_matrix(), bad.translation());
    v["camera-calibration"]["R"] = serde_json::json!(
        (0..3)
            .map(|i| (0..3).map(|j| br[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    );
    v["camera-calibration"]["T"] = serde_json::json!([[bt.x], [bt.y], [bt.z]]);
    let path = dir.path().join("frame_data000000.json");
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let o = scaredc(&[
        "check-calibration",
        "--calibration",
        path.to_str().unwrap(),
        "--left",
        &fixture("frame_data000000_left.png"),
        "--right",
        &fixture("frame_data000000_right.png"),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("FAIL: median |dy|") && out.contains("does not row-align"),
        "{out}"
    );
}

fn synth_keyframe(dir: &Path) -> PathBuf {
    let o = scaredc(&[
        "synth",
        "--out",
        dir.to_str().unwrap(),
        "--seed",
        "7",
        "--datasets",
        "1",
        "--keyframes",
        "1",
        "--frames",
        "2",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    dir.join("dataset/dataset_1/keyframe_1")
}

fn check_keyframe(seq: &Path, calibration: &Path) -> Output {
    scaredc(&[
        "check-calibration",
        "--calibration",
        calibration.to_str().unwrap(),
        "--left",
        seq.join("Left_Image.png").to_str().unwrap(),
        "--right",
        seq.join("Right_Image.png").to_str().unwrap(),
        "--depth",
        seq.join("left_depth_map.tiff").to_str().unwrap(),
        "--json",
    ])
}

/// A synthetic keyframe with SCARED-like scan noise passes, its scan within
/// the scale bound; the same images with the calibration perturbed (the
/// `bad_calibration` situation: the rig that took them is the true one)
/// fail, on the scale or the rows or both.
#[test]
fn synthetic_keyframe_passes_and_its_perturbed_calibration_fails() {
    let dir = tempfile::tempdir().unwrap();
    let seq = synth_keyframe(dir.path());
    let yaml = seq.join("endoscope_calibration.yaml");
    let o = check_keyframe(&seq, &yaml);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let j = json(&o);
    let scan = &j["scan"];
    let ratio = scan["median_ratio"].as_f64().unwrap();
    let limit = j["thresholds"]["max_abs_log_ratio"].as_f64().unwrap();
    assert!(scan["count"].as_u64().unwrap() >= 500, "{scan}");
    assert!(ratio.ln().abs() < limit / 2.0, "scan / stereo {ratio}");

    let mut calib = read_calibration(&yaml, 320, 256).unwrap();
    calib.right_from_left = perturb(&calib.right_from_left);
    let bad = dir.path().join("perturbed.yaml");
    write_calibration(&bad, &calib).unwrap();
    let o = check_keyframe(&seq, &bad);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let j = json(&o);
    let reasons = j["verdict"]["reasons"].as_array().unwrap();
    assert!(!reasons.is_empty(), "{j}");
    let bad_ratio = j["scan"]["median_ratio"].as_f64().unwrap();
    assert!(
        bad_ratio.ln().abs() > limit,
        "perturbed scan / stereo {bad_ratio}"
    );
}

/// Unreadable or inconsistent inputs: exit 2 with the file named.
#[test]
fn bad_inputs_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_calibration.yaml");
    let o = scaredc(&[
        "check-calibration",
        "--calibration",
        missing.to_str().unwrap(),
        "--left",
        &fixture("frame_data000000_left.png"),
        "--right",
        &fixture("frame_data000000_right.png"),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no_such_calibration.yaml"),
        "{}",
        text(&o)
    );
    // A pair of different sizes (a real frame with a synthetic-size one).
    let small = dir.path().join("small.png");
    image::RgbImage::new(320, 256).save(&small).unwrap();
    let o = scaredc(&[
        "check-calibration",
        "--calibration",
        &fixture("frame_data000000.json"),
        "--left",
        &fixture("frame_data000000_left.png"),
        "--right",
        small.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("small.png") && err.contains("320x256"),
        "{err}"
    );
    // A calibration JSON that is not a frame_data file.
    let junk = dir.path().join("frame_data000001.json");
    std::fs::write(&junk, "{\"camera-calibration\": {}}").unwrap();
    let o = scaredc(&[
        "check-calibration",
        "--calibration",
        junk.to_str().unwrap(),
        "--left",
        &fixture("frame_data000000_left.png"),
        "--right",
        &fixture("frame_data000000_right.png"),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("frame_data000001.json"),
        "{}",
        text(&o)
    );
}
