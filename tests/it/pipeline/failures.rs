//! Bad input fails its own sequence with an error naming the file and the
//! problem, the other sequences finish, the exit status says something
//! failed, and nothing half-written looks complete. Real ffmpeg and COLMAP.
//!
//! One project holds the whole corpus, one kind of damage per sequence
//! beside one healthy sequence: the dataset, the healthy chain and the
//! binary's start are paid once (two projects cost a second of each, and
//! the suite's time). Unregistrable sequences get a two-attempt ladder:
//! refusal after the whole ladder is the same code whatever its length, and
//! `hard_cases` runs the repo's five attempts.

use crate::support;

use std::path::Path;

fn write_png(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) {
    let _ = std::fs::remove_file(path);
    let img = image::RgbImage::from_fn(w, h, |x, y| image::Rgb(f(x, y)));
    img.save(path).unwrap();
}

/// The corpus of a download gone wrong, made from the synthetic dataset:
/// a truncated video, a cut frame_data archive, a TIFF with a wrong strip
/// count or cut short, calibrations with a NaN, a missing key, a bad matrix
/// shape or missing altogether, a 3x4 pose, a missing frame_data member, a
/// cut scene_points archive, and two sequences COLMAP cannot register (a
/// keyframe image of something else; black video). Each fails or is
/// refused in its own chain only, with an error naming the file and the
/// problem; the good sequence's release is complete; the exit status is 1;
/// `verify` is clean.
#[test]
fn a_corpus_of_truncated_and_garbled_inputs_fails_each_sequence_alone_naming_the_file() {
    let p = support::Project::synth(
        &support::scared_pipeline("min_registered = 4\nmax_attempts = 2", ""),
        support::Synth::new("1,2,3,4,5,6,7", 2, 8),
    );
    let seq = |d: u32, k: u32| p.path(&format!("synthetic/dataset/dataset_{d}/keyframe_{k}"));
    let yaml = |d: u32, k: u32, edit: &dyn Fn(&str) -> String| {
        let path = seq(d, k).join("endoscope_calibration.yaml");
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        std::fs::write(&path, edit(&text)).unwrap();
    };
    // 1/2: the calibration file missing.
    std::fs::remove_file(seq(1, 2).join("endoscope_calibration.yaml")).unwrap();
    // 2/1: the video cut in half; 2/2: the frame_data archive cut.
    cut(&seq(2, 1).join("data/rgb.mp4"), |n| n / 2);
    cut(&seq(2, 2).join("data/frame_data.tar.gz"), |n| n * 2 / 3);
    // 3/1: the depth TIFF's StripByteCounts (279) count halved.
    set_tiff_count(&seq(3, 1).join("left_depth_map.tiff"), 279, |c| c / 2);
    // 3/2: M1's first value (fx) a NaN.
    yaml(3, 2, &|t| {
        let at = t.find("M1:").unwrap();
        let data = at + t[at..].find("data: [").unwrap() + "data: [".len();
        let end = data + t[data..].find(',').unwrap();
        format!("{} .Nan{}", &t[..data], &t[end..])
    });
    // 4/1: D2 (the right camera's distortion) left out.
    yaml(4, 1, &|t| {
        let at = t.find("D2:").unwrap();
        let next = at + 3 + t[at + 3..].find(|c: char| c.is_ascii_uppercase()).unwrap();
        let line_start = t[..next].rfind('\n').unwrap() + 1;
        format!("{}{}", &t[..at], &t[line_start..])
    });
    // 4/2: frame 3's camera-pose with three rows.
    rewrite_tar_gz(&seq(4, 2).join("data/frame_data.tar.gz"), |name, bytes| {
        if !name.ends_with("frame_data000003.json") {
            return Some(bytes);
        }
        let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        v["camera-pose"].as_array_mut().unwrap().pop();
        Some(serde_json::to_vec(&v).unwrap())
    });
    // 5/1: the scene_points archive cut.
    cut(&seq(5, 1).join("data/scene_points.tar.gz"), |n| n / 2);
    // 5/2: a calibration matrix of the wrong shape.
    yaml(5, 2, &|t| t.replacen("rows: 3", "rows: 2", 1));
    // 6/1: the keyframe depth TIFF cut to a third.
    cut(&seq(6, 1).join("left_depth_map.tiff"), |n| n / 3);
    // 6/2: a frame_data member missing, so the video has more frames.
    rewrite_tar_gz(&seq(6, 2).join("data/frame_data.tar.gz"), |name, bytes| {
        (!name.ends_with("frame_data000007.json")).then_some(bytes)
    });
    // 7/1: a keyframe image of something else entirely (COLMAP cannot
    // register it).
    let (w, h) = image::image_dimensions(seq(7, 1).join("Left_Image.png")).unwrap();
    write_png(&seq(7, 1).join("Left_Image.png"), w, h, |x, y| {
        let v = ((x / 8 + y / 8) % 2 * 255) as u8;
        [v, v, v]
    });
    // 7/2: black video frames: COLMAP finds nothing.
    let mp4 = seq(7, 2).join("data/rgb.mp4");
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

    let out = p.output(&["run", "--json", "-j", "2"]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "a failed task makes the exit status 1: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = support::Run(serde_json::from_slice(&out.stdout).unwrap());
    let failed = run.ids("failed");
    let reason = |id: &str| {
        let r = run.reason(id);
        println!("{id}: {r}\n");
        r
    };
    let expect = |id: &str, words: &[&str]| {
        assert!(
            failed.contains(&id.to_string()),
            "{id} did not fail: {failed:?}"
        );
        let r = reason(id);
        for w in words {
            assert!(r.contains(w), "{id}: no `{w}` in: {r}");
        }
    };
    // Every stage locates a sequence's files first, and the calibration is
    // one it requires: the first stage, frames, names it.
    expect(
        "frames/dataset_1/keyframe_2",
        &["dataset_1/keyframe_2", "endoscope_calibration.yaml"],
    );
    expect(
        "frames/dataset_2/keyframe_1",
        &["dataset_2/keyframe_1/data/rgb.mp4"],
    );
    expect(
        "frames/dataset_2/keyframe_2",
        &["dataset_2/keyframe_2/data/frame_data.tar.gz"],
    );
    expect(
        "colmap/dataset_3/keyframe_1",
        &["dataset_3/keyframe_1/left_depth_map.tiff"],
    );
    expect(
        "colmap/dataset_3/keyframe_2",
        &[
            "dataset_3/keyframe_2/endoscope_calibration.yaml",
            "non-finite",
            "M1",
        ],
    );
    expect(
        "colmap/dataset_4/keyframe_1",
        &[
            "dataset_4/keyframe_1/endoscope_calibration.yaml",
            "missing key `D2`",
        ],
    );
    expect(
        "frames/dataset_4/keyframe_2",
        &["frame_data000003.json", "camera-pose", "3x4"],
    );
    expect(
        "reproject/dataset_5/keyframe_1",
        &["dataset_5/keyframe_1/data/scene_points.tar.gz"],
    );
    expect(
        "colmap/dataset_5/keyframe_2",
        &["dataset_5/keyframe_2/endoscope_calibration.yaml", "M1"],
    );
    // The keyframe depth is the registration gate's evidence, so colmap
    // is the first to read it.
    expect(
        "colmap/dataset_6/keyframe_1",
        &["dataset_6/keyframe_1/left_depth_map.tiff: truncated"],
    );
    let r = reason("scale/dataset_6/keyframe_1");
    assert!(
        r.starts_with("upstream task colmap/dataset_6/keyframe_1 failed: "),
        "{r}"
    );
    expect(
        "frames/dataset_6/keyframe_2",
        &["video has 8 frames but there are 7 frame_data files"],
    );
    assert_eq!(failed.len(), 11, "{failed:?}");
    // Sequences COLMAP cannot register are refused after the whole ladder,
    // each attempt with its reason.
    assert_eq!(
        run.ids("refused"),
        ["colmap/dataset_7/keyframe_1", "colmap/dataset_7/keyframe_2"]
    );
    for id in ["colmap/dataset_7/keyframe_1", "colmap/dataset_7/keyframe_2"] {
        let r = reason(id);
        assert!(
            r.starts_with(
                "refused: no registration passed the quality gate (2 attempts): as configured: failed ("
            ),
            "{r}"
        );
    }
    assert!(reason("colmap/dataset_7/keyframe_1").contains("the keyframe is not registered"));

    // The good sequence's release is whole; every bad one's dependents are
    // skipped and none has anything that looks like a finished release.
    assert!(
        run.executed()
            .contains(&"reproject/dataset_1/keyframe_1".to_string())
    );
    assert!(p.path("out/dataset_1/keyframe_1/frame_log.json").is_file());
    for (d, k) in (1..=7).flat_map(|d| [(d, 1), (d, 2)]).skip(1) {
        let log = p.path(&format!("out/dataset_{d}/keyframe_{k}/frame_log.json"));
        assert!(!log.exists(), "dataset_{d}/keyframe_{k} has a frame log");
        if (d, k) != (5, 1) {
            let id = format!("reproject/dataset_{d}/keyframe_{k}");
            assert!(run.ids("skipped").contains(&id), "{id} should be skipped");
        }
    }
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
}

/// `dir/NAME.tar.gz` rewritten with `edit` applied to every member (name,
/// bytes) -> new bytes, or `None` to leave the member out.
fn rewrite_tar_gz(path: &Path, mut edit: impl FnMut(&str, Vec<u8>) -> Option<Vec<u8>>) {
    use std::io::Read;
    let gz = std::fs::read(path).unwrap();
    let mut archive = tar::Archive::new(flate2::read::GzDecoder::new(&gz[..]));
    let mut out = tar::Builder::new(Vec::new());
    for entry in archive.entries().unwrap() {
        let mut entry = entry.unwrap();
        let name = entry.path().unwrap().to_string_lossy().into_owned();
        let mut bytes = Vec::new();
        entry.read_to_end(&mut bytes).unwrap();
        let Some(bytes) = edit(&name, bytes) else {
            continue;
        };
        let mut h = entry.header().clone();
        h.set_size(bytes.len() as u64);
        h.set_cksum();
        out.append_data(&mut h, &name, &bytes[..]).unwrap();
    }
    let tar = out.into_inner().unwrap();
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut e, &tar).unwrap();
    let _ = std::fs::remove_file(path);
    std::fs::write(path, e.finish().unwrap()).unwrap();
}

