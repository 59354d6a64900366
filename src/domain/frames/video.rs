//! SCARED's stereo video `rgb.mp4` (left eye on the top half, right eye on
//! the bottom half, each eye W x H; 1280 x 1024 in SCARED, smaller in
//! synthetic datasets): encoding from stacked frames, extracting the eyes as
//! PNGs with real ffmpeg, and counting frames with ffprobe.
//!
//! Frame k of the video goes with `frame_data%06d.json` k, 0-based. ffmpeg
//! numbers image-sequence output from 1 by default (the published SCARED-C
//! code was off by one there), so every command here passes
//! `-start_number 0` explicitly.
//!
//! Commands are returned as [`Command`]s, not run, so that the stage runs them
//! through the engine's logged `run_command` ([`run`] takes the
//! runner as a closure).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::domain::core::types::FrameIndex;
use crate::domain::dataset::scared::FrameDataSource;
use crate::domain::formats::error::{FormatError, FormatErrorKind};

/// `SEQ/frames/frames.json`: what downstream stages need to know about the frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameList {
    pub width: u32,
    pub height: u32,
    pub frames: Vec<FrameIndex>,
}

/// A sequence's frames: without a video (`None`), an empty list of
/// `width` x `height` (the keyframe image's size); with one, both eyes of
/// every frame extracted to `left`/`right` (`%06d.png`, 0-based) after
/// parsing every `frame_data`, checking their count against the video's
/// and the eye size against the keyframe's. `run_command` runs the ffmpeg command (logged by the caller).
pub fn run(
    (width, height): (u32, u32),
    video: Option<(&Path, Option<FrameDataSource>)>,
    left: &Path,
    right: &Path,
    run_command: impl FnOnce(&mut Command) -> anyhow::Result<()>,
) -> anyhow::Result<FrameList> {
    let mut list = FrameList {
        width,
        height,
        frames: Vec::new(),
    };
    let Some((video, frame_data)) = video else {
        return Ok(list);
    };
    let info = probe_video(video)?;
    let source = frame_data.context("a video needs frame_data")?;
    // Every frame_data is parsed now (one pass over a tar), so a garbled
    // one (a 3x4 pose, a missing key) fails this sequence here, naming the
    // file, rather than after COLMAP has run on it.
    let indices: Vec<FrameIndex> = (source.read_all_frame_data(width, height)?.iter())
        .map(|(i, _)| *i)
        .collect();
    check_frame_count(video, info.frames(), &indices)?;
    if info.eye_size() != (width, height) {
        anyhow::bail!(
            "{}: video eye size {}x{} differs from the keyframe image {}x{}",
            video.display(),
            info.eye_size().0,
            info.eye_size().1,
            width,
            height
        );
    }
    std::fs::create_dir_all(left)?;
    std::fs::create_dir_all(right)?;
    run_command(&mut extract_stereo_frames(video, &info, left, right))?;
    // ffmpeg exits 0 on a video cut short; check every frame arrived.
    for f in &indices {
        for dir in [left, right] {
            let p = frame_png_path(dir, *f);
            if !p.is_file() {
                anyhow::bail!(
                    "{}: ffmpeg wrote no frame {} ({})",
                    video.display(),
                    f,
                    p.display()
                );
            }
        }
    }
    list.frames = indices;
    Ok(list)
}

/// The image-sequence pattern of input and output frames: `%06d.png`, 0-based.
pub(super) const FRAME_PATTERN: &str = "%06d.png";

/// Path of frame `index` in a directory of `%06d.png` frames.
pub fn frame_png_path(dir: &Path, index: FrameIndex) -> PathBuf {
    dir.join(format!("{}.png", index.padded()))
}

/// `dir/%06d.png` as an ffmpeg image-sequence pattern: a `%` in the
/// directory itself must be doubled, or ffmpeg reads it as a conversion.
fn sequence_pattern(dir: &Path) -> std::ffi::OsString {
    let escaped = dir.to_string_lossy().replace('%', "%%");
    Path::new(&escaped).join(FRAME_PATTERN).into_os_string()
}

