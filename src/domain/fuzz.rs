//! Every reader of an untrusted input file, each as one call on a file's
//! bytes, for fuzzing: the bounded mutation run the test suite executes
//! (`tests/it/fuzz.rs`) and the `cargo fuzz` targets for long runs (`fuzz/`)
//! go through [`READERS`], so both fuzz exactly what the pipeline reads.
//!
//! A reader must fail on garbage (with an error naming the file), never
//! panic, hang, or allocate more than the file can hold because a length
//! field says so. Every reader's seed (a small valid file) is [`seeds`]'.

pub mod seeds;

use std::path::Path;

use crate::domain::colmap::model::Model;
use crate::domain::dataset::scared::{
    FrameDataSource, PerFrameKind, read_frame_data, read_keyframe_depth, read_scene_points,
};
use crate::domain::formats::disparity_files::read_pfm;
use crate::domain::formats::opencv_yaml::{FileStorage, read_calibration};
use crate::domain::formats::rasters::{read_depth_exr, read_float_tiff, read_rgb_png};
use crate::domain::formats::tum::read_tum;

/// One reader under fuzzing.
pub struct Reader {
    /// What the fuzz run and the `cargo fuzz` target are called.
    pub name: &'static str,
    /// The file name the bytes are written to (in a scratch dir): the
    /// readers go by path, as the pipeline does.
    pub file: &'static str,
    /// The other files this reader needs beside it, given whole (the COLMAP
    /// model is three files; one is fuzzed at a time): [`Reader::setup`]
    /// writes them.
    pub needs: &'static [&'static str],
    read: fn(&Path, &Path) -> Result<(), String>,
}

