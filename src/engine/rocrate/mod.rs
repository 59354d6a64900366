//! Release-level metadata: a Workflow Run RO-Crate
//! (<https://w3id.org/ro/wfrun/workflow/0.5>), its HTML preview and a
//! `SHA256SUMS`, built from the action records of the results materialised
//! in an out tree.
//!
//! Written at the out-tree root after a `run` (and by `provenance --format
//! ro-crate`), like `out/.scaredc`: they describe the release, so they are in
//! no task's manifest or key ([`RELEASE_FILES`]; a task writing one fails).
//!
//! The crate: every materialised output as a `File` data entity with its
//! blake3 and sha256; the pipeline file (copied to the root as
//! `pipeline.toml`) as the `ComputationalWorkflow`, the `mainEntity`; one
//! `CreateAction` for the whole release (instrument: the workflow) and one
//! per task execution (instrument: its stage, a `SoftwareApplication` with
//! the stage version and the tools it probed; `object`: its dataset inputs,
//! the upstream outputs it read and its params as `PropertyValue`s;
//! `result`: its outputs); scaredc as the `SoftwareApplication` agent.
//! Entities are sorted by `@id` and every list is sorted, so the same
//! records give the same bytes. The only times are the records' own
//! `started`/`ended` (and the root's `datePublished`, the latest `ended`):
//! no clock is read here.
//!
//! sha256 is computed once per object (the cache's objects are immutable,
//! named by blake3) and memoised in `cache/sha256` (`blake3 sha256` lines).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::io::Read as _;
use std::path::Path;

use anyhow::Context;
use rayon::prelude::*;
use serde_json::{Value, json};
use sha2::Digest as _;

use super::cache::{Cache, write_atomic};
use super::hash::ContentHash;
use super::key::is_log;
use super::outtree::OutTree;
use super::provenance::scaredc_build;
use super::record::ActionRecord;
use super::task::UsedRef;

pub const CRATE_METADATA: &str = "ro-crate-metadata.json";
pub const CRATE_PREVIEW: &str = "ro-crate-preview.html";
pub const SHA256SUMS: &str = "SHA256SUMS";
/// The pipeline file, copied into the release (the crate's main workflow).
pub const WORKFLOW_FILE: &str = "pipeline.toml";
/// Release-level files at the out-tree root that no task may write.
pub const RELEASE_FILES: [&str; 4] = [CRATE_METADATA, CRATE_PREVIEW, SHA256SUMS, WORKFLOW_FILE];

const PROFILE_PROCESS: &str = "https://w3id.org/ro/wfrun/process/0.5";
const PROFILE_WORKFLOW: &str = "https://w3id.org/ro/wfrun/workflow/0.5";
const PROFILE_WROC: &str = "https://w3id.org/workflowhub/workflow-ro-crate/1.0";
const RO_CRATE_1_1: &str = "https://w3id.org/ro/crate/1.1";
/// The crate's licence: scaredc cannot know the source dataset's terms.
pub const LICENSE: &str = "the terms of the source dataset apply (scaredc sets none)";

/// Anchor of a release file in the preview (and the fragment reports link to).
pub fn preview_anchor(rel: &str) -> String {
    format!("f:{rel}")
}

/// One release file.
#[derive(Clone, Debug, PartialEq, Eq)]
struct ReleaseFile {
    blake3: ContentHash,
    sha256: String,
    size: u64,
}

/// What was written.
#[derive(Debug)]
pub struct ReleaseMetadata {
    pub crate_json: Value,
    pub files: usize,
    pub actions: usize,
}

/// The materialised results of `out`, sorted by task id.
fn materialised(out: &OutTree, cache: &Cache) -> anyhow::Result<Vec<ActionRecord>> {
    let mut recs = Vec::new();
    for (task, key) in out.states()? {
        let rec = cache
            .read_action(&key)?
            .with_context(|| format!("the cache holds no result for {task} ({key})"))?;
        recs.push(rec);
    }
    Ok(recs)
}

