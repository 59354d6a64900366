//! The command line: raw clap arguments ([`args`]) are resolved here into a
//! pipeline config and a session, then handed to one command in
//! [`commands`].
//!
//! Exit status: 0 success, 1 the command ran but something failed (a task,
//! a corrupt object), 2 the command could not run (bad pipeline, lock held).
//! A reader closing stdout early (`| head`) changes none of these
//! ([`output::emit`]).

mod args;
mod check_calibration;
mod commands;
mod export;
mod output;
mod stereo;
mod synth;

use std::process::ExitCode;

use clap::Parser;

use crate::engine::config::{DirOverrides, PipelineConfig};
use crate::engine::session::Session;
use args::{Cli, Command, Global};

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing(cli.global.verbose);
    match dispatch(&cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", crate::engine::scheduler::failure_message(&e));
            ExitCode::from(2)
        }
    }
}

fn dispatch(cli: &Cli) -> anyhow::Result<ExitCode> {
    let g = &cli.global;
    match &cli.command {
        Command::Run(a) => commands::run(g, a),
        Command::Status(a) => commands::status(g, a.json),
        Command::Explain { task, json } => commands::explain(g, task, *json),
        Command::Dag { format, tasks } => commands::dag(g, *format, *tasks),
        Command::Provenance { path, json, format } => commands::provenance(g, path, *json, *format),
        Command::Gc { dry_run, json } => commands::gc(g, *dry_run, *json),
        Command::Verify(a) => commands::verify(g, a.json),
        Command::Clean(a) => commands::clean(g, a.json),
        Command::Export(a) => export::export(g, a),
        Command::Synth(a) => synth::synth(a),
        Command::Stereo(a) => stereo::stereo(a),
        Command::EvalDisparity { pred, gt, json } => stereo::eval_disparity(pred, gt, *json),
        Command::CheckCalibration(a) => check_calibration::check_calibration_cmd(a),
        Command::ExecTask { task, key } => commands::exec_task(g, task, key),
    }
}

/// The pipeline config with the command line's directory overrides.
fn load_config(g: &Global) -> anyhow::Result<PipelineConfig> {
    let dirs = DirOverrides {
        dataset: g.dataset.clone(),
        out: g.out.clone(),
        cache: g.cache.clone(),
    };
    PipelineConfig::load(&g.pipeline, &dirs)
}

/// Config, plan and stores: what every command but `gc`/`verify` needs.
fn open_session(g: &Global) -> anyhow::Result<Session> {
    let config = load_config(g)?;
    let plan = {
        let _span = tracing::debug_span!("plan").entered();
        crate::stages::plan(&config)?
    };
    Session::open(config, plan.tasks, plan.tool_probes)
}

fn init_tracing(verbose: u8) {
    use tracing_subscriber::EnvFilter;
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    // At debug level the phases of a command (`plan`, `prehash_inputs`,
    // `walk`, `release_metadata`, ...) print their wall time when they end:
    // where a no-op run spends its time beyond one stat per file.
    let _ = tracing_subscriber::fmt()
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}
