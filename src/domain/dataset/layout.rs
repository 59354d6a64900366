//! The SCARED dataset layout: which sequences a dataset root holds, what to
//! say when it holds none, a sequence's located files, and where a stage's
//! per-sequence outputs go in the out tree.
//!
//! A sequence is a directory `dataset_N/keyframe_M` below the root (as the
//! SCARED release unpacks). Per-sequence file readers live beside this in
//! other `domain` files.

use std::path::{Path, PathBuf};

use crate::domain::core::paths::rel;
use crate::domain::core::types::SequenceId;
use crate::domain::dataset::scared::{FrameDataSource, SequenceFiles};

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

/// Why `root` holds no sequence, and what one looks like; names the
/// directories one level down that do hold sequences (`--dataset` one level
/// too high is the usual mistake).
pub fn no_sequences_message(root: &Path) -> String {
    let mut below: Vec<String> = std::fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_dir())
        .filter(|e| discover_sequences(&e.path()).is_ok_and(|s| !s.is_empty()))
        .map(|e| e.path().display().to_string())
        .collect();
    below.sort();
    let mut msg = format!(
        "no sequence found under the dataset root {}: a sequence is a directory \
         dataset_N/keyframe_M/ holding endoscope_calibration.yaml, Left_Image.png, \
         left_depth_map.tiff and data/ (as SCARED unpacks)",
        root.display()
    );
    if !below.is_empty() {
        msg.push_str(&format!(
            "; sequences exist one level down, in {}: pass that directory as --dataset",
            below.join(", ")
        ));
    }
    msg
}

/// Where a stage's per-sequence artefacts live in the out tree:
/// `SEQUENCE/STAGE_DIR/...` (release files sit directly in `SEQUENCE/`).
pub fn stage_dir(seq: &SequenceId, dir: &str) -> String {
    format!("{}/{dir}", seq.rel_dir())
}

/// A sequence's located files, with the root they were found under.
pub struct Located {
    pub seq: SequenceId,
    pub files: SequenceFiles,
}

impl Located {
    pub fn find(root: &Path, seq: SequenceId) -> anyhow::Result<Located> {
        let files = SequenceFiles::locate(&root.join(seq.rel_dir()))?;
        Ok(Located { seq, files })
    }

    /// The per-frame source as task inputs: the tar, or every file of the directory.
    pub fn source_inputs(root: &Path, source: &FrameDataSource) -> Vec<String> {
        match source {
            FrameDataSource::Tar(p) => vec![rel(root, p)],
            FrameDataSource::Dir(d) => {
                let mut v: Vec<String> = std::fs::read_dir(d)
                    .into_iter()
                    .flatten()
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.is_file())
                    .map(|p| rel(root, &p))
                    .collect();
                v.sort();
                v
            }
        }
    }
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

    #[test]
    fn no_sequences_message_points_one_level_down() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("inner/dataset_1/keyframe_1")).unwrap();
        std::fs::create_dir_all(dir.path().join("empty")).unwrap();
        let msg = no_sequences_message(dir.path());
        assert!(
            msg.starts_with("no sequence found under the dataset root"),
            "{msg}"
        );
        let inner = dir.path().join("inner").display().to_string();
        assert!(
            msg.ends_with(&format!("in {inner}: pass that directory as --dataset")),
            "{msg}"
        );
        assert!(!no_sequences_message(&dir.path().join("empty")).contains("one level down"));
    }
}
