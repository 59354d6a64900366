//! What every other `domain` folder may use and that uses nothing of
//! `domain` itself: frame indices, sequence ids and image grids
//! ([`types`]), rigid transforms and cameras ([`geometry`]), the one luma
//! formula ([`luma`]), small numeric helpers ([`numeric`]), dataset-relative
//! path names ([`paths`]), shell command templates and the one shell quoting
//! ([`template`]), and JSON/text files written the one deterministic way
//! ([`json`]). No file formats of SCARED (those are [`super::formats`]),
//! no science.

pub mod geometry;
pub mod json;
pub mod luma;
pub mod numeric;
pub mod paths;
pub mod template;
pub mod types;
