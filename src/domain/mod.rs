//! SCARED-specific science and formats. Nothing here knows about the cache,
//! task keys or the scheduler.
//!
//! Reading order: shared types and geometry; file formats; the synthetic
//! dataset; then the science in pipeline order (COLMAP and scale, pose
//! evaluation, reprojection, label quality, split, overlays, rectification,
//! disparity, the stereo release, stereo, metrics, stereo evaluation and its tables).

pub mod types;
pub mod paths;
pub mod template;
pub mod command;
pub mod geometry;
pub mod format_error;
pub mod files;
pub mod opencv_yaml;
pub mod raster_io;
pub mod scared;
pub mod video;
pub mod release;
pub mod layout;
pub mod truth;
pub mod synth;
pub mod colmap;
pub mod scale;
pub mod trajectory;
pub mod scale_publish;
pub mod pose_eval;
pub mod reproject;
pub mod label_quality;
pub mod original_labels;
pub mod split;
pub mod split_files;
pub mod overlay;
pub mod release_build;
pub mod luma;
pub mod numeric;
pub mod remap;
pub mod rectify;
#[cfg(test)]
pub mod alignment;
pub mod disparity_io;
pub mod disparity;
pub mod stereo_release;
pub mod stereo_release_build;
pub mod keyframe_release;
pub mod stereo;
pub mod witness;
pub mod metrics;
pub mod eval;
pub mod report;
pub mod report_html;