/// Keeps the first `keep` of `n` bytes of a file (rewritten, not in place:
/// dataset files may be hardlinks).
fn cut(path: &Path, keep: impl Fn(usize) -> usize) {
    let bytes = std::fs::read(path).unwrap();
    let _ = std::fs::remove_file(path);
    std::fs::write(path, &bytes[..keep(bytes.len())]).unwrap();
}

/// The count field of the IFD entry `tag` of a little-endian TIFF set to `count`.
fn set_tiff_count(path: &Path, tag: u16, count: impl Fn(u32) -> u32) {
    let mut b = std::fs::read(path).unwrap();
    assert_eq!(&b[..2], b"II", "a little-endian TIFF");
    let ifd = u32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    let n = u16::from_le_bytes(b[ifd..ifd + 2].try_into().unwrap()) as usize;
    let e = (0..n)
        .map(|k| ifd + 2 + 12 * k)
        .find(|&e| u16::from_le_bytes(b[e..e + 2].try_into().unwrap()) == tag)
        .expect("the tag is in the IFD");
    let old = u32::from_le_bytes(b[e + 4..e + 8].try_into().unwrap());
    b[e + 4..e + 8].copy_from_slice(&count(old).to_le_bytes());
    let _ = std::fs::remove_file(path);
    std::fs::write(path, &b).unwrap();
}
