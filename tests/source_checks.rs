//! The structure checks of `docs/ARCHITECTURE.md` ("Checks"), run on this
//! crate's own `src/`: no file-level import cycle in production code
//! (`scripts/check-import-cycles`) and no function over 120 lines outside
//! tests (`scripts/check-fn-length`). Each script is also run on a tiny tree
//! with a planted violation, so that a script that always passes fails here.

use std::path::{Path, PathBuf};
use std::process::Command;

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts")
        .join(name)
}

/// Runs `scripts/NAME ARGS`; returns (exit code, stdout).
fn run(name: &str, args: &[&str]) -> (i32, String) {
    let out = Command::new("python3")
        .arg(script(name))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run python3 {name}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap_or(-1), format!("{stdout}{stderr}"))
}

fn src() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("src")
        .to_string_lossy()
        .into_owned()
}

/// Writes `files` (path, text) below a new temp dir's `src/`.
fn tree(files: &[(&str, &str)]) -> (tempfile::TempDir, String) {
    let dir = tempfile::tempdir().unwrap();
    for (p, text) in files {
        let path = dir.path().join("src").join(p);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }
    let src = dir.path().join("src").to_string_lossy().into_owned();
    (dir, src)
}

#[test]
fn production_code_has_no_import_cycles() {
    let (code, out) = run("check-import-cycles", &[&src()]);
    assert_eq!(code, 0, "{out}");
    assert!(out.starts_with("no import cycles ("), "{out}");
    assert!(out.contains("production code"), "{out}");
}

#[test]
fn check_import_cycles_finds_a_planted_cycle() {
    let lib = "//! c\npub mod a;\npub mod b;\n";
    let (_dir, src) = tree(&[
        ("lib.rs", lib),
        ("a.rs", "//! a\nuse crate::b::B;\npub struct A(pub B);\n"),
        (
            "b.rs",
            "//! b\npub struct B;\npub fn f(_: crate::a::A) {}\n",
        ),
    ]);
    let (code, out) = run("check-import-cycles", &[&src]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("a.rs -> b.rs -> a.rs"), "{out}");
    assert!(!out.contains("no import cycles"), "{out}");
    // The same tree without the edge back is clean, and a test-only edge
    // back does not count unless asked for.
    let test_only = "//! b\npub struct B;\n#[cfg(test)]\nmod tests {\n    use crate::a::A;\n}\n";
    let (_dir, src) = tree(&[
        ("lib.rs", lib),
        ("a.rs", "//! a\nuse crate::b::B;\npub struct A(pub B);\n"),
        ("b.rs", test_only),
    ]);
    let (code, out) = run("check-import-cycles", &[&src]);
    assert_eq!(code, 0, "{out}");
    assert!(out.starts_with("no import cycles"), "{out}");
    assert_eq!(run("check-import-cycles", &["--tests", &src]).0, 1);
}

#[test]
fn no_function_is_over_120_lines_outside_tests() {
    let (code, out) = run("check-fn-length", &[&src()]);
    assert_eq!(code, 0, "{out}");
    assert_eq!(out.trim(), "no function over 120 lines", "{out}");
}

#[test]
fn check_fn_length_finds_a_long_function_but_not_in_tests() {
    let body = |n: usize| "    let _ = 1;\n".repeat(n);
    let long = format!(
        "//! x\npub fn long() {{\n{}}}\nfn short() {{\n{}}}\n#[cfg(test)]\nmod tests {{\n    fn long_test() {{\n{}    }}\n}}\n",
        body(121),
        body(10),
        body(200)
    );
    let (_dir, src) = tree(&[("lib.rs", &long)]);
    let (code, out) = run("check-fn-length", &[&src]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains(" 123 src/lib.rs:2 long\n"), "{out}");
    assert!(
        !out.contains("short") && !out.contains("long_test"),
        "{out}"
    );
    // An explicit allowance (with the limit) passes it.
    let (code, out) = run("check-fn-length", &["--allow", "src/lib.rs:long", &src]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("allowed:  123 src/lib.rs:2 long"), "{out}");
    assert_eq!(run("check-fn-length", &["--max", "130", &src]).0, 0);
}

#[test]
fn production_code_keeps_the_layer_rule() {
    let (code, out) = run("check-layers", &[&src()]);
    assert_eq!(code, 0, "{out}");
    assert!(out.starts_with("layers hold ("), "{out}");
}

#[test]
fn check_layers_finds_a_planted_violation() {
    let lib = "//! c\npub mod engine;\npub mod domain;\npub mod cli;\n";
    let domain_mod = "//! d\npub mod core;\npub mod scale;\n";
    let files = |engine: &str, cli: &str| {
        tree(&[
            ("lib.rs", lib),
            ("engine/mod.rs", engine),
            ("domain/mod.rs", domain_mod),
            ("domain/core.rs", "//! t\npub struct SequenceId;\n"),
            ("domain/scale.rs", "//! s\npub fn run() {}\n"),
            ("cli/mod.rs", cli),
        ])
    };
    let clean_cli = "//! c\nuse crate::domain::core::SequenceId;\npub fn f(_: SequenceId) {}\n";
    // The engine naming a SCARED module breaks the rule.
    let (_dir, src) = files(
        "//! e\npub fn f() { crate::domain::scale::run() }\n",
        clean_cli,
    );
    let (code, out) = run("check-layers", &[&src]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("- engine/mod.rs -> domain/scale.rs: engine may not import domain"),
        "{out}"
    );
    // The cli reaching a step's science around its stage breaks it; its
    // listed direct uses (the value types) do not.
    let (_dir, src) = files(
        "//! e\npub fn f() {}\n",
        "//! c\nuse crate::domain::core::SequenceId;\npub fn f() { crate::domain::scale::run() }\n",
    );
    let (code, out) = run("check-layers", &[&src]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("- cli/mod.rs -> domain/scale.rs: cli may not import domain"),
        "{out}"
    );
    assert!(!out.contains("domain/core.rs"), "{out}");
    let (_dir, src) = files("//! e\npub fn f() {}\n", clean_cli);
    let (code, out) = run("check-layers", &[&src]);
    assert_eq!(code, 0, "{out}");
}
