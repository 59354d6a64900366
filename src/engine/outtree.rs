//! The output tree (`out/` by default): materialised task outputs plus
//! `out/.scaredc/`, which records which task result each file belongs to.
//!
//! ```text
//! out/
//!   <out-tree-relative output paths, hardlinked from cache/objects>
//!   .scaredc/tasks/<escaped task id>.json   {"task", "key"}: the result materialised here
//!   .scaredc/failed/<escaped task id>.json  {"task", "kind", "reason"}: its last attempt
//!                                           failed or was skipped (removed on success)
//!   .scaredc/lock
//! ```
//!
//! A failure marker does not remove the task's previously materialised
//! files (a user may still want them), but it is what `status` reports and
//! what aggregate tasks (and the cluster jobs running them) see instead of
//! that older result.
//!
//! The state file of a task is written after its files are in place, so it
//! never claims a result that is not fully materialised.

use std::path::{Path, PathBuf};

use anyhow::Context;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::cache::{Cache, escape_id, unescape_id, write_atomic};
use super::hash::{ContentHash, StatCache};
use super::task::{IncompleteKind, OutputManifest, TaskId};

/// The engine's own directory inside the out tree; no task may write there.
pub const STATE_DIR: &str = ".scaredc";

pub struct OutTree {
    root: PathBuf,
}

#[derive(Serialize, Deserialize)]
struct TaskState {
    task: TaskId,
    key: ContentHash,
}

/// The last attempt of a task in this tree did not complete.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FailureState {
    pub task: TaskId,
    /// `failed` or `skipped` (a refusal is a committed result, not a marker).
    pub kind: IncompleteKind,
    /// The task that failed or refused (this one, or what its skip goes back to).
    pub cause: TaskId,
    pub cause_kind: IncompleteKind,
    /// The cause's error or refusal.
    pub reason: String,
}

