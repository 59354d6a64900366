//! The release in the formats researchers load, built once on a small
//! synthetic sequence with the repo's release stages (real ffmpeg, COLMAP):
//! the stereo release (rectified, disparity sign, depth = f B / d against
//! the published depth, YAML and TIFF readers: `tests/python/read_stereo.py`),
//! the split CSVs, the metric COLMAP model in pycolmap, the TUM
//! trajectories, and the Python loader pip-installed into a temp dir
//! (`tests/python/test_loader.py` and the guide's example, run verbatim).
//! The release is the default, compact one (`out/`); the same pipeline with
//! `profile = "full"` builds `out-full/` from the same cache, and
//! `tests/python/compare_profiles.py` checks that what the compact one
//! leaves out is what the loader makes from what it keeps.

use crate::support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use scaredc::domain::core::geometry::Rigid3;
use scaredc::domain::core::types::{FrameIndex, SequenceId};
use scaredc::domain::formats::tum::read_tum;
use scaredc::domain::scale::recover::MetricPoses;
use scaredc::domain::split::assign::RELEASE_CSV_COLUMNS;

struct Fixture {
    project: support::Project,
}

const SEQ: &str = "dataset_1/keyframe_1";

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let project = support::Project::synth(
            &support::scared_pipeline("min_registered = 4", support::RELEASE_STAGES),
            // Format checks compare resampled labels pixel by pixel: with
            // the exact scan, a per-pixel scan noise of 0.7 % cannot pass
            // for a round-trip error (the noisy scans are pipeline::synthetic's).
            support::Synth::new("1", 1, 8).scan_error("exact"),
        );
        let run = project.run();
        assert_eq!(run.count("failed"), 0, "{}", run.0);
        assert_eq!(run.count("skipped"), 0, "{}", run.0);
        // The full twin: only the release stages run again (their profile
        // is a param), COLMAP and the scale are cache hits.
        let full = project.read("pipeline.toml")
            + "\n[stages.reproject.params]\nprofile = \"full\"\n"
            + "\n[stages.stereo.params]\nprofile = \"full\"\n";
        project.write("pipeline-full.toml", &full);
        let twin = project.ok(&[
            "-p",
            "pipeline-full.toml",
            "run",
            "--out",
            "out-full",
            "--json",
            "-j",
            "2",
        ]);
        let twin = support::Run(serde_json::from_str(&twin).unwrap());
        assert_eq!(twin.count("failed"), 0, "{}", twin.0);
        assert!(
            twin.executed().iter().all(|t| !t.starts_with("colmap/")),
            "{}",
            twin.0
        );
        Fixture { project }
    })
}

