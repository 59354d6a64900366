//! The build engine: generic over what tasks do. Nothing here knows SCARED.
//!
//! Reading order: [`task`] (the contract with stages), [`config`]
//! (`pipeline.toml`), [`graph`], [`hash`] and [`key`] (what a result depends
//! on), [`cache`] and [`outtree`] (where results live), [`session`] (hit or
//! miss, and why), [`exec`], [`executor`] and [`scheduler`] (running misses),
//! [`slurm`] (the cluster executor), [`provenance`], [`lock`], [`tools`],
//! [`maintenance`] (gc, verify, clean).
pub mod cache;
pub mod config;
pub mod exec;
pub mod executor;
pub mod graph;
pub mod hash;
pub mod key;
pub mod lock;
pub mod maintenance;
pub mod outtree;
pub mod provenance;
pub mod scheduler;
pub mod session;
pub mod slurm;
pub mod task;
pub mod tools;
