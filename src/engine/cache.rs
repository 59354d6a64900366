//! The content-addressed store in `cache/`.
//!
//! ```text
//! cache/
//!   objects/ab/cdef…        output files by blake3 (read-only, hardlinked into out/)
//!   actions/ab/cdef….json   one ActionRecord per task key hash (written last)
//!   tmp/<task>/             staging dir of a running task (wiped by each run unless its task is locked)
//!   failed/<task>/          staging dir of the last failed attempt, for inspection
//!   locks/<task>.lock       per-task lock of a running execution (see `task_lock::TaskLock`)
//!   slurm/                  the SLURM executor's journal and job logs
//!   pins/<name>.json        key hashes of a pinned run (kept by gc)
//!   roots/<hash>            out trees that use this cache (their state is kept by gc)
//!   statcache               (path, size, mtime, inode) -> blake3
//!   statcache.d/NNNNNNNN    what later runs learnt, until merged into statcache (hash::StatCache)
//!   sha256, sha256.d/       blake3 -> sha256 of objects, for the release's SHA256SUMS (rocrate)
//!   lock                    pid and host of the run holding the cache
//! ```

use std::collections::BTreeMap;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};

use super::hash::{ContentHash, hash_file};
use super::record::ActionRecord;
use super::task::TaskId;
use anyhow::Context;

#[derive(Clone, Debug)]
pub struct Cache {
    root: PathBuf,
}

/// If `root` is a setgid directory (a cache shared by a group), clears the
/// group bits of this process's umask, so that every file and directory it
/// creates (records, objects' dirs, locks, staging dirs, and the out tree's
/// files) is group-writable as with `umask 002`: another member of the
/// group can then remove a stale lock, clear a staging dir or `gc`, whatever
/// umask the user's shell has. Returns whether it did.
pub fn share_with_group(root: &Path) -> bool {
    let setgid = std::fs::metadata(root).is_ok_and(|m| m.permissions().mode() & 0o2000 != 0);
    if setgid {
        // SAFETY: umask(2) cannot fail; read and set back with the group bits cleared.
        unsafe {
            let old = libc::umask(0o022);
            libc::umask(old & !0o070);
        }
    }
    setgid
}

