//! `scaredc export`: a release in the layout other code reads
//! (`domain::export`: `monodepth`, `hf`), keyed like a stage so that a
//! re-export of an unchanged release writes nothing (ARCHITECTURE,
//! invariants 1-3: a key covers every input, the record is written last).
//!
//! The key is an `engine::key::TaskKey` for the task `export/FORMAT`: the
//! export's version ([`EXPORT_VERSION`]) and scaredc's, the options, and as
//! `upstream` every task materialised in the release with its key hash
//! (`out/.scaredc/tasks/`; equal keys, equal outputs: invariant 2), so the
//! release's files are not hashed again. It is stored in
//! `DIR/.scaredc-export.json`; an export whose stamp holds the same key
//! hash returns at once. Otherwise the export is written into a temp dir
//! beside DIR (`util::temp_path`), the stamp last, and renamed into place:
//! nothing half-written ever looks complete. DIR is replaced only when it
//! is empty or an earlier export (it has the stamp). No lock is taken: the
//! key is computed again before the rename, and an export whose release
//! changed meanwhile fails.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

pub use crate::domain::export::source::Labels;
use crate::domain::export::{hf, monodepth, source};
use crate::engine::key::{SCHEMA_SALT, TaskKey};
use crate::engine::outtree::OutTree;
use crate::engine::task::TaskId;

/// Bumped when an export's output changes for the same release and options.
pub const EXPORT_VERSION: u32 = 1;

/// The stamp's file name, in DIR.
pub const STAMP: &str = ".scaredc-export.json";

/// `--format`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExportFormat {
    Monodepth,
    Hf,
}

impl ExportFormat {
    fn name(self) -> &'static str {
        match self {
            ExportFormat::Monodepth => "monodepth",
            ExportFormat::Hf => "hf",
        }
    }
}

/// What the command line asks for.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ExportRequest {
    pub format: ExportFormat,
    pub labels: Labels,
    /// monodepth: `splits/NAME/`.
    pub split_name: String,
    /// hf: shard bounds.
    pub max_shard_bytes: u64,
    pub max_shard_samples: usize,
}

/// What an export did.
#[derive(Clone, Debug, Serialize)]
pub struct ExportOutcome {
    pub dir: PathBuf,
    pub key: String,
    /// `false`: the stamp matched, nothing was written.
    pub written: bool,
    pub frames: usize,
    pub seconds: f64,
    /// The format's report (counts, shards), as in the stamp.
    pub report: serde_json::Value,
}

#[derive(Serialize, Deserialize)]
struct Stamp {
    key_hash: String,
    key: TaskKey,
    report: serde_json::Value,
    frames: usize,
}

/// The key of exporting the release in `out` with `request`.
pub fn export_key(out: &Path, request: &ExportRequest) -> anyhow::Result<TaskKey> {
    let states = OutTree::new(out).states()?;
    if states.is_empty() {
        bail!(
            "{} holds no built release (no {}/.scaredc/tasks/): run `scaredc run` first, or name the release with --out",
            out.display(),
            out.display()
        );
    }
    let params = match request.format {
        ExportFormat::Monodepth => serde_json::json!({
            "format": "monodepth", "labels": request.labels, "split_name": request.split_name,
        }),
        ExportFormat::Hf => serde_json::json!({
            "format": "hf", "labels": request.labels,
            "max_shard_bytes": request.max_shard_bytes, "max_shard_samples": request.max_shard_samples,
        }),
    };
    Ok(TaskKey {
        schema: SCHEMA_SALT.to_string(),
        task: TaskId(format!("export/{}", request.format.name())),
        stage: "export".into(),
        version: EXPORT_VERSION,
        params,
        inputs: BTreeMap::new(),
        upstream: states.into_iter().collect(),
        tools: BTreeMap::from([("scaredc".to_string(), env!("CARGO_PKG_VERSION").to_string())]),
        incomplete: BTreeMap::new(),
        resolved: BTreeMap::new(),
    })
}

