//! The "original" labels of a sequence: what the SCARED-C paper compares its
//! corrected labels with (Han et al., SCARED-C, Tables 1 and 4, "original").
//! They are SCARED's own per-frame depth, `data/scene_points.tar.gz` (or the
//! unpacked `data/scene_points/`), `scene_points%06d.tiff`: 2H x W x 3
//! float32, the left camera's points on top of the right camera's, unknown
//! = 0 (Allan et al., "Stereo correspondence and reconstruction of endoscopic
//! data challenge", 2021; [`crate::domain::dataset::scared::read_scene_points`]).
//! SCARED made them by pushing the keyframe's structured-light depth through
//! the kinematic (robot) poses, so they carry the kinematic drift SCARED-C
//! corrects.
//!
//! Where a sequence ships them ([`OriginalSource::ShippedScenePoints`]), the
//! release's `original/` variant is their left half, and scaredc measures how
//! far its own reprojection of the keyframe depth through the same kinematic
//! poses ([`crate::domain::reproject::reprojector`]) is from them ([`KinematicVsShipped`]:
//! per frame the median |dz| and the AbsRel over the pixels both label). A
//! sequence that ships none gets that reprojection instead, named as the
//! fallback it is ([`OriginalSource::KinematicReprojectionFallback`]).
//!
//! Reading streams the archive once (gzip has no index), member by member in
//! memory (a 1280x1024 frame is ~31 MB): nothing is unpacked to disk. A
//! truncated or garbled archive, a member of the wrong size, or an archive
//! that lacks frames the sequence has `frame_data` for is a [`FormatError`]
//! naming the archive (and the member) and the problem.

use std::collections::BTreeSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::domain::core::types::{DepthMap, FrameIndex, XyzImage, xyz_is_valid};
use crate::domain::dataset::scared::{FrameDataSource, PerFrameKind, read_scene_points_bytes};
use crate::domain::formats::error::{FormatError, FormatErrorKind};

/// The `reproject` param `original_labels`: which labels the release's
/// `original/` variant holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OriginalLabelsParam {
    /// SCARED's shipped scene points where the sequence has them, else the
    /// kinematic reprojection (resolved per sequence at plan time).
    #[default]
    Auto,
    /// Always scaredc's kinematic reprojection (the shipped files unread).
    Kinematic,
}

/// Where a sequence's original labels came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OriginalSource {
    /// SCARED's own `data/scene_points` (the paper's "original").
    ShippedScenePoints,
    /// scaredc's reprojection of the keyframe depth through the kinematic
    /// poses: the fallback for a sequence that ships no scene points.
    KinematicReprojectionFallback,
}

impl OriginalSource {
    /// The name used in logs, `explain` and `frame_log.json`.
    pub fn name(self) -> &'static str {
        match self {
            OriginalSource::ShippedScenePoints => "shipped_scene_points",
            OriginalSource::KinematicReprojectionFallback => "kinematic_reprojection_fallback",
        }
    }

    /// The source for `param` when the sequence ships `shipped` (its
    /// dataset-relative path), with why.
    pub fn resolve(param: OriginalLabelsParam, shipped: Option<&str>) -> (OriginalSource, String) {
        match (param, shipped) {
            (OriginalLabelsParam::Auto, Some(p)) => (
                OriginalSource::ShippedScenePoints,
                format!("the sequence ships {p}"),
            ),
            (OriginalLabelsParam::Auto, None) => (
                OriginalSource::KinematicReprojectionFallback,
                "the sequence ships no data/scene_points(.tar.gz)".to_string(),
            ),
            (OriginalLabelsParam::Kinematic, _) => (
                OriginalSource::KinematicReprojectionFallback,
                "original_labels = \"kinematic\"".to_string(),
            ),
        }
    }
}

/// `frame_log.json`'s `original_labels`: the source, why, and (for shipped
/// labels) how far the kinematic reprojection is from them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OriginalLabels {
    pub source: OriginalSource,
    /// The dataset-relative archive or directory of shipped labels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
    pub because: String,
    /// Frames with an original label in the release.
    pub frames: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kinematic_vs_shipped: Option<KinematicVsShipped>,
}

/// One frame's depth difference between two labels over the pixels where
/// both are valid.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthDifference {
    /// Pixels valid in both.
    pub pixels: u64,
    /// Pixels valid in the reference (the shipped label).
    pub reference_pixels: u64,
    /// Median |z - z_reference| (mm); `None` without a common pixel.
    pub median_abs_dz_mm: Option<f64>,
    /// Mean |z - z_reference| / z_reference.
    pub abs_rel: Option<f64>,
}

