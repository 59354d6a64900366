//! The crate's structure on synthetic releases: its entities do not grow
//! with the number of frames, what stays per file does, and the preview
//! anchors every file.

use std::collections::BTreeMap;

use serde_json::{Value, json};

use super::super::cache::Cache;
use super::super::hash::ContentHash;
use super::super::key::{SCHEMA_SALT, TaskKey};
use super::super::outtree::OutTree;
use super::super::record::{ActionRecord, RunInfo};
use super::super::task::{OutputFile, TaskId, UsedRef};
use super::entities::{param_type, param_value};
use super::*;

#[test]
fn param_types_are_schema_org_types() {
    assert_eq!(param_type(&json!(true)), "Boolean");
    assert_eq!(param_type(&json!(3)), "Integer");
    assert_eq!(param_type(&json!(0.5)), "Float");
    assert_eq!(param_type(&json!("x")), "Text");
    assert_eq!(param_type(&json!({"a": 1})), "StructuredValue");
    assert_eq!(param_value(&json!({"a": 1})), json!("{\"a\":1}"));
}

/// A committed, materialised task result in `cache` and `out`: `files`
/// (path, content) stored as objects, linked into the tree, with `uses`.
fn commit(
    cache: &Cache,
    out: &OutTree,
    task: &str,
    inputs: &[String],
    files: &[(String, String)],
    uses: BTreeMap<String, Vec<UsedRef>>,
    upstream: &[(&str, ContentHash)],
) -> ContentHash {
    let mut manifest = BTreeMap::new();
    for (rel, content) in files {
        let hash = ContentHash::of_bytes(content.as_bytes());
        let staged = cache.root().join("staged");
        std::fs::write(&staged, content).unwrap();
        cache.store_object(&staged, &hash).unwrap();
        let dst = out.path_of(rel);
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        std::fs::write(&dst, content).unwrap();
        let size = content.len() as u64;
        manifest.insert(rel.clone(), OutputFile::published(hash, size));
    }
    let key = TaskKey {
        schema: SCHEMA_SALT.to_string(),
        task: TaskId(task.to_string()),
        stage: task.split('/').next().unwrap().to_string(),
        version: 1,
        params: json!({"n": 1}),
        inputs: inputs
            .iter()
            .map(|i| (i.clone(), ContentHash::of_bytes(i.as_bytes())))
            .collect(),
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
        upstream_keys: upstream
            .iter()
            .map(|(t, k)| (TaskId(t.to_string()), *k))
            .collect(),
        manifest,
        uses,
        run: RunInfo {
            commands: vec![],
            scaredc_version: "0".into(),
            git_commit: "x".into(),
            host: "h".into(),
            started: "2025-01-01T00:00:00Z".into(),
            ended: "2025-01-01T00:00:01Z".into(),
            exit_status: 0,
            threads: None,
            slurm: None,
        },
        refused: None,
    };
    cache.write_action(&rec).unwrap();
    out.set_state(&rec.key.task, key_hash).unwrap();
    key_hash
}

struct Built {
    crate_json: Value,
    crate_bytes: usize,
    preview: String,
    sums: String,
}

/// One sequence `s` of `n` frames: a `frames` task reading `n` dataset
/// frames and writing two per-frame series, a metadata file and three
/// numbered overlays; an `eval` task whose per-frame error maps each use
/// one frame of it (narrowed), plus its metrics.
fn release(n: usize) -> Built {
    let d = tempfile::tempdir().unwrap();
    let cache = Cache::open(&d.path().join("cache")).unwrap();
    let out = OutTree::new(&d.path().join("out"));
    let inputs: Vec<String> = (0..n).map(|i| format!("s/frames/{i:06}.png")).collect();
    let mut files: Vec<(String, String)> = Vec::new();
    for i in 0..n {
        files.push((format!("s/rgb/frame{i:06}.png"), format!("rgb {i}")));
        files.push((format!("s/depth/depth{i:06}.exr"), format!("depth {i}")));
    }
    files.push(("s/meta.json".into(), "{}".into()));
    for i in [0, n / 2, n - 1] {
        files.push((format!("s/overlays/overlay{i:06}.png"), format!("ov {i}")));
    }
    let frames = commit(
        &cache,
        &out,
        "frames/s",
        &inputs,
        &files,
        BTreeMap::new(),
        &[],
    );
    let mut eval: Vec<(String, String)> = (0..n)
        .map(|i| (format!("s/eval/err{i:06}.png"), format!("err {i}")))
        .collect();
    let mut uses: BTreeMap<String, Vec<UsedRef>> = eval
        .iter()
        .enumerate()
        .map(|(i, (rel, _))| {
            let up = UsedRef::Upstream(TaskId("frames/s".into()), format!("s/rgb/frame{i:06}.png"));
            (rel.clone(), vec![up, UsedRef::Input(inputs[i].clone())])
        })
        .collect();
    eval.push(("s/eval/metrics.json".into(), "{\"m\": 1}".into()));
    uses.insert("s/eval/metrics.json".into(), vec![]);
    commit(
        &cache,
        &out,
        "eval/s",
        &inputs,
        &eval,
        uses,
        &[("frames/s", frames)],
    );
    let pipeline = d.path().join("pipeline.toml");
    std::fs::write(&pipeline, "[pipeline]\n").unwrap();
    let m = write_release_metadata(&out, &cache, &pipeline).unwrap();
    let read = |f: &str| std::fs::read_to_string(out.path_of(f)).unwrap();
    Built {
        crate_json: m.crate_json,
        crate_bytes: read(CRATE_METADATA).len(),
        preview: read(CRATE_PREVIEW),
        sums: read(SHA256SUMS),
    }
}

