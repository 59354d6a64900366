//! Executing one task and committing it to the cache: the standalone unit
//! both the local executor (in-process) and `scaredc exec-task` (a SLURM job)
//! run, holding the task's lock.
//!
//! Order of effects, for crash safety: the action writes into a private
//! staging dir; its files are hashed and moved into `cache/objects`; the
//! action record is written last (atomically). A kill at any point before
//! that leaves no record, so the task simply runs again; objects stored by a
//! killed run are harmless (content-addressed) and `gc` reclaims them.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use anyhow::Context;
use rayon::prelude::*;

use super::cache::Cache;
use super::hash::{ContentHash, hash_file};
use super::key::TaskKey;
use super::outtree::STATE_DIR;
use super::provenance::{rfc3339, scaredc_build};
use super::record::{ActionRecord, RunInfo};
use super::task::{
    CACHE_ONLY_DIR, Incompletes, OutputFile, OutputManifest, TaskContext, TaskSpec, Upstream,
    UsedRef,
};

/// Where an execution reads and writes: the cache it commits to, and the
/// dataset and out roots its action is given.
#[derive(Clone, Copy)]
pub struct Workspace<'a> {
    pub cache: &'a Cache,
    pub dataset: &'a Path,
    pub out: &'a Path,
}

/// Runs `spec`'s action under `key` in a fresh staging dir and commits the
/// result (objects, then the record); a failure keeps the staging dir in
/// `cache/failed/` and commits nothing. The caller holds the task's lock.
pub fn execute_and_commit(
    ws: Workspace<'_>,
    spec: &TaskSpec,
    key: &TaskKey,
    upstream: &Upstream,
    incomplete: &Incompletes,
) -> anyhow::Result<()> {
    let cache = ws.cache;
    // Another execution of this key (a cluster job the driver never
    // journaled, say) may have committed it while this one waited for the
    // task lock. (A record whose objects were removed as damaged is redone.)
    if let Some(rec) = cache.read_action(&key.hash())?
        && rec
            .manifest
            .values()
            .all(|f| cache.object_path(&f.hash).exists())
    {
        tracing::info!(
            "task {}: key {} is already committed",
            spec.id,
            rec.key_hash.short()
        );
        return Ok(());
    }
    let staging = cache.staging_dir(&spec.id)?;
    let manifests: BTreeMap<_, _> = upstream
        .iter()
        .map(|(t, (_, m))| (t.clone(), m.clone()))
        .collect();
    let mut ctx = TaskContext::new(
        spec.id.clone(),
        ws.dataset.to_path_buf(),
        ws.out.to_path_buf(),
        staging.clone(),
        spec.resources.threads as usize,
        spec.params.clone(),
        manifests,
    )
    .with_incomplete(incomplete.clone())
    .with_inputs(spec.inputs.iter().cloned())
    .with_objects(cache.objects_dir());
    let started = SystemTime::now();
    let result = spec
        .action
        .run(&mut ctx)
        .and_then(|()| not_interrupted())
        .and_then(|()| collect_outputs(&staging));
    let ended = SystemTime::now();
    let files =
        match result.and_then(|files| check_uses(spec, &ctx, &files, upstream).map(|()| files)) {
            Ok(files) => files,
            Err(e) => {
                let kept = cache.keep_failed(&spec.id, &staging);
                // Logs named in the message moved with the staging dir:
                // name them where they now are.
                let mut message = format!("{e:#}");
                for c in ctx.commands() {
                    let here = kept.join(&c.log);
                    message = message.replace(
                        &format!("(log {})", c.log),
                        &format!("(log {})", here.display()),
                    );
                }
                anyhow::bail!(
                    "{message} (task {} failed; its files are kept in {})",
                    spec.id,
                    kept.display()
                );
            }
        };

    let hashed: Vec<(Staged, ContentHash, u64)> = files
        .into_par_iter()
        .map(|f| {
            let h = hash_file(&f.path)
                .with_context(|| format!("cannot hash output {}", f.path.display()))?;
            let size = std::fs::metadata(&f.path)?.len();
            Ok((f, h, size))
        })
        .collect::<anyhow::Result<_>>()?;
    let mut manifest = OutputManifest::new();
    for (f, h, size) in &hashed {
        cache.store_object(&f.path, h)?;
        manifest.insert(
            f.rel.clone(),
            OutputFile {
                hash: *h,
                size: *size,
                cache_only: f.cache_only,
            },
        );
    }
    let (scaredc_version, git_commit) = scaredc_build();
    let record = ActionRecord {
        key_hash: key.hash(),
        key: key.clone(),
        group: spec.group.clone(),
        upstream_keys: upstream.iter().map(|(t, (k, _))| (t.clone(), *k)).collect(),
        manifest,
        uses: ctx.uses.clone(),
        run: RunInfo {
            commands: ctx.commands().to_vec(),
            scaredc_version,
            git_commit,
            host: crate::util::hostname(),
            started: rfc3339(started),
            ended: rfc3339(ended),
            exit_status: 0,
            threads: Some(rayon::current_num_threads() as u32),
            slurm: super::record::SlurmPlacement::from_env(),
        },
        refused: ctx.refused.clone(),
    };
    // The commit point: a signal while the outputs were stored leaves no record.
    not_interrupted().inspect_err(|_| drop(cache.keep_failed(&spec.id, &staging)))?;
    cache.write_action(&record)?;
    std::fs::remove_dir_all(&staging)
        .with_context(|| format!("cannot remove {}", staging.display()))?;
    Ok(())
}