/// [`DepthDifference`] of `depth` (invalid: 0, NaN or not positive) from
/// `reference` points (invalid as [`xyz_is_valid`]), pixel for pixel; the
/// two must have the same size.
pub fn depth_difference(depth: &DepthMap, reference: &XyzImage) -> DepthDifference {
    assert_eq!(
        (depth.width, depth.height),
        (reference.width, reference.height),
        "depth_difference: sizes differ"
    );
    let mut abs_dz: Vec<f32> = Vec::new();
    let (mut rel_sum, mut reference_pixels) = (0.0f64, 0u64);
    for (&z, p) in depth.data.iter().zip(&reference.data) {
        if !xyz_is_valid(p) {
            continue;
        }
        reference_pixels += 1;
        if z.is_finite() && z > 0.0 {
            let dz = (z - p[2]).abs();
            abs_dz.push(dz);
            rel_sum += dz as f64 / p[2] as f64;
        }
    }
    let n = abs_dz.len();
    let median = (n > 0).then(|| {
        abs_dz.sort_by(f32::total_cmp);
        if n % 2 == 1 {
            abs_dz[n / 2] as f64
        } else {
            0.5 * (abs_dz[n / 2 - 1] as f64 + abs_dz[n / 2] as f64)
        }
    });
    DepthDifference {
        pixels: n as u64,
        reference_pixels,
        median_abs_dz_mm: median,
        abs_rel: (n > 0).then(|| rel_sum / n as f64),
    }
}

/// One frame of [`KinematicVsShipped`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameDifference {
    pub frame: FrameIndex,
    pub pixels: u64,
    pub median_abs_dz_mm: Option<f64>,
    pub abs_rel: Option<f64>,
}

/// How far scaredc's kinematic reprojection is from the shipped scene
/// points, over the frames with both (the shipped label is the reference).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KinematicVsShipped {
    pub frames: usize,
    /// Pixels valid in both, over all frames.
    pub pixels: u64,
    /// Median over the frames of each frame's median |dz| (mm).
    pub median_abs_dz_mm: Option<f64>,
    /// AbsRel pooled over every common pixel of every frame.
    pub abs_rel: Option<f64>,
    /// Share of the shipped labels' valid pixels that the reprojection
    /// labels too.
    pub coverage: Option<f64>,
    pub per_frame: Vec<FrameDifference>,
}

impl KinematicVsShipped {
    /// The sequence's figures from its frames' (sorted by frame).
    pub fn of(frames: &[(FrameIndex, DepthDifference)]) -> Self {
        let mut frames = frames.to_vec();
        frames.sort_by_key(|(f, _)| *f);
        let pixels: u64 = frames.iter().map(|(_, d)| d.pixels).sum();
        let reference: u64 = frames.iter().map(|(_, d)| d.reference_pixels).sum();
        let mut medians: Vec<f64> = frames
            .iter()
            .filter_map(|(_, d)| d.median_abs_dz_mm)
            .collect();
        medians.sort_by(f64::total_cmp);
        let m = medians.len();
        let median = (m > 0).then(|| {
            if m % 2 == 1 {
                medians[m / 2]
            } else {
                0.5 * (medians[m / 2 - 1] + medians[m / 2])
            }
        });
        let rel: f64 = frames
            .iter()
            .filter_map(|(_, d)| Some(d.abs_rel? * d.pixels as f64))
            .sum();
        KinematicVsShipped {
            frames: frames.len(),
            pixels,
            median_abs_dz_mm: median,
            abs_rel: (pixels > 0).then(|| rel / pixels as f64),
            coverage: (reference > 0).then(|| pixels as f64 / reference as f64),
            per_frame: frames
                .iter()
                .map(|(f, d)| FrameDifference {
                    frame: *f,
                    pixels: d.pixels,
                    median_abs_dz_mm: d.median_abs_dz_mm,
                    abs_rel: d.abs_rel,
                })
                .collect(),
        }
    }

    /// One line for logs and `explain`.
    pub fn describe(&self) -> String {
        let opt = |v: Option<f64>, digits: usize| match v {
            Some(v) => format!("{v:.digits$}"),
            None => "-".to_string(),
        };
        format!(
            "kinematic reprojection vs shipped: median |dz| {} mm, AbsRel {}, coverage {} over {} frames ({} pixels)",
            opt(self.median_abs_dz_mm, 4),
            opt(self.abs_rel, 5),
            opt(self.coverage, 3),
            self.frames,
            self.pixels
        )
    }
}

