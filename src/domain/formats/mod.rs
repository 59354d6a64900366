//! File formats that more than one step reads or writes, and their error:
//! OpenCV `FileStorage` YAML ([`opencv_yaml`]: calibrations, intrinsics),
//! rasters ([`rasters`]: float TIFF, EXR, PNG), float disparity files
//! ([`disparity_files`]: PFM, TIFF, EXR), TUM trajectories ([`tum`]), and
//! [`error::FormatError`], which names the file and the problem. Which files
//! a SCARED sequence holds is [`super::dataset`]'s; what the SCARED-C release
//! holds is [`super::reproject::release`]'s and [`super::stereo::release`]'s.

pub mod disparity_files;
pub mod error;
pub mod opencv_yaml;
pub mod rasters;
pub mod tum;
