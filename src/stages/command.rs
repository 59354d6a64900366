//! User `command` stages: a shell command template with named inputs, for
//! work scaredc does not know natively (training a monocular depth network
//! on the split, converting formats, ...).
//!
//! ```toml
//! [stages.copy]
//! kind = "command"
//! after = ["frames"]            # upstream stages; their outputs are {upstream.frames}
//! [stages.copy.params]
//! per = "sequence"              # or "once"
//! aggregate = false             # "once" only: run even if some upstream tasks failed
//! inputs = { left = "data/*.png" }   # globs, relative to the sequence dir ("once": the dataset root)
//! outputs = ["done.txt"]        # files the command must create in {out}
//! tools = { python = "python3 --version" }
//! args = { epochs = 3 }         # free values, as {args.epochs}
//! command = "cp {input.left} {out}/ && echo {args.epochs} > {out}/done.txt"
//! ```
//!
//! The command runs with `sh -c` in the task's staging dir. Placeholders:
//! `{out}` (the task's output dir, `STAGE/SEQUENCE` or `STAGE`, relative),
//! `{input.NAME}` and `{upstream.STAGE}` (shell-quoted absolute paths,
//! space-separated, sorted; upstream logs left out), `{args.NAME}`, `{sequence}`, `{seqdir}`,
//! `{dataset}`, `{out_root}`, `{threads}`, `{incomplete}` (aggregate tasks:
//! the ids of upstream tasks that failed, were skipped or refused, which
//! `{upstream.STAGE}` leaves out); `{{` and `}}` are literal braces.
//! Its output is logged to `logs/STAGE/SEQUENCE.log` in the out tree.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use super::{PlanContext, StageKind, kinds};
use crate::domain::template::{expand, sh_command, shell_quote, shell_quote_all};
use crate::domain::types::SequenceId;
use crate::engine::config::StageDecl;
use crate::engine::key::{LOG_DIR, is_log};
use crate::engine::task::{Action, TaskContext, TaskId, TaskSpec};

pub struct CommandStage;

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CommandParams {
    pub command: String,
    #[serde(default)]
    pub per: Per,
    /// With `per = "once"`: an aggregate task (see `TaskSpec::aggregate`).
    #[serde(default)]
    pub aggregate: bool,
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    #[serde(default)]
    pub outputs: Vec<String>,
    #[serde(default)]
    pub tools: BTreeMap<String, String>,
    #[serde(default)]
    pub args: BTreeMap<String, toml::Value>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Per {
    #[default]
    Sequence,
    Once,
}

impl StageKind for CommandStage {
    fn kind(&self) -> &'static str {
        kinds::COMMAND
    }

    fn version(&self) -> u32 {
        1
    }

    fn plan(&self, decl: &StageDecl, ctx: &PlanContext) -> anyhow::Result<Vec<TaskSpec>> {
        let base: CommandParams = ctx.params(decl, None)?;
        let groups: Vec<Option<&SequenceId>> = match base.per {
            Per::Sequence => ctx.sequences().iter().map(Some).collect(),
            Per::Once => vec![None],
        };
        let mut tasks = Vec::new();
        for seq in groups {
            let params: CommandParams = ctx.params(decl, seq)?;
            if params.aggregate && params.per != Per::Once {
                anyhow::bail!(
                    "stages.{}.params.aggregate: only a `per = \"once\"` task can aggregate",
                    decl.name
                );
            }
            let group = seq.map(SequenceId::rel_dir);
            let base_dir = group.clone().unwrap_or_default();
            let mut inputs = BTreeMap::new();
            for (name, pattern) in &params.inputs {
                let found = glob_files(ctx.dataset_root(), &base_dir, pattern)
                    .with_context(|| format!("stages.{}.params.inputs.{name}", decl.name))?;
                if found.is_empty() {
                    let at = if base_dir.is_empty() {
                        "the dataset root".to_string()
                    } else {
                        base_dir.clone()
                    };
                    anyhow::bail!(
                        "stages.{}.params.inputs.{name}: `{pattern}` matches no file in {at}",
                        decl.name
                    );
                }
                inputs.insert(name.clone(), found);
            }
            let deps = ctx.after_deps(decl, group.as_deref());
            let upstream: BTreeMap<String, Vec<TaskId>> = decl
                .after
                .iter()
                .map(|s| {
                    (
                        s.clone(),
                        deps.iter()
                            .filter(|d| {
                                ctx.upstream_tasks(s)
                                    .is_ok_and(|ts| ts.iter().any(|t| &t.id == *d))
                            })
                            .cloned()
                            .collect(),
                    )
                })
                .collect();
            let action = CommandAction {
                stage: decl.name.clone(),
                group: group.clone(),
                params: params.clone(),
                inputs: inputs.clone(),
                upstream,
            };
            // Unknown placeholders are plan-time errors, not run-time surprises.
            expand(&params.command, |name| action.check_placeholder(name))
                .with_context(|| format!("stages.{}.params.command", decl.name))?;
            let mut task = ctx.task(
                decl,
                self.version(),
                seq,
                serde_json::to_value(&params)?,
                Arc::new(action),
            );
            task.inputs = inputs.into_values().flatten().collect();
            task.inputs.sort();
            task.inputs.dedup();
            task.deps = deps;
            task.tools = params.tools.keys().cloned().collect();
            task.aggregate = params.aggregate;
            tasks.push(task);
        }
        Ok(tasks)
    }

    fn tool_probes(
        &self,
        decl: &StageDecl,
        ctx: &PlanContext,
    ) -> anyhow::Result<BTreeMap<String, Vec<String>>> {
        let params: CommandParams = ctx.params(decl, None)?;
        Ok(params
            .tools
            .into_iter()
            .map(|(k, v)| (k, v.split_whitespace().map(str::to_string).collect()))
            .collect())
    }
}

