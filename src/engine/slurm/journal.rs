//! The SLURM driver's journal: which job runs which task with which key,
//! one small JSON file per task in `cache/slurm/jobs/`, written atomically
//! right after `sbatch` returns and removed once the driver has settled the
//! job. A driver started after a killed one reads it to re-attach to jobs
//! that are still running instead of submitting them again.
//!
//! One file per task, not an append-only log: entries are independent,
//! need no compaction, and a half-written entry cannot exist.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::queue::JobId;
use crate::engine::cache::{Cache, escape_id, write_atomic};
use crate::engine::hash::ContentHash;
use crate::engine::task::TaskId;

/// One submitted job.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Submission {
    pub task: TaskId,
    pub key: ContentHash,
    pub job: JobId,
    /// The job's stdout and stderr.
    pub log: PathBuf,
    /// When it was submitted (RFC 3339).
    pub submitted: String,
}

pub struct Journal {
    dir: PathBuf,
}

impl Journal {
    pub fn open(cache: &Cache) -> anyhow::Result<Journal> {
        let dir = cache.root().join("slurm").join("jobs");
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        Ok(Journal { dir })
    }

    fn path(&self, task: &TaskId) -> PathBuf {
        self.dir.join(format!("{}.json", escape_id(task)))
    }

    pub fn get(&self, task: &TaskId) -> anyhow::Result<Option<Submission>> {
        read_entry(&self.path(task))
    }

    pub fn record(&self, s: &Submission) -> anyhow::Result<()> {
        write_atomic(
            &self.path(&s.task),
            &serde_json::to_vec_pretty(s).expect("submission serialises"),
        )
    }

    pub fn forget(&self, task: &TaskId) -> anyhow::Result<()> {
        let p = self.path(task);
        match std::fs::remove_file(&p) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                Err(e).with_context(|| format!("cannot remove {}", p.display()))
            }
            _ => Ok(()),
        }
    }

    /// Every entry, sorted by task.
    pub fn all(&self) -> anyhow::Result<Vec<Submission>> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(&self.dir)
            .with_context(|| format!("cannot list {}", self.dir.display()))?
        {
            let p = e?.path();
            if p.extension().is_some_and(|x| x == "json")
                && let Some(s) = read_entry(&p)?
            {
                out.push(s);
            }
        }
        out.sort_by(|a, b| a.task.cmp(&b.task));
        Ok(out)
    }
}

fn read_entry(p: &Path) -> anyhow::Result<Option<Submission>> {
    match std::fs::read(p) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .with_context(|| format!("corrupt journal entry {}", p.display())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("cannot read {}", p.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn entries_round_trip_and_are_forgotten() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let j = Journal::open(&cache).unwrap();
        let s = Submission {
            task: TaskId("a/dataset_1/keyframe_1".into()),
            key: ContentHash::of_bytes(b"k"),
            job: JobId(42),
            log: dir.path().join("x.log"),
            submitted: "2025-01-01T00:00:00Z".into(),
        };
        j.record(&s).unwrap();
        assert_eq!(j.get(&s.task).unwrap(), Some(s.clone()));
        assert_eq!(j.all().unwrap(), vec![s.clone()]);
        j.forget(&s.task).unwrap();
        j.forget(&s.task).unwrap();
        assert_eq!(j.get(&s.task).unwrap(), None);
        assert!(j.all().unwrap().is_empty());
    }
}
