//! The release as the crate and its preview describe it, built once from
//! the materialised records: every file with its hashes (for
//! `SHA256SUMS`), the files and dataset inputs grouped into parts
//! ([`super::parts`]), and per task execution what it read and made, by
//! part.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use super::super::cache::Cache;
use super::super::hash::ContentHash;
use super::super::key::is_log;
use super::super::record::ActionRecord;
use super::super::task::{OutputManifest, UsedRef, published};
use super::WORKFLOW_FILE;
use super::parts::{Grouping, Part};
use super::sha::{self, Sha256};

/// One release file.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) struct ReleaseFile {
    pub blake3: ContentHash,
    pub sha256: Sha256,
    pub size: u64,
}

/// What one task execution read and made, by part.
pub(super) struct Section<'a> {
    pub rec: &'a ActionRecord,
    /// Dataset inputs read: part -> the paths of it read.
    pub inputs: BTreeMap<Part, Vec<&'a str>>,
    /// Upstream outputs read.
    pub reads: BTreeSet<Part>,
    /// Its outputs: part -> its paths of it (sorted).
    pub made: BTreeMap<Part, Vec<&'a str>>,
}

pub(super) struct Release<'a> {
    pub recs: &'a [ActionRecord],
    /// Every materialised file, by out-tree-relative path.
    pub files: BTreeMap<&'a str, ReleaseFile>,
    pub outputs: Grouping<'a>,
    pub inputs: Grouping<'a>,
    /// One per record, in record (task) order.
    pub sections: Vec<Section<'a>>,
    /// The copy of the pipeline file.
    pub workflow: ReleaseFile,
}

impl<'a> Release<'a> {
    pub(super) fn build(
        cache: &Cache,
        recs: &'a [ActionRecord],
        workflow: &[u8],
    ) -> anyhow::Result<Self> {
        let files = release_files(cache, recs)?;
        let _span = tracing::debug_span!("group_parts").entered();
        let outputs = Grouping::new(files.keys().copied());
        let inputs = Grouping::new(
            recs.iter()
                .flat_map(|r| r.key.inputs.keys().map(String::as_str)),
        );
        let made: Vec<BTreeMap<Part, Vec<&str>>> = recs
            .iter()
            .map(|rec| {
                let mut made: BTreeMap<Part, Vec<&str>> = BTreeMap::new();
                for (p, _) in published(&rec.manifest) {
                    made.entry(outputs.part(p)).or_default().push(p);
                }
                made
            })
            .collect();
        let by_task: BTreeMap<&str, (&ActionRecord, &BTreeMap<Part, Vec<&str>>)> = recs
            .iter()
            .zip(&made)
            .map(|(r, m)| (r.key.task.as_str(), (r, m)))
            .collect();
        let mut sections = Vec::with_capacity(recs.len());
        for rec in recs {
            let (inputs, reads) = objects(rec, &by_task, cache, &outputs, &inputs)?;
            sections.push((rec, inputs, reads));
        }
        let sections = sections
            .into_iter()
            .zip(made)
            .map(|((rec, inputs, reads), made)| Section {
                rec,
                inputs,
                reads,
                made,
            })
            .collect();
        Ok(Release {
            recs,
            files,
            outputs,
            inputs,
            sections,
            workflow: ReleaseFile {
                blake3: ContentHash::of_bytes(workflow),
                sha256: sha::of_bytes(workflow),
                size: workflow.len() as u64,
            },
        })
    }

    /// `SHA256SUMS`: `sha256  path` per release file and the workflow
    /// file, sorted by path.
    pub(super) fn sha256sums(&self) -> String {
        let mut listed: Vec<(&str, &Sha256)> =
            self.files.iter().map(|(p, f)| (*p, &f.sha256)).collect();
        listed.push((WORKFLOW_FILE, &self.workflow.sha256));
        listed.sort();
        let mut sums = String::with_capacity(listed.len() * 100);
        for (p, s) in listed {
            let _ = writeln!(sums, "{}  {p}", sha::hex(s));
        }
        sums
    }

