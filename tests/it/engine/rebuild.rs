//! Incremental rebuild semantics through the CLI, on `command` stages: what
//! reruns after which change, and what `status` says about it.

use crate::support;

use crate::support::{CHAIN, Project, strs};

const SEQS: &[(u32, u32)] = &[(1, 1), (1, 2), (2, 1)];

#[test]
fn second_run_executes_nothing_and_touch_is_not_a_change() {
    let p = Project::new(CHAIN, SEQS);
    let first = p.run();
    assert_eq!(first.count("executed"), 7);
    assert_eq!(
        p.read("out/c/c.txt"),
        "SEQ 1 1\nT1\ns1\nSEQ 1 2\nT1\ns1\nSEQ 2 1\nT1\ns1\n"
    );

    let second = p.run();
    assert_eq!((second.count("executed"), second.count("cached")), (0, 7));

    // New mtime, same bytes: the stat cache re-hashes and finds no change.
    let src = p.path("data/dataset_1/keyframe_1/src.txt");
    let f = std::fs::File::options().append(true).open(&src).unwrap();
    f.set_modified(std::time::SystemTime::now() + std::time::Duration::from_secs(5))
        .unwrap();
    drop(f);
    assert_eq!(p.run().count("executed"), 0);
    assert!(p.ok(&["status"]).contains("7 of 7 tasks up to date"));
}

#[test]
fn changing_a_param_reruns_its_stage_and_changed_dependents_and_status_names_it() {
    let p = Project::new(CHAIN, SEQS);
    p.run();
    p.edit_pipeline("suffix = \"s1\"", "suffix = \"s2\"");
    let status = p.ok(&["status"]);
    assert!(
        status.contains("param b.args.suffix \"s1\" -> \"s2\""),
        "{status}"
    );
    assert!(
        !status.contains("a/dataset_1/keyframe_1"),
        "stage a is unaffected:\n{status}"
    );

    let dry = p.ok(&["run", "--dry-run"]);
    assert!(
        dry.contains("miss b/dataset_1/keyframe_1: param b.args.suffix"),
        "{dry}"
    );
    assert!(
        dry.contains("hit  a/dataset_1/keyframe_1: up to date"),
        "{dry}"
    );

    let r = p.run();
    assert_eq!(
        r.executed(),
        strs(&[
            "b/dataset_1/keyframe_1",
            "b/dataset_1/keyframe_2",
            "b/dataset_2/keyframe_1",
            "c"
        ])
    );
    assert!(
        r.reason("c")
            .contains("upstream task b/dataset_1/keyframe_1 produced different output"),
        "{}",
        r.reason("c")
    );
    assert!(p.read("out/c/c.txt").contains("s2"));
}

#[test]
fn a_per_sequence_override_reruns_only_the_matching_sequences() {
    let p = Project::new(CHAIN, SEQS);
    p.run();
    let text = p.read("pipeline.toml")
        + "\n[[override]]\nmatch = \"dataset_1/*\"\nstage = \"a\"\nparams = { args = { tag = \"t9\", unused = 1 } }\n";
    p.write("pipeline.toml", &text);
    let r = p.run();
    assert_eq!(
        r.executed(),
        strs(&[
            "a/dataset_1/keyframe_1",
            "a/dataset_1/keyframe_2",
            "b/dataset_1/keyframe_1",
            "b/dataset_1/keyframe_2",
            "c"
        ])
    );
    assert!(p.read("out/a/dataset_1/keyframe_2/a.txt").contains("t9"));
    assert!(p.read("out/a/dataset_2/keyframe_1/a.txt").contains("t1"));
}

#[test]
fn changing_one_sequence_input_reruns_only_its_chain() {
    let p = Project::new(CHAIN, SEQS);
    p.run();
    p.write("data/dataset_1/keyframe_2/src.txt", "changed\n");
    let status = p.ok(&["status"]);
    assert!(
        status.contains("input dataset_1/keyframe_2/src.txt content changed"),
        "{status}"
    );
    let r = p.run();
    assert_eq!(
        r.executed(),
        strs(&["a/dataset_1/keyframe_2", "b/dataset_1/keyframe_2", "c"])
    );
    assert_eq!(
        p.read("out/b/dataset_1/keyframe_2/b.txt"),
        "CHANGED\nT1\ns1\n"
    );
}

