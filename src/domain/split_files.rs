//! The `split` stage's outputs (SCARED-C appendix, table "Suggested train
//! and validation split"; the split itself is `domain::split`): from each
//! sequence's frame log and its frames' files, `splits/train.txt`,
//! `splits/val.txt`, `splits/counts.{csv,md}`, `splits/train.csv`,
//! `splits/val.csv` and `splits/report.json` (the sequences left out because
//! a task of theirs did not complete, those the preset names that the
//! dataset lacks, and present ones it assigns to neither side: reported,
//! never silently dropped).

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use crate::domain::files::write_json;
use crate::domain::release::FrameLog;
use crate::domain::report::Cause;
use crate::domain::split::{ReleaseRow, RgbdPair, SplitOutcome, SplitParams, Subset};
use crate::domain::split::{release_csv, split};
use crate::domain::types::{FrameIndex, SequenceId};

/// One sequence the split covers, as the stage resolved it.
pub enum SplitSource<'a> {
    /// A task of its failed or refused: left out of every list and reported.
    Incomplete { seq: SequenceId, cause: Cause },
    Published {
        seq: SequenceId,
        /// The reprojection's frame log (which frames, their label scores).
        frame_log: PathBuf,
        /// Frame `f`'s row with every path; the label scores are filled here.
        row: Box<dyn Fn(FrameIndex) -> ReleaseRow + 'a>,
    },
}

/// `splits/report.json`.
#[derive(Serialize)]
struct SplitReport {
    /// Sequences of the dataset that are not in the split because a task
    /// of theirs failed or refused, with the cause.
    incomplete: Vec<IncompleteSequence>,
    missing: Vec<String>,
    unassigned: Vec<String>,
    train_pairs: usize,
    val_pairs: usize,
}

#[derive(Serialize)]
struct IncompleteSequence {
    sequence: String,
    /// `colmap failed: <first line of the reason>`.
    line: String,
    cause: Cause,
}

/// Splits the published frames of `sources` and writes the split's files
/// below `out`; returns the split.
pub fn write_split(
    out: &Path,
    params: &SplitParams,
    sources: &[SplitSource],
) -> anyhow::Result<SplitOutcome> {
    let mut pairs = Vec::new();
    let mut rows = Vec::new();
    let mut incomplete = Vec::new();
    for src in sources {
        let (seq, frame_log, row) = match src {
            SplitSource::Incomplete { seq, cause } => {
                incomplete.push(IncompleteSequence {
                    sequence: seq.rel_dir(),
                    line: cause.line(),
                    cause: cause.clone(),
                });
                continue;
            }
            SplitSource::Published {
                seq,
                frame_log,
                row,
            } => (seq, frame_log, row),
        };
        let log = FrameLog::read(frame_log)?;
        for f in log.registered() {
            let quality = log.quality().get(&f);
            let row = ReleaseRow {
                label_score_corrected: quality.and_then(|q| q.corrected),
                label_score_original: quality.and_then(|q| q.original),
                ..row(f)
            };
            pairs.push(RgbdPair {
                sequence: *seq,
                frame: f,
                image: row.image.clone(),
                depth: row.release_depth.clone(),
            });
            rows.push(row);
        }
    }
    pairs.sort();
    let outcome = split(&pairs, params).context("splitting the release")?;
    if !outcome.missing.is_empty() {
        let names: Vec<String> = outcome.missing.iter().map(SequenceId::short).collect();
        tracing::info!(
            "split: the preset names sequences the dataset lacks: {}",
            names.join(" ")
        );
    }
    let dir = out.join("splits");
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("train.txt"), &outcome.train_txt)?;
    std::fs::write(dir.join("val.txt"), &outcome.val_txt)?;
    std::fs::write(dir.join("counts.csv"), outcome.counts_csv())?;
    for (subset, name) in [(Subset::Train, "train.csv"), (Subset::Val, "val.csv")] {
        std::fs::write(dir.join(name), release_csv(&outcome, &rows, subset))?;
    }
    std::fs::write(dir.join("counts.md"), outcome.counts_markdown())?;
    let report = SplitReport {
        incomplete,
        missing: outcome.missing.iter().map(SequenceId::rel_dir).collect(),
        unassigned: outcome.unassigned.iter().map(SequenceId::rel_dir).collect(),
        train_pairs: outcome.total(Some(Subset::Train)),
        val_pairs: outcome.total(Some(Subset::Val)),
    };
    write_json(&dir.join("report.json"), &report)?;
    Ok(outcome)
}