/// Fails once this process has received SIGTERM, SIGINT or SIGHUP: an
/// action that succeeded after the signal is not committed. Its success is
/// not to be trusted: SLURM's `scancel` and time limit signal every process
/// of a job one by one, so a tool inside a shell command can die while the
/// shell goes on and exits 0, and a command may also catch the signal and
/// exit 0 with half its output.
fn not_interrupted() -> anyhow::Result<()> {
    match super::interrupt::received() {
        Some(sig) => anyhow::bail!(
            "interrupted by {sig} while it ran: its success is not trusted (the signal may \
             have stopped part of it), so nothing was committed"
        ),
        None => Ok(()),
    }
}

/// One file the action left in its staging dir.
#[derive(Debug)]
struct Staged {
    /// Out-tree-relative `/` path (without the cache-only prefix).
    rel: String,
    path: PathBuf,
    /// Written below [`CACHE_ONLY_DIR`].
    cache_only: bool,
}

/// Every file below the staging dir, sorted by `rel`; those below
/// [`CACHE_ONLY_DIR`] are cache-only outputs named without that prefix. A
/// path both published and cache-only is refused, and so are symlinks and
/// the engine's own state dir.
fn collect_outputs(staging: &Path) -> anyhow::Result<Vec<Staged>> {
    let mut staged: Vec<Staged> = walk_staging(staging)?
        .into_iter()
        .map(
            |(rel, path)| match rel.strip_prefix(&format!("{CACHE_ONLY_DIR}/")) {
                Some(r) => Staged {
                    rel: r.to_string(),
                    path,
                    cache_only: true,
                },
                None => Staged {
                    rel,
                    path,
                    cache_only: false,
                },
            },
        )
        .collect();
    staged.sort_by(|a, b| a.rel.cmp(&b.rel));
    if let Some(w) = staged.windows(2).find(|w| w[0].rel == w[1].rel) {
        anyhow::bail!(
            "output {} is written both as a published and as a cache-only output",
            w[0].rel
        );
    }
    Ok(staged)
}

/// Every file below the staging dir as (staging-relative `/` path, path),
/// sorted. Symlinks and the engine's own state dir are refused.
fn walk_staging(staging: &Path) -> anyhow::Result<Vec<(String, PathBuf)>> {
    let mut out = Vec::new();
    let mut dirs = vec![staging.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).with_context(|| format!("cannot list {}", d.display()))? {
            let e = e?;
            let p = e.path();
            let ft = e.file_type()?;
            let rel = p.strip_prefix(staging).expect("below staging");
            let rel = rel
                .to_str()
                .ok_or_else(|| anyhow::anyhow!("output path {} is not UTF-8", rel.display()))?
                .to_string();
            if ft.is_dir() {
                dirs.push(p);
            } else if ft.is_file() {
                out.push((rel, p));
            } else {
                anyhow::bail!(
                    "output {rel} is not a regular file (symlinks are not allowed in outputs)"
                );
            }
        }
    }
    if let Some((rel, _)) = out
        .iter()
        .find(|(rel, _)| rel.split('/').next() == Some(STATE_DIR))
    {
        anyhow::bail!("output {rel} is inside the engine's {STATE_DIR} dir");
    }
    if let Some((rel, _)) = out
        .iter()
        .find(|(rel, _)| super::rocrate::RELEASE_FILES.contains(&rel.as_str()))
    {
        anyhow::bail!("output {rel} is a release-level file the engine writes after a run");
    }
    out.sort();
    Ok(out)
}

