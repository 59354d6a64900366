//! The crate's JSON-LD: the entities of a [`Release`], sorted by `@id`,
//! every list sorted. See the module doc of [`super`] for what is described
//! how.

use std::collections::{BTreeMap, BTreeSet};

use serde_json::{Value, json};

use super::super::provenance::scaredc_build;
use super::super::record::ActionRecord;
use super::model::{Release, ReleaseFile};
use super::parts::{Part, split};
use super::sha;
use super::{CRATE_METADATA, LICENSE, SHA256SUMS, WORKFLOW_FILE, encoding_format};

const PROFILE_PROCESS: &str = "https://w3id.org/ro/wfrun/process/0.5";
const PROFILE_WORKFLOW: &str = "https://w3id.org/ro/wfrun/workflow/0.5";
const PROFILE_WROC: &str = "https://w3id.org/workflowhub/workflow-ro-crate/1.0";
const RO_CRATE_1_1: &str = "https://w3id.org/ro/crate/1.1";
/// scaredc's own terms (as in its PROV-JSON): a series' file count and
/// name pattern, which schema.org has no property for.
const SCAREDC_NS: &str = "https://github.com/scaredc/scaredc#";

pub(super) fn action_id(task: &str) -> String {
    format!("#task/{task}")
}

fn stage_id(stage: &str) -> String {
    format!("#stage/{stage}")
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

/// One value alone, several as a list.
fn one_or_list(mut v: Vec<Value>) -> Value {
    if v.len() == 1 {
        v.pop().expect("one")
    } else {
        Value::Array(v)
    }
}

/// `additionalType` of a param's `FormalParameter` (WRROC: a schema.org type).
pub(super) fn param_type(v: &Value) -> &'static str {
    match v {
        Value::Bool(_) => "Boolean",
        Value::Number(n) if n.is_i64() || n.is_u64() => "Integer",
        Value::Number(_) => "Float",
        Value::String(_) => "Text",
        _ => "StructuredValue",
    }
}

