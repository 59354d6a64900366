//! Provenance: what each output file was made from, and how.
//!
//! The task-level part ([`super::record::RunInfo`]) is stored once in the action record;
//! a per-file [`FileProvenance`] is assembled from the record on demand
//! (narrowed by the action's `note_uses`). [`trace`] walks from one output
//! back to the raw dataset files through the upstream records, and
//! [`prov_json`] renders that walk as W3C PROV-JSON
//! (<https://www.w3.org/submissions/prov-json/>).

use std::collections::{BTreeMap, BTreeSet};
use std::time::SystemTime;

use serde::Serialize;
use serde_json::json;

use super::cache::Cache;
use super::hash::ContentHash;
use super::key::is_log;
use super::record::{ActionRecord, SlurmPlacement};
use super::task::{CommandRecord, TaskId, UsedRef};

/// The scaredc build: version and git commit (from `build.rs`).
pub fn scaredc_build() -> (String, String) {
    (
        env!("CARGO_PKG_VERSION").to_string(),
        option_env!("SCAREDC_GIT_COMMIT")
            .unwrap_or("unknown")
            .to_string(),
    )
}

/// One output file's provenance record.
#[derive(Clone, Debug, Serialize)]
pub struct FileProvenance {
    pub path: String,
    pub blake3: ContentHash,
    pub size: u64,
    pub task: TaskId,
    pub stage: String,
    pub sequence: Option<String>,
    /// The task key hash of the result this file belongs to.
    pub key: ContentHash,
    pub params: serde_json::Value,
    /// Dataset files used, with their hashes.
    pub inputs: BTreeMap<String, ContentHash>,
    /// Upstream outputs used, with their hashes.
    pub upstream: Vec<UpstreamUse>,
    pub tools: BTreeMap<String, String>,
    pub commands: Vec<CommandRecord>,
    pub scaredc_version: String,
    pub git_commit: String,
    pub host: String,
    pub started: String,
    pub ended: String,
    pub exit_status: i32,
    /// The SLURM job and node, for a task run on SLURM.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub slurm: Option<SlurmPlacement>,
}

#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
pub struct UpstreamUse {
    pub task: TaskId,
    pub path: String,
    pub blake3: ContentHash,
    /// Key hash of the upstream result (to continue the walk).
    pub key: ContentHash,
}

/// Builds the record of output `path` of `rec`. Upstream hashes come from the
/// upstream records named in `rec.upstream_keys`. Without a `note_uses`, a
/// file used every input and every upstream output except logs.
pub fn file_provenance(
    cache: &Cache,
    rec: &ActionRecord,
    path: &str,
) -> anyhow::Result<FileProvenance> {
    let file = rec
        .manifest
        .get(path)
        .ok_or_else(|| anyhow::anyhow!("task {} has no output {path}", rec.key.task))?;
    let mut upstream_records = BTreeMap::new();
    for (task, key) in &rec.upstream_keys {
        let up = cache.read_action(key)?.ok_or_else(|| {
            anyhow::anyhow!("the cache no longer holds the result of upstream task {task}")
        })?;
        upstream_records.insert(task.clone(), up);
    }
    let mut inputs = BTreeMap::new();
    let mut upstream = Vec::new();
    let mut add_upstream = |task: &TaskId, p: &str| -> anyhow::Result<()> {
        let up = &upstream_records[task];
        let f = up
            .manifest
            .get(p)
            .ok_or_else(|| anyhow::anyhow!("upstream task {task} has no output {p}"))?;
        upstream.push(UpstreamUse {
            task: task.clone(),
            path: p.to_string(),
            blake3: f.hash,
            key: up.key_hash,
        });
        Ok(())
    };
    match rec.uses.get(path) {
        Some(used) => {
            for u in used {
                match u {
                    UsedRef::Input(p) => {
                        let h = rec.key.inputs.get(p).ok_or_else(|| {
                            anyhow::anyhow!("{p} is not an input of {}", rec.key.task)
                        })?;
                        inputs.insert(p.clone(), *h);
                    }
                    UsedRef::Upstream(task, p) => add_upstream(task, p)?,
                }
            }
        }
        None => {
            inputs = rec.key.inputs.clone();
            for (task, up) in &upstream_records {
                for p in up.manifest.keys().filter(|p| !is_log(p)) {
                    add_upstream(task, p)?;
                }
            }
        }
    }
    upstream.sort();
    Ok(FileProvenance {
        path: path.to_string(),
        blake3: file.hash,
        size: file.size,
        task: rec.key.task.clone(),
        stage: rec.key.stage.clone(),
        sequence: rec.group.clone(),
        key: rec.key_hash,
        params: rec.key.params.clone(),
        inputs,
        upstream,
        tools: rec.key.tools.clone(),
        commands: rec.run.commands.clone(),
        scaredc_version: rec.run.scaredc_version.clone(),
        git_commit: rec.run.git_commit.clone(),
        host: rec.run.host.clone(),
        started: rec.run.started.clone(),
        ended: rec.run.ended.clone(),
        exit_status: rec.run.exit_status,
        slurm: rec.run.slurm.clone(),
    })
}

