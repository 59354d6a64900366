//! The `reproject` step (SCARED-C §2.2, last paragraph): the keyframe's
//! structured-light depth pushed into every registered frame of its
//! sequence, written as the SCARED-C release, side by side with SCARED's
//! original labels. Its files:
//! - [`release`]: the SCARED-C release layout of one sequence
//!   (`rgb_frames/`, `scene_points/`, `depth/`, `frame_data/`,
//!   `intrinsics.yaml`, `frame_log.json`), which every later step reads;
//! - [`reprojector`]: the reprojection itself (keyframe points through a
//!   pose into a frame, z-buffered, with depth-edge handling);
//! - [`original_labels`]: SCARED's own per-frame labels, what the corrected
//!   ones are compared with;
//! - [`label_quality`]: how well a depth label fits its image, without
//!   ground truth, and the paired comparison of corrected and original;
//! - [`label_gate`]: the release's decision from those scores (a sequence
//!   refused, `label_quality.json`), and what `explain` says of it;
//! - [`stereo_agreement`]: every registered frame's labels against the
//!   frame's own stereo depth (`domain::witness`), and the frames that
//!   disagree excluded;
//! - [`overlay`]: quick-look images of the labels;
//! - [`build`]: one sequence's release written from all of the above.
//!
//! Entry point: [`run`] ([`build`]), the `reproject` stage's one call.

pub mod build;
pub mod label_gate;
pub mod label_quality;
pub mod original_labels;
pub mod overlay;
pub mod release;
pub mod reprojector;
pub mod stereo_agreement;

pub use build::run;
