//! The release-root files (RO-Crate, preview, `SHA256SUMS`) at SCARED
//! size, on synthetic releases: 45 sequences with SCARED-C's layout (13
//! per-frame series per sequence, its per-sequence files, a split and a
//! report), committed straight into a cache and an out tree through the
//! engine's API (no tasks run), frames per sequence chosen for about N
//! outputs. Per size it prints
//!
//! `release_crate outputs=N crate_bytes=.. preview_bytes=.. sha256sums_bytes=.. entities=..
//! first_build_seconds=.. (every object's sha256 computed) rebuild_seconds=.. (memo warm)
//! noop_refresh_seconds=.. (nothing changed: nothing written) one_sequence_refresh_seconds=..`
//!
//! `RELEASE_CRATE_SIZES=25000,300000` sets the sizes; with
//! `RELEASE_CRATE_VALIDATE=1` each crate is also checked by
//! `tests/python/validate_rocrate.py` (roc-validator at REQUIRED, offline),
//! and its verdict printed.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use scaredc::engine::cache::Cache;
use scaredc::engine::hash::ContentHash;
use scaredc::engine::key::{SCHEMA_SALT, TaskKey};
use scaredc::engine::outtree::OutTree;
use scaredc::engine::record::{ActionRecord, RunInfo};
use scaredc::engine::rocrate;
use scaredc::engine::task::{OutputFile, TaskId, UsedRef};

const SEQUENCES: usize = 45;
/// Per-frame series per sequence, by task (SCARED-C's full layout).
const SERIES: &[(&str, &[&str])] = &[
    (
        "frames",
        &[
            "rgb_frames/frame",
            "frames/left/",
            "frames/right/",
            "frame_data/frame_data",
        ],
    ),
    (
        "reproject",
        &[
            "depth/depth",
            "scene_points/scene_points",
            "original/depth/depth",
            "original/scene_points/scene_points",
        ],
    ),
    (
        "stereo",
        &[
            "stereo/left/frame",
            "stereo/right/frame",
            "stereo/mask/mask",
            "stereo/disparity/disparity",
            "stereo/depth/depth",
        ],
    ),
];
/// Per-sequence single files, by task.
const SINGLES: &[(&str, &[&str])] = &[
    (
        "frames",
        &["frames/frames.json", "intrinsics.yaml", "frame_log.json"],
    ),
    (
        "keyframe",
        &[
            "keyframe/depth.exr",
            "keyframe/intrinsics.yaml",
            "keyframe/keyframe.json",
            "keyframe/left.png",
            "keyframe/right.png",
            "keyframe/scene_points.tiff",
            "keyframe/stereo/depth.tiff",
            "keyframe/stereo/disparity.tiff",
            "keyframe/stereo/left.png",
            "keyframe/stereo/mask.png",
            "keyframe/stereo/rectification.yaml",
            "keyframe/stereo/right.png",
        ],
    ),
    (
        "colmap",
        &[
            "colmap/registration.json",
            "colmap/sparse/0/cameras.bin",
            "colmap/sparse/0/images.bin",
            "colmap/sparse/0/points3D.bin",
        ],
    ),
    (
        "scale",
        &[
            "scale/poses.json",
            "scale/scale.json",
            "poses/trajectory_corrected.txt",
            "poses/trajectory_kinematic.txt",
            "poses/colmap/cameras.bin",
            "poses/colmap/images.bin",
            "poses/colmap/points3D.bin",
        ],
    ),
    ("reproject", &["label_quality.json"]),
    (
        "stereo",
        &["stereo/rectification.yaml", "stereo/stereo.json"],
    ),
    ("eval", &["eval/metrics.json"]),
];

fn ext(stem: &str) -> &'static str {
    match stem {
        s if s.contains("depth") && !s.starts_with("stereo") => "exr",
        s if s.contains("scene_points")
            || s.contains("disparity")
            || s.starts_with("stereo/depth") =>
        {
            "tiff"
        }
        s if s.contains("frame_data") => "json",
        _ => "png",
    }
}

struct Tree {
    _tmp: tempfile::TempDir,
    cache: Cache,
    out: OutTree,
    pipeline: std::path::PathBuf,
}

