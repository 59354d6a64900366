//! The command line in pipes and scripts, through the real binary: a reader
//! that closes stdout early (`| head -1`) ends a command quietly with its
//! normal exit status, and `verify`, `gc` and `clean` print stable JSON
//! objects with `--json`.

use std::io::{BufRead, BufReader};
use std::process::Stdio;

use crate::support::{CHAIN, Project, hash_of};
use serde_json::Value;

/// One task over many inputs: `explain` and `provenance` print a line per
/// input, far more than a pipe holds (64 KiB) plus scaredc's own buffer.
const WIDE: &str = r#"
[pipeline]
dataset = "data"

[stages.all]
kind = "command"
[stages.all.params]
per = "once"
inputs = { src = "**/src.txt" }
command = "echo counted > {out}/n.txt"
outputs = ["n.txt"]
"#;

fn many_sequences() -> Vec<(u32, u32)> {
    (1..=30)
        .flat_map(|d| (1..=50).map(move |k| (d, k)))
        .collect()
}

/// Runs `args`, reads the first line of its stdout, closes the pipe, and
/// asserts a quiet exit 0. Returns the line.
fn first_line_then_close(p: &Project, args: &[&str]) -> String {
    let full = p.ok(args);
    assert!(
        full.len() > 100_000,
        "scaredc {args:?} prints only {} B: too little to outlast the pipe buffer",
        full.len()
    );
    let mut child = p
        .cmd(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("scaredc starts");
    let mut reader = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    reader.read_line(&mut line).unwrap();
    drop(reader);
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "scaredc {args:?} with stdout closed after one line: {}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.stderr.is_empty(),
        "scaredc {args:?} wrote to stderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(line, full.lines().next().unwrap().to_string() + "\n");
    line
}

#[test]
fn dag_explain_and_provenance_end_quietly_when_stdout_closes() {
    let p = Project::new(WIDE, &many_sequences());
    p.write("chain.toml", CHAIN);
    p.run();

    let line = first_line_then_close(&p, &["-p", "chain.toml", "dag", "--tasks"]);
    assert_eq!(line, "digraph scaredc {\n");
    let line = first_line_then_close(
        &p,
        &["-p", "chain.toml", "dag", "--tasks", "--format", "mermaid"],
    );
    assert_eq!(line, "graph LR\n");

    let line = first_line_then_close(&p, &["explain", "all"]);
    assert_eq!(line, "task      all\n");
    first_line_then_close(&p, &["explain", "all", "--json"]);

    let line = first_line_then_close(&p, &["provenance", "out/all/n.txt"]);
    assert!(line.starts_with("all/n.txt  blake3 "), "{line}");
    first_line_then_close(&p, &["provenance", "out/all/n.txt", "--json"]);
    first_line_then_close(
        &p,
        &["provenance", "out/all/n.txt", "--format", "prov-json"],
    );
}

/// `status` printed with `println!`, which panicked (exit 101) on a closed
/// stdout; it goes through `emit` like the other commands.
#[test]
fn status_ends_quietly_when_stdout_closes() {
    // Nothing run yet: every task of 1500 sequences is listed as stale.
    let p = Project::new(CHAIN, &many_sequences());
    let line = first_line_then_close(&p, &["status"]);
    assert!(line.starts_with("stale   a/dataset_"), "{line}");
    first_line_then_close(&p, &["status", "--json"]);
}

#[test]
fn a_failing_command_keeps_its_status_when_stdout_closes() {
    let p = Project::new(CHAIN, &[(1, 1)]);
    p.run();
    let h = hash_of(&p.path("out/a/dataset_1/keyframe_1/a.txt"));
    std::fs::remove_file(p.path(&format!("cache/objects/{}/{}", &h[..2], &h[2..]))).unwrap();
    let mut child = p
        .cmd(&["verify"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "a missing object is still exit 1"
    );
    assert!(
        out.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn json(p: &Project, args: &[&str]) -> (Option<i32>, Value) {
    let out = p.output(args);
    let text = String::from_utf8_lossy(&out.stdout);
    let v = serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("scaredc {args:?} printed no JSON ({e}):\n{text}"));
    (out.status.code(), v)
}

fn object_of(p: &Project, out_rel: &str) -> std::path::PathBuf {
    let h = hash_of(&p.path(out_rel));
    p.path(&format!("cache/objects/{}/{}", &h[..2], &h[2..]))
}

#[test]
fn verify_json_reports_checked_corrupt_and_missing_objects() {
    let p = Project::new(CHAIN, &[(1, 1), (2, 1)]);
    p.run();
    let (code, v) = json(&p, &["verify", "--json"]);
    assert_eq!(code, Some(0));
    // a.txt and b.txt per sequence, c.txt, and the three kinds of logs.
    let objects = v["objects_checked"].as_u64().unwrap();
    assert!(objects >= 5, "{v}");
    assert_eq!(
        v,
        serde_json::json!({"ok": true, "objects_checked": objects, "corrupt": [], "missing": []})
    );

    use std::os::unix::fs::PermissionsExt;
    let corrupt = object_of(&p, "out/a/dataset_1/keyframe_1/a.txt");
    std::fs::set_permissions(&corrupt, std::fs::Permissions::from_mode(0o644)).unwrap();
    std::fs::write(&corrupt, "garbage\n").unwrap();
    let gone = object_of(&p, "out/b/dataset_2/keyframe_1/b.txt");
    std::fs::remove_file(&gone).unwrap();

    let (code, v) = json(&p, &["verify", "--json"]);
    assert_eq!(code, Some(1), "{v}");
    assert_eq!(v["ok"], false);
    assert_eq!(v["objects_checked"].as_u64(), Some(objects - 1));
    assert_eq!(v["corrupt"], serde_json::json!([corrupt.to_string_lossy()]));
    let missing = v["missing"].as_array().unwrap();
    assert_eq!(missing.len(), 1, "{v}");
    assert_eq!(missing[0]["path"], "b/dataset_2/keyframe_1/b.txt");
    let action = missing[0]["action"].as_str().unwrap();
    assert_eq!(action.len(), 64, "the action record's full key hash");
    let record = p.path(&format!(
        "cache/actions/{}/{}.json",
        &action[..2],
        &action[2..]
    ));
    assert!(record.is_file(), "{} names no action record", action);
}

#[test]
fn gc_json_reports_removed_and_kept() {
    let p = Project::new(CHAIN, &[(1, 1)]);
    p.run();
    p.edit_pipeline("tag = \"t1\"", "tag = \"t2\"");
    p.run();
    let (code, dry) = json(&p, &["gc", "--dry-run", "--json"]);
    assert_eq!(code, Some(0));
    assert_eq!(dry["dry_run"], true);
    assert_eq!(dry["removed"]["actions"], 3, "{dry}");
    assert_eq!(dry["kept"]["actions"], 3, "{dry}");
    assert!(dry["removed"]["objects"].as_u64().unwrap() >= 3, "{dry}");
    assert!(dry["removed"]["bytes"].as_u64().unwrap() > 0, "{dry}");

    let (_, done) = json(&p, &["gc", "--json"]);
    assert_eq!(done["dry_run"], false);
    assert_eq!(
        done["removed"], dry["removed"],
        "gc removed what --dry-run said"
    );
    assert_eq!(done["kept"], dry["kept"]);

    let (_, again) = json(&p, &["gc", "--json"]);
    assert_eq!(
        again["removed"],
        serde_json::json!({"actions": 0, "objects": 0, "bytes": 0})
    );
    assert_eq!(again["kept"], done["kept"]);
}

#[test]
fn clean_json_reports_the_files_removed() {
    let p = Project::new(CHAIN, &[(1, 1), (2, 1)]);
    p.run();
    let files_in_out = walk(&p.path("out"))
        .into_iter()
        .filter(|f| !f.contains("/.scaredc/"))
        .count();
    let (code, v) = json(&p, &["clean", "--json"]);
    assert_eq!(code, Some(0));
    assert_eq!(
        v["removed_files"].as_u64(),
        Some(files_in_out as u64),
        "{v}"
    );
    let out = v["out"].as_str().unwrap();
    assert!(out.ends_with("out"), "{v}");
    assert!(!p.path("out/a/dataset_1/keyframe_1/a.txt").exists());
    let (_, v) = json(&p, &["clean", "--json"]);
    assert_eq!(v["removed_files"], 0);
}

fn walk(dir: &std::path::Path) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p.to_string_lossy().into_owned());
        }
    }
    out
}