impl OutTree {
    pub fn new(root: &Path) -> Self {
        OutTree {
            root: root.to_path_buf(),
        }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn lock_path(&self) -> PathBuf {
        self.root.join(STATE_DIR).join("lock")
    }

    fn state_path(&self, task: &TaskId) -> PathBuf {
        self.root
            .join(STATE_DIR)
            .join("tasks")
            .join(format!("{}.json", escape_id(task)))
    }

    /// Key hash of the result of `task` materialised here, if any.
    pub fn state(&self, task: &TaskId) -> Option<ContentHash> {
        let bytes = std::fs::read(self.state_path(task)).ok()?;
        serde_json::from_slice::<TaskState>(&bytes)
            .ok()
            .map(|s| s.key)
    }

    pub fn set_state(&self, task: &TaskId, key: ContentHash) -> anyhow::Result<()> {
        let s = TaskState {
            task: task.clone(),
            key,
        };
        write_atomic(
            &self.state_path(task),
            &serde_json::to_vec_pretty(&s).expect("state serialises"),
        )
    }

    pub fn remove_state(&self, task: &TaskId) -> anyhow::Result<()> {
        let p = self.state_path(task);
        match std::fs::remove_file(&p) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(e).with_context(|| format!("cannot remove {}", p.display()))
            }
            _ => Ok(()),
        }
    }

    fn failure_path(&self, task: &TaskId) -> PathBuf {
        self.root
            .join(STATE_DIR)
            .join("failed")
            .join(format!("{}.json", escape_id(task)))
    }

    /// How the last attempt of `task` failed, if it did.
    pub fn failure(&self, task: &TaskId) -> Option<FailureState> {
        let bytes = std::fs::read(self.failure_path(task)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    pub fn set_failure(&self, f: &FailureState) -> anyhow::Result<()> {
        write_atomic(
            &self.failure_path(&f.task),
            &serde_json::to_vec_pretty(f).expect("failure serialises"),
        )
    }

    pub fn clear_failure(&self, task: &TaskId) -> anyhow::Result<()> {
        let p = self.failure_path(task);
        match std::fs::remove_file(&p) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(e).with_context(|| format!("cannot remove {}", p.display()))
            }
            _ => Ok(()),
        }
    }

    /// Every task result recorded in this tree, sorted by task id.
    pub fn states(&self) -> anyhow::Result<Vec<(TaskId, ContentHash)>> {
        let dir = self.root.join(STATE_DIR).join("tasks");
        let mut out = Vec::new();
        let Ok(entries) = std::fs::read_dir(&dir) else {
            return Ok(out);
        };
        for e in entries {
            let name = e?.file_name().to_string_lossy().into_owned();
            if let Some(stem) = name.strip_suffix(".json") {
                let id = unescape_id(stem);
                if let Some(k) = self.state(&id) {
                    out.push((id, k));
                }
            }
        }
        out.sort();
        Ok(out)
    }

    pub fn path_of(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    /// Manifest entries whose file in the tree is missing or differs.
    pub fn stale_entries(&self, manifest: &OutputManifest, stat: &StatCache) -> Vec<String> {
        let mut stale: Vec<String> = manifest
            .par_iter()
            .filter(|(_, f)| !f.cache_only)
            .filter(|(rel, f)| {
                stat.hash(&self.root.join(rel))
                    .map_or(true, |h| h != f.hash)
            })
            .map(|(rel, _)| rel.clone())
            .collect();
        stale.sort();
        stale
    }

    /// Hardlinks (or copies, across file systems) the objects of `entries`
    /// into place: link to a temp name, then rename over the old file.
    pub fn materialise(
        &self,
        cache: &Cache,
        manifest: &OutputManifest,
        entries: &[String],
        stat: &StatCache,
    ) -> anyhow::Result<()> {
        entries
            .par_iter()
            .try_for_each(|rel| -> anyhow::Result<()> {
                let f = &manifest[rel];
                let hash = f.hash;
                let src = cache.object_path(&hash);
                let dst = self.root.join(rel);
                let parent = dst.parent().expect("output below the root");
                std::fs::create_dir_all(parent)
                    .with_context(|| format!("cannot create {}", parent.display()))?;
                let tmp = crate::util::temp_path(&dst);
                let _ = std::fs::remove_file(&tmp);
                if std::fs::hard_link(&src, &tmp).is_err() {
                    std::fs::copy(&src, &tmp).with_context(|| {
                        format!("cannot copy {} to {}", src.display(), tmp.display())
                    })?;
                }
                std::fs::rename(&tmp, &dst)
                    .with_context(|| format!("cannot move {} into place", dst.display()))?;
                // When `dst` already is a link to the same object (a rerun
                // whose file did not change), rename(2) does nothing and
                // leaves the temp name behind.
                let _ = std::fs::remove_file(&tmp);
                stat.record(&dst, hash)
                    .with_context(|| format!("cannot stat {}", dst.display()))?;
                Ok(())
            })
    }

    /// Removes outputs of an older result that the new one no longer has,
    /// and the directories that this leaves empty (up to, not including,
    /// the tree's root): an empty `model/` left behind looks like a model
    /// that failed to write.
    pub fn remove_files<'a>(
        &self,
        rels: impl IntoIterator<Item = &'a String>,
    ) -> anyhow::Result<()> {
        let mut parents = std::collections::BTreeSet::new();
        for rel in rels {
            let p = self.root.join(rel);
            match std::fs::remove_file(&p) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(e).with_context(|| format!("cannot remove {}", p.display()));
                }
                _ => {}
            }
            parents.extend(
                Path::new(rel)
                    .parent()
                    .filter(|d| !d.as_os_str().is_empty()),
            );
        }
        // Deepest first, so that a parent emptied by its child goes too;
        // `remove_dir` refuses a directory that still holds anything.
        let mut dirs: Vec<&Path> = parents.iter().flat_map(|d| d.ancestors()).collect();
        dirs.retain(|d| !d.as_os_str().is_empty());
        dirs.sort_by_key(|d| std::cmp::Reverse(d.components().count()));
        dirs.dedup();
        for d in dirs {
            let _ = std::fs::remove_dir(self.root.join(d));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_attempts_model_dir_is_not_left_empty_by_a_rerun() {
        let dir = tempfile::tempdir().unwrap();
        let out = OutTree::new(dir.path());
        let attempt = dir.path().join("logs/colmap/seq/attempt_0");
        std::fs::create_dir_all(attempt.join("model")).unwrap();
        std::fs::write(attempt.join("model/cameras.bin"), b"c").unwrap();
        std::fs::write(attempt.join("mapper.log"), b"m").unwrap();
        std::fs::create_dir_all(dir.path().join("other")).unwrap();
        out.remove_files(&["logs/colmap/seq/attempt_0/model/cameras.bin".to_string()])
            .unwrap();
        assert!(
            !attempt.join("model").exists(),
            "the emptied model/ is removed"
        );
        assert!(
            attempt.join("mapper.log").is_file(),
            "a directory still holding a file stays"
        );
        assert!(
            dir.path().join("other").is_dir(),
            "directories it did not touch stay"
        );
        assert!(dir.path().is_dir());
    }
}
