//! User `command` stages: a shell command template with named inputs, for
//! work scaredc does not know natively. The params are below; the template
//! language (input globs, placeholders, declared outputs) with an example is
//! in [`crate::domain::command`], the tutorial in GUIDE section 4.

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::Context;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{PlanContext, StageKind, kinds};
use crate::domain::command::{RunEnv, UserCommand, glob_inputs};
use crate::domain::core::template::sh_command;
use crate::domain::core::types::SequenceId;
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
        // One task per sequence, planned in parallel: each globs its own
        // directory, and with hundreds of sequences that listing is most of a
        // no-op run's serial time (`cargo bench --bench noop_rebuild`). An
        // indexed collect keeps the sequences' order, and the first error in
        // that order is the one reported.
        let plan_one = |seq: Option<&SequenceId>| -> anyhow::Result<TaskSpec> {
            let params: CommandParams = ctx.params(decl, seq)?;
            if params.aggregate && params.per != Per::Once {
                anyhow::bail!(
                    "stages.{}.params.aggregate: only a `per = \"once\"` task can aggregate",
                    decl.name
                );
            }
            let group = seq.map(SequenceId::rel_dir);
            let key = format!("stages.{}.params.inputs", decl.name);
            let base_dir = group.as_deref().unwrap_or_default();
            let inputs = glob_inputs(ctx.dataset_root(), base_dir, &params.inputs, &key)?;
            let deps = ctx.after_deps(decl, group.as_deref());
            let upstream: BTreeMap<String, Vec<TaskId>> = decl
                .after
                .iter()
                .map(|s| {
                    let theirs = ctx.upstream_tasks(s).unwrap_or(&[]);
                    let mine = deps.iter().filter(|d| theirs.iter().any(|t| &t.id == *d));
                    (s.clone(), mine.cloned().collect())
                })
                .collect();
            let command = UserCommand {
                command: params.command.clone(),
                stage: decl.name.clone(),
                group,
                inputs,
                upstream: upstream.keys().cloned().collect(),
                args: params.args.clone(),
                outputs: params.outputs.clone(),
            };
            command
                .check()
                .with_context(|| format!("stages.{}.params.command", decl.name))?;
            let inputs = command.input_files();
            let action = Arc::new(CommandAction { command, upstream });
            let params_json = serde_json::to_value(&params)?;
            let mut task = ctx.task(decl, self.version(), seq, params_json, action);
            task.inputs = inputs;
            task.deps = deps;
            task.tools = params.tools.keys().cloned().collect();
            task.aggregate = params.aggregate;
            Ok(task)
        };
        let planned: Vec<anyhow::Result<TaskSpec>> = groups.into_par_iter().map(plan_one).collect();
        planned.into_iter().collect()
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

struct CommandAction {
    command: UserCommand,
    /// Upstream stage -> its tasks this task depends on.
    upstream: BTreeMap<String, Vec<TaskId>>,
}

impl Action for CommandAction {
    fn run(&self, ctx: &mut TaskContext) -> anyhow::Result<()> {
        let cmd = &self.command;
        let script = cmd.script(&RunEnv {
            dataset: ctx.dataset_root(),
            out_root: ctx.out_root(),
            threads: ctx.threads(),
            incomplete: ctx.incomplete().keys().map(|t| t.as_str()).collect(),
            input: &|r| ctx.input_path(r),
            upstream: &|s| ctx.upstream_outputs(&self.upstream[s], |r| !is_log(r)),
        })?;
        let out = ctx.out_dir().join(cmd.out_rel());
        std::fs::create_dir_all(&out)
            .with_context(|| format!("cannot create {}", out.display()))?;
        let log = format!("{LOG_DIR}/{}.log", cmd.out_rel());
        ctx.run_command(&mut sh_command(&script, ctx.out_dir()), &log)?;
        cmd.check_outputs(&out)
    }
}