/// A committed, materialised result: objects stored and hardlinked into
/// the out tree, record written, state set. Returns its key hash.
fn commit(
    t: &Tree,
    task: &str,
    inputs: &BTreeMap<String, ContentHash>,
    files: Vec<(String, Vec<u8>)>,
    uses: BTreeMap<String, Vec<UsedRef>>,
    upstream: BTreeMap<TaskId, ContentHash>,
    salt: &str,
) -> ContentHash {
    let mut manifest = BTreeMap::new();
    let staged = t.cache.root().join("staged");
    for (rel, content) in files {
        let hash = ContentHash::of_bytes(&content);
        std::fs::write(&staged, &content).unwrap();
        t.cache.store_object(&staged, &hash).unwrap();
        let dst = t.out.path_of(&rel);
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        let _ = std::fs::remove_file(&dst);
        std::fs::hard_link(t.cache.object_path(&hash), &dst).unwrap();
        let size = content.len() as u64;
        manifest.insert(rel, OutputFile::published(hash, size));
    }
    let key = TaskKey {
        schema: SCHEMA_SALT.to_string(),
        task: TaskId(task.to_string()),
        stage: task.split('/').next().unwrap().to_string(),
        version: 1,
        params: serde_json::json!({ "salt": salt }),
        inputs: inputs.clone(),
        upstream: BTreeMap::new(),
        tools: BTreeMap::new(),
        incomplete: BTreeMap::new(),
        resolved: BTreeMap::new(),
    };
    let key_hash = key.hash();
    let rec = ActionRecord {
        key_hash,
        key,
        group: None,
        upstream_keys: upstream,
        manifest,
        uses,
        run: RunInfo {
            commands: vec![],
            scaredc_version: "bench".into(),
            git_commit: "bench".into(),
            host: "bench".into(),
            started: "2025-01-01T00:00:00Z".into(),
            ended: "2025-01-01T00:00:01Z".into(),
            exit_status: 0,
            threads: None,
            slurm: None,
        },
        refused: None,
    };
    t.cache.write_action(&rec).unwrap();
    t.out.set_state(&rec.key.task, key_hash).unwrap();
    key_hash
}

/// The per-frame outputs of one task of one sequence, with narrowed uses
/// for the reprojection (each frame from its frame data and the poses).
fn series_files(
    seq: &str,
    task: &str,
    stems: &[&str],
    frames: usize,
    salt: &str,
) -> (Vec<(String, Vec<u8>)>, BTreeMap<String, Vec<UsedRef>>) {
    let mut files = Vec::new();
    let mut uses = BTreeMap::new();
    for stem in stems {
        for f in 0..frames {
            let rel = format!("{seq}/{stem}{f:06}.{}", ext(stem));
            if task == "reproject" {
                let data = format!("{seq}/frame_data/frame_data{f:06}.json");
                let poses = format!("{seq}/scale/poses.json");
                let u = vec![
                    UsedRef::Upstream(TaskId(format!("frames/{seq}")), data),
                    UsedRef::Upstream(TaskId(format!("scale/{seq}")), poses),
                    UsedRef::Input(format!("{seq}/data/frame_data/frame_data{f:06}.json")),
                ];
                uses.insert(rel.clone(), u);
            }
            files.push((rel.clone(), format!("{rel} {salt}\n").into_bytes()));
        }
    }
    (files, uses)
}

/// Every task of one sequence; `salt` changes every output's bytes.
fn commit_sequence(t: &Tree, s: usize, frames: usize, salt: &str) -> BTreeMap<TaskId, ContentHash> {
    let seq = format!("dataset_{}/keyframe_{}", s / 5 + 1, s % 5 + 1);
    let mut inputs: BTreeMap<String, ContentHash> = (0..frames)
        .map(|f| {
            let p = format!("{seq}/data/frame_data/frame_data{f:06}.json");
            (p.clone(), ContentHash::of_bytes(p.as_bytes()))
        })
        .collect();
    let video = format!("{seq}/data/rgb.mp4");
    inputs.insert(video.clone(), ContentHash::of_bytes(video.as_bytes()));
    let mut keys = BTreeMap::new();
    let tasks = [
        "frames",
        "keyframe",
        "colmap",
        "scale",
        "reproject",
        "stereo",
        "eval",
    ];
    for task in tasks {
        let stems = SERIES
            .iter()
            .find(|(t, _)| *t == task)
            .map_or(&[][..], |x| x.1);
        let (mut files, mut uses) = series_files(&seq, task, stems, frames, salt);
        for single in SINGLES
            .iter()
            .filter(|(t, _)| *t == task)
            .flat_map(|x| x.1.iter())
        {
            let rel = format!("{seq}/{single}");
            files.push((rel.clone(), format!("{rel} {salt}\n").into_bytes()));
        }
        if matches!(task, "reproject" | "eval") {
            let (dir, stem) = if task == "reproject" {
                ("overlays", "overlay")
            } else {
                ("eval", "error_map_")
            };
            for f in [0, frames / 2, frames - 1] {
                let rel = format!("{seq}/{dir}/{stem}{f:06}.png");
                files.push((rel.clone(), format!("{rel} {salt}\n").into_bytes()));
            }
        }
        if !uses.is_empty() {
            for (rel, _) in &files {
                uses.entry(rel.clone()).or_insert_with(Vec::new);
            }
        }
        let id = format!("{task}/{seq}");
        let task_inputs = if task == "frames" {
            inputs.clone()
        } else {
            BTreeMap::new()
        };
        let k = commit(t, &id, &task_inputs, files, uses, keys.clone(), salt);
        keys.insert(TaskId(id), k);
    }
    keys
}

