//! The build engine: generic over what tasks do. Nothing here knows SCARED.
//!
//! Reading order: [`task`] (the contract with stages), [`config`]
//! (`pipeline.toml`), [`graph`], [`hash`] and [`key`] (what a result depends
//! on), [`record`], [`cache`] and [`outtree`] (what a result is, where results live), [`session`] (hit or
//! miss, and why), [`commit`], [`task_lock`], [`executor`], [`walk`] and [`scheduler`] (running misses),
//! [`slurm`] (the cluster executor), [`provenance`], [`dir_lock`], [`interrupt`] (signals), [`tools`],
//! [`maintenance`] (gc, verify, clean), [`rocrate`] (release-level metadata).

pub mod task;
pub mod child;
pub mod interrupt;
pub mod config;
pub mod graph;
pub mod hash;
pub mod key;
pub mod record;
pub mod cache;
pub mod outtree;
pub mod session;
pub mod commit;
pub mod task_lock;
pub mod executor;
pub mod walk;
pub mod scheduler;
pub mod slurm;
pub mod provenance;
pub mod dir_lock;
pub mod tools;
pub mod maintenance;
pub mod rocrate;
