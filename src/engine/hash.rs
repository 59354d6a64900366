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
/// mutex-guarded map written on [`StatCache::save`].
///
/// On disk: the file (`cache/statcache`) plus segments beside it
/// (`statcache.d/NNNNNNNN`), each a file of the same format holding what
/// one save learnt; later segments override earlier lines. A save writes
/// only the entries it has not written yet and that differ from what was
/// loaded, as a new segment (nothing at all when nothing changed), so a
/// run that executes one task does not rewrite the whole map (7.4 MB for
/// 25,000 outputs). When the segments exceed a quarter of the file's lines
/// or [`MAX_SEGMENTS`] files, or after [`StatCache::prune_missing`], a save
/// writes the file whole and removes them. Every write is a temp file
/// renamed into place; a crash between writing the file and removing the
/// segments leaves older lines that override newer ones, which costs a
/// re-hash, never a wrong hash: every entry is checked against the file's
/// current stamp.
pub struct StatCache {
    file: PathBuf,
    known: HashMap<PathBuf, (Stamp, ContentHash)>,
    fresh: Mutex<Fresh>,
    pruned: bool,
}

type Entries = HashMap<PathBuf, (Stamp, ContentHash)>;

/// What this process learnt, and the on-disk state its saves maintain.
#[derive(Default)]
struct Fresh {
    /// Learnt, not yet written.
    unsaved: Entries,
    /// Learnt and written (in a segment or the file).
    saved: Entries,
    /// Segment files on disk, oldest first.
    segments: Vec<PathBuf>,
    /// Lines in them.
    segment_lines: usize,
    /// Lines in the file when it was loaded or last written whole.
    file_lines: usize,
    /// The pruned map has been written whole.
    pruned_saved: bool,
}

const HEADER: &str = "scaredc-statcache 1";
/// Segments kept before a save writes the file whole.
const MAX_SEGMENTS: usize = 16;

/// Adds the entries of one stat-cache file to `into`; returns how many
/// lines it held. A file with another header is ignored.
fn load_file(file: &Path, into: &mut Entries) -> usize {
    let Ok(f) = std::fs::File::open(file) else {
        return 0;
    };
    let mut lines = std::io::BufReader::with_capacity(1 << 20, f).lines();
    if lines.next().and_then(Result::ok).as_deref() != Some(HEADER) {
        tracing::debug!(
            "ignoring stat cache {} with an unknown header",
            file.display()
        );
        return 0;
    }
    let mut n = 0;
    for line in lines.map_while(Result::ok) {
        if let Some((path, entry)) = parse_line(&line) {
            into.insert(path, entry);
            n += 1;
        }
    }
    n
}

/// Writes `entries`, sorted by path, as a stat-cache file (temp + rename).
fn write_file<'a>(
    file: &Path,
    entries: impl Iterator<Item = (&'a PathBuf, &'a (Stamp, ContentHash))>,
) -> std::io::Result<usize> {
    let mut all: Vec<_> = entries.collect();
    all.sort_by(|a, b| a.0.cmp(b.0));
    let n = all.len();
    crate::util::write_atomic_with(
        file,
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
    )?;
    Ok(n)
}

impl StatCache {
    /// Loads the cache from `file` and its segments; a missing or
    /// unreadable file is an empty cache.
    pub fn load(file: &Path) -> Self {
        let mut known = HashMap::new();
        let file_lines = load_file(file, &mut known);
        let mut segments: Vec<PathBuf> = std::fs::read_dir(segment_dir(file))
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        segments.retain(|p| segment_index(p).is_some());
        segments.sort();
        let segment_lines = segments.iter().map(|s| load_file(s, &mut known)).sum();
        StatCache {
            file: file.to_path_buf(),
            known,
            fresh: Mutex::new(Fresh {
                segments,
                segment_lines,
                file_lines,
                ..Fresh::default()
            }),
            pruned: false,
        }
    }

