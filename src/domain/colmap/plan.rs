//! One sequence's COLMAP run as commands ([`plan_colmap`]): feature
//! extraction, matching, the keyframe pairs, incremental mapping, and the
//! registrator that adds the frames a subset map left out.
//!
//! The pipeline is COLMAP's incremental SfM (Schönberger and Frahm,
//! "Structure-from-Motion Revisited", CVPR 2016), as the SCARED-C paper runs
//! it: left frames plus the keyframe image, one shared camera seeded from the
//! dataset's calibration and refined in bundle adjustment.
//!
//! Builders return [`std::process::Command`]s; a stage runs them through the
//! engine (which logs and records them), [`run_plan`] runs them directly for
//! tests and benchmarks. Flags measured on COLMAP 3.8 (CPU, headless):
//! extraction and matching need `use_gpu 0`, else they abort without a
//! display; `mapper --output_path` must exist; glog writes its log files into
//! `/tmp` unless `--log_to_stderr 1`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use serde::Serialize;

use super::logs::log_tail;
use super::params::{ColmapParams, FirstOctave, KeyframePairs, Matcher, MaxImageSize};
use super::version::ColmapVersion;
use super::workspace::ColmapWorkspace;
use super::{ColmapError, KEYFRAME_IMAGE_NAME, frame_image_name};
use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::FrameIndex;

/// The keyframe-to-frame pairs for `matches_importer --match_type pairs`,
/// sorted by frame.
pub fn keyframe_pairs(frames: &[FrameIndex], pairs: &KeyframePairs) -> Vec<(String, String)> {
    let mut chosen: Vec<FrameIndex> = frames.to_vec();
    chosen.sort();
    chosen.dedup();
    if let KeyframePairs::Nearest {
        count,
        around_frame,
    } = pairs
    {
        chosen.sort_by_key(|f| (f.0.abs_diff(around_frame.0), f.0));
        chosen.truncate(*count as usize);
        chosen.sort();
    }
    chosen
        .into_iter()
        .map(|f| (KEYFRAME_IMAGE_NAME.to_string(), frame_image_name(f)))
        .collect()
}

/// One COLMAP invocation; `name` is the subcommand, which also names its log.
#[derive(Debug)]
pub struct ColmapStep {
    pub name: &'static str,
    pub command: Command,
}

/// Everything one sequence's COLMAP run needs: the files to write first, then
/// the commands in order. [`prepare`](Self::prepare) writes the files; run
/// the steps in order, each must exit 0.
#[derive(Debug)]
pub struct ColmapPlan {
    pub workspace: ColmapWorkspace,
    /// Contents of [`ColmapWorkspace::pairs_path`], if the matcher needs it.
    pub pairs_file: Option<String>,
    /// Contents of [`ColmapWorkspace::image_list_path`] when the mapper maps
    /// a subset (`map_every` > 1); the frames outside it are left to
    /// [`registrator_step`].
    pub image_list_file: Option<String>,
    pub steps: Vec<ColmapStep>,
}

impl ColmapPlan {
    /// Writes the pairs file and creates the mapper's output folder (which
    /// COLMAP requires to exist). The image folder must already be filled
    /// ([`ColmapWorkspace::link_images`]).
    pub fn prepare(&self) -> Result<(), ColmapError> {
        let ws = &self.workspace;
        for (text, path) in [
            (&self.pairs_file, ws.pairs_path()),
            (&self.image_list_file, ws.image_list_path()),
        ] {
            if let Some(text) = text {
                std::fs::write(&path, text).map_err(|source| ColmapError::Io { path, source })?;
            }
        }
        let sparse = ws.sparse_dir();
        std::fs::create_dir_all(&sparse).map_err(|source| ColmapError::Io {
            path: sparse,
            source,
        })
    }
}

