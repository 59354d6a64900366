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
        #[arg(long)]
        json: bool,
    },
    /// Print the stage graph (or the task graph with --tasks).
    Dag {
        #[arg(long, value_enum, default_value_t = DagFormat::Dot)]
        format: DagFormat,
        /// Task level instead of stage level.
        #[arg(long)]
        tasks: bool,
    },
    /// Trace an output file back to the dataset files it was made from.
    Provenance {
        /// An output file (absolute, relative to the cwd, or relative to the out tree).
        path: PathBuf,
        /// The records as JSON (same as --format json).
        #[arg(long)]
        json: bool,
        #[arg(long, value_enum, default_value_t = ProvFormat::Tree)]
        format: ProvFormat,
    },
    /// Remove cache entries no out tree or pinned run refers to.
    Gc {
        #[arg(long)]
        dry_run: bool,
    },
    /// Re-hash every cache object; report corrupt or missing ones.
    Verify,
    /// Remove the materialised outputs (the cache keeps them).
    Clean,
    /// Generate the synthetic SCARED-format dataset (with ground truth).
    Synth(SynthArgs),
    /// Disparity of one rectified PNG pair by the built-in matcher (SGM).
    Stereo(StereoArgs),
    /// Disparity metrics of a prediction against a ground-truth disparity
    /// (float TIFF, PFM or EXR; 0 or non-finite = invalid).
    EvalDisparity {
        pred: PathBuf,
        gt: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Internal: run one task and commit it to the cache (used by cluster jobs).
    #[command(hide = true)]
    ExecTask {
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
}

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Folder for `dataset/`: the SCARED layout, each sequence with its ground truth (true
    /// poses and depth) in `ground_truth/`.
    #[arg(long, default_value = "data/synthetic")]
    pub out: PathBuf,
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
    /// short_sweep, low_texture, specular, blur, occluder (docs/GUIDE.md).
    #[arg(long = "case", value_name = "SEQUENCE=CASE")]
    pub cases: Vec<String>,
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
