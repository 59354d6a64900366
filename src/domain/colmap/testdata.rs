//! Test inputs for the COLMAP code: the committed model fixture, and small
//! image sets for real COLMAP runs made from the SCARED keyframe sample.
//!
//! A crop of a picture shifted by (dx, dy) px is exactly what a pinhole
//! camera sees of a flat, fronto-parallel scene after translating by
//! (dx, dy) * Z / f, so a path of crops is a camera path with known metric
//! motion (given a chosen plane depth Z and focal length f).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::Vector3;

use super::model::Model;
use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::FrameIndex;

pub(super) fn fixture_model() -> Model {
    Model::read_binary(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/colmap/sparse/0"),
    )
    .unwrap()
}

const CROP_W: u32 = 320;
const CROP_H: u32 = 256;
const STEP_PX: f64 = 24.0;

/// `tests/fixtures/scared/Left_Image.png` box-downscaled 2x to 640x512.
fn texture() -> &'static image::RgbImage {
    static TEXTURE: OnceLock<image::RgbImage> = OnceLock::new();
    TEXTURE.get_or_init(|| {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/scared/Left_Image.png");
        let full = image::open(path).unwrap().to_rgb8();
        image::RgbImage::from_fn(full.width() / 2, full.height() / 2, |x, y| {
            let mut sum = [0u32; 3];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = full.get_pixel(2 * x + dx, 2 * y + dy);
                (0..3).for_each(|c| sum[c] += p[c] as u32);
            }
            image::Rgb(sum.map(|s| ((s + 2) / 4) as u8))
        })
    })
}

/// A camera path of crops and what is true about it.
pub struct CropPath {
    pub frames: Vec<(FrameIndex, PathBuf)>,
    pub keyframe: PathBuf,
    /// The camera every crop was taken with (OpenCV convention).
    pub intrinsics: PinholeIntrinsics,
    pub plane_depth_mm: f64,
    /// Crop offsets (px) of the frames and of the keyframe.
    frame_offsets: Vec<(f64, f64)>,
    keyframe_offset: (f64, f64),
}

impl CropPath {
    /// Frame `i`'s camera centre in the keyframe camera's frame (mm).
    pub fn centre_offset_mm(&self, i: usize) -> Vector3<f64> {
        let (fx, fy) = self.frame_offsets[i];
        let (kx, ky) = self.keyframe_offset;
        let mm_per_px = self.plane_depth_mm / self.intrinsics.fx;
        Vector3::new((fx - kx) * mm_per_px, (fy - ky) * mm_per_px, 0.0)
    }

    /// Distance between the first and last frame centres (mm).
    pub fn path_length_mm(&self) -> f64 {
        (self.centre_offset_mm(self.frame_offsets.len() - 1) - self.centre_offset_mm(0)).norm()
    }
}

fn crop(x: u32, y: u32, black: bool) -> image::RgbImage {
    let tex = texture();
    image::RgbImage::from_fn(CROP_W, CROP_H, |u, v| {
        if black {
            image::Rgb([0, 0, 0])
        } else {
            *tex.get_pixel(x + u, y + v)
        }
    })
}

/// `n` frames stepping 24 px right (and 0/6/12 px down in turn), plus a
/// keyframe half-way between frames n/2 - 1 and n/2, written as PNGs into
/// `dir`. Either may be all black.
pub(super) fn crop_path_views(
    dir: &Path,
    n: usize,
    black_frames: bool,
    black_keyframe: bool,
) -> CropPath {
    let frame_offsets: Vec<(f64, f64)> = (0..n)
        .map(|i| (20.0 + STEP_PX * i as f64, 100.0 + 6.0 * (i % 3) as f64))
        .collect();
    let mid = n / 2;
    let keyframe_offset = (20.0 + STEP_PX * (mid as f64 - 0.5), 103.0);
    assert!(
        frame_offsets
            .iter()
            .all(|(x, _)| *x as u32 + CROP_W <= texture().width()),
        "path too long"
    );
    let frames = frame_offsets
        .iter()
        .enumerate()
        .map(|(i, (x, y))| {
            let path = dir.join(format!("left_{i}.png"));
            crop(*x as u32, *y as u32, black_frames)
                .save(&path)
                .unwrap();
            (FrameIndex(i as u32), path)
        })
        .collect();
    let keyframe = dir.join("Left_Image.png");
    crop(
        keyframe_offset.0 as u32,
        keyframe_offset.1 as u32,
        black_keyframe,
    )
    .save(&keyframe)
    .unwrap();
    CropPath {
        frames,
        keyframe,
        intrinsics: PinholeIntrinsics {
            width: CROP_W,
            height: CROP_H,
            fx: 300.0,
            fy: 300.0,
            cx: (CROP_W as f64 - 1.0) / 2.0,
            cy: (CROP_H as f64 - 1.0) / 2.0,
        },
        plane_depth_mm: 100.0,
        frame_offsets,
        keyframe_offset,
    }
}
