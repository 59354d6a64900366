//! Synthetic SCARED datasets with ground truth (work in progress).

pub mod calibrations;
pub mod render;
pub mod rng;
pub mod scene;
pub mod trajectory;
