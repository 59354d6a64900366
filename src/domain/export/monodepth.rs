//! `scaredc export --format monodepth`: the KITTI-like tree that the SCARED
//! loaders of the monocular-depth family read (AF-SfMLearner, EndoDAC and
//! the Monodepth2-derived code after them: `datasets/scared_dataset.py`'s
//! `get_image_path` and `get_depth`, `export_gt_depth.py`,
//! `evaluate_depth.py`):
//!
//! ```text
//! datasetN/keyframeM/image_02/data/{n:010}.png                     left frame n
//! datasetN/keyframeM/image_03/data/{n:010}.png                     right frame n (when the release keeps them)
//! datasetN/keyframeM/image_02/data/groundtruth/scene_points{n-1:06}.tiff   its label
//! splits/NAME/{train,val,test}_files.txt                           "datasetN/keyframeM\tn\tl"
//! splits/NAME/gt_depths.npz                                        key `data`: test_files.txt's depths, in order
//! README.md
//! ```
//!
//! Numbering: the loaders name image `n` and read its depth at `n - 1`
//! (`"scene_points{:06d}.tiff".format(frame_index - 1)`), as SCARED's own
//! extraction numbered images from 1 and scene points from 0. So release
//! video frame `f` (0-based, as everything in scaredc) is image `n = f + 1`
//! and its depth `scene_points{f:06}.tiff`. A sequence's keyframe is image
//! `n = 0`, whose depth the loaders look for at `scene_points-00001.tiff`
//! (Python's `{:06d}` of -1), the name it has here.
//!
//! The depth file is a 3-channel float32 TIFF (Deflate): channels X, Y, Z in
//! mm in the frame's left camera, 0 = invalid. The loaders read
//! `cv2.imread(path, 3)[:, :, 0][0:1024]`: OpenCV returns the channels
//! reversed (BGR), so channel 0 is the file's third, Z. Z is the release's
//! depth EXR; X and Y follow from it and `intrinsics.yaml` (the labels were
//! projected with the pinhole alone: X = (u - cx) Z / fx, Y = (v - cy) Z /
//! fy, pixel centres at integer (u, v), OpenCV's convention). A keyframe's
//! depth is SCARED's map on the raw, distorted pixels, so no pinhole gives
//! its X and Y: they are 0 there (the loaders read only Z).
//!
//! Sequence folders drop SCARED's underscores: `dataset_N/keyframe_M` is
//! `datasetN/keyframeM` (the synthetic dataset uses the same names).
//! Images are hardlinks to the release's files (a copy only across file
//! systems).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::Serialize;

use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::{DepthMap, FrameIndex, Grid, SequenceId, XyzImage};
use crate::domain::export::npy::NpzWriter;
use crate::domain::export::source::{ExportError, ExportFrame, Labels, ReleaseFrames};
use crate::domain::export::{LinkCount, link_or_copy, write_text};
use crate::domain::formats::error::FormatError;
use crate::domain::formats::rasters::{read_depth_exr, write_xyz_tiff_deflate};
use crate::domain::reproject::release::read_intrinsics_yaml;
use crate::domain::split::assign::{FrameKind, Subset};

/// The monodepth export's options.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MonodepthOptions {
    /// `splits/NAME/`.
    pub split_name: String,
    pub labels: Labels,
}

/// What was written.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct MonodepthReport {
    /// Images per sequence folder (`datasetN/keyframeM`).
    pub frames: BTreeMap<String, usize>,
    /// Lines of train_files.txt and the train frames left out of it for a
    /// missing temporal neighbour (`n - 1` or `n + 1` not a published video frame).
    pub train_listed: usize,
    pub train_without_neighbours: usize,
    /// The same for val_files.txt (the training loop's validation, which
    /// loads neighbours too); test_files.txt and gt_depths.npz list every
    /// validation frame.
    pub val_listed: usize,
    pub val_without_neighbours: usize,
    pub test_listed: usize,
    pub right_images: bool,
    pub images: LinkCount,
}

/// The sequence folder of the layout: `datasetN/keyframeM`.
pub fn folder(seq: SequenceId) -> String {
    format!("dataset{}/keyframe{}", seq.dataset, seq.keyframe)
}

/// The image number `n` of a frame: video frame `f` is `f + 1`, the keyframe 0.
pub fn image_number(kind: FrameKind, frame: FrameIndex) -> i64 {
    match kind {
        FrameKind::Keyframe => 0,
        FrameKind::Video => i64::from(frame.0) + 1,
    }
}

