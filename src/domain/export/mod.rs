//! Exports of a release into the layouts other code already reads (issue
//! 27): [`monodepth`], the KITTI-like tree of the SCARED monocular-depth
//! loaders (AF-SfMLearner, EndoDAC, Monodepth2-derived), and [`hf`], a
//! Hugging Face `datasets` folder of WebDataset shards with its dataset
//! card. Both read the release through [`source`] (the split and the files
//! it names; never `scene_points/`) and write into an empty directory; the
//! `stages::export` bridge keys an export like a stage, writes it into a
//! temp dir and renames it into place. [`npy`] writes `.npy` and `.npz`.

pub mod hf;
pub mod monodepth;
pub mod npy;
pub mod source;

use std::path::Path;

use serde::Serialize;

use crate::domain::formats::error::FormatError;

/// How the images of an export were placed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LinkCount {
    /// Hardlinks to the release's files (no extra space).
    pub linked: usize,
    /// Copies, where the export is on another file system than the release.
    pub copied: usize,
}

impl LinkCount {
    pub fn add(&mut self, other: LinkCount) {
        self.linked += other.linked;
        self.copied += other.copied;
    }
}

/// Hardlinks `src` at `dst` (creating its directory); copies only when the
/// two are on different file systems, where no hardlink can exist.
pub fn link_or_copy(src: &Path, dst: &Path) -> Result<LinkCount, FormatError> {
    let parent = dst.parent().expect("a file below the export");
    std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
    match std::fs::hard_link(src, dst) {
        Ok(()) => Ok(LinkCount {
            linked: 1,
            copied: 0,
        }),
        Err(e) if e.kind() == std::io::ErrorKind::CrossesDevices => {
            std::fs::copy(src, dst).map_err(|e| FormatError::io(dst, e))?;
            Ok(LinkCount {
                linked: 0,
                copied: 1,
            })
        }
        Err(e) => Err(FormatError::io(dst, e)),
    }
}

/// Writes a text file of the export (creating its directory).
pub fn write_text(path: &Path, text: &str) -> Result<(), FormatError> {
    let parent = path.parent().expect("a file below the export");
    std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
    crate::domain::formats::error::write_atomically(path, |w| {
        std::io::Write::write_all(w, text.as_bytes()).map_err(|e| FormatError::io(path, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_are_hardlinked_not_copied() {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("a.png");
        std::fs::write(&src, b"png").unwrap();
        let dst = dir.path().join("x/y/b.png");
        let n = link_or_copy(&src, &dst).unwrap();
        assert_eq!(
            n,
            LinkCount {
                linked: 1,
                copied: 0
            }
        );
        use std::os::unix::fs::MetadataExt;
        assert_eq!(
            std::fs::metadata(&src).unwrap().ino(),
            std::fs::metadata(&dst).unwrap().ino()
        );
        let e = link_or_copy(&dir.path().join("missing.png"), &dir.path().join("c.png"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.png"), "{e}");
    }
}