pub(super) fn param_value(v: &Value) -> Value {
    match v {
        Value::Bool(_) | Value::Number(_) | Value::String(_) => v.clone(),
        _ => Value::String(v.to_string()),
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
/// inputs read and the run's time span.
#[derive(Default)]
struct Tasks {
    /// FormalParameter id -> (type, the PropertyValues exemplifying it).
    formal: BTreeMap<String, (String, BTreeSet<String>)>,
    /// Stage -> (version, tool -> tool version).
    stages: BTreeMap<String, (u32, BTreeMap<String, String>)>,
    inputs: BTreeSet<Part>,
    starts: BTreeSet<String>,
    ends: BTreeSet<String>,
}

/// The crate JSON of `release`.
pub(super) fn crate_json(release: &Release) -> Value {
    let (version, commit) = scaredc_build();
    let mut graph = Graph::default();
    add_software(&mut graph, &version, &commit);
    let tasks = add_tasks(&mut graph, release);
    add_params_and_stages(&mut graph, &tasks);
    add_inputs(&mut graph, &tasks, release);
    let parts = add_files(&mut graph, release);
    add_release(
        &mut graph,
        &tasks,
        &parts,
        &release.workflow,
        &version,
        release.recs,
    );
    json!({
        "@context": [
            "https://w3id.org/ro/crate/1.1/context",
            {
                "sha256": "http://schema.org/sha256",
                "blake3": "https://github.com/BLAKE3-team/BLAKE3-specs#blake3",
                "fileCount": format!("{SCAREDC_NS}fileCount"),
                "filePattern": format!("{SCAREDC_NS}filePattern")
            }
        ],
        "@graph": graph.0.into_values().collect::<Vec<_>>(),
    })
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
/// FormalParameter per stage and name, one PropertyValue per task and
/// name); `object` and `result` name parts, not files.
fn add_tasks(graph: &mut Graph, release: &Release) -> Tasks {
    let mut tasks = Tasks::default();
    for s in &release.sections {
        let r = s.rec;
        let entry = tasks
            .stages
            .entry(r.key.stage.clone())
            .or_insert_with(|| (r.key.version, BTreeMap::new()));
        entry.1.extend(r.key.tools.clone());
        let mut object: Vec<String> = s.inputs.keys().map(Part::input_id).collect();
        tasks.inputs.extend(s.inputs.keys().cloned());
        let reads: BTreeSet<String> = s.reads.iter().map(Part::output_id).collect();
        object.extend(reads);
        object.extend(add_param_values(graph, &mut tasks.formal, r));
        object.sort();
        object.dedup();
        let results: BTreeSet<String> = s.made.keys().map(Part::output_id).collect();
        let results: Vec<String> = results.into_iter().collect();
        graph.add(task_action(r, &object, &results));
        tasks.starts.insert(r.run.started.clone());
        tasks.ends.insert(r.run.ended.clone());
    }
    tasks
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

/// The dataset inputs read: a file with its blake3, a series with its
/// pattern and count (each file's blake3 is in the records).
fn add_inputs(graph: &mut Graph, tasks: &Tasks, release: &Release) {
    for part in &tasks.inputs {
        let e = match part {
            Part::File(rel) => json!({
                "@id": part.input_id(),
                "@type": "PropertyValue",
                "name": format!("dataset file {rel}"),
                "value": rel,
                "description": format!("blake3 {}", release.input_blake3(rel)),
            }),
            Part::Series { dir, pattern } => {
                let members = release.inputs.members(dir, pattern);
                json!({
                    "@id": part.input_id(),
                    "@type": "PropertyValue",
                    "name": format!("dataset files {}", part.label()),
                    "value": part.label(),
                    "description": format!(
                        "{} dataset files, {} to {}; the blake3 of each is in the provenance record of each task that read it",
                        members.len(),
                        members.first().copied().unwrap_or_default(),
                        members.last().copied().unwrap_or_default(),
                    ),
                })
            }
        };
        graph.add(e);
    }
}

fn file_entity(rel: &str, f: &ReleaseFile) -> Value {
    json!({
        "@id": rel,
        "@type": "File",
        "name": rel,
        "contentSize": f.size.to_string(),
        "encodingFormat": encoding_format(rel),
        "sha256": sha::hex(&f.sha256),
        "blake3": f.blake3,
    })
}

/// The release files: singles as `File`s with their hashes; the series of
/// one directory as one `Dataset` (the directory) with each series'
/// pattern, the file count and total size. Returns the ids added, sorted.
fn add_files(graph: &mut Graph, release: &Release) -> Vec<String> {
    let mut parts = Vec::new();
    // Directory id -> its series (pattern, members).
    let mut dirs: BTreeMap<String, Vec<(&str, &[&str])>> = BTreeMap::new();
    for ((dir, pattern), members) in release.outputs.series() {
        let part = Part::Series {
            dir: dir.to_string(),
            pattern: pattern.clone(),
        };
        dirs.entry(part.output_id())
            .or_default()
            .push((pattern.as_str(), members.as_slice()));
    }
    let singles = release.sections.iter().flat_map(|s| s.made.keys());
    for part in singles {
        if let Part::File(rel) = part {
            graph.add(file_entity(rel, &release.files[rel.as_str()]));
            parts.push(rel.clone());
        }
    }
    for (dir_id, series) in &dirs {
        graph.add(series_dataset(dir_id, series, release));
        parts.push(dir_id.clone());
    }
    parts.sort();
    parts
}

/// The `Dataset` of one directory's series.
fn series_dataset(dir_id: &str, series: &[(&str, &[&str])], release: &Release) -> Value {
    let mut count = 0;
    let mut size = 0u64;
    let mut formats = BTreeSet::new();
    let mut lines = Vec::new();
    for (pattern, members) in series {
        count += members.len();
        size += members.iter().map(|m| release.files[m].size).sum::<u64>();
        formats.insert(encoding_format(pattern));
        let name = |m: Option<&&str>| m.map_or("", |m| split(m).1).to_string();
        lines.push(format!(
            "{} files {pattern} ({} to {})",
            members.len(),
            name(members.first()),
            name(members.last())
        ));
    }
    let patterns: Vec<Value> = series.iter().map(|(p, _)| json!(p)).collect();
    let formats: Vec<Value> = formats.into_iter().map(|f| json!(f)).collect();
    json!({
        "@id": dir_id,
        "@type": "Dataset",
        "name": dir_id,
        "description": format!(
            "{}. Described as a whole: the sha256 of each file is in {SHA256SUMS}, its blake3 and provenance in its task's record (scaredc provenance FILE).",
            lines.join("; ")
        ),
        "filePattern": one_or_list(patterns),
        "fileCount": count,
        "contentSize": size.to_string(),
        "encodingFormat": one_or_list(formats),
    })
}

/// The workflow file, the release's run, `SHA256SUMS` and the root dataset.
fn add_release(
    graph: &mut Graph,
    tasks: &Tasks,
    parts: &[String],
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
        "sha256": sha::hex(&workflow_file.sha256),
        "blake3": workflow_file.blake3,
    }));
    let all_objects: Vec<String> = tasks.inputs.iter().map(Part::input_id).collect();
    graph.add(json!({
        "@id": "#run",
        "@type": "CreateAction",
        "name": "the release: every materialised result of the pipeline",
        "instrument": id(WORKFLOW_FILE),
        "agent": id("#scaredc"),
        "object": ids(&all_objects),
        "result": ids(parts),
        "startTime": tasks.starts.first().cloned().unwrap_or_default(),
        "endTime": tasks.ends.last().cloned().unwrap_or_default(),
        "actionStatus": id("http://schema.org/CompletedActionStatus"),
    }));
    let mut has_part: Vec<String> = parts.to_vec();
    has_part.push(WORKFLOW_FILE.to_string());
    has_part.push(SHA256SUMS.to_string());
    has_part.sort();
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
        "description": "A release built by scaredc: every task execution with its inputs, params and tools; each file on its own with its blake3 and sha256, or, for a numbered series (per-frame files), its directory with the series' pattern, count and size, the per-file sha256 in SHA256SUMS.",
        "datePublished": tasks.ends.last().cloned().unwrap_or_else(|| "1970-01-01T00:00:00Z".into()),
        "license": LICENSE,
        "conformsTo": [id(PROFILE_PROCESS), id(PROFILE_WORKFLOW), id(PROFILE_WROC)],
        "mainEntity": id(WORKFLOW_FILE),
        "hasPart": ids(&has_part),
        "mentions": ids(&mentions),
    }));
}
