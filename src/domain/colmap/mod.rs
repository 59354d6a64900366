//! The `colmap` step (SCARED-C §2.1): COLMAP for one SCARED sequence,
//! registration by a ladder of attempts judged on the keyframe's
//! structured-light depth. Entry point: [`run`] ([`driver`]), the `colmap`
//! stage's one call. Its files: the params and their `auto` rules
//! ([`params`]), the version probe ([`version`]), the workspace
//! ([`workspace`]), the commands of one attempt ([`plan`]), the ladder and
//! its gate ([`ladder`], with the attempts' params in [`attempts`] and the
//! gate's evidence in [`evidence`]), the log parsers ([`logs`]) and the
//! sparse model files ([`model`]). Here: how images are named for COLMAP,
//! the typed failures, and choosing the reconstruction to use when the
//! mapper made several. The scale itself is [`crate::domain::scale`]'s.
//!
//! One attempt, as the driver runs it:
//! 1. [`ColmapVersion::probe`] (once per run) and [`ColmapParams::validate`];
//! 2. [`ColmapWorkspace::link_images`] with the sequence's left frames and the
//!    keyframe's `Left_Image.png`;
//! 3. [`plan_colmap`], [`ColmapPlan::prepare`], then each step's command
//!    through the caller (the stage runs it through the engine);
//! 4. [`feature_counts_from_log`] on the feature extractor's log and
//!    [`select_model`] on the workspace's `sparse/` folder;
//! 5. scale recovery on the result ([`crate::domain::scale::recover`]).
//!
//! Images are named `frame%06d.png` (SCARED's 0-based frame index) and
//! `keyframe.png`, and database/model images are always joined back to
//! frames by name: COLMAP's image ids follow neither file order nor frame
//! order (extraction is multi-threaded).

pub mod attempts;
pub mod driver;
pub mod evidence;
pub mod ladder;
pub mod logs;
pub mod model;
pub mod params;
pub mod plan;
pub mod version;
pub mod workspace;

#[cfg(test)]
mod testdata;

pub use driver::run;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use logs::{
    GlobalAdjustment, feature_counts_from_log, global_adjustment_lines,
    global_adjustments_from_log, log_tail,
};
pub use model::{Camera, CameraModel, Image, Model, ModelError, Point2D, Point3D, TrackElement};
pub use params::{ColmapParams, FirstOctave, KeyframePairs, Matcher, MaxImageSize};
pub use plan::{ColmapPlan, ColmapStep, StepTiming, keyframe_pairs, plan_colmap, run_plan};
pub use version::{ColmapVersion, OptionPrefix};
pub use workspace::ColmapWorkspace;

use crate::domain::core::geometry::Rigid3;
use crate::domain::core::types::FrameIndex;

/// The keyframe's image name inside COLMAP's image folder.
pub const KEYFRAME_IMAGE_NAME: &str = "keyframe.png";

/// A frame's image name inside COLMAP's image folder: `frame000042.png`.
pub fn frame_image_name(frame: FrameIndex) -> String {
    format!("frame{}.png", frame.padded())
}

/// What a COLMAP image name stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageRole {
    Keyframe,
    Frame(FrameIndex),
}

/// Inverse of [`frame_image_name`] / [`KEYFRAME_IMAGE_NAME`].
pub fn parse_image_name(name: &str) -> Option<ImageRole> {
    if name == KEYFRAME_IMAGE_NAME {
        return Some(ImageRole::Keyframe);
    }
    let digits = name.strip_prefix("frame")?.strip_suffix(".png")?;
    if digits.len() != 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some(ImageRole::Frame(FrameIndex(digits.parse().ok()?)))
}

