//! What every SCARED stage shares (beyond the domain's
//! `dataset::layout`, `core::paths` and `core::json`, which they import
//! from there): dataset sources resolved at run time, logs, params as the
//! key holds them, and a task that reports a plan-time problem of one
//! sequence when it runs (so the other sequences go on).

use crate::domain::core::paths::rel;
use crate::domain::dataset::layout::Located;
use std::path::Path;
use std::sync::Arc;

use serde::Serialize;

use crate::domain::core::types::SequenceId;
use crate::domain::dataset::scared::FrameDataSource;
use crate::engine::key::LOG_DIR;
use crate::engine::task::{Action, TaskContext};

/// A frame_data (or scene points) source by dataset-relative path, resolved
/// at run time so that the task runs the same on any node that sees the
/// dataset.
#[derive(Clone, Debug)]
pub enum RelSource {
    Dir(String),
    Tar(String),
}

impl RelSource {
    pub fn new(root: &Path, source: &FrameDataSource) -> Self {
        match source {
            FrameDataSource::Dir(p) => RelSource::Dir(rel(root, p)),
            FrameDataSource::Tar(p) => RelSource::Tar(rel(root, p)),
        }
    }

    /// The source's path, if the task declared it (every file, for a directory).
    pub fn resolve(&self, ctx: &TaskContext) -> anyhow::Result<FrameDataSource> {
        Ok(match self {
            RelSource::Dir(d) => FrameDataSource::Dir(ctx.input_dir(d)?),
            RelSource::Tar(t) => FrameDataSource::Tar(ctx.input_path(t)?),
        })
    }
}

/// The log of a stage's task in the out tree (logs are kept with the
/// outputs but left out of what downstream keys see).
pub fn log_path(stage: &str, seq: &SequenceId) -> String {
    format!("{LOG_DIR}/{stage}/{}.log", seq.rel_dir())
}

/// A task that fails with a plan-time error about its sequence: planning
/// goes on for the other sequences, and the run reports this one as failed.
pub struct PlanFailure(pub String);

impl Action for PlanFailure {
    fn run(&self, _ctx: &mut TaskContext) -> anyhow::Result<()> {
        anyhow::bail!("{}", self.0)
    }
}

impl PlanFailure {
    pub fn action(err: anyhow::Error) -> Arc<dyn Action> {
        Arc::new(PlanFailure(format!("{err:#}")))
    }
}

/// A sequence's action and its (sorted) inputs, built from its located files;
/// if locating or building failed, an action failing with that error and no
/// inputs, so the other sequences go on.
pub fn action_for<A: Action>(
    located: &anyhow::Result<Located>,
    build: impl FnOnce(&Located) -> anyhow::Result<(A, Vec<String>)>,
) -> (Arc<dyn Action>, Vec<String>) {
    let built = match located {
        Ok(l) => build(l),
        Err(e) => Err(anyhow::anyhow!("{e:#}")),
    };
    match built {
        Ok((action, mut inputs)) => {
            inputs.sort();
            (Arc::new(action), inputs)
        }
        Err(e) => (PlanFailure::action(e), Vec::new()),
    }
}

/// Params as the JSON object the task key holds.
pub fn params_json<T: Serialize>(p: &T) -> anyhow::Result<serde_json::Value> {
    Ok(serde_json::to_value(p)?)
}

/// Writes JSON with sorted keys and a trailing newline into the staging dir.
pub fn write_json<T: Serialize>(
    ctx: &TaskContext,
    rel_path: &str,
    value: &T,
) -> anyhow::Result<()> {
    crate::domain::core::json::write_json(&ctx.out_dir().join(rel_path), value)
}
