//! The stat cache: an absolute path -> (size, mtime in ns, inode, blake3),
//! as git's index and redo/buck keep it: if all three stat fields match,
//! the file is assumed unchanged. A content change that restores size and
//! ns mtime on the same inode goes unnoticed; `scaredc verify` re-hashes the
//! cache objects without the stat cache.
//!
//! On disk: the file (`cache/statcache`, one line per path, sorted by its
//! bytes) plus segments beside it (`statcache.d/NNNNNNNN`), files of the
//! same format that each hold what one save learnt; later segments override
//! earlier lines. A save writes only the entries it has not written yet and
//! that differ from what was loaded, as a new segment, and nothing at all
//! when nothing changed: a run that executes one task no longer rewrites
//! the whole map (7.4 MB for 25,000 inputs and outputs). When the segments
//! exceed a quarter of the file's lines or [`MAX_SEGMENTS`] files, or after
//! [`StatCache::prune_missing`], a save writes the file whole and removes
//! them. Every write is a temp file renamed into place; a crash between
//! writing the file and removing the segments leaves older lines that
//! override newer ones, which costs a re-hash, never a wrong hash: every
//! entry is checked against the file's current stamp.
//!
//! Loading is on every command's path (a no-op `run` included), so the
//! file is read in one piece and its lines point into that text, sorted by
//! path: no allocation per entry, and a line's fields are parsed when it is
//! looked up (on the threads that stat the files), not at load. Lookups come in path order (sorted
//! inputs, manifests), so each first tries the line after the previous
//! one found on its thread before a binary search: one comparison, in
//! memory just read, instead of a search over the whole map (by path or by
//! hash: measured, a hash order costs a cache miss per step).

use std::collections::HashMap;
use std::ffi::OsStr;
use std::io::Write;
use std::os::unix::ffi::OsStrExt;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use super::{ContentHash, hash_file};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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

type Entry = (Stamp, ContentHash);
type Entries = HashMap<PathBuf, Entry>;

const HEADER: &str = "scaredc-statcache 1";
/// Segments kept before a save writes the file whole.
const MAX_SEGMENTS: usize = 16;

/// One line of the loaded file, as offsets into the file's text: where it
/// starts, where its path starts, the path's length.
#[derive(Clone, Copy)]
struct Line {
    line: u32,
    path: u32,
    len: u32,
}

