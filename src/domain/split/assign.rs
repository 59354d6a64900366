//! The published train/validation split of the corrected RGB-D pairs and its
//! per-sequence counts table.
//!
//! Splits are always by sequence, never by frame: neighbouring video frames
//! are near-duplicates, so frames of one sequence on both sides would leak
//! validation data into training. Presets:
//! - `paper`: the suggested split of the SCARED-C paper (Han et al.,
//!   appendix, table "Suggested train and validation split"; datasets 4 and 5
//!   are excluded there for their poor calibration, so here they come out
//!   unassigned);
//! - `lists`: explicit train and validation lists;
//! - `ratio`: a seeded split of the sequences present, aiming at a fraction
//!   of *pairs* in validation (the paper's split is "approximately 70-30" in
//!   frames).
//!
//! Listed sequences that have no pair are reported as missing and present
//! sequences in neither list as unassigned; neither is silently dropped.
//!
//! # `splits/train.txt`, `splits/val.txt`
//! One pair per line, sorted by sequence then frame, four fields separated
//! by one space, `\n` after every line:
//!
//! ```text
//! dataset_1/keyframe_1 000042 dataset_1/keyframe_1/rgb_frames/frame000042.png dataset_1/keyframe_1/depth/depth000042.exr
//! ```
//!
//! sequence (`dataset_N/keyframe_M`), SCARED's 0-based frame index (`%06d`),
//! the image path and the depth path, both relative to the dataset root as
//! given by the caller (they may not be empty, absolute or contain
//! whitespace, so the format needs no quoting).
//!
//! A sequence's keyframe (SCARED's structured-light pair, published for
//! every sequence whose keyframe files are valid: `domain::keyframe::release`)
//! is a row too, first in its sequence, with frame `000000` (the keyframe
//! is the reference of SCARED's poses) and its own paths below
//! `SEQ/keyframe/`; the CSVs' `kind` column tells it from a video frame 0.
//!
//! # `splits/train.csv`, `splits/val.csv`
//! The same frames, one row each with every file of the frame and its label
//! scores, under the header [`RELEASE_CSV_COLUMNS`]: the rectified stereo
//! pair, its depth, disparity and mask and the sequence's
//! `rectification.yaml` (empty when the pipeline has no `stereo` stage),
//! then the release's unrectified image, depth EXR, scene points,
//! `frame_data` and `intrinsics.yaml`, the corrected and original label
//! scores (empty where unscored), the row's `kind` (`keyframe` or
//! `video`), and last `image_right`, the unrectified right video frame
//! (`SEQ/frames/right/`, with a stereo stage). A path the release does not
//! publish is empty: a compact release (the default profile,
//! `domain::reproject::release::ReleaseProfile`) has no `left`, `right`,
//! `depth` or `scene_points` for a video frame; the loader makes them from
//! `image`/`image_right`, `rectification.yaml`, `disparity`, `release_depth`
//! and `intrinsics`. A keyframe row has every stereo field (the keyframe stage
//! rectifies it), no label scores and no `frame_data` (its pose is the
//! identity: it is the keyframe). Paths as in the lists; no field needs
//! quoting.
//!
//! # Counts table
//! CSV (`sequence,frames,split`, rows grouped by split in the order train,
//! val, unassigned, sequences in the paper's short form `1_2`, then `total`
//! rows per split and `total,N,train+val`) and Markdown in the layout of the
//! paper's table (train and validation side by side, totals, grand total).
//! Frames are counted as the paper's table counts them: a sequence's
//! published video frames, or 1 for a sequence that has none but its
//! keyframe (the keyframe-only 1_4, 1_5, 2_5, 3_5, 6_5, 7_5 count 1 each; a
//! video sequence's keyframe is not counted again beside its frames).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use serde::{Deserialize, Serialize};

use crate::domain::core::types::{FrameIndex, SequenceId};

/// What a row of the split is: a sequence's keyframe or one of its video
/// frames (keyframes sort first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameKind {
    Keyframe,
    Video,
}

impl fmt::Display for FrameKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FrameKind::Keyframe => "keyframe",
            FrameKind::Video => "video",
        })
    }
}

/// One RGB-D pair as it goes into a split file.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct RgbdPair {
    pub sequence: SequenceId,
    pub kind: FrameKind,
    pub frame: FrameIndex,
    /// Image path relative to the dataset root.
    pub image: String,
    /// Depth path relative to the dataset root.
    pub depth: String,
}

/// The header of `splits/{train,val}.csv`.
pub const RELEASE_CSV_COLUMNS: [&str; 17] = [
    "sequence",
    "frame",
    "left",
    "right",
    "depth",
    "disparity",
    "mask",
    "rectification",
    "image",
    "release_depth",
    "scene_points",
    "frame_data",
    "intrinsics",
    "label_score_corrected",
    "label_score_original",
    "kind",
    "image_right",
];