impl Cache {
    /// Opens (creating if needed) the store at `root`. A cache directory
    /// with the setgid bit is shared by its group (docs/GUIDE.md, section
    /// 7): this process then creates what it creates group-writable (see
    /// [`share_with_group`]).
    pub fn open(root: &Path) -> anyhow::Result<Self> {
        share_with_group(root);
        for sub in [
            "objects", "actions", "tmp", "failed", "pins", "roots", "locks",
        ] {
            let d = root.join(sub);
            std::fs::create_dir_all(&d)
                .with_context(|| format!("cannot create cache dir {}", d.display()))?;
        }
        Ok(Cache {
            root: root.to_path_buf(),
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn statcache_path(&self) -> PathBuf {
        self.root.join("statcache")
    }

    pub fn lock_path(&self) -> PathBuf {
        self.root.join("lock")
    }

    pub fn object_path(&self, hash: &ContentHash) -> PathBuf {
        super::hash::object_path(&self.objects_dir(), hash)
    }

    /// `objects/`: the output files by blake3.
    pub fn objects_dir(&self) -> PathBuf {
        self.root.join("objects")
    }

    /// Where the action record of `key` is stored (written only by
    /// [`Cache::write_action`], atomically: a rewrite is a new inode).
    pub fn action_path(&self, key: &ContentHash) -> PathBuf {
        let hex = key.to_hex();
        self.root
            .join("actions")
            .join(&hex[..2])
            .join(format!("{}.json", &hex[2..]))
    }

    /// The lock file an execution of `task` holds while it runs.
    pub fn task_lock_path(&self, task: &TaskId) -> PathBuf {
        self.root
            .join("locks")
            .join(format!("{}.lock", escape_id(task)))
    }

    /// A fresh, empty staging dir for one execution of `task`. One per task,
    /// not per process: executions of a task never overlap (the caller holds
    /// the cache lock or the task lock), and pids are not unique across the
    /// nodes of a cluster.
    pub fn staging_dir(&self, task: &TaskId) -> anyhow::Result<PathBuf> {
        let d = self.root.join("tmp").join(escape_id(task));
        if d.exists() {
            std::fs::remove_dir_all(&d).with_context(|| format!("cannot clear {}", d.display()))?;
        }
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
        Ok(d)
    }

    /// Where the staging dir of the last failed execution of `task` is kept.
    pub fn failed_dir(&self, task: &TaskId) -> PathBuf {
        self.root.join("failed").join(escape_id(task))
    }

    /// Keeps the staging dir of a failed execution for inspection.
    pub fn keep_failed(&self, task: &TaskId, staging: &Path) -> PathBuf {
        let d = self.failed_dir(task);
        let _ = std::fs::remove_dir_all(&d);
        if std::fs::rename(staging, &d).is_err() {
            let _ = std::fs::remove_dir_all(staging);
        }
        d
    }

    /// Removes leftovers of killed runs. Only call while holding the lock.
    /// The staging dir of a task whose lock exists is kept: a cluster job
    /// started by an earlier (killed) driver may still be using it; taking
    /// the lock later breaks it if stale, and the new staging dir replaces it.
    pub fn clear_tmp(&self) -> anyhow::Result<()> {
        let tmp = self.root.join("tmp");
        for e in
            std::fs::read_dir(&tmp).with_context(|| format!("cannot list {}", tmp.display()))?
        {
            let e = e?;
            let task = unescape_id(&e.file_name().to_string_lossy());
            if self.task_lock_path(&task).exists() {
                continue;
            }
            let p = e.path();
            std::fs::remove_dir_all(&p)
                .with_context(|| format!("cannot remove {}", p.display()))?;
        }
        Ok(())
    }

    /// Moves a staged file into the store under `hash` (its content hash,
    /// computed by the caller). If the object exists it is kept.
    pub fn store_object(&self, staged: &Path, hash: &ContentHash) -> anyhow::Result<()> {
        let dst = self.object_path(hash);
        if dst.exists() {
            std::fs::remove_file(staged)
                .with_context(|| format!("cannot remove {}", staged.display()))?;
            return Ok(());
        }
        std::fs::create_dir_all(dst.parent().expect("sharded"))
            .context("cannot create object dir")?;
        // Read-only: objects are hardlinked into out/, where an in-place edit
        // would otherwise corrupt the store.
        std::fs::set_permissions(staged, std::fs::Permissions::from_mode(0o444))
            .with_context(|| format!("cannot chmod {}", staged.display()))?;
        std::fs::rename(staged, &dst)
            .with_context(|| format!("cannot move {} into the cache", staged.display()))
    }

    /// Re-hashes an object; `Ok(false)` if it is missing or corrupt.
    pub fn object_is_intact(&self, hash: &ContentHash) -> bool {
        hash_file(&self.object_path(hash)).is_ok_and(|h| h == *hash)
    }

    /// An object this process may not read (its permission was removed,
    /// or another user's umask kept it private): the error naming it.
    /// Such an object is neither served nor removed as damaged: it may be
    /// whole, and another user's.
    pub fn unreadable_object(&self, hash: &ContentHash) -> Option<anyhow::Error> {
        let p = self.object_path(hash);
        match std::fs::File::open(&p) {
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied => {
                Some(anyhow::Error::new(e).context(format!(
                    "cannot read the cache object {}: restore its read permission \
                     (`chmod a+r`, or the group's) and run again",
                    p.display()
                )))
            }
            _ => None,
        }
    }

    /// Moves a corrupt object out of the way so it is never served again.
    pub fn quarantine(&self, hash: &ContentHash) {
        let p = self.object_path(hash);
        tracing::warn!("removing corrupt cache object {}", p.display());
        let _ = std::fs::remove_file(p);
    }

    pub fn read_action(&self, key: &ContentHash) -> anyhow::Result<Option<ActionRecord>> {
        let p = self.action_path(key);
        match std::fs::read(&p) {
            Ok(bytes) => {
                let rec: ActionRecord = serde_json::from_slice(&bytes)
                    .with_context(|| format!("corrupt action record {}", p.display()))?;
                Ok(Some(rec))
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("cannot read {}", p.display())),
        }
    }

    /// Writes an action record atomically. Call only after all its objects
    /// are stored: its presence is what marks a task complete.
    pub fn write_action(&self, rec: &ActionRecord) -> anyhow::Result<()> {
        let p = self.action_path(&rec.key_hash);
        write_atomic(
            &p,
            &serde_json::to_vec_pretty(rec).expect("record serialises"),
        )
    }

    pub fn remove_action(&self, key: &ContentHash) -> std::io::Result<()> {
        std::fs::remove_file(self.action_path(key))
    }

    /// All action key hashes in the store.
    pub fn list_actions(&self) -> anyhow::Result<Vec<ContentHash>> {
        let mut out = Vec::new();
        for (shard, name) in list_sharded(&self.root.join("actions"))? {
            if let Some(stem) = name.strip_suffix(".json")
                && let Some(h) = ContentHash::from_hex(&format!("{shard}{stem}"))
            {
                out.push(h);
            }
        }
        out.sort();
        Ok(out)
    }

    /// All objects: (name as hash, path). Names that are not hashes are reported as `None`.
    pub fn list_objects(&self) -> anyhow::Result<Vec<(Option<ContentHash>, PathBuf)>> {
        let dir = self.root.join("objects");
        let mut out: Vec<(Option<ContentHash>, PathBuf)> = list_sharded(&dir)?
            .into_iter()
            .map(|(shard, name)| {
                (
                    ContentHash::from_hex(&format!("{shard}{name}")),
                    dir.join(&shard).join(&name),
                )
            })
            .collect();
        out.sort_by(|a, b| a.1.cmp(&b.1));
        Ok(out)
    }

    /// Registers an out tree as a gc root.
    pub fn add_root(&self, out: &Path) -> anyhow::Result<()> {
        let abs = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
        let text = abs.to_string_lossy().into_owned();
        let p = self
            .root
            .join("roots")
            .join(ContentHash::of_bytes(text.as_bytes()).short());
        if !p.exists() {
            write_atomic(&p, text.as_bytes())?;
        }
        Ok(())
    }

    /// Registered out trees that still exist.
    pub fn roots(&self) -> anyhow::Result<Vec<PathBuf>> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(self.root.join("roots"))? {
            let text = std::fs::read_to_string(e?.path())?;
            let p = PathBuf::from(text.trim_end());
            if p.exists() {
                out.push(p);
            }
        }
        out.sort();
        Ok(out)
    }

    /// Saves the key hashes of a run under a pin name (kept by gc).
    pub fn pin(&self, name: &str, keys: &BTreeMap<TaskId, ContentHash>) -> anyhow::Result<()> {
        if name.is_empty() || name.contains('/') {
            anyhow::bail!("pin name `{name}` must be non-empty and contain no `/`");
        }
        write_atomic(
            &self.root.join("pins").join(format!("{name}.json")),
            &serde_json::to_vec_pretty(keys)?,
        )
    }

    pub fn pinned_keys(&self) -> anyhow::Result<Vec<ContentHash>> {
        let mut out = Vec::new();
        for e in std::fs::read_dir(self.root.join("pins"))? {
            let p = e?.path();
            let keys: BTreeMap<TaskId, ContentHash> =
                serde_json::from_slice(&std::fs::read(&p)?)
                    .with_context(|| format!("corrupt pin file {}", p.display()))?;
            out.extend(keys.into_values());
        }
        Ok(out)
    }
}

/// `(shard dir name, file name)` of every file two levels below `dir`.
fn list_sharded(dir: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let mut out = Vec::new();
    for shard in std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let shard = shard?;
        if !shard.file_type()?.is_dir() {
            continue;
        }
        let s = shard.file_name().to_string_lossy().into_owned();
        for f in std::fs::read_dir(shard.path())? {
            out.push((s.clone(), f?.file_name().to_string_lossy().into_owned()));
        }
    }
    Ok(out)
}

/// A task id as one path component: `/` -> `+s`, `+` -> `+p`.
///
/// No `%`: staging paths end up in tools' printf-style patterns (ffmpeg's
/// `%06d.png`), where a `%2F` in a directory name is read as a conversion.
pub fn escape_id(id: &TaskId) -> String {
    id.as_str().replace('+', "+p").replace('/', "+s")
}

pub fn unescape_id(s: &str) -> TaskId {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        match (c, c == '+') {
            (_, true) => match chars.next() {
                Some('s') => out.push('/'),
                Some('p') => out.push('+'),
                Some(other) => {
                    out.push('+');
                    out.push(other);
                }
                None => out.push('+'),
            },
            (c, false) => out.push(c),
        }
    }
    TaskId(out)
}