fn sha256_of(path: &Path) -> anyhow::Result<String> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize()
        .iter()
        .fold(String::with_capacity(64), |mut s, b| {
            let _ = write!(s, "{b:02x}");
            s
        }))
}

/// sha256 of each blake3 (cache objects), memoised in `cache/sha256`.
fn sha256_by_blake3(
    cache: &Cache,
    blake3s: &BTreeSet<ContentHash>,
) -> anyhow::Result<BTreeMap<ContentHash, String>> {
    let memo_path = cache.root().join("sha256");
    // A memo line that does not parse is recomputed, never trusted.
    let mut memo: BTreeMap<ContentHash, String> = std::fs::read_to_string(&memo_path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.split_once(' '))
        .filter_map(|(b, s)| Some((ContentHash::from_hex(b)?, s.to_string())))
        .collect();
    let missing: Vec<&ContentHash> = blake3s.iter().filter(|b| !memo.contains_key(*b)).collect();
    if !missing.is_empty() {
        let computed = missing
            .par_iter()
            .map(|b| Ok((**b, sha256_of(&cache.object_path(b))?)))
            .collect::<anyhow::Result<Vec<_>>>()?;
        memo.extend(computed);
        let text: String = memo
            .iter()
            .map(|(b, s)| format!("{} {s}\n", b.to_hex()))
            .collect();
        write_atomic(&memo_path, text.as_bytes())?;
    }
    Ok(memo)
}

fn id(s: &str) -> Value {
    json!({ "@id": s })
}

/// A list of references; one alone as a single value (RO-Crate 1.1's
/// compact form).
fn ids<'a>(v: impl IntoIterator<Item = &'a String>) -> Value {
    let mut list: Vec<Value> = v.into_iter().map(|s| id(s)).collect();
    if list.len() == 1 {
        list.pop().expect("one")
    } else {
        Value::Array(list)
    }
}

/// The media type of a release file, by extension (RO-Crate recommends one).
fn encoding_format(rel: &str) -> &'static str {
    match rel.rsplit_once('.').map_or("", |(_, e)| e) {
        "png" => "image/png",
        "json" => "application/json",
        "exr" => "image/x-exr",
        "tif" | "tiff" => "image/tiff",
        "csv" => "text/csv",
        "md" => "text/markdown",
        "html" => "text/html",
        "svg" => "image/svg+xml",
        "yaml" | "yml" => "application/yaml",
        "toml" => "application/toml",
        "txt" | "log" => "text/plain",
        "mp4" => "video/mp4",
        _ => "application/octet-stream",
    }
}

/// A dataset input's `@id`: it is not in the release, so a local identifier.
fn input_id(rel: &str) -> String {
    format!("#input/{rel}")
}

fn action_id(task: &str) -> String {
    format!("#task/{task}")
}

fn stage_id(stage: &str) -> String {
    format!("#stage/{stage}")
}

/// `additionalType` of a param's `FormalParameter` (WRROC: a schema.org type).
fn param_type(v: &Value) -> &'static str {
    match v {
        Value::Bool(_) => "Boolean",
        Value::Number(n) if n.is_i64() || n.is_u64() => "Integer",
        Value::Number(_) => "Float",
        Value::String(_) => "Text",
        _ => "StructuredValue",
    }
}

fn param_value(v: &Value) -> Value {
    match v {
        Value::Bool(_) | Value::Number(_) | Value::String(_) => v.clone(),
        _ => Value::String(v.to_string()),
    }
}

/// The files an action read: dataset inputs and upstream outputs (logs
/// excluded), from the per-file `uses` where the action narrowed them.
fn objects(
    rec: &ActionRecord,
    upstream: &BTreeMap<String, ActionRecord>,
) -> (BTreeSet<String>, BTreeSet<String>) {
    let mut inputs = BTreeSet::new();
    let mut files = BTreeSet::new();
    let narrowed_all = rec.manifest.keys().all(|p| rec.uses.contains_key(p));
    if narrowed_all {
        for u in rec.uses.values().flatten() {
            match u {
                UsedRef::Input(p) => {
                    inputs.insert(p.clone());
                }
                UsedRef::Upstream(_, p) => {
                    files.insert(p.clone());
                }
            }
        }
    } else {
        inputs.extend(rec.key.inputs.keys().cloned());
        for up in upstream.values() {
            files.extend(up.manifest.keys().filter(|p| !is_log(p)).cloned());
        }
    }
    (inputs, files)
}

