//! `pipeline.toml`: the declarative pipeline (dataset, out and cache dirs,
//! executor, stages with their params, per-group overrides).
//!
//! The engine parses only the generic parts. A stage's `params` table is
//! opaque here: the stage kind deserialises it into its own typed struct with
//! [`PipelineConfig::stage_params`], which re-reads the table from the source
//! with spans so that a bad param is reported with the file and line.
//!
//! Every error names the offending key and its line: syntax, unknown keys and
//! wrong types come from the `toml` deserialiser (with its span), dangling
//! stage references (`after`, `[[override]] stage`) are checked here.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use serde::Deserialize;
use serde::de::DeserializeOwned;
use toml::Spanned;
use toml::de::{DeTable, DeValue};

use super::task::Resources;

/// The whole pipeline, with directories resolved.
#[derive(Clone, Debug)]
pub struct PipelineConfig {
    /// The `pipeline.toml` file itself.
    pub path: PathBuf,
    source: Arc<str>,
    pub dataset: PathBuf,
    pub out: PathBuf,
    pub cache: PathBuf,
    pub executor: ExecutorConfig,
    /// Stages sorted by name (planning order is decided by `after`).
    pub stages: Vec<StageDecl>,
    overrides: Vec<Override>,
}

/// One `[stages.NAME]` table.
#[derive(Clone, Debug)]
pub struct StageDecl {
    pub name: String,
    pub kind: String,
    /// Stage-level dependencies: this stage is planned after these, and its
    /// tasks may depend on their tasks.
    pub after: Vec<String>,
    pub resources: Resources,
    /// The base params (before overrides).
    pub params: toml::Table,
    /// Line of the stage's `kind` key, for errors about the stage as a whole.
    pub line: usize,
}

/// `[executor]`: where tasks run (`local`, or `slurm`: see `engine::slurm`).
/// `time_min` and `mem_mb` are the defaults for stages that declare none
/// (applied to [`StageDecl::resources`] at load time); the other fields are
/// the SLURM executor's (`sbatch` options, jobs in flight).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExecutorConfig {
    #[serde(default)]
    pub kind: ExecutorKind,
    pub partition: Option<String>,
    pub account: Option<String>,
    pub qos: Option<String>,
    pub time_min: Option<u32>,
    pub mem_mb: Option<u64>,
    #[serde(default)]
    pub extra_args: Vec<String>,
    pub max_jobs: Option<u32>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExecutorKind {
    #[default]
    Local,
    Slurm,
}

#[derive(Clone, Debug)]
struct Override {
    pattern: String,
    matcher: globset::GlobMatcher,
    stage: String,
    /// Index in the `[[override]]` array, to find its spanned table again.
    index: usize,
    /// Line of its `match` in the pipeline file.
    line: usize,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    pipeline: RawPipeline,
    #[serde(default)]
    executor: ExecutorConfig,
    #[serde(default)]
    stages: BTreeMap<String, RawStage>,
    #[serde(default, rename = "override")]
    overrides: Vec<RawOverride>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    dataset: String,
    #[serde(default = "default_out")]
    out: String,
    #[serde(default = "default_cache")]
    cache: String,
}

fn default_out() -> String {
    "out".to_string()
}