/// Streams the shipped scene points of `source`: `f(frame, left points)` for
/// every `scene_points%06d.tiff` in it, in archive order (sorted for a
/// directory), each checked to be `2 * height` x `width`. Returns the frames
/// read. Every frame of `expected` (those with `frame_data`) must be there:
/// an archive cut short at a member boundary still parses as a shorter
/// archive, so the missing frames are how its truncation shows.
pub(super) fn for_each_shipped<E: From<FormatError>>(
    source: &FrameDataSource,
    (width, height): (u32, u32),
    expected: &[FrameIndex],
    mut f: impl FnMut(FrameIndex, XyzImage) -> Result<(), E>,
) -> Result<Vec<FrameIndex>, E> {
    let mut seen = BTreeSet::new();
    let mut failed: Option<E> = None;
    let walked = source.for_each(PerFrameKind::ScenePoints, |frame, name, r| {
        let mut bytes = Vec::new();
        r.read_to_end(&mut bytes)
            .map_err(|e| FormatError::io(name, e))?;
        let (left, _right) = read_scene_points_bytes(name, &bytes)?;
        if (left.width, left.height) != (width, height) {
            return Err(FormatError::new(
                name,
                FormatErrorKind::WrongShape {
                    expected: format!(
                        "{width}x{} (the {width}x{height} frames' left points on top of the right)",
                        2 * height
                    ),
                    found: format!("{}x{}", left.width, 2 * left.height),
                },
            ));
        }
        seen.insert(frame);
        // The caller's error stops the walk; it is returned as it is.
        f(frame, left).map_err(|e| {
            failed = Some(e);
            FormatError::invalid(name, "stopped")
        })
    });
    if let Some(e) = failed {
        return Err(e);
    }
    walked?;
    let missing: Vec<FrameIndex> = expected
        .iter()
        .filter(|f| !seen.contains(f))
        .copied()
        .collect();
    if !missing.is_empty() {
        return Err(
            FormatError::invalid(source.path(), missing_message(&missing, expected.len())).into(),
        );
    }
    Ok(seen.into_iter().collect())
}

fn missing_message(missing: &[FrameIndex], expected: usize) -> String {
    let shown: Vec<String> = missing.iter().take(10).map(|f| f.0.to_string()).collect();
    let more = if missing.len() > 10 { ", ..." } else { "" };
    format!(
        "no scene points for {} of the {expected} frames with frame_data (frames {}{more}): a truncated or incomplete archive",
        missing.len(),
        shown.join(", ")
    )
}

