//! `scaredc export` (issue 27) through the real binary, on one small release
//! built once (real ffmpeg and COLMAP: a training sequence, a validation
//! sequence and a training sequence whose COLMAP is refused, textureless;
//! 5 frames each at 320x256, the SCARED stages with the keyframe stage and
//! the split, no stereo release or report): the monodepth tree read exactly
//! as the SCARED loaders read it (`tests/python/read_monodepth.py`: paths,
//! `cv2.imread(path, 3)[:, :, 0][0:1024]`, the off-by-one, gt_depths.npz),
//! the HF folder loaded offline by `datasets` with every value of a few rows
//! compared with the release (`tests/python/read_hf.py`), nothing of the
//! refused sequence but its keyframe in either, and a re-export that
//! touches no file.

use crate::support;

use std::collections::BTreeMap;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use serde_json::Value;

const TRAIN: &str = "dataset_1/keyframe_1";
const VAL: &str = "dataset_1/keyframe_2";
const REFUSED: &str = "dataset_1/keyframe_3";

/// The SCARED stages, the keyframe stage and the split (its paper preset:
/// 1_1 and 1_3 train, 1_2 validation).
const STAGES: &str = r#"
[stages.keyframe]
kind = "keyframe"

[stages.split]
kind = "split"
after = ["reproject", "keyframe"]
"#;

struct Fixture {
    project: support::Project,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let project = support::Project::synth(
            // Full: `--labels original` exports `original/depth/`, which a
            // compact release does not publish.
            &support::scared_pipeline(
                "min_registered = 4",
                &format!("{}{}", support::FULL_REPROJECT, STAGES),
            ),
            support::Synth::new("1", 3, 5)
                .scan_error("exact")
                .case(&format!("{REFUSED}=textureless")),
        );
        let out = project.output(&["run", "--json", "-j", "2"]);
        let run = support::Run(serde_json::from_slice(&out.stdout).unwrap());
        assert_eq!(
            run.ids("refused"),
            [format!("colmap/{REFUSED}")],
            "{}",
            run.0
        );
        assert_eq!(run.count("failed"), 0, "{}", run.0);
        Fixture { project }
    })
}

/// `scaredc export --format FORMAT DIR --json [extra]`, asserting success.
fn export(p: &support::Project, format: &str, dir: &str, extra: &[&str]) -> Value {
    let mut args = vec!["export", "--format", format, dir, "--json"];
    args.extend(extra);
    let text = p.ok(&args);
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

fn python(script: &str, args: &[&str]) -> String {
    let out = Command::new("python3")
        .arg(support::python_checker(script))
        .args(args)
        .output()
        .expect("python3 runs (scripts/setup.sh installs it)");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{script} failed ({}; run scripts/setup.sh if a package is missing):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
    stdout
}

/// Every file below `dir` with its size, mtime (ns) and inode.
fn stats(dir: &Path) -> BTreeMap<PathBuf, (u64, i64, i64, u64)> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let m = std::fs::symlink_metadata(&p).unwrap();
            if m.is_dir() {
                stack.push(p.clone());
            }
            out.insert(p, (m.len(), m.mtime(), m.mtime_nsec(), m.ino()));
        }
    }
    out
}

/// Every file path below `dir`, relative to it.
fn files(dir: &Path) -> Vec<String> {
    stats(dir)
        .keys()
        .filter(|p| p.is_file())
        .map(|p| p.strip_prefix(dir).unwrap().to_string_lossy().into_owned())
        .collect()
}

