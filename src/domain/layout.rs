//! The SCARED dataset layout: which sequences a dataset root holds.
//!
//! A sequence is a directory `dataset_N/keyframe_M` below the root (as the
//! SCARED release unpacks). Per-sequence file readers live beside this in
//! other `domain` files.

use std::path::{Path, PathBuf};

use super::types::SequenceId;

#[derive(Debug, thiserror::Error)]
pub enum LayoutError {
    #[error("cannot read dataset directory {path}: {source}")]
    Unreadable {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("dataset root {0} is not a directory")]
    NotADirectory(PathBuf),
}

/// Every `dataset_N/keyframe_M` directory below `root`, sorted by (N, M).
/// Other entries are ignored.
pub fn discover_sequences(root: &Path) -> Result<Vec<SequenceId>, LayoutError> {
    if !root.is_dir() {
        return Err(LayoutError::NotADirectory(root.to_path_buf()));
    }
    let read = |dir: &Path| {
        std::fs::read_dir(dir).map_err(|source| LayoutError::Unreadable {
            path: dir.to_path_buf(),
            source,
        })
    };
    let numbered = |name: &std::ffi::OsStr, prefix: &str| -> Option<u32> {
        name.to_str()?.strip_prefix(prefix)?.parse().ok()
    };
    let mut out = Vec::new();
    for d in read(root)? {
        let d = d.map_err(|source| LayoutError::Unreadable {
            path: root.to_path_buf(),
            source,
        })?;
        let Some(n) = numbered(&d.file_name(), "dataset_") else {
            continue;
        };
        if !d.path().is_dir() {
            continue;
        }
        for k in read(&d.path())? {
            let k = k.map_err(|source| LayoutError::Unreadable {
                path: d.path(),
                source,
            })?;
            if let Some(m) = numbered(&k.file_name(), "keyframe_")
                && k.path().is_dir()
            {
                out.push(SequenceId::new(n, m));
            }
        }
    }
    out.sort();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_sequences_sorted_numerically() {
        let dir = tempfile::tempdir().unwrap();
        for p in [
            "dataset_10/keyframe_1",
            "dataset_2/keyframe_3",
            "dataset_2/keyframe_1",
            "other/keyframe_1",
            "dataset_2/notes",
        ] {
            std::fs::create_dir_all(dir.path().join(p)).unwrap();
        }
        std::fs::write(
            dir.path().join("dataset_2/keyframe_9"),
            b"a file, not a sequence",
        )
        .unwrap();
        let seqs = discover_sequences(dir.path()).unwrap();
        assert_eq!(
            seqs,
            [
                SequenceId::new(2, 1),
                SequenceId::new(2, 3),
                SequenceId::new(10, 1)
            ]
        );
    }

    #[test]
    fn missing_root_is_an_error_naming_it() {
        let e = discover_sequences(Path::new("/nonexistent/scared"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/scared"), "{e}");
    }
}
