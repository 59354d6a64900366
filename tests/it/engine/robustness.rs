//! Crash safety, locking, cache integrity, provenance and config errors,
//! through the CLI on `command` stages.

use crate::support;

use std::os::unix::process::CommandExt;

use crate::support::{CHAIN, Project, hash_of, wait_for};

/// One slow task per sequence (each ~0.4 s) on one core.
const SLOW: &str = r#"
[pipeline]
dataset = "data"
[stages.slow]
kind = "command"
[stages.slow.params]
inputs = { src = "src.txt" }
command = "sleep 0.4; cat {input.src} > {out}/x.txt"
"#;

const SLOW_SEQS: &[(u32, u32)] = &[(1, 1), (1, 2), (1, 3), (1, 4), (1, 5), (1, 6)];

fn count_files(dir: &std::path::Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| d.count())
}

fn kill_group(child: &mut std::process::Child) {
    // SAFETY: signalling the child's own process group.
    unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
    child.wait().unwrap();
}

#[test]
fn kill_dash_nine_mid_run_then_rerun_redoes_only_unfinished_tasks() {
    let p = Project::new(SLOW, SLOW_SEQS);
    let mut child = p
        .cmd(&["run", "-j", "1"])
        .process_group(0)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let states = p.path("out/.scaredc/tasks");
    wait_for("two finished tasks", || count_files(&states) >= 2);
    kill_group(&mut child);

    // Whatever has an action record is complete; the rest must rerun.
    let actions: usize = std::fs::read_dir(p.path("cache/actions"))
        .unwrap()
        .map(|s| count_files(&s.unwrap().path()))
        .sum();
    assert!(
        actions >= 2 && actions < SLOW_SEQS.len(),
        "kill landed mid-run ({actions} records)"
    );
    assert!(
        p.path("out/.scaredc/lock").exists() && count_files(&p.path("cache/runs")) == 1,
        "the killed run left its locks behind"
    );

    let r = p.run();
    assert_eq!(
        r.count("executed") as usize,
        SLOW_SEQS.len() - actions,
        "{:?}",
        r.0
    );
    assert_eq!(r.count("cached") as usize, actions);
    for &(d, k) in SLOW_SEQS {
        assert_eq!(
            p.read(&format!("out/slow/dataset_{d}/keyframe_{k}/x.txt")),
            format!("seq {d} {k}\n")
        );
    }
    let leftovers: Vec<_> = walk(&p.path("out"))
        .into_iter()
        .filter(|f| f.contains("scaredc-tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    assert_eq!(p.run().count("executed"), 0);
}

fn walk(dir: &std::path::Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            out.extend(walk(&e.path()));
        } else {
            out.push(e.path().to_string_lossy().into_owned());
        }
    }
    out
}

#[test]
fn a_second_concurrent_run_is_refused_and_a_stale_lock_is_broken() {
    let p = Project::new(SLOW, &SLOW_SEQS[..3]);
    let mut child = p
        .cmd(&["run", "-j", "1"])
        .process_group(0)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    wait_for("the lock", || p.path("out/.scaredc/lock").exists());
    let second = p.output(&["run"]);
    assert_eq!(second.status.code(), Some(2));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("another scaredc run") && err.contains(&child.id().to_string()),
        "{err}"
    );

    kill_group(&mut child);
    assert!(p.path("out/.scaredc/lock").exists());
    let r = p.run();
    assert_eq!(r.count("failed"), 0);
    assert!(
        !p.path("out/.scaredc/lock").exists() && count_files(&p.path("cache/runs")) == 0,
        "the locks are released at the end of a run"
    );
}

#[test]
fn a_corrupt_cache_object_is_reported_by_verify_and_never_served() {
    let p = Project::new(CHAIN, &[(1, 1), (2, 1)]);
    p.run();
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));

    let object = corrupt_object_of(&p, "out/a/dataset_1/keyframe_1/a.txt");

    let v = p.output(&["verify"]);
    assert_eq!(v.status.code(), Some(1));
    let text = String::from_utf8_lossy(&v.stdout);
    assert!(
        text.contains(&format!("corrupt {}", object.display())) && text.contains("1 corrupt"),
        "{text}"
    );

    // The out tree lost its copy too (a hardlink); the damaged object must
    // not be linked back: the task reruns.
    p.ok(&["clean"]);
    let r = p.run();
    assert_eq!(r.executed(), support::strs(&["a/dataset_1/keyframe_1"]));
    assert!(
        r.reason("a/dataset_1/keyframe_1").contains("corrupt"),
        "{}",
        r.reason("a/dataset_1/keyframe_1")
    );
    assert_eq!(p.read("out/a/dataset_1/keyframe_1/a.txt"), "seq 1 1\nt1\n");
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));

    // Without a clean: the out-tree hardlink changed with the object.
    corrupt_object_of(&p, "out/a/dataset_2/keyframe_1/a.txt");
    let r = p.run();
    assert_eq!(r.executed(), support::strs(&["a/dataset_2/keyframe_1"]));
    assert_eq!(p.read("out/a/dataset_2/keyframe_1/a.txt"), "seq 2 1\nt1\n");
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
}

