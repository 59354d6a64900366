//! The `keyframe` step: every sequence's keyframe pair with its
//! structured-light depth, published below `SEQ/keyframe/` in the formats
//! of the video frames and of the stereo release ([`release`]). It reads
//! only the dataset's keyframe files, never a pose, so a sequence whose
//! COLMAP was refused, or that has no video, still publishes its keyframe.
//! Entry point: [`run`], the `keyframe` stage's one call.

pub mod release;

pub use release::run;
