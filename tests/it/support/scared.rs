//! The SCARED project helpers: synthetic SCARED datasets (`scaredc synth`,
//! [`Synth`]), projects set up on one ([`Project::synth`]), the SCARED
//! stages as pipeline text, and SCARED's own kinematic poses.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::engine::Project;

/// One `scaredc synth` invocation: `synth --out OUT --datasets D --keyframes
/// K --frames N` and its extra flags, exactly as given (a test's assertions
/// depend on its dataset, so nothing here has a default of its own beyond
/// `--out synthetic`; `synth`'s defaults apply to the rest: seed 1, scale
/// 0.25, SCARED's scan noise, packed archives).
#[derive(Clone, Debug)]
pub struct Synth {
    out: String,
    datasets: String,
    keyframes: u32,
    frames: u32,
    extra: Vec<String>,
}

impl Synth {
    /// `--datasets DATASETS` (comma-separated dataset numbers), `--keyframes
    /// KEYFRAMES` sequences each, `--frames FRAMES` video frames each, into
    /// `synthetic/dataset`.
    pub fn new(datasets: &str, keyframes: u32, frames: u32) -> Self {
        Synth {
            out: "synthetic".into(),
            datasets: datasets.into(),
            keyframes,
            frames,
            extra: Vec::new(),
        }
    }

    /// `--out DIR` (relative to where it runs): the dataset is `DIR/dataset`.
    pub fn out(mut self, dir: &str) -> Self {
        self.out = dir.into();
        self
    }

    /// `--scale SCALE` (relative to SCARED's 1280x1024).
    pub fn scale(self, scale: &str) -> Self {
        self.flag("--scale", Some(scale))
    }

    /// `--unpacked`: `data/frame_data/` and `data/scene_points/` as files.
    pub fn unpacked(self) -> Self {
        self.flag("--unpacked", None)
    }

    /// `--case SEQ=CASE`, e.g. `dataset_6/keyframe_1=textureless`.
    pub fn case(self, spec: &str) -> Self {
        self.flag("--case", Some(spec))
    }

    /// `--seed SEED`.
    pub fn seed(self, seed: u64) -> Self {
        self.flag("--seed", Some(&seed.to_string()))
    }

    /// `--scan-error KIND`, e.g. `exact`.
    pub fn scan_error(self, kind: &str) -> Self {
        self.flag("--scan-error", Some(kind))
    }

    fn flag(mut self, name: &str, value: Option<&str>) -> Self {
        self.extra.push(name.into());
        self.extra.extend(value.map(String::from));
        self
    }

    /// The command line after `scaredc`.
    pub fn args(&self) -> Vec<String> {
        let mut args: Vec<String> = [
            "synth",
            "--out",
            &self.out,
            "--datasets",
            &self.datasets,
            "--keyframes",
            &self.keyframes.to_string(),
            "--frames",
            &self.frames.to_string(),
        ]
        .map(String::from)
        .into();
        args.extend(self.extra.iter().cloned());
        args
    }

    /// Generates the dataset in `dir` (asserting success); returns its root
    /// (`dir/OUT/dataset`).
    pub fn generate(&self, dir: &Path) -> PathBuf {
        let out = Command::new(env!("CARGO_BIN_EXE_scaredc"))
            .args(self.args())
            .current_dir(dir)
            .env_remove("RUST_LOG")
            .output()
            .expect("scaredc runs");
        assert!(
            out.status.success(),
            "scaredc {:?} failed ({}):\n{}",
            self.args(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        dir.join(&self.out).join("dataset")
    }
}

impl Project {
    /// A project with `pipeline` as its `pipeline.toml` and `synth`'s
    /// dataset generated in it (`OUT/dataset`, `synthetic/dataset` unless
    /// [`Synth::out`] says otherwise).
    pub fn synth(pipeline: &str, synth: Synth) -> Self {
        let p = Project::new(pipeline, &[]);
        synth.generate(p.dir.path());
        p
    }
}

/// The SCARED stages on `synthetic/dataset` (frames, colmap with the
/// calibration held fixed, scale, reproject), with `colmap_params` added to
/// `[stages.colmap.params]` and `tail` (more stages) appended.
pub fn scared_pipeline(colmap_params: &str, tail: &str) -> String {
    format!(
        r#"
[pipeline]
dataset = "synthetic/dataset"

[stages.frames]
kind = "frames"

[stages.colmap]
kind = "colmap"
after = ["frames"]
threads = 2
[stages.colmap.params]
refine_focal = false
refine_principal_point = false
{colmap_params}

[stages.scale]
kind = "scale"
after = ["colmap"]

[stages.reproject]
kind = "reproject"
after = ["scale"]
{tail}
"#
    )
}

/// `[stages.reproject.params]` of a full release (`profile = "full"`: the
/// scene points and `original/` published), for tests of those files; put it
/// first in a `tail` of [`scared_pipeline`].
pub const FULL_REPROJECT: &str = r#"
[stages.reproject.params]
profile = "full"
"#;

/// The stereo release and the split (CSV lists naming its files), as in
/// the repo's pipeline.toml.
pub const RELEASE_STAGES: &str = r#"
[stages.stereo]
kind = "stereo"
after = ["frames", "reproject"]

[stages.split]
kind = "split"
after = ["reproject", "stereo"]
"#;

/// The stereo evaluation and report stages, scoring against the synthetic
/// ground truth.
pub const EVAL_STAGES: &str = r#"
[stages.eval]
kind = "eval"
after = ["frames", "reproject"]
[stages.eval.params]
truth = "auto"

[stages.report]
kind = "report"
after = ["eval", "scale", "reproject"]
"#;

/// SCARED's kinematic `frame_from_kf` of every frame of `seq` in a dataset.
pub fn kinematic_poses(
    dataset: &Path,
    seq: scaredc::domain::core::types::SequenceId,
) -> std::collections::BTreeMap<
    scaredc::domain::core::types::FrameIndex,
    scaredc::domain::core::geometry::Rigid3,
> {
    let files =
        scaredc::domain::dataset::scared::SequenceFiles::locate(&dataset.join(seq.rel_dir()))
            .unwrap();
    let (w, h) = files.image_size().unwrap();
    files
        .frame_data
        .expect("frame_data")
        .read_all_frame_data(w, h)
        .unwrap()
        .into_iter()
        .map(|(f, fd)| (f, fd.frame_from_kf))
        .collect()
}
