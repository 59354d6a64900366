//! Content hashing: the [`ContentHash`] type (blake3), file hashing (chunked
//! reads, rayon within a chunk, for big files) and the [`StatCache`] that keeps a no-op run from
//! re-reading unchanged files.
//!
//! The stat cache maps an absolute path to (size, mtime in ns, inode, blake3),
//! as git's index and redo/buck do: if all three stat fields match, the file
//! is assumed unchanged. A content change that restores size and ns mtime on
//! the same inode goes unnoticed; `scaredc verify` re-hashes the cache
//! objects without the stat cache.

use std::collections::HashMap;
use std::fmt;
use std::io::{BufRead, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A blake3 digest. Serialised as 64 lowercase hex digits.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ContentHash([u8; 32]);

impl ContentHash {
    pub fn of_bytes(bytes: &[u8]) -> Self {
        ContentHash(*blake3::hash(bytes).as_bytes())
    }

    pub fn to_hex(&self) -> String {
        blake3::Hash::from_bytes(self.0).to_hex().to_string()
    }

    pub fn from_hex(s: &str) -> Option<Self> {
        blake3::Hash::from_hex(s)
            .ok()
            .map(|h| ContentHash(*h.as_bytes()))
    }

    /// The first 12 hex digits, for humans.
    pub fn short(&self) -> String {
        self.to_hex()[..12].to_string()
    }
}

impl fmt::Display for ContentHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_hex())
    }
}

impl fmt::Debug for ContentHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ContentHash({})", self.short())
    }
}

impl Serialize for ContentHash {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&self.to_hex())
    }
}

impl<'de> Deserialize<'de> for ContentHash {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        ContentHash::from_hex(&s)
            .ok_or_else(|| serde::de::Error::custom(format!("not a blake3 hex digest: {s}")))
    }
}

/// Hashes a file's content (in bounded memory: [`crate::util::blake3_file`]).
pub fn hash_file(path: &Path) -> std::io::Result<ContentHash> {
    Ok(ContentHash(*crate::util::blake3_file(path)?.as_bytes()))
}

#[derive(Clone, Copy, PartialEq, Eq)]
struct Stamp {
    size: u64,
    mtime_ns: i64,
    ino: u64,
}

impl Stamp {
    fn of(meta: &std::fs::Metadata) -> Self {
        Stamp {
            size: meta.size(),
            mtime_ns: meta.mtime() * 1_000_000_000 + meta.mtime_nsec(),
            ino: meta.ino(),
        }
    }
}

/// Persistent (path, size, mtime, inode) -> blake3 map. Safe to share
/// between threads: lookups read the loaded map, new entries go to a
/// mutex-guarded map merged on [`StatCache::save`].
pub struct StatCache {
    file: PathBuf,
    known: HashMap<PathBuf, (Stamp, ContentHash)>,
    fresh: Mutex<HashMap<PathBuf, (Stamp, ContentHash)>>,
    pruned: bool,
}

const HEADER: &str = "scaredc-statcache 1";

impl StatCache {
    /// Loads the cache from `file`; a missing or unreadable file is an empty cache.
    pub fn load(file: &Path) -> Self {
        let mut known = HashMap::new();
        if let Ok(f) = std::fs::File::open(file) {
            let mut lines = std::io::BufReader::with_capacity(1 << 20, f).lines();
            if lines.next().and_then(Result::ok).as_deref() == Some(HEADER) {
                for line in lines.map_while(Result::ok) {
                    if let Some((path, entry)) = parse_line(&line) {
                        known.insert(path, entry);
                    }
                }
            } else {
                tracing::debug!(
                    "ignoring stat cache {} with an unknown header",
                    file.display()
                );
            }
        }
        StatCache {
            file: file.to_path_buf(),
            known,
            fresh: Mutex::new(HashMap::new()),
            pruned: false,
        }
    }

    /// The content hash of `path`, re-reading the file only if its stat changed.
    pub fn hash(&self, path: &Path) -> std::io::Result<ContentHash> {
        let meta = std::fs::metadata(path)?;
        if !meta.is_file() {
            return Err(std::io::Error::other(format!(
                "{} is not a regular file",
                path.display()
            )));
        }
        let stamp = Stamp::of(&meta);
        if let Some(&(s, h)) = self.known.get(path)
            && s == stamp
        {
            return Ok(h);
        }
        if let Some(&(s, h)) = self.fresh.lock().expect("stat cache poisoned").get(path)
            && s == stamp
        {
            return Ok(h);
        }
        let h = hash_file(path)?;
        self.fresh
            .lock()
            .expect("stat cache poisoned")
            .insert(path.to_path_buf(), (stamp, h));
        Ok(h)
    }

    /// Records a hash the caller already knows (a file it just linked from a
    /// verified object), so the next run need not read it.
    pub fn record(&self, path: &Path, hash: ContentHash) -> std::io::Result<()> {
        let stamp = Stamp::of(&std::fs::metadata(path)?);
        self.fresh
            .lock()
            .expect("stat cache poisoned")
            .insert(path.to_path_buf(), (stamp, hash));
        Ok(())
    }

