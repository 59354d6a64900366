//! The original labels as SCARED ships them (`data/scene_points.tar.gz`,
//! `domain::reproject::original_labels`), through the real binary with real ffmpeg and
//! COLMAP: a sequence that ships them gets them as its `original/` labels
//! with the kinematic reprojection's distance from them recorded; one that
//! ships none gets the reprojection, named as the fallback; a truncated
//! archive fails its own sequence with an error naming the file, and the
//! other sequences are published.

use crate::support;

use serde_json::Value;

fn json(p: &support::Project, rel: &str) -> Value {
    serde_json::from_str(&p.read(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

#[test]
fn truncated_scene_points_archive_fails_only_its_sequence() {
    let tail = format!(
        "{}{}{}",
        support::FULL_REPROJECT,
        support::RELEASE_STAGES,
        support::EVAL_STAGES
    );
    let p = support::Project::synth(
        &support::scared_pipeline("min_registered = 4", &tail),
        support::Synth::new("1,2,6", 1, 8).scale("0.25"),
    );
    let seq = |d: u32| p.path(&format!("synthetic/dataset/dataset_{d}/keyframe_1"));
    // 2: its scene points cut to half (a download that stopped).
    let tar = seq(2).join("data/scene_points.tar.gz");
    let bytes = std::fs::read(&tar).unwrap();
    std::fs::remove_file(&tar).unwrap();
    std::fs::write(&tar, &bytes[..bytes.len() / 2]).unwrap();
    // 6: ships no scene points at all.
    std::fs::remove_file(seq(6).join("data/scene_points.tar.gz")).unwrap();

    let out = p.output(&["run", "--json"]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "a failed task makes the exit status 1"
    );
    let run = support::Run(serde_json::from_slice(&out.stdout).unwrap());
    let r = run.reason("reproject/dataset_2/keyframe_1");
    println!("reproject/dataset_2/keyframe_1: {r}");
    assert!(
        r.contains("dataset_2/keyframe_1/data/scene_points.tar.gz"),
        "the error names the archive: {r}"
    );
    assert!(r.contains("truncated"), "the error says what is wrong: {r}");
    assert!(
        run.ids("skipped")
            .contains(&"stereo/dataset_2/keyframe_1".to_string())
    );
    assert!(!p.path("out/dataset_2/keyframe_1/frame_log.json").exists());

    // 1: the shipped labels, and how far the kinematic reprojection is
    // from them. The synthetic dataset ships a nearest-pixel splat of the
    // same keyframe depth through the same kinematic poses (with the lens
    // distortion, which scaredc's labels leave out), so the two agree to a
    // fraction of a millimetre where both label a pixel.
    let log = json(&p, "out/dataset_1/keyframe_1/frame_log.json");
    let o = &log["original_labels"];
    assert_eq!(o["source"], "shipped_scene_points", "{o}");
    assert_eq!(o["from"], "dataset_1/keyframe_1/data/scene_points.tar.gz");
    assert_eq!(o["frames"], 8);
    let k = &o["kinematic_vs_shipped"];
    let (dz, rel, cov) = (
        k["median_abs_dz_mm"].as_f64().unwrap(),
        k["abs_rel"].as_f64().unwrap(),
        k["coverage"].as_f64().unwrap(),
    );
    println!(
        "dataset_1: kinematic vs shipped median |dz| {dz:.4} mm, AbsRel {rel:.5}, coverage {cov:.3}"
    );
    assert_eq!(k["frames"], 8);
    assert!(dz < 0.5, "median |dz| {dz} mm");
    assert!(rel < 0.01, "AbsRel {rel}");
    assert!(cov > 0.8, "coverage {cov}");
    // The shipped labels are what `original/` holds: frame 3's depth is
    // the Z of the shipped left points, bit for bit.
    let shipped = p.path("shipped");
    std::fs::create_dir_all(&shipped).unwrap();
    let st = std::process::Command::new("tar")
        .arg("xzf")
        .arg(seq(1).join("data/scene_points.tar.gz"))
        .arg("-C")
        .arg(&shipped)
        .status()
        .unwrap();
    assert!(st.success());
    let member = walk(&shipped)
        .into_iter()
        .find(|p| p.ends_with("scene_points000003.tiff"))
        .expect("member");
    let (left, _) = scaredc::domain::dataset::scared::read_scene_points(&member).unwrap();
    let ours = scaredc::domain::formats::rasters::read_xyz_tiff(
        &p.path("out/dataset_1/keyframe_1/original/scene_points/scene_points000003.tiff"),
    )
    .unwrap();
    let same = left
        .data
        .iter()
        .zip(&ours.data)
        .all(|(a, b)| if a[2].is_nan() { b[2] == 0.0 } else { a == b });
    assert!(same, "original/ is not the shipped left points");
    // The paired comparison and its decision.
    let c = &log["label_comparison"];
    let (lo, hi) = (
        c["interval"][0].as_f64().unwrap(),
        c["interval"][1].as_f64().unwrap(),
    );
    println!("dataset_1: label score corrected - original {c}");
    assert!(lo <= hi && c["corrected_is_worse"] == false, "{c}");
    let q = json(&p, "out/dataset_1/keyframe_1/label_quality.json");
    assert_eq!(q["decision"], "published");
    assert_eq!(q["original_labels"]["source"], "shipped_scene_points");
    let exp = p.ok(&["explain", "reproject/dataset_1/keyframe_1"]);
    assert!(
        exp.contains("auto      original_labels: auto -> \"shipped_scene_points\" (the sequence ships dataset_1/keyframe_1/data/scene_points.tar.gz)"),
        "{exp}"
    );
    assert!(
        exp.contains("result    kinematic reprojection vs shipped: median |dz|"),
        "{exp}"
    );

    // 6: the fallback, named as such.
    let log = json(&p, "out/dataset_6/keyframe_1/frame_log.json");
    let o = &log["original_labels"];
    assert_eq!(o["source"], "kinematic_reprojection_fallback", "{o}");
    assert!(o.get("kinematic_vs_shipped").is_none(), "{o}");
    let exp = p.ok(&["explain", "reproject/dataset_6/keyframe_1"]);
    assert!(
        exp.contains("original labels: kinematic_reprojection_fallback"),
        "{exp}"
    );

    // The summary says which is which.
    let s = json(&p, "out/summary.json");
    let by_seq = |name: &str| {
        s["sequences"]
            .as_array()
            .unwrap()
            .iter()
            .find(|q| q["sequence"] == name)
            .cloned()
            .unwrap_or_else(|| panic!("{name} in the summary"))
    };
    let one = by_seq("dataset_1/keyframe_1");
    assert_eq!(one["original_labels"]["source"], "shipped_scene_points");
    assert_eq!(
        one["original_labels"]["kinematic_vs_shipped_median_abs_dz_mm"].as_f64(),
        Some(dz)
    );
    let six = by_seq("dataset_6/keyframe_1");
    assert_eq!(
        six["original_labels"]["source"],
        "kinematic_reprojection_fallback"
    );
    let md = p.read("out/summary.md");
    assert!(md.contains("## Original labels"), "{md}");
    assert!(
        md.contains("| dataset_1/keyframe_1 | shipped scene points |"),
        "{md}"
    );
    // The broken sequence is listed with its cause.
    assert!(
        s["incomplete"]
            .as_array()
            .unwrap()
            .iter()
            .any(|i| i["sequence"] == "dataset_2/keyframe_1"),
        "{}",
        s["incomplete"]
    );

    // The archive is an input of the reproject task: the same members
    // compressed anew make it stale, naming the file.
    let one_tar = seq(1).join("data/scene_points.tar.gz");
    let st = std::process::Command::new("sh")
        .arg("-c")
        .arg("gunzip -c \"$0\" | gzip -1 > \"$0.new\" && mv \"$0.new\" \"$0\"")
        .arg(&one_tar)
        .status()
        .unwrap();
    assert!(st.success());
    let st = p.ok(&["status"]);
    println!("{st}");
    assert!(st.contains("reproject/dataset_1/keyframe_1"), "{st}");
    assert!(
        st.contains("dataset_1/keyframe_1/data/scene_points.tar.gz"),
        "{st}"
    );
}

fn walk(dir: &std::path::Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