#[test]
fn the_monodepth_export_reads_as_the_scared_loaders_read_it() {
    let f = fixture();
    let p = &f.project;
    let outcome = export(p, "monodepth", "exports/monodepth", &[]);
    assert_eq!(outcome["written"], true, "{outcome}");
    let r = &outcome["report"];
    // 5 frames each side of the split, and the keyframes: 1_1 and 1_3's on the
    // train side (neither with neighbours), 1_2's on the validation side.
    let registered = |seq: &str| -> u64 {
        let log: Value =
            serde_json::from_str(&p.read(&format!("out/{seq}/frame_log.json"))).unwrap();
        log["registered"].as_array().unwrap().len() as u64
    };
    let (train_video, val_video) = (registered(TRAIN), registered(VAL));
    assert!(train_video >= 4 && val_video >= 4, "{outcome}");
    assert_eq!(
        r["frames"]["dataset1/keyframe1"],
        train_video + 1,
        "{outcome}"
    );
    assert_eq!(r["frames"]["dataset1/keyframe3"], 1, "{outcome}");
    assert_eq!(r["test_listed"], val_video + 1, "{outcome}");
    let listed = r["train_listed"].as_u64().unwrap();
    assert_eq!(
        listed + r["train_without_neighbours"].as_u64().unwrap(),
        train_video + 2,
        "{outcome}"
    );
    // The first and the last frame lack a neighbour, and so do the keyframes.
    assert!(listed + 4 <= train_video + 2 && listed >= 1, "{outcome}");
    assert_eq!(r["images"]["copied"], 0, "{outcome}");
    assert_eq!(r["right_images"], true, "{outcome}");

    let dir = p.path("exports/monodepth");
    let out = p.path("out");
    let text = python(
        "read_monodepth.py",
        &[
            &dir.to_string_lossy(),
            &out.to_string_lossy(),
            "endovis",
            "corrected",
        ],
    );
    assert!(text.ends_with("ok\n"), "{text}");
    // The images are the release's own files (hardlinks), never a copy.
    let a = std::fs::metadata(dir.join("dataset1/keyframe1/image_02/data/0000000001.png")).unwrap();
    let b = std::fs::metadata(out.join(format!("{TRAIN}/rgb_frames/frame000000.png"))).unwrap();
    assert_eq!(a.ino(), b.ino());
    let readme = std::fs::read_to_string(dir.join("README.md")).unwrap();
    assert!(
        readme.contains("scene_points{n-1:06d}.tiff") && readme.contains("AF-SfMLearner"),
        "{readme}"
    );

    // The refused sequence: its keyframe alone (image 0 and its depth).
    let refused: Vec<String> = files(&dir)
        .into_iter()
        .filter(|f| f.starts_with("dataset1/keyframe3/"))
        .collect();
    assert_eq!(
        refused,
        [
            "dataset1/keyframe3/image_02/data/0000000000.png",
            "dataset1/keyframe3/image_02/data/groundtruth/scene_points-00001.tiff",
            "dataset1/keyframe3/image_03/data/0000000000.png",
        ]
    );
    let splits = std::fs::read_to_string(dir.join("splits/endovis/train_files.txt")).unwrap();
    assert!(!splits.contains("keyframe3"), "{splits}");

    // Nothing changed: a second export writes nothing, not even the stamp.
    let before = stats(&dir);
    let again = export(p, "monodepth", "exports/monodepth", &[]);
    assert_eq!(again["written"], false, "{again}");
    assert_eq!(again["key"], outcome["key"]);
    assert_eq!(stats(&dir), before);
    // Other options are another key.
    let original = export(
        p,
        "monodepth",
        "exports/monodepth",
        &["--labels", "original"],
    );
    assert_eq!(original["written"], true, "{original}");
    assert_ne!(original["key"], outcome["key"]);
    let text = python(
        "read_monodepth.py",
        &[
            &dir.to_string_lossy(),
            &out.to_string_lossy(),
            "endovis",
            "original",
        ],
    );
    assert!(text.ends_with("ok\n"), "{text}");
}

#[test]
fn the_hf_export_loads_offline_in_datasets_with_the_release_values() {
    let f = fixture();
    let p = &f.project;
    // Shards of at most 3 samples, so that a split spans several.
    let outcome = export(p, "hf", "exports/hf", &["--max-shard-samples", "3"]);
    assert_eq!(outcome["written"], true, "{outcome}");
    let shards = &outcome["report"]["shards"];
    assert!(shards["train"].as_array().unwrap().len() >= 2, "{outcome}");
    assert!(
        shards["validation"].as_array().unwrap().len() >= 2,
        "{outcome}"
    );
    let samples = &outcome["report"]["samples"];
    assert_eq!(
        samples["train"][REFUSED], 1,
        "the refused sequence's keyframe alone: {outcome}"
    );

    let dir = p.path("exports/hf");
    let card = std::fs::read_to_string(dir.join("README.md")).unwrap();
    for needle in [
        "configs:",
        "path: data/train-*.tar",
        "path: data/validation-*.tar",
        "arXiv:2101.01133",
        "SCARED-C: Corrected Camera Poses",
        "SCARED's terms of use apply",
        "ro-crate-metadata.json",
        "[stages.colmap]",
    ] {
        assert!(card.contains(needle), "no {needle:?} in the card:\n{card}");
    }
    let cache = tempfile::tempdir().unwrap();
    let text = python(
        "read_hf.py",
        &[
            &dir.to_string_lossy(),
            &p.path("out").to_string_lossy(),
            &cache.path().to_string_lossy(),
            "3",
        ],
    );
    assert!(text.ends_with("ok\n"), "{text}");
    assert!(
        text.contains(&format!("\"{REFUSED}\", 0, \"keyframe\"")),
        "{text}"
    );
    // No video frame of the refused sequence in any shard.
    for shard in shards["train"].as_array().unwrap() {
        let mut a =
            tar::Archive::new(std::fs::File::open(dir.join(shard.as_str().unwrap())).unwrap());
        for e in a.entries().unwrap() {
            let name = e.unwrap().path().unwrap().to_string_lossy().into_owned();
            assert!(!name.starts_with("1_3_video"), "{name} in {shard}");
        }
    }
    let before = stats(&dir);
    let again = export(p, "hf", "exports/hf", &["--max-shard-samples", "3"]);
    assert_eq!(again["written"], false, "{again}");
    assert_eq!(stats(&dir), before);
}

#[test]
fn an_export_never_replaces_a_directory_that_is_not_an_export() {
    let f = fixture();
    let p = &f.project;
    p.write("exports/mine/notes.txt", "mine");
    let out = p.output(&["export", "--format", "monodepth", "exports/mine"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is not a scaredc export"), "{err}");
    assert_eq!(p.read("exports/mine/notes.txt"), "mine");
}