    /// The newest entry for `path`: learnt by this process, else loaded.
    fn lookup(&self, path: &Path) -> Option<(Stamp, ContentHash)> {
        let f = self.fresh.lock().expect("stat cache poisoned");
        let fresh = f.unsaved.get(path).or_else(|| f.saved.get(path)).copied();
        fresh.or_else(|| self.known.get(path).copied())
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
        // The loaded map first, without the lock: a no-op run finds
        // everything there.
        if let Some(&(s, h)) = self.known.get(path)
            && s == stamp
        {
            return Ok(h);
        }
        if let Some((s, h)) = self.lookup(path)
            && s == stamp
        {
            return Ok(h);
        }
        let h = hash_file(path)?;
        self.insert(path, stamp, h);
        Ok(h)
    }

    fn insert(&self, path: &Path, stamp: Stamp, hash: ContentHash) {
        self.fresh
            .lock()
            .expect("stat cache poisoned")
            .unsaved
            .insert(path.to_path_buf(), (stamp, hash));
    }

    /// Records a hash the caller already knows (a file it just linked from a
    /// verified object), so the next run need not read it.
    pub fn record(&self, path: &Path, hash: ContentHash) -> std::io::Result<()> {
        let stamp = Stamp::of(&std::fs::metadata(path)?);
        if self.lookup(path) != Some((stamp, hash)) {
            self.insert(path, stamp, hash);
        }
        Ok(())
    }

    /// Writes what was learnt since the last save: nothing if nothing
    /// changed, else a new segment, or the whole file (see [`StatCache`]).
    pub fn save(&self) -> std::io::Result<()> {
        let mut f = self.fresh.lock().expect("stat cache poisoned");
        let fresh = &mut *f;
        let new: Entries = fresh
            .unsaved
            .drain()
            .filter(|(p, e)| {
                let current = fresh.saved.get(p).or_else(|| self.known.get(p));
                current != Some(e)
            })
            .collect();
        let prune = self.pruned && !fresh.pruned_saved;
        if new.is_empty() && !prune {
            return Ok(());
        }
        let whole = prune
            || fresh.segments.len() >= MAX_SEGMENTS
            || fresh.segment_lines + new.len() > fresh.file_lines / 4;
        if whole {
            // Loaded entries overridden by this process's, then the new ones.
            let all = self
                .known
                .iter()
                .filter(|(p, _)| !fresh.saved.contains_key(*p) && !new.contains_key(*p))
                .chain(fresh.saved.iter().filter(|(p, _)| !new.contains_key(*p)))
                .chain(new.iter());
            fresh.file_lines = write_file(&self.file, all)?;
            for s in fresh.segments.drain(..) {
                std::fs::remove_file(&s)?;
            }
            fresh.segment_lines = 0;
            fresh.pruned_saved = self.pruned;
        } else {
            let next = fresh
                .segments
                .last()
                .and_then(|p| segment_index(p))
                .map_or(0, |i| i + 1);
            let dir = segment_dir(&self.file);
            std::fs::create_dir_all(&dir)?;
            let seg = dir.join(format!("{next:08}"));
            fresh.segment_lines += write_file(&seg, new.iter())?;
            fresh.segments.push(seg);
        }
        fresh.saved.extend(new);
        Ok(())
    }

    /// Drops entries whose file no longer exists (for `gc`); the next save
    /// writes the file whole.
    pub fn prune_missing(&mut self) {
        self.known.retain(|p, _| p.exists());
        let f = self.fresh.get_mut().expect("stat cache poisoned");
        f.saved.retain(|p, _| p.exists());
        f.unsaved.retain(|p, _| p.exists());
        self.pruned = true;
    }
}

/// Where the segments of stat-cache file `file` live (`FILE.d/`).
fn segment_dir(file: &Path) -> PathBuf {
    let mut name = file.as_os_str().to_owned();
    name.push(".d");
    PathBuf::from(name)
}

