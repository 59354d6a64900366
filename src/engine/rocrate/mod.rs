//! Release-level metadata: a Workflow Run RO-Crate
//! (<https://w3id.org/ro/wfrun/workflow/0.5>), its HTML preview and a
//! `SHA256SUMS`, built from the action records of the results materialised
//! in an out tree.
//!
//! Written at the out-tree root after a `run` (and by `provenance --format
//! ro-crate`), like `out/.scaredc`: they describe the release, so they are in
//! no task's manifest or key ([`RELEASE_FILES`]; a task writing one fails).
//! A run rewrites them only when what they describe changed
//! ([`refresh_release_metadata`]).
//!
//! The crate: the pipeline file (copied to the root as `pipeline.toml`) as
//! the `ComputationalWorkflow`, the `mainEntity`; one `CreateAction` for the
//! whole release (instrument: the workflow) and one per task execution
//! (instrument: its stage, a `SoftwareApplication` with the stage version and
//! the tools it probed; `object`: the dataset inputs and upstream outputs it
//! read and its params as `PropertyValue`s; `result`: its outputs); scaredc
//! as the `SoftwareApplication` agent.
//!
//! **Its size is bounded per output file** ([`parts`]). A numbered series —
//! at least 8 files of one directory whose names differ only in their
//! digits, i.e. per-frame files — is never listed file by file: each
//! directory holding series is one `Dataset` data entity (`@id` the
//! directory, `dir/`, so it exists in the payload as RO-Crate requires) with
//! each series' `filePattern` (`depth*.exr`), the `fileCount` and the total
//! `contentSize`; the actions' `object`/`result` and the root's `hasPart`
//! name that directory, and dataset inputs are grouped the same way. The
//! per-file hashes are not lost: every file's sha256 is in `SHA256SUMS`
//! (still one line per file: it is the list `sha256sum -c` checks), and its
//! blake3 and provenance in its task's action record (`scaredc provenance
//! FILE`), which already held them. The entities per sequence are then a
//! constant of the pipeline (about 20 datasets and 60 files for SCARED-C),
//! not of its frame count: 300,000 outputs make a crate of the same order
//! as 25,000 (figures in GUIDE section 7).
//!
//! What stays per file, as a `File` with its size, sha256 and blake3: every
//! file whose name holds no number (the release-root files, the split CSVs,
//! the report page, each sequence's intrinsics, registration, poses and
//! metrics) and numbered groups under 8 files (the report's overlays and
//! error maps). They are what a reader opens and cites one by one, the
//! report links each to its provenance, and their count is fixed by the
//! pipeline, not by the number of frames.
//!
//! The preview lists per task execution its parts the same way: a series
//! in one line, a single file with its hashes; [`preview_anchor`] of any
//! path is its group's anchor there.
//!
//! Entities are sorted by `@id` and every list is sorted, so the same
//! records give the same bytes. The only times are the records' own
//! `started`/`ended` (and the root's `datePublished`, the latest `ended`):
//! no clock is read here. sha256 is computed once per cache object and
//! memoised ([`sha`]).

mod entities;
mod model;
mod parts;
mod preview;
mod sha;

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
use serde_json::Value;

use super::cache::{Cache, write_atomic};
use super::hash::ContentHash;
use super::outtree::OutTree;
use super::provenance::scaredc_build;
use super::record::ActionRecord;

pub const CRATE_METADATA: &str = "ro-crate-metadata.json";
pub const CRATE_PREVIEW: &str = "ro-crate-preview.html";
pub const SHA256SUMS: &str = "SHA256SUMS";
/// The pipeline file, copied into the release (the crate's main workflow).
pub const WORKFLOW_FILE: &str = "pipeline.toml";
/// Release-level files at the out-tree root that no task may write.
pub const RELEASE_FILES: [&str; 4] = [CRATE_METADATA, CRATE_PREVIEW, SHA256SUMS, WORKFLOW_FILE];

