//! Faults under a run, through the real binary on `command` stages: the
//! disk full at every point of a run (a small tmpfs, mounted by the test as
//! root, filled to leave a little more space each time), a read-only cache
//! and a cache entry whose permission was removed (the binary run as an
//! unprivileged user, since root ignores permissions), two users of a group
//! sharing one cache at once, and SIGINT to a run whose shell commands have
//! children of their own. Each ends with a rerun that completes and a clean
//! `verify`; nothing half-written looks complete.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::support::{CHAIN, Project, files_below};

/// A tmpfs mounted on `dir` for the test's life (unmounted on drop, also
/// when the test fails).
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    fn mount(dir: &Path, size_kib: u64) -> Tmpfs {
        std::fs::create_dir_all(dir).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size_kib}k"), "tmpfs"])
            .arg(dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "this test mounts a small tmpfs to fill, which needs root (CI runs as root): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs {
            dir: dir.to_path_buf(),
        }
    }

    /// Bytes an unprivileged writer may still write.
    fn free(&self) -> u64 {
        let c = std::ffi::CString::new(self.dir.as_os_str().as_encoded_bytes()).unwrap();
        // SAFETY: a zeroed statvfs is a valid out-parameter; `c` is a path.
        let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
        assert_eq!(unsafe { libc::statvfs(c.as_ptr(), &mut st) }, 0);
        st.f_bavail * st.f_frsize
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.dir).status();
    }
}

/// What the release of CHAIN on sequences 1 and 2 holds, by out path.
fn expected() -> Vec<(&'static str, &'static str)> {
    vec![
        ("a/dataset_1/keyframe_1/a.txt", "seq 1 1\nt1\n"),
        ("a/dataset_2/keyframe_1/a.txt", "seq 2 1\nt1\n"),
        ("b/dataset_1/keyframe_1/b.txt", "SEQ 1 1\nT1\ns1\n"),
        ("b/dataset_2/keyframe_1/b.txt", "SEQ 2 1\nT1\ns1\n"),
        ("c/c.txt", "SEQ 1 1\nT1\ns1\nSEQ 2 1\nT1\ns1\n"),
    ]
}

/// Nothing half-written looks complete below `vol`: no temp file of an
/// atomic write, no lock, every JSON parses, every release file present
/// is whole.
fn assert_nothing_half_written(vol: &Path, context: &str) {
    for f in files_below(vol) {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        let shown = f.display();
        assert!(!name.contains(".tmp."), "{context}: temp file {shown}");
        assert!(
            name != "lock" && !name.ends_with(".lock"),
            "{context}: lock left {shown}"
        );
        if name.ends_with(".json") {
            let text = std::fs::read_to_string(&f).unwrap();
            let parsed = serde_json::from_str::<serde_json::Value>(&text);
            assert!(parsed.is_ok(), "{context}: half-written {shown}: {text:?}");
        }
    }
    for (rel, want) in expected() {
        let p = vol.join("out").join(rel);
        if p.exists() {
            let got = std::fs::read_to_string(&p).unwrap();
            assert_eq!(got, want, "{context}: {rel} is present but not whole");
        }
    }
}