/// The index of a segment file (its name, 8 digits); `None` for other files
/// (a temp file of a crashed write).
fn segment_index(p: &Path) -> Option<u64> {
    let name = p.file_name()?.to_str()?;
    if name.len() == 8 && name.bytes().all(|b| b.is_ascii_digit()) {
        name.parse().ok()
    } else {
        None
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

    fn mtime_of(p: &Path) -> std::time::SystemTime {
        std::fs::metadata(p).unwrap().modified().unwrap()
    }

    /// A saved stat cache over 100 files of `dir`, loaded again.
    fn hundred(dir: &Path) -> (PathBuf, Vec<PathBuf>) {
        let cache_file = dir.join("statcache");
        let files: Vec<PathBuf> = (0..100).map(|i| dir.join(format!("f{i}"))).collect();
        let c = StatCache::load(&cache_file);
        for (i, f) in files.iter().enumerate() {
            std::fs::write(f, format!("{i}")).unwrap();
            c.hash(f).unwrap();
        }
        c.save().unwrap();
        (cache_file, files)
    }

    #[test]
    fn a_save_with_nothing_new_writes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (cache_file, files) = hundred(dir.path());
        let before = mtime_of(&cache_file);
        let c = StatCache::load(&cache_file);
        for f in &files {
            c.hash(f).unwrap();
            // A file linked again from the same object: same stamp, same hash.
            c.record(
                f,
                ContentHash::of_bytes(std::fs::read(f).unwrap().as_slice()),
            )
            .unwrap();
        }
        c.save().unwrap();
        assert_eq!(mtime_of(&cache_file), before);
        assert!(!segment_dir(&cache_file).exists());
    }

    #[test]
    fn a_save_writes_only_what_changed_as_a_segment_until_they_pile_up() {
        let dir = tempfile::tempdir().unwrap();
        let (cache_file, files) = hundred(dir.path());
        let before = mtime_of(&cache_file);
        for round in 0..MAX_SEGMENTS {
            let c = StatCache::load(&cache_file);
            std::fs::write(&files[round], format!("changed {round}")).unwrap();
            c.hash(&files[round]).unwrap();
            c.save().unwrap();
            // Saved twice in a run (as `run` does): the second writes nothing.
            c.save().unwrap();
            let segs = std::fs::read_dir(segment_dir(&cache_file)).unwrap().count();
            assert_eq!(segs, round + 1);
            assert_eq!(mtime_of(&cache_file), before, "the file is not rewritten");
        }
        // The segments hold the newest hashes.
        let c = StatCache::load(&cache_file);
        let want = ContentHash::of_bytes(format!("changed {}", MAX_SEGMENTS - 1).as_bytes());
        assert_eq!(c.known[&files[MAX_SEGMENTS - 1]].1, want);
        // One more: the segments are merged into the file and removed.
        std::fs::write(&files[99], b"last").unwrap();
        c.hash(&files[99]).unwrap();
        c.save().unwrap();
        assert_ne!(mtime_of(&cache_file), before);
        assert_eq!(
            std::fs::read_dir(segment_dir(&cache_file)).unwrap().count(),
            0
        );
        let c = StatCache::load(&cache_file);
        assert_eq!(c.known.len(), 100);
        assert_eq!(c.known[&files[MAX_SEGMENTS - 1]].1, want);
        assert_eq!(c.known[&files[99]].1, ContentHash::of_bytes(b"last"));
    }

    #[test]
    fn prune_writes_the_file_whole_without_the_missing() {
        let dir = tempfile::tempdir().unwrap();
        let (cache_file, files) = hundred(dir.path());
        let c = StatCache::load(&cache_file);
        std::fs::write(&files[0], b"new").unwrap();
        c.hash(&files[0]).unwrap();
        c.save().unwrap();
        assert_eq!(
            std::fs::read_dir(segment_dir(&cache_file)).unwrap().count(),
            1
        );
        std::fs::remove_file(&files[1]).unwrap();
        let mut c = StatCache::load(&cache_file);
        c.prune_missing();
        c.save().unwrap();
        assert_eq!(
            std::fs::read_dir(segment_dir(&cache_file)).unwrap().count(),
            0
        );
        let c = StatCache::load(&cache_file);
        assert_eq!(c.known.len(), 99);
        assert_eq!(c.known[&files[0]].1, ContentHash::of_bytes(b"new"));
    }
}
