//! The `split` step (SCARED-C appendix, table "Suggested train and
//! validation split"): which sequences go to training and which to
//! validation, always by sequence ([`assign`]: the presets, the counts table
//! and the release CSV's rows), and the files the step writes from each
//! sequence's frame log ([`files`]: `splits/*.txt`, `*.csv`, `counts.*`,
//! `report.json`). Entry point: [`run`] ([`files`]), the `split` stage's
//! one call.

pub mod assign;
pub mod files;

pub use files::run;