/// Builds the COLMAP run of one sequence: feature extraction with one shared
/// PINHOLE camera seeded from `seed` (converted to COLMAP's pixel-centre
/// convention), matching, the keyframe pairs, and incremental mapping.
pub fn plan_colmap(
    program: &Path,
    version: ColmapVersion,
    params: &ColmapParams,
    workspace: &ColmapWorkspace,
    seed: &PinholeIntrinsics,
    frames: &[FrameIndex],
) -> Result<ColmapPlan, ColmapError> {
    params.validate()?;
    if frames.is_empty() {
        return Err(ColmapError::Params(
            "a sequence needs at least one frame".into(),
        ));
    }
    let prefix = version.option_prefix();
    let threads = params.threads.to_string();
    let (pe, pm) = (prefix.extraction, prefix.matching);
    let base = |name: &'static str| colmap_command(program, name, workspace);
    let matching_opts = |c: &mut Command| {
        c.arg(format!("--{pm}.use_gpu"))
            .arg("0")
            .arg(format!("--{pm}.num_threads"))
            .arg(&threads);
    };

    let mut steps = Vec::new();
    steps.push(extraction_step(
        base("feature_extractor"),
        workspace,
        params,
        seed,
        &threads,
        pe,
    )?);

    let mut pairs_file = None;
    match params.matcher {
        Matcher::Sequential => {
            let mut seq = base("sequential_matcher");
            matching_opts(&mut seq);
            seq.arg("--SequentialMatching.overlap")
                .arg(params.overlap.resolved("overlap")?.to_string())
                .args([
                    "--SequentialMatching.quadratic_overlap",
                    flag(params.quadratic_overlap),
                ])
                .args([
                    "--SequentialMatching.loop_detection",
                    flag(params.loop_detection),
                ]);
            if let (true, Some(path)) = (params.loop_detection, &params.vocab_tree_path) {
                seq.arg("--SequentialMatching.vocab_tree_path").arg(path);
            }
            steps.push(ColmapStep {
                name: "sequential_matcher",
                command: seq,
            });

            let pairs = keyframe_pairs(frames, &params.keyframe_pairs);
            pairs_file = Some(pairs.iter().map(|(a, b)| format!("{a} {b}\n")).collect());
            let mut import = base("matches_importer");
            import
                .arg("--match_list_path")
                .arg(workspace.pairs_path())
                .args(["--match_type", "pairs"]);
            matching_opts(&mut import);
            steps.push(ColmapStep {
                name: "matches_importer",
                command: import,
            });
        }
        Matcher::Exhaustive => {
            // Exhaustive matching already covers every keyframe pair.
            let mut ex = base("exhaustive_matcher");
            matching_opts(&mut ex);
            steps.push(ColmapStep {
                name: "exhaustive_matcher",
                command: ex,
            });
        }
    }

    let mut mapper = base("mapper");
    let mapped = params.mapped_frames(frames);
    let image_list_file = (mapped.len() < frames.len()).then(|| {
        mapper
            .arg("--image_list_path")
            .arg(workspace.image_list_path());
        let names = mapped.iter().map(|f| frame_image_name(*f));
        let mut text: String = names.map(|n| n + "\n").collect();
        text.push_str(KEYFRAME_IMAGE_NAME);
        text.push('\n');
        text
    });
    steps.push(mapper_step(mapper, workspace, params, &threads)?);

    Ok(ColmapPlan {
        workspace: workspace.clone(),
        pairs_file,
        image_list_file,
        steps,
    })
}

/// `colmap NAME` on the workspace's database, logging to stderr (which the
/// runner captures; glog would otherwise write into `/tmp`).
fn colmap_command(program: &Path, name: &str, workspace: &ColmapWorkspace) -> Command {
    let mut c = Command::new(program);
    c.arg(name)
        .args(["--log_to_stderr", "1"])
        .arg("--database_path")
        .arg(workspace.database_path());
    c
}

/// Registers the frames the mapper did not map (`map_every` > 1) against
/// the model in `model_dir`, writing the model with them to
/// `workspace.registered_dir()/0` (which must exist): COLMAP's
/// `image_registrator`, absolute pose from the 2D-3D matches and its
/// refinement per image, no bundle adjustment and no new points, so the
/// mapped frames' poses and the points stay as mapped.
pub fn registrator_step(
    program: &Path,
    params: &ColmapParams,
    workspace: &ColmapWorkspace,
    model_dir: &Path,
) -> ColmapStep {
    let mut c = colmap_command(program, "image_registrator", workspace);
    c.arg("--input_path")
        .arg(model_dir)
        .arg("--output_path")
        .arg(workspace.registered_dir().join("0"))
        .arg("--Mapper.num_threads")
        .arg(params.threads.to_string());
    ColmapStep {
        name: "image_registrator",
        command: c,
    }
}

