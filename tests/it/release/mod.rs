//! The published release as researchers and dataset hosts read it: the
//! stereo release, split CSVs, COLMAP model, trajectories and the Python
//! loader ([`formats`]), the rasters in Python readers ([`readers`]), the
//! HTML report in headless Chromium and the RO-Crate ([`report`]), the
//! exports for the monocular-depth loaders and Hugging Face `datasets`
//! ([`export`]). The
//! checkers are in `tests/python/`; a missing Python package fails a test,
//! it never skips one.

mod export;
mod formats;
mod readers;
mod report;
