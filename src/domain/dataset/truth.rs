//! Ground truth that travels with a dataset, bound to its sequences by content.
//!
//! Real SCARED has no ground truth; the synthetic datasets of `scaredc synth`
//! do (true poses and depth). It lives inside each sequence directory, under
//! the reserved name [`TRUTH_DIR`], which sequence discovery never looks at,
//! with a binding file `truth.json` that records the sequence id and the
//! blake3 of the sequence's own files ([`BOUND_FILES`]). A truth directory
//! copied into another sequence, or left beside files that were replaced,
//! fails [`locate`] with the file that differs: truth is never scored against
//! the wrong images.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::domain::core::types::SequenceId;

/// The reserved directory inside a sequence that holds its ground truth.
pub const TRUTH_DIR: &str = "ground_truth";
/// The binding file inside [`TRUTH_DIR`].
pub(super) const BINDING_FILE: &str = "truth.json";
/// Sequence files (relative to the sequence directory) a binding hashes,
/// when present.
pub const BOUND_FILES: [&str; 4] = [
    "endoscope_calibration.yaml",
    "Left_Image.png",
    "left_depth_map.tiff",
    "data/rgb.mp4",
];

#[derive(Debug, thiserror::Error)]
pub enum TruthError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: invalid truth binding: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error(
        "{path}: this ground truth belongs to another sequence or dataset: {what} (refusing to score against it)"
    )]
    Mismatch { path: PathBuf, what: String },
}

/// The binding file's content.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthBinding {
    pub sequence: SequenceId,
    /// Sequence-relative path -> blake3 (hex) of every bound file present.
    pub files: BTreeMap<String, String>,
}

fn hash_file(path: &Path) -> Result<String, TruthError> {
    let h = crate::util::blake3_file(path).map_err(|source| TruthError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(h.to_hex().to_string())
}

fn binding_of(seq_dir: &Path, seq: SequenceId) -> Result<TruthBinding, TruthError> {
    let mut files = BTreeMap::new();
    for rel in BOUND_FILES {
        let p = seq_dir.join(rel);
        if p.is_file() {
            files.insert(rel.to_string(), hash_file(&p)?);
        }
    }
    Ok(TruthBinding {
        sequence: seq,
        files,
    })
}

/// Writes `SEQ_DIR/ground_truth/truth.json` for the sequence's current files
/// (the generator calls it once every sequence file is written).
pub fn write_binding(seq_dir: &Path, seq: SequenceId) -> anyhow::Result<()> {
    let binding = binding_of(seq_dir, seq)?;
    let dir = seq_dir.join(TRUTH_DIR);
    std::fs::create_dir_all(&dir).map_err(|source| TruthError::Io {
        path: dir.clone(),
        source,
    })?;
    let path = dir.join(BINDING_FILE);
    let text = serde_json::to_string_pretty(&binding)? + "\n";
    use crate::domain::formats::error::{FormatError, write_atomically};
    use std::io::Write as _;
    write_atomically(&path, |w| {
        w.write_all(text.as_bytes())
            .map_err(|e| FormatError::io(&path, e))
    })?;
    Ok(())
}

/// The ground truth of `seq` under `dataset_root`: `Ok(None)` when the
/// sequence has none (real data), the truth directory when its binding
/// matches the sequence's files, an error naming the file otherwise.
pub fn locate(dataset_root: &Path, seq: SequenceId) -> Result<Option<PathBuf>, TruthError> {
    let seq_dir = dataset_root.join(seq.rel_dir());
    let dir = seq_dir.join(TRUTH_DIR);
    if !dir.exists() {
        return Ok(None);
    }
    let path = dir.join(BINDING_FILE);
    let text = std::fs::read_to_string(&path).map_err(|source| TruthError::Io {
        path: path.clone(),
        source,
    })?;
    let recorded: TruthBinding = serde_json::from_str(&text).map_err(|e| TruthError::Invalid {
        path: path.clone(),
        message: e.to_string().to_lowercase(),
    })?;
    if recorded.sequence != seq {
        return Err(TruthError::Mismatch {
            path,
            what: format!("made for {}, found in {seq}", recorded.sequence),
        });
    }
    let actual = binding_of(&seq_dir, seq)?;
    if recorded.files.is_empty() {
        return Err(TruthError::Invalid {
            path,
            message: "binds no file".into(),
        });
    }
    for (rel, hash) in &recorded.files {
        match actual.files.get(rel) {
            None => {
                return Err(TruthError::Mismatch {
                    path,
                    what: format!("{rel} is missing from the sequence"),
                });
            }
            Some(h) if h != hash => {
                return Err(TruthError::Mismatch {
                    path,
                    what: format!("{rel} has different content"),
                });
            }
            Some(_) => {}
        }
    }
    Ok(Some(dir))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq_with_files(root: &Path, seq: SequenceId, content: &str) -> PathBuf {
        let d = root.join(seq.rel_dir());
        std::fs::create_dir_all(d.join("data")).unwrap();
        std::fs::write(d.join("endoscope_calibration.yaml"), content).unwrap();
        std::fs::write(d.join("data/rgb.mp4"), format!("video {content}")).unwrap();
        d
    }

    #[test]
    fn real_data_has_no_truth() {
        let dir = tempfile::tempdir().unwrap();
        let seq = SequenceId::new(1, 1);
        seq_with_files(dir.path(), seq, "a");
        assert!(locate(dir.path(), seq).unwrap().is_none());
    }

    #[test]
    fn bound_truth_is_found() {
        let dir = tempfile::tempdir().unwrap();
        let seq = SequenceId::new(1, 1);
        let d = seq_with_files(dir.path(), seq, "a");
        write_binding(&d, seq).unwrap();
        assert_eq!(locate(dir.path(), seq).unwrap(), Some(d.join(TRUTH_DIR)));
    }

    #[test]
    fn truth_of_another_dataset_with_the_same_sequence_name_is_refused() {
        // The trap of the old `ground_truth` param: another dataset's
        // dataset_1/keyframe_1 scored against this one's truth.
        let dir = tempfile::tempdir().unwrap();
        let seq = SequenceId::new(1, 1);
        let synthetic = seq_with_files(&dir.path().join("synthetic"), seq, "a");
        write_binding(&synthetic, seq).unwrap();
        let real = seq_with_files(&dir.path().join("real"), seq, "b");
        std::fs::rename(synthetic.join(TRUTH_DIR), real.join(TRUTH_DIR)).unwrap();
        let err = locate(&dir.path().join("real"), seq)
            .unwrap_err()
            .to_string();
        assert!(err.contains("has different content"), "{err}");
        assert!(err.contains("truth.json"), "{err}");
    }

    #[test]
    fn truth_moved_to_another_sequence_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let (s1, s2) = (SequenceId::new(1, 1), SequenceId::new(1, 2));
        let d1 = seq_with_files(dir.path(), s1, "a");
        write_binding(&d1, s1).unwrap();
        let d2 = seq_with_files(dir.path(), s2, "a");
        std::fs::rename(d1.join(TRUTH_DIR), d2.join(TRUTH_DIR)).unwrap();
        let err = locate(dir.path(), s2).unwrap_err().to_string();
        assert!(err.contains("made for dataset_1/keyframe_1"), "{err}");
    }
}