/// The engine's atomic write: [`crate::util::write_atomic`] (temp name
/// `.NAME.tmp.HOST.PID`, renamed into place, so a reader never sees a
/// half-written file) after creating the parent dir, with the path in the
/// error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("cannot create {}", parent.display()))?;
    }
    crate::util::write_atomic(path, bytes)
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_escape_reversibly() {
        for raw in ["a/b%2Fc", "a+s/b++", "frames/dataset_1/keyframe_1", "+"] {
            let id = TaskId(raw.into());
            assert_eq!(unescape_id(&escape_id(&id)), id);
            assert!(!escape_id(&id).contains('/'));
            assert_eq!(escape_id(&id).contains('%'), raw.contains('%'));
        }
    }

    #[test]
    fn stored_objects_are_found_and_checked() {
        let dir = tempfile::tempdir().unwrap();
        let cache = Cache::open(dir.path()).unwrap();
        let staged = dir.path().join("x");
        std::fs::write(&staged, b"hello").unwrap();
        let h = ContentHash::of_bytes(b"hello");
        cache.store_object(&staged, &h).unwrap();
        assert!(cache.object_is_intact(&h));
        assert_eq!(cache.list_objects().unwrap()[0].0, Some(h));
        let p = cache.object_path(&h);
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        std::fs::write(&p, b"hellp").unwrap();
        assert!(!cache.object_is_intact(&h));
    }
}
