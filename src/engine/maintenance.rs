//! Store maintenance: `gc` (drop what no out tree or pin refers to),
//! `verify` (re-hash every object) and `clean` (empty the out tree).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rayon::prelude::*;
use serde::Serialize;

use super::cache::Cache;
use super::hash::{ContentHash, StatCache, hash_file};
use super::outtree::{OutTree, STATE_DIR};

#[derive(Debug, Default, Serialize)]
pub struct GcReport {
    pub kept_actions: usize,
    pub kept_objects: usize,
    pub kept_bytes: u64,
    pub removed_actions: usize,
    pub removed_objects: usize,
    pub removed_bytes: u64,
}

/// Removes action records and objects that no registered out tree's current
/// results and no pinned run refer to (following upstream links, so that
/// provenance of what is kept stays answerable).
pub fn gc(cache: &Cache, stat: &mut StatCache, dry_run: bool) -> anyhow::Result<GcReport> {
    let mut live: BTreeSet<ContentHash> = BTreeSet::new();
    let mut todo: Vec<ContentHash> = cache.pinned_keys()?;
    for root in cache.roots()? {
        todo.extend(OutTree::new(&root).states()?.into_iter().map(|(_, k)| k));
    }
    let mut live_objects: BTreeSet<ContentHash> = BTreeSet::new();
    while let Some(k) = todo.pop() {
        if !live.insert(k) {
            continue;
        }
        if let Some(rec) = cache.read_action(&k)? {
            live_objects.extend(rec.manifest.values().map(|f| f.hash));
            todo.extend(rec.upstream_keys.values().copied());
        }
    }
    let mut report = GcReport::default();
    for k in cache.list_actions()? {
        if live.contains(&k) {
            report.kept_actions += 1;
        } else {
            report.removed_actions += 1;
            if !dry_run {
                cache
                    .remove_action(&k)
                    .with_context(|| format!("cannot remove action record {k}"))?;
            }
        }
    }
    for (h, path) in cache.list_objects()? {
        let size = std::fs::metadata(&path).map_or(0, |m| m.len());
        if h.is_some_and(|h| live_objects.contains(&h)) {
            report.kept_objects += 1;
            report.kept_bytes += size;
        } else {
            report.removed_objects += 1;
            report.removed_bytes += size;
            if !dry_run {
                std::fs::remove_file(&path)
                    .with_context(|| format!("cannot remove {}", path.display()))?;
            }
        }
    }
    if !dry_run {
        stat.prune_missing();
        stat.save().context("cannot save the stat cache")?;
    }
    Ok(report)
}

#[derive(Debug, Default, Serialize)]
pub struct VerifyReport {
    pub objects_checked: usize,
    /// Objects whose content does not hash to their name.
    pub corrupt: Vec<PathBuf>,
    /// (action key, output path) whose object is absent.
    pub missing: Vec<(ContentHash, String)>,
}

impl VerifyReport {
    pub fn ok(&self) -> bool {
        self.corrupt.is_empty() && self.missing.is_empty()
    }
}

/// Re-hashes every object (bypassing the stat cache) and checks that every
/// action record's outputs are present.
pub fn verify(cache: &Cache) -> anyhow::Result<VerifyReport> {
    let objects = cache.list_objects()?;
    let mut corrupt: Vec<PathBuf> = objects
        .par_iter()
        .filter(|(h, path)| match h {
            Some(h) => hash_file(path).map_or(true, |got| got != *h),
            None => true,
        })
        .map(|(_, p)| p.clone())
        .collect();
    corrupt.sort();
    let mut missing = Vec::new();
    for k in cache.list_actions()? {
        let Some(rec) = cache.read_action(&k)? else {
            continue;
        };
        for (path, f) in &rec.manifest {
            let present = cache.object_path(&f.hash).is_file();
            if !present {
                missing.push((k, path.clone()));
            }
        }
    }
    Ok(VerifyReport {
        objects_checked: objects.len(),
        corrupt,
        missing,
    })
}

/// Removes every materialised output, the release-level metadata and the
/// out tree's state (the cache keeps the results: the next run restores
/// them as hits). Files the engine did not put there are left alone.
pub fn clean(cache: &Cache, out: &OutTree) -> anyhow::Result<usize> {
    let mut removed = 0;
    for (task, key) in out.states()? {
        if let Some(rec) = cache.read_action(&key)? {
            out.remove_files(rec.manifest.keys())?;
            removed += rec.manifest.len();
        }
        out.remove_state(&task)?;
    }
    for f in super::rocrate::RELEASE_FILES {
        if out.path_of(f).is_file() {
            std::fs::remove_file(out.path_of(f))
                .with_context(|| format!("cannot remove {}", out.path_of(f).display()))?;
            removed += 1;
        }
    }
    remove_empty_dirs(out.root(), true)?;
    Ok(removed)
}

fn remove_empty_dirs(dir: &Path, is_root: bool) -> anyhow::Result<bool> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(false);
    };
    let mut empty = true;
    for e in entries {
        let e = e?;
        let keep_state = is_root && e.file_name() == STATE_DIR;
        if e.file_type()?.is_dir() && !keep_state {
            empty &= remove_empty_dirs(&e.path(), false)?;
        } else {
            empty = false;
        }
    }
    if empty && !is_root {
        std::fs::remove_dir(dir).with_context(|| format!("cannot remove {}", dir.display()))?;
    }
    Ok(empty)
}
