//! The build engine through the real binary, on `command` stages (shell
//! one-liners, no COLMAP, seconds each): what reruns after which change
//! ([`rebuild`]), crash safety, locks, cache integrity, provenance records
//! and config errors ([`robustness`]), errors about the dataset and
//! overrides ([`input_diagnostics`]), faults of the storage (a full disk,
//! a read-only or shared cache: [`faults`]), and the SLURM executor against
//! the test cluster ([`slurm`]). A test that needs SCARED data belongs in
//! `pipeline`.

mod faults;
mod input_diagnostics;
mod rebuild;
mod robustness;
mod slurm;