/// Runs the checker `script` of `tests/python/`, asserting success; its stdout.
fn python(script: &str, args: &[&str], env: &[(&str, &Path)], cwd: &Path) -> String {
    let path = support::python_checker(script);
    let mut c = Command::new("python3");
    c.arg(&path).args(args).current_dir(cwd);
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c
        .output()
        .expect("python3 runs (scripts/setup.sh installs it)");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{script} failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn csv_rows(p: &support::Project, split: &str) -> Vec<Vec<String>> {
    p.read(&format!("out/splits/{split}.csv"))
        .lines()
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

#[test]
fn split_csv_lists_every_file_of_each_frame_with_a_header() {
    let f = fixture();
    let rows = csv_rows(&f.project, "train");
    assert_eq!(rows[0], RELEASE_CSV_COLUMNS.map(String::from).to_vec());
    let plain = f.project.read("out/splits/train.txt");
    assert_eq!(rows.len() - 1, plain.lines().count());
    assert!(rows.len() > 4, "{rows:?}");
    for r in &rows[1..] {
        assert_eq!(r.len(), RELEASE_CSV_COLUMNS.len());
        assert_eq!(r[0], SEQ);
        // Every path names a file of the release (the scores are numbers),
        // but those a compact release makes from the others: empty.
        let derived = ["left", "right", "depth", "scene_points"];
        let paths = RELEASE_CSV_COLUMNS.iter().zip(r).skip(2).take(11);
        for (col, v) in paths.chain([(&RELEASE_CSV_COLUMNS[16], &r[16])]) {
            if derived.contains(col) {
                assert_eq!(v, "", "{col}: a compact release has none");
                continue;
            }
            assert!(
                f.project.path(&format!("out/{v}")).is_file(),
                "{col} = {v} is not a release file"
            );
        }
        let score: f64 = r[13].parse().expect("a corrected label score");
        assert!((0.0..=1.0).contains(&score));
    }
    // dataset_1/keyframe_1 is a training sequence of the paper's split.
    assert_eq!(csv_rows(&f.project, "val").len(), 1, "val: the header only");
}

#[test]
fn compact_release_leaves_out_only_what_the_loader_makes_from_what_it_keeps() {
    let f = fixture();
    let frames: Vec<String> = csv_rows(&f.project, "train")[1..]
        .iter()
        .map(|r| r[1].clone())
        .collect();
    let mut args = vec![
        f.project.path("out").to_string_lossy().into_owned(),
        f.project.path("out-full").to_string_lossy().into_owned(),
        SEQ.into(),
    ];
    args.extend(frames);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = python("compare_profiles.py", &args, &[], f.project.dir.path());
    println!("{out}");
    assert!(out.ends_with("ok\n"), "{out}");
    // And the compact tree is the smaller by those files: at least the
    // scene points (12 bytes a pixel before compression) went.
    let size = |root: &str| -> u64 {
        (support::files_below(&f.project.path(root)).iter())
            .map(|p| std::fs::symlink_metadata(p).unwrap())
            .filter(|m| m.is_file())
            .map(|m| m.len())
            .sum()
    };
    let (compact, full) = (
        size(&format!("out/{SEQ}")),
        size(&format!("out-full/{SEQ}")),
    );
    println!("sequence tree: compact {compact} B, full {full} B");
    assert!(compact * 2 < full, "compact {compact} B vs full {full} B");
}

#[test]
fn stereo_release_is_rectified_and_its_disparity_gives_the_published_depth() {
    let f = fixture();
    let frames: Vec<String> = csv_rows(&f.project, "train")[1..]
        .iter()
        .map(|r| r[1].clone())
        .collect();
    let mut args = vec![f.project.path("out").to_string_lossy().into_owned()];
    args.push(SEQ.into());
    args.extend(frames);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = python("read_stereo.py", &args, &[], f.project.dir.path());
    println!("{out}");
    assert!(out.ends_with("ok\n"), "{out}");
}

#[test]
fn metric_colmap_model_opens_in_pycolmap_with_the_poses_camera_centres() {
    let f = fixture();
    let model = f.project.path(&format!("out/{SEQ}/poses/colmap"));
    let poses = f.project.path(&format!("out/{SEQ}/scale/poses.json"));
    let out = python(
        "read_colmap_metric.py",
        &[&model.to_string_lossy(), &poses.to_string_lossy()],
        &[],
        f.project.dir.path(),
    );
    assert!(out.starts_with("ok "), "{out}");
    let n: usize = out.split_whitespace().nth(1).unwrap().parse().unwrap();
    let p = MetricPoses::read_json(&poses).unwrap();
    assert_eq!(n, p.frames.len());
}

#[test]
fn tum_trajectories_are_camera_to_world_in_the_keyframe_camera() {
    let f = fixture();
    let seq = SequenceId::new(1, 1);
    let poses =
        MetricPoses::read_json(&f.project.path(&format!("out/{SEQ}/scale/poses.json"))).unwrap();
    let corrected = read_tum(
        &f.project
            .path(&format!("out/{SEQ}/poses/trajectory_corrected.txt")),
    )
    .unwrap();
    assert_eq!(corrected.len(), poses.frames.len());
    for ((_, kf_from_frame), (_, p)) in corrected.iter().zip(&poses.frames) {
        let e: Rigid3 = *kf_from_frame * p.frame_from_kf;
        assert!(e.translation().norm() < 1e-9 && e.angle_deg() < 1e-7);
    }
    let kinematic = support::kinematic_poses(&f.project.path("synthetic/dataset"), seq);
    let tum = read_tum(
        &f.project
            .path(&format!("out/{SEQ}/poses/trajectory_kinematic.txt")),
    )
    .unwrap();
    assert_eq!(tum.len(), kinematic.len());
    for ((t, kf_from_frame), (frame, frame_from_kf)) in tum.iter().zip(&kinematic) {
        let e: Rigid3 = *kf_from_frame * *frame_from_kf;
        assert!(
            e.translation().norm() < 1e-9 && e.angle_deg() < 1e-7,
            "{frame}"
        );
        // 25 fps video: timestamps rise with the frame.
        if *frame > FrameIndex(0) {
            assert!(*t > tum[0].0);
        }
    }
}

/// The ```python block after `<!-- loader-example -->` in docs/GUIDE.md.
fn guide_example() -> String {
    let guide =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/GUIDE.md"))
            .unwrap();
    let at = guide
        .find("<!-- loader-example -->")
        .expect("the guide marks its loader example");
    let rest = &guide[at..];
    let start = rest.find("```python\n").expect("a python block") + "```python\n".len();
    let end = rest[start..].find("```").unwrap();
    rest[start..start + end].to_string()
}

fn pip_install_loader(target: &Path) {
    // Install from a copy: pip builds in the source tree (build/, *.egg-info).
    let src = tempfile::tempdir().unwrap();
    let copy = src.path().join("python");
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("python");
    std::fs::create_dir_all(copy.join("scaredc_data")).unwrap();
    for f in ["pyproject.toml", "README.md"] {
        std::fs::copy(repo.join(f), copy.join(f)).unwrap();
    }
    for e in std::fs::read_dir(repo.join("scaredc_data")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "py") {
            std::fs::copy(&p, copy.join("scaredc_data").join(p.file_name().unwrap())).unwrap();
        }
    }
    // Its dependencies (numpy, pillow, tifffile) come with scripts/setup.sh.
    let out = Command::new("python3")
        .args([
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
        ])
        .arg("--target")
        .arg(target)
        .arg(&copy)
        .output()
        .expect("pip runs");
    assert!(
        out.status.success(),
        "pip install ./python failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn python_loader_installs_with_pip_and_reads_the_release() {
    let f = fixture();
    let target = tempfile::tempdir().unwrap();
    pip_install_loader(target.path());
    let site: PathBuf = target.path().to_path_buf();
    let root = f.project.path("out");
    let out = python(
        "test_loader.py",
        &[&root.to_string_lossy(), &site.to_string_lossy()],
        &[("PYTHONPATH", &site)],
        f.project.dir.path(),
    );
    let frames = csv_rows(&f.project, "train").len() - 1;
    // No keyframe stage in these release stages: video rows only.
    assert_eq!(out.trim(), format!("ok {frames} keyframes 0"));

    // The guide's example, exactly as printed there, run where out/ is.
    let example = guide_example();
    assert_eq!(example.lines().count(), 5, "{example}");
    let out = Command::new("python3")
        .args(["-c", &example])
        .env("PYTHONPATH", &site)
        .current_dir(f.project.dir.path())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fields: Vec<&str> = stdout.split_whitespace().collect();
    assert_eq!(fields[0], frames.to_string(), "{stdout}");
    assert_eq!(fields[1], SEQ, "{stdout}");
    let err: f64 = fields.last().unwrap().parse().unwrap();
    assert!(err < 1e-3, "f B / d vs depth: {err} mm ({stdout})");
}
