//! Incremental rebuilds of the SCARED stages: a reprojection param change
//! reruns reprojection and what follows, while COLMAP and scale stay cached,
//! and `status` names the param. Real ffmpeg and COLMAP.

use crate::support;

const SPLIT: &str = r#"
[stages.reproject.params]
fill = 0
profile = "full"

[stages.split]
kind = "split"
after = ["reproject"]
"#;

#[test]
fn changing_reproject_fill_reruns_only_reprojection_and_what_follows() {
    let p = support::Project::synth(
        &support::scared_pipeline("min_registered = 4", SPLIT),
        support::Synth::new("1", 1, 8),
    );
    let first = p.run();
    assert_eq!(
        first.count("failed"),
        0,
        "{}",
        serde_json::to_string_pretty(&first.0).unwrap()
    );
    assert_eq!(first.count("executed"), 5);
    assert_eq!(p.run().count("executed"), 0, "a second run is a no-op");

    p.edit_pipeline("fill = 0", "fill = 2");
    let status = p.ok(&["status"]);
    assert!(
        status.contains("reproject.fill") && status.contains("0 -> 2"),
        "{status}"
    );
    let run = p.run();
    assert_eq!(
        run.executed(),
        vec![
            "reproject/dataset_1/keyframe_1".to_string(),
            "split".to_string()
        ],
        "only reprojection and the split rerun"
    );
    let cached = run.ids("cached");
    for id in [
        "frames/dataset_1/keyframe_1",
        "colmap/dataset_1/keyframe_1",
        "scale/dataset_1/keyframe_1",
    ] {
        assert!(
            cached.contains(&id.to_string()),
            "{id} should be a cache hit"
        );
    }

    // `original_depth = false` leaves out original/depth/ (the Z channel of
    // original/scene_points/, which stays), and nothing else.
    let seq = p.path("out/dataset_1/keyframe_1");
    let files = |dir: &str| {
        std::fs::read_dir(seq.join(dir)).map_or(0, |d| {
            d.flatten()
                .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
                .count()
        })
    };
    let originals = files("original/depth");
    assert!(originals > 0, "the default layout has original/depth/");
    p.edit_pipeline("fill = 2", "fill = 2\noriginal_depth = false");
    let run = p.run();
    assert_eq!(
        run.count("failed"),
        0,
        "{}",
        serde_json::to_string_pretty(&run.0).unwrap()
    );
    assert_eq!(files("original/depth"), 0, "original/depth/ is left out");
    let names = |dir: &str| -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(seq.join(dir))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        files("original/scene_points"),
        originals,
        "{:?}",
        names("original/scene_points")
    );
    assert!(files("depth") > 0 && files("scene_points") > 0);
    // Regression: relinking an unchanged file left `.NAME.scaredc-tmp.PID`
    // next to it (rename(2) of two links to one inode does nothing).
    let mut stack = vec![p.path("out")];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            assert!(!name.contains(".scaredc-tmp."), "{}", e.path().display());
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            }
        }
    }

    // Regression (the compact release): a path the new result keeps in the
    // cache only must leave the out tree, not stay as the full result's file
    // looking current; the split then names no scene points.
    let depths = files("depth");
    p.edit_pipeline("profile = \"full\"", "profile = \"compact\"");
    let run = p.run();
    assert_eq!(run.count("failed"), 0, "{}", run.0);
    assert_eq!(files("scene_points"), 0, "{:?}", names("scene_points"));
    assert!(!seq.join("original").exists(), "original/ is cache-only");
    assert_eq!(files("depth"), depths, "the depth maps stay");
    let csv = p.read("out/splits/train.csv");
    assert!(csv.lines().count() > 2, "{csv}");
    assert!(!csv.contains("scene_points/"), "{csv}");
    p.ok(&["verify"]);
}

#[test]
fn depth_map_provenance_names_its_inputs() {
    let p = support::Project::synth(
        &support::scared_pipeline("min_registered = 4", SPLIT),
        support::Synth::new("6", 1, 8),
    );
    assert_eq!(p.run().count("failed"), 0);
    let prov = p.ok(&[
        "provenance",
        "out/dataset_6/keyframe_1/depth/depth000003.exr",
        "--json",
    ]);
    let trace: serde_json::Value = serde_json::from_str(&prov).unwrap();
    // The depth map's own record: exactly what it was made from (the
    // keyframe depth, the metric poses, and M1 at the frames' size).
    let own = &trace["records"][0];
    assert_eq!(own["path"], "dataset_6/keyframe_1/depth/depth000003.exr");
    let mut used: Vec<String> = own["inputs"].as_object().unwrap().keys().cloned().collect();
    used.extend(
        own["upstream"]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| u["path"].as_str().unwrap().to_string()),
    );
    used.sort();
    assert_eq!(
        used,
        vec![
            "dataset_6/keyframe_1/endoscope_calibration.yaml",
            "dataset_6/keyframe_1/frames/frames.json",
            "dataset_6/keyframe_1/left_depth_map.tiff",
            "dataset_6/keyframe_1/scale/poses.json",
        ]
    );
    let hash =
        support::hash_of(&p.path("synthetic/dataset/dataset_6/keyframe_1/left_depth_map.tiff"));
    assert_eq!(
        own["inputs"]["dataset_6/keyframe_1/left_depth_map.tiff"],
        hash.as_str()
    );
    // The walk goes on through the poses to the COLMAP model, and reaches
    // the raw video the frames came from.
    let walked: Vec<&str> = trace["records"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["path"].as_str().unwrap())
        .collect();
    assert!(
        walked.contains(&"dataset_6/keyframe_1/colmap/sparse/0/cameras.bin"),
        "{walked:?}"
    );
    assert!(prov.contains("dataset_6/keyframe_1/data/rgb.mp4"), "{prov}");
}