fn make_tree(frames: usize) -> Tree {
    let tmp = tempfile::tempdir().expect("temp dir");
    let cache = Cache::open(&tmp.path().join("cache")).unwrap();
    let out = OutTree::new(&tmp.path().join("out"));
    let pipeline = tmp.path().join("pipeline.toml");
    std::fs::write(&pipeline, "[pipeline]\ndataset = \"data\"\n").unwrap();
    let t = Tree {
        _tmp: tmp,
        cache,
        out,
        pipeline,
    };
    let mut all = BTreeMap::new();
    for s in 0..SEQUENCES {
        all.extend(commit_sequence(&t, s, frames, "1"));
    }
    let splits = ["splits/train.csv", "splits/val.csv", "splits/test.csv"];
    let files = splits
        .iter()
        .map(|p| (p.to_string(), p.as_bytes().to_vec()))
        .collect();
    commit(
        &t,
        "split",
        &BTreeMap::new(),
        files,
        BTreeMap::new(),
        all.clone(),
        "1",
    );
    let mut report = vec![("report/index.html".to_string(), b"<html>".to_vec())];
    for s in 0..SEQUENCES {
        for i in 0..6 {
            let p = format!("report/thumbs/seq{s:02}_{i}.png");
            report.push((p.clone(), p.into_bytes()));
        }
    }
    commit(
        &t,
        "report",
        &BTreeMap::new(),
        report,
        BTreeMap::new(),
        all,
        "1",
    );
    t
}

fn file_len(p: &Path) -> u64 {
    std::fs::metadata(p).map_or(0, |m| m.len())
}

fn validate(t: &Tree) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/validate_rocrate.py");
    let http = t.cache.root().join("http");
    let start = Instant::now();
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(t.out.root())
        .arg(&http)
        .output()
        .expect("python3 runs");
    let text = String::from_utf8_lossy(&out.stdout);
    let verdict = text
        .lines()
        .find(|l| l.contains("RO-Crate is"))
        .unwrap_or("no verdict line");
    println!(
        "release_crate_validate ok={} seconds={:.1} verdict={:?}",
        out.status.success(),
        start.elapsed().as_secs_f64(),
        verdict.trim()
    );
    if !out.status.success() {
        println!("{text}\n{}", String::from_utf8_lossy(&out.stderr));
    }
}

fn bench(target: usize) {
    let per_frame: usize = SERIES.iter().map(|(_, s)| s.len()).sum();
    let frames = (target / SEQUENCES / per_frame).max(8);
    let t = make_tree(frames);
    let start = Instant::now();
    let m = rocrate::write_release_metadata(&t.out, &t.cache, &t.pipeline).unwrap();
    let first = start.elapsed().as_secs_f64();
    let start = Instant::now();
    rocrate::write_release_metadata(&t.out, &t.cache, &t.pipeline).unwrap();
    let rebuild = start.elapsed().as_secs_f64();
    // The first refresh writes (no stamp yet); the second must not.
    rocrate::refresh_release_metadata(&t.out, &t.cache, &t.pipeline).unwrap();
    let start = Instant::now();
    let wrote = rocrate::refresh_release_metadata(&t.out, &t.cache, &t.pipeline).unwrap();
    let noop = start.elapsed().as_secs_f64();
    assert!(!wrote, "a refresh with nothing changed writes nothing");
    // One sequence's outputs change (as a rerun with other params would).
    commit_sequence(&t, 0, frames, "2");
    let start = Instant::now();
    let wrote = rocrate::refresh_release_metadata(&t.out, &t.cache, &t.pipeline).unwrap();
    let one = start.elapsed().as_secs_f64();
    assert!(wrote, "a changed sequence rewrites the release files");

    let root = t.out.root();
    let outputs = std::fs::read_to_string(root.join(rocrate::SHA256SUMS))
        .unwrap()
        .lines()
        .count()
        - 1;
    let entities = m.crate_json["@graph"].as_array().map_or(0, |g| g.len());
    println!(
        "release_crate outputs={outputs} sequences={SEQUENCES} frames_per_sequence={frames} \
crate_bytes={} preview_bytes={} sha256sums_bytes={} entities={entities} file_entities={} \
first_build_seconds={first:.2} rebuild_seconds={rebuild:.2} noop_refresh_seconds={noop:.3} \
one_sequence_refresh_seconds={one:.2}",
        file_len(&root.join(rocrate::CRATE_METADATA)),
        file_len(&root.join(rocrate::CRATE_PREVIEW)),
        file_len(&root.join(rocrate::SHA256SUMS)),
        m.files,
    );
    if std::env::var_os("RELEASE_CRATE_VALIDATE").is_some() {
        validate(&t);
    }
}

fn main() {
    // RUST_LOG=scaredc=debug prints the refresh's phases with their times.
    let _ = tracing_subscriber::fmt()
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .try_init();
    let sizes: Vec<usize> = std::env::var("RELEASE_CRATE_SIZES")
        .unwrap_or_else(|_| "25000,300000".into())
        .split(',')
        .map(|s| {
            s.trim()
                .parse()
                .expect("RELEASE_CRATE_SIZES: output counts")
        })
        .collect();
    for s in sizes {
        bench(s);
    }
}
