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
//! through the engine's logged `run_command`.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::types::FrameIndex;

/// The image-sequence pattern of input and output frames: `%06d.png`, 0-based.
pub const FRAME_PATTERN: &str = "%06d.png";

/// Path of frame `index` in a directory of `%06d.png` frames.
pub fn frame_png_path(dir: &Path, index: FrameIndex) -> PathBuf {
    dir.join(format!("{}.png", index.padded()))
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
        .arg(left_right_frames.join(FRAME_PATTERN))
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::domain::raster_io::{read_rgb_png, write_rgb_png};
    use crate::domain::types::{Grid, RgbImage};

    pub(crate) fn run(mut c: Command) {
        let out = c
            .output()
            .unwrap_or_else(|e| panic!("cannot run {c:?}: {e}"));
        assert!(
            out.status.success(),
            "{c:?} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// A stacked frame: left half a colour gradient with a frame-dependent
    /// offset, right half a different one.
    pub(crate) fn stacked_frame(w: u32, eye_h: u32, k: u32) -> RgbImage {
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
        run(encode_stacked_video(&frames, &mp4, 25));
        let decoded = dir.path().join("decoded");
        std::fs::create_dir(&decoded).unwrap();
        let mut c = ffmpeg();
        c.arg("-i")
            .arg(&mp4)
            .args(["-start_number", "0", "-pix_fmt", "rgb24"])
            .arg(decoded.join(FRAME_PATTERN));
        run(c);
        for (k, img) in imgs.iter().enumerate() {
            assert_eq!(
                &read_rgb_png(&frame_png_path(&decoded, FrameIndex(k as u32))).unwrap(),
                img,
                "frame {k}"
            );
        }
        assert!(!frame_png_path(&decoded, FrameIndex(3)).exists());
    }
}