/// Where [`refresh_release_metadata`] records what the release-root files
/// were last built from (`out/.scaredc/release-metadata.json`).
const STAMP_FILE: &str = "release-metadata.json";

/// What the release-root files were built from, and each file's size and
/// mtime as written: a run whose records, pipeline and build are the same,
/// and whose files are still as written, has nothing to rewrite.
#[derive(serde::Serialize, serde::Deserialize, PartialEq, Debug)]
struct Stamp {
    fingerprint: String,
    files: BTreeMap<String, (u64, i128)>,
}

/// Size and mtime (ns) of each release-root file, or `None` if one is missing.
fn file_stats(root: &Path) -> Option<BTreeMap<String, (u64, i128)>> {
    RELEASE_FILES
        .iter()
        .map(|f| {
            let m = std::fs::metadata(root.join(f)).ok()?;
            let mtime = m
                .modified()
                .ok()?
                .duration_since(std::time::UNIX_EPOCH)
                .ok()?;
            Some((f.to_string(), (m.len(), mtime.as_nanos() as i128)))
        })
        .collect()
}

/// blake3 over the materialised records (sorted by task), the pipeline
/// file and this build: everything [`build`] reads.
fn fingerprint(recs: &[ActionRecord], workflow: &[u8]) -> anyhow::Result<String> {
    let mut h = blake3::Hasher::new();
    let (version, commit) = scaredc_build();
    h.update(version.as_bytes());
    h.update(b"\0");
    h.update(commit.as_bytes());
    h.update(b"\0");
    h.update(&(workflow.len() as u64).to_le_bytes());
    h.update(workflow);
    for r in recs {
        let bytes = serde_json::to_vec(r)?;
        h.update(&(bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    Ok(h.finalize().to_hex().to_string())
}

/// What `run` calls after every run: the release-root files are rebuilt
/// and rewritten only when what they describe changed (or one of them was
/// removed or touched since); a run that executed nothing writes nothing.
/// Returns whether they were written.
pub fn refresh_release_metadata(
    out: &OutTree,
    cache: &Cache,
    pipeline: &Path,
) -> anyhow::Result<bool> {
    let workflow = std::fs::read(pipeline)
        .with_context(|| format!("cannot read the pipeline file {}", pipeline.display()))?;
    let recs = materialised(out, cache)?;
    let fingerprint = fingerprint(&recs, &workflow)?;
    let root = out.root();
    let stamp_path = root.join(super::outtree::STATE_DIR).join(STAMP_FILE);
    let old: Option<Stamp> = std::fs::read(&stamp_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok());
    if let Some(old) = old
        && old.fingerprint == fingerprint
        && file_stats(root).as_ref() == Some(&old.files)
    {
        return Ok(false);
    }
    write_files(out, cache, &workflow, &recs)?;
    let files = file_stats(root).context("the release-root files just written are missing")?;
    let stamp = serde_json::to_vec_pretty(&Stamp { fingerprint, files })?;
    write_atomic(&stamp_path, &stamp)?;
    Ok(true)
}

/// Builds the crate, the preview and `SHA256SUMS` of `out` and writes them
/// (and the copy of `pipeline`) atomically at its root.
pub fn write_release_metadata(
    out: &OutTree,
    cache: &Cache,
    pipeline: &Path,
) -> anyhow::Result<ReleaseMetadata> {
    let workflow = std::fs::read(pipeline)
        .with_context(|| format!("cannot read the pipeline file {}", pipeline.display()))?;
    let recs = materialised(out, cache)?;
    write_files(out, cache, &workflow, &recs)
}

/// [`write_release_metadata`] from the pipeline's bytes and the
/// materialised records, read once by the caller.
fn write_files(
    out: &OutTree,
    cache: &Cache,
    workflow: &[u8],
    recs: &[ActionRecord],
) -> anyhow::Result<ReleaseMetadata> {
    let (crate_json, sums, preview) = build(cache, recs, workflow)?;
    let root = out.root();
    write_atomic(&root.join(WORKFLOW_FILE), workflow)?;
    write_atomic(&root.join(SHA256SUMS), sums.as_bytes())?;
    write_atomic(&root.join(CRATE_PREVIEW), preview.as_bytes())?;
    let mut text = serde_json::to_string_pretty(&crate_json)?;
    text.push('\n');
    write_atomic(&root.join(CRATE_METADATA), text.as_bytes())?;
    let graph = crate_json["@graph"].as_array().map_or(&[][..], |v| v);
    let count = |t: &str| graph.iter().filter(|e| has_type(e, t)).count();
    Ok(ReleaseMetadata {
        files: count("File"),
        actions: count("CreateAction"),
        crate_json,
    })
}

fn has_type(e: &Value, t: &str) -> bool {
    match &e["@type"] {
        Value::String(s) => s == t,
        Value::Array(a) => a.iter().any(|x| x == t),
        _ => false,
    }
}

/// The crate's entities by `@id` (sorted, so the JSON is deterministic; a
/// later entity with the same id replaces the earlier).
#[derive(Default)]
struct Graph(BTreeMap<String, Value>);

impl Graph {
    fn add(&mut self, e: Value) {
        let k = e["@id"].as_str().expect("entity id").to_string();
        self.0.insert(k, e);
    }
}

/// What the task executions contribute beyond their own entities: the
/// params' formal parameters, the stages with their tools, the dataset
/// inputs, the run's time span and the preview's sections.
#[derive(Default)]
struct Tasks<'a> {
    /// FormalParameter id -> (type, the PropertyValues exemplifying it).
    formal: BTreeMap<String, (String, BTreeSet<String>)>,
    /// Stage -> (version, tool -> tool version).
    stages: BTreeMap<String, (u32, BTreeMap<String, String>)>,
    /// Dataset input -> its blake3 (hex).
    inputs: BTreeMap<String, String>,
    starts: BTreeSet<String>,
    ends: BTreeSet<String>,
    sections: Vec<Section<'a>>,
}

/// The crate JSON, the `SHA256SUMS` text and the preview HTML.
fn build(
    cache: &Cache,
    recs: &[ActionRecord],
    workflow: &[u8],
) -> anyhow::Result<(Value, String, String)> {
    let files = release_files(cache, recs)?;
    let workflow_file = workflow_file(workflow);
    let (version, commit) = scaredc_build();
    let mut graph = Graph::default();
    add_software(&mut graph, &version, &commit);
    let tasks = add_tasks(&mut graph, cache, recs)?;
    add_params_and_stages(&mut graph, &tasks);
    add_inputs_and_files(&mut graph, &tasks, &files);
    add_release(&mut graph, &tasks, &files, &workflow_file, &version, recs);
    let crate_json = json!({
        "@context": [
            "https://w3id.org/ro/crate/1.1/context",
            {
                "sha256": "http://schema.org/sha256",
                "blake3": "https://github.com/BLAKE3-team/BLAKE3-specs#blake3"
            }
        ],
        "@graph": graph.0.into_values().collect::<Vec<_>>(),
    });
    let sums = sha256sums(&files, &workflow_file);
    let preview = render_preview(&tasks.sections, &files, &version, &commit);
    Ok((crate_json, sums, preview))
}

/// Every materialised file with its hashes and size.
fn release_files(
    cache: &Cache,
    recs: &[ActionRecord],
) -> anyhow::Result<BTreeMap<String, ReleaseFile>> {
    let mut files: BTreeMap<String, ReleaseFile> = BTreeMap::new();
    let blake3s: BTreeSet<ContentHash> = recs
        .iter()
        .flat_map(|r| r.manifest.values().map(|f| f.hash))
        .collect();
    let sha = sha256_by_blake3(cache, &blake3s)?;
    for r in recs {
        for (p, f) in &r.manifest {
            files.insert(
                p.clone(),
                ReleaseFile {
                    blake3: f.hash,
                    sha256: sha[&f.hash].clone(),
                    size: f.size,
                },
            );
        }
    }
    Ok(files)
}

/// The copy of the pipeline file, hashed.
fn workflow_file(workflow: &[u8]) -> ReleaseFile {
    ReleaseFile {
        blake3: ContentHash::of_bytes(workflow),
        sha256: {
            let mut h = sha2::Sha256::new();
            h.update(workflow);
            h.finalize().iter().map(|b| format!("{b:02x}")).collect()
        },
        size: workflow.len() as u64,
    }
}

/// The metadata descriptor, the profiles, scaredc and its pipeline language.
fn add_software(graph: &mut Graph, version: &str, commit: &str) {
    graph.add(json!({
        "@id": CRATE_METADATA,
        "@type": "CreativeWork",
        "conformsTo": [id(RO_CRATE_1_1), id(PROFILE_WROC)],
        "about": id("./"),
    }));
    for (p, name) in [
        (PROFILE_PROCESS, "Process Run Crate"),
        (PROFILE_WORKFLOW, "Workflow Run Crate"),
        (PROFILE_WROC, "Workflow RO-Crate"),
    ] {
        graph.add(
            json!({"@id": p, "@type": "CreativeWork", "name": name, "version": p.rsplit('/').next()}),
        );
    }
    graph.add(json!({
        "@id": "#scaredc",
        "@type": "SoftwareApplication",
        "name": "scaredc",
        "softwareVersion": version,
        "identifier": format!("git {commit}"),
    }));
    graph.add(json!({
        "@id": "#scaredc-pipeline",
        "@type": "ComputerLanguage",
        "name": "scaredc pipeline.toml",
        "alternateName": "scaredc",
        "version": version,
    }));
}

/// One CreateAction per task execution, with its params (one
/// FormalParameter per stage and name, one PropertyValue per task and name).
fn add_tasks<'a>(
    graph: &mut Graph,
    cache: &Cache,
    recs: &'a [ActionRecord],
) -> anyhow::Result<Tasks<'a>> {
    let mut tasks = Tasks::default();
    let by_task: BTreeMap<String, &ActionRecord> =
        recs.iter().map(|r| (r.key.task.to_string(), r)).collect();
    for r in recs {
        let stage = r.key.stage.clone();
        let entry = tasks
            .stages
            .entry(stage.clone())
            .or_insert_with(|| (r.key.version, BTreeMap::new()));
        entry.1.extend(r.key.tools.clone());
        let upstream = upstream_records(r, &by_task, cache)?;
        let (inputs, up_files) = objects(r, &upstream);
        let mut object: Vec<String> = Vec::new();
        for i in &inputs {
            let h = r.key.inputs.get(i).map(|h| h.to_hex()).unwrap_or_default();
            tasks.inputs.insert(i.clone(), h);
            object.push(input_id(i));
        }
        object.extend(up_files.iter().cloned());
        object.extend(add_param_values(graph, &mut tasks.formal, r));
        object.sort();
        let results: Vec<String> = r.manifest.keys().cloned().collect();
        graph.add(task_action(r, &object, &results));
        tasks.starts.insert(r.run.started.clone());
        tasks.ends.insert(r.run.ended.clone());
        tasks.sections.push((r, inputs, up_files, results));
    }
    Ok(tasks)
}

