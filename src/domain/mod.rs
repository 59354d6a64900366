//! SCARED-specific science and formats. Nothing here knows about the cache,
//! task keys or the scheduler.

pub mod types;
pub mod geometry;
pub mod format_error;
pub mod opencv_yaml;
pub mod raster_io;
pub mod scared;
pub mod video;
pub mod release;
pub mod synth;
