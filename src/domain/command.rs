//! The `command` stage's user commands (training a monocular depth network
//! on the split, converting formats, ...): the dataset files an input glob
//! names, which placeholders a command may use, and their values when it
//! runs. Generic (no SCARED, no cache): the stage hands in the task's
//! resolved paths; expansion and quoting are [`crate::domain::core::template`]'s.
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
//! space-separated, sorted; upstream logs left out), `{args.NAME}`,
//! `{sequence}`, `{seqdir}`, `{dataset}`, `{out_root}`, `{threads}`,
//! `{incomplete}` (aggregate tasks: the ids of upstream tasks that failed,
//! were skipped or refused, which `{upstream.STAGE}` leaves out); `{{` and
//! `}}` are literal braces. Its output is logged to `logs/STAGE/SEQUENCE.log`
//! in the out tree.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::domain::core::template::{expand, shell_quote_all};
use crate::util::shell_quote;

/// The placeholders without a `.NAME` part.
const PLAIN: [&str; 7] = [
    "out",
    "sequence",
    "seqdir",
    "dataset",
    "out_root",
    "threads",
    "incomplete",
];

/// A planned user command: its template and what its placeholders may name.
#[derive(Clone, Debug)]
pub struct UserCommand {
    pub command: String,
    /// The stage's name and the task's sequence dir (`None`: once per pipeline).
    pub stage: String,
    pub group: Option<String>,
    /// Input name -> dataset-relative files.
    pub inputs: BTreeMap<String, Vec<String>>,
    /// The upstream stages `{upstream.STAGE}` may name.
    pub upstream: BTreeSet<String>,
    pub args: BTreeMap<String, toml::Value>,
    /// Files the command must create in `{out}`.
    pub outputs: Vec<String>,
}

/// What a command's placeholders take from its running task.
pub struct RunEnv<'a> {
    pub dataset: &'a Path,
    pub out_root: &'a Path,
    pub threads: usize,
    /// Ids of the upstream tasks that failed, were skipped or refused.
    pub incomplete: Vec<&'a str>,
    /// A declared dataset-relative input as an absolute path.
    pub input: &'a dyn Fn(&str) -> anyhow::Result<PathBuf>,
    /// The files of an upstream stage's complete tasks, logs left out.
    pub upstream: &'a dyn Fn(&str) -> anyhow::Result<Vec<PathBuf>>,
}

impl UserCommand {
    /// The task's output dir, relative to the staging dir.
    pub fn out_rel(&self) -> String {
        match &self.group {
            Some(g) => format!("{}/{g}", self.stage),
            None => self.stage.clone(),
        }
    }

    /// Every input's files, sorted, once each: the task's declared inputs.
    pub fn input_files(&self) -> Vec<String> {
        let mut files: Vec<String> = self.inputs.values().flatten().cloned().collect();
        files.sort();
        files.dedup();
        files
    }

    /// Fails on a placeholder the command cannot fill (or a stray brace), so
    /// that it is a plan-time error, not a run-time surprise.
    pub fn check(&self) -> anyhow::Result<()> {
        expand(&self.command, |name| {
            let known = match name.split_once('.') {
                Some(("input", n)) => self.inputs.contains_key(n),
                Some(("upstream", s)) => self.upstream.contains(s),
                Some(("args", a)) => self.args.contains_key(a),
                Some(_) => false,
                None => PLAIN.contains(&name),
            };
            if !known {
                anyhow::bail!("unknown placeholder {{{name}}}");
            }
            Ok(String::new())
        })
        .map(drop)
    }

    /// The shell script: the command with its placeholders filled from `env`.
    pub fn script(&self, env: &RunEnv) -> anyhow::Result<String> {
        expand(&self.command, |name| self.value(env, name))
    }

    fn value(&self, env: &RunEnv, name: &str) -> anyhow::Result<String> {
        let quoted =
            |paths: Vec<PathBuf>| shell_quote_all(paths.iter().map(|p| p.to_string_lossy()));
        Ok(match name.split_once('.') {
            Some(("input", n)) => quoted(
                self.inputs[n]
                    .iter()
                    .map(|r| (env.input)(r))
                    .collect::<anyhow::Result<_>>()?,
            ),
            Some(("upstream", s)) => quoted((env.upstream)(s)?),
            Some(("args", a)) => match &self.args[a] {
                toml::Value::String(s) => s.clone(),
                v => v.to_string(),
            },
            _ => match name {
                "out" => self.out_rel(),
                "sequence" => self.group.clone().unwrap_or_default(),
                "seqdir" => shell_quote(
                    &env.dataset
                        .join(self.group.as_deref().unwrap_or(""))
                        .to_string_lossy(),
                ),
                "dataset" => shell_quote(&env.dataset.to_string_lossy()),
                "out_root" => shell_quote(&env.out_root.to_string_lossy()),
                "threads" => env.threads.to_string(),
                "incomplete" => shell_quote_all(&env.incomplete),
                _ => anyhow::bail!("unknown placeholder {{{name}}}"),
            },
        })
    }