/// One row of `splits/{train,val}.csv`: every file of a published frame
/// (see the module doc; stereo fields empty without a stereo release).
#[derive(Clone, Debug, PartialEq)]
pub struct ReleaseRow {
    pub sequence: SequenceId,
    pub frame: FrameIndex,
    pub kind: FrameKind,
    pub left: String,
    pub right: String,
    pub depth: String,
    pub disparity: String,
    pub mask: String,
    pub rectification: String,
    pub image: String,
    pub release_depth: String,
    pub scene_points: String,
    pub frame_data: String,
    pub intrinsics: String,
    pub label_score_corrected: Option<f64>,
    pub label_score_original: Option<f64>,
    /// The frames stage's unrectified right video frame (with a stereo
    /// stage, which reads it; empty for a keyframe row): what a compact
    /// release's rectified right image is made from.
    pub image_right: String,
}

impl ReleaseRow {
    /// Empties every path the release does not publish (`published` says
    /// which do): a compact release has no scene points, stereo depth or
    /// rectified pair, and a row names only files that are there.
    pub fn retain_paths(mut self, published: impl Fn(&str) -> bool) -> Self {
        for p in [
            &mut self.left,
            &mut self.right,
            &mut self.depth,
            &mut self.disparity,
            &mut self.mask,
            &mut self.rectification,
            &mut self.image,
            &mut self.release_depth,
            &mut self.scene_points,
            &mut self.frame_data,
            &mut self.intrinsics,
        ] {
            if !p.is_empty() && !published(p) {
                p.clear();
            }
        }
        self
    }

    fn fields(&self) -> Vec<String> {
        let score = |s: Option<f64>| s.map(|v| v.to_string()).unwrap_or_default();
        vec![
            self.sequence.rel_dir(),
            self.frame.padded(),
            self.left.clone(),
            self.right.clone(),
            self.depth.clone(),
            self.disparity.clone(),
            self.mask.clone(),
            self.rectification.clone(),
            self.image.clone(),
            self.release_depth.clone(),
            self.scene_points.clone(),
            self.frame_data.clone(),
            self.intrinsics.clone(),
            score(self.label_score_corrected),
            score(self.label_score_original),
            self.kind.to_string(),
            self.image_right.clone(),
        ]
    }
}

/// `splits/{train,val}.csv` for `subset`: the header, then the rows of the
/// sequences `outcome` put in `subset`, by sequence and frame.
pub(super) fn release_csv(outcome: &SplitOutcome, rows: &[ReleaseRow], subset: Subset) -> String {
    let mut out = RELEASE_CSV_COLUMNS.join(",");
    out.push('\n');
    let mut picked: Vec<&ReleaseRow> = rows
        .iter()
        .filter(|r| outcome.subset_of(r.sequence) == Some(subset))
        .collect();
    picked.sort_by_key(|r| (r.sequence, r.kind, r.frame));
    for r in picked {
        out.push_str(&r.fields().join(","));
        out.push('\n');
    }
    out
}

/// How to split (the `split` stage's `[params]`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(tag = "preset", rename_all = "snake_case", deny_unknown_fields)]
pub enum SplitParams {
    /// The SCARED-C paper's suggested split.
    #[default]
    Paper,
    /// Explicit lists of sequences (`"1_2"` or `"dataset_1/keyframe_2"`).
    Lists {
        #[serde(with = "sequence_names")]
        train: Vec<SequenceId>,
        #[serde(with = "sequence_names")]
        val: Vec<SequenceId>,
    },
    /// Sequences in a seeded pseudo-random order go to validation while that
    /// brings its share of pairs closer to `val_fraction` (in [0, 1]).
    Ratio { val_fraction: f64, seed: u64 },
}

const fn seq(dataset: u32, keyframe: u32) -> SequenceId {
    SequenceId { dataset, keyframe }
}

/// The SCARED-C paper's train sequences (appendix table).
pub(super) const PAPER_TRAIN: [SequenceId; 12] = [
    seq(1, 1),
    seq(1, 3),
    seq(2, 2),
    seq(2, 4),
    seq(3, 1),
    seq(3, 2),
    seq(3, 3),
    seq(6, 1),
    seq(6, 2),
    seq(6, 3),
    seq(7, 1),
    seq(7, 4),
];

/// The SCARED-C paper's validation sequences (appendix table).
pub(super) const PAPER_VAL: [SequenceId; 13] = [
    seq(1, 2),
    seq(1, 4),
    seq(1, 5),
    seq(2, 1),
    seq(2, 3),
    seq(2, 5),
    seq(3, 4),
    seq(3, 5),
    seq(6, 4),
    seq(6, 5),
    seq(7, 2),
    seq(7, 3),
    seq(7, 5),
];