fn entity<'a>(crate_json: &'a Value, id: &str) -> &'a Value {
    crate_json["@graph"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["@id"] == id)
        .unwrap_or_else(|| panic!("no entity {id}"))
}

fn ids_of(v: &Value) -> Vec<String> {
    match v {
        Value::Array(a) => a
            .iter()
            .map(|x| x["@id"].as_str().unwrap().to_string())
            .collect(),
        x => vec![x["@id"].as_str().unwrap().to_string()],
    }
}

#[test]
fn the_crate_has_as_many_entities_for_ten_frames_as_for_a_thousand() {
    let small = release(10);
    let big = release(1000);
    let count = |b: &Built| b.crate_json["@graph"].as_array().unwrap().len();
    assert_eq!(count(&small), count(&big));
    // Only counts, sizes and first/last names differ: a few bytes, not
    // 990 frames' worth.
    assert!(
        big.crate_bytes < small.crate_bytes + 200,
        "{} vs {}",
        big.crate_bytes,
        small.crate_bytes
    );
    assert!(big.preview.len() < small.preview.len() + 200);
    // The per-file hashes are all in SHA256SUMS: 3 series of 1000, the
    // metadata, 3 overlays, the metrics and the pipeline file.
    assert_eq!(big.sums.lines().count(), 3000 + 1 + 3 + 1 + 1);

    let c = &big.crate_json;
    let rgb = entity(c, "s/rgb/");
    assert_eq!(rgb["@type"], "Dataset");
    assert_eq!(rgb["fileCount"], 1000);
    assert_eq!(rgb["filePattern"], "frame*.png");
    let size: usize = (0..1000).map(|i| format!("rgb {i}").len()).sum();
    assert_eq!(rgb["contentSize"], size.to_string());
    // Per file: the unnumbered files and the three overlays, with hashes.
    for single in [
        "s/meta.json",
        "s/eval/metrics.json",
        "s/overlays/overlay000500.png",
    ] {
        let e = entity(c, single);
        assert_eq!(e["@type"], "File");
        assert_eq!(e["sha256"].as_str().unwrap().len(), 64);
    }
    let frames = entity(c, "#task/frames/s");
    assert_eq!(ids_of(&frames["object"])[0], "#input/s/frames/*.png");
    let results = ids_of(&frames["result"]);
    assert!(results.contains(&"s/depth/".to_string()), "{results:?}");
    assert_eq!(results.len(), 2 + 1 + 3);
    let eval = entity(c, "#task/eval/s");
    assert!(ids_of(&eval["object"]).contains(&"s/rgb/".to_string()));
    let root = entity(c, "./");
    assert!(ids_of(&root["hasPart"]).contains(&"s/eval/".to_string()));
    assert_eq!(
        entity(c, "#input/s/frames/*.png")["description"]
            .as_str()
            .unwrap()[..4],
        *"1000"
    );
}

#[test]
fn the_preview_anchors_every_file_of_the_release() {
    let b = release(20);
    for line in b.sums.lines() {
        let rel = line.split_once("  ").unwrap().1;
        if rel == WORKFLOW_FILE {
            continue;
        }
        let anchor = format!("id=\"{}\"", preview_anchor(rel));
        assert!(b.preview.contains(&anchor), "no {anchor} in the preview");
    }
    // A series is one line, not twenty.
    assert!(
        b.preview
            .contains("s/rgb/frame*.png</a>: 20 files, frame000000.png to frame000019.png")
    );
    assert!(!b.preview.contains("frame000007.png"));
    // The overlays are listed one by one, under their group.
    assert!(b.preview.contains("id=\"f:s/overlays/overlay000010.png\""));
}
