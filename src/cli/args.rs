//! Raw command-line arguments, exactly as clap parses them. Resolution into
//! a pipeline config and a session happens in [`super`].

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

#[derive(Parser, Debug)]
#[command(
    name = "scaredc",
    version,
    about = "Builds the SCARED-C dataset as a content-hashed, cached task graph"
)]
pub struct Cli {
    #[command(flatten)]
    pub global: Global,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Args, Debug, Clone)]
pub struct Global {
    /// The pipeline file.
    #[arg(
        short = 'p',
        long = "pipeline",
        global = true,
        default_value = "pipeline.toml"
    )]
    pub pipeline: PathBuf,
    /// Dataset root (replaces `[pipeline] dataset`).
    #[arg(long, global = true)]
    pub dataset: Option<PathBuf>,
    /// Output tree (replaces `[pipeline] out`).
    #[arg(long, global = true)]
    pub out: Option<PathBuf>,
    /// Cache dir (replaces `[pipeline] cache`).
    #[arg(long, global = true)]
    pub cache: Option<PathBuf>,
    /// More logging (-v info, -vv debug); `RUST_LOG` takes precedence.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Build everything that is out of date.
    Run(RunArgs),
    /// Show which tasks are stale and why.
    Status(JsonArg),
    /// Print the components of a task's key.
    Explain {
        /// A task id, such as `colmap/dataset_1/keyframe_2`.
        task: String,
        /// Print the key, its hash, overrides, resources and state as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Print the stage graph (or the task graph with --tasks).
    Dag {
        /// Graphviz dot or a Mermaid flowchart.
        #[arg(long, value_enum, default_value_t = DagFormat::Dot)]
        format: DagFormat,
        /// Task level instead of stage level.
        #[arg(long)]
        tasks: bool,
    },
    /// Trace an output file back to the dataset files it was made from.
    Provenance {
        /// An output file (absolute, relative to the cwd, or relative to the out tree); with
        /// `--format ro-crate`, the out tree itself.
        path: PathBuf,
        /// The records as JSON (same as --format json).
        #[arg(long)]
        json: bool,
        /// A tree for the terminal, the records as JSON, W3C PROV-JSON, or the release's RO-Crate.
        #[arg(long, value_enum, default_value_t = ProvFormat::Tree)]
        format: ProvFormat,
    },
    /// Remove cache entries no out tree or pinned run refers to.
    Gc {
        /// Report what would be removed; remove nothing.
        #[arg(long)]
        dry_run: bool,
        /// Print the report as one JSON object (see docs/GUIDE.md).
        #[arg(long)]
        json: bool,
    },
    /// Re-hash every cache object; report corrupt or missing ones (exit 1).
    Verify(JsonArg),
    /// Remove the materialised outputs (the cache keeps them).
    Clean(JsonArg),
    /// Export the release (the out tree) into DIR in a layout other code reads: `monodepth`
    /// (the SCARED loaders of AF-SfMLearner, EndoDAC, Monodepth2-derived code) or `hf`
    /// (a folder `datasets.load_dataset(DIR)` opens). A re-export of an unchanged release
    /// writes nothing.
    Export(ExportArgs),
    /// Generate the synthetic SCARED-format dataset (with ground truth).
    Synth(SynthArgs),
    /// Disparity of one rectified PNG pair by the built-in matcher (SGM).
    Stereo(StereoArgs),
    /// Disparity metrics of a prediction against a ground-truth disparity
    /// (float TIFF, PFM or EXR; 0 or non-finite = invalid).
    EvalDisparity {
        /// The predicted disparity (left image, pixels, positive).
        pred: PathBuf,
        /// The ground-truth disparity, same size.
        gt: PathBuf,
        /// Print the metrics as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Check a stereo calibration on one unrectified pair: rectified row offset (dy) of
    /// matched corners, disparity and depth, and with --depth the scan's scale against the
    /// stereo depth. Exit 0 pass, 1 fail (with the figures and the reason), 2 bad input.
    CheckCalibration(CheckCalibrationArgs),
    /// Internal: run one task and commit it to the cache (used by cluster jobs).
    #[command(hide = true)]
    ExecTask {
        /// The task id.
        task: String,
        /// The key hash the driver computed.
        #[arg(long)]
        key: String,
    },
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Print each task as hit or miss with the reason; run nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Print a machine-readable summary on stdout.
    #[arg(long)]
    pub json: bool,
    /// Cores for tasks (a task uses its declared `threads`). Default: all.
    /// Local executor only; on SLURM, `[executor] max_jobs` caps the jobs in flight.
    #[arg(short = 'j', long = "jobs", visible_alias = "cores")]
    pub jobs: Option<u32>,
    /// Where tasks run (replaces `[executor] kind`).
    #[arg(long, value_enum)]
    pub executor: Option<ExecutorArg>,
    /// A failure stops only its dependents (the default).
    #[arg(long, conflicts_with = "fail_fast")]
    pub keep_going: bool,
    /// Start no new task after the first failure.
    #[arg(long)]
    pub fail_fast: bool,
    /// After a successful run, pin its results under this name (kept by gc).
    #[arg(long)]
    pub pin: Option<String>,
}

#[derive(Args, Debug)]
pub struct JsonArg {
    /// Print the result as one JSON object (see docs/GUIDE.md).
    #[arg(long)]
    pub json: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExecutorArg {
    /// In this process, on this machine's cores.
    Local,
    /// One `sbatch` job per task (cache and out tree on a shared filesystem).
    Slurm,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum DagFormat {
    Dot,
    Mermaid,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProvFormat {
    Tree,
    Json,
    ProvJson,
    /// The release's Workflow Run RO-Crate (PATH: the out tree); also written to it.
    RoCrate,
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The export's directory (created; an earlier export there is replaced).
    pub dir: PathBuf,
    /// The layout.
    #[arg(long, value_enum)]
    pub format: ExportFormatArg,
    /// Which depth labels: the release's corrected ones, or SCARED's original ones
    /// (the release's `original/depth/`).
    #[arg(long, value_enum, default_value_t = LabelsArg::Corrected)]
    pub labels: LabelsArg,
    /// monodepth: the split's folder name, `splits/NAME/`.
    #[arg(long, default_value = "endovis")]
    pub split_name: String,
    /// hf: a shard closes before it passes this many bytes.
    #[arg(long, default_value_t = 1_000_000_000)]
    pub max_shard_bytes: u64,
    /// hf: ... or this many samples.
    #[arg(long, default_value_t = 1000)]
    pub max_shard_samples: usize,
    /// Print the outcome as one JSON object.
    #[arg(long)]
    pub json: bool,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExportFormatArg {
    /// datasetN/keyframeM/image_02/data/..., splits/NAME/*_files.txt, gt_depths.npz.
    Monodepth,
    /// WebDataset tar shards and a dataset card for Hugging Face `datasets`.
    Hf,
}

#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelsArg {
    Corrected,
    Original,
}

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Folder for `dataset/`: the SCARED layout, each sequence with its ground truth (true
    /// poses and depth) in `ground_truth/`.
    #[arg(long, default_value = "data/synthetic")]
    pub out: PathBuf,
    /// Seed of the random surface, texture and trajectories.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// SCARED dataset numbers; each gets that dataset's calibration.
    #[arg(long, value_delimiter = ',', default_values_t = [1u32, 6])]
    pub datasets: Vec<u32>,
    /// Keyframe sequences per dataset.
    #[arg(long, default_value_t = 2)]
    pub keyframes: u32,
    /// Video frames per sequence.
    #[arg(long, default_value_t = 20)]
    pub frames: u32,
    /// Image scale relative to SCARED's 1280x1024.
    #[arg(long, default_value_t = 0.25)]
    pub scale: f64,
    /// Write data/frame_data/ and data/scene_points/ folders instead of .tar.gz.
    #[arg(long)]
    pub unpacked: bool,
    /// Make one sequence a hard case, as SEQUENCE=CASE (repeatable), e.g.
    /// `--case dataset_6/keyframe_1=textureless`. Cases: textureless,
    /// short_sweep, low_texture, specular, blur, occluder, bad_calibration
    /// (docs/GUIDE.md).
    #[arg(long = "case", value_name = "SEQUENCE=CASE")]
    pub cases: Vec<String>,
    /// The keyframe scan's error: `scared` (real SCARED's white noise 0.69 %, a smooth
    /// bias of the same size, 0.5 % outliers, holes at speculars), `exact` (the exact ray
    /// cast), or a number: that relative white noise and bias with SCARED's outliers and
    /// holes (docs/GUIDE.md, "Synthetic data").
    #[arg(long, default_value = "scared", value_name = "scared|exact|REL")]
    pub scan_error: String,
    /// Mild tissue deformation: a breathing bulge about 25 mm wide that rises and falls
    /// by up to MM along the view, one breath per 4 s (off by default: SCARED's tissue is
    /// cadaveric; docs/GUIDE.md, "Synthetic data").
    #[arg(long, value_name = "MM")]
    pub breathing: Option<f64>,
}

#[derive(Args, Debug)]
pub struct StereoArgs {
    /// Rectified left image (PNG).
    pub left: PathBuf,
    /// Rectified right image (PNG).
    pub right: PathBuf,
    /// Disparity file to write; `.pfm`, `.tif`/`.tiff` or `.exr` decides the format.
    #[arg(long)]
    pub out: PathBuf,
    /// Disparities searched (full-resolution px). Default: a fifth of the width.
    #[arg(long)]
    pub max_disp: Option<u32>,
    /// Matching resolution in (0, 1]. Default: at most 640 px wide.
    #[arg(long)]
    pub scale: Option<f64>,
}

#[derive(Args, Debug)]
pub struct CheckCalibrationArgs {
    /// The rig: an `endoscope_calibration.yaml` or a SCARED `frame_data%06d.json` (its
    /// `camera-calibration`), chosen by the `.json` extension.
    #[arg(long)]
    pub calibration: PathBuf,
    /// Left image (PNG, unrectified, as SCARED stores it).
    #[arg(long)]
    pub left: PathBuf,
    /// Right image (PNG, unrectified, same size).
    #[arg(long)]
    pub right: PathBuf,
    /// The keyframe's structured-light depth (`left_depth_map.tiff`, XYZ in the left
    /// camera): also checks its scale against the stereo depth.
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Print the figures, limits and verdict as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Largest median |dy| in px at 1280 px width, scaled with the width (default 1.5).
    #[arg(long, value_name = "PX")]
    pub max_abs_dy: Option<f64>,
    /// Largest scan vs stereo scale difference in percent: the ratio within [1/(1+p), 1+p]
    /// (default 5).
    #[arg(long, value_name = "PERCENT")]
    pub max_scale_error: Option<f64>,
    /// Also write every match (u, v, disparity, dy, score, depth_mm) to this CSV file.
    #[arg(long, value_name = "FILE")]
    pub matches: Option<PathBuf>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// Every argument (except clap's own help and version) of `cmd` and its
    /// subcommands without help text, as `scaredc sub: arg`; and how many
    /// arguments were looked at.
    fn undocumented(cmd: &clap::Command, path: &str, missing: &mut Vec<String>) -> usize {
        let path = format!("{path} {}", cmd.get_name()).trim().to_string();
        if cmd.get_about().is_none() && cmd.get_long_about().is_none() {
            missing.push(format!("{path} (the command itself)"));
        }
        let mut seen = 0;
        for a in cmd.get_arguments() {
            let id = a.get_id().as_str();
            if id == "help" || id == "version" {
                continue;
            }
            seen += 1;
            let has_help = a
                .get_help()
                .or(a.get_long_help())
                .is_some_and(|h| !h.to_string().trim().is_empty());
            if !has_help {
                missing.push(format!("{path}: {id}"));
            }
        }
        // clap's generated `help` subcommand is not ours to document.
        for sub in cmd.get_subcommands().filter(|s| s.get_name() != "help") {
            seen += undocumented(sub, &path, missing);
        }
        seen
    }

    #[test]
    fn every_argument_of_every_subcommand_has_help() {
        let mut cmd = Cli::command();
        cmd.build();
        let mut missing = Vec::new();
        let seen = undocumented(&cmd, "", &mut missing);
        assert!(missing.is_empty(), "no help text: {missing:#?}");
        // Not vacuous: the walk reached the subcommands' own arguments.
        assert!(seen > 40, "only {seen} arguments walked");
        let gc = cmd.find_subcommand("gc").unwrap();
        assert!(gc.get_arguments().any(|a| a.get_id() == "json"));
    }

    #[test]
    fn the_walk_finds_an_argument_without_help() {
        let cmd = clap::Command::new("x")
            .about("a command")
            .arg(clap::Arg::new("quiet").long("quiet").help("say less"))
            .arg(clap::Arg::new("loud").long("loud"));
        let mut missing = Vec::new();
        assert_eq!(undocumented(&cmd, "", &mut missing), 2);
        assert_eq!(missing, vec!["x: loud".to_string()]);
    }

    #[test]
    fn json_flags_parse() {
        for args in [
            ["scaredc", "verify", "--json"],
            ["scaredc", "gc", "--json"],
            ["scaredc", "clean", "--json"],
        ] {
            let cli = Cli::try_parse_from(args).unwrap();
            let json = match cli.command {
                Command::Verify(a) | Command::Clean(a) => a.json,
                Command::Gc { json, dry_run } => json && !dry_run,
                other => panic!("parsed as {other:?}"),
            };
            assert!(json, "{args:?}");
        }
    }
}
