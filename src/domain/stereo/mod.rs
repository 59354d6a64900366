//! The `stereo` step, the stereo release: every published frame's video
//! pair rectified with the sequence's calibration, and the corrected labels
//! as float disparity and depth on the rectified grid with a validity mask.
//! - [`rectify`]: Bouguet's rectification, as OpenCV's `stereoRectify` and
//!   `initUndistortRectifyMap`, applied by [`remap`]'s bilinear remap;
//!   checked by `alignment` (compiled for tests only);
//! - [`disparity`]: rectified ground-truth disparity from 3-D points, and
//!   depth from a predicted disparity (what `eval` scores);
//! - [`release`]: the stereo release's layout and writers (also used by the
//!   `keyframe` step for its rectified pair);
//! - [`build`]: one sequence's stereo release written.
//!
//! Entry point: [`run`] ([`build`]), the `stereo` stage's one call.
//!
//! The stereo *matchers* that predict a disparity are [`super::matcher`].

#[cfg(test)]
pub mod alignment;
pub mod build;
pub mod disparity;
pub mod rectify;
pub mod release;
pub mod remap;

pub use build::run;
