//! Deterministic `.tar.gz` packing of a directory of per-frame files, as
//! SCARED ships `frame_data.tar.gz` and `scene_points.tar.gz`.
//!
//! STAND-IN: the formats module (`domain::dataset::scared`) reads these archives but
//! has no writer; this is the synthetic generator's own, kept here until one
//! exists there. Determinism: members sorted by name, fixed mtime (0), owner
//! (0:0, no names) and mode (0644); gzip header mtime 0 (flate2's default).
//! Fast deflate: the float scene points dominate and compress poorly anyway.

use anyhow::Context;
use std::path::Path;

/// Packs every regular file directly in `dir` into `out` (members named by
/// file name only, like SCARED's archives).
pub(super) fn write_tar_gz(dir: &Path, out: &Path) -> anyhow::Result<()> {
    let mut names: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .map(|e| e.map(|e| e.file_name()))
        .collect::<Result<_, _>>()
        .with_context(|| format!("cannot list {}", dir.display()))?;
    names.sort();
    let file =
        std::fs::File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let gz =
        flate2::write::GzEncoder::new(std::io::BufWriter::new(file), flate2::Compression::fast());
    let mut tar = tar::Builder::new(gz);
    for name in names {
        let path = dir.join(&name);
        let data =
            std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut header = tar::Header::new_gnu();
        header.set_size(data.len() as u64);
        header.set_mode(0o644);
        header.set_mtime(0);
        header.set_uid(0);
        header.set_gid(0);
        header.set_entry_type(tar::EntryType::Regular);
        tar.append_data(&mut header, &name, data.as_slice())
            .with_context(|| format!("cannot add {} to {}", path.display(), out.display()))?;
    }
    let gz = tar
        .into_inner()
        .with_context(|| format!("cannot finish {}", out.display()))?;
    let mut w = gz
        .finish()
        .with_context(|| format!("cannot finish {}", out.display()))?;
    std::io::Write::flush(&mut w).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::FrameIndex;
    use crate::domain::dataset::scared::{FrameDataSource, PerFrameKind};

    #[test]
    fn archive_is_reproducible_and_readable_by_the_scared_reader() {
        let dir = tempfile::tempdir().unwrap();
        let files = dir.path().join("frame_data");
        std::fs::create_dir(&files).unwrap();
        for i in [2u32, 0, 1] {
            std::fs::write(
                files.join(PerFrameKind::FrameData.file_name(FrameIndex(i))),
                format!("{{\"i\": {i}}}"),
            )
            .unwrap();
        }
        let (a, b) = (dir.path().join("a.tar.gz"), dir.path().join("b.tar.gz"));
        write_tar_gz(&files, &a).unwrap();
        // File times must not leak into the archive.
        let old = std::time::SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_000_000);
        for e in std::fs::read_dir(&files).unwrap() {
            std::fs::File::options()
                .write(true)
                .open(e.unwrap().path())
                .unwrap()
                .set_modified(old)
                .unwrap();
        }
        write_tar_gz(&files, &b).unwrap();
        assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
        let idx = FrameDataSource::Tar(a)
            .indices(PerFrameKind::FrameData)
            .unwrap();
        assert_eq!(idx, vec![FrameIndex(0), FrameIndex(1), FrameIndex(2)]);
    }
}
