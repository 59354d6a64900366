//! The `split` stage's outputs (SCARED-C appendix, table "Suggested train
//! and validation split"; the split itself is `domain::split::assign`): from each
//! sequence's frame log and its frames' files, `splits/train.txt`,
//! `splits/val.txt`, `splits/counts.{csv,md}`, `splits/train.csv`,
//! `splits/val.csv` and `splits/report.json` (the sequences left out because
//! a task of theirs did not complete, those the preset names that the
//! dataset lacks, and present ones it assigns to neither side: reported,
//! never silently dropped).
//!
//! A sequence has two parts: its video frames (the reprojection's frame
//! log) and its keyframe (the `keyframe` stage's). Each is published or
//! incomplete on its own: a sequence whose COLMAP was refused is listed as
//! incomplete for its video and still has its keyframe row; a keyframe-only
//! sequence (no video tasks) has only its keyframe row.

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use crate::domain::core::json::{write_json, write_text};
use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::report::Cause;
use crate::domain::reproject::release::FrameLog;
use crate::domain::split::assign::{
    FrameKind, ReleaseRow, RgbdPair, SplitOutcome, SplitParams, Subset,
};
use crate::domain::split::assign::{release_csv, split};

/// One sequence the split covers, as the stage resolved it.
pub struct SplitSource<'a> {
    pub seq: SequenceId,
    pub video: VideoSource<'a>,
    pub keyframe: KeyframeSource,
}

/// A sequence's video frames.
pub enum VideoSource<'a> {
    /// The pipeline has no video task for it (a keyframe-only sequence).
    Absent,
    /// A task of its failed or refused: its frames are left out of every
    /// list and reported.
    Incomplete(Cause),
    Published {
        /// The reprojection's frame log (which frames, their label scores).
        frame_log: PathBuf,
        /// Frame `f`'s row with every path; the label scores are filled here.
        row: Box<dyn Fn(FrameIndex) -> ReleaseRow + 'a>,
    },
}

/// A sequence's keyframe.
pub enum KeyframeSource {
    /// The pipeline has no keyframe stage.
    Absent,
    /// Its keyframe task failed: left out and reported.
    Incomplete(Cause),
    /// The keyframe's row.
    Published(Box<ReleaseRow>),
}

/// `splits/report.json`.
#[derive(Serialize)]
struct SplitReport {
    /// Sequences of the dataset that are not in the split because a task
    /// of theirs failed or refused, with the cause.
    incomplete: Vec<IncompleteSequence>,
    missing: Vec<String>,
    unassigned: Vec<String>,
    /// Frames per side, counted as the paper counts them (a keyframe-only
    /// sequence's keyframe counts 1; `domain::split::assign`).
    train_pairs: usize,
    val_pairs: usize,
    /// Rows of each kind in the lists.
    train_keyframes: usize,
    val_keyframes: usize,
    train_video_frames: usize,
    val_video_frames: usize,
}

#[derive(Serialize)]
struct IncompleteSequence {
    sequence: String,
    /// What is left out: `video` (its frames) or `keyframe`.
    part: FrameKind,
    /// `colmap failed: <first line of the reason>`.
    line: String,
    cause: Cause,
}