/// The records of `r`'s upstream tasks: the materialised one when its key
/// matches, else the cache's record of the key it ran with.
fn upstream_records(
    r: &ActionRecord,
    by_task: &BTreeMap<String, &ActionRecord>,
    cache: &Cache,
) -> anyhow::Result<BTreeMap<String, ActionRecord>> {
    let mut upstream = BTreeMap::new();
    for (t, k) in &r.upstream_keys {
        match by_task.get(t.as_str()) {
            Some(u) if u.key_hash == *k => {
                upstream.insert(t.to_string(), (*u).clone());
            }
            _ => {
                if let Some(u) = cache.read_action(k)? {
                    upstream.insert(t.to_string(), u);
                }
            }
        }
    }
    Ok(upstream)
}

/// Adds the PropertyValues of `r`'s params (registering each with its
/// stage's FormalParameter) and of its resolved `auto` params; returns their
/// ids, in the order added.
fn add_param_values(
    graph: &mut Graph,
    formal: &mut BTreeMap<String, (String, BTreeSet<String>)>,
    r: &ActionRecord,
) -> Vec<String> {
    let task = r.key.task.to_string();
    let stage = &r.key.stage;
    let mut object = Vec::new();
    if let Value::Object(params) = &r.key.params {
        for (name, v) in params {
            let fp = format!("#param/{stage}/{name}");
            let pv = format!("#pv/{task}/{name}");
            let f = formal
                .entry(fp.clone())
                .or_insert_with(|| (param_type(v).to_string(), BTreeSet::new()));
            f.1.insert(pv.clone());
            graph.add(json!({
                "@id": pv,
                "@type": "PropertyValue",
                "name": name,
                "value": param_value(v),
                "exampleOfWork": id(&fp),
            }));
            object.push(pv);
        }
    }
    for (name, rp) in &r.key.resolved {
        let pv = format!("#pv/{task}/{name}/resolved");
        graph.add(json!({
            "@id": pv,
            "@type": "PropertyValue",
            "name": format!("{name} (auto)"),
            "value": param_value(&rp.value),
            "description": rp.because,
        }));
        object.push(pv);
    }
    object
}

