//! The seed of every reader in [`super::READERS`]: a small valid file each,
//! from the repository's real fixtures (SCARED's `frame_data000000.json`,
//! an OpenCV-written calibration, the COLMAP model of `tests/fixtures/`)
//! or made by the library's own writers. The bounded fuzz run mutates
//! these; `examples/fuzz_seeds.rs` writes them as the `cargo fuzz` corpora.
//!
//! Seeds stay small (a few KB): a mutation run's speed is its seeds' size.

use std::path::Path;

use super::{READERS, Reader};
use crate::domain::colmap::model::Model;
use crate::domain::core::types::Grid;
use crate::domain::dataset::scared::write_scene_points_stacked;
use crate::domain::formats::{disparity_files, rasters};

/// Where the seeds' real files are, below the repository's `tests/fixtures`.
const CALIBRATION: &str = "formats/opencv5_written_calibration.yaml";
const FRAME_DATA: &str = "scared/frame_data000000.json";
/// The COLMAP model (binary; its text form is written from it).
pub const COLMAP_MODEL: &str = "colmap/sparse/0";

fn io<T, E: std::fmt::Display>(what: &Path, r: Result<T, E>) -> Result<T, String> {
    r.map_err(|e| format!("{}: {e}", what.display()))
}

/// The seed of every reader, in [`READERS`]' order. `fixtures` is the
/// repository's `tests/fixtures`; `scratch` an empty dir for the files the
/// writers make.
pub fn seeds(fixtures: &Path, scratch: &Path) -> Result<Vec<(&'static Reader, Vec<u8>)>, String> {
    let make = scratch.join("made");
    io(&make, std::fs::create_dir_all(&make))?;
    make_rasters(&make)?;
    let model_dir = fixtures.join(COLMAP_MODEL);
    let text_model = make.join("colmap_text");
    io(
        &text_model,
        Model::read_binary(&model_dir).and_then(|m| m.write_text(&text_model)),
    )?;
    let read = |p: &Path| io(p, std::fs::read(p));
    let made = |name: &str| read(&make.join(name));
    let json = read(&fixtures.join(FRAME_DATA))?;
    READERS
        .iter()
        .map(|r| {
            let seed = match r.name {
                "opencv_yaml" => read(&fixtures.join(CALIBRATION))?,
                "frame_data_json" => json.clone(),
                "frame_data_tar_gz" => tar_gz(&[
                    ("frame_data000000.json", &json),
                    ("frame_data000001.json", &json),
                ]),
                "scene_points_tar_gz" => {
                    tar_gz(&[("scene_points000000.tiff", &made("scene_points000000.tiff")?)])
                }
                "keyframe_depth_tiff" => made("left_depth_map.tiff")?,
                "scene_points_tiff" => made("scene_points000000.tiff")?,
                "float_tiff" => made("disparity.tiff")?,
                "depth_exr" => made("depth.exr")?,
                "pfm" => made("disparity.pfm")?,
                "png" => made("Left_Image.png")?,
                "tum" => TUM.to_vec(),
                "colmap_cameras_bin" | "colmap_images_bin" | "colmap_points3d_bin" => {
                    read(&model_dir.join(r.file))?
                }
                "colmap_cameras_txt" | "colmap_images_txt" | "colmap_points3d_txt" => {
                    read(&text_model.join(r.file))?
                }
                other => return Err(format!("no seed for reader {other}: add one")),
            };
            Ok((r, seed))
        })
        .collect()
}

const TUM: &[u8] = b"# fuzz seed\n# timestamp tx ty tz qx qy qz qw\n0.000000 1 2 3 0 0 0 1\n\
0.040000 1.5 2 3 0 0.0998 0 0.995\n";

/// Small rasters by the library's writers, into `make`.
fn make_rasters(make: &Path) -> Result<(), String> {
    let xyz = |w: u32, h: u32, z: f32| {
        Grid::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| {
                    [
                        i as f32 % 7.0 - 3.0,
                        (i / w) as f32 - 2.0,
                        z + i as f32 * 0.01,
                    ]
                })
                .collect(),
        )
    };
    let p = make.join("left_depth_map.tiff");
    io(&p, rasters::write_xyz_tiff(&p, &xyz(12, 8, 60.0)))?;
    let p = make.join("scene_points000000.tiff");
    io(
        &p,
        write_scene_points_stacked(&p, &xyz(10, 4, 55.0), &xyz(10, 4, 57.0)),
    )?;
    let disparity = Grid::from_vec(9, 5, (0..45).map(|i| i as f32 * 0.5).collect());
    for name in ["disparity.tiff", "disparity.pfm"] {
        let p = make.join(name);
        io(&p, disparity_files::write_disparity(&p, &disparity))?;
    }
    let p = make.join("depth.exr");
    io(&p, rasters::write_depth_exr(&p, &disparity))?;
    let rgb = Grid::from_vec(
        16,
        12,
        (0..16 * 12u32)
            .map(|i| [(i * 7) as u8, (i / 16 * 20) as u8, 128])
            .collect(),
    );
    let p = make.join("Left_Image.png");
    io(&p, rasters::write_rgb_png(&p, &rgb))
}

/// A `.tar.gz` of `members` under `keyframe_1/data/`, as SCARED's archives.
fn tar_gz(members: &[(&str, &[u8])]) -> Vec<u8> {
    let mut t = tar::Builder::new(Vec::new());
    for (name, bytes) in members {
        let mut h = tar::Header::new_gnu();
        h.set_size(bytes.len() as u64);
        h.set_mode(0o644);
        h.set_cksum();
        t.append_data(&mut h, format!("keyframe_1/data/{name}"), *bytes)
            .expect("appending to an in-memory tar");
    }
    let tar = t.into_inner().expect("an in-memory tar");
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    std::io::Write::write_all(&mut e, &tar).expect("gzip into memory");
    e.finish().expect("gzip into memory")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_reader_has_a_seed_that_reads() {
        let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
        let tmp = tempfile::tempdir().unwrap();
        let seeds = seeds(&fixtures, tmp.path()).unwrap();
        assert_eq!(seeds.len(), READERS.len());
        for (r, seed) in seeds {
            let dir = tmp.path().join(r.name);
            std::fs::create_dir_all(&dir).unwrap();
            r.setup(&dir, &fixtures.join(COLMAP_MODEL)).unwrap();
            assert!(
                seed.len() < 100_000,
                "{}: a {}-byte seed",
                r.name,
                seed.len()
            );
            assert_eq!(r.run(&dir, &seed), Ok(()), "the seed of {}", r.name);
        }
    }
}