/// The dataset-relative name of a shipped source in messages.
pub fn shipped_name(root: &Path, source: &FrameDataSource) -> String {
    crate::domain::core::paths::rel(root, source.path())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::Grid;
    use crate::domain::dataset::scared::write_scene_points_stacked;

    fn plane(w: u32, h: u32, z: f32) -> XyzImage {
        Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| [(i % w) as f32 * 0.1, (i / w) as f32 * 0.1, z])
                .collect(),
        )
    }

    #[test]
    fn depth_difference_over_common_pixels() {
        let mut reference = plane(4, 2, 50.0);
        reference.data[0] = [0.0; 3]; // unknown in the shipped label
        let mut depth: DepthMap = Grid::filled(4, 2, 51.0);
        depth.data[1] = 0.0; // unknown in ours
        depth.data[2] = 52.0;
        let d = depth_difference(&depth, &reference);
        assert_eq!((d.pixels, d.reference_pixels), (6, 7));
        // |dz| = 2, 1, 1, 1, 1, 1: median 1, AbsRel (2 + 5) / 50 / 6.
        assert_eq!(d.median_abs_dz_mm, Some(1.0));
        assert!((d.abs_rel.unwrap() - 7.0 / 50.0 / 6.0).abs() < 1e-12);
        let none = depth_difference(&Grid::filled(4, 2, 0.0), &reference);
        assert_eq!(
            (none.pixels, none.median_abs_dz_mm, none.abs_rel),
            (0, None, None)
        );
        let seq = KinematicVsShipped::of(&[(FrameIndex(3), none), (FrameIndex(1), d)]);
        assert_eq!(seq.frames, 2);
        assert_eq!(seq.per_frame[0].frame, FrameIndex(1));
        assert_eq!(seq.median_abs_dz_mm, Some(1.0));
        assert!((seq.coverage.unwrap() - 6.0 / 14.0).abs() < 1e-12);
        assert!(
            seq.describe().contains("median |dz| 1.0000 mm"),
            "{}",
            seq.describe()
        );
    }

    #[test]
    fn the_source_is_resolved_and_named() {
        use OriginalLabelsParam::*;
        let (s, why) = OriginalSource::resolve(Auto, Some("d/data/scene_points.tar.gz"));
        assert_eq!(s, OriginalSource::ShippedScenePoints);
        assert!(why.contains("d/data/scene_points.tar.gz"));
        let (s, _) = OriginalSource::resolve(Auto, None);
        assert_eq!(s.name(), "kinematic_reprojection_fallback");
        let (s, why) = OriginalSource::resolve(Kinematic, Some("x"));
        assert_eq!(s, OriginalSource::KinematicReprojectionFallback);
        assert!(why.contains("kinematic"));
        assert_eq!(
            serde_json::to_string(&OriginalSource::ShippedScenePoints).unwrap(),
            "\"shipped_scene_points\""
        );
    }

    /// Three frames of 6x4 stacked scene points, as a directory and a tar.gz.
    fn shipped(dir: &Path, frames: u32) -> (FrameDataSource, FrameDataSource) {
        let d = dir.join("scene_points");
        std::fs::create_dir_all(&d).unwrap();
        for i in 0..frames {
            let p = d.join(PerFrameKind::ScenePoints.file_name(FrameIndex(i)));
            write_scene_points_stacked(&p, &plane(6, 4, 40.0 + i as f32), &plane(6, 4, 41.0))
                .unwrap();
        }
        let tar = dir.join("scene_points.tar.gz");
        let status = std::process::Command::new("tar")
            .arg("czf")
            .arg(&tar)
            .arg("-C")
            .arg(dir)
            .arg("scene_points")
            .status()
            .unwrap();
        assert!(status.success());
        (FrameDataSource::Dir(d), FrameDataSource::Tar(tar))
    }

    fn read_all(
        src: &FrameDataSource,
        size: (u32, u32),
        expected: &[FrameIndex],
    ) -> Result<Vec<(FrameIndex, f32)>, FormatError> {
        let mut out = Vec::new();
        for_each_shipped(src, size, expected, |f, left| {
            out.push((f, left.get(0, 0)[2]));
            Ok::<(), FormatError>(())
        })?;
        // Archive order is the archiver's (directory order).
        out.sort_by_key(|(f, _)| *f);
        Ok(out)
    }

    #[test]
    fn shipped_points_stream_from_a_directory_or_an_archive() {
        let dir = tempfile::tempdir().unwrap();
        let (d, t) = shipped(dir.path(), 3);
        let expected: Vec<FrameIndex> = (0..3).map(FrameIndex).collect();
        let want: Vec<(FrameIndex, f32)> =
            (0..3).map(|i| (FrameIndex(i), 40.0 + i as f32)).collect();
        assert_eq!(read_all(&d, (6, 4), &expected).unwrap(), want);
        assert_eq!(read_all(&t, (6, 4), &expected).unwrap(), want);
        // The wrong frame size names the member.
        let e = read_all(&t, (6, 5), &expected).unwrap_err().to_string();
        assert!(
            e.contains("scene_points.tar.gz/scene_points/scene_points00000")
                && e.contains("wrong shape: expected 6x10"),
            "{e}"
        );
        // A frame with frame_data but no scene points.
        let more: Vec<FrameIndex> = (0..5).map(FrameIndex).collect();
        let e = read_all(&t, (6, 4), &more).unwrap_err().to_string();
        assert!(
            e.contains("scene_points.tar.gz")
                && e.contains("2 of the 5 frames with frame_data (frames 3, 4)"),
            "{e}"
        );
    }

    #[test]
    fn truncated_or_garbled_scene_points_archive_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let (_, t) = shipped(dir.path(), 3);
        let expected: Vec<FrameIndex> = (0..3).map(FrameIndex).collect();
        let bytes = std::fs::read(t.path()).unwrap();
        for keep in [bytes.len() * 2 / 3, bytes.len() / 3, 30] {
            std::fs::write(t.path(), &bytes[..keep]).unwrap();
            let e = read_all(&t, (6, 4), &expected).unwrap_err().to_string();
            println!("truncated to {keep} of {} bytes: {e}", bytes.len());
            assert!(e.contains("scene_points.tar.gz"), "{e}");
        }
        let mut garbled = bytes.clone();
        for b in &mut garbled[..16] {
            *b ^= 0x5a;
        }
        std::fs::write(t.path(), &garbled).unwrap();
        let e = read_all(&t, (6, 4), &expected).unwrap_err().to_string();
        println!("garbled: {e}");
        assert!(e.contains("scene_points.tar.gz"), "{e}");
    }
}
