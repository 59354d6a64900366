//! scaredc: the SCARED-C dataset as a declarative, content-hashed build.
//!
//! Modules in reading order:
//! - [`domain`]: the SCARED science and formats, one folder per pipeline
//!   step (`domain::X::run` does what stage X plans), over what the steps
//!   share (core types and geometry, file formats, the SCARED dataset) and
//!   beside the stereo matchers and the synthetic data. Knows nothing of the
//!   cache.
//! - [`engine`]: pipeline config, task graph, task keys, content-addressed
//!   cache, provenance, scheduler and executors. Knows nothing of SCARED.
//! - [`stages`]: the only bridge; turns `pipeline.toml` stages into engine tasks
//!   whose actions call into `domain`.
//! - [`cli`]: the command line on top.
//! - [`util`]: below them all: the one atomic file write and the host name.

pub mod cli;
pub mod domain;
pub mod engine;
pub mod stages;
pub mod util;
