//! `scaredc synth`: the built-in synthetic SCARED dataset. Idempotent: a
//! folder already generated with the same config is left alone, one made
//! with a different config is an error (never silently replaced).

use std::collections::BTreeMap;
use std::process::ExitCode;

use anyhow::Context;

use super::args::SynthArgs;
use crate::domain::core::types::SequenceId;
use crate::domain::dataset::truth::TRUTH_DIR;
use crate::domain::synth::{Breathing, CONFIG_FILE, HardCase, ScanError, SynthConfig, generate};

pub fn synth(a: &SynthArgs) -> anyhow::Result<ExitCode> {
    let mut cfg = SynthConfig {
        seed: a.seed,
        datasets: a.datasets.clone(),
        keyframes: a.keyframes,
        frames: a.frames,
        scale: a.scale,
        unpacked: a.unpacked,
        scan_error: parse_scan_error(&a.scan_error)?,
        breathing: a.breathing.map(Breathing::with_amplitude),
        ..SynthConfig::default()
    };
    cfg.cases = parse_cases(&a.cases, &cfg.sequences())?;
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

/// `--scan-error`: `scared`, `exact` or a relative noise level.
fn parse_scan_error(value: &str) -> anyhow::Result<ScanError> {
    match value {
        "scared" => Ok(ScanError::default()),
        "exact" => Ok(ScanError::exact()),
        v => {
            let rel: f64 = v.parse().map_err(|_| {
                anyhow::anyhow!("--scan-error {v:?}: expected scared, exact or a number like 0.015")
            })?;
            let e = ScanError::at_level(rel);
            e.validate()
                .map_err(|m| anyhow::anyhow!("--scan-error {v}: {m}"))?;
            Ok(e)
        }
    }
}

/// `--case SEQUENCE=CASE` values, checked against the sequences that will be
/// generated; every error names the flag value it comes from.
fn parse_cases(
    values: &[String],
    sequences: &[SequenceId],
) -> anyhow::Result<BTreeMap<String, HardCase>> {
    let mut cases = BTreeMap::new();
    for value in values {
        let Some((seq, case)) = value.split_once('=') else {
            anyhow::bail!(
                "--case {value}: expected SEQUENCE=CASE, e.g. dataset_6/keyframe_1=textureless"
            );
        };
        let Some(id) = SequenceId::parse(seq).filter(|id| sequences.contains(id)) else {
            anyhow::bail!(
                "--case {value}: '{seq}' is not a generated sequence (generated: {})",
                sequences
                    .iter()
                    .map(|s| s.rel_dir())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        };
        let case: HardCase = case.parse().with_context(|| format!("--case {value}"))?;
        // The canonical name keys the config, so `6_1` and
        // `dataset_6/keyframe_1` are the same sequence.
        if cases.insert(id.rel_dir(), case).is_some() {
            anyhow::bail!("--case {value}: {id} is given a case twice");
        }
    }
    Ok(cases)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seqs() -> Vec<SequenceId> {
        vec![SequenceId::new(1, 1), SequenceId::new(6, 1)]
    }

    fn parse(values: &[&str]) -> anyhow::Result<BTreeMap<String, HardCase>> {
        let v: Vec<String> = values.iter().map(|s| s.to_string()).collect();
        parse_cases(&v, &seqs())
    }

    #[test]
    fn case_flags_parse_to_canonical_sequences() {
        let c = parse(&["6_1=textureless"]).unwrap();
        assert_eq!(
            c.into_iter().collect::<Vec<_>>(),
            vec![("dataset_6/keyframe_1".to_string(), HardCase::Textureless)]
        );
        assert!(parse(&[]).unwrap().is_empty());
    }

    #[test]
    fn bad_case_flags_name_the_value() {
        let err = |v: &[&str]| format!("{:#}", parse(v).unwrap_err());
        let e = err(&["dataset_7/keyframe_1=textureless"]);
        assert!(
            e.contains("--case dataset_7/keyframe_1=textureless")
                && e.contains("not a generated sequence")
                && e.contains("dataset_6/keyframe_1"),
            "{e}"
        );
        let e = err(&["dataset_6/keyframe_1=shiny"]);
        assert!(
            e.contains("--case dataset_6/keyframe_1=shiny")
                && e.contains("unknown hard case 'shiny'"),
            "{e}"
        );
        let e = err(&["textureless"]);
        assert!(
            e.contains("--case textureless: expected SEQUENCE=CASE"),
            "{e}"
        );
        let e = err(&["1_1=textureless", "dataset_1/keyframe_1=textureless"]);
        assert!(e.contains("twice"), "{e}");
    }
}
