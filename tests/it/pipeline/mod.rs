//! The SCARED stages end to end on synthetic SCARED datasets (with ground
//! truth), real ffmpeg and real COLMAP: accuracy against the truth
//! ([`synthetic`], [`map_subset`]), the hard cases over two seeds
//! ([`hard_cases`]), provenance ([`provenance`]), rebuilds ([`rebuild`]),
//! bad input ([`failures`], [`original_labels`]), faults (a COLMAP child
//! killed, SIGTERM and SIGINT to the driver: [`faults`]), keyframes
//! ([`keyframes_always`], [`eval_keyframes`]), the calibration check of
//! every keyframe ([`calibration_check`]) and the README's real-data
//! command ([`readme_real_data`]). Set up with `Project::synth`; each test
//! keeps its own dataset (datasets, keyframes, frames and flags), which
//! its figures depend on. The release's file formats are `release`'s.

mod calibration_check;
mod eval_keyframes;
mod failures;
mod faults;
mod hard_cases;
mod keyframes_always;
mod map_subset;
mod original_labels;
mod provenance;
mod readme_real_data;
mod rebuild;
mod synthetic;
