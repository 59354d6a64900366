//! SCARED-specific science and formats. Nothing here knows about the cache,
//! task keys or the scheduler.

pub mod types;
pub mod geometry;
pub mod reproject;
pub mod split;
pub mod overlay;