/// Feature extraction with one shared PINHOLE camera seeded from `seed`
/// (`extract`: the command so far, `pe`: the version's option prefix).
fn extraction_step(
    mut extract: Command,
    workspace: &ColmapWorkspace,
    params: &ColmapParams,
    seed: &PinholeIntrinsics,
    threads: &str,
    pe: &str,
) -> Result<ColmapStep, ColmapError> {
    let camera: Vec<String> = seed.to_colmap().iter().map(|v| v.to_string()).collect();
    extract
        .arg("--image_path")
        .arg(workspace.images_dir())
        .args([
            "--ImageReader.single_camera",
            "1",
            "--ImageReader.camera_model",
            "PINHOLE",
        ])
        .arg("--ImageReader.camera_params")
        .arg(camera.join(","))
        .arg(format!("--{pe}.use_gpu"))
        .arg("0")
        .arg(format!("--{pe}.num_threads"))
        .arg(threads)
        .arg("--SiftExtraction.first_octave")
        .arg(match params.first_octave {
            FirstOctave::Value(v) => v.to_string(),
            FirstOctave::Auto => {
                return Err(ColmapError::Params(
                    "first_octave = \"auto\" must be resolved from the image size before planning"
                        .into(),
                ));
            }
        })
        .arg("--SiftExtraction.max_num_features")
        .arg(
            params
                .max_num_features
                .resolved("max_num_features")?
                .to_string(),
        )
        .arg(format!("--{pe}.max_image_size"))
        .arg(match params.max_image_size {
            MaxImageSize::Value(v) => v.to_string(),
            MaxImageSize::Auto => {
                return Err(ColmapError::Params(
                    "max_image_size = \"auto\" must be resolved from the image size before planning"
                        .into(),
                ));
            }
        });
    Ok(ColmapStep {
        name: "feature_extractor",
        command: extract,
    })
}

/// Incremental mapping, refining the intrinsics `params` lets it refine
/// (`mapper`: the command so far).
fn mapper_step(
    mut mapper: Command,
    workspace: &ColmapWorkspace,
    params: &ColmapParams,
    threads: &str,
) -> Result<ColmapStep, ColmapError> {
    mapper
        .arg("--image_path")
        .arg(workspace.images_dir())
        .arg("--output_path")
        .arg(workspace.sparse_dir())
        .arg("--Mapper.num_threads")
        .arg(threads)
        .args(["--Mapper.ba_refine_focal_length", flag(params.refine_focal)])
        .args([
            "--Mapper.ba_refine_principal_point",
            flag(params.refine_principal_point),
        ])
        .args(["--Mapper.ba_refine_extra_params", "0"]);
    if let Some(a) = params.init_min_tri_angle {
        mapper.arg("--Mapper.init_min_tri_angle").arg(a.to_string());
    }
    if let Some(n) = params.init_min_num_inliers {
        mapper
            .arg("--Mapper.init_min_num_inliers")
            .arg(n.to_string());
    }
    let optional = [
        (
            "ba_local_num_images",
            params.ba_local_num_images.map(|v| v.to_string()),
        ),
        (
            "ba_global_images_ratio",
            params
                .ba_global_images_ratio
                .resolved("ba_global_images_ratio")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_points_ratio",
            params
                .ba_global_points_ratio
                .resolved("ba_global_points_ratio")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_max_refinements",
            params
                .ba_global_max_refinements
                .resolved("ba_global_max_refinements")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_function_tolerance",
            params
                .ba_global_function_tolerance
                .resolved("ba_global_function_tolerance")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_max_num_iterations",
            params.ba_global_max_num_iterations.map(|v| v.to_string()),
        ),
    ];
    for (name, value) in optional {
        if let Some(v) = value {
            mapper.arg(format!("--Mapper.{name}")).arg(v);
        }
    }
    Ok(ColmapStep {
        name: "mapper",
        command: mapper,
    })
}

/// A boolean COLMAP option's value.
fn flag(b: bool) -> &'static str {
    if b { "1" } else { "0" }
}

/// Wall time of one step of [`run_plan`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepTiming {
    pub name: &'static str,
    pub seconds: f64,
}

