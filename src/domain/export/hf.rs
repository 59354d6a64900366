//! `scaredc export --format hf`: a folder that Hugging Face `datasets`
//! opens offline as it is, `datasets.load_dataset(DIR)`: WebDataset tar
//! shards (the `webdataset` packaged builder: one sample = the tar members
//! sharing a `__key__`, the name up to the first dot) and a dataset card
//! (`README.md` with YAML metadata: `configs` with each split's
//! `data_files`, `dataset_info.features` so that no schema is guessed from
//! the first rows; Hugging Face's dataset-card specification).
//!
//! ```text
//! data/train-00000.tar data/validation-00000.tar ...
//!   KEY.left.png    the release's left image, byte for byte
//!   KEY.right.png   the raw right image (when the release keeps them for every frame)
//!   KEY.depth.npy   float32 H x W, mm, 0 = invalid
//!   KEY.mask.png    8-bit, 255 where the depth is valid
//!   KEY.json        sequence, frame, kind, K, distortion, baseline_mm,
//!                   cam_from_world (4 x 4, world = the keyframe's left
//!                   camera, mm), label scores, which labels
//! README.md
//! ```
//!
//! KEY is `D_K_KIND_FFFFFF` (`1_2_video_000004`, `1_2_keyframe_000000`).
//! A shard closes before it would pass `max_shard_bytes` or
//! `max_shard_samples`, so reading a split streams shard by shard.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;
use serde_json::json;

use crate::domain::core::geometry::Rigid3;
use crate::domain::core::types::SequenceId;
use crate::domain::dataset::scared::read_frame_data;
use crate::domain::export::npy::npy_f32;
use crate::domain::export::source::{ExportError, ExportFrame, Labels, ReleaseFrames};
use crate::domain::export::write_text;
use crate::domain::formats::error::FormatError;
use crate::domain::formats::rasters::read_depth_exr;
use crate::domain::keyframe::release::KeyframeSummary;
use crate::domain::reproject::release::read_intrinsics_yaml;
use crate::domain::split::assign::Subset;

/// The HF export's options.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HfOptions {
    pub labels: Labels,
    pub max_shard_bytes: u64,
    pub max_shard_samples: usize,
}

impl Default for HfOptions {
    fn default() -> Self {
        HfOptions {
            labels: Labels::Corrected,
            max_shard_bytes: 1 << 30,
            max_shard_samples: 1000,
        }
    }
}

/// What the card says of the release beyond its frames.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CardContext {
    /// The release's `pipeline.toml` (the params the labels were made with).
    pub pipeline_toml: Option<String>,
    /// sha256 of the release's `ro-crate-metadata.json`.
    pub crate_sha256: Option<String>,
    /// The export's key (code version, params, the release's task keys).
    pub key: String,
}

/// What was written.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct HfReport {
    /// Samples per split (`train`, `validation`) and sequence.
    pub samples: BTreeMap<String, BTreeMap<String, usize>>,
    /// Shard files per split, relative to the export.
    pub shards: BTreeMap<String, Vec<String>>,
    pub right_images: bool,
    /// Height and width of every depth map, when they all share one (the
    /// card then declares `depth.npy` a fixed-shape `Array2D`, which
    /// `datasets` reads faster than nested lists).
    pub depth_shape: Option<[usize; 2]>,
}

/// The split names of the card: `train`, `validation` (HF's usual names).
pub fn split_name(subset: Subset) -> &'static str {
    match subset {
        Subset::Train => "train",
        Subset::Val => "validation",
    }
}

/// The sample key of a frame (no dot: WebDataset keys end at the first).
pub fn sample_key(f: &ExportFrame) -> String {
    format!(
        "{}_{}_{}_{}",
        f.sequence.dataset,
        f.sequence.keyframe,
        f.kind,
        f.frame.padded()
    )
}

/// Frames built at once (in parallel) before they go into the shard.
const BATCH: usize = 8;