/// The CreateAction of one task execution.
fn task_action(r: &ActionRecord, object: &[String], results: &[String]) -> Value {
    let task = r.key.task.to_string();
    let mut action = json!({
        "@id": action_id(&task),
        "@type": "CreateAction",
        "name": format!("task {task}"),
        "instrument": id(&stage_id(&r.key.stage)),
        "agent": id("#scaredc"),
        "object": ids(object),
        "result": ids(results),
        "startTime": r.run.started,
        "endTime": r.run.ended,
        "actionStatus": id("http://schema.org/CompletedActionStatus"),
        "identifier": format!("key {}", r.key_hash),
    });
    if let Some(reason) = &r.refused {
        action["description"] = Value::String(format!("refused: {reason}"));
    }
    action
}

/// The FormalParameters, the stages and their tools.
fn add_params_and_stages(graph: &mut Graph, tasks: &Tasks) {
    for (fp, (ty, examples)) in &tasks.formal {
        let name = fp.trim_start_matches("#param/");
        graph.add(json!({
            "@id": fp,
            "@type": "FormalParameter",
            "name": name,
            "additionalType": ty,
            "valueRequired": false,
            "workExample": ids(examples),
            "conformsTo": id("https://bioschemas.org/profiles/FormalParameter/1.0-RELEASE"),
        }));
    }
    for (stage, (v, tools)) in &tasks.stages {
        let mut tool_ids = Vec::new();
        for (tool, ver) in tools {
            let tid = format!("#tool/{tool}");
            graph.add(
                json!({"@id": tid, "@type": "SoftwareApplication", "name": tool, "softwareVersion": ver}),
            );
            tool_ids.push(tid);
        }
        graph.add(json!({
            "@id": stage_id(stage),
            "@type": "SoftwareApplication",
            "name": format!("scaredc stage {stage}"),
            "softwareVersion": format!("{v}"),
            "softwareRequirements": ids(&tool_ids),
            "isPartOf": id("#scaredc"),
        }));
    }
}

