//! JSON and text files as the pipeline writes and reads them: parent
//! directories created, JSON pretty with sorted keys and a final newline (so
//! the same value always makes the same bytes, and the same content hash),
//! errors naming the file.

use std::path::Path;

use anyhow::Context;
use serde::Serialize;

/// Writes `value` as pretty JSON to `path`.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    // Round-trip through Value: serde_json's map is a BTreeMap, so keys come out sorted.
    let v = serde_json::to_value(value)?;
    let mut text = serde_json::to_string_pretty(&v)?;
    text.push('\n');
    write_text(path, &text)
}

/// Writes `text` to `path` atomically (`util::write_atomic`), creating its
/// directory.
pub fn write_text(path: &Path, text: impl AsRef<[u8]>) -> anyhow::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    crate::util::write_atomic(path, text.as_ref())
        .with_context(|| format!("writing {}", path.display()))
}

/// Reads JSON from `path`.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_is_pretty_sorted_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a/b.json");
        let value = std::collections::HashMap::from([("z", 1), ("a", 2)]);
        write_json(&path, &value).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "{\n  \"a\": 2,\n  \"z\": 1\n}\n");
        let back: std::collections::BTreeMap<String, i32> = read_json(&path).unwrap();
        assert_eq!(back["z"], 1);
        let err = read_json::<i32>(&dir.path().join("none.json")).unwrap_err();
        assert!(format!("{err:#}").contains("reading"), "{err:#}");
    }

    #[test]
    fn read_json_names_the_file_it_cannot_parse() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.json");
        std::fs::write(&path, "{").unwrap();
        let err = format!("{:#}", read_json::<serde_json::Value>(&path).unwrap_err());
        assert!(
            err.starts_with(&format!("parsing {}", path.display())),
            "{err}"
        );
        let missing = format!(
            "{:#}",
            read_json::<serde_json::Value>(&dir.path().join("no")).unwrap_err()
        );
        assert!(missing.starts_with("reading "), "{missing}");
    }
}