/// The crate's licence: scaredc cannot know the source dataset's terms.
pub const LICENSE: &str = "the terms of the source dataset apply (scaredc sets none)";

/// Anchor of a release file in the preview (the fragment reports link
/// to): that of its group (its directory and name pattern), which the
/// preview always has, whether the file is listed on its own or in a series.
pub fn preview_anchor(rel: &str) -> String {
    format!("f:{}", parts::group_label(rel))
}

/// What was written.
#[derive(Debug)]
pub struct ReleaseMetadata {
    pub crate_json: Value,
    /// `File` entities in the crate.
    pub files: usize,
    pub actions: usize,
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

/// The materialised results of `out`, sorted by task id.
fn materialised(out: &OutTree, cache: &Cache) -> anyhow::Result<Vec<ActionRecord>> {
    let _span = tracing::debug_span!("parse_records").entered();
    let mut recs = Vec::new();
    for (task, key) in out.states()? {
        let rec = cache
            .read_action(&key)?
            .with_context(|| format!("the cache holds no result for {task} ({key})"))?;
        recs.push(rec);
    }
    Ok(recs)
}

/// Each materialised result's key and the stamp (size, mtime in ns,
/// inode) of its record file, sorted by task id.
fn record_stamps(out: &OutTree, cache: &Cache) -> anyhow::Result<Vec<(ContentHash, [i128; 3])>> {
    use std::os::unix::fs::MetadataExt;
    let mut stamps = Vec::new();
    for (task, key) in out.states()? {
        let p = cache.action_path(&key);
        let m = std::fs::metadata(&p).with_context(|| {
            format!(
                "the cache holds no result for {task} ({key}): {}",
                p.display()
            )
        })?;
        let mtime = i128::from(m.mtime()) * 1_000_000_000 + i128::from(m.mtime_nsec());
        stamps.push((key, [i128::from(m.size()), mtime, i128::from(m.ino())]));
    }
    Ok(stamps)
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

/// blake3 over this build, the pipeline file and each materialised
/// result's key and record stamp: what the build reads. A record is
/// written once per execution, atomically (a rewrite, such as a rerun of a
/// damaged result, is a new inode and mtime), so its stamp stands for its
/// bytes as a file's does in the stat cache: a no-op run pays one stat per
/// task here, not a read of every record.
fn fingerprint(stamps: &[(ContentHash, [i128; 3])], workflow: &[u8]) -> String {
    let mut h = blake3::Hasher::new();
    let (version, commit) = scaredc_build();
    // "2": the crate's layout (series as datasets); a release written by a
    // build before it is rebuilt even if the version string is the same.
    for part in ["2", version.as_str(), commit.as_str()] {
        h.update(part.as_bytes());
        h.update(b"\0");
    }
    h.update(&(workflow.len() as u64).to_le_bytes());
    h.update(workflow);
    for (key, stamp) in stamps {
        h.update(key.to_hex().as_bytes());
        for v in stamp {
            h.update(&v.to_le_bytes());
        }
    }
    h.finalize().to_hex().to_string()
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
    let _span = tracing::debug_span!("release_metadata").entered();
    let workflow = std::fs::read(pipeline)
        .with_context(|| format!("cannot read the pipeline file {}", pipeline.display()))?;
    let fingerprint = fingerprint(&record_stamps(out, cache)?, &workflow);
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
    let recs = materialised(out, cache)?;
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
    let release = model::Release::build(cache, recs, workflow)?;
    let crate_json = {
        let _span = tracing::debug_span!("crate_json").entered();
        entities::crate_json(&release)
    };
    let (version, commit) = scaredc_build();
    let preview = {
        let _span = tracing::debug_span!("preview").entered();
        preview::render(&release, &version, &commit)
    };
    let _span = tracing::debug_span!("write_release_files").entered();
    let root = out.root();
    write_atomic(&root.join(WORKFLOW_FILE), workflow)?;
    write_atomic(&root.join(SHA256SUMS), release.sha256sums().as_bytes())?;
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

#[cfg(test)]
mod tests;