/// Writes the export of `release` into `dir` (an empty directory).
pub fn write(
    release: &ReleaseFrames,
    dir: &Path,
    options: &HfOptions,
    card: &CardContext,
) -> Result<HfReport, ExportError> {
    let right = release.has_right();
    let mut report = HfReport {
        right_images: right,
        ..Default::default()
    };
    let mut shapes = std::collections::BTreeSet::new();
    for subset in [Subset::Train, Subset::Val] {
        let frames: Vec<&ExportFrame> = release.of(subset).collect();
        let name = split_name(subset);
        let mut shards = ShardWriter::new(dir, name, options);
        for batch in frames.chunks(BATCH) {
            let samples: Vec<Sample> = batch
                .par_iter()
                .map(|f| sample(f, right, options.labels))
                .collect::<Result<_, _>>()?;
            for (f, (members, shape)) in batch.iter().zip(samples) {
                shards.append(&sample_key(f), &members)?;
                shapes.insert(shape);
                let per_seq = report.samples.entry(name.to_string()).or_default();
                *per_seq.entry(f.sequence.rel_dir()).or_default() += 1;
            }
        }
        let written = shards.finish()?;
        if !written.is_empty() {
            report.shards.insert(name.to_string(), written);
        }
    }
    if shapes.len() == 1 {
        report.depth_shape = shapes.pop_first();
    }
    write_text(&dir.join("README.md"), &card_text(&report, options, card))?;
    Ok(report)
}

/// One sample's members (extension -> bytes, in a fixed order) and its
/// depth map's height and width.
type Sample = (Vec<(String, Vec<u8>)>, [usize; 2]);

fn sample(f: &ExportFrame, right: bool, labels: Labels) -> Result<Sample, ExportError> {
    let read = |p: &Path| std::fs::read(p).map_err(|e| FormatError::io(p, e));
    let mut members = vec![("left.png".to_string(), read(&f.left)?)];
    if let (true, Some(r)) = (right, &f.right) {
        members.push(("right.png".into(), read(r)?));
    }
    let depth = read_depth_exr(&f.depth)?;
    let z: Vec<f32> = depth
        .data
        .iter()
        .map(|&z| if z.is_finite() && z > 0.0 { z } else { 0.0 })
        .collect();
    let (w, h) = (depth.width as usize, depth.height as usize);
    members.push(("depth.npy".into(), npy_f32(&[h, w], &z)));
    let mask: Vec<u8> = z.iter().map(|&z| if z > 0.0 { 255 } else { 0 }).collect();
    members.push((
        "mask.png".into(),
        grey_png(&f.depth, depth.width, depth.height, mask)?,
    ));
    members.push(("json".into(), metadata(f, labels)?.into_bytes()));
    Ok((members, [h, w]))
}

fn grey_png(name: &Path, w: u32, h: u32, data: Vec<u8>) -> Result<Vec<u8>, FormatError> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(&data, w, h, image::ExtendedColorType::L8)
        .map_err(|e| {
            FormatError::new(name, crate::domain::formats::error::FormatErrorKind::Png(e))
        })?;
    Ok(out)
}

