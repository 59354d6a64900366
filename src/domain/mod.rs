//! SCARED-specific science and formats. Nothing here knows about the cache,
//! task keys or the scheduler.
//!
//! Reading order: shared types and geometry, file formats, then the science.

pub mod colmap;
pub mod disparity;
pub mod format_error;
pub mod geometry;
pub mod layout;
pub mod metrics;
pub mod opencv_yaml;
pub mod overlay;
pub mod pose_eval;
pub mod raster_io;
pub mod rectify;
pub mod release;
pub mod reproject;
pub mod scale;
pub mod scared;
pub mod split;
pub mod stereo;
pub mod synth;
pub mod types;
pub mod video;