    /// The blake3 (hex) of a dataset input, as the first task reading it
    /// recorded it.
    pub(super) fn input_blake3(&self, rel: &str) -> String {
        self.recs
            .iter()
            .find_map(|r| r.key.inputs.get(rel))
            .map(|h| h.to_hex())
            .unwrap_or_default()
    }
}

/// Every materialised file with its hashes and size; sha256 from the memo
/// (computed only for objects it lacks).
fn release_files<'a>(
    cache: &Cache,
    recs: &'a [ActionRecord],
) -> anyhow::Result<BTreeMap<&'a str, ReleaseFile>> {
    let blake3s: BTreeSet<ContentHash> = recs
        .iter()
        .flat_map(|r| published(&r.manifest).map(|(_, f)| f.hash))
        .collect();
    let sha = {
        let _span = tracing::debug_span!("sha256_memo").entered();
        sha::by_blake3(cache, &blake3s)?
    };
    let mut files = BTreeMap::new();
    for r in recs {
        for (p, f) in published(&r.manifest) {
            let file = ReleaseFile {
                blake3: f.hash,
                sha256: sha[&f.hash],
                size: f.size,
            };
            files.insert(p.as_str(), file);
        }
    }
    Ok(files)
}

fn add_parts(m: &OutputManifest, outputs: &Grouping, reads: &mut BTreeSet<Part>) {
    for (p, _) in published(m).filter(|(p, _)| !is_log(p)) {
        reads.insert(outputs.part(p));
    }
}

type Objects<'a> = (BTreeMap<Part, Vec<&'a str>>, BTreeSet<Part>);

/// What an action read, by part: dataset inputs and upstream outputs
/// (logs excluded), from the per-file `uses` where the action narrowed
/// every output, else every input and every upstream output.
fn objects<'a>(
    rec: &'a ActionRecord,
    by_task: &BTreeMap<&str, (&ActionRecord, &BTreeMap<Part, Vec<&str>>)>,
    cache: &Cache,
    outputs: &Grouping,
    input_groups: &Grouping,
) -> anyhow::Result<Objects<'a>> {
    let mut inputs: BTreeMap<Part, Vec<&'a str>> = BTreeMap::new();
    let mut reads = BTreeSet::new();
    let narrowed_all = published(&rec.manifest).all(|(p, _)| rec.uses.contains_key(p));
    if narrowed_all {
        let mut used_inputs = BTreeSet::new();
        for u in rec.uses.values().flatten() {
            match u {
                UsedRef::Input(p) => {
                    used_inputs.insert(p.as_str());
                }
                // A cache-only upstream output is no part of the release:
                // the crate describes what it ships.
                UsedRef::Upstream(t, p)
                    if by_task
                        .get(t.as_str())
                        .and_then(|(u, _)| u.manifest.get(p))
                        .is_some_and(|f| f.cache_only) => {}
                UsedRef::Upstream(_, p) => {
                    reads.insert(outputs.part(p));
                }
            }
        }
        for p in used_inputs {
            inputs.entry(input_groups.part(p)).or_default().push(p);
        }
    } else {
        for p in rec.key.inputs.keys() {
            inputs.entry(input_groups.part(p)).or_default().push(p);
        }
        // The materialised record's parts when its key matches, else the
        // parts of the cache's record of the key it ran with.
        for (t, k) in &rec.upstream_keys {
            match by_task.get(t.as_str()) {
                Some((u, made)) if u.key_hash == *k => {
                    let parts = made
                        .iter()
                        .filter(|(_, files)| files.iter().any(|p| !is_log(p)));
                    reads.extend(parts.map(|(part, _)| part.clone()));
                }
                _ => {
                    if let Some(u) = cache.read_action(k)? {
                        add_parts(&u.manifest, outputs, &mut reads);
                    }
                }
            }
        }
    }
    Ok((inputs, reads))
}