/// Splits the published frames of `sources` and writes the split's files
/// below `out`; returns the split.
pub fn run(
    out: &Path,
    params: &SplitParams,
    sources: &[SplitSource],
) -> anyhow::Result<SplitOutcome> {
    let mut pairs = Vec::new();
    let mut rows = Vec::new();
    let mut incomplete = Vec::new();
    for src in sources {
        let seq = src.seq;
        let mut report = |part, cause: &Cause| {
            incomplete.push(IncompleteSequence {
                sequence: seq.rel_dir(),
                part,
                line: cause.line(),
                cause: cause.clone(),
            })
        };
        match &src.keyframe {
            KeyframeSource::Absent => {}
            KeyframeSource::Incomplete(cause) => report(FrameKind::Keyframe, cause),
            KeyframeSource::Published(row) => rows.push((**row).clone()),
        }
        match &src.video {
            VideoSource::Absent => {}
            VideoSource::Incomplete(cause) => report(FrameKind::Video, cause),
            VideoSource::Published { frame_log, row } => {
                let log = FrameLog::read(frame_log)?;
                for f in log.registered() {
                    let quality = log.quality().get(&f);
                    rows.push(ReleaseRow {
                        label_score_corrected: quality.and_then(|q| q.corrected),
                        label_score_original: quality.and_then(|q| q.original),
                        ..row(f)
                    });
                }
            }
        }
    }
    for row in &rows {
        pairs.push(RgbdPair {
            sequence: row.sequence,
            kind: row.kind,
            frame: row.frame,
            image: row.image.clone(),
            depth: row.release_depth.clone(),
        });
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
    write_text(&dir.join("train.txt"), &outcome.train_txt)?;
    write_text(&dir.join("val.txt"), &outcome.val_txt)?;
    write_text(&dir.join("counts.csv"), outcome.counts_csv())?;
    for (subset, name) in [(Subset::Train, "train.csv"), (Subset::Val, "val.csv")] {
        write_text(&dir.join(name), release_csv(&outcome, &rows, subset))?;
    }
    write_text(&dir.join("counts.md"), outcome.counts_markdown())?;
    let report = SplitReport {
        incomplete,
        missing: outcome.missing.iter().map(SequenceId::rel_dir).collect(),
        unassigned: outcome.unassigned.iter().map(SequenceId::rel_dir).collect(),
        train_pairs: outcome.total(Some(Subset::Train)),
        val_pairs: outcome.total(Some(Subset::Val)),
        train_keyframes: outcome.rows_of(Some(Subset::Train), FrameKind::Keyframe),
        val_keyframes: outcome.rows_of(Some(Subset::Val), FrameKind::Keyframe),
        train_video_frames: outcome.rows_of(Some(Subset::Train), FrameKind::Video),
        val_video_frames: outcome.rows_of(Some(Subset::Val), FrameKind::Video),
    };
    write_json(&dir.join("report.json"), &report)?;
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::reproject::release::LabelQuality;

    fn row(seq: SequenceId, f: FrameIndex) -> ReleaseRow {
        let p = |name: &str| format!("{}/{name}{}", seq.rel_dir(), f.padded());
        ReleaseRow {
            sequence: seq,
            frame: f,
            kind: FrameKind::Video,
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
            image_right: String::new(),
        }
    }

    #[test]
    fn published_frames_and_keyframes_are_split_and_incomplete_parts_reported() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b, c, d) = (
            SequenceId::new(1, 1),
            SequenceId::new(1, 2),
            SequenceId::new(2, 1),
            SequenceId::new(2, 5),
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
        let kf_row = |seq: SequenceId| ReleaseRow {
            kind: FrameKind::Keyframe,
            image: format!("{}/keyframe/left.png", seq.rel_dir()),
            release_depth: format!("{}/keyframe/depth.exr", seq.rel_dir()),
            ..row(seq, FrameIndex(0))
        };
        let mut sources: Vec<SplitSource> = logs
            .into_iter()
            .map(|(seq, frame_log)| SplitSource {
                seq,
                video: VideoSource::Published {
                    frame_log,
                    row: Box::new(move |f| row(seq, f)),
                },
                keyframe: KeyframeSource::Absent,
            })
            .collect();
        // a's keyframe is published; b's failed.
        sources[0].keyframe = KeyframeSource::Published(Box::new(kf_row(a)));
        let kf_cause = Cause {
            task: "keyframe/dataset_1/keyframe_2".to_string(),
            stage: "keyframe".to_string(),
            status: "failed".to_string(),
            reason: "bad tiff".to_string(),
        };
        sources[1].keyframe = KeyframeSource::Incomplete(kf_cause);
        let cause = Cause {
            task: "colmap/dataset_2/keyframe_1".to_string(),
            stage: "colmap".to_string(),
            status: "failed".to_string(),
            reason: "no model\nmore".to_string(),
        };
        // c: refused video, published keyframe; d: keyframe only.
        sources.push(SplitSource {
            seq: c,
            video: VideoSource::Incomplete(cause),
            keyframe: KeyframeSource::Published(Box::new(kf_row(c))),
        });
        sources.push(SplitSource {
            seq: d,
            video: VideoSource::Absent,
            keyframe: KeyframeSource::Published(Box::new(kf_row(d))),
        });
        let params = SplitParams::Lists {
            train: vec![a],
            val: vec![b, c, d],
        };
        let outcome = run(dir.path(), &params, &sources).unwrap();
        // The refused c and the keyframe-only d are in the split by their keyframes.
        assert!(outcome.missing.is_empty(), "{:?}", outcome.missing);
        let splits = dir.path().join("splits");
        let train = std::fs::read_to_string(splits.join("train.txt")).unwrap();
        assert_eq!(
            train,
            "dataset_1/keyframe_1 000000 dataset_1/keyframe_1/keyframe/left.png dataset_1/keyframe_1/keyframe/depth.exr\n\
             dataset_1/keyframe_1 000000 dataset_1/keyframe_1/rgb000000 dataset_1/keyframe_1/depth000000\n"
        );
        let val_csv = std::fs::read_to_string(splits.join("val.csv")).unwrap();
        let lines: Vec<&str> = val_csv.lines().collect();
        assert!(
            lines[0].ends_with(",label_score_original,kind,image_right"),
            "{}",
            lines[0]
        );
        assert_eq!(lines.len(), 4, "{val_csv}");
        assert!(
            lines[1].starts_with("dataset_1/keyframe_2,000001,"),
            "{}",
            lines[1]
        );
        assert!(
            lines[1].ends_with(",intrinsics.yaml,0.5,,video,"),
            "{}",
            lines[1]
        );
        for (line, seq) in [(lines[2], c), (lines[3], d)] {
            assert!(
                line.starts_with(&format!("{},000000,", seq.rel_dir())),
                "{line}"
            );
            assert!(line.ends_with(",keyframe,"), "{line}");
        }
        let report: serde_json::Value =
            crate::domain::core::json::read_json(&splits.join("report.json")).unwrap();
        let incomplete = report["incomplete"].as_array().unwrap();
        assert_eq!(incomplete.len(), 2, "{report:#}");
        assert_eq!(incomplete[0]["line"], "keyframe failed: bad tiff");
        assert_eq!(incomplete[0]["part"], "keyframe");
        assert_eq!(incomplete[1]["line"], "colmap failed: no model");
        assert_eq!(incomplete[1]["sequence"], "dataset_2/keyframe_1");
        assert_eq!(incomplete[1]["part"], "video");
        let n = |k: &str| report[k].as_u64().unwrap();
        assert_eq!((n("train_pairs"), n("val_pairs")), (1, 3));
        assert_eq!((n("train_keyframes"), n("val_keyframes")), (1, 2));
        assert_eq!((n("train_video_frames"), n("val_video_frames")), (1, 1));
        let counts = std::fs::read_to_string(splits.join("counts.csv")).unwrap();
        assert!(counts.contains("\n2_1,1,val\n2_5,1,val\n"), "{counts}");
        for name in ["counts.csv", "counts.md", "val.txt", "train.csv"] {
            assert!(splits.join(name).is_file(), "{name}");
        }
    }
}
