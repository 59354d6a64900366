//! scaredc's integration tests: one test binary (`cargo test --test it`),
//! so that the crate is linked into one test executable instead of one per
//! file. Every test runs the real `scaredc` binary or the library's public
//! API; unit tests stay beside their code in `src/`.
//!
//! Where a new test goes (each module's comment says more):
//! - [`engine`]: the build engine through the CLI on `command` stages (no
//!   COLMAP): rebuilds, crash safety and locks, config and input errors, SLURM;
//! - [`cli`]: the command line's own behaviour and the utility commands
//!   (`stereo`, `eval-disparity`, `synth`), no pipeline run;
//! - [`pipeline`]: the SCARED stages end to end on synthetic SCARED data
//!   with real ffmpeg and COLMAP: accuracy, provenance, rebuilds, failures,
//!   hard cases, keyframes, original labels, the README's command;
//! - [`release`]: the published release as its readers see it: formats,
//!   rasters in Python readers, the HTML report and the RO-Crate;
//! - [`fuzz`]: a bounded fuzz run of every reader of an untrusted file;
//! - [`source_checks`]: checks of the repository's own source and layout.
//!
//! Shared set-up is in [`support`] (a temp project and the binary run in it;
//! synthetic SCARED datasets: `Project::synth(pipeline, Synth::new(..))`).
//! The Python checkers the tests run are in `tests/python/`, fixtures in
//! `tests/fixtures/`.
//!
//! One area or test: `cargo test --test it pipeline::` or
//! `cargo test --test it hard_cases -- --nocapture`. The tests run in one
//! process, as many at once as there are cores (`--test-threads`), so a
//! test owns nothing global: its files are below its own temp dir, it sets
//! no environment variable of this process, and SLURM tests count only the
//! jobs of their own cache.

mod cli;
mod engine;
mod fuzz;
mod pipeline;
mod release;
mod source_checks;
mod support;
