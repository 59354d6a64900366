//! Mapping a subset (`map_every`, docs/GUIDE.md §10 "Long sequences"), with
//! real COLMAP: the mapper sees every k-th frame plus the keyframe,
//! `image_registrator` registers the rest, and the result is as accurate as
//! the synthetic tests demand of mapping every frame. `auto` maps a subset
//! only from 300 frames, so the test sets it on a short sequence.

use crate::support;

use scaredc::domain::core::geometry::Rigid3;
use scaredc::domain::core::types::{FrameIndex, SequenceId};
use scaredc::domain::eval::poses::evaluate_poses;
use scaredc::domain::scale::recover::MetricPoses;
use scaredc::domain::synth::read_ground_truth_poses;
use serde_json::Value;

/// The SCARED stages with `colmap_params` (and the octave of
/// pipeline.toml at 320x256) over one synthetic sequence of `frames` frames.
fn project(colmap_params: &str, frames: u32) -> support::Project {
    let pipeline = support::scared_pipeline(&format!("first_octave = -1\n{colmap_params}"), "");
    support::Project::synth(&pipeline, support::Synth::new("1", 1, frames))
}

/// Frames of the mapped-subset sequence: every third (0, 3, ..., 18) and
/// the keyframe are mapped, the other 12 registered afterwards.
const FRAMES: u64 = 19;

#[test]
fn a_mapped_subset_registers_every_frame_as_accurately_as_mapping_all() {
    let p = project("map_every = 3", FRAMES as u32);
    let mapped = (0..FRAMES).filter(|f| f % 3 == 0).count();
    let run = p.run();
    assert_eq!(run.count("failed"), 0, "{:#}", run.0);
    let seq = SequenceId::new(1, 1);
    let dir = format!("out/{}", seq.rel_dir());

    // The mapper saw frames 0, 3, ..., 18 and the keyframe.
    let logs = format!("out/logs/colmap/{}/attempt_0", seq.rel_dir());
    let mapper = p.read(&format!("{logs}/mapper.log"));
    assert!(mapper.contains("--image_list_path"), "{mapper}");
    let connected = format!("(connected {})", mapped + 1);
    assert!(mapper.contains(&connected), "{mapper}");
    let registrator = p.read(&format!("{logs}/image_registrator.log"));
    assert!(registrator.contains("Registering image"), "{registrator}");

    // Every frame registered; the unmapped ones are listed as such.
    let reg: Value = serde_json::from_str(&p.read(&format!("{dir}/colmap/registration.json")))
        .expect("registration.json");
    let registered: Vec<u64> = (reg["registered"].as_array().unwrap().iter())
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(registered, (0..FRAMES).collect::<Vec<u64>>());
    let after: Vec<u64> = (reg["registered_after_mapping"].as_array().unwrap().iter())
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert_eq!(
        after,
        (0..FRAMES).filter(|f| f % 3 != 0).collect::<Vec<u64>>(),
        "{reg:#}"
    );
    assert_eq!(reg["attempts"][0]["params"]["map_every"], 3);

    // As accurate as the synthetic tests ask of mapping every frame
    // (pipeline::synthetic: centres within 0.5 mm, in practice
    // about 0.04 mm at 320x256), and far better than the kinematic poses.
    let dataset = p.path("synthetic/dataset");
    let est = MetricPoses::read_json(&p.path(&format!("{dir}/scale/poses.json"))).unwrap();
    let truth = read_ground_truth_poses(&dataset, seq).unwrap();
    let e = evaluate_poses(&est.frame_from_kf(), &truth, &Rigid3::identity())
        .unwrap()
        .errors
        .unwrap();
    let kin = evaluate_poses(
        &support::kinematic_poses(&dataset, seq),
        &truth,
        &Rigid3::identity(),
    )
    .unwrap()
    .errors
    .unwrap();
    println!(
        "map_every 3: centres {:.4} mm (max {:.4}), rotation {:.4} deg; kinematic {:.3} mm",
        e.centre_rmse_mm, e.centre_max_mm, e.rotation_rmse_deg, kin.centre_rmse_mm
    );
    assert!(e.centre_rmse_mm < 0.12, "{e:?}");
    assert!(e.rotation_rmse_deg < 0.2, "{e:?}");
    assert!(
        e.centre_rmse_mm < kin.centre_rmse_mm / 10.0,
        "{e:?} {kin:?}"
    );
    // An unmapped frame's depth is published like a mapped one's.
    for f in [FrameIndex(1), FrameIndex(3)] {
        let depth = p.path(&format!("{dir}/depth/depth{}.exr", f.padded()));
        assert!(depth.exists(), "{}", depth.display());
    }

    // `explain` says what was mapped and what was registered afterwards.
    let ex = p.ok(&["explain", "colmap/dataset_1/keyframe_1"]);
    assert!(
        ex.contains(&format!(
            "mapped {} of the {FRAMES} registered frames; {} registered to that model afterwards",
            mapped,
            FRAMES as usize - mapped
        )),
        "{ex}"
    );
    assert!(ex.contains("\"map_every\": 3"), "{ex}");
}

#[test]
fn a_map_every_beyond_the_resolved_overlap_fails_the_sequence_naming_both() {
    // At 320x256 `overlap = "auto"` resolves to 10: mapped frames 11 apart
    // would share no matches, which is known before COLMAP runs.
    let p = project("map_every = 11", 6);
    let out = p.output(&["run", "--json", "-j", "2"]);
    assert!(!out.status.success(), "the run must fail");
    let run = support::Run(serde_json::from_slice(&out.stdout).expect("run --json"));
    assert_eq!(run.count("failed"), 1, "{:#}", run.0);
    let reason = run.reason("colmap/dataset_1/keyframe_1");
    assert!(
        reason.contains("map_every (11) must not exceed overlap (10)")
            && reason.contains("as resolved for 320x256 images"),
        "{reason}"
    );
    // Nothing of COLMAP's started: no logs, no model.
    assert!(!p.path("out/logs/colmap").exists());
    assert!(!p.path("out/dataset_1/keyframe_1/colmap").exists());
}
