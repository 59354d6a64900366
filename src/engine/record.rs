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
}