/// Overwrites the cache object behind an out-tree file; returns its path.
fn corrupt_object_of(p: &Project, out_rel: &str) -> std::path::PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let h = hash_of(&p.path(out_rel));
    let object = p.path(&format!("cache/objects/{}/{}", &h[..2], &h[2..]));
    std::fs::set_permissions(&object, std::fs::Permissions::from_mode(0o644)).unwrap();
    std::fs::write(&object, "garbage\n").unwrap();
    object
}

#[test]
fn provenance_lists_the_right_input_hashes_also_after_a_cache_hit() {
    let p = Project::new(CHAIN, &[(1, 1), (2, 1)]);
    p.run();
    let src_hash = hash_of(&p.path("data/dataset_2/keyframe_1/src.txt"));
    let a_hash = hash_of(&p.path("out/a/dataset_2/keyframe_1/a.txt"));
    let check = |json: &str| {
        let v: serde_json::Value = serde_json::from_str(json).unwrap();
        let recs = v["records"].as_array().unwrap();
        let b = &recs[0];
        assert_eq!(b["path"], "b/dataset_2/keyframe_1/b.txt");
        assert_eq!(b["task"], "b/dataset_2/keyframe_1");
        assert_eq!(b["upstream"][0]["path"], "a/dataset_2/keyframe_1/a.txt");
        assert_eq!(b["upstream"][0]["blake3"], a_hash.as_str());
        assert_eq!(
            b["upstream"].as_array().unwrap().len(),
            1,
            "logs are not provenance"
        );
        assert!(
            b["commands"][0]["argv"][2]
                .as_str()
                .unwrap()
                .contains("tr a-z A-Z")
        );
        let a = recs
            .iter()
            .find(|r| r["task"] == "a/dataset_2/keyframe_1")
            .unwrap();
        assert_eq!(
            a["inputs"]["dataset_2/keyframe_1/src.txt"],
            src_hash.as_str()
        );
        assert_eq!(a["exit_status"], 0);
        assert_eq!(a["params"]["args"]["tag"], "t1");
        assert!(!a["git_commit"].as_str().unwrap().is_empty());
        v
    };
    let first = check(&p.ok(&["provenance", "out/b/dataset_2/keyframe_1/b.txt", "--json"]));

    p.ok(&["clean"]);
    let r = p.run();
    assert_eq!(r.count("executed"), 0);
    let again = check(&p.ok(&["provenance", "b/dataset_2/keyframe_1/b.txt", "--json"]));
    assert_eq!(
        first, again,
        "a cache hit answers with the recorded provenance"
    );

    let tree = p.ok(&["provenance", "out/c/c.txt"]);
    assert!(
        tree.contains("dataset dataset_1/keyframe_1/src.txt") && tree.contains(&src_hash[..12]),
        "{tree}"
    );
    let prov: serde_json::Value =
        serde_json::from_str(&p.ok(&["provenance", "out/c/c.txt", "--format", "prov-json"]))
            .unwrap();
    for k in [
        "entity",
        "activity",
        "used",
        "wasGeneratedBy",
        "wasDerivedFrom",
    ] {
        assert!(
            prov[k].as_object().is_some_and(|o| !o.is_empty()),
            "prov-json lacks {k}"
        );
    }
    assert_eq!(
        prov["entity"]["data:dataset_2/keyframe_1/src.txt"]["scaredc:blake3"],
        src_hash.as_str()
    );
}