#[test]
fn adding_a_sequence_schedules_only_its_tasks() {
    let p = Project::new(CHAIN, SEQS);
    p.run();
    p.add_sequence(3, 1);
    let r = p.run();
    assert_eq!(
        r.executed(),
        strs(&["a/dataset_3/keyframe_1", "b/dataset_3/keyframe_1", "c"])
    );
    assert!(
        r.reason("c")
            .contains("upstream task b/dataset_3/keyframe_1 added"),
        "{}",
        r.reason("c")
    );
}

#[test]
fn early_cutoff_identical_output_leaves_downstream_cached() {
    let p = Project::new(CHAIN, SEQS);
    p.run();
    // `unused` is in a's key but not in its command: a reruns, same bytes.
    p.edit_pipeline("unused = 1", "unused = 2");
    let r = p.run();
    assert_eq!(
        r.executed(),
        strs(&[
            "a/dataset_1/keyframe_1",
            "a/dataset_1/keyframe_2",
            "a/dataset_2/keyframe_1"
        ])
    );
    assert_eq!(
        r.ids("cached"),
        strs(&[
            "b/dataset_1/keyframe_1",
            "b/dataset_1/keyframe_2",
            "b/dataset_2/keyframe_1",
            "c"
        ])
    );
}

#[test]
fn a_failure_stops_only_its_dependents_and_the_run_exits_non_zero() {
    let p = Project::new(
        &CHAIN.replace(
            "command = \"cat {input.src}",
            "command = \"test {sequence} != dataset_1/keyframe_2 || exit 1; cat {input.src}",
        ),
        SEQS,
    );
    let out = p.output(&["run", "--json"]);
    assert_eq!(out.status.code(), Some(1));
    let r = support::Run(serde_json::from_slice(&out.stdout).unwrap());
    assert_eq!(r.ids("failed"), strs(&["a/dataset_1/keyframe_2"]));
    assert_eq!(r.ids("skipped"), strs(&["b/dataset_1/keyframe_2", "c"]));
    assert_eq!(r.executed().len(), 4, "the other sequences went on");
    assert!(
        r.reason("b/dataset_1/keyframe_2")
            .contains("upstream task a/dataset_1/keyframe_2 failed")
    );
    assert!(
        r.reason("a/dataset_1/keyframe_2")
            .contains("exited with status 1"),
        "{}",
        r.reason("a/dataset_1/keyframe_2")
    );
    assert_eq!(r.0["tasks"][0]["sequence"], "dataset_1/keyframe_1");
}

#[test]
fn a_two_thread_task_never_runs_beside_another_on_two_cores() {
    let pipeline = r#"
[pipeline]
dataset = "data"
[stages.t]
kind = "command"
threads = 2
[stages.t.params]
command = "date +%s%N > {out}/start; sleep 0.3; date +%s%N > {out}/end"
"#;
    let p = Project::new(pipeline, &[(1, 1), (1, 2), (1, 3)]);
    p.ok(&["run", "-j", "2"]);
    let mut spans: Vec<(u128, u128)> = (1..=3)
        .map(|k| {
            let read = |f: &str| {
                p.read(&format!("out/t/dataset_1/keyframe_{k}/{f}"))
                    .trim()
                    .parse::<u128>()
                    .unwrap()
            };
            (read("start"), read("end"))
        })
        .collect();
    spans.sort();
    for w in spans.windows(2) {
        assert!(w[0].1 <= w[1].0, "tasks overlapped: {spans:?}");
    }
}

