//! The little both layers share, knowing neither SCARED nor the cache: the
//! one atomic write every writer uses (domain formats, cache records, the
//! stat cache, out-tree links), the host name that goes into its temp
//! names and into lock files, and the one way a file is hashed
//! ([`blake3_file`]: the cache's keys and the ground truth's binding).
//!
//! It sits below `domain` (the lowest layer) so that `engine` need not
//! reach into `domain` for a file-system helper.

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

/// Files at least this big are read in chunks of this size, each hashed
/// with rayon (blake3's tree hashing parallelises within a chunk); smaller
/// ones are read whole.
///
/// Not mmap, which blake3 offers: a mapped file's pages count in the
/// process's resident set while it is mapped, so hashing a sequence's 5.8 GB
/// `scene_points.tar.gz` made the task's peak RSS 5.8 GB (as `ps`, `wait4`
/// and SLURM's accounting report it), and a forked child such as ffmpeg
/// inherits that high-water mark. Reading whole files did the same for the
/// ground truth's binding of `rgb.mp4`. Chunks keep it at 8 MB.
pub const HASH_CHUNK: usize = 8 << 20;

/// blake3 of a file's content, in memory bounded by [`HASH_CHUNK`].
pub fn blake3_file(path: &Path) -> std::io::Result<blake3::Hash> {
    let mut file = File::open(path)?;
    let len = file.metadata()?.len();
    let mut buf = Vec::with_capacity(len.min(HASH_CHUNK as u64) as usize);
    if len < HASH_CHUNK as u64 {
        file.read_to_end(&mut buf)?;
        return Ok(blake3::hash(&buf));
    }
    let mut h = blake3::Hasher::new();
    while (&mut file).take(HASH_CHUNK as u64).read_to_end(&mut buf)? > 0 {
        h.update_rayon(&buf);
        buf.clear();
    }
    Ok(h.finalize())
}

/// This machine's host name (`gethostname`), `unknown` if it cannot be read.
pub fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates
    // within it on success.
    let r = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if r != 0 {
        return "unknown".to_string();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

/// The temp name an atomic write of `path` goes through: `.NAME.tmp.HOST.PID`
/// beside it. Hidden, in the same directory (so the rename stays on one file
/// system), and carrying the host as well as the pid: on a shared cache,
/// processes on two nodes may have the same pid.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path.file_name().map_or_else(
        || std::borrow::Cow::Borrowed("file"),
        |n| n.to_string_lossy(),
    );
    path.with_file_name(format!(".{name}.tmp.{}.{}", hostname(), std::process::id()))
}

/// Writes `bytes` to `path` atomically (see [`write_atomic_with`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomic_with(path, |w| w.write_all(bytes), |e| e)
}

/// Writes `path` through [`temp_path`]: `write` fills the temp file, which is
/// flushed and renamed into place only if it succeeded, so a reader (or a
/// crash) never sees a half-written file under the final name. On any error
/// the temp file is removed. `io_error` turns the helper's own I/O errors
/// into the caller's error type. Parent directories are not created.
pub fn write_atomic_with<E>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
    io_error: impl Fn(std::io::Error) -> E,
) -> Result<(), E> {
    let tmp = temp_path(path);
    let result = File::create(&tmp).map_err(&io_error).and_then(|f| {
        let mut w = BufWriter::with_capacity(1 << 16, f);
        write(&mut w)?;
        w.flush().map_err(&io_error)?;
        drop(w);
        std::fs::rename(&tmp, path).map_err(&io_error)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Whether an I/O error says the storage is full: no space left on the
/// device (ENOSPC), the quota exceeded (EDQUOT) or the file size limit
/// reached (EFBIG, `ulimit -f`).
pub fn is_storage_full(e: &std::io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(libc::ENOSPC) | Some(libc::EDQUOT) | Some(libc::EFBIG)
    )
}

/// What a storage-full error means for the run, said once at the end of
/// its message.
pub const STORAGE_FULL_HINT: &str = "the disk or the quota is full: nothing half-written was \
     kept or committed; free space (or raise the quota) and run again";

/// [`STORAGE_FULL_HINT`] if an error (its chain of sources) or a command's
/// output quoted in its message (`text`) says the storage is full.
pub fn storage_full_hint<'a>(
    mut chain: impl Iterator<Item = &'a (dyn std::error::Error + 'static)>,
    text: &str,
) -> Option<&'static str> {
    let said = [
        "No space left on device",
        "Disk quota exceeded",
        "File too large",
    ];
    let full = chain.any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(is_storage_full)
    }) || said.iter().any(|s| text.contains(s));
    full.then_some(STORAGE_FULL_HINT)
}

/// `s` quoted for a POSIX shell: as it is when it is made of characters no
/// shell treats specially, else in single quotes. The one quoting rule of
/// the crate: the `command` stage's templates, an external stereo model's
/// command and the SLURM job scripts all go through it.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_temp_name_is_hidden_beside_the_file_with_host_and_pid() {
        let t = temp_path(Path::new("/d/actions/ab/cd.json"));
        assert_eq!(t.parent(), Some(Path::new("/d/actions/ab")));
        let name = t.file_name().unwrap().to_str().unwrap();
        assert_eq!(
            name,
            format!(".cd.json.tmp.{}.{}", hostname(), std::process::id())
        );
    }

    #[test]
    fn a_failed_write_leaves_neither_the_file_nor_a_temp_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.txt");
        std::fs::write(&p, b"old").unwrap();
        let r: Result<(), String> = write_atomic_with(
            &p,
            |w| {
                w.write_all(b"half").unwrap();
                Err("boom".to_string())
            },
            |e| e.to_string(),
        );
        assert_eq!(r, Err("boom".to_string()));
        assert_eq!(std::fs::read(&p).unwrap(), b"old", "the old file stays");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "temp left"
        );
        write_atomic(&p, b"whole").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"whole");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_full_disk_quota_or_file_size_limit_is_named_as_such() {
        let full = std::io::Error::from_raw_os_error(libc::ENOSPC);
        let e = anyhow::Error::new(full).context("cannot write /c/actions/ab/cd.json");
        assert_eq!(storage_full_hint(e.chain(), ""), Some(STORAGE_FULL_HINT));
        let quota = std::io::Error::from_raw_os_error(libc::EDQUOT);
        assert!(is_storage_full(&quota));
        let denied = anyhow::Error::new(std::io::Error::from_raw_os_error(libc::EACCES));
        assert_eq!(storage_full_hint(denied.chain(), "tail"), None);
        let log = "dd: error writing 'a.bin': No space left on device";
        assert!(
            storage_full_hint(denied.chain(), log).is_some(),
            "a command said so"
        );
    }

    #[test]
    fn a_missing_directory_is_an_error_not_created() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("no/such/x.txt");
        let e = write_atomic(&p, b"x").unwrap_err();
        assert_eq!(e.kind(), std::io::ErrorKind::NotFound);
        assert!(!dir.path().join("no").exists());
    }
}