thread_local! {
    /// The index of the line this thread found last (a hint: checked
    /// before it is used, so a stale one, or one of another cache, only
    /// costs the search it would have saved).
    static LAST: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

/// What was loaded from disk: the file's lines (sorted by path bytes,
/// pointing into its text) and the segments' entries, which override them.
#[derive(Default)]
struct Loaded {
    text: Vec<u8>,
    lines: Vec<Line>,
    overrides: Entries,
}

impl Loaded {
    fn path_of(&self, l: &Line) -> &[u8] {
        &self.text[l.path as usize..(l.path + l.len) as usize]
    }

    /// The line's entry; `None` if its fields do not parse.
    fn entry_of(&self, l: &Line) -> Option<Entry> {
        parse_fields(&self.text[l.line as usize..l.path as usize])
    }

    fn get(&self, path: &Path) -> Option<Entry> {
        if let Some(e) = self.overrides.get(path) {
            return Some(*e);
        }
        let want = path.as_os_str().as_bytes();
        let last = LAST.get();
        for i in [last + 1, last] {
            if let Some(l) = self.lines.get(i)
                && self.path_of(l) == want
            {
                LAST.set(i);
                return self.entry_of(l);
            }
        }
        let i = self
            .lines
            .binary_search_by(|l| self.path_of(l).cmp(want))
            .ok()?;
        LAST.set(i);
        self.entry_of(&self.lines[i])
    }

    #[cfg(test)]
    fn len(&self) -> usize {
        self.lines.len() + self.overrides.len()
    }

    /// Every entry, the segments' over the file's.
    fn iter(&self) -> impl Iterator<Item = (&Path, Entry)> {
        let base = self.lines.iter().filter_map(|l| {
            let p = Path::new(OsStr::from_bytes(self.path_of(l)));
            Some((p, self.entry_of(l)?))
        });
        base.filter(|(p, _)| !self.overrides.contains_key(*p))
            .chain(self.overrides.iter().map(|(p, e)| (p.as_path(), *e)))
    }
}

/// The offset of the path in a line `blake3 \t size \t mtime_ns \t ino
/// \t path` (the path may hold tabs); `None` if it has fewer fields.
fn path_offset(line: &[u8]) -> Option<usize> {
    let mut fields = line.splitn(5, |b| *b == b'\t');
    let path = fields.nth(4)?;
    Some(line.len() - path.len())
}

/// The entry of a line's fields before its path (`blake3 \t size \t
/// mtime_ns \t ino \t`).
fn parse_fields(fields: &[u8]) -> Option<Entry> {
    let mut f = fields.split(|b| *b == b'\t');
    let hash = ContentHash::from_hex(std::str::from_utf8(f.next()?).ok()?)?;
    let size = std::str::from_utf8(f.next()?).ok()?.parse().ok()?;
    let mtime_ns = std::str::from_utf8(f.next()?).ok()?.parse().ok()?;
    let ino = std::str::from_utf8(f.next()?).ok()?.parse().ok()?;
    Some((
        Stamp {
            size,
            mtime_ns,
            ino,
        },
        hash,
    ))
}

/// Parses one line: its entry and the path's offset in it.
fn parse_line(line: &[u8]) -> Option<(Entry, usize)> {
    let offset = path_offset(line)?;
    Some((parse_fields(&line[..offset])?, offset))
}

/// The lines of a stat-cache file's text after its header; `None` if the
/// header is not this format's.
fn body(text: &[u8]) -> Option<(usize, &[u8])> {
    let rest = text.strip_prefix(HEADER.as_bytes())?.strip_prefix(b"\n")?;
    Some((HEADER.len() + 1, rest))
}

/// Loads the file into sorted lines (the last line of a path wins).
fn load_file(file: &Path) -> Loaded {
    let text = std::fs::read(file).unwrap_or_default();
    let mut lines = Vec::new();
    if let Some((mut at, rest)) = body(&text) {
        // Offsets are u32: past 4 GB the lines are dropped (re-hashed).
        for line in rest.split(|b| *b == b'\n') {
            let start = at;
            at += line.len() + 1;
            let Some(offset) = path_offset(line) else {
                continue;
            };
            let (Ok(line_start), Ok(path), Ok(len)) = (
                u32::try_from(start),
                u32::try_from(start + offset),
                u32::try_from(line.len() - offset),
            ) else {
                break;
            };
            lines.push(Line {
                line: line_start,
                path,
                len,
            });
        }
    } else if !text.is_empty() {
        tracing::debug!(
            "ignoring stat cache {} with an unknown header",
            file.display()
        );
    }
    let mut loaded = Loaded {
        text,
        lines,
        overrides: HashMap::new(),
    };
    let sorted = loaded
        .lines
        .windows(2)
        .all(|w| loaded.path_of(&w[0]) < loaded.path_of(&w[1]));
    if !sorted {
        // A file of an older scaredc (sorted by path components), or
        // edited. Stable: equal paths stay in file order, and the last one
        // is kept (copied over the first, which dedup retains).
        let mut lines = std::mem::take(&mut loaded.lines);
        lines.sort_by(|a, b| loaded.path_of(a).cmp(loaded.path_of(b)));
        lines.dedup_by(|later, first| {
            let same = loaded.path_of(later) == loaded.path_of(first);
            if same {
                *first = *later;
            }
            same
        });
        loaded.lines = lines;
    }
    loaded
}

/// The entries of a (small) segment file; its line count.
fn load_segment(file: &Path, into: &mut Entries) -> usize {
    let text = std::fs::read(file).unwrap_or_default();
    let Some((_, rest)) = body(&text) else {
        return 0;
    };
    let mut n = 0;
    for line in rest.split(|b| *b == b'\n') {
        if let Some((entry, offset)) = parse_line(line) {
            into.insert(PathBuf::from(OsStr::from_bytes(&line[offset..])), entry);
            n += 1;
        }
    }
    n
}

/// Writes `entries`, sorted by path bytes, as a stat-cache file (temp +
/// rename); returns how many lines it wrote.
fn write_file<'a>(
    file: &Path,
    entries: impl Iterator<Item = (&'a Path, Entry)>,
) -> std::io::Result<usize> {
    let mut all: Vec<_> = entries.collect();
    all.sort_by(|a, b| a.0.as_os_str().as_bytes().cmp(b.0.as_os_str().as_bytes()));
    let mut n = 0;
    crate::util::write_atomic_with(
        file,
        |w| {
            writeln!(w, "{HEADER}")?;
            for (path, (s, h)) in all {
                // Paths with a newline cannot be stored in this line format;
                // they are simply re-hashed next time.
                let p = path.as_os_str().as_bytes();
                if p.contains(&b'\n') {
                    continue;
                }
                write!(w, "{h}\t{}\t{}\t{}\t", s.size, s.mtime_ns, s.ino)?;
                w.write_all(p)?;
                w.write_all(b"\n")?;
                n += 1;
            }
            Ok(())
        },
        |e| e,
    )?;
    Ok(n)
}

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

/// Persistent (path, size, mtime, inode) -> blake3 map (see the module
/// doc). Safe to share between threads: lookups read the loaded map, new
/// entries go to a mutex-guarded map written on [`StatCache::save`].
pub struct StatCache {
    file: PathBuf,
    known: Loaded,
    fresh: Mutex<Fresh>,
    pruned: bool,
}

impl StatCache {
    /// Loads the cache from `file` and its segments; a missing or
    /// unreadable file is an empty cache.
    pub fn load(file: &Path) -> Self {
        let mut known = load_file(file);
        let file_lines = known.lines.len();
        let mut segments: Vec<PathBuf> = std::fs::read_dir(segment_dir(file))
            .map(|rd| rd.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        segments.retain(|p| segment_index(p).is_some());
        segments.sort();
        let segment_lines = segments
            .iter()
            .map(|s| load_segment(s, &mut known.overrides))
            .sum();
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
    fn lookup(&self, path: &Path) -> Option<Entry> {
        let f = self.fresh.lock().expect("stat cache poisoned");
        let fresh = f.unsaved.get(path).or_else(|| f.saved.get(path)).copied();
        fresh.or_else(|| self.known.get(path))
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
        if let Some((s, h)) = self.known.get(path)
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
    /// changed, else a new segment, or the whole file (see the module doc).
    pub fn save(&self) -> std::io::Result<()> {
        let mut f = self.fresh.lock().expect("stat cache poisoned");
        let fresh = &mut *f;
        let new: Entries = fresh
            .unsaved
            .drain()
            .filter(|(p, e)| {
                let current = fresh.saved.get(p).copied().or_else(|| self.known.get(p));
                current != Some(*e)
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
            // Loaded entries not overridden since, this process's saved
            // ones not overridden by the new, the new.
            let newer = |p: &Path| fresh.saved.contains_key(p) || new.contains_key(p);
            let all = self
                .known
                .iter()
                .filter(|(p, _)| !newer(p))
                .chain(
                    fresh
                        .saved
                        .iter()
                        .filter(|(p, _)| !new.contains_key(*p))
                        .map(|(p, e)| (p.as_path(), *e)),
                )
                .chain(new.iter().map(|(p, e)| (p.as_path(), *e)));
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
            let entries = new.iter().map(|(p, e)| (p.as_path(), *e));
            fresh.segment_lines += write_file(&seg, entries)?;
            fresh.segments.push(seg);
        }
        fresh.saved.extend(new);
        Ok(())
    }

    /// Drops entries whose file no longer exists (for `gc`); the next save
    /// writes the file whole.
    pub fn prune_missing(&mut self) {
        let known = &mut self.known;
        let mut lines = std::mem::take(&mut known.lines);
        lines.retain(|l| Path::new(OsStr::from_bytes(known.path_of(l))).exists());
        known.lines = lines;
        known.overrides.retain(|p, _| p.exists());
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

#[cfg(test)]
mod tests {
    use super::*;

    fn known(c: &StatCache, p: &Path) -> ContentHash {
        c.known.get(p).expect("a loaded entry").1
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
        assert_eq!(known(&c, &files[MAX_SEGMENTS - 1]), want);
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
        assert_eq!(known(&c, &files[MAX_SEGMENTS - 1]), want);
        assert_eq!(known(&c, &files[99]), ContentHash::of_bytes(b"last"));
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
        assert_eq!(known(&c, &files[0]), ContentHash::of_bytes(b"new"));
    }

    #[test]
    fn an_unsorted_file_with_a_duplicate_loads_sorted_the_last_line_winning() {
        let dir = tempfile::tempdir().unwrap();
        let cache_file = dir.path().join("statcache");
        let (a, b) = (ContentHash::of_bytes(b"a"), ContentHash::of_bytes(b"b"));
        let text = format!(
            "{HEADER}\n{b}\t1\t2\t3\t/z/b\n{a}\t1\t2\t3\t/z/a\nnot a line\n{b}\t1\t2\t3\t/z/a\n"
        );
        std::fs::write(&cache_file, text).unwrap();
        let c = StatCache::load(&cache_file);
        assert_eq!(c.known.len(), 2);
        assert_eq!(known(&c, Path::new("/z/a")), b);
        assert_eq!(known(&c, Path::new("/z/b")), b);
        assert!(c.known.get(Path::new("/z/c")).is_none());
        // Another format's file is an empty cache.
        std::fs::write(&cache_file, "scaredc-statcache 0\n").unwrap();
        assert_eq!(StatCache::load(&cache_file).known.len(), 0);
    }
}
