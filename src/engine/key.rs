//! The task key: every input of a task's result in one struct, serialised
//! canonically (sorted maps, no whitespace) and hashed with blake3. Two runs
//! with equal keys must produce the same outputs; that is what makes serving
//! a cached result sound.
//!
//! Upstream tasks enter the key by the hash of their output manifest, not by
//! their key (early cutoff, as in Shake and Bazel: a rerun that reproduces the
//! same bytes leaves downstream keys unchanged).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::hash::ContentHash;
use super::task::{OutputManifest, ResolvedParam, TaskId};

/// Bumped when the key's meaning or the cache layout changes; it invalidates
/// every cached result.
pub const SCHEMA_SALT: &str = "scaredc-key-1";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskKey {
    pub schema: String,
    /// The task id: output paths depend on it (two sequences with identical
    /// inputs still write different files).
    pub task: TaskId,
    pub stage: String,
    pub version: u32,
    /// Resolved params (after overrides).
    pub params: serde_json::Value,
    /// Dataset-relative path -> content hash.
    pub inputs: BTreeMap<String, ContentHash>,
    /// Upstream task -> hash of its output manifest.
    pub upstream: BTreeMap<TaskId, ContentHash>,
    /// Tool name -> probed version string.
    pub tools: BTreeMap<String, String>,
    /// Aggregate tasks only: upstream tasks that did not complete, with how
    /// (`failed: ...`, `skipped: ...`, `refused: ...`). Which upstreams
    /// succeeded is part of the result, so a later fix of a failed one
    /// reruns the aggregate. Left out of the JSON when empty, so keys of
    /// other tasks are unchanged by its existence.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub incomplete: BTreeMap<TaskId, String>,
    /// Params given as `"auto"`, as the stage resolved them from the data.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub resolved: BTreeMap<String, ResolvedParam>,
}

impl TaskKey {
    pub fn hash(&self) -> ContentHash {
        ContentHash::of_bytes(&canonical_json(self))
    }

    /// Human-readable differences from an older key of the same task, as
    /// `status` prints them.
    pub fn diff(&self, old: &TaskKey) -> Vec<String> {
        let mut out = Vec::new();
        if self.schema != old.schema {
            out.push(format!("key schema {} -> {}", old.schema, self.schema));
        }
        if self.version != old.version {
            out.push(format!(
                "stage {} implementation version {} -> {}",
                self.stage, old.version, self.version
            ));
        }
        let mut params = Vec::new();
        diff_json(&self.stage, &old.params, &self.params, &mut params);
        out.extend(params);
        for (name, change) in diff_maps(&old.resolved, &self.resolved) {
            out.push(match change {
                Change::Added => format!(
                    "param {}.{name} resolved to {} ({})",
                    self.stage, self.resolved[name].value, self.resolved[name].because
                ),
                Change::Removed => format!("param {}.{name} no longer auto", self.stage),
                Change::Changed(a, b) => format!(
                    "param {}.{name}: auto -> {} ({}), was {} ({})",
                    self.stage, b.value, b.because, a.value, a.because
                ),
            });
        }
        for (path, change) in diff_maps(&old.inputs, &self.inputs) {
            out.push(match change {
                Change::Added => format!("input {path} added"),
                Change::Removed => format!("input {path} removed"),
                Change::Changed(..) => format!("input {path} content changed"),
            });
        }
        for (tool, change) in diff_maps(&old.tools, &self.tools) {
            out.push(match change {
                Change::Added => format!("tool {tool} added ({})", self.tools[tool]),
                Change::Removed => format!("tool {tool} removed"),
                Change::Changed(a, b) => format!("tool {tool} {a} -> {b}"),
            });
        }
        for (task, change) in diff_maps(&old.incomplete, &self.incomplete) {
            out.push(match change {
                Change::Added => format!(
                    "upstream task {task} did not complete ({})",
                    self.incomplete[task]
                ),
                Change::Removed => format!(
                    "upstream task {task} completed (was {})",
                    old.incomplete[task]
                ),
                Change::Changed(a, b) => format!("upstream task {task}: {a} -> {b}"),
            });
        }
        for (task, change) in diff_maps(&old.upstream, &self.upstream) {
            out.push(match change {
                Change::Added => format!("upstream task {task} added"),
                Change::Removed => format!("upstream task {task} removed"),
                Change::Changed(..) => format!("upstream task {task} produced different output"),
            });
        }
        out
    }
}

enum Change<'a, V> {
    Added,
    Removed,
    Changed(&'a V, &'a V),
}

fn diff_maps<'a, K: Ord, V: PartialEq>(
    old: &'a BTreeMap<K, V>,
    new: &'a BTreeMap<K, V>,
) -> Vec<(&'a K, Change<'a, V>)> {
    let mut out = Vec::new();
    for (k, v) in new {
        match old.get(k) {
            None => out.push((k, Change::Added)),
            Some(o) if o != v => out.push((k, Change::Changed(o, v))),
            Some(_) => {}
        }
    }
    for k in old.keys().filter(|k| !new.contains_key(*k)) {
        out.push((k, Change::Removed));
    }
    out
}