/// The sample's JSON: camera, pose, scores.
fn metadata(f: &ExportFrame, labels: Labels) -> Result<String, ExportError> {
    let (k, distortion) = read_intrinsics_yaml(&f.intrinsics)?;
    let (pose, baseline) = match (&f.frame_data, &f.keyframe_summary) {
        (Some(fd), _) => {
            let fd = read_frame_data(fd, k.width, k.height)?;
            (fd.frame_from_kf, fd.calibration.baseline_mm())
        }
        (None, Some(summary)) => {
            let text = std::fs::read_to_string(summary).map_err(|e| FormatError::io(summary, e))?;
            let s: KeyframeSummary =
                serde_json::from_str(&text).map_err(|e| ExportError::Invalid {
                    path: summary.clone(),
                    message: e.to_string(),
                })?;
            (Rigid3::identity(), s.stereo.baseline_mm)
        }
        (None, None) => unreachable!("a frame has frame_data or a keyframe summary"),
    };
    let m = pose.to_matrix4();
    let rows = |n: usize, get: &dyn Fn(usize, usize) -> f64| -> Vec<Vec<f64>> {
        (0..n)
            .map(|r| (0..n).map(|c| get(r, c)).collect())
            .collect()
    };
    let km = k.matrix();
    let v = json!({
        "sequence": f.sequence.rel_dir(),
        "frame": f.frame.0,
        "kind": f.kind.to_string(),
        "width": k.width,
        "height": k.height,
        "K": rows(3, &|r, c| km[(r, c)]),
        "distortion": distortion.to_array(),
        "baseline_mm": baseline,
        "cam_from_world": rows(4, &|r, c| m[(r, c)]),
        "label_score_corrected": f.label_score_corrected,
        "label_score_original": f.label_score_original,
        "labels": match labels { Labels::Corrected => "corrected", Labels::Original => "original" },
    });
    Ok(serde_json::to_string(&v).expect("json values serialise"))
}

/// Tar shards of one split, closed at the bounds.
struct ShardWriter<'a> {
    dir: &'a Path,
    split: &'a str,
    options: &'a HfOptions,
    current: Option<(tar::Builder<BufWriter<File>>, PathBuf, u64, usize)>,
    written: Vec<String>,
}

impl<'a> ShardWriter<'a> {
    fn new(dir: &'a Path, split: &'a str, options: &'a HfOptions) -> Self {
        ShardWriter {
            dir,
            split,
            options,
            current: None,
            written: Vec::new(),
        }
    }

