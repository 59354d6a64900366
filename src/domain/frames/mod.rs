//! The `frames` step: the left and right eyes of a sequence's stereo video
//! `rgb.mp4` extracted as 0-based PNGs with real ffmpeg, checked against the
//! sequence's frame count ([`video`]: also probing and, for the synthetic
//! dataset, encoding the video). The frames' list, `frames.json`, is
//! [`video::FrameList`]. Entry point: [`run`], the `frames` stage's one
//! call.

pub mod video;

pub use video::run;
