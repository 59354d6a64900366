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
