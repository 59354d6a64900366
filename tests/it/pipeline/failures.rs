//! Bad input fails its own sequence with an error naming the file and the
//! problem, the other sequences finish, the exit status says something
//! failed, and nothing half-written looks complete. Real ffmpeg and COLMAP.

use crate::support;

use std::path::Path;

fn write_png(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) {
    let _ = std::fs::remove_file(path);
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb(f(x, y)));
    img.save(path).unwrap();
}

#[test]
fn each_bad_input_fails_only_its_sequence_with_a_clear_error() {
    let p = support::Project::synth(
        &support::scared_pipeline("min_registered = 4", ""),
        support::Synth::new("1,2,3,6,7,8", 1, 8)
            .scale("0.25")
            .unpacked(),
    );
    let seq = |d: u32| p.path(&format!("synthetic/dataset/dataset_{d}/keyframe_1"));
    // 2: malformed calibration YAML.
    let yaml = seq(2).join("endoscope_calibration.yaml");
    let text = std::fs::read_to_string(&yaml).unwrap();
    let _ = std::fs::remove_file(&yaml);
    std::fs::write(&yaml, text.replace("rows: 3", "rows: 2")).unwrap();
    // 3: truncated keyframe depth TIFF.
    let tiff = seq(3).join("left_depth_map.tiff");
    let bytes = std::fs::read(&tiff).unwrap();
    let _ = std::fs::remove_file(&tiff);
    std::fs::write(&tiff, &bytes[..bytes.len() / 3]).unwrap();
    // 6: a frame_data file missing, so the video has more frames.
    std::fs::remove_file(seq(6).join("data/frame_data/frame_data000007.json")).unwrap();
    // 7: a keyframe image of something else entirely (COLMAP cannot register it).
    let (w, h) = image::image_dimensions(seq(7).join("Left_Image.png")).unwrap();
    write_png(&seq(7).join("Left_Image.png"), w, h, |x, y| {
        let v = ((x / 8 + y / 8) % 2 * 255) as u8;
        [v, v, v]
    });
    // 8: black video frames: COLMAP finds nothing.
    let mp4 = seq(8).join("data/rgb.mp4");
    let frames = p.path("black");
    std::fs::create_dir_all(&frames).unwrap();
    for k in 0..8 {
        write_png(&frames.join(format!("{k:06}.png")), w, 2 * h, |_, _| {
            [0, 0, 0]
        });
    }
    let _ = std::fs::remove_file(&mp4);
    let st = scaredc::domain::frames::video::encode_stacked_video(&frames, &mp4, 25)
        .status()
        .unwrap();
    assert!(st.success());

    let out = p.output(&["run", "--json"]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "a failed task makes the exit status 1"
    );
    let run = support::Run(serde_json::from_slice(&out.stdout).unwrap());
    let reason = |id: &str| {
        let r = run.reason(id);
        println!("{id}: {r}\n");
        r
    };

    // The healthy sequence finishes.
    assert!(
        run.executed()
            .contains(&"reproject/dataset_1/keyframe_1".to_string())
    );
    assert!(p.path("out/dataset_1/keyframe_1/frame_log.json").is_file());

    let r = reason("colmap/dataset_2/keyframe_1");
    assert!(
        r.contains("endoscope_calibration.yaml") && r.contains("M1"),
        "{r}"
    );
    // The keyframe depth is the registration gate's evidence, so colmap
    // is the first to read it.
    let r = reason("colmap/dataset_3/keyframe_1");
    assert!(
        r.contains("dataset_3/keyframe_1/left_depth_map.tiff: truncated"),
        "{r}"
    );
    let r = reason("scale/dataset_3/keyframe_1");
    assert!(
        r.starts_with("upstream task colmap/dataset_3/keyframe_1 failed: "),
        "{r}"
    );
    let r = reason("frames/dataset_6/keyframe_1");
    assert!(
        r.contains("rgb.mp4: video has 8 frames but there are 7 frame_data files"),
        "{r}"
    );
    // Sequences COLMAP cannot register are refused after the whole ladder,
    // each attempt with its reason.
    let refused = run.ids("refused");
    assert_eq!(
        refused,
        ["colmap/dataset_7/keyframe_1", "colmap/dataset_8/keyframe_1"]
    );
    let r = reason("colmap/dataset_7/keyframe_1");
    assert!(
        r.starts_with(
            "refused: no registration passed the quality gate (5 attempts): as configured: failed ("
        ),
        "{r}"
    );
    assert!(r.contains("the keyframe is not registered"), "{r}");
    let r = reason("colmap/dataset_8/keyframe_1");
    assert!(
        r.starts_with(
            "refused: no registration passed the quality gate (5 attempts): as configured: failed ("
        ),
        "{r}"
    );

    // Dependents of failures are skipped, and no failed sequence has
    // anything in the out tree that looks like a finished release.
    for d in [2, 3, 6, 7, 8] {
        assert!(
            !p.path(&format!("out/dataset_{d}/keyframe_1/frame_log.json"))
                .exists(),
            "dataset_{d} has a frame log"
        );
        let id = format!("reproject/dataset_{d}/keyframe_1");
        assert!(run.ids("skipped").contains(&id), "{id} should be skipped");
    }
    assert_eq!(
        (run.count("failed"), run.count("refused")),
        (3, 2),
        "{}",
        serde_json::to_string_pretty(&run.0).unwrap()
    );
}
