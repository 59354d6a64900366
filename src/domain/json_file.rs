//! JSON files as the pipeline writes and reads them: pretty, with sorted
//! keys and a trailing newline, so the same value always makes the same
//! bytes (and so the same content hash).

use std::path::Path;

use anyhow::Context;
use serde::Serialize;
use serde::de::DeserializeOwned;

/// Writes `value` to `path` (creating its directory) with sorted keys and a
/// trailing newline.
pub fn write_json_file<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    // Round-trip through Value: serde_json's map is a BTreeMap, so keys come out sorted.
    let v = serde_json::to_value(value)?;
    let mut text = serde_json::to_string_pretty(&v)?;
    text.push('\n');
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Reads JSON written by an upstream task.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    #[test]
    fn write_json_file_sorts_keys_and_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/v.json");
        let value = HashMap::from([("b", 2), ("a", 1), ("c", 3)]);
        write_json_file(&path, &value).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text, "{\n  \"a\": 1,\n  \"b\": 2,\n  \"c\": 3\n}\n");
        let back: HashMap<String, i32> = read_json(&path).unwrap();
        assert_eq!(back["b"], 2);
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
