//! What the cache stores per result: the [`ActionRecord`] (key, manifest,
//! per-file uses, and [`RunInfo`], how the execution went). Its own module so
//! that the store (`cache`) and its readers (`provenance`, `session`) both
//! depend on it rather than on each other.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::hash::ContentHash;
use super::key::TaskKey;
use super::task::{CommandRecord, OutputManifest, TaskId, UsedRef};

/// Everything known about one successful execution, stored under its key hash.
/// Provenance lives here too, so a cache hit still answers `provenance`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ActionRecord {
    pub key_hash: ContentHash,
    pub key: TaskKey,
    pub group: Option<String>,
    /// Key hashes of the upstream results that were read, to walk provenance
    /// to exactly those records.
    pub upstream_keys: BTreeMap<TaskId, ContentHash>,
    pub manifest: OutputManifest,
    /// Outputs whose provenance the action narrowed; the others used every
    /// input and every upstream output.
    pub uses: BTreeMap<String, Vec<UsedRef>>,
    pub run: RunInfo,
    /// Set when the action completed with a refusal (`TaskContext::refuse`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refused: Option<String>,
}

/// How one successful execution went.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunInfo {
    pub commands: Vec<CommandRecord>,
    pub scaredc_version: String,
    pub git_commit: String,
    pub host: String,
    /// RFC 3339, UTC.
    pub started: String,
    pub ended: String,
    /// 0: only successful executions are recorded.
    pub exit_status: i32,
    /// The threads its parallel loops had (rayon's pool): the run's `-j`
    /// locally, the stage's `threads` in a SLURM job. None in records
    /// written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads: Option<u32>,
    /// The SLURM job and node that ran it; none for a local run (the field
    /// is then left out, so local records are as before).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub slurm: Option<SlurmPlacement>,
}

impl RunInfo {
    /// Where it ran, for people: the host, and the SLURM job and node if any.
    pub fn place(&self) -> String {
        match &self.slurm {
            None => self.host.clone(),
            Some(p) => format!("{} (slurm job {}, node {})", self.host, p.job_id, p.node),
        }
    }
}

/// Where on a cluster a task ran: SLURM's own names for its job and node, so
/// that an output's provenance says which node produced it (`host` is the
/// machine's name, which several nodes of a test cluster share).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SlurmPlacement {
    /// `SLURM_JOB_ID`.
    pub job_id: String,
    /// `SLURMD_NODENAME`: the node as `slurm.conf` names it.
    pub node: String,
}

impl SlurmPlacement {
    /// The placement of the running process, from the environment SLURM
    /// gives every job step; none outside a SLURM job.
    pub fn from_env() -> Option<Self> {
        Self::from_vars(
            std::env::var("SLURM_JOB_ID").ok(),
            std::env::var("SLURMD_NODENAME").ok(),
        )
    }

    fn from_vars(job_id: Option<String>, node: Option<String>) -> Option<Self> {
        let job_id = job_id.filter(|j| !j.is_empty())?;
        Some(SlurmPlacement {
            job_id,
            node: node
                .filter(|n| !n.is_empty())
                .unwrap_or_else(|| "unknown".into()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_placement_needs_a_job_id_and_names_an_unknown_node() {
        assert_eq!(SlurmPlacement::from_vars(None, Some("n1".into())), None);
        assert_eq!(SlurmPlacement::from_vars(Some(String::new()), None), None);
        assert_eq!(
            SlurmPlacement::from_vars(Some("42".into()), Some("n1".into())),
            Some(SlurmPlacement {
                job_id: "42".into(),
                node: "n1".into()
            })
        );
        assert_eq!(
            SlurmPlacement::from_vars(Some("42".into()), None).map(|p| p.node),
            Some("unknown".into())
        );
    }

    #[test]
    fn a_local_record_leaves_the_placement_out_and_reads_without_it() {
        let run = RunInfo {
            commands: vec![],
            scaredc_version: "v".into(),
            git_commit: "c".into(),
            host: "h".into(),
            started: "s".into(),
            ended: "e".into(),
            exit_status: 0,
            threads: None,
            slurm: None,
        };
        let json = serde_json::to_value(&run).unwrap();
        assert!(json.get("slurm").is_none(), "{json}");
        let back: RunInfo = serde_json::from_value(json).unwrap();
        assert_eq!(back.slurm, None);
        assert_eq!(back.place(), "h");
        let on_slurm = RunInfo {
            slurm: SlurmPlacement::from_vars(Some("7".into()), Some("n2".into())),
            ..back
        };
        assert_eq!(on_slurm.place(), "h (slurm job 7, node n2)");
    }
}
