//! What an export reads of a release: the split (`splits/{train,val}.csv`,
//! `domain::split::assign`: one row per published frame, video frames of
//! non-refused sequences and every published keyframe), checked against
//! each sequence's `frame_log.json` (a video row must be a registered
//! frame), and per row the paths of the files the exports copy or convert:
//!
//! - video frame `f`: `SEQ/rgb_frames/frame%06d.png` (left),
//!   `SEQ/frames/right/%06d.png` (the raw right frame the `frames` stage
//!   extracted, when the release keeps it), `SEQ/depth/depth%06d.exr` or,
//!   for the original labels, `SEQ/original/depth/depth%06d.exr`,
//!   `SEQ/intrinsics.yaml`, `SEQ/frame_data/frame_data%06d.json`;
//! - keyframe: `SEQ/keyframe/{left,right}.png`, `depth.exr` (SCARED's
//!   structured light: the original and the corrected label alike),
//!   `intrinsics.yaml`, `keyframe.json` (its stereo baseline).
//!
//! Nothing else of the release is read: not `scene_points/` (the exports
//! derive X and Y from Z), not the stereo release.

use std::collections::btree_map::Entry;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use crate::domain::core::types::{FrameIndex, SequenceId};
use crate::domain::formats::error::FormatError;
use crate::domain::frames::video::frame_png_path;
use crate::domain::keyframe::release::KeyframePaths;
use crate::domain::reproject::release::{FrameLog, ReleasePaths};
use crate::domain::split::assign::{FrameKind, Subset};

/// Which depth label an export writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Labels {
    /// The release's corrected labels (`depth/`).
    Corrected,
    /// SCARED's own labels as the release keeps them (`original/depth/`).
    Original,
}

/// One published frame of the split, with the release files it is made of
/// (absolute paths).
#[derive(Clone, Debug, PartialEq)]
pub struct ExportFrame {
    pub sequence: SequenceId,
    pub frame: FrameIndex,
    pub kind: FrameKind,
    pub subset: Subset,
    pub left: PathBuf,
    /// `None` when the release does not keep the sequence's right frames.
    pub right: Option<PathBuf>,
    pub depth: PathBuf,
    pub intrinsics: PathBuf,
    /// Video frames only (a keyframe's pose is the identity).
    pub frame_data: Option<PathBuf>,
    /// Keyframes only: `keyframe.json`, for the baseline.
    pub keyframe_summary: Option<PathBuf>,
    pub label_score_corrected: Option<f64>,
    pub label_score_original: Option<f64>,
}

/// The frames of a release's split, train first, each side sorted by
/// sequence, kind (keyframe first) and frame, as the CSVs are.
#[derive(Clone, Debug, PartialEq)]
pub struct ReleaseFrames {
    pub frames: Vec<ExportFrame>,
    /// Rows whose right image the release does not keep (0 when every row has one).
    pub without_right: usize,
}

impl ReleaseFrames {
    /// Frames of one side, in split order.
    pub fn of(&self, subset: Subset) -> impl Iterator<Item = &ExportFrame> {
        self.frames.iter().filter(move |f| f.subset == subset)
    }

    /// Does every frame have its right image?
    pub fn has_right(&self) -> bool {
        self.without_right == 0 && !self.frames.is_empty()
    }
}

/// Why a release cannot be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    Format(#[from] FormatError),
    #[error("{path}: line {line}: {message}", path = .path.display())]
    Csv {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error(
        "{path}: {sequence} frame {frame} is in the split but not a registered frame of its frame log (is the split stale? rerun `scaredc run`)",
        path = .path.display()
    )]
    NotRegistered {
        path: PathBuf,
        sequence: SequenceId,
        frame: FrameIndex,
    },
    #[error("{}: missing, a file the export reads{hint}", .path.display())]
    Missing { path: PathBuf, hint: String },
    #[error("{}: {message}", .path.display())]
    Invalid { path: PathBuf, message: String },
}