    /// Fails naming the first declared output the command did not create
    /// in `out` (its `{out}` dir).
    pub fn check_outputs(&self, out: &Path) -> anyhow::Result<()> {
        for f in &self.outputs {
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

/// Each named input glob's files below `root/base` (see [`glob_files`]);
/// a glob matching nothing is an error naming it (`key` is where the globs
/// were declared, `stages.NAME.params.inputs`).
pub fn glob_inputs(
    root: &Path,
    base: &str,
    globs: &BTreeMap<String, String>,
    key: &str,
) -> anyhow::Result<BTreeMap<String, Vec<String>>> {
    let mut inputs = BTreeMap::new();
    for (name, pattern) in globs {
        let found = glob_files(root, base, pattern).with_context(|| format!("{key}.{name}"))?;
        if found.is_empty() {
            let at = if base.is_empty() {
                "the dataset root".to_string()
            } else {
                base.to_string()
            };
            anyhow::bail!("{key}.{name}: `{pattern}` matches no file in {at}");
        }
        inputs.insert(name.clone(), found);
    }
    Ok(inputs)
}

/// Files below `root/base` matching `pattern` (relative to `root/base`), as
/// `/`-separated paths relative to `root`, sorted.
pub fn glob_files(root: &Path, base: &str, pattern: &str) -> anyhow::Result<Vec<String>> {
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

    #[test]
    fn glob_inputs_names_a_glob_that_matches_nothing() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("s")).unwrap();
        std::fs::write(dir.path().join("s/a.png"), b"").unwrap();
        let globs = |p: &str| BTreeMap::from([("left".to_string(), p.to_string())]);
        let found = glob_inputs(dir.path(), "s", &globs("*.png"), "k").unwrap();
        assert_eq!(found["left"], ["s/a.png"]);
        let err = glob_inputs(dir.path(), "", &globs("*.tiff"), "stages.c.params.inputs");
        assert_eq!(
            format!("{:#}", err.unwrap_err()),
            "stages.c.params.inputs.left: `*.tiff` matches no file in the dataset root"
        );
    }

    fn command(template: &str) -> UserCommand {
        UserCommand {
            command: template.to_string(),
            stage: "train".to_string(),
            group: Some("dataset_1/keyframe_2".to_string()),
            inputs: BTreeMap::from([("left".to_string(), vec!["a b.png".to_string()])]),
            upstream: BTreeSet::from(["frames".to_string()]),
            args: BTreeMap::from([
                ("name".to_string(), toml::Value::String("x y".to_string())),
                ("epochs".to_string(), toml::Value::Integer(3)),
            ]),
            outputs: vec!["done.txt".to_string()],
        }
    }

    #[test]
    fn check_rejects_unknown_placeholders_at_plan_time() {
        assert!(
            command("{out} {input.left} {upstream.frames} {args.epochs} {incomplete}")
                .check()
                .is_ok()
        );
        for bad in [
            "{input.right}",
            "{upstream.colmap}",
            "{args.lr}",
            "{gpu}",
            "{x.y}",
        ] {
            let err = command(bad).check().unwrap_err().to_string();
            assert_eq!(err, format!("unknown placeholder {bad}"));
        }
    }

    #[test]
    fn script_fills_placeholders_quoted() {
        let env = RunEnv {
            dataset: Path::new("/d"),
            out_root: Path::new("/o u t"),
            threads: 4,
            incomplete: vec!["colmap/dataset_1/keyframe_1"],
            input: &|r| Ok(Path::new("/d").join(r)),
            upstream: &|s| Ok(vec![PathBuf::from(format!("/o/{s}/x.png"))]),
        };
        let script = command(
            "{out} {sequence} {seqdir} {input.left} {upstream.frames} {args.name} {args.epochs} \
             {dataset} {out_root} {threads} {incomplete} {{}}",
        )
        .script(&env)
        .unwrap();
        assert_eq!(
            script,
            "train/dataset_1/keyframe_2 dataset_1/keyframe_2 /d/dataset_1/keyframe_2 '/d/a b.png' \
             /o/frames/x.png x y 3 /d '/o u t' 4 colmap/dataset_1/keyframe_1 {}"
        );
    }

    #[test]
    fn check_outputs_names_the_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        let err = command("")
            .check_outputs(dir.path())
            .unwrap_err()
            .to_string();
        assert_eq!(
            err,
            "the command did not create its declared output train/dataset_1/keyframe_2/done.txt"
        );
        std::fs::write(dir.path().join("done.txt"), b"").unwrap();
        assert!(command("").check_outputs(dir.path()).is_ok());
    }
}