/// Why COLMAP could not be run or its result cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ColmapError {
    #[error("cannot run {program}: {source}")]
    Spawn {
        program: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot find a version in the output of `{program} -h` (it starts: {head})")]
    UnknownVersion { program: PathBuf, head: String },
    #[error("bad colmap params: {0}")]
    Params(String),
    #[error("{path}: {message}")]
    Input { path: PathBuf, message: String },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("colmap {step} exited with {status} (log {log}):\n{tail}")]
    Failed {
        step: &'static str,
        status: String,
        log: PathBuf,
        tail: String,
    },
    #[error("{path}: the mapper made no model")]
    NoModel { path: PathBuf },
    #[error("{path}: the keyframe is not registered in any of the {models} models")]
    KeyframeNotRegistered { path: PathBuf, models: usize },
    #[error(
        "{path}: only {registered} frames are registered with the keyframe (min_registered is {min})"
    )]
    TooFewRegistered {
        path: PathBuf,
        registered: usize,
        min: usize,
    },
    #[error("{path}: image {name:?} is neither the keyframe nor a frame of this sequence")]
    UnexpectedImage { path: PathBuf, name: String },
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// Why a frame given to COLMAP is not in the result.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ExclusionReason {
    /// COLMAP found no features in it (black or textureless frame).
    NoFeatures,
    /// In no model.
    NotRegistered,
    /// Registered, but only in a model without the keyframe (`sparse/<model>`).
    OtherModel { model: String },
}

/// A frame left out of the sequence's reconstruction, for `frame_log.json`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameExclusion {
    pub frame: FrameIndex,
    pub reason: ExclusionReason,
}

/// The reconstruction chosen for one sequence, joined back to frames.
#[derive(Clone, Debug)]
pub struct RegisteredSequence {
    /// The `sparse/<N>` folder the model was read from.
    pub model_dir: PathBuf,
    pub model: Model,
    pub keyframe_image_id: u32,
    /// Registered frames and their COLMAP image ids.
    pub frame_image_ids: BTreeMap<FrameIndex, u32>,
    /// Frames given to COLMAP but not in `model`, sorted by frame.
    pub exclusions: Vec<FrameExclusion>,
    /// How many models the mapper made.
    pub models_found: usize,
}

impl RegisteredSequence {
    pub fn keyframe(&self) -> &Image {
        &self.model.images[&self.keyframe_image_id]
    }

    /// Each registered frame's `cam_from_world` in model units.
    pub fn unscaled_cam_from_world(&self) -> BTreeMap<FrameIndex, Rigid3> {
        self.frame_image_ids
            .iter()
            .map(|(f, id)| (*f, self.model.images[id].cam_from_world()))
            .collect()
    }
}