/// The SCARED-C paper's frames per sequence (Han et al., SCARED-C, appendix
/// table "Suggested train and validation split": 12,330 train + 4,805
/// validation = 17,135), as data so that a run's counts can stand beside
/// them (the release summary and the report). Keyframe-only sequences count 1.
pub const PAPER_FRAMES: [(SequenceId, usize); 25] = [
    (seq(1, 1), 197),
    (seq(1, 3), 471),
    (seq(2, 2), 1033),
    (seq(2, 4), 2114),
    (seq(3, 1), 329),
    (seq(3, 2), 1597),
    (seq(3, 3), 448),
    (seq(6, 1), 637),
    (seq(6, 2), 1087),
    (seq(6, 3), 1573),
    (seq(7, 1), 647),
    (seq(7, 4), 2197),
    (seq(1, 2), 280),
    (seq(1, 4), 1),
    (seq(1, 5), 1),
    (seq(2, 1), 11),
    (seq(2, 3), 1102),
    (seq(2, 5), 1),
    (seq(3, 4), 834),
    (seq(3, 5), 1),
    (seq(6, 4), 1360),
    (seq(6, 5), 1),
    (seq(7, 2), 628),
    (seq(7, 3), 584),
    (seq(7, 5), 1),
];

/// The paper's frame count of `seq` (`None`: not in its table).
pub fn paper_frames(seq: SequenceId) -> Option<usize> {
    PAPER_FRAMES
        .iter()
        .find(|(s, _)| *s == seq)
        .map(|(_, n)| *n)
}

/// Which split file a sequence's pairs go to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Subset {
    Train,
    Val,
}

impl fmt::Display for Subset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Subset::Train => "train",
            Subset::Val => "val",
        })
    }
}

/// Why a split could not be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SplitError {
    #[error(
        "{sequence} frame {frame}: {what} path {path:?} is empty, absolute or contains whitespace"
    )]
    BadPath {
        sequence: SequenceId,
        frame: FrameIndex,
        what: &'static str,
        path: String,
    },
    #[error("{sequence} {kind} frame {frame} appears more than once")]
    DuplicatePair {
        sequence: SequenceId,
        kind: FrameKind,
        frame: FrameIndex,
    },
    #[error("{0} is in both the train and the validation list")]
    InBothLists(SequenceId),
    #[error("val_fraction must be in [0, 1] (got {0})")]
    BadFraction(f64),
}

/// One row of the counts table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SequenceCount {
    pub sequence: SequenceId,
    /// As the paper counts: the video frames, or the keyframe when the
    /// sequence has no video frame (see the module doc).
    pub frames: usize,
    /// Rows of each kind in the lists.
    pub video: usize,
    pub keyframes: usize,
    /// `None`: present but in neither list.
    pub subset: Option<Subset>,
}

/// The split files' content and what the split could not place.
#[derive(Clone, Debug, PartialEq)]
pub struct SplitOutcome {
    /// Content of `splits/train.txt`.
    pub train_txt: String,
    /// Content of `splits/val.txt`.
    pub val_txt: String,
    /// Every sequence that has pairs, sorted.
    pub counts: Vec<SequenceCount>,
    /// Listed sequences with no pair, sorted.
    pub missing: Vec<SequenceId>,
    /// Sequences with pairs in neither list, sorted (their pairs are in no
    /// split file).
    pub unassigned: Vec<SequenceId>,
}

/// Splits `pairs` (any order) by sequence.
pub fn split(pairs: &[RgbdPair], params: &SplitParams) -> Result<SplitOutcome, SplitError> {
    let mut by_seq: BTreeMap<SequenceId, Vec<&RgbdPair>> = BTreeMap::new();
    for p in pairs {
        for (what, path) in [("image", &p.image), ("depth", &p.depth)] {
            if path.is_empty() || path.starts_with('/') || path.contains(char::is_whitespace) {
                return Err(SplitError::BadPath {
                    sequence: p.sequence,
                    frame: p.frame,
                    what,
                    path: path.clone(),
                });
            }
        }
        by_seq.entry(p.sequence).or_default().push(p);
    }
    for list in by_seq.values_mut() {
        list.sort();
        let same = |w: &[&RgbdPair]| w[0].kind == w[1].kind && w[0].frame == w[1].frame;
        if let Some(w) = list.windows(2).find(|w| same(w)) {
            return Err(SplitError::DuplicatePair {
                sequence: w[0].sequence,
                kind: w[0].kind,
                frame: w[0].frame,
            });
        }
    }
    let of_kind = |list: &[&RgbdPair], kind| list.iter().filter(|p| p.kind == kind).count();
    let kinds: BTreeMap<SequenceId, (usize, usize)> = by_seq
        .iter()
        .map(|(s, v)| {
            (
                *s,
                (
                    of_kind(v, FrameKind::Video),
                    of_kind(v, FrameKind::Keyframe),
                ),
            )
        })
        .collect();
    let frames: BTreeMap<SequenceId, usize> = kinds
        .iter()
        .map(|(s, &(video, keyframes))| (*s, if video > 0 { video } else { keyframes }))
        .collect();
    let (assigned, listed) = assign(&frames, params)?;
    let missing = listed
        .into_iter()
        .filter(|s| !frames.contains_key(s))
        .collect();
    let counts: Vec<SequenceCount> = frames
        .iter()
        .map(|(&sequence, &frames)| SequenceCount {
            sequence,
            frames,
            video: kinds[&sequence].0,
            keyframes: kinds[&sequence].1,
            subset: assigned.get(&sequence).copied(),
        })
        .collect();
    let unassigned = counts
        .iter()
        .filter(|c| c.subset.is_none())
        .map(|c| c.sequence)
        .collect();
    let lines = |subset: Subset| -> String {
        let mut out = String::new();
        for (seq, list) in &by_seq {
            if assigned.get(seq) == Some(&subset) {
                for p in list {
                    out.push_str(&format!(
                        "{} {} {} {}\n",
                        seq.rel_dir(),
                        p.frame.padded(),
                        p.image,
                        p.depth
                    ));
                }
            }
        }
        out
    };
    Ok(SplitOutcome {
        train_txt: lines(Subset::Train),
        val_txt: lines(Subset::Val),
        counts,
        missing,
        unassigned,
    })
}