    fn append(&mut self, key: &str, members: &[(String, Vec<u8>)]) -> Result<(), FormatError> {
        // 512 header bytes per member plus the data rounded up to 512.
        let bytes: u64 = members
            .iter()
            .map(|(_, b)| 512 + (b.len() as u64).div_ceil(512) * 512)
            .sum();
        if let Some((_, _, size, count)) = &self.current
            && (*count >= self.options.max_shard_samples
                || size + bytes > self.options.max_shard_bytes)
        {
            self.close()?;
        }
        if self.current.is_none() {
            let rel = format!("data/{}-{:05}.tar", self.split, self.written.len());
            let path = self.dir.join(&rel);
            let parent = path.parent().expect("data/");
            std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))?;
            let file = File::create(&path).map_err(|e| FormatError::io(&path, e))?;
            self.written.push(rel);
            self.current = Some((tar::Builder::new(BufWriter::new(file)), path, 0, 0));
        }
        let (builder, path, size, count) = self.current.as_mut().expect("a shard is open");
        for (ext, data) in members {
            let mut header = tar::Header::new_ustar();
            header.set_size(data.len() as u64);
            header.set_mode(0o644);
            header.set_mtime(0);
            header.set_entry_type(tar::EntryType::Regular);
            builder
                .append_data(&mut header, format!("{key}.{ext}"), data.as_slice())
                .map_err(|e| FormatError::io(path, e))?;
        }
        *size += bytes;
        *count += 1;
        Ok(())
    }

    fn close(&mut self) -> Result<(), FormatError> {
        if let Some((builder, path, _, _)) = self.current.take() {
            let w = builder
                .into_inner()
                .map_err(|e| FormatError::io(&path, e))?;
            w.into_inner()
                .map_err(|e| FormatError::io(&path, e.into_error()))?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<Vec<String>, FormatError> {
        self.close()?;
        Ok(self.written)
    }
}

/// The `dataset_info.features` of the card, in `datasets`' YAML form.
const FEATURES: &str = r#"  features:
  - name: left.png
    dtype: image
RIGHT  - name: depth.npy
DEPTH  - name: mask.png
    dtype: image
  - name: json
    struct:
    - name: sequence
      dtype: string
    - name: frame
      dtype: int64
    - name: kind
      dtype: string
    - name: width
      dtype: int64
    - name: height
      dtype: int64
    - name: K
      list:
        list: float64
    - name: distortion
      list: float64
    - name: baseline_mm
      dtype: float64
    - name: cam_from_world
      list:
        list: float64
    - name: label_score_corrected
      dtype: float64
    - name: label_score_original
      dtype: float64
    - name: labels
      dtype: string
  - name: __key__
    dtype: string
  - name: __url__
    dtype: string
"#;

/// The dataset card: YAML metadata, then what the data is and how it was made.
fn card_text(report: &HfReport, options: &HfOptions, card: &CardContext) -> String {
    let mut s = String::from("---\npretty_name: SCARED-C (scaredc export)\nlicense: other\n");
    s.push_str("license_name: scared-terms-of-use\n");
    s.push_str("license_link: https://endovissub2019-scared.grand-challenge.org/\n");
    s.push_str("task_categories:\n- depth-estimation\n");
    s.push_str("tags:\n- endoscopy\n- surgery\n- stereo\n- webdataset\n");
    s.push_str("configs:\n- config_name: default\n  data_files:\n");
    for split in report.shards.keys() {
        let _ = write!(s, "  - split: {split}\n    path: data/{split}-*.tar\n");
    }
    s.push_str("dataset_info:\n  config_name: default\n");
    let right = if report.right_images {
        "  - name: right.png\n    dtype: image\n"
    } else {
        ""
    };
    let depth = match report.depth_shape {
        Some([h, w]) => format!(
            "    dtype:\n      array2_d:\n        dtype: float32\n        shape:\n        - {h}\n        - {w}\n"
        ),
        None => "    list:\n      list: float32\n".to_string(),
    };
    s.push_str(&FEATURES.replace("RIGHT", right).replace("DEPTH", &depth));
    s.push_str("---\n\n");
    s.push_str(&card_body(report, options, card));
    s
}

fn card_body(report: &HfReport, options: &HfOptions, card: &CardContext) -> String {
    let labels = match options.labels {
        Labels::Corrected => {
            "the corrected labels (SCARED-C: COLMAP poses, metric scale from the keyframe, the keyframe depth reprojected)"
        }
        Labels::Original => "SCARED's original labels (the kinematic reprojection SCARED ships)",
    };
    let mut s = format!(
        r#"# SCARED-C, as a Hugging Face dataset

Exported by `scaredc export --format hf` from a scaredc release, with {labels}.
Open it offline with

```python
import datasets
ds = datasets.load_dataset("PATH/TO/THIS/FOLDER")
row = ds["train"][0]   # left.png (PIL), depth.npy (H x W, mm, 0 = invalid), mask.png, json
```

Each row is one RGB-D frame: `left.png` (the raw left video frame){right},
`depth.npy` (float32, mm, 0 = invalid; projected with the pinhole `K`
alone, on the raw image's pixels), `mask.png` (255 where the depth is
valid), and `json`: `sequence` (`dataset_N/keyframe_M`), `frame` (SCARED's
0-based index), `kind` (`video`, or `keyframe`: SCARED's structured-light
frame, pose the identity), `K`, `distortion` (k1 k2 p1 p2 k3 of the raw
images), `baseline_mm`, `cam_from_world` (4 x 4: keyframe-camera points to
this frame's camera, mm), `label_score_corrected` / `label_score_original`
(the photometric label score, 1 = perfect; null where unscored). Shards hold
at most {max_samples} rows or {max_mb} MB each.

## License

SCARED's terms of use apply (https://endovissub2019-scared.grand-challenge.org/).
This export carries no SCARED data beyond what its user already holds: the
images are SCARED's, the labels are computed from SCARED's files.

## Frames per split and sequence

| split | sequence | frames |
|---|---|---|
"#,
        right = if report.right_images {
            ", `right.png` (the raw right frame)"
        } else {
            ""
        },
        max_samples = options.max_shard_samples,
        max_mb = options.max_shard_bytes / 1_000_000,
    );
    for (split, seqs) in &report.samples {
        for (seq, n) in seqs {
            let _ = writeln!(s, "| {split} | {seq} | {n} |");
        }
    }
    s.push_str(&provenance_text(card));
    s
}

fn provenance_text(card: &CardContext) -> String {
    let mut s = String::from("\n## How the labels were made\n\n");
    let _ = writeln!(
        s,
        "Built by scaredc {} (export key `{}`). The release's Workflow Run RO-Crate, \
         `ro-crate-metadata.json` (sha256 `{}`), records every task, its params and tools; \
         its `#run` action is the build.",
        env!("CARGO_PKG_VERSION"),
        card.key,
        card.crate_sha256
            .as_deref()
            .unwrap_or("not present in the release"),
    );
    if let Some(p) = &card.pipeline_toml {
        let _ = write!(
            s,
            "\nThe release's `pipeline.toml` (stages and params):\n\n```toml\n{}\n```\n",
            p.trim_end()
        );
    }
    s.push_str(CITATIONS);
    s
}

const CITATIONS: &str = r#"
## Citation

```bibtex
@article{allan2021scared,
  title={Stereo correspondence and reconstruction of endoscopic data challenge},
  author={Allan, Max and Mcleod, Jonathan and Wang, Congcong and Rosenthal, Jean Claude and Hu, Zhenglei and Gard, Niklas and Eisert, Peter and Fu, Ke Xue and Zeffiro, Trevor and Xia, Wenyao and others},
  journal={arXiv preprint arXiv:2101.01133},
  year={2021}
}
@misc{han_scared_c,
  title={SCARED-C: Corrected Camera Poses for Endoscopic Depth Estimation},
  author={Han, John J.},
  note={https://huggingface.co/datasets/juseonghan/SCARED-C}
}
```
"#;

/// The sequence of a sample key (for tests and readers).
pub fn key_sequence(key: &str) -> Option<SequenceId> {
    let mut it = key.split('_');
    let d = it.next()?.parse().ok()?;
    let k = it.next()?.parse().ok()?;
    Some(SequenceId::new(d, k))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::FrameIndex;
    use crate::domain::split::assign::FrameKind;

    #[test]
    fn sample_keys_have_no_dot_and_name_the_sequence() {
        let f = ExportFrame {
            sequence: SequenceId::new(1, 2),
            frame: FrameIndex(4),
            kind: FrameKind::Video,
            subset: Subset::Train,
            left: PathBuf::new(),
            right: None,
            depth: PathBuf::new(),
            intrinsics: PathBuf::new(),
            frame_data: None,
            keyframe_summary: None,
            label_score_corrected: None,
            label_score_original: None,
        };
        let key = sample_key(&f);
        assert_eq!(key, "1_2_video_000004");
        assert_eq!(key_sequence(&key), Some(SequenceId::new(1, 2)));
    }

    #[test]
    fn shards_close_at_the_sample_bound() {
        let dir = tempfile::tempdir().unwrap();
        let options = HfOptions {
            max_shard_samples: 2,
            ..Default::default()
        };
        let mut w = ShardWriter::new(dir.path(), "train", &options);
        for i in 0..5 {
            w.append(&format!("k{i}"), &[("json".into(), b"{}".to_vec())])
                .unwrap();
        }
        let shards = w.finish().unwrap();
        assert_eq!(shards.len(), 3, "{shards:?}");
        let mut a = tar::Archive::new(File::open(dir.path().join(&shards[2])).unwrap());
        let names: Vec<String> = a
            .entries()
            .unwrap()
            .map(|e| e.unwrap().path().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["k4.json"]);
    }
}