/// Reads the split of the release in `root` (its out tree) for `labels`.
pub fn read_release(root: &Path, labels: Labels) -> Result<ReleaseFrames, ExportError> {
    let mut frames = Vec::new();
    let mut logs: BTreeMap<SequenceId, BTreeSet<FrameIndex>> = BTreeMap::new();
    for subset in [Subset::Train, Subset::Val] {
        let csv = root.join("splits").join(format!("{subset}.csv"));
        if !csv.is_file() {
            return Err(ExportError::Missing {
                path: csv,
                hint:
                    " (an export follows the release's split: its pipeline needs a `split` stage)"
                        .into(),
            });
        }
        for row in read_csv(&csv)? {
            let frame = export_frame(root, &csv, &row, subset, labels)?;
            if frame.kind == FrameKind::Video {
                if let Entry::Vacant(e) = logs.entry(frame.sequence) {
                    let seq_dir = root.join(frame.sequence.rel_dir());
                    let log = FrameLog::read(&ReleasePaths::new(&seq_dir).frame_log())?;
                    e.insert(log.registered().into_iter().collect());
                }
                let registered = &logs[&frame.sequence];
                if !registered.contains(&frame.frame) {
                    return Err(ExportError::NotRegistered {
                        path: csv,
                        sequence: frame.sequence,
                        frame: frame.frame,
                    });
                }
            }
            frames.push(frame);
        }
    }
    for f in &frames {
        let mut needed = vec![(&f.left, ""), (&f.intrinsics, "")];
        let hint = match labels {
            Labels::Original if f.kind == FrameKind::Video => {
                " (the release publishes no original/depth/: a compact release (the default \
                 `profile`) keeps the original labels in the cache only; build with \
                 `profile = \"full\"` in [stages.reproject.params], and `original_depth` on)"
            }
            _ => "",
        };
        needed.push((&f.depth, hint));
        needed.extend(f.frame_data.iter().map(|p| (p, "")));
        needed.extend(f.keyframe_summary.iter().map(|p| (p, "")));
        for (p, hint) in needed {
            if !p.is_file() {
                return Err(ExportError::Missing {
                    path: p.clone(),
                    hint: hint.to_string(),
                });
            }
        }
    }
    let without_right = frames.iter().filter(|f| f.right.is_none()).count();
    Ok(ReleaseFrames {
        frames,
        without_right,
    })
}

/// A CSV's rows as column -> value maps (the split's CSVs need no quoting).
fn read_csv(path: &Path) -> Result<Vec<BTreeMap<String, String>>, ExportError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    for col in [
        "sequence",
        "frame",
        "kind",
        "image",
        "release_depth",
        "intrinsics",
    ] {
        if !header.contains(&col) {
            return Err(ExportError::Csv {
                path: path.to_path_buf(),
                line: 1,
                message: format!("no `{col}` column in the header"),
            });
        }
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != header.len() {
            return Err(ExportError::Csv {
                path: path.to_path_buf(),
                line: i + 2,
                message: format!("{} fields, the header has {}", fields.len(), header.len()),
            });
        }
        rows.push(
            header
                .iter()
                .zip(fields)
                .map(|(h, v)| (h.to_string(), v.to_string()))
                .collect(),
        );
    }
    Ok(rows)
}

fn export_frame(
    root: &Path,
    csv: &Path,
    row: &BTreeMap<String, String>,
    subset: Subset,
    labels: Labels,
) -> Result<ExportFrame, ExportError> {
    let bad = |message: String| ExportError::Csv {
        path: csv.to_path_buf(),
        line: 0,
        message,
    };
    let get = |k: &str| row.get(k).map(String::as_str).unwrap_or_default();
    let sequence = SequenceId::parse(get("sequence"))
        .ok_or_else(|| bad(format!("bad sequence {:?}", get("sequence"))))?;
    let frame = FrameIndex(
        get("frame")
            .parse()
            .map_err(|_| bad(format!("bad frame {:?}", get("frame"))))?,
    );
    let kind = match get("kind") {
        "keyframe" => FrameKind::Keyframe,
        "video" => FrameKind::Video,
        k => return Err(bad(format!("bad kind {k:?}"))),
    };
    let score = |k: &str| get(k).parse::<f64>().ok();
    let seq_dir = root.join(sequence.rel_dir());
    let (right, depth, frame_data, keyframe_summary) = match kind {
        FrameKind::Keyframe => {
            let kf = KeyframePaths::new(&seq_dir);
            (kf.right(), kf.depth(), None, Some(kf.summary()))
        }
        FrameKind::Video => {
            let depth = match labels {
                Labels::Corrected => root.join(get("release_depth")),
                Labels::Original => ReleasePaths::new(&seq_dir.join("original")).depth(frame),
            };
            let right = frame_png_path(&seq_dir.join("frames/right"), frame);
            let fd = ReleasePaths::new(&seq_dir).frame_data(frame);
            (right, depth, Some(fd), None)
        }
    };
    Ok(ExportFrame {
        sequence,
        frame,
        kind,
        subset,
        left: root.join(get("image")),
        right: right.is_file().then_some(right),
        depth,
        intrinsics: root.join(get("intrinsics")),
        frame_data,
        keyframe_summary,
        label_score_corrected: score("label_score_corrected"),
        label_score_original: score("label_score_original"),
    })
}