/// The subset of each assigned present sequence, and every sequence the
/// params name (to report the missing ones).
fn assign(
    frames: &BTreeMap<SequenceId, usize>,
    params: &SplitParams,
) -> Result<(BTreeMap<SequenceId, Subset>, BTreeSet<SequenceId>), SplitError> {
    let from_lists = |train: &[SequenceId], val: &[SequenceId]| {
        let mut subset = BTreeMap::new();
        for (list, s) in [(train, Subset::Train), (val, Subset::Val)] {
            for &seq in list {
                if subset.insert(seq, s).is_some_and(|old| old != s) {
                    return Err(SplitError::InBothLists(seq));
                }
            }
        }
        let listed: BTreeSet<SequenceId> = subset.keys().copied().collect();
        subset.retain(|seq, _| frames.contains_key(seq));
        Ok((subset, listed))
    };
    match params {
        SplitParams::Paper => from_lists(&PAPER_TRAIN, &PAPER_VAL),
        SplitParams::Lists { train, val } => from_lists(train, val),
        SplitParams::Ratio { val_fraction, seed } => {
            if !(0.0..=1.0).contains(val_fraction) {
                return Err(SplitError::BadFraction(*val_fraction));
            }
            Ok((ratio_split(frames, *val_fraction, *seed), BTreeSet::new()))
        }
    }
}

/// Visits sequences in the order of a keyed hash (blake3 of the seed and the
/// sequence name: the order depends only on the seed and the names, not on
/// which other sequences exist) and puts each in validation when that brings
/// the validation share of pairs closer to `val_fraction`.
fn ratio_split(
    frames: &BTreeMap<SequenceId, usize>,
    val_fraction: f64,
    seed: u64,
) -> BTreeMap<SequenceId, Subset> {
    let mut order: Vec<(u64, SequenceId)> = frames
        .keys()
        .map(|&seq| {
            let mut h = blake3::Hasher::new();
            h.update(&seed.to_le_bytes());
            h.update(seq.rel_dir().as_bytes());
            let bytes: [u8; 8] = h.finalize().as_bytes()[..8].try_into().expect("8 bytes");
            (u64::from_le_bytes(bytes), seq)
        })
        .collect();
    order.sort();
    let target = val_fraction * frames.values().sum::<usize>() as f64;
    let mut val = 0.0;
    order
        .into_iter()
        .map(|(_, seq)| {
            let n = frames[&seq] as f64;
            if (val + n - target).abs() < (val - target).abs() {
                val += n;
                (seq, Subset::Val)
            } else {
                (seq, Subset::Train)
            }
        })
        .collect()
}

impl SplitOutcome {
    /// The subset `seq` went to (`None`: unassigned or absent).
    pub fn subset_of(&self, seq: SequenceId) -> Option<Subset> {
        self.counts
            .iter()
            .find(|c| c.sequence == seq)
            .and_then(|c| c.subset)
    }

    /// Number of frames in `subset` (`None` = unassigned), as the paper
    /// counts them (see the module doc).
    pub fn total(&self, subset: Option<Subset>) -> usize {
        self.counts
            .iter()
            .filter(|c| c.subset == subset)
            .map(|c| c.frames)
            .sum()
    }

