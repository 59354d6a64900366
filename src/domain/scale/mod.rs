//! The `scale` step (SCARED-C §2.2): the metric scale of a sequence's
//! registered COLMAP model from the keyframe's structured-light depth, and
//! the metric poses that follow. [`recover`] is the science (eq. 1 and 2,
//! with its diagnostics; the `colmap` step's gate runs it on every
//! attempt); [`publish`] writes one sequence's `scale.json`, `poses.json`,
//! the model in mm and the TUM trajectories. Entry point: [`run`]
//! ([`publish`]), the `scale` stage's one call.

pub mod publish;
pub mod recover;

pub use publish::run;