/// Paths of image `n` of `seq` below the export root.
pub fn left_path(seq: SequenceId, n: i64) -> String {
    format!("{}/image_02/data/{n:010}.png", folder(seq))
}

pub fn right_path(seq: SequenceId, n: i64) -> String {
    format!("{}/image_03/data/{n:010}.png", folder(seq))
}

/// The depth the loaders read for image `n`: `scene_points{n-1:06}.tiff`.
pub fn depth_path(seq: SequenceId, n: i64) -> String {
    format!(
        "{}/image_02/data/groundtruth/scene_points{:06}.tiff",
        folder(seq),
        n - 1
    )
}

/// Writes the export of `release` into `dir` (an empty directory).
pub fn write(
    release: &ReleaseFrames,
    dir: &Path,
    options: &MonodepthOptions,
) -> Result<MonodepthReport, ExportError> {
    let intrinsics = read_intrinsics(release)?;
    let right = release.has_right();
    let links: Vec<LinkCount> = release
        .frames
        .par_iter()
        .map(|f| write_frame(f, dir, right, &intrinsics))
        .collect::<Result<_, _>>()?;
    let mut report = MonodepthReport {
        right_images: right,
        ..Default::default()
    };
    for l in links {
        report.images.add(l);
    }
    for f in &release.frames {
        *report.frames.entry(folder(f.sequence)).or_default() += 1;
    }
    let split_dir = dir.join("splits").join(&options.split_name);
    write_split_files(release, &split_dir, &mut report)?;
    write_gt_depths(release, &split_dir.join("gt_depths.npz"))?;
    write_text(&dir.join("README.md"), &readme(options, &report))?;
    Ok(report)
}

/// Each frame's `intrinsics.yaml`, read once per file.
fn read_intrinsics(
    release: &ReleaseFrames,
) -> Result<BTreeMap<PathBuf, PinholeIntrinsics>, ExportError> {
    let files: BTreeSet<&PathBuf> = release.frames.iter().map(|f| &f.intrinsics).collect();
    files
        .into_iter()
        .map(|p| Ok((p.clone(), read_intrinsics_yaml(p)?.0)))
        .collect()
}

fn write_frame(
    f: &ExportFrame,
    dir: &Path,
    right: bool,
    intrinsics: &BTreeMap<PathBuf, PinholeIntrinsics>,
) -> Result<LinkCount, ExportError> {
    let n = image_number(f.kind, f.frame);
    let mut links = link_or_copy(&f.left, &dir.join(left_path(f.sequence, n)))?;
    if let (true, Some(r)) = (right, &f.right) {
        links.add(link_or_copy(r, &dir.join(right_path(f.sequence, n)))?);
    }
    let depth = read_depth_exr(&f.depth)?;
    let k = &intrinsics[&f.intrinsics];
    if (depth.width, depth.height) != (k.width, k.height) {
        return Err(ExportError::Invalid {
            path: f.depth.clone(),
            message: format!(
                "{}x{} depth, but {} says {}x{}",
                depth.width,
                depth.height,
                f.intrinsics.display(),
                k.width,
                k.height
            ),
        });
    }
    let xyz = scene_points(&depth, k, f.kind == FrameKind::Video);
    let out = dir.join(depth_path(f.sequence, n));
    create_parent(&out)?;
    write_xyz_tiff_deflate(&out, &xyz)?;
    Ok(links)
}

fn create_parent(path: &Path) -> Result<(), FormatError> {
    let parent = path.parent().expect("a file below the export");
    std::fs::create_dir_all(parent).map_err(|e| FormatError::io(parent, e))
}

/// X, Y, Z of each pixel from its depth: the pinhole ray K^-1 (u, v, 1)
/// times Z with `pinhole`, else X = Y = 0; invalid (0, non-finite) stays 0.
pub fn scene_points(depth: &DepthMap, k: &PinholeIntrinsics, pinhole: bool) -> XyzImage {
    let mut data = Vec::with_capacity(depth.data.len());
    for v in 0..depth.height {
        for (u, &z) in depth.row(v).iter().enumerate() {
            if !(z.is_finite() && z > 0.0) {
                data.push([0.0; 3]);
            } else if pinhole {
                let zf = f64::from(z);
                let x = (u as f64 - k.cx) * zf / k.fx;
                let y = (f64::from(v) - k.cy) * zf / k.fy;
                data.push([x as f32, y as f32, z]);
            } else {
                data.push([0.0, 0.0, z]);
            }
        }
    }
    Grid::from_vec(depth.width, depth.height, data)
}