    /// Rows of `kind` in `subset`'s list.
    pub fn rows_of(&self, subset: Option<Subset>, kind: FrameKind) -> usize {
        self.counts
            .iter()
            .filter(|c| c.subset == subset)
            .map(|c| match kind {
                FrameKind::Video => c.video,
                FrameKind::Keyframe => c.keyframes,
            })
            .sum()
    }

    fn rows(&self, subset: Option<Subset>) -> impl Iterator<Item = &SequenceCount> {
        self.counts.iter().filter(move |c| c.subset == subset)
    }

    /// The counts table as CSV (see the module doc).
    pub fn counts_csv(&self) -> String {
        let mut out = String::from("sequence,frames,split\n");
        let groups = [
            (Some(Subset::Train), "train"),
            (Some(Subset::Val), "val"),
            (None, "unassigned"),
        ];
        for (subset, name) in groups {
            for c in self.rows(subset) {
                out.push_str(&format!("{},{},{name}\n", c.sequence.short(), c.frames));
            }
        }
        for (subset, name) in groups {
            if subset.is_some() || !self.unassigned.is_empty() {
                out.push_str(&format!("total,{},{name}\n", self.total(subset)));
            }
        }
        let both = self.total(Some(Subset::Train)) + self.total(Some(Subset::Val));
        out.push_str(&format!("total,{both},train+val\n"));
        out
    }

    /// The counts table as Markdown, laid out like the paper's table, with
    /// unassigned and missing sequences listed below it.
    pub fn counts_markdown(&self) -> String {
        let train: Vec<_> = self.rows(Some(Subset::Train)).collect();
        let val: Vec<_> = self.rows(Some(Subset::Val)).collect();
        let cell = |c: Option<&&SequenceCount>| match c {
            Some(c) => (c.sequence.short(), thousands(c.frames)),
            None => (String::new(), String::new()),
        };
        let mut out =
            String::from("| Train seq | Frames | Validation seq | Frames |\n|:--|--:|:--|--:|\n");
        for i in 0..train.len().max(val.len()) {
            let ((ts, tf), (vs, vf)) = (cell(train.get(i)), cell(val.get(i)));
            out.push_str(&format!("| {ts} | {tf} | {vs} | {vf} |\n"));
        }
        let (t, v) = (
            self.total(Some(Subset::Train)),
            self.total(Some(Subset::Val)),
        );
        out.push_str(&format!(
            "| **Total** | **{}** | **Total** | **{}** |\n\n**Grand total: {}**\n",
            thousands(t),
            thousands(v),
            thousands(t + v)
        ));
        if !self.unassigned.is_empty() {
            let list: Vec<String> = self
                .rows(None)
                .map(|c| format!("{} ({})", c.sequence.short(), thousands(c.frames)))
                .collect();
            out.push_str(&format!(
                "\nUnassigned (in no split): {}\n",
                list.join(", ")
            ));
        }
        if !self.missing.is_empty() {
            let list: Vec<String> = self.missing.iter().map(SequenceId::short).collect();
            out.push_str(&format!(
                "\nMissing (listed, no pairs): {}\n",
                list.join(", ")
            ));
        }
        out
    }
}

/// `12330` as `12,330`, as the paper prints counts.
fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// Sequence lists in config as strings (`"1_2"` or `"dataset_1/keyframe_2"`).
mod sequence_names {
    use serde::de::Error;
    use serde::{Deserialize, Deserializer, Serializer};

    use crate::domain::core::types::SequenceId;