/// The dataset inputs and the release files.
fn add_inputs_and_files(graph: &mut Graph, tasks: &Tasks, files: &BTreeMap<String, ReleaseFile>) {
    for (i, h) in &tasks.inputs {
        graph.add(json!({
            "@id": input_id(i),
            "@type": "PropertyValue",
            "name": format!("dataset file {i}"),
            "value": i,
            "description": format!("blake3 {h}"),
        }));
    }
    for (p, f) in files {
        graph.add(json!({
            "@id": p,
            "@type": "File",
            "name": p,
            "contentSize": f.size.to_string(),
            "encodingFormat": encoding_format(p),
            "sha256": f.sha256,
            "blake3": f.blake3,
        }));
    }
}

/// The workflow file, the release's run, `SHA256SUMS` and the root dataset.
fn add_release(
    graph: &mut Graph,
    tasks: &Tasks,
    files: &BTreeMap<String, ReleaseFile>,
    workflow_file: &ReleaseFile,
    version: &str,
    recs: &[ActionRecord],
) {
    graph.add(json!({
        "@id": WORKFLOW_FILE,
        "@type": ["File", "SoftwareSourceCode", "ComputationalWorkflow"],
        "name": "the pipeline this release was built with",
        "programmingLanguage": id("#scaredc-pipeline"),
        "input": ids(tasks.formal.keys()),
        "contentSize": workflow_file.size.to_string(),
        "encodingFormat": encoding_format(WORKFLOW_FILE),
        "version": version,
        "sha256": workflow_file.sha256,
        "blake3": workflow_file.blake3,
    }));
    let all_objects: Vec<String> = tasks.inputs.keys().map(|i| input_id(i)).collect();
    let release: Vec<String> = files.keys().cloned().collect();
    graph.add(json!({
        "@id": "#run",
        "@type": "CreateAction",
        "name": "the release: every materialised result of the pipeline",
        "instrument": id(WORKFLOW_FILE),
        "agent": id("#scaredc"),
        "object": ids(&all_objects),
        "result": ids(&release),
        "startTime": tasks.starts.first().cloned().unwrap_or_default(),
        "endTime": tasks.ends.last().cloned().unwrap_or_default(),
        "actionStatus": id("http://schema.org/CompletedActionStatus"),
    }));
    let mut parts: Vec<String> = files.keys().cloned().collect();
    parts.push(WORKFLOW_FILE.to_string());
    parts.push(SHA256SUMS.to_string());
    parts.sort();
    let mentions: Vec<String> = std::iter::once("#run".to_string())
        .chain(recs.iter().map(|r| action_id(r.key.task.as_str())))
        .collect();
    graph.add(json!({
        "@id": SHA256SUMS,
        "@type": "File",
        "name": "sha256 of every release file (sha256sum -c)",
        "encodingFormat": "text/plain",
    }));
    graph.add(json!({
        "@id": "./",
        "@type": "Dataset",
        "name": "scaredc release",
        "description": "A release built by scaredc: every file with its blake3 and sha256, every task execution with its inputs, params and tools.",
        "datePublished": tasks.ends.last().cloned().unwrap_or_else(|| "1970-01-01T00:00:00Z".into()),
        "license": LICENSE,
        "conformsTo": [id(PROFILE_PROCESS), id(PROFILE_WORKFLOW), id(PROFILE_WROC)],
        "mainEntity": id(WORKFLOW_FILE),
        "hasPart": ids(&parts),
        "mentions": ids(&mentions),
    }));
}