/// `{train,val,test}_files.txt`: train and val list the frames whose
/// neighbours `n - 1` and `n + 1` are published video frames of the same
/// sequence; test lists every validation frame (gt_depths.npz's order).
fn write_split_files(
    release: &ReleaseFrames,
    split_dir: &Path,
    report: &mut MonodepthReport,
) -> Result<(), ExportError> {
    let video: BTreeSet<(SequenceId, i64)> = release
        .frames
        .iter()
        .filter(|f| f.kind == FrameKind::Video)
        .map(|f| (f.sequence, image_number(f.kind, f.frame)))
        .collect();
    let line = |f: &ExportFrame| {
        format!(
            "{}\t{}\tl\n",
            folder(f.sequence),
            image_number(f.kind, f.frame)
        )
    };
    let has_neighbours = |f: &ExportFrame| {
        let n = image_number(f.kind, f.frame);
        f.kind == FrameKind::Video
            && video.contains(&(f.sequence, n - 1))
            && video.contains(&(f.sequence, n + 1))
    };
    for (subset, name) in [(Subset::Train, "train"), (Subset::Val, "val")] {
        let (mut text, mut left_out) = (String::new(), 0);
        for f in release.of(subset) {
            if has_neighbours(f) {
                text.push_str(&line(f));
            } else {
                left_out += 1;
            }
        }
        let listed = text.lines().count();
        match subset {
            Subset::Train => {
                (report.train_listed, report.train_without_neighbours) = (listed, left_out)
            }
            Subset::Val => (report.val_listed, report.val_without_neighbours) = (listed, left_out),
        }
        write_text(&split_dir.join(format!("{name}_files.txt")), &text)?;
    }
    let test: String = release.of(Subset::Val).map(line).collect();
    report.test_listed = test.lines().count();
    write_text(&split_dir.join("test_files.txt"), &test)?;
    Ok(())
}

/// `gt_depths.npz`: the validation frames' Z (float32 mm, 0 = invalid) as
/// one N x H x W array under the key `data`, in test_files.txt's order.
fn write_gt_depths(release: &ReleaseFrames, path: &Path) -> Result<(), ExportError> {
    let frames: Vec<&ExportFrame> = release.of(Subset::Val).collect();
    let mut size = None;
    let mut writer: Option<NpzWriter> = None;
    for f in &frames {
        let depth = read_depth_exr(&f.depth)?;
        let shape = (depth.width, depth.height);
        if *size.get_or_insert(shape) != shape {
            return Err(ExportError::Invalid {
                path: f.depth.clone(),
                message: format!(
                    "{}x{} depth; gt_depths.npz needs every validation frame at the size of the first, {}x{}",
                    shape.0,
                    shape.1,
                    size.unwrap().0,
                    size.unwrap().1
                ),
            });
        }
        let w = match &mut writer {
            Some(w) => w,
            None => writer.insert(NpzWriter::create(
                path,
                "data.npy",
                "<f4",
                &[frames.len(), depth.height as usize, depth.width as usize],
            )?),
        };
        let z: Vec<f32> = depth
            .data
            .iter()
            .map(|&z| if z.is_finite() && z > 0.0 { z } else { 0.0 })
            .collect();
        w.write_f32(&z)?;
    }
    match writer {
        Some(w) => w.finish()?,
        None => NpzWriter::create(path, "data.npy", "<f4", &[0, 0, 0])?.finish()?,
    }
    Ok(())
}

