//! SCARED-specific science and formats. Nothing here knows about the cache,
//! task keys or the scheduler.
//!
//! Reading order: shared types and geometry, file formats, then the science.

pub mod types;
pub mod geometry;
pub mod format_error;
pub mod opencv_yaml;
pub mod raster_io;
pub mod scared;
pub mod video;
pub mod release;
pub mod layout;
pub mod colmap;
pub mod scale;
pub mod pose_eval;
pub mod synth;
pub mod rectify;
pub mod disparity;
pub mod metrics;
pub mod stereo;
pub mod reproject;
pub mod split;
pub mod overlay;