/// `note_uses` may only name produced outputs, declared inputs and outputs
/// of declared upstream tasks: anything else is a stage bug that would make
/// provenance lie.
fn check_uses(
    spec: &TaskSpec,
    ctx: &TaskContext,
    files: &[Staged],
    upstream: &Upstream,
) -> anyhow::Result<()> {
    for (out, used) in &ctx.uses {
        if files.binary_search_by(|f| f.rel.as_str().cmp(out)).is_err() {
            anyhow::bail!("note_uses names {out}, which the task did not produce");
        }
        for u in used {
            match u {
                UsedRef::Input(p) if !spec.inputs.contains(p) => {
                    anyhow::bail!("note_uses for {out} names {p}, not a declared input")
                }
                UsedRef::Upstream(t, p)
                    if !upstream.get(t).is_some_and(|(_, m)| m.contains_key(p)) =>
                {
                    anyhow::bail!(
                        "note_uses for {out} names {p} of {t}, not an output of a declared upstream task"
                    )
                }
                _ => {}
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::engine::task::{Action, Resources, TaskId};

    /// Copies `read` (dataset-relative) to `copy.txt`.
    struct Copy {
        read: &'static str,
    }

    impl Action for Copy {
        fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
            let text = std::fs::read_to_string(ctx.input_path(self.read)?)?;
            std::fs::write(ctx.out_dir().join("copy.txt"), text)?;
            Ok(())
        }
    }

    /// A cache, a dataset with `declared.txt` and `other.txt`, and the
    /// spec and key of a task declaring only the first and reading `read`.
    fn setup(dir: &Path, read: &'static str) -> (Cache, TaskSpec, TaskKey) {
        for f in ["declared.txt", "other.txt"] {
            std::fs::create_dir_all(dir.join("data")).unwrap();
            std::fs::write(dir.join("data").join(f), f).unwrap();
        }
        let cache = Cache::open(&dir.join("cache")).unwrap();
        let spec = TaskSpec {
            id: TaskId("copy".to_string()),
            stage: "copy".to_string(),
            group: None,
            version: 1,
            params: serde_json::json!({}),
            resolved: BTreeMap::new(),
            inputs: vec!["declared.txt".to_string()],
            deps: vec![],
            tools: vec![],
            aggregate: false,
            resources: Resources::default(),
            action: Arc::new(Copy { read }),
        };
        let key = TaskKey {
            schema: crate::engine::key::SCHEMA_SALT.to_string(),
            task: spec.id.clone(),
            stage: spec.stage.clone(),
            version: 1,
            params: spec.params.clone(),
            inputs: BTreeMap::from([(
                "declared.txt".to_string(),
                ContentHash::of_bytes(b"declared.txt"),
            )]),
            upstream: BTreeMap::new(),
            tools: BTreeMap::new(),
            incomplete: BTreeMap::new(),
            resolved: BTreeMap::new(),
        };
        (cache, spec, key)
    }

    fn execute(dir: &Path, cache: &Cache, spec: &TaskSpec, key: &TaskKey) -> anyhow::Result<()> {
        let ws = Workspace {
            cache,
            dataset: &dir.join("data"),
            out: &dir.join("out"),
        };
        let none = Incompletes::new();
        execute_and_commit(ws, spec, key, &Upstream::new(), &none)
    }

    #[test]
    fn cache_only_outputs_are_named_without_their_prefix_and_flagged() {
        let dir = tempfile::tempdir().unwrap();
        let only = dir.path().join(CACHE_ONLY_DIR).join("seq/original");
        std::fs::create_dir_all(&only).unwrap();
        std::fs::write(only.join("depth.exr"), "z").unwrap();
        std::fs::create_dir_all(dir.path().join("seq")).unwrap();
        std::fs::write(dir.path().join("seq/depth.exr"), "z").unwrap();
        let staged = collect_outputs(dir.path()).unwrap();
        let named: Vec<(&str, bool)> = staged
            .iter()
            .map(|f| (f.rel.as_str(), f.cache_only))
            .collect();
        assert_eq!(
            named,
            [("seq/depth.exr", false), ("seq/original/depth.exr", true)]
        );
        // The same path both ways would make the out tree and the cache disagree.
        std::fs::create_dir_all(dir.path().join("seq/original")).unwrap();
        std::fs::write(dir.path().join("seq/original/depth.exr"), "z").unwrap();
        let e = format!("{:#}", collect_outputs(dir.path()).unwrap_err());
        assert!(e.contains("seq/original/depth.exr is written both"), "{e}");
    }

    #[test]
    fn an_output_named_like_release_metadata_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("SHA256SUMS"), "x").unwrap();
        let e = format!("{:#}", collect_outputs(dir.path()).unwrap_err());
        assert!(
            e.contains("output SHA256SUMS is a release-level file"),
            "{e}"
        );
        std::fs::remove_file(dir.path().join("SHA256SUMS")).unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        std::fs::write(dir.path().join("sub/SHA256SUMS"), "x").unwrap();
        assert_eq!(collect_outputs(dir.path()).unwrap().len(), 1);
    }

    #[test]
    fn a_declared_read_commits_the_result() {
        let dir = tempfile::tempdir().unwrap();
        let (cache, spec, key) = setup(dir.path(), "declared.txt");
        execute(dir.path(), &cache, &spec, &key).unwrap();
        let rec = cache.read_action(&key.hash()).unwrap().unwrap();
        assert_eq!(rec.manifest.keys().collect::<Vec<_>>(), ["copy.txt"]);
    }

    #[test]
    fn an_undeclared_read_fails_the_task_and_commits_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (cache, spec, key) = setup(dir.path(), "other.txt");
        let r = execute(dir.path(), &cache, &spec, &key);
        let e = format!("{:#}", r.unwrap_err());
        assert!(
            e.contains("task copy failed")
                && e.contains("copy read other.txt, which is not one of its declared inputs"),
            "{e}"
        );
        assert!(
            cache.read_action(&key.hash()).unwrap().is_none(),
            "no result under a key that does not cover other.txt"
        );
    }
}