fn readme(options: &MonodepthOptions, r: &MonodepthReport) -> String {
    let name = &options.split_name;
    let labels = match options.labels {
        Labels::Corrected => "the corrected labels (the release's `depth/`)",
        Labels::Original => "SCARED's original labels (the release's `original/depth/`)",
    };
    let mut s = String::new();
    let _ = write!(
        s,
        r#"# SCARED-C, monocular-depth layout

Exported by `scaredc export --format monodepth` from a scaredc release, with
{labels}, for the SCARED loaders of AF-SfMLearner, EndoDAC and the
Monodepth2-derived code after them (`datasets/scared_dataset.py`,
`export_gt_depth.py`, `evaluate_depth.py`). SCARED's terms of use apply: this
folder holds nothing beyond the SCARED data you already have, converted.

## Layout

```
datasetN/keyframeM/image_02/data/NNNNNNNNNN.png      left image n (%010d)
datasetN/keyframeM/image_03/data/NNNNNNNNNN.png      right image n{right}
datasetN/keyframeM/image_02/data/groundtruth/scene_pointsMMMMMM.tiff   depth of image n, MMMMMM = n - 1
splits/{name}/train_files.txt val_files.txt test_files.txt
splits/{name}/gt_depths.npz                          key `data`: test_files.txt's depths, in order
```

- **The off-by-one.** The loaders read image `n` at `image_02/data/{{n:010d}}.png`
  and its depth at `scene_points{{n-1:06d}}.tiff`. Image `n` is the release's
  (0-based) video frame `n - 1`, so its depth file carries the release's
  frame number. A sequence's keyframe is image 0; its depth is
  `scene_points-00001.tiff` (Python's `"{{:06d}}".format(-1)`).
- **Depth** is a 3-channel float32 TIFF, X, Y, Z in mm in the left camera,
  0 = invalid. Read it as the loaders do, `cv2.imread(path, 3)[:, :, 0][0:1024]`:
  OpenCV returns the channels reversed, so channel 0 is Z. A keyframe's X
  and Y are 0 (its depth lies on the raw, distorted pixels).
- **Folders** drop SCARED's underscores: `dataset_N/keyframe_M` is
  `datasetN/keyframeM`.
- **Splits**: lines `datasetN/keyframeM<TAB>n<TAB>l`, from the release's split
  (by sequence). `train_files.txt` and `val_files.txt` list only frames whose
  neighbours `n - 1` and `n + 1` are video frames here (the training loop
  loads them): {tl} train frames listed, {tx} left out; {vl} validation
  frames listed, {vx} left out. `test_files.txt` lists all {te} validation
  frames (keyframes included) and `gt_depths.npz` holds their depths in that
  order (N x H x W float32, mm, 0 = invalid).
- Images are the release's PNGs (hardlinks), so pass `--png` to the
  Monodepth2-derived trainers (their default extension is `.jpg`).

## Use

```sh
python train.py --data_path EXPORT --split {name} --png --dataset endovis
python evaluate_depth.py --data_path EXPORT --eval_split {name} --load_weights_folder WEIGHTS
```

(AF-SfMLearner's option names; copy `splits/{name}/` over the repository's
own `splits/{name}/`, keeping a copy of that: its code looks for split files
there, and its option parsers accept only the split names it ships, hence
the name `endovis` by default.)

## Frames per sequence

| folder | images |
|---|---|
"#,
        right = if r.right_images {
            ""
        } else {
            " (absent: the release keeps no right frames)"
        },
        tl = r.train_listed,
        tx = r.train_without_neighbours,
        vl = r.val_listed,
        vx = r.val_without_neighbours,
        te = r.test_listed,
    );
    for (seq, n) in &r.frames {
        let _ = writeln!(s, "| {seq} | {n} |");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_numbers_images_from_one_and_depth_from_zero() {
        let s = SequenceId::new(1, 2);
        let n = image_number(FrameKind::Video, FrameIndex(0));
        assert_eq!(n, 1);
        assert_eq!(
            left_path(s, n),
            "dataset1/keyframe2/image_02/data/0000000001.png"
        );
        assert_eq!(
            right_path(s, n),
            "dataset1/keyframe2/image_03/data/0000000001.png"
        );
        assert_eq!(
            depth_path(s, n),
            "dataset1/keyframe2/image_02/data/groundtruth/scene_points000000.tiff"
        );
        let kf = image_number(FrameKind::Keyframe, FrameIndex(0));
        assert_eq!(
            depth_path(s, kf),
            "dataset1/keyframe2/image_02/data/groundtruth/scene_points-00001.tiff"
        );
    }

    #[test]
    fn scene_points_follow_the_pinhole_with_integer_pixel_centres() {
        let k = PinholeIntrinsics {
            width: 3,
            height: 2,
            fx: 100.0,
            fy: 50.0,
            cx: 1.0,
            cy: 0.0,
        };
        let d = Grid::from_vec(3, 2, vec![10.0, 0.0, 20.0, f32::NAN, 40.0, 50.0]);
        let p = scene_points(&d, &k, true);
        assert_eq!(p.data[0], [-0.1, 0.0, 10.0]);
        assert_eq!(p.data[1], [0.0; 3]);
        assert_eq!(p.data[2], [0.2, 0.0, 20.0]);
        assert_eq!(p.data[3], [0.0; 3]);
        assert_eq!(p.data[5], [0.5, 1.0, 50.0]);
        let kf = scene_points(&d, &k, false);
        assert_eq!(kf.data[5], [0.0, 0.0, 50.0]);
    }
}
