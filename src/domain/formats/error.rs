//! The error type of every SCARED / SCARED-C file reader and writer, and the
//! atomic-write helper they share.
//!
//! A [`FormatError`] always names the file; its [`FormatErrorKind`] says what
//! exactly is wrong so that a user with a bad download can fix it without
//! reading our code.

use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// A file that could not be read or written, and why.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", path.display())]
pub struct FormatError {
    pub path: PathBuf,
    pub kind: FormatErrorKind,
}

/// What is wrong with a file.
#[derive(Debug, thiserror::Error)]
pub enum FormatErrorKind {
    #[error("{0}")]
    Io(#[source] std::io::Error),
    #[error("file is missing")]
    Missing,
    #[error("missing required files: {}", .0.join(", "))]
    MissingFiles(Vec<String>),
    #[error("truncated file ({0})")]
    Truncated(String),
    #[error("wrong shape: expected {expected}, found {found}")]
    WrongShape { expected: String, found: String },
    #[error("wrong channel count: expected {expected}, found {found}")]
    WrongChannels { expected: String, found: usize },
    #[error("wrong sample type: expected {expected}, found {found}")]
    WrongSampleType { expected: String, found: String },
    #[error("missing key `{0}`")]
    MissingKey(String),
    #[error("key `{key}` is {found}, expected {expected}")]
    WrongValueType {
        key: String,
        expected: String,
        found: String,
    },
    #[error("matrix `{key}` is {found_rows}x{found_cols}, expected {expected}")]
    WrongMatrixSize {
        key: String,
        expected: String,
        found_rows: usize,
        found_cols: usize,
    },
    #[error("`{key}` is not a rigid transform: {reason}")]
    NotRigid { key: String, reason: String },
    #[error("depth map has no valid pixel (all nan or zero)")]
    NoValidDepth,
    #[error("cannot tell which channel is z: {0}")]
    AmbiguousChannels(String),
    #[error("video has {video} frames but there are {frame_data} frame_data files")]
    FrameCountMismatch { video: u32, frame_data: u32 },
    #[error("syntax error at line {line}: {message}")]
    Syntax { line: usize, message: String },
    #[error("invalid json: {0}")]
    Json(#[source] serde_json::Error),
    #[error("invalid tiff: {0}")]
    Tiff(#[source] tiff::TiffError),
    #[error("invalid exr: {0}")]
    Exr(#[source] exr::error::Error),
    #[error("invalid png: {0}")]
    Png(#[source] image::ImageError),
    #[error("`{command}` failed: {message}")]
    Tool { command: String, message: String },
    #[error("{0}")]
    Invalid(String),
}

impl FormatError {
    pub fn new(path: &Path, kind: FormatErrorKind) -> Self {
        FormatError {
            path: path.to_path_buf(),
            kind,
        }
    }

    /// An I/O error, reporting a missing file as [`FormatErrorKind::Missing`]
    /// and an early end of file as [`FormatErrorKind::Truncated`].
    pub fn io(path: &Path, e: std::io::Error) -> Self {
        let kind = match e.kind() {
            std::io::ErrorKind::NotFound => FormatErrorKind::Missing,
            std::io::ErrorKind::UnexpectedEof => FormatErrorKind::Truncated(e.to_string()),
            _ => FormatErrorKind::Io(e),
        };
        FormatError::new(path, kind)
    }

    pub fn invalid(path: &Path, message: impl Into<String>) -> Self {
        FormatError::new(path, FormatErrorKind::Invalid(message.into()))
    }
}

/// Writes `path` atomically through [`crate::util::write_atomic_with`] (the
/// one atomic write, temp name `.NAME.tmp.HOST.PID`), with its I/O errors
/// as [`FormatError`]s naming `path`: a crash never leaves a half-written
/// file that looks complete.
pub fn write_atomically<F>(path: &Path, write: F) -> Result<(), FormatError>
where
    F: FnOnce(&mut BufWriter<std::fs::File>) -> Result<(), FormatError>,
{
    crate::util::write_atomic_with(path, write, |e| FormatError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn failed_write_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.txt");
        let r = write_atomically(&p, |w| {
            w.write_all(b"half").unwrap();
            Err(FormatError::invalid(&p, "boom"))
        });
        assert!(r.is_err());
        assert!(!p.exists());
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "temp file left behind"
        );
        write_atomically(&p, |w| {
            w.write_all(b"whole").map_err(|e| FormatError::io(&p, e))
        })
        .unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"whole");
    }

    #[test]
    fn message_names_file_and_problem() {
        let e = FormatError::new(
            Path::new("/d/video.mp4"),
            FormatErrorKind::FrameCountMismatch {
                video: 10,
                frame_data: 12,
            },
        );
        assert_eq!(
            e.to_string(),
            "/d/video.mp4: video has 10 frames but there are 12 frame_data files"
        );
    }
}