/// Runs a plan without the engine (tests, benchmarks): prepares it, then runs
/// each step with stdout and stderr captured to `log_dir/<step>.log`. A step
/// that exits non-zero fails with the tail of its log.
pub fn run_plan(plan: &mut ColmapPlan, log_dir: &Path) -> Result<Vec<StepTiming>, ColmapError> {
    plan.prepare()?;
    std::fs::create_dir_all(log_dir).map_err(|source| ColmapError::Io {
        path: log_dir.to_path_buf(),
        source,
    })?;
    let mut timings = Vec::new();
    for step in &mut plan.steps {
        let log = log_dir.join(format!("{}.log", step.name));
        let file = std::fs::File::create(&log).map_err(|source| ColmapError::Io {
            path: log.clone(),
            source,
        })?;
        let err_file = file.try_clone().map_err(|source| ColmapError::Io {
            path: log.clone(),
            source,
        })?;
        let start = Instant::now();
        let status = step
            .command
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err_file)
            .status()
            .map_err(|source| ColmapError::Spawn {
                program: PathBuf::from(step.command.get_program()),
                source,
            })?;
        timings.push(StepTiming {
            name: step.name,
            seconds: start.elapsed().as_secs_f64(),
        });
        if !status.success() {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            return Err(ColmapError::Failed {
                step: step.name,
                status: status
                    .code()
                    .map_or("a signal".to_string(), |c| format!("status {c}")),
                log,
                tail: log_tail(&text, 15),
            });
        }
    }
    Ok(timings)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::colmap::params::Auto;
    use crate::domain::test_support::frame_indices as frames;

    fn seed() -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: 1280,
            height: 1024,
            fx: 1035.30811,
            fy: 1035.08765,
            cx: 596.955017,
            cy: 520.410034,
        }
    }

    fn argv(cmd: &Command) -> Vec<std::ffi::OsString> {
        std::iter::once(cmd.get_program().to_owned())
            .chain(cmd.get_args().map(|a| a.to_owned()))
            .collect()
    }

    fn args_of(step: &ColmapStep) -> Vec<String> {
        argv(&step.command)
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect()
    }

    /// The value following `--flag` in a step's argv.
    fn value(step: &ColmapStep, flag: &str) -> Option<String> {
        let a = args_of(step);
        a.iter().position(|x| x == flag).map(|i| a[i + 1].clone())
    }

    #[test]
    fn plan_for_colmap_3_8_uses_sift_names_and_seeded_pinhole() {
        let ws = ColmapWorkspace::new("/w");
        let plan = plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 8, 0),
            &ColmapParams {
                first_octave: FirstOctave::Value(0),
                max_image_size: MaxImageSize::Value(3200),
                ..Default::default()
            }
            .with_auto_resolved(320, 256),
            &ws,
            &seed(),
            &frames(4),
        )
        .unwrap();
        let names: Vec<&str> = plan.steps.iter().map(|s| s.name).collect();
        assert_eq!(
            names,
            [
                "feature_extractor",
                "sequential_matcher",
                "matches_importer",
                "mapper"
            ]
        );
        let fe = &plan.steps[0];
        assert_eq!(args_of(fe)[1], "feature_extractor");
        // OpenCV cx 596.955017 becomes COLMAP's 597.455017.
        assert_eq!(
            value(fe, "--ImageReader.camera_params").unwrap(),
            "1035.30811,1035.08765,597.455017,520.910034"
        );
        assert_eq!(value(fe, "--ImageReader.single_camera").unwrap(), "1");
        assert_eq!(value(fe, "--SiftExtraction.use_gpu").unwrap(), "0");
        assert_eq!(value(fe, "--SiftExtraction.num_threads").unwrap(), "2");
        assert_eq!(value(fe, "--SiftExtraction.first_octave").unwrap(), "0");
        assert_eq!(value(fe, "--log_to_stderr").unwrap(), "1");
        let sm = &plan.steps[1];
        assert_eq!(value(sm, "--SiftMatching.use_gpu").unwrap(), "0");
        assert_eq!(value(sm, "--SequentialMatching.overlap").unwrap(), "10");
        assert_eq!(
            value(sm, "--SequentialMatching.loop_detection").unwrap(),
            "0"
        );
        let mi = &plan.steps[2];
        assert_eq!(
            value(mi, "--match_list_path").unwrap(),
            "/w/keyframe_pairs.txt"
        );
        assert_eq!(value(mi, "--match_type").unwrap(), "pairs");
        assert_eq!(value(mi, "--SiftMatching.use_gpu").unwrap(), "0");
        let map = &plan.steps[3];
        assert_eq!(value(map, "--output_path").unwrap(), "/w/sparse");
        assert_eq!(value(map, "--Mapper.ba_refine_focal_length").unwrap(), "1");
        assert_eq!(
            value(map, "--Mapper.ba_refine_principal_point").unwrap(),
            "1"
        );
        assert_eq!(value(map, "--Mapper.ba_refine_extra_params").unwrap(), "0");
        assert_eq!(value(map, "--Mapper.num_threads").unwrap(), "2");
        let pairs = plan.pairs_file.unwrap();
        assert_eq!(
            pairs.lines().next().unwrap(),
            "keyframe.png frame000000.png"
        );
        assert_eq!(pairs.lines().count(), 4);
    }

    #[test]
    fn plan_for_colmap_3_13_uses_feature_names_but_keeps_sift_options() {
        let ws = ColmapWorkspace::new("/w");
        let params = ColmapParams {
            matcher: Matcher::Exhaustive,
            threads: 8,
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(3200),
            ..Default::default()
        }
        .with_auto_resolved(320, 256);
        let plan = plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 13, 0),
            &params,
            &ws,
            &seed(),
            &frames(4),
        )
        .unwrap();
        let names: Vec<&str> = plan.steps.iter().map(|s| s.name).collect();
        assert_eq!(names, ["feature_extractor", "exhaustive_matcher", "mapper"]);
        assert!(plan.pairs_file.is_none());
        let fe = &plan.steps[0];
        assert_eq!(value(fe, "--FeatureExtraction.use_gpu").unwrap(), "0");
        assert_eq!(value(fe, "--FeatureExtraction.num_threads").unwrap(), "8");
        assert_eq!(
            value(fe, "--SiftExtraction.max_num_features").unwrap(),
            "4096"
        );
        assert!(value(fe, "--SiftExtraction.use_gpu").is_none());
        assert_eq!(
            value(&plan.steps[1], "--FeatureMatching.use_gpu").unwrap(),
            "0"
        );
        assert!(value(&plan.steps[1], "--SiftMatching.use_gpu").is_none());
    }

    #[test]
    fn nearest_pairs_surround_a_keyframe_in_the_middle() {
        let pairs = keyframe_pairs(
            &frames(20),
            &KeyframePairs::Nearest {
                count: 5,
                around_frame: FrameIndex(9),
            },
        );
        let partners: Vec<&str> = pairs.iter().map(|(_, b)| b.as_str()).collect();
        assert_eq!(
            partners,
            [
                "frame000007.png",
                "frame000008.png",
                "frame000009.png",
                "frame000010.png",
                "frame000011.png"
            ]
        );
        assert!(pairs.iter().all(|(a, _)| a == KEYFRAME_IMAGE_NAME));
        let all = keyframe_pairs(&[FrameIndex(3), FrameIndex(1)], &KeyframePairs::All);
        assert_eq!(all[0].1, "frame000001.png");
    }

    #[test]
    fn mapper_bundle_adjustment_bounds_are_passed_only_when_set() {
        let ws = ColmapWorkspace::new("/w");
        let base = ColmapParams {
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(1280),
            ..Default::default()
        }
        .with_auto_resolved(320, 256);
        let plan = |p: &ColmapParams| {
            plan_colmap(
                Path::new("colmap"),
                ColmapVersion::new(3, 8, 0),
                p,
                &ws,
                &seed(),
                &frames(4),
            )
            .unwrap()
        };
        let default_plan = plan(&base);
        let mapper = default_plan.steps.last().unwrap();
        assert_eq!(value(mapper, "--Mapper.ba_global_images_ratio"), None);
        assert_eq!(
            value(&default_plan.steps[0], "--SiftExtraction.max_image_size").as_deref(),
            Some("1280")
        );
        let bounded = plan(&ColmapParams {
            ba_local_num_images: Some(5),
            ba_global_images_ratio: Auto::Value(Some(1.4)),
            ba_global_points_ratio: Auto::Value(Some(1.5)),
            ba_global_max_refinements: Auto::Value(Some(2)),
            ba_global_function_tolerance: Auto::Value(Some(1e-5)),
            ba_global_max_num_iterations: Some(10),
            ..base.clone()
        });
        assert_eq!(value(mapper, "--Mapper.ba_global_function_tolerance"), None);
        assert_eq!(value(mapper, "--Mapper.ba_global_max_num_iterations"), None);
        let mapper = bounded.steps.last().unwrap();
        for (flag, v) in [
            ("--Mapper.ba_local_num_images", "5"),
            ("--Mapper.ba_global_images_ratio", "1.4"),
            ("--Mapper.ba_global_points_ratio", "1.5"),
            ("--Mapper.ba_global_max_refinements", "2"),
            ("--Mapper.ba_global_function_tolerance", "0.00001"),
            ("--Mapper.ba_global_max_num_iterations", "10"),
        ] {
            assert_eq!(value(mapper, flag).as_deref(), Some(v), "{flag}");
        }
        let unresolved = ColmapParams {
            max_image_size: MaxImageSize::Auto,
            ..base
        };
        assert!(matches!(
            plan_colmap(
                Path::new("colmap"),
                ColmapVersion::new(3, 8, 0),
                &unresolved,
                &ws,
                &seed(),
                &frames(4)
            ),
            Err(ColmapError::Params(_))
        ));
    }

    #[test]
    fn auto_cost_params_parse_and_an_unresolved_one_cannot_be_planned() {
        let p: ColmapParams = serde_json::from_str(
            r#"{"overlap": "auto", "max_num_features": 1024, "ba_global_images_ratio": 1.3}"#,
        )
        .unwrap();
        assert_eq!(p.overlap, Auto::Auto);
        assert_eq!(p.max_num_features, Auto::Value(1024));
        assert_eq!(p.ba_global_images_ratio, Auto::Value(Some(1.3)));
        let json = serde_json::to_value(&p).unwrap();
        assert_eq!(json["overlap"], "auto");
        assert_eq!(json["max_num_features"], 1024);
        let bad = serde_json::from_str::<ColmapParams>(r#"{"overlap": "many"}"#).unwrap_err();
        assert!(
            bad.to_string().contains("expected \"auto\" or a number"),
            "{bad}"
        );
        let ws = ColmapWorkspace::new("/w");
        let unresolved = ColmapParams {
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(1280),
            ..Default::default()
        };
        let err = plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 8, 0),
            &unresolved,
            &ws,
            &seed(),
            &frames(4),
        )
        .unwrap_err();
        assert!(err.to_string().contains("must be resolved"), "{err}");
    }

    #[test]
    fn a_mapped_subset_gives_the_mapper_an_image_list_with_the_keyframe() {
        let ws = ColmapWorkspace::new("/w").with_sparse("0");
        let plan = |k: u32| {
            let p = ColmapParams {
                map_every: Auto::Value(k),
                first_octave: FirstOctave::Value(0),
                max_image_size: MaxImageSize::Value(1280),
                ..Default::default()
            }
            .with_auto_resolved(320, 256);
            plan_colmap(
                Path::new("colmap"),
                ColmapVersion::new(3, 8, 0),
                &p,
                &ws,
                &seed(),
                &frames(7),
            )
            .unwrap()
        };
        let all = plan(1);
        assert_eq!(all.image_list_file, None);
        assert_eq!(value(all.steps.last().unwrap(), "--image_list_path"), None);

        let sub = plan(3);
        assert_eq!(
            sub.image_list_file.as_deref(),
            Some("frame000000.png\nframe000003.png\nframe000006.png\nkeyframe.png\n")
        );
        let mapper = sub.steps.last().unwrap();
        assert_eq!(mapper.name, "mapper");
        assert_eq!(
            value(mapper, "--image_list_path").as_deref(),
            Some("/w/mapped_images.txt")
        );
        // Every frame is still extracted and matched: the registrator needs
        // the unmapped frames' matches with the mapped ones.
        assert_eq!(value(&sub.steps[0], "--image_list_path"), None);

        let reg = registrator_step(
            Path::new("colmap"),
            &ColmapParams::default(),
            &ws,
            Path::new("/w/sparse_0/1"),
        );
        assert_eq!(reg.name, "image_registrator");
        assert_eq!(args_of(&reg)[1], "image_registrator");
        assert_eq!(
            value(&reg, "--input_path").as_deref(),
            Some("/w/sparse_0/1")
        );
        assert_eq!(
            value(&reg, "--output_path").as_deref(),
            Some("/w/registered_0/0")
        );
        assert_eq!(
            value(&reg, "--database_path").as_deref(),
            Some("/w/database.db")
        );
    }
}