fn run_on(p: &Project, vol: &Path, args: &[&str]) -> Output {
    let (cache, out) = (vol.join("cache"), vol.join("out"));
    let mut all = vec![
        "--cache",
        cache.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    all.extend_from_slice(args);
    p.output(&all)
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The disk fills up at every point of a run in turn: the sweep leaves 4 KB
/// more free space each time, from none, until a run fits. Every failed run
/// names a file on the full disk and says so, leaves nothing half-written,
/// and the rerun with space completes with `verify` clean.
#[test]
fn a_full_disk_at_any_point_of_a_run_loses_nothing_and_the_rerun_completes() {
    let p = Project::new(CHAIN, &[(1, 1), (2, 1)]);
    let vol = p.path("vol");
    let fs = Tmpfs::mount(&vol, 1024);
    let filler = p.path("vol/filler");
    let mut failures = std::collections::BTreeSet::new();
    let mut spare = 0;
    loop {
        for sub in ["cache", "out"] {
            let _ = std::fs::remove_dir_all(vol.join(sub));
        }
        let _ = std::fs::remove_file(&filler);
        let fill = fs.free().saturating_sub(spare);
        std::fs::write(&filler, vec![b'f'; fill as usize]).unwrap();
        let full = run_on(&p, &vol, &["run", "-j", "1"]);
        if full.status.success() {
            break;
        }
        let said = text(&full);
        let context = format!("{spare} bytes free");
        assert!(
            said.contains("the disk or the quota is full") && said.contains(vol.to_str().unwrap()),
            "{context}: the error names no file on the full disk or not the cause:\n{said}"
        );
        assert_nothing_half_written(&vol, &context);
        // Which writes hit the full disk: the files named, below the volume.
        for l in said.lines() {
            if let Some((_, rest)) = l.split_once("/vol/") {
                failures.insert(rest.split([':', ' ']).next().unwrap_or("").to_string());
            }
        }

        std::fs::remove_file(&filler).unwrap();
        let v = run_on(&p, &vol, &["verify"]);
        assert!(
            v.status.success(),
            "{context}: verify after the fault:\n{}",
            text(&v)
        );
        let again = run_on(&p, &vol, &["run", "-j", "1"]);
        assert!(
            again.status.success(),
            "{context}: rerun:\n{}",
            text(&again)
        );
        for (rel, want) in expected() {
            assert_eq!(
                std::fs::read_to_string(vol.join("out").join(rel)).unwrap(),
                want
            );
        }
        let v = run_on(&p, &vol, &["verify"]);
        assert!(text(&v).contains("0 corrupt, 0 missing"), "{}", text(&v));
        assert_nothing_half_written(&vol, &format!("{context}, rerun"));
        spare += 4096;
        assert!(spare < 400 << 10, "a run of 5 tiny tasks never fit");
    }
    println!("{} distinct failure points:\n{failures:#?}", failures.len());
    assert!(
        failures.len() >= 3,
        "the sweep hit the disk full at too few points: {failures:#?}"
    );
}

/// A file size limit (`prlimit --fsize`, a cluster's `ulimit -f`): the
/// command that hits it fails its task saying the disk or quota is full,
/// the driver is not killed by SIGXFSZ (exit 1, not 153), and without the
/// limit the rerun completes.
#[test]
fn a_file_size_limit_fails_the_task_that_hits_it_and_the_rerun_completes() {
    let pipeline = CHAIN.replace(
        "cat {input.src} > {out}/a.txt;",
        "cat {input.src} > {out}/a.txt; head -c 300000 /dev/zero > {out}/pad.bin || exit 1;",
    );
    assert_ne!(pipeline, CHAIN);
    let p = Project::new(&pipeline, &[(1, 1)]);
    let bin = env!("CARGO_BIN_EXE_scaredc");
    let limited = Command::new("prlimit")
        .args(["--fsize=200000", "--", bin, "run", "--json", "-j", "1"])
        .current_dir(p.dir.path())
        .output()
        .unwrap();
    assert_eq!(limited.status.code(), Some(1), "{}", text(&limited));
    let run = crate::support::Run(serde_json::from_slice(&limited.stdout).unwrap());
    let reason = run.reason("a/dataset_1/keyframe_1");
    assert!(
        reason.contains("File too large") && reason.contains("the disk or the quota is full"),
        "{reason}"
    );
    assert_nothing_half_written(p.dir.path(), "with a file size limit");
    let again = p.run();
    assert_eq!(again.count("failed"), 0);
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
}

/// The group and the two unprivileged users the permission tests run the
/// binary as (created once, as root; CI runs as root). Root ignores file
/// permissions, so a test of them as root would prove nothing.
struct Users {
    gid: u32,
    uids: [u32; 2],
}

const GROUP: &str = "scaredc-test";

fn users() -> &'static Users {
    static USERS: std::sync::OnceLock<Users> = std::sync::OnceLock::new();
    USERS.get_or_init(|| {
        let id = |args: &[&str]| -> Option<u32> {
            let o = Command::new("id").args(args).output().ok()?;
            String::from_utf8_lossy(&o.stdout).trim().parse().ok()
        };
        let must = |c: &mut Command| {
            let o = c.output().expect("user tools run");
            assert!(
                o.status.success(),
                "{c:?}: {} (the permission tests create users, as root: CI runs as root)",
                String::from_utf8_lossy(&o.stderr)
            );
        };
        must(Command::new("groupadd").args(["-f", GROUP]));
        let mut uids = [0; 2];
        for (k, uid) in uids.iter_mut().enumerate() {
            let name = format!("{GROUP}{}", k + 1);
            if id(&["-u", &name]).is_none() {
                must(Command::new("useradd").args([
                    "-M",
                    "-N",
                    "-g",
                    GROUP,
                    "-s",
                    "/usr/sbin/nologin",
                    &name,
                ]));
            }
            *uid = id(&["-u", &name]).expect("the user exists");
        }
        let gid = id(&["-g", &format!("{GROUP}1")]).unwrap();
        Users { gid, uids }
    })
}

/// `scaredc ARGS` in `p`'s dir as user `uid` of the test group (setpriv).
fn as_user(p: &Project, uid: u32, args: &[&str]) -> Command {
    let u = users();
    let mut c = Command::new("setpriv");
    c.args([
        "--reuid",
        &uid.to_string(),
        "--regid",
        &u.gid.to_string(),
        "--init-groups",
        "--",
    ])
    .arg(env!("CARGO_BIN_EXE_scaredc"))
    .args(args)
    .current_dir(p.dir.path())
    .env("HOME", "/tmp")
    .env_remove("RUST_LOG");
    c
}

fn chown(path: &Path, uid: u32, gid: u32) {
    let c = std::ffi::CString::new(path.as_os_str().as_encoded_bytes()).unwrap();
    // SAFETY: chown(2) of a path we own, as root.
    assert_eq!(
        unsafe { libc::chown(c.as_ptr(), uid, gid) },
        0,
        "chown {}",
        path.display()
    );
}

fn chmod(path: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

/// `chmod -R` as root, for the read-only cache.
fn chmod_tree(path: &Path, spec: &str) {
    let st = Command::new("chmod")
        .args(["-R", spec])
        .arg(path)
        .status()
        .unwrap();
    assert!(st.success());
}

/// A project the test users can read, with `dirs` made for `uid`.
fn shared_project(pipeline: &str, seqs: &[(u32, u32)], dirs: &[(&str, u32)]) -> Project {
    let p = Project::new(pipeline, seqs);
    chmod(p.dir.path(), 0o755);
    for (d, uid) in dirs {
        let path = p.path(d);
        std::fs::create_dir_all(&path).unwrap();
        chown(&path, *uid, users().gid);
    }
    p
}

fn output(c: &mut Command) -> Output {
    c.output().unwrap()
}

/// A read-only cache refuses the run with an error naming the path and the
/// permission, touching nothing; an object whose read permission was
/// removed is neither served nor deleted (it may be another user's, and
/// whole): the task fails naming it. With the permission back, the rerun
/// completes and `verify` is clean.
#[test]
fn a_read_only_cache_and_an_unreadable_object_fail_naming_them_and_lose_nothing() {
    let uid = users().uids[0];
    let p = shared_project(CHAIN, &[(1, 1), (2, 1)], &[("cache", uid), ("out", uid)]);
    let run = |p: &Project| output(&mut as_user(p, uid, &["run", "-j", "1"]));
    let first = run(&p);
    assert!(first.status.success(), "{}", text(&first));
    let before: Vec<(PathBuf, Vec<u8>)> = files_below(&p.path("out"))
        .into_iter()
        .map(|f| (f.clone(), std::fs::read(&f).unwrap()))
        .collect();

    // 1. The cache made read-only under the run.
    chmod_tree(&p.path("cache"), "a-w");
    p.edit_pipeline("tag = \"t1\"", "tag = \"t2\"");
    let ro = run(&p);
    assert_eq!(ro.status.code(), Some(2), "{}", text(&ro));
    let said = text(&ro);
    assert!(
        said.contains(p.path("cache").to_str().unwrap()) && said.contains("Permission denied"),
        "{said}"
    );
    let after: Vec<(PathBuf, Vec<u8>)> = files_below(&p.path("out"))
        .into_iter()
        .map(|f| (f.clone(), std::fs::read(&f).unwrap()))
        .collect();
    assert_eq!(before, after, "a refused run changed the out tree");
    chmod_tree(&p.path("cache"), "u+w");
    let again = run(&p);
    assert!(again.status.success(), "{}", text(&again));
    assert_eq!(p.read("out/a/dataset_1/keyframe_1/a.txt"), "seq 1 1\nt2\n");

    // 2. One object's read permission removed, the out tree cleaned: that
    // task fails naming the object; the other sequence is restored.
    let h = crate::support::hash_of(&p.path("out/a/dataset_1/keyframe_1/a.txt"));
    let object = p.path(&format!("cache/objects/{}/{}", &h[..2], &h[2..]));
    assert!(output(&mut as_user(&p, uid, &["clean"])).status.success());
    chmod(&object, 0o000);
    let denied = output(&mut as_user(&p, uid, &["run", "-j", "1", "--json"]));
    assert_eq!(denied.status.code(), Some(1), "{}", text(&denied));
    let summary = crate::support::Run(serde_json::from_slice(&denied.stdout).unwrap());
    let reason = summary.reason("a/dataset_1/keyframe_1");
    assert!(
        reason.contains(object.to_str().unwrap()) && reason.contains("Permission denied"),
        "{reason}"
    );
    assert_eq!(p.read("out/a/dataset_2/keyframe_1/a.txt"), "seq 2 1\nt2\n");
    assert!(object.exists(), "an unreadable object is not removed");
    chmod(&object, 0o444);
    let healed = run(&p);
    assert!(healed.status.success(), "{}", text(&healed));
    assert_eq!(p.read("out/a/dataset_1/keyframe_1/a.txt"), "seq 1 1\nt2\n");
    let v = output(&mut as_user(&p, uid, &["verify"]));
    assert!(text(&v).contains("0 corrupt, 0 missing"), "{}", text(&v));
}

/// Each task appends a line to `COUNT` (outside the release): how many
/// times tasks really ran, whoever ran them.
const SHARED: &str = r#"
[pipeline]
dataset = "data"

[stages.slow]
kind = "command"
[stages.slow.params]
inputs = { src = "src.txt" }
args = { tag = "t1" }
command = "sleep 0.3; echo {args.tag} >> COUNT; cat {input.src} > {out}/x.txt; echo {args.tag} >> {out}/x.txt"

[stages.all]
kind = "command"
after = ["slow"]
[stages.all.params]
per = "once"
command = "echo all >> COUNT; cat {upstream.slow} > {out}/all.txt"
"#;

const SHARED_SEQS: &[(u32, u32)] = &[(1, 1), (1, 2), (1, 3), (1, 4)];

/// Two users of one group run the same pipeline at the same time into one
/// cache (a setgid dir; the users' umask is root's 022, which scaredc
/// widens for a setgid cache) and two out trees: every task is computed
/// once, both releases are complete, no permission error. Then `gc` by the
/// first user, after moving on, keeps what the second's out tree uses.
#[test]
fn two_users_share_one_cache_at_once_and_gc_keeps_what_the_other_uses() {
    let Users {
        gid,
        uids: [u1, u2],
    } = *users();
    let p = shared_project("", SHARED_SEQS, &[("out1", u1), ("out2", u2)]);
    let count = p.path("count.log");
    std::fs::write(&count, "").unwrap();
    chmod(&count, 0o666);
    let pipeline = SHARED.replace("COUNT", count.to_str().unwrap());
    p.write("pipeline.toml", &pipeline);
    let cache = p.path("cache");
    std::fs::create_dir(&cache).unwrap();
    chown(&cache, 0, gid);
    chmod(&cache, 0o2775);

    let start = |uid: u32, out: &str| {
        as_user(
            &p,
            uid,
            &["run", "--json", "-j", "2", "--cache", "cache", "--out", out],
        )
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
    };
    let (a, b) = (start(u1, "out1"), start(u2, "out2"));
    for (who, o) in [
        ("user 1", a.wait_with_output().unwrap()),
        ("user 2", b.wait_with_output().unwrap()),
    ] {
        assert!(o.status.success(), "{who}: {}", text(&o));
        assert!(!text(&o).contains("denied"), "{who}: {}", text(&o));
    }
    let lines = std::fs::read_to_string(&count).unwrap();
    assert_eq!(
        lines.lines().count(),
        SHARED_SEQS.len() + 1,
        "each task once:\n{lines}"
    );
    for out in ["out1", "out2"] {
        for &(d, k) in SHARED_SEQS {
            let x = p.read(&format!("{out}/slow/dataset_{d}/keyframe_{k}/x.txt"));
            assert_eq!(x, format!("seq {d} {k}\nt1\n"), "{out}");
        }
        assert_eq!(
            p.read(&format!("{out}/all/all.txt")).lines().count(),
            8,
            "{out}"
        );
    }
    // What the group wrote, it can all remove: no file or dir in the cache
    // lacks the group's write bit (the objects are read-only by design).
    for f in files_below(&cache) {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(&f).unwrap();
        let objects = f.starts_with(cache.join("objects"));
        assert!(
            objects || m.mode() & 0o020 != 0,
            "{} is not group-writable",
            f.display()
        );
        assert_eq!(m.gid(), gid, "{} is not the group's", f.display());
    }

    // User 1 moves on twice; t2's results are then superseded and unused,
    // t1's are still out2's.
    for tag in ["t2", "t3"] {
        p.write(
            "pipeline1.toml",
            &pipeline.replace("tag = \"t1\"", &format!("tag = \"{tag}\"")),
        );
        let o = output(&mut as_user(
            &p,
            u1,
            &[
                "-p",
                "pipeline1.toml",
                "run",
                "--cache",
                "cache",
                "--out",
                "out1",
            ],
        ));
        assert!(o.status.success(), "{}", text(&o));
    }
    let gc = output(&mut as_user(&p, u1, &["gc", "--json", "--cache", "cache"]));
    assert!(gc.status.success(), "{}", text(&gc));
    let report: serde_json::Value = serde_json::from_slice(&gc.stdout).unwrap();
    assert!(
        report["removed"]["actions"].as_u64().unwrap() >= 5,
        "t2's results: {report}"
    );
    // out2's results survived: cleaned and rerun, nothing executes.
    let o = output(&mut as_user(
        &p,
        u2,
        &["clean", "--cache", "cache", "--out", "out2"],
    ));
    assert!(o.status.success(), "{}", text(&o));
    let o = output(&mut as_user(
        &p,
        u2,
        &["run", "--json", "--cache", "cache", "--out", "out2"],
    ));
    assert!(o.status.success(), "{}", text(&o));
    let run = crate::support::Run(serde_json::from_slice(&o.stdout).unwrap());
    assert_eq!(
        run.count("executed"),
        0,
        "gc removed what out2 uses: {:#}",
        run.0
    );
    let v = output(&mut as_user(&p, u2, &["verify", "--cache", "cache"]));
    assert!(text(&v).contains("0 corrupt, 0 missing"), "{}", text(&v));
}

/// SIGINT (Ctrl-C) to a run of shell commands that have children of their
/// own: every shell and its `sleep` (a grandchild of the driver) end, the
/// tasks are `interrupted` (not failed), nothing is committed for them, the
/// locks are released, the exit status is 130; the rerun completes. (SIGTERM
/// to a run mid-COLMAP: `pipeline::faults`.)
#[test]
fn sigint_stops_every_command_and_its_children_and_the_rerun_completes() {
    let p = Project::new("", &[(1, 1), (1, 2), (1, 3)]);
    let pids = p.path("pids.txt");
    let pipeline = format!(
        r#"
[pipeline]
dataset = "data"
[stages.wait]
kind = "command"
[stages.wait.params]
inputs = {{ src = "src.txt" }}
command = "if [ ! -e {done} ]; then sleep 600 & echo $! >> {pids}; wait; fi; cat {{input.src}} > {{out}}/x.txt"
"#,
        done = p.path("done").display(),
        pids = pids.display()
    );
    p.write("pipeline.toml", &pipeline);
    let child = p
        .cmd(&["run", "--json", "-j", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Hang guard only (20 s): two tasks run at once, each has its sleep.
    let start = std::time::Instant::now();
    let read_pids = || -> Vec<i32> {
        std::fs::read_to_string(&pids)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| l.trim().parse().ok())
            .collect()
    };
    while read_pids().len() < 2 {
        assert!(start.elapsed().as_secs() < 20, "the commands never started");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // SAFETY: signals the driver we started.
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(130), "{}", text(&out));
    let run = crate::support::Run(serde_json::from_slice(&out.stdout).unwrap());
    assert_eq!(run.0["interrupted_by"], "SIGINT", "{:#}", run.0);
    assert_eq!(run.count("interrupted"), 3, "{:#}", run.0);
    assert_eq!(run.count("failed"), 0);
    let reason = run.reason("wait/dataset_1/keyframe_1");
    assert!(
        reason.starts_with("interrupted (SIGINT) while running: sh "),
        "{reason}"
    );
    for pid in read_pids() {
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let state = stat.rsplit_once(')').map_or("", |(_, r)| r.trim_start());
        assert!(
            stat.is_empty() || state.starts_with('Z'),
            "sleep {pid} outlived the run: {stat}"
        );
    }
    assert!(!p.path("out/.scaredc/lock").exists());
    assert_eq!(std::fs::read_dir(p.path("cache/runs")).unwrap().count(), 0);
    assert_eq!(std::fs::read_dir(p.path("cache/locks")).unwrap().count(), 0);
    assert_eq!(
        std::fs::read_dir(p.path("cache/actions")).unwrap().count(),
        0
    );
    assert!(
        !p.path("out/.scaredc/failed").exists()
            || files_below(&p.path("out/.scaredc/failed")).is_empty()
    );

    std::fs::write(p.path("done"), "").unwrap();
    let again = p.run();
    assert_eq!(again.count("executed"), 3);
    assert_eq!(p.read("out/wait/dataset_1/keyframe_2/x.txt"), "seq 1 2\n");
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
}

/// The bug `scancel` showed on SLURM (its SIGTERM reaches a job's processes
/// one by one: a `sleep` inside a shell command died, the shell went on and
/// exited 0, and the job committed that "success"), made deterministic: a
/// command that catches SIGTERM and exits 0 with a partial output. The task
/// is `interrupted`, not executed: nothing is committed, nothing reaches
/// `out/`, and the rerun computes the real output.
#[test]
fn a_command_that_exits_0_after_sigterm_is_interrupted_and_not_committed() {
    let p = Project::new("", &[(1, 1)]);
    let pipeline = format!(
        r#"
[pipeline]
dataset = "data"
[stages.trap]
kind = "command"
[stages.trap.params]
inputs = {{ src = "src.txt" }}
command = "if [ ! -e {done} ]; then trap 'echo partial > {{out}}/x.txt; exit 0' TERM; touch {started}; sleep 600 & wait; fi; cat {{input.src}} > {{out}}/x.txt"
"#,
        done = p.path("done").display(),
        started = p.path("started").display(),
    );
    p.write("pipeline.toml", &pipeline);
    let child = p
        .cmd(&["run", "--json"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Hang guard only (20 s).
    let start = std::time::Instant::now();
    while !p.path("started").exists() {
        assert!(start.elapsed().as_secs() < 20, "the command never started");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    // SAFETY: signals the driver we started.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(143), "{}", text(&out));
    let run = crate::support::Run(serde_json::from_slice(&out.stdout).unwrap());
    assert_eq!(
        run.ids("interrupted"),
        ["trap/dataset_1/keyframe_1"],
        "{:#}",
        run.0
    );
    let reason = run.reason("trap/dataset_1/keyframe_1");
    assert!(reason.contains("its success is not trusted"), "{reason}");
    assert_eq!(
        std::fs::read_dir(p.path("cache/actions")).unwrap().count(),
        0,
        "the partial output was committed"
    );
    assert!(!p.path("out/trap/dataset_1/keyframe_1/x.txt").exists());

    std::fs::write(p.path("done"), "").unwrap();
    assert_eq!(p.run().executed(), ["trap/dataset_1/keyframe_1"]);
    assert_eq!(p.read("out/trap/dataset_1/keyframe_1/x.txt"), "seq 1 1\n");
    assert!(p.ok(&["verify"]).contains("0 corrupt, 0 missing"));
}
