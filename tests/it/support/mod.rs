//! What the tests share, and nothing else: the engine's harness
//! ([`engine`]: a temp project, the real binary run in it, its JSON
//! summary), the SCARED helpers ([`scared`]: synthetic datasets, projects
//! set up on one, the SCARED stages as pipeline text), and the path of the
//! Python checkers. A helper only one test module uses stays in that module.

use std::path::{Path, PathBuf};

pub mod engine;
pub mod scared;

pub use engine::{CHAIN, Project, Run, hash_of, strs};
pub use scared::{
    EVAL_STAGES, FULL_REPROJECT, RELEASE_STAGES, Synth, kinematic_poses, scared_pipeline,
};

/// The repository (the crate's manifest directory).
pub fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The Python checker `name` (every one is in `tests/python/`).
pub fn python_checker(name: &str) -> PathBuf {
    repo().join("tests/python").join(name)
}

/// Polls `cond` every 10 ms until it holds; panics after 60 s naming `what`
/// (a hang guard for tests that wait on another process, not a timing check).
pub fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let start = std::time::Instant::now();
    while !cond() {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(60),
            "timed out waiting for {what}"
        );
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// Every file below `dir` (none if it does not exist), in no order.
pub fn files_below(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut dirs = vec![dir.to_path_buf()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            if e.file_type().unwrap().is_dir() {
                dirs.push(e.path());
            } else {
                out.push(e.path());
            }
        }
    }
    out
}