/// Files below `root/base` matching `pattern` (relative to `root/base`), as
/// `/`-separated paths relative to `root`, sorted.
fn glob_files(root: &Path, base: &str, pattern: &str) -> anyhow::Result<Vec<String>> {
    let matcher = globset::GlobBuilder::new(pattern)
        .literal_separator(true)
        .build()?
        .compile_matcher();
    let start = root.join(base);
    let mut out = Vec::new();
    let mut dirs = vec![start.clone()];
    while let Some(d) = dirs.pop() {
        for e in std::fs::read_dir(&d).with_context(|| format!("cannot list {}", d.display()))? {
            let e = e?;
            let p = e.path();
            if e.file_type()?.is_dir() {
                dirs.push(p);
                continue;
            }
            let rel = p.strip_prefix(&start).expect("below start");
            if matcher.is_match(rel) {
                let full = p.strip_prefix(root).expect("below root");
                out.push(
                    full.to_str()
                        .ok_or_else(|| anyhow::anyhow!("non-UTF-8 path {}", full.display()))?
                        .to_string(),
                );
            }
        }
    }
    out.sort();
    Ok(out)
}

struct CommandAction {
    stage: String,
    group: Option<String>,
    params: CommandParams,
    /// Input name -> dataset-relative files.
    inputs: BTreeMap<String, Vec<String>>,
    /// Upstream stage -> its tasks this task depends on.
    upstream: BTreeMap<String, Vec<TaskId>>,
}

impl CommandAction {
    fn out_rel(&self) -> String {
        match &self.group {
            Some(g) => format!("{}/{g}", self.stage),
            None => self.stage.clone(),
        }
    }

    fn check_placeholder(&self, name: &str) -> anyhow::Result<String> {
        let known = match name.split_once('.') {
            Some(("input", n)) => self.inputs.contains_key(n),
            Some(("upstream", s)) => self.upstream.contains_key(s),
            Some(("args", a)) => self.params.args.contains_key(a),
            Some(_) => false,
            None => [
                "out",
                "sequence",
                "seqdir",
                "dataset",
                "out_root",
                "threads",
                "incomplete",
            ]
            .contains(&name),
        };
        if !known {
            anyhow::bail!("unknown placeholder {{{name}}}");
        }
        Ok(String::new())
    }

    fn value(&self, ctx: &TaskContext, name: &str) -> anyhow::Result<String> {
        let quoted = |paths: Vec<std::path::PathBuf>| {
            shell_quote_all(paths.iter().map(|p| p.to_string_lossy()))
        };
        Ok(match name.split_once('.') {
            Some(("input", n)) => quoted(
                self.inputs[n]
                    .iter()
                    .map(|r| ctx.input_path(r))
                    .collect::<anyhow::Result<_>>()?,
            ),
            Some(("upstream", s)) => {
                let mut files = Vec::new();
                for t in self.upstream[s]
                    .iter()
                    .filter(|t| !ctx.incomplete().contains_key(*t))
                {
                    for rel in ctx.upstream(t)?.keys().filter(|r| !is_log(r)) {
                        files.push(ctx.upstream_file(t, rel)?);
                    }
                }
                quoted(files)
            }
            Some(("args", a)) => match &self.params.args[a] {
                toml::Value::String(s) => s.clone(),
                v => v.to_string(),
            },
            _ => match name {
                "out" => self.out_rel(),
                "sequence" => self.group.clone().unwrap_or_default(),
                "seqdir" => shell_quote(
                    &ctx.dataset_root()
                        .join(self.group.as_deref().unwrap_or(""))
                        .to_string_lossy(),
                ),
                "dataset" => shell_quote(&ctx.dataset_root().to_string_lossy()),
                "out_root" => shell_quote(&ctx.out_root().to_string_lossy()),
                "threads" => ctx.threads().to_string(),
                "incomplete" => shell_quote_all(ctx.incomplete().keys().map(|t| t.as_str())),
                _ => anyhow::bail!("unknown placeholder {{{name}}}"),
            },
        })
    }
}

impl Action for CommandAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let script = expand(&self.params.command, |name| self.value(ctx, name))?;
        let out = ctx.out_dir().join(self.out_rel());
        std::fs::create_dir_all(&out)
            .with_context(|| format!("cannot create {}", out.display()))?;
        let log = format!("{LOG_DIR}/{}.log", self.out_rel());
        ctx.run_command(&mut sh_command(&script, ctx.out_dir()), &log)?;
        for f in &self.params.outputs {
            if !out.join(f).is_file() {
                anyhow::bail!(
                    "the command did not create its declared output {}/{f}",
                    self.out_rel()
                );
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn glob_files_is_relative_to_the_base_and_sorted() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("s/data/sub")).unwrap();
        for f in [
            "s/data/b.png",
            "s/data/a.png",
            "s/data/sub/c.png",
            "s/x.txt",
        ] {
            std::fs::write(dir.path().join(f), b"").unwrap();
        }
        assert_eq!(
            glob_files(dir.path(), "s", "data/*.png").unwrap(),
            ["s/data/a.png", "s/data/b.png"]
        );
        assert_eq!(glob_files(dir.path(), "s", "**/*.png").unwrap().len(), 3);
    }
}
