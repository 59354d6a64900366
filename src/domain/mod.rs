//! SCARED-specific science and formats. Nothing here knows about the cache,
//! task keys or the scheduler.
//!
//! One folder per pipeline step, named as its stage in `src/stages/`
//! (`stages/X.rs` plans the step, `domain/X/` does it), each with one entry
//! point, `domain::X::run`, the function its stage calls. Below the steps
//! sit what several of them share. In pipeline order:
//! - [`core`]: small value types, geometry, numeric helpers, shell
//!   templates, JSON files; imports nothing else of `domain`.
//! - [`formats`]: file formats (OpenCV YAML, rasters, disparity files, TUM
//!   trajectories) and their error type.
//! - [`dataset`]: the SCARED dataset that comes in: its per-sequence files,
//!   which sequences a root holds, and the ground truth that travels with a
//!   synthetic one.
//! - [`synth`]: synthetic SCARED datasets with ground truth (`scaredc synth`).
//! - Steps: [`frames`], [`colmap`], [`scale`], [`reproject`] (which also
//!   owns the SCARED-C release layout every later step reads), [`stereo`],
//!   [`keyframe`], [`split`], [`eval`], [`report`], and the user
//!   [`command`] stage's templates.
//! - [`matcher`]: the stereo matchers (built-in SGM, external models) that
//!   `eval` and `scaredc stereo` run; not the stereo release ([`stereo`]).
//! - [`witness`]: sparse metric stereo on one calibrated pair, the second
//!   witness of scale and calibration (`scaredc check-calibration`).
//! - [`fuzz`]: every reader of an untrusted file as one call on bytes, for
//!   the fuzz runs (the tests' bounded one and `cargo fuzz`).

pub mod core;
pub mod formats;
pub mod dataset;
pub mod synth;
pub mod frames;
pub mod colmap;
pub mod scale;
pub mod reproject;
pub mod stereo;
pub mod keyframe;
pub mod split;
pub mod matcher;
pub mod witness;
pub mod eval;
pub mod report;
pub mod command;
pub mod export;
pub mod fuzz;

#[cfg(test)]
pub(crate) mod test_support;