/// The provenance closure of one output: its record, then the records of
/// every upstream output it transitively used (each once), in walk order.
#[derive(Serialize)]
pub struct Trace {
    pub root: String,
    pub records: Vec<FileProvenance>,
}

pub fn trace(cache: &Cache, rec: &ActionRecord, path: &str) -> anyhow::Result<Trace> {
    let mut records = Vec::new();
    let mut seen = BTreeSet::new();
    let mut todo = vec![(rec.clone(), path.to_string())];
    seen.insert((rec.key_hash, path.to_string()));
    while let Some((rec, path)) = todo.pop() {
        let fp = file_provenance(cache, &rec, &path)?;
        for u in fp.upstream.iter().rev() {
            if seen.insert((u.key, u.path.clone())) {
                let up = cache.read_action(&u.key)?.ok_or_else(|| {
                    anyhow::anyhow!(
                        "the cache no longer holds the result of upstream task {}",
                        u.task
                    )
                })?;
                todo.push((up, u.path.clone()));
            }
        }
        records.push(fp);
    }
    Ok(Trace {
        root: path.to_string(),
        records,
    })
}

/// The trace as a terminal tree (upstream files already shown are not repeated).
pub fn render_tree(t: &Trace) -> String {
    let by_path: BTreeMap<(&str, ContentHash), &FileProvenance> = t
        .records
        .iter()
        .map(|r| ((r.path.as_str(), r.key), r))
        .collect();
    let mut out = String::new();
    let mut shown = BTreeSet::new();
    let root = &t.records[0];
    render_node(root, &by_path, "", &mut shown, &mut out);
    out
}

fn render_node<'a>(
    r: &'a FileProvenance,
    by_path: &BTreeMap<(&str, ContentHash), &'a FileProvenance>,
    indent: &str,
    shown: &mut BTreeSet<ContentHash>,
    out: &mut String,
) {
    use std::fmt::Write;
    let _ = writeln!(out, "{}  blake3 {}  {} B", r.path, r.blake3.short(), r.size);
    // A task that made several of the files used is shown once: a frame
    // sequence would otherwise repeat its extraction hundreds of times.
    let first = shown.insert(r.key);
    let _ = writeln!(
        out,
        "{indent}└─ task {} (stage {}, ran {} on {}, key {})",
        r.task,
        r.stage,
        r.started,
        r.host,
        r.key.short()
    );
    if !first {
        let _ = writeln!(out, "{indent}   (task shown above)");
        return;
    }
    let child_indent = format!("{indent}   ");
    for c in &r.commands {
        let _ = writeln!(out, "{child_indent}$ {}", c.argv.join(" "));
    }
    let n = r.inputs.len() + r.upstream.len();
    let mut i = 0;
    for (p, h) in &r.inputs {
        i += 1;
        let branch = if i == n { "└─" } else { "├─" };
        let _ = writeln!(
            out,
            "{child_indent}{branch} dataset {p}  blake3 {}",
            h.short()
        );
    }
    for u in &r.upstream {
        i += 1;
        let (branch, cont) = if i == n {
            ("└─", "   ")
        } else {
            ("├─", "│  ")
        };
        let _ = write!(out, "{child_indent}{branch} ");
        match by_path.get(&(u.path.as_str(), u.key)) {
            Some(rec) => render_node(rec, by_path, &format!("{child_indent}{cont}"), shown, out),
            None => {
                let _ = writeln!(out, "{}  blake3 {}", u.path, u.blake3.short());
            }
        }
    }
}

