//! The `cargo fuzz` harness of scaredc's readers of untrusted files: each
//! target in `fuzz_targets/` is one entry of `scaredc::domain::fuzz::READERS`
//! (the table the bounded fuzz run of `tests/it/fuzz.rs` goes through too),
//! called by [`run`] on libFuzzer's input. See `README.md`.
//!
//! A reader's `Err` is the expected answer to garbage; a panic, an abort
//! (an allocation over `-malloc_limit_mb`) or a timeout is a crash that
//! libFuzzer saves under `artifacts/<target>/`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use scaredc::domain::fuzz::{Reader, reader, seeds};

/// The reader this process fuzzes and its scratch dir (the reader goes by
/// path, as the pipeline does), set up once with the files it needs.
struct Scratch {
    reader: &'static Reader,
    dir: PathBuf,
}

static SCRATCH: OnceLock<Scratch> = OnceLock::new();

/// The repository's `tests/fixtures` (the COLMAP model the readers of one
/// model file need the other two of).
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures")
}

extern "C" fn remove_scratch() {
    if let Some(s) = SCRATCH.get() {
        let _ = std::fs::remove_dir_all(&s.dir);
    }
}

/// The scratch dir of this process: in `/dev/shm` when there is one (every
/// execution writes the input as a file), removed when libFuzzer exits.
fn scratch(name: &str) -> Scratch {
    let reader = reader(name).unwrap_or_else(|| panic!("no reader {name} in READERS"));
    let base = Path::new("/dev/shm");
    let base = if base.is_dir() {
        base.to_path_buf()
    } else {
        std::env::temp_dir()
    };
    let dir = base.join(format!("scaredc-fuzz-{name}.{}", std::process::id()));
    std::fs::create_dir_all(&dir)
        .unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
    reader
        .setup(&dir, &fixtures().join(seeds::COLMAP_MODEL))
        .unwrap_or_else(|e| panic!("cannot set up {}: {e}", dir.display()));
    // SAFETY: registers a plain extern "C" function with no arguments.
    unsafe { libc::atexit(remove_scratch) };
    Scratch { reader, dir }
}

/// One execution: `data` read by the reader called `name`. Only a panic
/// (or an abort) is a finding; an error is the reader doing its job.
pub fn run(name: &str, data: &[u8]) {
    let s = SCRATCH.get_or_init(|| scratch(name));
    assert_eq!(s.reader.name, name, "one reader per process");
    let _ = s.reader.run(&s.dir, data);
}