fn ffmpeg() -> Command {
    let mut c = Command::new("ffmpeg");
    c.args(["-hide_banner", "-loglevel", "error", "-nostdin", "-y"]);
    c
}

/// Encodes a directory of stacked (left on top) PNGs `%06d.png`, numbered
/// from 0, into `out_mp4`.
///
/// Codec choice: H.264 in RGB (`libx264rgb`) at `-qp 0`, which is
/// mathematically lossless, so synthetic tests measure our pipeline and not
/// codec blur or chroma subsampling. (`libx264 -qp 0 -pix_fmt yuv444p` is
/// only "lossless-ish": the RGB->YUV conversion rounds.) The result is a
/// High 4:4:4 Predictive stream, which ffmpeg and OpenCV decode; some
/// hardware players do not, which does not matter for test data.
pub fn encode_stacked_video(left_right_frames: &Path, out_mp4: &Path, fps: u32) -> Command {
    let mut c = ffmpeg();
    c.arg("-framerate")
        .arg(fps.to_string())
        .args(["-start_number", "0", "-i"])
        .arg(sequence_pattern(left_right_frames))
        .args([
            "-c:v",
            "libx264rgb",
            "-qp",
            "0",
            "-preset",
            "veryfast",
            "-pix_fmt",
            "rgb24",
        ])
        .arg(out_mp4);
    c
}

/// What ffprobe says about a stacked stereo video. Only [`probe_video`]
/// makes one, so the height is known to be even (two equal eyes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VideoInfo {
    width: u32,
    height: u32,
    frames: u32,
}

impl VideoInfo {
    /// Size of one eye: the full width and half the height.
    pub fn eye_size(&self) -> (u32, u32) {
        (self.width, self.height / 2)
    }

    /// The stacked frame size.
    pub fn stacked_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    pub fn frames(&self) -> u32 {
        self.frames
    }
}

/// Probes the first video stream with ffprobe: size and frame count.
///
/// Counts packets (`-count_packets`), not decoded frames: it only demuxes, so
/// it is fast on SCARED's long videos, and for H.264 in MP4 one packet is one
/// frame. A stacked video must have an even height.
pub fn probe_video(video: &Path) -> Result<VideoInfo, FormatError> {
    let mut c = Command::new("ffprobe");
    c.args(["-v", "error", "-select_streams", "v:0", "-count_packets"])
        .args([
            "-show_entries",
            "stream=width,height,nb_read_packets",
            "-of",
            "json",
        ])
        .arg(video);
    let tool_error = |message: String| {
        FormatError::new(
            video,
            FormatErrorKind::Tool {
                command: "ffprobe".to_string(),
                message,
            },
        )
    };
    if !video.exists() {
        return Err(FormatError::new(video, FormatErrorKind::Missing));
    }
    let out = c
        .output()
        .map_err(|e| tool_error(format!("cannot run ffprobe: {e}")))?;
    if !out.status.success() {
        return Err(tool_error(
            String::from_utf8_lossy(&out.stderr).trim().to_string(),
        ));
    }
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| tool_error(format!("unreadable ffprobe output: {e}")))?;
    let stream = v["streams"]
        .get(0)
        .ok_or_else(|| FormatError::invalid(video, "no video stream"))?;
    let field = |name: &str| -> Result<u32, FormatError> {
        let f = &stream[name];
        // ffprobe prints counts as strings and sizes as numbers.
        f.as_u64()
            .or_else(|| f.as_str().and_then(|s| s.parse().ok()))
            .and_then(|n| u32::try_from(n).ok())
            .ok_or_else(|| tool_error(format!("ffprobe gave no {name} ({f})")))
    };
    let (width, height, frames) = (field("width")?, field("height")?, field("nb_read_packets")?);
    if height % 2 != 0 {
        return Err(FormatError::new(
            video,
            FormatErrorKind::WrongShape {
                expected: "an even height (left eye on top of right eye)".to_string(),
                found: format!("{width}x{height}"),
            },
        ));
    }
    Ok(VideoInfo {
        width,
        height,
        frames,
    })
}

