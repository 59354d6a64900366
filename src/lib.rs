//! scaredc: the SCARED-C dataset as a declarative, content-hashed build.
//!
//! Modules in reading order:
//! - [`domain`]: SCARED formats, COLMAP models, geometry, scale recovery,
//!   reprojection, rectification, stereo, metrics, split, synthetic data.
//!   Knows nothing of the cache.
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