    /// Writes the cache if anything new was learnt (temp file + rename).
    pub fn save(&self) -> std::io::Result<()> {
        let fresh = self.fresh.lock().expect("stat cache poisoned");
        if fresh.is_empty() && !self.pruned {
            return Ok(());
        }
        let mut all: Vec<(&PathBuf, &(Stamp, ContentHash))> = self
            .known
            .iter()
            .filter(|(p, _)| !fresh.contains_key(*p))
            .chain(fresh.iter())
            .collect();
        all.sort_by(|a, b| a.0.cmp(b.0));
        crate::util::write_atomic_with(
            &self.file,
            |w| {
                writeln!(w, "{HEADER}")?;
                for (path, (s, h)) in all {
                    // Paths with a newline cannot be stored in this line format;
                    // they are simply re-hashed next time.
                    let Some(p) = path.to_str().filter(|p| !p.contains('\n')) else {
                        continue;
                    };
                    writeln!(w, "{h}\t{}\t{}\t{}\t{p}", s.size, s.mtime_ns, s.ino)?;
                }
                Ok(())
            },
            |e| e,
        )
    }

    /// Drops entries whose file no longer exists (for `gc`).
    pub fn prune_missing(&mut self) {
        self.known.retain(|p, _| p.exists());
        self.pruned = true;
    }
}

fn parse_line(line: &str) -> Option<(PathBuf, (Stamp, ContentHash))> {
    let mut it = line.splitn(5, '\t');
    let hash = ContentHash::from_hex(it.next()?)?;
    let size = it.next()?.parse().ok()?;
    let mtime_ns = it.next()?.parse().ok()?;
    let ino = it.next()?.parse().ok()?;
    let path = PathBuf::from(it.next()?);
    Some((
        path,
        (
            Stamp {
                size,
                mtime_ns,
                ino,
            },
            hash,
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trips() {
        let h = ContentHash::of_bytes(b"abc");
        assert_eq!(ContentHash::from_hex(&h.to_hex()), Some(h));
        assert_eq!(
            serde_json::to_string(&h).unwrap(),
            format!("\"{}\"", h.to_hex())
        );
    }

    #[test]
    fn big_files_hash_like_small_ones() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("big");
        // Two full chunks and a partial one.
        let data: Vec<u8> = (0..(2 * crate::util::HASH_CHUNK + 17))
            .map(|i| (i % 251) as u8)
            .collect();
        std::fs::write(&p, &data).unwrap();
        assert_eq!(hash_file(&p).unwrap(), ContentHash::of_bytes(&data));
    }

    #[test]
    fn stat_cache_persists_and_notices_changes() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a\tb.txt");
        std::fs::write(&f, b"one").unwrap();
        let cache_file = dir.path().join("statcache");
        let c = StatCache::load(&cache_file);
        assert_eq!(c.hash(&f).unwrap(), ContentHash::of_bytes(b"one"));
        c.save().unwrap();
        let c = StatCache::load(&cache_file);
        assert_eq!(
            c.known.len(),
            1,
            "entry with a tab in its path survives the round trip"
        );
        std::fs::write(&f, b"two!").unwrap();
        assert_eq!(c.hash(&f).unwrap(), ContentHash::of_bytes(b"two!"));
    }

    /// A stat cache in `dir` that knows `f` (holding `content`), saved and
    /// loaded again (so lookups go through the persisted entries), and
    /// `f`'s mtime at that point.
    fn primed(dir: &Path, f: &Path, content: &[u8]) -> (StatCache, std::time::SystemTime) {
        std::fs::write(f, content).unwrap();
        let cache_file = dir.join("statcache");
        let c = StatCache::load(&cache_file);
        assert_eq!(c.hash(f).unwrap(), ContentHash::of_bytes(content));
        c.save().unwrap();
        let mtime = std::fs::metadata(f).unwrap().modified().unwrap();
        (StatCache::load(&cache_file), mtime)
    }

    fn set_mtime(f: &Path, t: std::time::SystemTime) {
        let file = std::fs::File::options().write(true).open(f).unwrap();
        file.set_modified(t).unwrap();
    }

    #[test]
    fn stat_cache_serves_an_unchanged_stamp_without_reading() {
        // The documented blind spot, and the proof the cache is consulted:
        // same size, mtime and inode, other bytes: the old hash is served.
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.txt");
        let (c, mtime) = primed(dir.path(), &f, b"one");
        std::fs::write(&f, b"two").unwrap();
        set_mtime(&f, mtime);
        assert_eq!(c.hash(&f).unwrap(), ContentHash::of_bytes(b"one"));
    }

    #[test]
    fn stat_cache_notices_an_mtime_change_with_the_same_size() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.txt");
        let (c, mtime) = primed(dir.path(), &f, b"one");
        let ino = std::fs::metadata(&f).unwrap().ino();
        std::fs::write(&f, b"two").unwrap();
        set_mtime(&f, mtime + std::time::Duration::from_nanos(1));
        assert_eq!(std::fs::metadata(&f).unwrap().ino(), ino, "same inode");
        assert_eq!(c.hash(&f).unwrap(), ContentHash::of_bytes(b"two"));
    }

    #[test]
    fn stat_cache_notices_a_replaced_file_with_the_same_size_and_mtime() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("a.txt");
        let (c, mtime) = primed(dir.path(), &f, b"one");
        let ino = std::fs::metadata(&f).unwrap().ino();
        // A new file renamed over the old one (what editors and `cp` + `mv` do).
        let new = dir.path().join("new.txt");
        std::fs::write(&new, b"two").unwrap();
        set_mtime(&new, mtime);
        std::fs::rename(&new, &f).unwrap();
        let meta = std::fs::metadata(&f).unwrap();
        assert_ne!(meta.ino(), ino, "another inode");
        assert_eq!(meta.modified().unwrap(), mtime, "same mtime");
        assert_eq!(c.hash(&f).unwrap(), ContentHash::of_bytes(b"two"));
    }
}