/// The trace as W3C PROV-JSON: out files and dataset files are entities,
/// task executions are activities.
pub fn prov_json(t: &Trace) -> serde_json::Value {
    let mut entity = serde_json::Map::new();
    let mut activity = serde_json::Map::new();
    let mut used = serde_json::Map::new();
    let mut generated = serde_json::Map::new();
    let mut derived = serde_json::Map::new();
    let mut n = 0usize;
    let mut next = |prefix: &str| {
        n += 1;
        format!("_:{prefix}{n}")
    };
    for r in &t.records {
        let ent = format!("out:{}", r.path);
        entity.insert(ent.clone(), json!({"prov:type": "scaredc:output", "scaredc:blake3": r.blake3, "scaredc:size": r.size}));
        let act = format!("task:{}@{}", r.task, r.key.short());
        activity.entry(act.clone()).or_insert_with(|| {
            json!({
                "prov:startTime": r.started,
                "prov:endTime": r.ended,
                "scaredc:stage": r.stage,
                "scaredc:params": r.params.to_string(),
                "scaredc:tools": serde_json::to_string(&r.tools).expect("map"),
                "scaredc:commands": r.commands.iter().map(|c| c.argv.join(" ")).collect::<Vec<_>>().join("\n"),
                "scaredc:host": r.host,
                "scaredc:version": format!("{} ({})", r.scaredc_version, r.git_commit),
            })
        });
        generated.insert(next("g"), json!({"prov:entity": ent, "prov:activity": act}));
        let mut sources: Vec<String> = Vec::new();
        for (p, h) in &r.inputs {
            let e = format!("data:{p}");
            entity.insert(
                e.clone(),
                json!({"prov:type": "scaredc:dataset-file", "scaredc:blake3": h.to_hex()}),
            );
            sources.push(e);
        }
        sources.extend(r.upstream.iter().map(|u| format!("out:{}", u.path)));
        for s in sources {
            used.insert(next("u"), json!({"prov:activity": act, "prov:entity": s}));
            derived.insert(
                next("d"),
                json!({"prov:generatedEntity": ent, "prov:usedEntity": s, "prov:activity": act}),
            );
        }
    }
    json!({
        "prefix": {
            "scaredc": "https://github.com/scaredc/scaredc#",
            "out": "scaredc-out:",
            "data": "scaredc-dataset:",
            "task": "scaredc-task:",
        },
        "entity": entity,
        "activity": activity,
        "used": used,
        "wasGeneratedBy": generated,
        "wasDerivedFrom": derived,
    })
}

/// RFC 3339 UTC with seconds (`2025-01-31T12:00:00Z`), without a date crate:
/// civil-from-days after Howard Hinnant, "chrono-Compatible Low-Level Date
/// Algorithms".
pub fn rfc3339(t: SystemTime) -> String {
    let secs = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn rfc3339_matches_known_dates() {
        assert_eq!(rfc3339(SystemTime::UNIX_EPOCH), "1970-01-01T00:00:00Z");
        assert_eq!(
            rfc3339(SystemTime::UNIX_EPOCH + Duration::from_secs(951_782_400 + 3661)),
            "2000-02-29T01:01:01Z"
        );
    }
}