/// Param differences as `param stage.a.b old -> new`.
fn diff_json(path: &str, old: &serde_json::Value, new: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (old, new) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let sub = format!("{path}.{k}");
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => diff_json(&sub, x, y, out),
                    (None, Some(y)) => out.push(format!("param {sub} added ({y})")),
                    (Some(x), None) => out.push(format!("param {sub} removed (was {x})")),
                    (None, None) => unreachable!("key from one of the maps"),
                }
            }
        }
        (a, b) if a != b => out.push(format!("param {path} {a} -> {b}")),
        _ => {}
    }
}

/// Canonical JSON: object keys sorted at every level, no whitespace.
/// Independent of serde_json's `preserve_order` feature.
pub fn canonical_json<T: Serialize + ?Sized>(value: &T) -> Vec<u8> {
    let v = serde_json::to_value(value).expect("keys serialise to JSON");
    let mut out = Vec::new();
    write_canonical(&v, &mut out);
    out
}

fn write_canonical(v: &serde_json::Value, out: &mut Vec<u8>) {
    use serde_json::Value;
    match v {
        Value::Object(map) => {
            let mut entries: Vec<(&String, &Value)> = map.iter().collect();
            entries.sort_by(|a, b| a.0.cmp(b.0));
            out.push(b'{');
            for (i, (k, v)) in entries.into_iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                out.extend(serde_json::to_vec(k).expect("string"));
                out.push(b':');
                write_canonical(v, out);
            }
            out.push(b'}');
        }
        Value::Array(items) => {
            out.push(b'[');
            for (i, item) in items.iter().enumerate() {
                if i > 0 {
                    out.push(b',');
                }
                write_canonical(item, out);
            }
            out.push(b']');
        }
        scalar => out.extend(serde_json::to_vec(scalar).expect("scalar")),
    }
}

/// Out-tree dir for logs. Files below it are diagnostics: materialised and
/// recorded like any output, but left out of [`manifest_hash`], so a log with
/// timings in it does not defeat early cutoff.
pub const LOG_DIR: &str = "logs";

/// Whether an out-tree-relative path is a log (below [`LOG_DIR`]).
pub fn is_log(rel: &str) -> bool {
    rel.split('/').next() == Some(LOG_DIR)
}

/// The hash of an output manifest minus its logs: what a downstream key sees
/// of its upstream.
pub fn manifest_hash(manifest: &OutputManifest) -> ContentHash {
    let content: OutputManifest = manifest
        .iter()
        .filter(|(p, _)| !is_log(p))
        .map(|(p, f)| (p.clone(), f.clone()))
        .collect();
    ContentHash::of_bytes(&canonical_json(&content))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn key(params: serde_json::Value) -> TaskKey {
        TaskKey {
            schema: SCHEMA_SALT.to_string(),
            task: TaskId("reproject/dataset_1/keyframe_1".into()),
            stage: "reproject".into(),
            version: 1,
            params,
            inputs: BTreeMap::from([("a.tiff".to_string(), ContentHash::of_bytes(b"a"))]),
            upstream: BTreeMap::new(),
            incomplete: BTreeMap::new(),
            resolved: BTreeMap::new(),
            tools: BTreeMap::from([("colmap".to_string(), "3.8".to_string())]),
        }
    }

    #[test]
    fn canonical_json_sorts_keys_at_every_level() {
        let v = json!({"b": 1, "a": {"d": [1, {"z": 0, "y": 1}], "c": null}});
        assert_eq!(
            String::from_utf8(canonical_json(&v)).unwrap(),
            r#"{"a":{"c":null,"d":[1,{"y":1,"z":0}]},"b":1}"#
        );
    }

    #[test]
    fn manifest_hash_ignores_logs() {
        use crate::engine::task::OutputFile;
        let f = |h: &str| OutputFile::published(ContentHash::of_bytes(h.as_bytes()), 1);
        let a = OutputManifest::from([
            ("x/d.tiff".to_string(), f("1")),
            ("logs/x.log".to_string(), f("2")),
        ]);
        let mut b = a.clone();
        b.insert("logs/x.log".to_string(), f("3"));
        assert_eq!(manifest_hash(&a), manifest_hash(&b));
        b.insert("x/d.tiff".to_string(), f("4"));
        assert_ne!(manifest_hash(&a), manifest_hash(&b));
    }

    #[test]
    fn key_hash_depends_on_params() {
        assert_eq!(key(json!({"x": 1})).hash(), key(json!({"x": 1})).hash());
        assert_ne!(key(json!({"x": 1})).hash(), key(json!({"x": 2})).hash());
    }

    #[test]
    fn diff_names_each_changed_component() {
        let old = key(json!({"max_depth_mm": 300}));
        let mut new = key(json!({"max_depth_mm": 250}));
        new.inputs
            .insert("a.tiff".into(), ContentHash::of_bytes(b"b"));
        new.tools.insert("colmap".into(), "3.9".into());
        new.upstream
            .insert(TaskId("colmap/x".into()), ContentHash::of_bytes(b""));
        let d = new.diff(&old);
        assert_eq!(
            d,
            [
                "param reproject.max_depth_mm 300 -> 250",
                "input a.tiff content changed",
                "tool colmap 3.8 -> 3.9",
                "upstream task colmap/x added"
            ]
        );
    }
}