/// Exports the release in `out` into `dir`, unless `dir` already holds
/// this export of this release.
pub fn export(out: &Path, dir: &Path, request: &ExportRequest) -> anyhow::Result<ExportOutcome> {
    let start = Instant::now();
    let out = out
        .canonicalize()
        .with_context(|| format!("the release {} does not exist", out.display()))?;
    let key = export_key(&out, request)?;
    let hash = key.hash().to_hex();
    if let Some(stamp) = read_stamp(dir)
        && stamp.key_hash == hash
    {
        return Ok(ExportOutcome {
            dir: dir.to_path_buf(),
            key: hash,
            written: false,
            frames: stamp.frames,
            seconds: start.elapsed().as_secs_f64(),
            report: stamp.report,
        });
    }
    check_replaceable(&out, dir)?;
    let release = source::read_release(&out, request.labels)
        .with_context(|| format!("cannot read the release in {}", out.display()))?;
    let tmp = crate::util::temp_path(dir);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)
            .with_context(|| format!("cannot remove {}", tmp.display()))?;
    }
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
    let written = write_format(&out, &tmp, request, &release, &hash).and_then(|report| {
        // A `run` may have changed the release meanwhile (exports take no lock).
        if export_key(&out, request)?.hash().to_hex() != hash {
            bail!(
                "the release in {} changed during the export (a `scaredc run`?): export again",
                out.display()
            );
        }
        let stamp = Stamp {
            key_hash: hash.clone(),
            key,
            report: report.clone(),
            frames: release.frames.len(),
        };
        let text = serde_json::to_string_pretty(&stamp)?;
        crate::engine::cache::write_atomic(&tmp.join(STAMP), text.as_bytes())?;
        replace_dir(&tmp, dir)?;
        Ok(report)
    });
    let report = match written {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    Ok(ExportOutcome {
        dir: dir.to_path_buf(),
        key: hash,
        written: true,
        frames: release.frames.len(),
        seconds: start.elapsed().as_secs_f64(),
        report,
    })
}

fn write_format(
    out: &Path,
    tmp: &Path,
    request: &ExportRequest,
    release: &source::ReleaseFrames,
    hash: &str,
) -> anyhow::Result<serde_json::Value> {
    let context = || format!("cannot write the {} export", request.format.name());
    Ok(match request.format {
        ExportFormat::Monodepth => {
            let options = monodepth::MonodepthOptions {
                split_name: request.split_name.clone(),
                labels: request.labels,
            };
            serde_json::to_value(monodepth::write(release, tmp, &options).with_context(context)?)?
        }
        ExportFormat::Hf => {
            let options = hf::HfOptions {
                labels: request.labels,
                max_shard_bytes: request.max_shard_bytes,
                max_shard_samples: request.max_shard_samples,
            };
            let card = card_context(out, hash);
            serde_json::to_value(hf::write(release, tmp, &options, &card).with_context(context)?)?
        }
    })
}

/// The release-root files the dataset card cites: `pipeline.toml` and the
/// sha256 of `ro-crate-metadata.json` (either may be absent).
fn card_context(out: &Path, hash: &str) -> hf::CardContext {
    use sha2::Digest;
    let crate_sha256 = std::fs::read(out.join(crate::engine::rocrate::CRATE_METADATA))
        .ok()
        .map(|b| format!("{:x}", sha2::Sha256::digest(&b)));
    hf::CardContext {
        pipeline_toml: std::fs::read_to_string(out.join(crate::engine::rocrate::WORKFLOW_FILE))
            .ok(),
        crate_sha256,
        key: hash.to_string(),
    }
}

fn read_stamp(dir: &Path) -> Option<Stamp> {
    let text = std::fs::read_to_string(dir.join(STAMP)).ok()?;
    serde_json::from_str(&text).ok()
}

/// DIR must not hold the release, and may be replaced only when it is
/// missing, empty, or an earlier export.
fn check_replaceable(out: &Path, dir: &Path) -> anyhow::Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    let canonical = dir.canonicalize()?;
    if out.starts_with(&canonical) {
        bail!(
            "{} holds the release {}: export into another directory",
            dir.display(),
            out.display()
        );
    }
    let empty = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .next()
        .is_none();
    if !empty && !dir.join(STAMP).is_file() {
        bail!(
            "{} exists and is not a scaredc export (it has no {STAMP}): export into a new or empty directory",
            dir.display()
        );
    }
    Ok(())
}

/// Moves the finished `tmp` to `dir`, removing an earlier export there.
fn replace_dir(tmp: &Path, dir: &Path) -> anyhow::Result<()> {
    if dir.exists() {
        let name = dir
            .file_name()
            .map_or("export".into(), |n| n.to_string_lossy());
        let old = dir.with_file_name(format!(
            ".{name}.old.{}.{}",
            crate::util::hostname(),
            std::process::id()
        ));
        std::fs::rename(dir, &old)
            .with_context(|| format!("cannot move the earlier export {} aside", dir.display()))?;
        std::fs::rename(tmp, dir)
            .with_context(|| format!("cannot rename {} to {}", tmp.display(), dir.display()))?;
        std::fs::remove_dir_all(&old)
            .with_context(|| format!("cannot remove {}", old.display()))?;
    } else {
        std::fs::rename(tmp, dir)
            .with_context(|| format!("cannot rename {} to {}", tmp.display(), dir.display()))?;
    }
    Ok(())
}
