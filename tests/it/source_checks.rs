//! Checks of the repository's own source and layout. The structure checks
//! of `docs/ARCHITECTURE.md` ("Checks"), run on this crate's own `src/`: no
//! layer table (`scripts/check-layers`), no file-level import cycle in production code (`scripts/check-import-cycles`)
//! and no function over 120 lines outside tests (`scripts/check-fn-length`);
//! and the layout of `tests/` (one test binary, every test file compiled, the
//! Python checkers in one folder). Each check is also run on a tiny tree with
//! a planted violation, so that a check that always passes fails here.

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

/// What is wrong with the layout of the `tests` folder `tests`: the
/// integration tests are one binary, `tests/it/main.rs`. A `.rs` file
/// directly in `tests/` (or a `tests/X/main.rs`) would be a binary of its
/// own, linking the whole crate again; a file below `tests/it/` that no
/// `mod` line names is never compiled, so its tests would silently not run;
/// a Python checker outside `tests/python/` is one a newcomer won't find.
fn test_layout_problems(tests: &Path) -> Vec<String> {
    let mut problems = Vec::new();
    for e in std::fs::read_dir(tests).unwrap().flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if p.is_file() && name.ends_with(".rs") {
            problems.push(format!("tests/{name}: a test binary of its own"));
        }
        if p.is_dir() && name != "it" && p.join("main.rs").is_file() {
            problems.push(format!("tests/{name}/main.rs: a test binary of its own"));
        }
    }
    let it = tests.join("it");
    for rel in files_below(&it, "rs") {
        if rel == Path::new("main.rs") {
            continue;
        }
        // `a/b.rs` and `a/b/mod.rs` are declared by `a/mod.rs` (or `main.rs`).
        let stem = rel.file_stem().unwrap().to_string_lossy().into_owned();
        let dir = rel.parent().unwrap();
        let (name, parent) = if stem == "mod" {
            let name = dir.file_name().unwrap().to_string_lossy().into_owned();
            (name, dir.parent().unwrap().to_path_buf())
        } else {
            (stem, dir.to_path_buf())
        };
        let declaring = if parent.as_os_str().is_empty() {
            PathBuf::from("main.rs")
        } else {
            parent.join("mod.rs")
        };
        let text = std::fs::read_to_string(it.join(&declaring)).unwrap_or_default();
        let declared = text.lines().any(|l| {
            let l = l.trim();
            l == format!("mod {name};") || l == format!("pub mod {name};")
        });
        if !declared {
            problems.push(format!(
                "tests/it/{}: no `mod {name};` in tests/it/{}",
                rel.display(),
                declaring.display()
            ));
        }
    }
    for rel in files_below(tests, "py") {
        if !rel.starts_with("python") {
            problems.push(format!("tests/{}: outside tests/python/", rel.display()));
        }
    }
    problems
}

/// Every file below `dir` named `*.EXT`, relative to `dir`, sorted.
fn files_below(dir: &Path, ext: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == ext) {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn integration_tests_are_one_binary_and_every_test_file_is_compiled() {
    let tests = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests");
    let problems = test_layout_problems(&tests);
    assert!(problems.is_empty(), "{}", problems.join("\n"));
    let checkers = files_below(&tests.join("python"), "py");
    assert!(checkers.len() >= 7, "the Python checkers: {checkers:?}");
}

#[test]
fn test_layout_check_finds_a_binary_an_undeclared_file_and_a_stray_checker() {
    let dir = tempfile::tempdir().unwrap();
    let tests = dir.path().join("tests");
    for (p, text) in [
        ("it/main.rs", "//! t\nmod area;\n"),
        ("it/area/mod.rs", "//! a\nmod declared;\n"),
        ("it/area/declared.rs", ""),
        ("it/area/forgotten.rs", ""),
        ("it/helpers/mod.rs", ""),
        ("python/check.py", ""),
        ("own_binary.rs", ""),
        ("readers/read.py", ""),
    ] {
        let path = tests.join(p);
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, text).unwrap();
    }
    assert_eq!(
        test_layout_problems(&tests),
        [
            "tests/own_binary.rs: a test binary of its own",
            "tests/it/area/forgotten.rs: no `mod forgotten;` in tests/it/area/mod.rs",
            "tests/it/helpers/mod.rs: no `mod helpers;` in tests/it/main.rs",
            "tests/readers/read.py: outside tests/python/",
        ]
    );
}
