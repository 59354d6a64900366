//! Content hashing: the [`ContentHash`] type (blake3), file hashing (chunked
//! reads, rayon within a chunk, for big files) and the [`StatCache`] that
//! keeps a no-op run from re-reading unchanged files ([`statcache`]).

mod statcache;

use std::fmt;
use std::path::Path;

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
        // A visitor, not `String::deserialize`: records hold a hash per
        // output and input, and a no-op run parses every record, so no
        // allocation per hash.
        struct Hex;
        impl serde::de::Visitor<'_> for Hex {
            type Value = ContentHash;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a blake3 digest as 64 hex digits")
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<ContentHash, E> {
                ContentHash::from_hex(s)
                    .ok_or_else(|| E::custom(format!("not a blake3 hex digest: {s}")))
            }
        }
        d.deserialize_str(Hex)
    }
}

/// Hashes a file's content (in bounded memory: [`crate::util::blake3_file`]).
/// Where the object `hash` is in a cache's `objects/` dir: `ab/cdef…` by
/// its hex (the cache's layout, here so that a task context can name an
/// object without importing the cache).
pub fn object_path(objects: &Path, hash: &ContentHash) -> std::path::PathBuf {
    let hex = hash.to_hex();
    objects.join(&hex[..2]).join(&hex[2..])
}

pub fn hash_file(path: &Path) -> std::io::Result<ContentHash> {
    Ok(ContentHash(*crate::util::blake3_file(path)?.as_bytes()))
}

pub use statcache::StatCache;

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
}