/// Reads every model the mapper wrote under `sparse_dir` (`0/`, `1/`, ...)
/// and keeps the one with the most registered frames among those that
/// contain the keyframe (ties: the lowest-numbered). Frames outside it are
/// listed with the reason; `feature_counts` (from
/// [`feature_counts_from_log`], may be empty) tells frames without features
/// apart.
pub fn select_model(
    sparse_dir: &Path,
    frames: &[FrameIndex],
    feature_counts: &BTreeMap<String, usize>,
    min_registered: usize,
) -> Result<RegisteredSequence, ColmapError> {
    let entries = std::fs::read_dir(sparse_dir).map_err(|source| ColmapError::Io {
        path: sparse_dir.to_path_buf(),
        source,
    })?;
    let mut dirs: Vec<(u32, PathBuf)> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| ColmapError::Io {
            path: sparse_dir.to_path_buf(),
            source,
        })?;
        let path = entry.path();
        if let Some(n) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
            && Model::is_binary_model_dir(&path)
        {
            dirs.push((n, path));
        }
    }
    dirs.sort();
    if dirs.is_empty() {
        return Err(ColmapError::NoModel {
            path: sparse_dir.to_path_buf(),
        });
    }

    // Per model: keyframe image id (if any) and frame -> image id.
    struct Parsed {
        number: u32,
        dir: PathBuf,
        model: Model,
        keyframe: Option<u32>,
        frames: BTreeMap<FrameIndex, u32>,
    }
    let wanted: std::collections::BTreeSet<FrameIndex> = frames.iter().copied().collect();
    let mut parsed = Vec::with_capacity(dirs.len());
    for (number, dir) in dirs {
        let model = Model::read_binary(&dir)?;
        let mut keyframe = None;
        let mut by_frame = BTreeMap::new();
        for im in model.images.values() {
            match parse_image_name(&im.name) {
                Some(ImageRole::Keyframe) => keyframe = Some(im.image_id),
                Some(ImageRole::Frame(f)) if wanted.contains(&f) => {
                    by_frame.insert(f, im.image_id);
                }
                _ => {
                    return Err(ColmapError::UnexpectedImage {
                        path: dir,
                        name: im.name.clone(),
                    });
                }
            }
        }
        parsed.push(Parsed {
            number,
            dir,
            model,
            keyframe,
            frames: by_frame,
        });
    }

    let models_found = parsed.len();
    let best = parsed
        .iter()
        .enumerate()
        .filter(|(_, p)| p.keyframe.is_some())
        .max_by_key(|(_, p)| (p.frames.len(), std::cmp::Reverse(p.number)))
        .map(|(i, _)| i);
    let Some(best) = best else {
        return Err(ColmapError::KeyframeNotRegistered {
            path: sparse_dir.to_path_buf(),
            models: models_found,
        });
    };
    let chosen = parsed.swap_remove(best);

    let exclusions = wanted
        .iter()
        .filter(|f| !chosen.frames.contains_key(f))
        .map(|&frame| {
            let other = parsed
                .iter()
                .filter(|p| p.frames.contains_key(&frame))
                .min_by_key(|p| p.number);
            let reason = match other {
                Some(p) => ExclusionReason::OtherModel {
                    model: p.number.to_string(),
                },
                None if feature_counts.get(&frame_image_name(frame)) == Some(&0) => {
                    ExclusionReason::NoFeatures
                }
                None => ExclusionReason::NotRegistered,
            };
            FrameExclusion { frame, reason }
        })
        .collect();

    if chosen.frames.len() < min_registered {
        return Err(ColmapError::TooFewRegistered {
            path: chosen.dir,
            registered: chosen.frames.len(),
            min: min_registered,
        });
    }
    Ok(RegisteredSequence {
        model_dir: chosen.dir,
        keyframe_image_id: chosen.keyframe.expect("filtered on keyframe"),
        model: chosen.model,
        frame_image_ids: chosen.frames,
        exclusions,
        models_found,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::core::types::XyzImage;
    use crate::domain::scale::recover::{MetricPoses, ScaleParams, recover_scale};
    use testdata::{CropPath, crop_path_views, fixture_model};

    #[test]
    fn image_names_round_trip() {
        assert_eq!(frame_image_name(FrameIndex(42)), "frame000042.png");
        assert_eq!(
            parse_image_name("frame000042.png"),
            Some(ImageRole::Frame(FrameIndex(42)))
        );
        assert_eq!(
            parse_image_name(KEYFRAME_IMAGE_NAME),
            Some(ImageRole::Keyframe)
        );
        assert_eq!(parse_image_name("frame42.png"), None);
        assert_eq!(parse_image_name("frame00004x.png"), None);
        assert_eq!(parse_image_name("Left_Image.png"), None);
    }

    /// Writes the fixture model as several `sparse/N` folders, with the
    /// keyframe being the image named `kf_name` in the chosen ones.
    fn sparse_with(models: &[(&str, &[&str])]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for (i, (kf_name, keep)) in models.iter().enumerate() {
            let mut m = fixture_model();
            m.images
                .retain(|_, im| keep.contains(&im.name.as_str()) || im.name == *kf_name);
            let kept: Vec<u32> = m.images.keys().copied().collect();
            for im in m.images.values_mut() {
                if im.name == *kf_name {
                    im.name = KEYFRAME_IMAGE_NAME.into();
                }
            }
            // Drop observations of removed images so the model stays consistent.
            for p in m.points3d.values_mut() {
                p.track.retain(|el| kept.contains(&el.image_id));
            }
            m.write_binary(&dir.path().join(i.to_string())).unwrap();
        }
        dir
    }

    #[test]
    fn selects_largest_model_with_keyframe_and_explains_exclusions() {
        // Model 0: the most frames but no keyframe. Model 1: keyframe plus 3
        // frames. Model 2: keyframe plus 2 frames.
        let sparse = sparse_with(&[
            (
                "none",
                &[
                    "frame000000.png",
                    "frame000001.png",
                    "frame000002.png",
                    "frame000003.png",
                ],
            ),
            (
                "frame000007.png",
                &["frame000004.png", "frame000005.png", "frame000006.png"],
            ),
            ("frame000003.png", &["frame000001.png", "frame000002.png"]),
        ]);
        let frames: Vec<FrameIndex> = (0..9).map(FrameIndex).collect();
        let counts = BTreeMap::from([("frame000008.png".to_string(), 0)]);
        let seq = select_model(sparse.path(), &frames, &counts, 3).unwrap();
        assert!(seq.model_dir.ends_with("1"));
        assert_eq!(seq.models_found, 3);
        assert_eq!(seq.keyframe().name, KEYFRAME_IMAGE_NAME);
        assert_eq!(
            seq.frame_image_ids.keys().copied().collect::<Vec<_>>(),
            [FrameIndex(4), FrameIndex(5), FrameIndex(6)]
        );
        let reasons: Vec<(u32, ExclusionReason)> = seq
            .exclusions
            .iter()
            .map(|e| (e.frame.0, e.reason.clone()))
            .collect();
        let other = |m: &str| ExclusionReason::OtherModel { model: m.into() };
        assert_eq!(
            reasons,
            [
                (0, other("0")),
                (1, other("0")),
                (2, other("0")),
                (3, other("0")),
                (7, ExclusionReason::NotRegistered),
                (8, ExclusionReason::NoFeatures),
            ]
        );
        let json = serde_json::to_string(&seq.exclusions[0]).unwrap();
        assert_eq!(
            json,
            r#"{"frame":0,"reason":{"kind":"other_model","model":"0"}}"#
        );
    }

    #[test]
    fn typed_failures_of_model_selection() {
        let empty = tempfile::tempdir().unwrap();
        let frames: Vec<FrameIndex> = (0..8).map(FrameIndex).collect();
        let none = BTreeMap::new();
        assert!(matches!(
            select_model(empty.path(), &frames, &none, 1),
            Err(ColmapError::NoModel { .. })
        ));

        let no_kf = sparse_with(&[("none", &["frame000000.png", "frame000001.png"])]);
        let err = select_model(no_kf.path(), &frames, &none, 1).unwrap_err();
        assert!(
            matches!(err, ColmapError::KeyframeNotRegistered { models: 1, .. }),
            "{err}"
        );

        let small = sparse_with(&[("frame000000.png", &["frame000001.png", "frame000002.png"])]);
        let err = select_model(small.path(), &frames, &none, 5).unwrap_err();
        assert!(
            matches!(
                err,
                ColmapError::TooFewRegistered {
                    registered: 2,
                    min: 5,
                    ..
                }
            ),
            "{err}"
        );
        assert!(err.to_string().contains("min_registered"), "{err}");

        // A frame COLMAP registered that the caller did not give it.
        let err = select_model(small.path(), &frames[..2], &none, 1).unwrap_err();
        assert!(
            matches!(err, ColmapError::UnexpectedImage { ref name, .. } if name == "frame000002.png"),
            "{err}"
        );
    }

    fn run(
        views: &CropPath,
        params: &ColmapParams,
    ) -> (Result<RegisteredSequence, ColmapError>, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let ws = ColmapWorkspace::new(dir.path().join("ws"));
        let frames = ws
            .link_images(&views.frames, &views.keyframe, &views.intrinsics)
            .unwrap();
        let version = ColmapVersion::probe(Path::new("colmap")).unwrap();
        let mut plan = plan_colmap(
            Path::new("colmap"),
            version,
            params,
            &ws,
            &views.intrinsics,
            &frames,
        )
        .unwrap();
        let result = run_plan(&mut plan, &dir.path().join("logs")).and_then(|_| {
            let log =
                std::fs::read_to_string(dir.path().join("logs/feature_extractor.log")).unwrap();
            select_model(
                &ws.sparse_dir(),
                &frames,
                &feature_counts_from_log(&log),
                params.min_registered,
            )
        });
        (result, dir)
    }

    /// Params for the crop scenes: a fronto-parallel plane seen by a
    /// translating camera leaves focal length and principal point
    /// unobservable, so they are held at the (true) seed.
    fn crop_params() -> ColmapParams {
        ColmapParams {
            overlap: super::params::Auto::Value(5),
            refine_focal: false,
            refine_principal_point: false,
            threads: 2,
            min_registered: 8,
            max_num_features: super::params::Auto::Value(1024),
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(3200),
            ..Default::default()
        }
        .with_auto_resolved(320, 256)
    }

    #[test]
    fn end_to_end_keyframe_mid_video_registers_and_scale_is_metric() {
        let tmp = tempfile::tempdir().unwrap();
        // 12 frames stepping 24 px right; the keyframe sits between frames 5 and 6.
        let views = crop_path_views(tmp.path(), 12, false, false);
        // Explicit pairs with the frames around it (it sorts after frame 11).
        let params = ColmapParams {
            keyframe_pairs: KeyframePairs::Nearest {
                count: 4,
                around_frame: FrameIndex(6),
            },
            ..crop_params()
        };
        let (seq, _dir) = run(&views, &params);
        let seq = seq.unwrap();
        assert_eq!(
            seq.frame_image_ids.len(),
            12,
            "exclusions: {:?}",
            seq.exclusions
        );
        assert!(seq.exclusions.is_empty());

        // Metric depth of the keyframe: the plane at its known depth.
        let k = views.intrinsics;
        let mut depth = XyzImage::filled(k.width, k.height, [f32::NAN; 3]);
        for y in 0..k.height {
            for x in 0..k.width {
                let p = k.unproject(x as f64, y as f64, views.plane_depth_mm);
                *depth.get_mut(x, y) = [p.x as f32, p.y as f32, p.z as f32];
            }
        }
        let rec =
            recover_scale(&seq.model, seq.keyframe(), &depth, &ScaleParams::default()).unwrap();
        assert!(rec.diagnostics.points_used >= 50, "{:?}", rec.diagnostics);
        let poses = MetricPoses::new(&seq, &rec);

        // The true motion is known: frame i's centre is offset_px * Z / f from
        // the keyframe's, with no rotation.
        let mut worst = 0.0f64;
        for (f, pose) in &poses.frames {
            let true_centre = views.centre_offset_mm(f.0 as usize);
            let est_centre = crate::domain::core::geometry::camera_centre(&pose.frame_from_kf);
            let err = (est_centre - true_centre).norm() / views.path_length_mm();
            worst = worst.max(err);
            assert!(
                pose.frame_from_kf.angle_deg() < 0.5,
                "frame {f} rotated {}",
                pose.frame_from_kf.angle_deg()
            );
        }
        assert!(
            worst < 0.01,
            "worst centre error {:.3} % of the path",
            worst * 100.0
        );
    }

    #[test]
    fn black_frames_fail_with_the_mapper_log() {
        let tmp = tempfile::tempdir().unwrap();
        let views = crop_path_views(tmp.path(), 6, true, true);
        let (result, _dir) = run(&views, &crop_params());
        let err = result.unwrap_err();
        assert!(
            matches!(err, ColmapError::Failed { step: "mapper", .. }),
            "{err}"
        );
        assert!(err.to_string().contains("mapper.log"), "{err}");
    }

    #[test]
    fn black_keyframe_is_reported_not_registered() {
        let tmp = tempfile::tempdir().unwrap();
        let views = crop_path_views(tmp.path(), 10, false, true);
        let (result, _dir) = run(&views, &crop_params());
        let err = result.unwrap_err();
        assert!(
            matches!(err, ColmapError::KeyframeNotRegistered { .. }),
            "{err}"
        );
    }
}