/// `SHA256SUMS`: `sha256  path` per release file and the workflow file,
/// sorted by path.
fn sha256sums(files: &BTreeMap<String, ReleaseFile>, workflow_file: &ReleaseFile) -> String {
    let mut sums = String::new();
    let mut listed: Vec<(&String, &String)> = files.iter().map(|(p, f)| (p, &f.sha256)).collect();
    let wf = WORKFLOW_FILE.to_string();
    listed.push((&wf, &workflow_file.sha256));
    listed.sort();
    for (p, s) in listed {
        let _ = writeln!(sums, "{s}  {p}");
    }
    sums
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

type Section<'a> = (
    &'a ActionRecord,
    BTreeSet<String>,
    BTreeSet<String>,
    Vec<String>,
);

/// `ro-crate-preview.html`: per task execution what it ran with and made;
/// every release file has an anchor ([`preview_anchor`]), and the files a
/// task read link to theirs, so the provenance of any file can be walked up.
fn render_preview(
    sections: &[Section],
    files: &BTreeMap<String, ReleaseFile>,
    version: &str,
    commit: &str,
) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>Release provenance</title>\
<style>body{{font:14px/1.4 sans-serif;max-width:1200px;margin:1em auto;padding:0 1em}}\
code,td{{font-family:monospace;font-size:12px}}section{{border-top:1px solid #ccc;margin-top:1em}}\
li:target,tr:target{{background:#ffe9a8}}table{{border-collapse:collapse}}td{{padding:1px 6px;vertical-align:top}}\
@media print{{section{{break-inside:avoid}}}}</style></head><body>\n\
<h1>Release provenance</h1>\n<p>The human-readable view of <a href=\"{CRATE_METADATA}\">{CRATE_METADATA}</a> \
(Workflow Run Crate); checksums in <a href=\"{SHA256SUMS}\">{SHA256SUMS}</a>; built with \
<a href=\"{WORKFLOW_FILE}\">{WORKFLOW_FILE}</a> by scaredc {} (git {}).</p>\n",
        esc(version),
        esc(commit)
    );
    for (r, inputs, up_files, results) in sections {
        let task = r.key.task.to_string();
        let _ = write!(
            h,
            "<section id=\"{}\"><h2>task {}</h2>\n<table>\
<tr><td>stage</td><td>{} (version {})</td></tr>\
<tr><td>key</td><td>{}</td></tr><tr><td>ran</td><td>{} to {} on {}</td></tr>",
            esc(&action_id(&task)[1..]),
            esc(&task),
            esc(&r.key.stage),
            r.key.version,
            r.key_hash,
            esc(&r.run.started),
            esc(&r.run.ended),
            esc(&r.run.place())
        );
        for (t, v) in &r.key.tools {
            let _ = write!(h, "<tr><td>tool {}</td><td>{}</td></tr>", esc(t), esc(v));
        }
        let _ = write!(
            h,
            "<tr><td>params</td><td>{}</td></tr>",
            esc(&r.key.params.to_string())
        );
        for (n, rp) in &r.key.resolved {
            let _ = write!(
                h,
                "<tr><td>auto {}</td><td>{} ({})</td></tr>",
                esc(n),
                esc(&rp.value.to_string()),
                esc(&rp.because)
            );
        }
        if let Some(reason) = &r.refused {
            let _ = write!(h, "<tr><td>refused</td><td>{}</td></tr>", esc(reason));
        }
        for c in &r.run.commands {
            let _ = write!(
                h,
                "<tr><td>command</td><td>{}</td></tr>",
                esc(&c.argv.join(" "))
            );
        }
        h.push_str("</table>\n<h3>read</h3><ul>");
        for i in inputs {
            let hash = r.key.inputs.get(i).map(|h| h.to_hex()).unwrap_or_default();
            let _ = write!(
                h,
                "<li>dataset <code>{}</code> blake3 {}</li>",
                esc(i),
                &hash[..hash.len().min(12)]
            );
        }
        for f in up_files {
            let _ = write!(
                h,
                "<li><a href=\"#{}\">{}</a></li>",
                esc(&preview_anchor(f)),
                esc(f)
            );
        }
        h.push_str("</ul>\n<h3>made</h3><ul>");
        for p in results {
            let f = &files[p];
            let _ = write!(
                h,
                "<li id=\"{}\"><a href=\"{}\">{}</a> {} B, blake3 {}, sha256 {}</li>",
                esc(&preview_anchor(p)),
                esc(p),
                esc(p),
                f.size,
                &f.blake3.to_hex()[..12],
                &f.sha256[..12]
            );
        }
        h.push_str("</ul></section>\n");
    }
    h.push_str("</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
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

    #[test]
    fn sha256_matches_the_known_digest() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("abc");
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(
            sha256_of(&p).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
