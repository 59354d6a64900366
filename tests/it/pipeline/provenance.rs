//! Provenance over a whole SCARED pipeline run (synthetic dataset with
//! unpacked `frame_data/`, real ffmpeg and COLMAP): for every task, each
//! declared input and each declared upstream task appears in the record of
//! at least one of its outputs, and each file a record names was declared;
//! and the records answer the audit question exactly (a depth map names the
//! calibration it was projected with, COLMAP's model never the right frames).

use crate::support;

use std::collections::BTreeSet;

use scaredc::engine::cache::Cache;
use scaredc::engine::outtree::OutTree;
use scaredc::engine::provenance::file_provenance;

#[test]
fn every_record_names_exactly_declared_files_and_every_declaration_is_used() {
    let p = support::Project::synth(
        &support::scared_pipeline(
            "min_registered = 4",
            &format!("{}{}", support::FULL_REPROJECT, support::RELEASE_STAGES),
        ),
        support::Synth::new("1", 1, 8).unpacked(),
    );
    let run = p.run();
    assert_eq!(run.count("failed"), 0, "{}", run.0);

    let cache = Cache::open(&p.path("cache")).unwrap();
    let states = OutTree::new(&p.path("out")).states().unwrap();
    let stages: BTreeSet<String> = states
        .iter()
        .map(|(t, _)| t.as_str().split('/').next().unwrap().to_string())
        .collect();
    assert_eq!(
        stages,
        ["colmap", "frames", "reproject", "scale", "split", "stereo"]
            .map(String::from)
            .into(),
    );
    for (task, key) in &states {
        let rec = cache.read_action(key).unwrap().unwrap();
        let mut inputs_used = BTreeSet::new();
        let mut deps_used = BTreeSet::new();
        for path in rec.manifest.keys() {
            // Errors if a record names an input the task did not declare or
            // a file its declared upstream tasks did not produce.
            let fp = file_provenance(&cache, &rec, path)
                .unwrap_or_else(|e| panic!("{task}: record of {path}: {e:#}"));
            for i in fp.inputs.keys() {
                assert!(
                    rec.key.inputs.contains_key(i),
                    "{task}: {path} names undeclared input {i}"
                );
                inputs_used.insert(i.clone());
            }
            for u in &fp.upstream {
                assert!(
                    rec.key.upstream.contains_key(&u.task),
                    "{task}: {path} names {} of undeclared task {}",
                    u.path,
                    u.task
                );
                assert!(!u.path.starts_with("logs/"), "{task}: {path} names a log");
                deps_used.insert(u.task.clone());
            }
        }
        let declared: BTreeSet<String> = rec.key.inputs.keys().cloned().collect();
        let unused: Vec<_> = declared.difference(&inputs_used).collect();
        assert!(
            unused.is_empty(),
            "{task}: declared inputs no output record names: {unused:?}"
        );
        let deps: BTreeSet<_> = rec.key.upstream.keys().cloned().collect();
        let unused: Vec<_> = deps.difference(&deps_used).collect();
        assert!(
            unused.is_empty(),
            "{task}: declared upstream tasks no output record names: {unused:?}"
        );
    }

    // The audit question, through the CLI.
    let seq = "dataset_1/keyframe_1";
    let frame_log: serde_json::Value =
        serde_json::from_str(&p.read(&format!("out/{seq}/frame_log.json"))).unwrap();
    let f = frame_log["registered"][0].as_u64().unwrap();
    for depth in [
        format!("out/{seq}/depth/depth{f:06}.exr"),
        format!("out/{seq}/original/depth/depth{f:06}.exr"),
    ] {
        let v: serde_json::Value =
            serde_json::from_str(&p.ok(&["provenance", &depth, "--json"])).unwrap();
        let own = &v["records"][0];
        let inputs: Vec<&str> = own["inputs"]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        if depth.contains("/original/") {
            // The original labels are SCARED's own: the shipped scene points
            // of that frame, and nothing else.
            assert_eq!(
                inputs,
                [
                    format!("dataset_1/keyframe_1/data/scene_points/scene_points{f:06}.tiff")
                        .as_str()
                ],
                "{depth}"
            );
        } else {
            assert!(
                inputs.contains(&"dataset_1/keyframe_1/endoscope_calibration.yaml")
                    && inputs.contains(&"dataset_1/keyframe_1/left_depth_map.tiff"),
                "{depth}: {inputs:?}"
            );
        }
        // The frame image is not what a depth map is made from.
        let upstream: Vec<&str> = own["upstream"]
            .as_array()
            .unwrap()
            .iter()
            .map(|u| u["path"].as_str().unwrap())
            .collect();
        assert!(
            upstream
                .iter()
                .all(|u| !u.contains("/frames/left/") && !u.contains("/frames/right/")),
            "{depth}: {upstream:?}"
        );
    }
    let v: serde_json::Value = serde_json::from_str(&p.ok(&[
        "provenance",
        &format!("out/{seq}/colmap/sparse/0/cameras.bin"),
        "--json",
    ]))
    .unwrap();
    let own = &v["records"][0];
    let upstream: Vec<&str> = own["upstream"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u["path"].as_str().unwrap())
        .collect();
    assert!(
        upstream.iter().any(|u| u.contains("/frames/left/")),
        "{upstream:?}"
    );
    assert!(
        !upstream.iter().any(|u| u.contains("/frames/right/")),
        "COLMAP never reads the right frames: {upstream:?}"
    );
    assert!(
        own["inputs"]
            .get("dataset_1/keyframe_1/endoscope_calibration.yaml")
            .is_some(),
        "{own}"
    );

    // A stereo label is made from the frame's scene points and the rig,
    // never from the images; the kinematic trajectory from frame_data alone.
    let own = |path: String| -> serde_json::Value {
        let v: serde_json::Value =
            serde_json::from_str(&p.ok(&["provenance", &path, "--json"])).unwrap();
        v["records"][0].clone()
    };
    let rec = own(format!("out/{seq}/stereo/disparity/disparity{f:06}.tiff"));
    let upstream: Vec<&str> = rec["upstream"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u["path"].as_str().unwrap())
        .collect();
    assert!(
        upstream.contains(&format!("{seq}/scene_points/scene_points{f:06}.tiff").as_str())
            && upstream.contains(&format!("{seq}/intrinsics.yaml").as_str())
            && !upstream.iter().any(|u| u.contains("/frames/left/")),
        "{upstream:?}"
    );
    assert!(
        rec["inputs"]
            .get("dataset_1/keyframe_1/endoscope_calibration.yaml")
            .is_some(),
        "{rec}"
    );
    let rec = own(format!("out/{seq}/poses/trajectory_kinematic.txt"));
    assert_eq!(rec["upstream"].as_array().map(Vec::len), Some(0), "{rec}");
    assert!(
        rec["inputs"]
            .as_object()
            .unwrap()
            .keys()
            .all(|k| k.contains("/data/frame_data/")),
        "{rec}"
    );
}
