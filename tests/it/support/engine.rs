//! The engine's harness: a temp project dir with a `pipeline.toml` and a
//! dataset, the real `scaredc` binary run in it, and its `run --json`
//! summary. Knows nothing of SCARED: the SCARED pipeline and the synthetic
//! datasets are `support::scared`'s.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

pub struct Project {
    pub dir: tempfile::TempDir,
}

/// A three-stage chain over every sequence: `a` (per sequence, reads
/// `src.txt`), `b` (per sequence, after `a`), `c` (once, after `b`).
pub const CHAIN: &str = r#"
[pipeline]
dataset = "data"

[stages.a]
kind = "command"
[stages.a.params]
inputs = { src = "src.txt" }
args = { tag = "t1", unused = 1 }
command = "cat {input.src} > {out}/a.txt; echo {args.tag} >> {out}/a.txt"
outputs = ["a.txt"]

[stages.b]
kind = "command"
after = ["a"]
[stages.b.params]
args = { suffix = "s1" }
command = "tr a-z A-Z < {upstream.a} > {out}/b.txt; echo {args.suffix} >> {out}/b.txt"

[stages.c]
kind = "command"
after = ["b"]
[stages.c.params]
per = "once"
command = "cat {upstream.b} > {out}/c.txt"
"#;

impl Project {
    /// A project with `pipeline` and the sequences `dataset_D/keyframe_K`
    /// each holding `src.txt` = "seq D K".
    pub fn new(pipeline: &str, sequences: &[(u32, u32)]) -> Self {
        let p = Project {
            dir: tempfile::tempdir().expect("temp dir"),
        };
        p.write("pipeline.toml", pipeline);
        for &(d, k) in sequences {
            p.add_sequence(d, k);
        }
        p
    }

    pub fn add_sequence(&self, d: u32, k: u32) {
        self.write(
            &format!("data/dataset_{d}/keyframe_{k}/src.txt"),
            &format!("seq {d} {k}\n"),
        );
    }

    pub fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    pub fn write(&self, rel: &str, content: &str) {
        let p = self.path(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        // Replace rather than write through: out-tree files are read-only hardlinks.
        let _ = std::fs::remove_file(&p);
        std::fs::write(&p, content).unwrap();
    }

    pub fn read(&self, rel: &str) -> String {
        std::fs::read_to_string(self.path(rel)).unwrap_or_else(|e| panic!("cannot read {rel}: {e}"))
    }

    /// Edits `pipeline.toml` by a plain text replacement (which must apply).
    pub fn edit_pipeline(&self, from: &str, to: &str) {
        let text = self.read("pipeline.toml");
        assert!(text.contains(from), "pipeline.toml has no `{from}`");
        self.write("pipeline.toml", &text.replacen(from, to, 1));
    }

    /// Where output `rel` of `task` (as materialised in `out/`) is stored:
    /// the out-tree file, or for a cache-only output (a compact release's
    /// scene points and `original/`) its object in `cache/`, which is what
    /// downstream tasks read.
    pub fn task_output(&self, task: &str, rel: &str) -> PathBuf {
        use scaredc::engine::{cache::Cache, outtree::OutTree, task::TaskId};
        let key = OutTree::new(&self.path("out"))
            .state(&TaskId(task.to_string()))
            .unwrap_or_else(|| panic!("{task} has no result in out/"));
        let cache = Cache::open(&self.path("cache")).unwrap();
        let record = cache.read_action(&key).unwrap().expect("its record");
        let file = record
            .manifest
            .get(rel)
            .unwrap_or_else(|| panic!("{task} has no output {rel}"));
        if file.cache_only {
            cache.object_path(&file.hash)
        } else {
            self.path(&format!("out/{rel}"))
        }
    }

    pub fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_scaredc"));
        c.args(args)
            .current_dir(self.dir.path())
            .env_remove("RUST_LOG");
        c
    }

    pub fn output(&self, args: &[&str]) -> Output {
        self.cmd(args).output().expect("scaredc runs")
    }

    /// Runs and asserts exit status 0; returns stdout.
    pub fn ok(&self, args: &[&str]) -> String {
        let out = self.output(args);
        assert!(
            out.status.success(),
            "scaredc {args:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8(out.stdout).unwrap()
    }

    /// `run --json` (asserting success) as parsed JSON.
    pub fn run(&self) -> Run {
        Run(
            serde_json::from_str(&self.ok(&["run", "--json", "-j", "2"]))
                .expect("run --json prints JSON"),
        )
    }
}

/// A parsed `run --json` summary.
pub struct Run(pub Value);

impl Run {
    /// Ids of the tasks with this status, sorted.
    pub fn ids(&self, status: &str) -> Vec<String> {
        let mut ids: Vec<String> = self.0["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|t| t["status"] == status)
            .map(|t| t["id"].as_str().unwrap().to_string())
            .collect();
        ids.sort();
        ids
    }

    pub fn executed(&self) -> Vec<String> {
        self.ids("executed")
    }

    pub fn count(&self, key: &str) -> u64 {
        self.0[key].as_u64().unwrap()
    }

    pub fn reason(&self, id: &str) -> String {
        let t = self.0["tasks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|t| t["id"] == id)
            .unwrap_or_else(|| panic!("no task {id}"));
        t["reason"].as_str().unwrap().to_string()
    }
}

/// blake3 of a file, hex.
pub fn hash_of(path: &Path) -> String {
    blake3::hash(&std::fs::read(path).unwrap())
        .to_hex()
        .to_string()
}

pub fn strs(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}
