//! sha256 of release files (what `SHA256SUMS` and the crate's `File`
//! entities give), computed once per cache object and memoised: the cache's
//! objects are immutable and named by blake3, so a `blake3 sha256` line
//! never goes stale.
//!
//! The memo is `cache/sha256` plus segments `cache/sha256.d/*.txt`. A
//! refresh that hashed new objects writes only their lines, as one new
//! segment (atomically: a reader sees all of it or none), instead of
//! rewriting the whole memo (300,000 lines at SCARED size); past
//! [`MAX_SEGMENTS`] segments they are merged into `cache/sha256`, then
//! removed (a crash in between leaves duplicate lines, which agree).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::io::Read as _;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rayon::prelude::*;
use sha2::Digest as _;

use super::super::cache::{Cache, write_atomic};
use super::super::hash::ContentHash;

/// A sha256 digest.
pub(super) type Sha256 = [u8; 32];

const MEMO: &str = "sha256";
const SEGMENTS: &str = "sha256.d";
/// Segments kept before they are merged into the memo.
const MAX_SEGMENTS: usize = 32;

pub(super) fn hex(d: &Sha256) -> String {
    // By table, not `write!` per byte: SHA256SUMS formats 300,000 of them.
    const DIGITS: &[u8; 16] = b"0123456789abcdef";
    let mut s = String::with_capacity(64);
    for b in d {
        s.push(DIGITS[usize::from(b >> 4)] as char);
        s.push(DIGITS[usize::from(b & 15)] as char);
    }
    s
}

fn from_hex(s: &str) -> Option<Sha256> {
    if s.len() != 64 {
        return None;
    }
    let mut d = [0u8; 32];
    for (i, b) in d.iter_mut().enumerate() {
        *b = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(d)
}

pub(super) fn of_bytes(bytes: &[u8]) -> Sha256 {
    sha2::Sha256::digest(bytes).into()
}

pub(super) fn of_file(path: &Path) -> anyhow::Result<Sha256> {
    let mut f =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut h = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f
            .read(&mut buf)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().into())
}

/// Parses memo lines into `into`; a line that does not parse is skipped
/// (its object is hashed again), never trusted.
fn read_memo(path: &Path, into: &mut BTreeMap<ContentHash, Sha256>) {
    let Ok(text) = std::fs::read_to_string(path) else {
        return;
    };
    for line in text.lines() {
        if let Some((b, s)) = line.split_once(' ')
            && let (Some(b), Some(s)) = (ContentHash::from_hex(b), from_hex(s))
        {
            into.insert(b, s);
        }
    }
}

fn memo_text<'a>(entries: impl Iterator<Item = (&'a ContentHash, &'a Sha256)>) -> String {
    let mut text = String::new();
    for (b, s) in entries {
        let _ = writeln!(text, "{} {}", b.to_hex(), hex(s));
    }
    text
}

/// The segment files, sorted.
fn segments(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "txt"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// sha256 of each blake3 (cache objects), from the memo; the missing ones
/// are computed from the objects and added to it.
pub(super) fn by_blake3(
    cache: &Cache,
    blake3s: &BTreeSet<ContentHash>,
) -> anyhow::Result<BTreeMap<ContentHash, Sha256>> {
    let memo_path = cache.root().join(MEMO);
    let seg_dir = cache.root().join(SEGMENTS);
    let mut memo = BTreeMap::new();
    read_memo(&memo_path, &mut memo);
    let segs = segments(&seg_dir);
    for s in &segs {
        read_memo(s, &mut memo);
    }
    let missing: Vec<&ContentHash> = blake3s.iter().filter(|b| !memo.contains_key(*b)).collect();
    if missing.is_empty() {
        return Ok(memo);
    }
    let computed = missing
        .par_iter()
        .map(|b| Ok((**b, of_file(&cache.object_path(b))?)))
        .collect::<anyhow::Result<BTreeMap<_, _>>>()?;
    let text = memo_text(computed.iter());
    memo.extend(computed);
    if segs.len() + 1 > MAX_SEGMENTS {
        write_atomic(&memo_path, memo_text(memo.iter()).as_bytes())?;
        for s in &segs {
            std::fs::remove_file(s).with_context(|| format!("cannot remove {}", s.display()))?;
        }
    } else {
        let name = format!("{}.txt", ContentHash::of_bytes(text.as_bytes()).short());
        write_atomic(&seg_dir.join(name), text.as_bytes())?;
    }
    Ok(memo)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_matches_the_known_digest() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("abc");
        std::fs::write(&p, b"abc").unwrap();
        let want = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        assert_eq!(hex(&of_file(&p).unwrap()), want);
        assert_eq!(hex(&of_bytes(b"abc")), want);
        assert_eq!(from_hex(want), Some(of_bytes(b"abc")));
        assert_eq!(from_hex(&want[..63]), None);
    }

    /// Stores `n` objects, returns their blake3s.
    fn objects(cache: &Cache, dir: &Path, from: u32, n: u32) -> BTreeSet<ContentHash> {
        (from..from + n)
            .map(|i| {
                let bytes = format!("object {i}");
                let staged = dir.join(format!("staged{i}"));
                std::fs::write(&staged, &bytes).unwrap();
                let h = ContentHash::of_bytes(bytes.as_bytes());
                cache.store_object(&staged, &h).unwrap();
                h
            })
            .collect()
    }

    #[test]
    fn the_memo_grows_by_segments_and_merges_them() {
        let d = tempfile::tempdir().unwrap();
        let cache = Cache::open(&d.path().join("cache")).unwrap();
        let mut all = BTreeSet::new();
        for round in 0..(MAX_SEGMENTS as u32 + 1) {
            all.extend(objects(&cache, d.path(), round * 2, 2));
            let got = by_blake3(&cache, &all).unwrap();
            for b in &all {
                let want = of_file(&cache.object_path(b)).unwrap();
                assert_eq!(got[b], want);
            }
        }
        // 32 segments of 2 lines, then a merge into the memo.
        let segs = segments(&cache.root().join(SEGMENTS));
        assert!(segs.is_empty(), "{segs:?}");
        let memo = std::fs::read_to_string(cache.root().join(MEMO)).unwrap();
        assert_eq!(memo.lines().count(), all.len());
        // Nothing new: nothing written.
        let before = std::fs::metadata(cache.root().join(MEMO))
            .unwrap()
            .modified()
            .unwrap();
        by_blake3(&cache, &all).unwrap();
        let after = std::fs::metadata(cache.root().join(MEMO))
            .unwrap()
            .modified()
            .unwrap();
        assert_eq!(before, after);
        assert!(segments(&cache.root().join(SEGMENTS)).is_empty());
        // A corrupt line is recomputed, not trusted.
        let first = *all.first().unwrap();
        std::fs::write(cache.root().join(MEMO), format!("{} abc\n", first.to_hex())).unwrap();
        let got = by_blake3(&cache, &all).unwrap();
        assert_eq!(got[&first], of_file(&cache.object_path(&first)).unwrap());
    }
}
