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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::release::LabelQuality;

    fn row(seq: SequenceId, f: FrameIndex) -> ReleaseRow {
        let p = |name: &str| format!("{}/{name}{}", seq.rel_dir(), f.padded());
        ReleaseRow {
            sequence: seq,
            frame: f,
            left: String::new(),
            right: String::new(),
            depth: String::new(),
            disparity: String::new(),
            mask: String::new(),
            rectification: String::new(),
            image: p("rgb"),
            release_depth: p("depth"),
            scene_points: p("points"),
            frame_data: p("data"),
            intrinsics: "intrinsics.yaml".to_string(),
            label_score_corrected: None,
            label_score_original: None,
        }
    }

    #[test]
    fn published_frames_are_split_and_incomplete_sequences_reported() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b, c) = (
            SequenceId::new(1, 1),
            SequenceId::new(1, 2),
            SequenceId::new(2, 1),
        );
        let mut logs = Vec::new();
        for (i, seq) in [a, b].into_iter().enumerate() {
            let mut log = FrameLog::new();
            log.register(FrameIndex(i as u32)).unwrap();
            let quality = LabelQuality {
                corrected: Some(0.5),
                original: None,
            };
            log.set_quality(FrameIndex(i as u32), quality);
            let path = dir.path().join(format!("log{i}.json"));
            log.write(&path).unwrap();
            logs.push((seq, path));
        }
        let mut sources: Vec<SplitSource> = logs
            .into_iter()
            .map(|(seq, frame_log)| SplitSource::Published {
                seq,
                frame_log,
                row: Box::new(move |f| row(seq, f)),
            })
            .collect();
        let cause = Cause {
            task: "colmap/dataset_2/keyframe_1".to_string(),
            stage: "colmap".to_string(),
            status: "failed".to_string(),
            reason: "no model\nmore".to_string(),
        };
        sources.push(SplitSource::Incomplete { seq: c, cause });
        let params = SplitParams::Lists {
            train: vec![a],
            val: vec![b, c],
        };
        let outcome = write_split(dir.path(), &params, &sources).unwrap();
        assert_eq!(outcome.missing, [c]);
        let splits = dir.path().join("splits");
        let train = std::fs::read_to_string(splits.join("train.txt")).unwrap();
        assert_eq!(
            train,
            "dataset_1/keyframe_1 000000 dataset_1/keyframe_1/rgb000000 dataset_1/keyframe_1/depth000000\n"
        );
        let val_csv = std::fs::read_to_string(splits.join("val.csv")).unwrap();
        let last = val_csv.lines().last().unwrap();
        assert!(last.starts_with("dataset_1/keyframe_2,000001,"), "{last}");
        assert!(last.ends_with(",intrinsics.yaml,0.5,"), "{last}");
        let report: serde_json::Value =
            crate::domain::files::read_json(&splits.join("report.json")).unwrap();
        assert_eq!(report["incomplete"][0]["line"], "colmap failed: no model");
        assert_eq!(
            (report["train_pairs"].as_u64(), report["val_pairs"].as_u64()),
            (Some(1), Some(1))
        );
        for name in ["counts.csv", "counts.md", "val.txt", "train.csv"] {
            assert!(splits.join(name).is_file(), "{name}");
        }
    }
}
