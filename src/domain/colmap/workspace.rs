//! The folder one COLMAP run works in ([`ColmapWorkspace`]): the linked
//! images, the database, the pairs and image lists, and the mapper's and the
//! registrator's output folders, one pair per ladder attempt.

use std::path::{Path, PathBuf};

use super::{ColmapError, KEYFRAME_IMAGE_NAME, frame_image_name};
use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::FrameIndex;

/// The folder one COLMAP run works in. Use a scratch folder, not the task's
/// staging folder: the database and the linked images are not outputs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ColmapWorkspace {
    pub root: PathBuf,
    /// The mapper's output folder below `root` (one per ladder attempt).
    sparse: String,
}

impl ColmapWorkspace {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        ColmapWorkspace {
            root: root.into(),
            sparse: "sparse".to_string(),
        }
    }

    /// The same images and database, with the mapper writing to `sparse_NAME`.
    pub fn with_sparse(&self, name: &str) -> Self {
        ColmapWorkspace {
            root: self.root.clone(),
            sparse: format!("sparse_{name}"),
        }
    }

    pub fn images_dir(&self) -> PathBuf {
        self.root.join("images")
    }

    pub fn database_path(&self) -> PathBuf {
        self.root.join("database.db")
    }

    pub fn pairs_path(&self) -> PathBuf {
        self.root.join("keyframe_pairs.txt")
    }

    /// The images the mapper maps when `map_every` > 1 (one name a line).
    pub fn image_list_path(&self) -> PathBuf {
        self.root.join("mapped_images.txt")
    }

    /// Where `image_registrator` writes the model with every frame it
    /// registered (`registered_NAME/0`), next to the mapper's `sparse_NAME`.
    pub fn registered_dir(&self) -> PathBuf {
        self.root
            .join(self.sparse.replacen("sparse", "registered", 1))
    }

    /// Where the mapper writes `0/`, `1/`, ...
    pub fn sparse_dir(&self) -> PathBuf {
        self.root.join(&self.sparse)
    }

    /// Links the frames and the keyframe into `images/` under the names
    /// [`frame_image_name`] and [`KEYFRAME_IMAGE_NAME`], after checking that
    /// each is a PNG of the calibrated size (one shared camera needs one
    /// size). Returns the frames, sorted.
    pub fn link_images(
        &self,
        frames: &[(FrameIndex, PathBuf)],
        keyframe_image: &Path,
        intrinsics: &PinholeIntrinsics,
    ) -> Result<Vec<FrameIndex>, ColmapError> {
        let dir = self.images_dir();
        std::fs::create_dir_all(&dir).map_err(|source| ColmapError::Io {
            path: dir.clone(),
            source,
        })?;
        let mut sorted: Vec<&(FrameIndex, PathBuf)> = frames.iter().collect();
        sorted.sort_by_key(|(f, _)| *f);
        if let Some(w) = sorted.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(ColmapError::Input {
                path: w[1].1.clone(),
                message: format!("frame {} given twice", w[1].0),
            });
        }
        let items = sorted
            .iter()
            .map(|(f, p)| (frame_image_name(*f), p.as_path()));
        for (name, src) in items.chain(std::iter::once((
            KEYFRAME_IMAGE_NAME.to_string(),
            keyframe_image,
        ))) {
            check_image(src, intrinsics)?;
            let src = std::fs::canonicalize(src).map_err(|source| ColmapError::Io {
                path: src.to_path_buf(),
                source,
            })?;
            let dst = dir.join(&name);
            if dst.symlink_metadata().is_ok() {
                std::fs::remove_file(&dst).map_err(|source| ColmapError::Io {
                    path: dst.clone(),
                    source,
                })?;
            }
            std::os::unix::fs::symlink(&src, &dst).map_err(|source| ColmapError::Io {
                path: dst.clone(),
                source,
            })?;
        }
        Ok(sorted.iter().map(|(f, _)| *f).collect())
    }
}

fn check_image(path: &Path, k: &PinholeIntrinsics) -> Result<(), ColmapError> {
    let input = |message: String| ColmapError::Input {
        path: path.to_path_buf(),
        message,
    };
    if path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        != Some("png".into())
    {
        return Err(input("expected a .png image".into()));
    }
    let (w, h) =
        image::image_dimensions(path).map_err(|e| input(format!("cannot read image size: {e}")))?;
    if (w, h) != (k.width, k.height) {
        return Err(input(format!(
            "image is {w}x{h} but the calibration is for {}x{}",
            k.width, k.height
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn link_images_checks_size_and_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let small = dir.path().join("small.png");
        image::RgbImage::new(8, 4).save(&small).unwrap();
        let k = PinholeIntrinsics {
            width: 8,
            height: 4,
            fx: 10.0,
            fy: 10.0,
            cx: 3.5,
            cy: 1.5,
        };
        let ws = ColmapWorkspace::new(dir.path().join("ws"));
        let got = ws
            .link_images(
                &[
                    (FrameIndex(2), small.clone()),
                    (FrameIndex(1), small.clone()),
                ],
                &small,
                &k,
            )
            .unwrap();
        assert_eq!(got, [FrameIndex(1), FrameIndex(2)]);
        assert!(ws.images_dir().join("frame000002.png").exists());
        assert!(ws.images_dir().join(KEYFRAME_IMAGE_NAME).exists());
        let wrong = PinholeIntrinsics { width: 16, ..k };
        let err = ws
            .link_images(&[(FrameIndex(1), small.clone())], &small, &wrong)
            .unwrap_err();
        assert!(
            err.to_string().contains("small.png") && err.to_string().contains("8x4"),
            "{err}"
        );
        let twice = ws.link_images(
            &[
                (FrameIndex(1), small.clone()),
                (FrameIndex(1), small.clone()),
            ],
            &small,
            &k,
        );
        assert!(matches!(twice, Err(ColmapError::Input { .. })));
    }
}
