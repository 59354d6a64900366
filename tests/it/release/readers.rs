//! The release's rasters open, with the values scaredc wrote, in the readers
//! researchers load them with: depth EXRs in OpenEXR, OpenCV and imageio,
//! scene-point TIFFs in OpenCV, imageio and tifffile
//! (`tests/python/read_rasters.py`, real Python packages installed by
//! `scripts/setup.sh`; a missing one fails the test, it is never skipped).

use std::path::{Path, PathBuf};
use std::process::Command;

use scaredc::domain::core::types::Grid;
use scaredc::domain::reproject::release::{write_release_depth, write_release_scene_points};

/// A deterministic spread of float32 values (several magnitudes, exact
/// bit patterns that a lossy or half-float path would change).
fn values(n: usize, seed: u32) -> Vec<f32> {
    let mut x = seed.wrapping_mul(2_654_435_761).max(1);
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let unit = (x >> 8) as f32 / (1u32 << 24) as f32;
            20.0 + 280.0 * unit + (x & 0xff) as f32 * 1e-5
        })
        .collect()
}

fn write_f32(path: &Path, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

fn read_rasters(args: &[String]) -> String {
    let script = crate::support::python_checker("read_rasters.py");
    let out = Command::new("python3")
        .arg(&script)
        .args(args)
        .env("OPENCV_IO_ENABLE_OPENEXR", "1")
        .output()
        .expect("python3 runs (scripts/setup.sh installs the readers)");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "reading scaredc's rasters in python failed ({}):\n{}\n{}",
        out.status,
        stdout,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn arg(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// Bigger than one EXR block (16 lines) and one TIFF strip, odd sizes.
const W: u32 = 333;
const H: u32 = 77;

#[test]
fn depth_exr_reads_the_same_in_openexr_opencv_and_imageio() {
    let dir = tempfile::tempdir().unwrap();
    let mut depth = values((W * H) as usize, 7);
    // Invalid pixels: a block, a column, and non-finite or negative values
    // that the release writer stores as 0.
    for v in 10..30 {
        for u in 40..90 {
            depth[(v * W + u) as usize] = 0.0;
        }
    }
    for v in 0..H {
        depth[(v * W + W - 1) as usize] = f32::NAN;
    }
    depth[5] = -3.0;
    depth[6] = f32::INFINITY;
    let path = dir.path().join("depth000004.exr");
    write_release_depth(&path, &Grid::from_vec(W, H, depth.clone())).unwrap();
    let written: Vec<f32> = depth
        .iter()
        .map(|&z| if z.is_finite() && z > 0.0 { z } else { 0.0 })
        .collect();
    assert!(written.iter().filter(|&&z| z == 0.0).count() > 1000);
    let raw = dir.path().join("depth.f32");
    write_f32(&raw, &written);
    let got = read_rasters(&[
        "exr".into(),
        arg(&path),
        arg(&raw),
        W.to_string(),
        H.to_string(),
    ]);
    for reader in ["OpenEXR", "cv2", "imageio"] {
        assert!(
            got.contains(&format!("ok {reader} {}", path.display())),
            "{reader} did not read the file:\n{got}"
        );
    }
}

#[test]
fn scene_point_tiff_reads_the_same_in_opencv_imageio_and_tifffile() {
    let dir = tempfile::tempdir().unwrap();
    let v = values((W * H * 3) as usize, 11);
    let mut xyz: Vec<[f32; 3]> = v
        .chunks_exact(3)
        .map(|p| [p[0] - 150.0, p[1] - 150.0, p[2]])
        .collect();
    for p in xyz.iter_mut().take((W * 12) as usize) {
        *p = [0.0; 3]; // invalid rows at the top
    }
    xyz[(W * 20 + 3) as usize] = [f32::NAN; 3]; // written as 0
    let path: PathBuf = dir.path().join("scene_points000004.tiff");
    write_release_scene_points(&path, &Grid::from_vec(W, H, xyz.clone())).unwrap();
    let written: Vec<f32> = xyz
        .iter()
        .flat_map(|p| {
            if p.iter().all(|c| c.is_finite()) && p[2] > 0.0 {
                *p
            } else {
                [0.0; 3]
            }
        })
        .collect();
    let raw = dir.path().join("xyz.f32");
    write_f32(&raw, &written);
    let got = read_rasters(&[
        "xyz".into(),
        arg(&path),
        arg(&raw),
        W.to_string(),
        H.to_string(),
    ]);
    for reader in ["cv2", "imageio", "tifffile"] {
        assert!(
            got.contains(&format!("ok {reader} {}", path.display())),
            "{reader} did not read the file:\n{got}"
        );
    }
    // And it is the compressed form the release ships.
    let raw_size = u64::from(W * H) * 12;
    let size = std::fs::metadata(&path).unwrap().len();
    assert!(
        size < raw_size,
        "{size} B is not below the raw {raw_size} B"
    );
}