    pub fn serialize<S: Serializer>(list: &[SequenceId], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(list.iter().map(SequenceId::short))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<SequenceId>, D::Error> {
        Vec::<String>::deserialize(d)?
            .iter()
            .map(|name| {
                SequenceId::parse(name).ok_or_else(|| {
                    D::Error::custom(format!(
                        "invalid sequence {name:?}, expected like \"1_2\" or \"dataset_1/keyframe_2\""
                    ))
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's table: (sequence, registered frames).
    const PAPER_COUNTS: [((u32, u32), usize); 25] = [
        ((1, 1), 197),
        ((1, 3), 471),
        ((2, 2), 1033),
        ((2, 4), 2114),
        ((3, 1), 329),
        ((3, 2), 1597),
        ((3, 3), 448),
        ((6, 1), 637),
        ((6, 2), 1087),
        ((6, 3), 1573),
        ((7, 1), 647),
        ((7, 4), 2197),
        ((1, 2), 280),
        ((1, 4), 1),
        ((1, 5), 1),
        ((2, 1), 11),
        ((2, 3), 1102),
        ((2, 5), 1),
        ((3, 4), 834),
        ((3, 5), 1),
        ((6, 4), 1360),
        ((6, 5), 1),
        ((7, 2), 628),
        ((7, 3), 584),
        ((7, 5), 1),
    ];

    fn pair(d: u32, k: u32, f: u32) -> RgbdPair {
        let seq = SequenceId::new(d, k);
        RgbdPair {
            sequence: seq,
            kind: FrameKind::Video,
            frame: FrameIndex(f),
            image: format!("{}/rgb_frames/frame{:06}.png", seq.rel_dir(), f),
            depth: format!("{}/depth/depth{:06}.exr", seq.rel_dir(), f),
        }
    }

    fn keyframe_pair(d: u32, k: u32) -> RgbdPair {
        let seq = SequenceId::new(d, k);
        RgbdPair {
            sequence: seq,
            kind: FrameKind::Keyframe,
            frame: FrameIndex(0),
            image: format!("{}/keyframe/left.png", seq.rel_dir()),
            depth: format!("{}/keyframe/depth.exr", seq.rel_dir()),
        }
    }

    /// As the release has them: a keyframe row for every sequence, video
    /// rows for those with more than the one frame the paper counts.
    fn release_pairs(counts: &[((u32, u32), usize)]) -> Vec<RgbdPair> {
        let mut v = pairs(
            &counts
                .iter()
                .copied()
                .filter(|c| c.1 > 1)
                .collect::<Vec<_>>(),
        );
        v.extend(counts.iter().map(|&((d, k), _)| keyframe_pair(d, k)));
        v.reverse();
        v
    }

    fn pairs(counts: &[((u32, u32), usize)]) -> Vec<RgbdPair> {
        // Reverse order, to check the output is sorted whatever comes in.
        let mut v: Vec<RgbdPair> = counts
            .iter()
            .flat_map(|&((d, k), n)| (0..n as u32).map(move |f| pair(d, k, f)))
            .collect();
        v.reverse();
        v
    }

    fn lines_of(txt: &str) -> Vec<&str> {
        txt.lines().collect()
    }

    #[test]
    fn the_papers_frame_table_sums_to_its_totals() {
        let train: usize = PAPER_TRAIN.iter().map(|s| paper_frames(*s).unwrap()).sum();
        let val: usize = PAPER_VAL.iter().map(|s| paper_frames(*s).unwrap()).sum();
        assert_eq!((train, val, train + val), (12_330, 4_805, 17_135));
        for ((d, k), n) in PAPER_COUNTS {
            assert_eq!(paper_frames(SequenceId::new(d, k)), Some(n));
        }
        assert_eq!(paper_frames(SequenceId::new(4, 1)), None);
    }

    #[test]
    fn paper_preset_reproduces_the_paper_table() {
        let out = split(&pairs(&PAPER_COUNTS), &SplitParams::Paper).unwrap();
        assert!(out.missing.is_empty() && out.unassigned.is_empty());
        assert_eq!(out.total(Some(Subset::Train)), 12_330);
        assert_eq!(out.total(Some(Subset::Val)), 4_805);
        assert_eq!(lines_of(&out.train_txt).len(), 12_330);
        assert_eq!(lines_of(&out.val_txt).len(), 4_805);
        let md = out.counts_markdown();
        assert!(md.starts_with("| Train seq | Frames | Validation seq | Frames |\n|:--|--:|:--|--:|\n| 1_1 | 197 | 1_2 | 280 |\n"));
        assert!(md.contains("| 2_2 | 1,033 | 1_5 | 1 |\n"));
        assert!(md.contains("|  |  | 7_5 | 1 |\n| **Total** | **12,330** | **Total** | **4,805** |\n\n**Grand total: 17,135**\n"));
        let csv = out.counts_csv();
        assert!(csv.starts_with("sequence,frames,split\n1_1,197,train\n1_3,471,train\n"));
        assert!(csv.contains("7_4,2197,train\n1_2,280,val\n"));
        assert!(
            csv.ends_with("7_5,1,val\ntotal,12330,train\ntotal,4805,val\ntotal,17135,train+val\n")
        );
        assert_eq!(csv.lines().count(), 1 + 25 + 3);
    }

    #[test]
    fn keyframe_rows_count_as_the_paper_counts_them() {
        // Every sequence has its keyframe row; the keyframe-only ones count
        // 1 frame each, a video sequence its video frames alone.
        let out = split(&release_pairs(&PAPER_COUNTS), &SplitParams::Paper).unwrap();
        assert_eq!(out.total(Some(Subset::Train)), 12_330);
        assert_eq!(out.total(Some(Subset::Val)), 4_805);
        assert_eq!(out.rows_of(Some(Subset::Train), FrameKind::Keyframe), 12);
        assert_eq!(out.rows_of(Some(Subset::Val), FrameKind::Keyframe), 13);
        assert_eq!(out.rows_of(Some(Subset::Val), FrameKind::Video), 4_805 - 6);
        assert_eq!(lines_of(&out.train_txt).len(), 12_330 + 12);
        assert_eq!(lines_of(&out.val_txt).len(), 4_805 + 7);
        let c15 = out
            .counts
            .iter()
            .find(|c| c.sequence == SequenceId::new(1, 5));
        assert_eq!(
            c15.map(|c| (c.frames, c.video, c.keyframes)),
            Some((1, 0, 1))
        );
        assert!(out.counts_csv().contains("\n1_5,1,val\n2_1,11,val\n"));
        // The keyframe comes first in its sequence, beside video frame 0.
        let first: Vec<&str> = out.train_txt.lines().take(2).collect();
        assert_eq!(
            first,
            [
                "dataset_1/keyframe_1 000000 dataset_1/keyframe_1/keyframe/left.png dataset_1/keyframe_1/keyframe/depth.exr",
                "dataset_1/keyframe_1 000000 dataset_1/keyframe_1/rgb_frames/frame000000.png dataset_1/keyframe_1/depth/depth000000.exr",
            ]
        );
        let dup = [keyframe_pair(1, 4), keyframe_pair(1, 4)];
        assert!(matches!(
            split(&dup, &SplitParams::Paper),
            Err(SplitError::DuplicatePair {
                kind: FrameKind::Keyframe,
                ..
            })
        ));
    }

    #[test]
    fn split_lines_are_sorted_and_in_the_documented_format() {
        let out = split(
            &pairs(&[((1, 1), 3), ((3, 1), 2), ((1, 2), 2)]),
            &SplitParams::Paper,
        )
        .unwrap();
        assert_eq!(
            out.train_txt,
            "dataset_1/keyframe_1 000000 dataset_1/keyframe_1/rgb_frames/frame000000.png dataset_1/keyframe_1/depth/depth000000.exr\n\
             dataset_1/keyframe_1 000001 dataset_1/keyframe_1/rgb_frames/frame000001.png dataset_1/keyframe_1/depth/depth000001.exr\n\
             dataset_1/keyframe_1 000002 dataset_1/keyframe_1/rgb_frames/frame000002.png dataset_1/keyframe_1/depth/depth000002.exr\n\
             dataset_3/keyframe_1 000000 dataset_3/keyframe_1/rgb_frames/frame000000.png dataset_3/keyframe_1/depth/depth000000.exr\n\
             dataset_3/keyframe_1 000001 dataset_3/keyframe_1/rgb_frames/frame000001.png dataset_3/keyframe_1/depth/depth000001.exr\n"
        );
        assert_eq!(lines_of(&out.val_txt).len(), 2);
        assert!(out.val_txt.starts_with("dataset_1/keyframe_2 000000 "));
    }

    #[test]
    fn missing_and_unassigned_sequences_are_reported() {
        // Paper preset without 2_5 and 7_3, with datasets 4 and 5 present.
        let mut counts: Vec<_> = PAPER_COUNTS
            .iter()
            .copied()
            .filter(|&(s, _)| s != (2, 5) && s != (7, 3))
            .collect();
        counts.extend([((4, 1), 30), ((5, 2), 7)]);
        let out = split(&pairs(&counts), &SplitParams::Paper).unwrap();
        assert_eq!(
            out.missing,
            vec![SequenceId::new(2, 5), SequenceId::new(7, 3)]
        );
        assert_eq!(
            out.unassigned,
            vec![SequenceId::new(4, 1), SequenceId::new(5, 2)]
        );
        assert_eq!(out.total(None), 37);
        assert!(!out.train_txt.contains("dataset_4") && !out.val_txt.contains("dataset_4"));
        let csv = out.counts_csv();
        assert!(csv.contains("\n4_1,30,unassigned\n5_2,7,unassigned\n"));
        assert!(csv.ends_with(
            "total,12330,train\ntotal,4220,val\ntotal,37,unassigned\ntotal,16550,train+val\n"
        ));
        let md = out.counts_markdown();
        assert!(md.contains("\nUnassigned (in no split): 4_1 (30), 5_2 (7)\n"));
        assert!(md.ends_with("\nMissing (listed, no pairs): 2_5, 7_3\n"));
    }

    #[test]
    fn explicit_lists_assign_and_reject_overlap() {
        let params = SplitParams::Lists {
            train: vec![SequenceId::new(1, 2), SequenceId::new(9, 9)],
            val: vec![SequenceId::new(1, 1)],
        };
        let out = split(&pairs(&[((1, 1), 2), ((1, 2), 3), ((1, 3), 1)]), &params).unwrap();
        assert_eq!(out.total(Some(Subset::Train)), 3);
        assert_eq!(out.total(Some(Subset::Val)), 2);
        assert_eq!(out.missing, vec![SequenceId::new(9, 9)]);
        assert_eq!(out.unassigned, vec![SequenceId::new(1, 3)]);
        let both = SplitParams::Lists {
            train: vec![SequenceId::new(1, 2)],
            val: vec![SequenceId::new(1, 2)],
        };
        assert_eq!(
            split(&[], &both),
            Err(SplitError::InBothLists(SequenceId::new(1, 2)))
        );
    }

    #[test]
    fn ratio_split_is_by_sequence_deterministic_and_near_the_fraction() {
        let input = pairs(&PAPER_COUNTS);
        let params = SplitParams::Ratio {
            val_fraction: 0.3,
            seed: 7,
        };
        let a = split(&input, &params).unwrap();
        let mut shuffled = input.clone();
        shuffled.rotate_left(5000);
        assert_eq!(
            split(&shuffled, &params).unwrap(),
            a,
            "input order must not matter"
        );
        // Never straddles: each sequence's lines are all in one file.
        for &((d, k), _) in &PAPER_COUNTS {
            let tag = format!("{} ", SequenceId::new(d, k).rel_dir());
            let in_train = a.train_txt.lines().filter(|l| l.starts_with(&tag)).count();
            let in_val = a.val_txt.lines().filter(|l| l.starts_with(&tag)).count();
            assert!(in_train == 0 || in_val == 0, "{tag} straddles");
            assert_eq!(
                in_train + in_val,
                a.counts
                    .iter()
                    .find(|c| c.sequence == SequenceId::new(d, k))
                    .unwrap()
                    .frames
            );
        }
        assert!(a.unassigned.is_empty() && a.missing.is_empty());
        let val = a.total(Some(Subset::Val)) as f64 / 17_135.0;
        // The greedy pass can miss by at most one sequence's worth of pairs;
        // the largest is 2,197 of 17,135 (13 %), in practice much less.
        assert!((val - 0.3).abs() < 0.065, "validation share {val}");
        let other = split(
            &input,
            &SplitParams::Ratio {
                val_fraction: 0.3,
                seed: 8,
            },
        )
        .unwrap();
        assert_ne!(
            other.counts, a.counts,
            "a different seed should give a different split"
        );
        let all_train = split(
            &input,
            &SplitParams::Ratio {
                val_fraction: 0.0,
                seed: 7,
            },
        )
        .unwrap();
        assert_eq!(all_train.total(Some(Subset::Train)), 17_135);
        assert_eq!(
            split(
                &input,
                &SplitParams::Ratio {
                    val_fraction: 1.5,
                    seed: 7
                }
            ),
            Err(SplitError::BadFraction(1.5))
        );
    }

    #[test]
    fn bad_paths_and_duplicates_are_errors() {
        let mut p = pair(1, 1, 4);
        p.image = "dataset_1/keyframe_1/my frame.png".into();
        assert!(matches!(
            split(&[p], &SplitParams::Paper),
            Err(SplitError::BadPath { what: "image", .. })
        ));
        let mut p = pair(1, 1, 4);
        p.depth = "/abs/depth.exr".into();
        assert!(matches!(
            split(&[p], &SplitParams::Paper),
            Err(SplitError::BadPath { what: "depth", .. })
        ));
        let dup = [pair(1, 1, 4), pair(1, 1, 5), pair(1, 1, 4)];
        assert_eq!(
            split(&dup, &SplitParams::Paper),
            Err(SplitError::DuplicatePair {
                sequence: SequenceId::new(1, 1),
                kind: FrameKind::Video,
                frame: FrameIndex(4)
            })
        );
    }

    #[test]
    fn params_parse_from_toml() {
        let p: SplitParams = toml::from_str("preset = \"paper\"\n").unwrap();
        assert_eq!(p, SplitParams::Paper);
        let p: SplitParams = toml::from_str(
            "preset = \"lists\"\ntrain = [\"1_1\", \"dataset_2/keyframe_3\"]\nval = [\"7_5\"]\n",
        )
        .unwrap();
        assert_eq!(
            p,
            SplitParams::Lists {
                train: vec![SequenceId::new(1, 1), SequenceId::new(2, 3)],
                val: vec![SequenceId::new(7, 5)]
            }
        );
        let p: SplitParams =
            toml::from_str("preset = \"ratio\"\nval_fraction = 0.25\nseed = 3\n").unwrap();
        assert_eq!(
            p,
            SplitParams::Ratio {
                val_fraction: 0.25,
                seed: 3
            }
        );
        assert!(
            toml::from_str::<SplitParams>(
                "preset = \"ratio\"\nval_fraction = 0.25\nseed = 3\nshuffle = true\n"
            )
            .is_err()
        );
        assert!(
            toml::from_str::<SplitParams>("preset = \"lists\"\ntrain = [\"one\"]\nval = []\n")
                .is_err()
        );
        assert!(toml::from_str::<SplitParams>("preset = \"random\"\n").is_err());
        let round_trip = toml::to_string(&SplitParams::Lists {
            train: vec![SequenceId::new(3, 4)],
            val: vec![],
        })
        .unwrap();
        assert!(round_trip.contains("train = [\"3_4\"]"), "{round_trip}");
    }
}
