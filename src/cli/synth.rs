//! `scaredc synth`: the built-in synthetic SCARED dataset. Idempotent: a
//! folder already generated with the same config is left alone, one made
//! with a different config is an error (never silently replaced).

use std::process::ExitCode;

use anyhow::Context;

use super::args::SynthArgs;
use crate::domain::synth::{CONFIG_FILE, SynthConfig, TRUTH_DIR, generate};

pub fn synth(a: &SynthArgs) -> anyhow::Result<ExitCode> {
    let cfg = SynthConfig {
        seed: a.seed,
        datasets: a.datasets.clone(),
        keyframes: a.keyframes,
        frames: a.frames,
        scale: a.scale,
        unpacked: a.unpacked,
        ..SynthConfig::default()
    };
    let dataset = a.out.join("dataset");
    let recorded = dataset.join(CONFIG_FILE);
    if dataset.is_dir() && recorded.is_file() {
        let text = std::fs::read_to_string(&recorded)
            .with_context(|| format!("reading {}", recorded.display()))?;
        let old: SynthConfig = serde_json::from_str(&text)
            .with_context(|| format!("parsing {}", recorded.display()))?;
        if old == cfg {
            eprintln!("synthetic dataset {} is up to date", dataset.display());
            return Ok(ExitCode::SUCCESS);
        }
        anyhow::bail!(
            "{} was generated with a different config ({}); remove {} or pick another --out",
            a.out.display(),
            recorded.display(),
            a.out.display()
        );
    }
    let summary = generate(&cfg, &dataset)?;
    eprintln!(
        "generated {} synthetic sequences in {} (ground truth inside each sequence, in {}/)",
        summary.sequences.len(),
        dataset.display(),
        TRUTH_DIR
    );
    Ok(ExitCode::SUCCESS)
}