/// The number of frames of `video` (see [`probe_video`]).
pub fn probe_frame_count(video: &Path) -> Result<u32, FormatError> {
    Ok(probe_video(video)?.frames)
}

/// Checks that video frame k has `frame_data%06d.json` k for every k, and
/// nothing else: `frame_data` (sorted) must be exactly 0..video_frames.
pub(super) fn check_frame_count(
    video: &Path,
    video_frames: u32,
    frame_data: &[FrameIndex],
) -> Result<(), FormatError> {
    let n = u32::try_from(frame_data.len()).expect("fewer than 2^32 frames");
    if n != video_frames {
        return Err(FormatError::new(
            video,
            FormatErrorKind::FrameCountMismatch {
                video: video_frames,
                frame_data: n,
            },
        ));
    }
    if let Some((k, f)) = frame_data
        .iter()
        .enumerate()
        .find(|(k, f)| f.0 as usize != *k)
    {
        return Err(FormatError::invalid(
            video,
            format!(
                "frame_data is not numbered 0..{n}: entry {k} is frame_data{}.json",
                f.padded()
            ),
        ));
    }
    Ok(())
}

/// Extracts both eyes of every frame: the top half of frame k to
/// `left_dir/%06d.png` k and the bottom half to `right_dir/%06d.png` k,
/// 0-based (`-start_number 0`), as 8-bit RGB PNGs. Decodes the video once.
///
/// `-fps_mode passthrough` stops ffmpeg from duplicating or dropping frames
/// to fit a constant rate, which would break the frame k <-> frame_data k
/// pairing. `-pred mixed` picks PNG's row filter per row (ffmpeg's default
/// is none): lossless, and a real SCARED frame (the dataset-8 sample's right
/// image) went from 3.39 to 2.03 MB; these files are the release's
/// `rgb_frames/` and the right frames a compact release ships. The
/// directories must exist.
pub fn extract_stereo_frames(
    video: &Path,
    info: &VideoInfo,
    left_dir: &Path,
    right_dir: &Path,
) -> Command {
    let (w, h) = info.eye_size();
    let filter = format!(
        "[0:v]split=2[top][bottom];[top]crop={w}:{h}:0:0[left];[bottom]crop={w}:{h}:0:{h}[right]"
    );
    let mut c = ffmpeg();
    c.arg("-i").arg(video).args(["-filter_complex", &filter]);
    for (label, dir) in [("[left]", left_dir), ("[right]", right_dir)] {
        c.args([
            "-map",
            label,
            "-fps_mode",
            "passthrough",
            "-start_number",
            "0",
            "-pix_fmt",
            "rgb24",
            "-pred",
            "mixed",
        ])
        .arg(sequence_pattern(dir));
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::{Grid, RgbImage};
    use crate::domain::formats::rasters::{read_rgb_png, write_rgb_png};
    use crate::domain::test_support::run_to_success;

    #[test]
    fn a_sequence_without_video_lists_no_frames_and_runs_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let (left, right) = (dir.path().join("left"), dir.path().join("right"));
        let list = run((320, 256), None, &left, &right, |_| {
            panic!("no video, no ffmpeg")
        })
        .unwrap();
        assert_eq!(
            list,
            FrameList {
                width: 320,
                height: 256,
                frames: Vec::new()
            }
        );
        assert!(!left.exists() && !right.exists());
    }

    #[test]
    fn a_video_without_frame_data_is_refused_before_ffmpeg_runs() {
        let dir = tempfile::tempdir().unwrap();
        let (left, right) = (dir.path().join("left"), dir.path().join("right"));
        let video = test_video(dir.path(), 2);
        let err = run((32, 12), Some((&video, None)), &left, &right, |_| {
            panic!("refused before extraction")
        })
        .expect_err("a video needs frame_data");
        assert!(
            format!("{err:#}").contains("a video needs frame_data"),
            "{err:#}"
        );
    }

    /// A stacked frame: left half a colour gradient with a frame-dependent
    /// offset, right half a different one.
    fn stacked_frame(w: u32, eye_h: u32, k: u32) -> RgbImage {
        let data = (0..2 * eye_h)
            .flat_map(|y| {
                (0..w).map(move |x| {
                    if y < eye_h {
                        [(x * 7 + k * 30) as u8, (y * 5) as u8, 200]
                    } else {
                        [10, ((y - eye_h) * 3 + k * 20) as u8, (x * 11) as u8]
                    }
                })
            })
            .collect();
        Grid::from_vec(w, 2 * eye_h, data)
    }

    #[test]
    fn stacked_video_encoding_is_lossless() {
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path().join("stacked");
        std::fs::create_dir(&frames).unwrap();
        let imgs: Vec<RgbImage> = (0..3).map(|k| stacked_frame(32, 16, k)).collect();
        for (k, img) in imgs.iter().enumerate() {
            write_rgb_png(&frame_png_path(&frames, FrameIndex(k as u32)), img).unwrap();
        }
        let mp4 = dir.path().join("rgb.mp4");
        run_to_success(encode_stacked_video(&frames, &mp4, 25));
        let decoded = dir.path().join("decoded");
        std::fs::create_dir(&decoded).unwrap();
        let mut c = ffmpeg();
        c.arg("-i")
            .arg(&mp4)
            .args(["-start_number", "0", "-pix_fmt", "rgb24"])
            .arg(decoded.join(FRAME_PATTERN));
        run_to_success(c);
        for (k, img) in imgs.iter().enumerate() {
            assert_eq!(
                &read_rgb_png(&frame_png_path(&decoded, FrameIndex(k as u32))).unwrap(),
                img,
                "frame {k}"
            );
        }
        assert!(!frame_png_path(&decoded, FrameIndex(3)).exists());
    }

    fn test_video(dir: &Path, frames: u32) -> PathBuf {
        let p = dir.join("rgb.mp4");
        let mut c = ffmpeg();
        c.args([
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=32x24:rate=10",
            "-frames:v",
            &frames.to_string(),
        ])
        .args(["-pix_fmt", "yuv420p"])
        .arg(&p);
        run_to_success(c);
        p
    }

    #[test]
    fn probes_size_and_frame_count() {
        let dir = tempfile::tempdir().unwrap();
        let v = test_video(dir.path(), 4);
        let info = probe_video(&v).unwrap();
        assert_eq!(info.stacked_size(), (32, 24));
        assert_eq!(info.eye_size(), (32, 12));
        assert_eq!(probe_frame_count(&v).unwrap(), 4);
    }

    #[test]
    fn frame_count_mismatch_names_both_numbers() {
        let dir = tempfile::tempdir().unwrap();
        let v = test_video(dir.path(), 3);
        let n = probe_frame_count(&v).unwrap();
        let frame_data: Vec<FrameIndex> = (0..5).map(FrameIndex).collect();
        let e = check_frame_count(&v, n, &frame_data).unwrap_err();
        assert!(
            matches!(
                e.kind,
                FormatErrorKind::FrameCountMismatch {
                    video: 3,
                    frame_data: 5
                }
            ),
            "{e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("rgb.mp4")
                && msg.contains("video has 3 frames")
                && msg.contains("5 frame_data"),
            "{msg}"
        );
        check_frame_count(&v, n, &frame_data[..3]).unwrap();
        let gap = [FrameIndex(0), FrameIndex(1), FrameIndex(3)];
        assert!(
            check_frame_count(&v, n, &gap)
                .unwrap_err()
                .to_string()
                .contains("frame_data000003.json")
        );
    }

    #[test]
    fn bad_videos_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("rgb.mp4");
        std::fs::write(&bad, b"not a video").unwrap();
        let e = probe_video(&bad).unwrap_err();
        assert!(
            matches!(e.kind, FormatErrorKind::Tool { .. }) && e.to_string().contains("rgb.mp4"),
            "{e}"
        );
        let missing = dir.path().join("none.mp4");
        assert!(matches!(
            probe_video(&missing).unwrap_err().kind,
            FormatErrorKind::Missing
        ));
        let odd = dir.path().join("odd.mp4");
        let mut c = ffmpeg();
        c.args([
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=32x25:rate=10",
            "-frames:v",
            "1",
            "-c:v",
            "libx264rgb",
        ])
        .arg(&odd);
        run_to_success(c);
        assert!(matches!(
            probe_video(&odd).unwrap_err().kind,
            FormatErrorKind::WrongShape { .. }
        ));
    }

    /// Regression test for the published SCARED-C off-by-one: ffmpeg's
    /// default numbering starts at 1; ours must start at 0, and the top half
    /// must land in the left directory.
    #[test]
    fn extraction_is_zero_based_and_crops_left_top_right_bottom() {
        let dir = tempfile::tempdir().unwrap();
        let stacked = dir.path().join("stacked");
        std::fs::create_dir(&stacked).unwrap();
        let (w, eye_h) = (32, 16);
        // Frame k: top half red, bottom half blue, with a frame-number marker
        // in the green channel so a shifted numbering is caught too.
        for k in 0..3u32 {
            let data = (0..2 * eye_h)
                .flat_map(|y| {
                    (0..w).map(move |_| {
                        if y < eye_h {
                            [255, k as u8 * 60, 0]
                        } else {
                            [0, k as u8 * 60, 255]
                        }
                    })
                })
                .collect();
            write_rgb_png(
                &frame_png_path(&stacked, FrameIndex(k)),
                &Grid::from_vec(w, 2 * eye_h, data),
            )
            .unwrap();
        }
        let mp4 = dir.path().join("rgb.mp4");
        run_to_success(encode_stacked_video(&stacked, &mp4, 10));
        let info = probe_video(&mp4).unwrap();
        assert_eq!(info.frames(), 3);
        let (left, right) = (dir.path().join("left"), dir.path().join("right"));
        std::fs::create_dir(&left).unwrap();
        std::fs::create_dir(&right).unwrap();
        run_to_success(extract_stereo_frames(&mp4, &info, &left, &right));
        for k in 0..3u32 {
            let l = read_rgb_png(&frame_png_path(&left, FrameIndex(k))).unwrap();
            let r = read_rgb_png(&frame_png_path(&right, FrameIndex(k))).unwrap();
            assert_eq!((l.width, l.height), (w, eye_h));
            assert_eq!((r.width, r.height), (w, eye_h));
            assert!(
                l.data.iter().all(|p| *p == [255, k as u8 * 60, 0]),
                "left frame {k}: {:?}",
                l.data[0]
            );
            assert!(
                r.data.iter().all(|p| *p == [0, k as u8 * 60, 255]),
                "right frame {k}: {:?}",
                r.data[0]
            );
        }
        assert!(!frame_png_path(&left, FrameIndex(3)).exists());
        assert_eq!(std::fs::read_dir(&left).unwrap().count(), 3);
    }
}