fn config_error(pipeline: &str) -> String {
    let p = Project::new(pipeline, &[(1, 1)]);
    let out = p.output(&["status"]);
    assert_eq!(out.status.code(), Some(2), "a bad pipeline is an error");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn a_cyclic_or_malformed_pipeline_gives_an_error_naming_the_key() {
    let e = config_error(&CHAIN.replace(
        "[stages.a]\nkind = \"command\"",
        "[stages.a]\nkind = \"command\"\nafter = [\"c\"]",
    ));
    assert!(
        e.contains("cycle") && e.contains("a -> after -> c -> after -> b -> after -> a"),
        "{e}"
    );

    let e = config_error(&CHAIN.replace("outputs = [\"a.txt\"]", "outptus = [\"a.txt\"]"));
    assert!(
        e.contains("pipeline.toml:11:") && e.contains("outptus") && e.contains("stages.a.params"),
        "{e}"
    );

    let e = config_error(&CHAIN.replace("after = [\"a\"]", "after = [\"nope\"]"));
    assert!(
        e.contains("pipeline.toml:15:") && e.contains("stages.b.after") && e.contains("nope"),
        "{e}"
    );

    let e = config_error(&CHAIN.replace(
        "[stages.b]\nkind = \"command\"",
        "[stages.b]\nkind = \"command\"\nthreads = \"two\"",
    ));
    assert!(
        e.contains("pipeline.toml:15:") && e.contains("threads"),
        "{e}"
    );

    let e = config_error(&CHAIN.replace("kind = \"command\"", "kind = \"colmapp\""));
    assert!(e.contains("stages.a.kind") && e.contains("colmapp"), "{e}");

    let e = config_error(&CHAIN.replace("{args.tag}", "{args.tga}"));
    assert!(
        e.contains("stages.a.params.command") && e.contains("{args.tga}"),
        "{e}"
    );
}

#[test]
fn gc_keeps_current_results_and_removes_superseded_ones() {
    let p = Project::new(CHAIN, &[(1, 1)]);
    p.run();
    p.edit_pipeline("tag = \"t1\"", "tag = \"t2\"");
    p.run();
    let dry = p.ok(&["gc", "--dry-run"]);
    assert!(dry.starts_with("would remove 3 action records"), "{dry}");
    let gc = p.ok(&["gc"]);
    assert!(gc.starts_with("removed 3 action records"), "{gc}");
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
    p.ok(&["clean"]);
    assert_eq!(p.run().count("executed"), 0, "current results survive gc");
}

#[test]
fn exec_task_refuses_a_key_that_is_not_the_drivers() {
    let p = Project::new(CHAIN, &[(1, 1)]);
    p.run();
    let out = p.output(&[
        "exec-task",
        "b/dataset_1/keyframe_1",
        "--key",
        &"0".repeat(64),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("differs from the driver's"));
    let explain: serde_json::Value =
        serde_json::from_str(&p.ok(&["explain", "b/dataset_1/keyframe_1", "--json"])).unwrap();
    let key = explain["key_hash"].as_str().unwrap();
    p.ok(&["exec-task", "b/dataset_1/keyframe_1", "--key", key]);
}

/// The threads of the task's record (`run.threads`), read through the engine.
fn recorded_threads(p: &Project, task: &str) -> Option<u32> {
    let cache = scaredc::engine::cache::Cache::open(&p.path("cache")).unwrap();
    let records: Vec<_> = cache
        .list_actions()
        .unwrap()
        .iter()
        .filter_map(|k| cache.read_action(k).unwrap())
        .filter(|r| r.key.task.as_str() == task)
        .collect();
    assert_eq!(records.len(), 1, "one record of {task}");
    records[0].run.threads
}

/// A SLURM job (`exec-task`) runs its task's parallel loops on as many
/// threads as the stage declares (its `--cpus-per-task`), not on every core
/// the node shows; a local run gives them the run's `-j`.
#[test]
fn exec_task_runs_on_the_stages_threads_and_a_local_run_on_its_jobs() {
    let pipeline = CHAIN.replace(
        "[stages.b]\nkind = \"command\"",
        "[stages.b]\nkind = \"command\"\nthreads = 7",
    );
    assert_ne!(pipeline, CHAIN);
    let p = Project::new(&pipeline, &[(1, 1)]);
    p.ok(&["run", "-j", "5"]);
    assert_eq!(recorded_threads(&p, "b/dataset_1/keyframe_1"), Some(5));

    let explain: serde_json::Value =
        serde_json::from_str(&p.ok(&["explain", "b/dataset_1/keyframe_1", "--json"])).unwrap();
    let key = explain["key_hash"].as_str().unwrap().to_string();
    // Forget b's result (only), as a job finds it on a fresh cache.
    let cache = scaredc::engine::cache::Cache::open(&p.path("cache")).unwrap();
    let key_hash = scaredc::engine::hash::ContentHash::from_hex(&key).unwrap();
    cache.remove_action(&key_hash).unwrap();
    p.ok(&["exec-task", "b/dataset_1/keyframe_1", "--key", &key]);
    assert_eq!(recorded_threads(&p, "b/dataset_1/keyframe_1"), Some(7));
}
