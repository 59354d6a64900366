//! Writes the seed of every `cargo fuzz` target (one per reader of
//! `scaredc::domain::fuzz::READERS`) as `DIR/<target>/seed`: the same small
//! valid files the bounded fuzz run of `tests/it/fuzz.rs` mutates
//! (`scaredc::domain::fuzz::seeds`). `fuzz/seed.sh` runs it, then adds
//! files of a synthetic dataset.
//!
//! `cargo run --example fuzz_seeds -- fuzz/corpus`

use std::path::{Path, PathBuf};

use anyhow::Context;
use scaredc::domain::fuzz::seeds;

fn main() -> anyhow::Result<()> {
    let dir: PathBuf = std::env::args_os()
        .nth(1)
        .context("usage: fuzz_seeds DIR (e.g. fuzz/corpus)")?
        .into();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let scratch = tempfile::tempdir()?;
    let seeds = seeds::seeds(&fixtures, scratch.path()).map_err(anyhow::Error::msg)?;
    for (r, seed) in &seeds {
        let d = dir.join(r.name);
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
        let p = d.join("seed");
        std::fs::write(&p, seed).with_context(|| format!("cannot write {}", p.display()))?;
    }
    println!("{} seeds written below {}", seeds.len(), dir.display());
    Ok(())
}