#[cfg(test)]
mod percent_regression {
    use super::*;
    use crate::domain::test_support::run_to_success;

    /// The engine once staged outputs under `frames%2Fdataset_1...`, and
    /// ffmpeg read the `%2F` as a pattern conversion ("Cannot write more
    /// than one file with the same name").
    #[test]
    fn percent_in_output_dir_regression() {
        let dir = tempfile::tempdir().unwrap();
        let mp4 = dir.path().join("rgb.mp4");
        let mut c = ffmpeg();
        c.args([
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=32x48:rate=10",
            "-frames:v",
            "3",
        ])
        .args(["-pix_fmt", "yuv420p"])
        .arg(&mp4);
        run_to_success(c);
        let info = probe_video(&mp4).unwrap();
        let base = dir.path().join("frames%2Fdataset_1%06d");
        let (left, right) = (base.join("left"), base.join("right"));
        std::fs::create_dir_all(&left).unwrap();
        std::fs::create_dir_all(&right).unwrap();
        run_to_success(extract_stereo_frames(&mp4, &info, &left, &right));
        for k in 0..3 {
            assert!(frame_png_path(&left, FrameIndex(k)).is_file(), "left {k}");
            assert!(frame_png_path(&right, FrameIndex(k)).is_file(), "right {k}");
        }
    }
}