fn default_cache() -> String {
    "cache".to_string()
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStage {
    kind: Spanned<String>,
    #[serde(default)]
    after: Vec<Spanned<String>>,
    threads: Option<u32>,
    mem_mb: Option<u64>,
    time_min: Option<u32>,
    gpus: Option<u32>,
    #[serde(default)]
    params: toml::Table,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOverride {
    #[serde(rename = "match")]
    pattern: Spanned<String>,
    stage: Spanned<String>,
    params: toml::Table,
}

/// Directory overrides from the command line (relative to the cwd).
#[derive(Clone, Debug, Default)]
pub struct DirOverrides {
    pub dataset: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub cache: Option<PathBuf>,
}

impl PipelineConfig {
    /// Reads and validates `path`. Directories in the file are relative to the
    /// file's directory; `dirs` (from the command line) replace them.
    pub fn load(path: &Path, dirs: &DirOverrides) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read pipeline file {}", path.display()))?;
        Self::parse(path, text, dirs)
    }

    /// Parses pipeline text as if read from `path`.
    pub fn parse(path: &Path, text: String, dirs: &DirOverrides) -> anyhow::Result<Self> {
        let source: Arc<str> = Arc::from(text);
        let locate = |span: Option<Range<usize>>, msg: &str| located(path, &source, span, msg);
        let raw: RawConfig = toml::from_str(&source).map_err(|e| locate(e.span(), e.message()))?;

        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        // Absolute, because actions run with their staging dir as cwd.
        let resolve = |over: &Option<PathBuf>, inline: &str| {
            let p = match over {
                Some(p) => p.clone(),
                None => base.join(inline),
            };
            std::path::absolute(&p).with_context(|| format!("cannot resolve {}", p.display()))
        };
        let dataset = resolve(&dirs.dataset, &raw.pipeline.dataset)?;
        let out = resolve(&dirs.out, &raw.pipeline.out)?;
        let cache = resolve(&dirs.cache, &raw.pipeline.cache)?;

        let mut stages = Vec::new();
        for (name, st) in &raw.stages {
            for dep in &st.after {
                if !raw.stages.contains_key(dep.get_ref()) {
                    return Err(locate(
                        Some(dep.span()),
                        &format!("stages.{name}.after: no stage named `{}`", dep.get_ref()),
                    ));
                }
            }
            let d = Resources::default();
            stages.push(StageDecl {
                name: name.clone(),
                kind: st.kind.get_ref().clone(),
                after: st.after.iter().map(|s| s.get_ref().clone()).collect(),
                resources: Resources {
                    threads: st.threads.unwrap_or(d.threads).max(1),
                    mem_mb: st.mem_mb.or(raw.executor.mem_mb).unwrap_or(d.mem_mb),
                    time_min: st.time_min.or(raw.executor.time_min).unwrap_or(d.time_min),
                    gpus: st.gpus.unwrap_or(d.gpus),
                },
                params: st.params.clone(),
                line: line_of(&source, st.kind.span().start),
            });
        }

        let mut overrides = Vec::new();
        for (index, ov) in raw.overrides.iter().enumerate() {
            if !raw.stages.contains_key(ov.stage.get_ref()) {
                return Err(locate(
                    Some(ov.stage.span()),
                    &format!("override.stage: no stage named `{}`", ov.stage.get_ref()),
                ));
            }
            let glob = globset::GlobBuilder::new(ov.pattern.get_ref())
                .literal_separator(true)
                .build()
                .map_err(|e| {
                    locate(
                        Some(ov.pattern.span()),
                        &format!("override.match: bad glob: {e}"),
                    )
                })?;
            overrides.push(Override {
                pattern: ov.pattern.get_ref().clone(),
                matcher: glob.compile_matcher(),
                stage: ov.stage.get_ref().clone(),
                index,
                line: line_of(&source, ov.pattern.span().start),
            });
        }

        let config = PipelineConfig {
            path: path.to_path_buf(),
            source,
            dataset,
            out,
            cache,
            executor: raw.executor,
            stages,
            overrides,
        };
        config.check_stage_cycles()?;
        Ok(config)
    }

    pub fn stage(&self, name: &str) -> Option<&StageDecl> {
        self.stages.iter().find(|s| s.name == name)
    }

    /// Stages in dependency order (every stage after all of its `after`),
    /// ties broken by name.
    pub fn stages_in_order(&self) -> Vec<&StageDecl> {
        let mut done: Vec<&StageDecl> = Vec::new();
        while done.len() < self.stages.len() {
            let next = self
                .stages
                .iter()
                .find(|s| {
                    !done.iter().any(|d| d.name == s.name)
                        && s.after.iter().all(|a| done.iter().any(|d| &d.name == a))
                })
                .expect("stage cycles are rejected at load time");
            done.push(next);
        }
        done
    }

    /// The stages `decl` comes after, directly or transitively: the only
    /// ones its tasks may depend on.
    pub fn upstream_of(&self, decl: &StageDecl) -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut todo: Vec<&String> = decl.after.iter().collect();
        while let Some(s) = todo.pop() {
            if seen.insert(s.clone())
                && let Some(d) = self.stage(s)
            {
                todo.extend(&d.after);
            }
        }
        seen
    }

    /// Reports a cycle in `after` with its path.
    fn check_stage_cycles(&self) -> anyhow::Result<()> {
        let names: Vec<&str> = self.stages.iter().map(|s| s.name.as_str()).collect();
        let edges: Vec<Vec<usize>> = self
            .stages
            .iter()
            .map(|s| {
                s.after
                    .iter()
                    .map(|a| names.iter().position(|n| n == a).expect("checked"))
                    .collect()
            })
            .collect();
        if let Some(cycle) = super::graph::find_cycle(&edges) {
            let first = &self.stages[cycle[0]];
            let path: Vec<&str> = cycle
                .iter()
                .chain(std::iter::once(&cycle[0]))
                .map(|&i| names[i])
                .collect();
            anyhow::bail!(
                "{}:{}: stages.{}.after: cycle in stage dependencies: {}",
                self.path.display(),
                first.line,
                first.name,
                path.join(" -> after -> ")
            );
        }
        Ok(())
    }

    /// The override patterns that apply to `stage` for `group`, in file order.
    fn matching_overrides<'a>(
        &'a self,
        stage: &'a str,
        group: Option<&'a str>,
    ) -> impl Iterator<Item = &'a Override> + 'a {
        self.overrides
            .iter()
            .filter(move |o| o.stage == stage && group.is_some_and(|g| o.matcher.is_match(g)))
    }

    /// Params of `stage` for `group` after overrides: each matching
    /// `[[override]]` (in file order) replaces the keys it sets.
    pub fn resolved_params(&self, stage: &str, group: Option<&str>) -> toml::Table {
        let Some(decl) = self.stage(stage) else {
            return toml::Table::new();
        };
        let mut params = decl.params.clone();
        if self.matching_overrides(stage, group).next().is_some() {
            let raw: RawConfig = toml::from_str(&self.source).expect("parsed at load time");
            for o in self.matching_overrides(stage, group) {
                for (k, v) in &raw.overrides[o.index].params {
                    params.insert(k.clone(), v.clone());
                }
            }
        }
        params
    }

    /// Deserialises the resolved params of `stage` for `group` into a stage's
    /// typed params (use `#[serde(deny_unknown_fields)]`). Errors name the
    /// stage, the key and the line in `pipeline.toml` (of the override if the
    /// bad value came from one).
    pub fn stage_params<T: DeserializeOwned>(
        &self,
        stage: &str,
        group: Option<&str>,
    ) -> anyhow::Result<T> {
        let doc = DeTable::parse(&self.source).map_err(|e| self.located(e.span(), e.message()))?;
        let root = doc.get_ref();
        let stage_table = root
            .get("stages")
            .and_then(|s| s.get_ref().as_table())
            .and_then(|s| s.get(stage))
            .ok_or_else(|| anyhow::anyhow!("{}: no stage named `{stage}`", self.path.display()))?;
        let (span, mut params) = match stage_table
            .get_ref()
            .as_table()
            .and_then(|t| t.get("params"))
        {
            Some(p) => (
                p.span(),
                p.get_ref().as_table().cloned().unwrap_or_default(),
            ),
            None => (stage_table.span(), DeTable::default()),
        };
        let overrides = root.get("override").and_then(|o| o.get_ref().as_array());
        for o in self.matching_overrides(stage, group) {
            let table = overrides
                .and_then(|a| a.get(o.index))
                .and_then(|t| t.get_ref().as_table())
                .and_then(|t| t.get("params"))
                .and_then(|p| p.get_ref().as_table());
            for (k, v) in table.into_iter().flatten() {
                params.remove(k.get_ref().as_ref());
                params.insert(k.clone(), v.clone());
            }
        }
        let value = Spanned::new(span, DeValue::Table(params));
        T::deserialize(toml::de::ValueDeserializer::from(value)).map_err(|e| {
            let ctx = match group {
                Some(g) => format!("stages.{stage}.params (for {g})"),
                None => format!("stages.{stage}.params"),
            };
            self.located(e.span(), &format!("{ctx}: {}", e.message()))
        })
    }

    /// Every `[[override]]` must match at least one of `groups` (the
    /// sequences found): a pattern that matches nothing is a typo or the
    /// wrong dataset, and silently ignoring it would run the wrong params.
    pub fn check_overrides_match(&self, groups: &[String]) -> anyhow::Result<()> {
        for o in &self.overrides {
            if !groups.iter().any(|g| o.matcher.is_match(g)) {
                let mut shown: Vec<&str> = groups.iter().take(4).map(String::as_str).collect();
                if groups.len() > 4 {
                    shown.push("...");
                }
                anyhow::bail!(
                    "{}:{}: override.match `{}` (stage `{}`) matches no sequence of the dataset {} \
                     (it has {}: {})",
                    self.path.display(),
                    o.line,
                    o.pattern,
                    o.stage,
                    self.dataset.display(),
                    groups.len(),
                    shown.join(", ")
                );
            }
        }
        Ok(())
    }

    /// The override patterns in the file (for `explain`).
    pub fn override_patterns(&self, stage: &str, group: Option<&str>) -> Vec<String> {
        self.matching_overrides(stage, group)
            .map(|o| o.pattern.clone())
            .collect()
    }

    /// An error at a byte span of the pipeline file: `file:line: msg` and the line.
    pub fn located(&self, span: Option<Range<usize>>, msg: &str) -> anyhow::Error {
        located(&self.path, &self.source, span, msg)
    }
}

