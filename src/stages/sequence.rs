//! What the SCARED stages share: locating a sequence's files at plan time,
//! turning them into dataset-relative task inputs, the out-tree layout of
//! stage outputs, and a task that reports a plan-time problem of one
//! sequence when it runs (so the other sequences go on).

use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use serde::Serialize;

use crate::domain::scared::{FrameDataSource, SequenceFiles};
use crate::domain::types::SequenceId;
use crate::engine::key::LOG_DIR;
use crate::engine::task::{Action, TaskContext};

/// A `/`-separated path relative to `root`.
pub fn rel(root: &Path, path: &Path) -> String {
    let r = path.strip_prefix(root).unwrap_or(path);
    r.components()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}

/// Lexically normalised absolute path (`.` dropped, `..` folded).
pub fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// `path` relative to `base` (both absolute), `/`-separated, with `..` where
/// it lies outside: how a file beside the dataset (an external model's
/// weights) becomes a task input whose name moves with the project. For a
/// file inside the dataset it is [`rel`]'s name; [`rel`] (every other input)
/// keeps a path outside the root absolute instead, so the two stay apart to
/// keep the keys they have always made.
pub fn rel_or_up(base: &Path, path: &Path) -> String {
    let (base, path) = (normalise(base), normalise(path));
    let common = base
        .components()
        .zip(path.components())
        .take_while(|(a, b)| a == b)
        .count();
    let ups = base.components().count() - common;
    std::iter::repeat_n("..".to_string(), ups)
        .chain(
            path.components()
                .skip(common)
                .map(|c| c.as_os_str().to_string_lossy().into_owned()),
        )
        .collect::<Vec<_>>()
        .join("/")
}

/// A sequence's located files, with the root they were found under.
pub struct Located {
    pub seq: SequenceId,
    pub files: SequenceFiles,
}

impl Located {
    pub fn find(root: &Path, seq: SequenceId) -> anyhow::Result<Located> {
        let files = SequenceFiles::locate(&root.join(seq.rel_dir()))?;
        Ok(Located { seq, files })
    }

    /// The per-frame source as task inputs: the tar, or every file of the directory.
    pub fn source_inputs(root: &Path, source: &FrameDataSource) -> Vec<String> {
        match source {
            FrameDataSource::Tar(p) => vec![rel(root, p)],
            FrameDataSource::Dir(d) => {
                let mut v: Vec<String> = std::fs::read_dir(d)
                    .into_iter()
                    .flatten()
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p.is_file())
                    .map(|p| rel(root, &p))
                    .collect();
                v.sort();
                v
            }
        }
    }
}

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

/// Where a stage's per-sequence artefacts live in the out tree:
/// `SEQUENCE/STAGE_DIR/...` (release files sit directly in `SEQUENCE/`).
pub fn stage_dir(seq: &SequenceId, dir: &str) -> String {
    format!("{}/{dir}", seq.rel_dir())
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
    use anyhow::Context;
    let path = ctx.out_dir().join(rel_path);
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)?;
    }
    // Round-trip through Value: serde_json's map is a BTreeMap, so keys come out sorted.
    let v = serde_json::to_value(value)?;
    let mut text = serde_json::to_string_pretty(&v)?;
    text.push('\n');
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
}

/// Reads JSON written by an upstream task.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> anyhow::Result<T> {
    use anyhow::Context;
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn rel_or_up_walks_out_of_the_base() {
        let base = Path::new("/tmp/x/dataset");
        assert_eq!(
            rel_or_up(base, Path::new("/tmp/x/dataset/a/b.exr")),
            "a/b.exr"
        );
        assert_eq!(
            rel_or_up(base, Path::new("/tmp/x/ground_truth/d.exr")),
            "../ground_truth/d.exr"
        );
        assert_eq!(
            rel_or_up(base, Path::new("/tmp/x/dataset/../w/./m.pth")),
            "../w/m.pth"
        );
        // Joined onto the base it names the same file.
        assert_eq!(
            normalise(&base.join(rel_or_up(base, Path::new("/opt/w.pth")))),
            Path::new("/opt/w.pth")
        );
    }
}
