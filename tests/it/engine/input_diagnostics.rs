//! What a new user sees when the input is not what the pipeline expects:
//! errors that name the root, the override and its line, logs that exist,
//! and a `status` that says a task failed and why.

use crate::support::{CHAIN, Project};
use serde_json::Value;

fn stderr(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn dataset_one_level_too_high_is_an_error_naming_the_level_below() {
    let p = Project::new(CHAIN, &[(1, 1), (1, 2)]);
    let root = p.dir.path().display().to_string();
    let out = p.output(&["run", "--dataset", &root]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains(&format!("no sequence found under the dataset root {root}")),
        "{err}"
    );
    assert!(err.contains("dataset_N/keyframe_M/"), "{err}");
    assert!(
        err.contains(&format!("sequences exist one level down, in {root}/data")),
        "{err}"
    );
    // Nothing was planned, so nothing ran and nothing was written.
    assert!(!p.path("out").exists());
}

#[test]
fn empty_dataset_is_an_error_not_an_empty_release() {
    let p = Project::new(CHAIN, &[]);
    std::fs::create_dir_all(p.path("data")).unwrap();
    let out = p.output(&["run"]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("no sequence found under the dataset root"),
        "{err}"
    );
    assert!(!err.contains("one level down"), "{err}");
}

#[test]
fn override_matching_no_sequence_is_an_error_with_its_line() {
    let pipeline = format!(
        "{CHAIN}\n[[override]]\nmatch = \"dataset_9/*\"\nstage = \"a\"\nparams = {{ args = {{ tag = \"t9\", unused = 1 }} }}\n"
    );
    let p = Project::new(&pipeline, &[(1, 1)]);
    let out = p.output(&["run"]);
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    let line = pipeline
        .lines()
        .position(|l| l.starts_with("match = \"dataset_9/*\""))
        .unwrap()
        + 1;
    assert!(
        err.contains(&format!(
            "pipeline.toml:{line}: override.match `dataset_9/*`"
        )),
        "{err}"
    );
    assert!(err.contains("matches no sequence"), "{err}");
    assert!(err.contains("dataset_1/keyframe_1"), "{err}");
}

/// `a` fails for sequence 2 (its src.txt says so), the rest succeeds.
const FAILING: &str = r#"
[pipeline]
dataset = "data"

[stages.a]
kind = "command"
[stages.a.params]
inputs = { src = "src.txt" }
command = "cat {input.src}; if grep -q bad {input.src}; then echo 'no good input here'; exit 3; fi; cp {input.src} {out}/a.txt"

[stages.b]
kind = "command"
after = ["a"]
[stages.b.params]
command = "cat {upstream.a} > {out}/b.txt"

[stages.all]
kind = "command"
after = ["b"]
[stages.all.params]
per = "once"
aggregate = true
command = "cat {upstream.b} > {out}/all.txt; echo {incomplete} > {out}/incomplete.txt"
"#;

fn status_json(p: &Project) -> Value {
    serde_json::from_str(&p.ok(&["status", "--json"])).unwrap()
}

fn task<'a>(status: &'a Value, id: &str) -> &'a Value {
    status["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["id"] == id)
        .unwrap_or_else(|| panic!("no task {id}"))
}

#[test]
fn a_failed_task_names_a_log_that_exists_and_status_says_failed() {
    let p = Project::new(FAILING, &[(1, 1), (1, 2)]);
    p.write("data/dataset_1/keyframe_2/src.txt", "bad\n");
    let out = p.output(&["run", "--json"]);
    assert_eq!(out.status.code(), Some(1));
    let run: Value = serde_json::from_slice(&out.stdout).unwrap();
    let failed = run["tasks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["status"] == "failed")
        .unwrap();
    assert_eq!(failed["id"], "a/dataset_1/keyframe_2");
    let reason = failed["reason"].as_str().unwrap();
    assert!(reason.contains("exited with status 3"), "{reason}");
    // The log the message names is where the message says.
    let log = reason
        .split("(log ")
        .nth(1)
        .and_then(|r| r.split(')').next())
        .unwrap_or_else(|| panic!("no log path in {reason}"));
    assert!(log.starts_with('/'), "{log}");
    let text = std::fs::read_to_string(log).unwrap_or_else(|e| panic!("{log}: {e}"));
    assert!(text.contains("no good input here"), "{text}");

    // The aggregate ran with the good sequence and was told of the bad one.
    assert_eq!(p.read("out/all/all.txt"), "seq 1 1\n");
    assert_eq!(p.read("out/all/incomplete.txt"), "b/dataset_1/keyframe_2\n");

    let st = status_json(&p);
    let a = task(&st, "a/dataset_1/keyframe_2");
    assert_eq!(a["state"], "failed", "{a}");
    let reasons = a["reasons"].to_string();
    assert!(reasons.contains("exited with status 3"), "{reasons}");
    assert!(reasons.contains("files of the failed attempt"), "{reasons}");
    let b = task(&st, "b/dataset_1/keyframe_2");
    assert_eq!(b["state"], "skipped", "{b}");
    assert!(
        b["reasons"][0]
            .as_str()
            .unwrap()
            .starts_with("upstream task a/dataset_1/keyframe_2 failed"),
        "{b}"
    );
    assert_eq!(task(&st, "a/dataset_1/keyframe_1")["state"], "fresh");

    // Fixing the input reruns the failed chain and the aggregate, which now
    // covers both sequences; the failure markers are gone.
    p.write("data/dataset_1/keyframe_2/src.txt", "seq 1 2\n");
    let run = p.run();
    assert_eq!(
        run.executed(),
        ["a/dataset_1/keyframe_2", "all", "b/dataset_1/keyframe_2"]
    );
    assert_eq!(p.read("out/all/all.txt"), "seq 1 1\nseq 1 2\n");
    assert_eq!(p.read("out/all/incomplete.txt"), "\n");
    let st = status_json(&p);
    assert_eq!(st["stale"], 0, "{st:#}");
}