fn line_of(source: &str, offset: usize) -> usize {
    source.as_bytes()[..offset.min(source.len())]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

fn located(path: &Path, source: &str, span: Option<Range<usize>>, msg: &str) -> anyhow::Error {
    let msg = msg.trim_end();
    match span {
        Some(span) => {
            let line = line_of(source, span.start);
            let text = source.lines().nth(line - 1).unwrap_or("");
            anyhow::anyhow!("{}:{line}: {msg}\n  {line} | {text}", path.display())
        }
        None => anyhow::anyhow!("{}: {msg}", path.display()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> anyhow::Result<PipelineConfig> {
        PipelineConfig::parse(
            Path::new("/p/pipeline.toml"),
            text.to_string(),
            &DirOverrides::default(),
        )
    }

    const BASE: &str = r#"
[pipeline]
dataset = "data"

[stages.a]
kind = "command"
threads = 2
[stages.a.params]
depth = 300
name = "x"

[stages.b]
kind = "command"
after = ["a"]

[[override]]
match = "dataset_2/*"
stage = "a"
params = { depth = 250 }
"#;

    #[derive(Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    struct AParams {
        depth: u32,
        name: String,
    }

    #[test]
    fn dirs_resolve_relative_to_the_file() {
        let c = parse(BASE).unwrap();
        assert_eq!(c.dataset, Path::new("/p/data"));
        assert_eq!(c.out, Path::new("/p/out"));
        assert_eq!(c.cache, Path::new("/p/cache"));
        assert_eq!(c.stage("a").unwrap().resources.threads, 2);
        assert_eq!(
            c.stages_in_order()
                .iter()
                .map(|s| s.name.as_str())
                .collect::<Vec<_>>(),
            ["a", "b"]
        );
    }

    #[test]
    fn upstream_of_follows_after_transitively() {
        let text = format!("{BASE}\n[stages.c]\nkind = \"command\"\nafter = [\"b\"]\n");
        let c = parse(&text).unwrap();
        let up = |s: &str| {
            c.upstream_of(c.stage(s).unwrap())
                .into_iter()
                .collect::<Vec<_>>()
        };
        assert_eq!(up("c"), ["a", "b"]);
        assert_eq!(up("b"), ["a"]);
        assert!(up("a").is_empty());
    }

    #[test]
    fn executor_time_and_memory_are_defaults_for_stages_that_declare_none() {
        let text = BASE.replace(
            "[stages.a]\nkind = \"command\"\nthreads = 2",
            "[executor]\nkind = \"slurm\"\nmem_mb = 4000\ntime_min = 30\n\n[stages.a]\nkind = \"command\"\nthreads = 2\nmem_mb = 500",
        );
        let c = parse(&text).unwrap();
        assert_eq!(c.executor.kind, ExecutorKind::Slurm);
        let a = c.stage("a").unwrap().resources;
        assert_eq!((a.mem_mb, a.time_min), (500, 30));
        let b = c.stage("b").unwrap().resources;
        assert_eq!((b.mem_mb, b.time_min, b.threads), (4000, 30, 1));
    }

    #[test]
    fn overrides_replace_keys_for_matching_groups() {
        let c = parse(BASE).unwrap();
        let p: AParams = c.stage_params("a", Some("dataset_2/keyframe_1")).unwrap();
        assert_eq!((p.depth, p.name.as_str()), (250, "x"));
        let p: AParams = c.stage_params("a", Some("dataset_1/keyframe_1")).unwrap();
        assert_eq!(p.depth, 300);
        assert_eq!(
            c.resolved_params("a", Some("dataset_2/keyframe_3"))["depth"].as_integer(),
            Some(250)
        );
        assert_eq!(
            c.resolved_params("a", None)["depth"].as_integer(),
            Some(300)
        );
    }

    #[test]
    fn typed_param_errors_name_stage_key_and_line() {
        let c = parse(&BASE.replace("name = \"x\"", "name = \"x\"\nnmae = 1")).unwrap();
        let e = c
            .stage_params::<AParams>("a", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("pipeline.toml:11:") && e.contains("nmae") && e.contains("stages.a.params"),
            "{e}"
        );
        let c = parse(&BASE.replace("depth = 250", "depth = \"deep\"")).unwrap();
        let e = c
            .stage_params::<AParams>("a", Some("dataset_2/keyframe_1"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(":19:") && e.contains("depth"), "{e}");
    }

    #[test]
    fn unknown_keys_and_wrong_types_name_key_and_line() {
        let e = parse(&BASE.replace("threads = 2", "threds = 2"))
            .unwrap_err()
            .to_string();
        assert!(e.contains(":7:") && e.contains("threds"), "{e}");
        let e = parse(&BASE.replace("threads = 2", "threads = \"two\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains(":7:") && e.contains("threads"), "{e}");
    }

    #[test]
    fn missing_stage_references_are_errors() {
        let e = parse(&BASE.replace("after = [\"a\"]", "after = [\"zz\"]"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(":14:") && e.contains("stages.b.after") && e.contains("zz"),
            "{e}"
        );
        let e = parse(&BASE.replace("stage = \"a\"", "stage = \"q\""))
            .unwrap_err()
            .to_string();
        assert!(e.contains(":18:") && e.contains("override.stage"), "{e}");
    }

    #[test]
    fn stage_cycles_are_reported_with_their_path() {
        let text = BASE.replace(
            "kind = \"command\"\nthreads = 2",
            "kind = \"command\"\nthreads = 2\nafter = [\"b\"]",
        );
        let e = parse(&text).unwrap_err().to_string();
        assert!(
            e.contains("cycle") && e.contains("a -> after -> b -> after -> a"),
            "{e}"
        );
    }
}