/// Every file and directory under `root`: path -> (inode, mtime in ns, size).
fn tree_state(root: &std::path::Path) -> std::collections::BTreeMap<String, (u64, i128, u64)> {
    use std::os::unix::fs::MetadataExt;
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let e = e.unwrap();
            let m = std::fs::symlink_metadata(e.path()).unwrap();
            let rel = e.path().strip_prefix(root).unwrap().display().to_string();
            // The lock is taken by every run, by design.
            if rel.ends_with("lock") {
                continue;
            }
            let mut mtime = m.mtime() as i128 * 1_000_000_000 + m.mtime_nsec() as i128;
            // The run lock is created and removed in out/.scaredc, the
            // run's registration in cache/runs: their directories' mtimes
            // move; every file in them must not.
            if rel == ".scaredc" || rel == "runs" {
                mtime = 0;
            }
            out.insert(rel, (m.ino(), mtime, m.len()));
            if m.is_dir() {
                stack.push(e.path());
            }
        }
    }
    out
}

/// Regression: every `run`, a no-op included, rewrote the release-root
/// files (`ro-crate-metadata.json`, its preview, `SHA256SUMS`,
/// `pipeline.toml`). A no-op now leaves every file under `out/` and
/// `cache/` as it was, by inode and mtime.
#[test]
fn a_no_op_run_rewrites_no_crate_and_touches_nothing() {
    let p = Project::new(CHAIN, SEQS);
    p.run();
    let crate_file = p.path("out/ro-crate-metadata.json");
    assert!(crate_file.is_file());
    let (out_before, cache_before) = (tree_state(&p.path("out")), tree_state(&p.path("cache")));
    let second = p.run();
    assert_eq!(second.count("executed"), 0);
    let changed = |a: &std::collections::BTreeMap<String, (u64, i128, u64)>,
                   b: &std::collections::BTreeMap<String, (u64, i128, u64)>| {
        let mut c: Vec<String> = a
            .iter()
            .filter(|(k, v)| b.get(*k) != Some(v))
            .map(|(k, _)| k.clone())
            .collect();
        c.extend(b.keys().filter(|k| !a.contains_key(*k)).cloned());
        c
    };
    assert_eq!(
        changed(&out_before, &tree_state(&p.path("out"))),
        Vec::<String>::new()
    );
    assert_eq!(
        changed(&cache_before, &tree_state(&p.path("cache"))),
        Vec::<String>::new()
    );
    // A change rewrites them, and a removed crate is written again.
    p.edit_pipeline("suffix = \"s1\"", "suffix = \"s2\"");
    p.run();
    assert_ne!(
        tree_state(&p.path("out"))["ro-crate-metadata.json"],
        out_before["ro-crate-metadata.json"]
    );
    std::fs::remove_file(&crate_file).unwrap();
    p.run();
    assert!(crate_file.is_file(), "a removed crate is written again");
}

/// Roots are decided in parallel batches of 32 ahead of their visits
/// (`scheduler::ROOT_BATCH`): with 45 sequences the last ones are in the
/// second batch. A no-op stays a no-op; a changed input of a second-batch
/// sequence reruns its chain only; a removed output of another is restored
/// from the cache without running it.
#[test]
fn roots_past_the_first_decision_batch_get_their_own_decisions() {
    let seqs: Vec<(u32, u32)> = (1..=9).flat_map(|d| (1..=5).map(move |k| (d, k))).collect();
    let p = Project::new(CHAIN, &seqs);
    assert_eq!(p.run().count("executed"), 2 * 45 + 1);
    assert_eq!(p.run().count("executed"), 0);

    std::fs::write(
        p.path("data/dataset_9/keyframe_4/src.txt"),
        "seq 9 4 changed\n",
    )
    .unwrap();
    std::fs::remove_file(p.path("out/a/dataset_8/keyframe_5/a.txt")).unwrap();
    let r = p.run();
    assert_eq!(
        r.executed(),
        strs(&["a/dataset_9/keyframe_4", "b/dataset_9/keyframe_4", "c"])
    );
    assert_eq!(
        p.read("out/a/dataset_8/keyframe_5/a.txt"),
        "seq 8 5\nt1\n",
        "restored from the cache"
    );
    assert!(p.read("out/c/c.txt").contains("SEQ 9 4 CHANGED"));
    assert_eq!(p.run().count("executed"), 0);
}