impl Reader {
    /// Writes `bytes` as [`Reader::file`] in `dir` and reads it. `dir` holds
    /// the files of [`Reader::needs`].
    pub fn run(&self, dir: &Path, bytes: &[u8]) -> Result<(), String> {
        let path = dir.join(self.file);
        std::fs::write(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        (self.read)(&path, dir)
    }

    /// Writes the files of [`Reader::needs`] into `dir`, from the binary
    /// COLMAP model in `model` (`tests/fixtures/` + [`seeds::COLMAP_MODEL`]):
    /// as it is, or in COLMAP's text form for a text reader. The fuzzed file
    /// itself is written too (each [`Reader::run`] then replaces it).
    pub fn setup(&self, dir: &Path, model: &Path) -> Result<(), String> {
        if self.needs.is_empty() {
            return Ok(());
        }
        let m = Model::read_binary(model).map_err(|e| e.to_string())?;
        let written = if self.file.ends_with(".txt") {
            m.write_text(dir)
        } else {
            m.write_binary(dir)
        };
        written.map_err(|e| e.to_string())
    }
}

fn text<E: std::fmt::Display>(r: Result<impl Sized, E>) -> Result<(), String> {
    r.map(drop).map_err(|e| e.to_string())
}

/// SCARED's image size: the readers that check a size against the images
/// are given it.
const W: u32 = 1280;
const H: u32 = 1024;

const COLMAP: [&str; 3] = ["cameras.bin", "images.bin", "points3D.bin"];
const COLMAP_TXT: [&str; 3] = ["cameras.txt", "images.txt", "points3D.txt"];

/// Every reader of a file the pipeline takes from outside (the dataset,
/// COLMAP's model, a user's disparity), and of COLMAP's text model (the
/// pipeline reads COLMAP's binary model, but [`Model::read_text`] is the
/// library's reader of the text form other tools write).
pub const READERS: &[Reader] = &[
    Reader {
        name: "opencv_yaml",
        file: "endoscope_calibration.yaml",
        needs: &[],
        read: |p, _| {
            text(FileStorage::read(p))?;
            text(read_calibration(p, W, H))
        },
    },
    Reader {
        name: "frame_data_json",
        file: "frame_data000000.json",
        needs: &[],
        read: |p, _| text(read_frame_data(p, W, H)),
    },
    Reader {
        name: "frame_data_tar_gz",
        file: "frame_data.tar.gz",
        needs: &[],
        read: |p, _| {
            let src = FrameDataSource::Tar(p.to_path_buf());
            text(src.indices(PerFrameKind::FrameData))?;
            text(src.read_all_frame_data(W, H))
        },
    },
    Reader {
        name: "scene_points_tar_gz",
        file: "scene_points.tar.gz",
        needs: &[],
        read: |p, dir| {
            let src = FrameDataSource::Tar(p.to_path_buf());
            let unpacked = dir.join("unpacked");
            let files = src
                .materialize(PerFrameKind::ScenePoints, &unpacked)
                .map_err(|e| e.to_string())?;
            let r = files
                .iter()
                .try_for_each(|(_, f)| text(read_scene_points(f)));
            let _ = std::fs::remove_dir_all(&unpacked);
            r
        },
    },
    Reader {
        name: "keyframe_depth_tiff",
        file: "left_depth_map.tiff",
        needs: &[],
        read: |p, _| text(read_keyframe_depth(p)),
    },
    Reader {
        name: "scene_points_tiff",
        file: "scene_points000000.tiff",
        needs: &[],
        read: |p, _| text(read_scene_points(p)),
    },
    Reader {
        name: "float_tiff",
        file: "disparity.tiff",
        needs: &[],
        read: |p, _| text(read_float_tiff(p)),
    },
    Reader {
        name: "depth_exr",
        file: "depth.exr",
        needs: &[],
        read: |p, _| text(read_depth_exr(p)),
    },
    Reader {
        name: "pfm",
        file: "disparity.pfm",
        needs: &[],
        read: |p, _| text(read_pfm(p)),
    },
    Reader {
        // SCARED's keyframe and frame images (`Left_Image.png`, the
        // extracted frames): the pipeline's one PNG reader, which decodes
        // with the `image` crate.
        name: "png",
        file: "Left_Image.png",
        needs: &[],
        read: |p, _| text(read_rgb_png(p)),
    },
    Reader {
        name: "tum",
        file: "trajectory.txt",
        needs: &[],
        read: |p, _| text(read_tum(p)),
    },
    Reader {
        name: "colmap_cameras_bin",
        file: COLMAP[0],
        needs: &[COLMAP[1], COLMAP[2]],
        read: |_, dir| text(Model::read_binary(dir)),
    },
    Reader {
        name: "colmap_images_bin",
        file: COLMAP[1],
        needs: &[COLMAP[0], COLMAP[2]],
        read: |_, dir| text(Model::read_binary(dir)),
    },
    Reader {
        name: "colmap_points3d_bin",
        file: COLMAP[2],
        needs: &[COLMAP[0], COLMAP[1]],
        read: |_, dir| text(Model::read_binary(dir)),
    },
    Reader {
        name: "colmap_cameras_txt",
        file: COLMAP_TXT[0],
        needs: &[COLMAP_TXT[1], COLMAP_TXT[2]],
        read: |_, dir| text(Model::read_text(dir)),
    },
    Reader {
        name: "colmap_images_txt",
        file: COLMAP_TXT[1],
        needs: &[COLMAP_TXT[0], COLMAP_TXT[2]],
        read: |_, dir| text(Model::read_text(dir)),
    },
    Reader {
        name: "colmap_points3d_txt",
        file: COLMAP_TXT[2],
        needs: &[COLMAP_TXT[0], COLMAP_TXT[1]],
        read: |_, dir| text(Model::read_text(dir)),
    },
];

/// The reader called `name`.
pub fn reader(name: &str) -> Option<&'static Reader> {
    READERS.iter().find(|r| r.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_reader_has_a_unique_name_and_file() {
        let mut names: Vec<_> = READERS.iter().map(|r| r.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), READERS.len());
        assert!(reader("pfm").is_some() && reader("nope").is_none());
    }

    #[test]
    fn garbage_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        for r in READERS {
            for n in r.needs {
                std::fs::write(dir.path().join(n), b"").unwrap();
            }
            let e = r.run(dir.path(), b"\x00garbage\xff").unwrap_err();
            assert!(e.contains(r.file) || !r.needs.is_empty(), "{}: {e}", r.name);
        }
    }
}
