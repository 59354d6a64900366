//! The commands, each from resolved arguments to printed output and an exit code.

use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;
use serde_json::json;

use super::args::{DagFormat, ExecutorArg, Global, ProvFormat, RunArgs};
use super::output::{emit, json_line};
use super::{load_config, open_session};
use crate::domain::core::types::SequenceId;
use crate::engine::cache::Cache;
use crate::engine::config::ExecutorKind;
use crate::engine::dir_lock::{DirLock, SharedLock};
use crate::engine::executor::{LocalExecutor, WorkerCommand};
use crate::engine::hash::{ContentHash, StatCache};
use crate::engine::interrupt;
use crate::engine::maintenance;
use crate::engine::provenance;
use crate::engine::rocrate;
use crate::engine::scheduler::{self, RunOptions};
use crate::engine::session::{Session, Wording};
use crate::engine::slurm::SlurmExecutor;
use crate::engine::task::{TaskId, first_line};
use crate::engine::walk::Status;

fn failure_code(failed: bool) -> ExitCode {
    if failed {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    }
}

pub fn run(g: &Global, a: &RunArgs) -> anyhow::Result<ExitCode> {
    let session = open_session(g)?;
    if a.dry_run {
        return dry_run(&session, a.json);
    }
    // A SIGTERM (SLURM, scancel), SIGINT or SIGHUP stops the run cleanly.
    interrupt::install().context("cannot install the signal handlers")?;
    let _locks = session.lock()?;
    // Keep-going is the default: other sequences should not wait on one bad one.
    let opts = RunOptions {
        fail_fast: a.fail_fast && !a.keep_going,
        progress: !a.json && std::io::stderr().is_terminal(),
    };
    let kind = match a.executor {
        Some(ExecutorArg::Local) => ExecutorKind::Local,
        Some(ExecutorArg::Slurm) => ExecutorKind::Slurm,
        None => session.config().executor.kind,
    };
    let (summary, keys) = match kind {
        ExecutorKind::Local => {
            let cores = a.jobs.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, |n| n.get() as u32)
            });
            let executor = LocalExecutor {
                session: &session,
                cores,
            };
            scheduler::run(&session, &executor, opts)?
        }
        ExecutorKind::Slurm => {
            let executor = SlurmExecutor::new(&session, worker_command(&session)?)?;
            let r = scheduler::run(&session, &executor, opts)?;
            eprintln!("{}", executor.finish()?.summary());
            r
        }
    };
    // The release-level metadata covers whatever is materialised, complete or not.
    session
        .write_release_metadata(&g.pipeline)
        .context("writing the release's RO-Crate")?;
    // Refused, failed or skipped: the release is incomplete, and scripts must
    // see it; interrupted: the shell's status for the signal.
    let signal = interrupt::received();
    let code = match signal {
        Some(sig) => ExitCode::from(sig.exit_code()),
        None => failure_code(!summary.ok()),
    };
    let code = emit(code, |out| {
        if a.json {
            return json_line(out, &summary);
        }
        for t in &summary.tasks {
            match t.status {
                Status::Cached => {}
                Status::Executed => writeln!(out, "executed {}: {}", t.id, t.reason)?,
                Status::Refused => writeln!(out, "REFUSED  {}: {}", t.id, t.reason)?,
                Status::Failed => writeln!(out, "FAILED   {}: {}", t.id, t.reason)?,
                Status::Skipped => writeln!(out, "skipped  {}: {}", t.id, t.reason)?,
                Status::Interrupted => writeln!(out, "INTERRUPTED {}: {}", t.id, t.reason)?,
            }
        }
        writeln!(
            out,
            "{} executed, {} cached, {} refused, {} failed, {} skipped",
            summary.executed, summary.cached, summary.refused, summary.failed, summary.skipped
        )?;
        if let Some(sig) = signal {
            writeln!(
                out,
                "interrupted by {sig}: {} tasks did not complete and nothing of them was committed; \
                 run the same command again to finish",
                summary.interrupted
            )?;
        }
        Ok(())
    })?;
    if let Some(name) = &a.pin {
        if !summary.ok() {
            anyhow::bail!("not pinning `{name}`: the run did not complete");
        }
        session.pin_run(name, &keys)?;
    }
    Ok(code)
}

fn dry_run(session: &Session, as_json: bool) -> anyhow::Result<ExitCode> {
    let evals = session.evaluate()?;
    let rows: Vec<(bool, &crate::engine::task::TaskSpec, String)> = evals
        .iter()
        .map(|e| {
            let t = &session.tasks()[e.index];
            let reason = e.state.reasons(Wording::DryRun).join("; ");
            (e.state.is_hit(), t, reason)
        })
        .collect();
    emit(ExitCode::SUCCESS, |out| {
        if as_json {
            let tasks: Vec<_> = rows
                .iter()
                .map(|(hit, t, r)| json!({"id": t.id, "stage": t.stage, "sequence": t.group, "status": if *hit {"hit"} else {"miss"}, "reason": r}))
                .collect();
            let hits = rows.iter().filter(|r| r.0).count();
            return json_line(
                out,
                &json!({"hit": hits, "miss": rows.len() - hits, "tasks": tasks}),
            );
        }
        for (hit, t, r) in &rows {
            writeln!(out, "{} {}: {r}", if *hit { "hit " } else { "miss" }, t.id)?;
        }
        Ok(())
    })
}

pub fn status(g: &Global, as_json: bool) -> anyhow::Result<ExitCode> {
    let session = open_session(g)?;
    let evals = session.evaluate()?;
    let mut rows = Vec::new();
    for e in &evals {
        let t = &session.tasks()[e.index];
        let (state, reasons) = (e.state.name(), e.state.reasons(Wording::Status));
        // The last attempt's failure explains a stale task better than its key.
        let failure = session.failure(&t.id).filter(|_| state == "stale");
        let (state, reasons) = match failure {
            Some(f) => {
                let kind = f.kind.name();
                let mut r = vec![if f.cause == t.id {
                    f.reason.clone()
                } else {
                    let first = first_line(&f.reason);
                    format!("upstream task {} {}: {first}", f.cause, f.cause_kind.name())
                }];
                let kept = session.failed_dir(&t.id);
                if kept.is_dir() {
                    r.push(format!("files of the failed attempt: {}", kept.display()));
                }
                r.extend(reasons);
                (kind, r)
            }
            None => (state, reasons),
        };
        rows.push((t, state, reasons));
    }
    // A refusal is a cached, up-to-date result.
    let stale = rows
        .iter()
        .filter(|r| r.1 != "fresh" && r.1 != "refused")
        .count();
    let tasks: Vec<_> = rows
        .iter()
        .map(|(t, s, r)| json!({"id": t.id, "stage": t.stage, "sequence": t.group, "state": s, "reasons": r}))
        .collect();
    let fresh = rows.len() - stale;
    emit(ExitCode::SUCCESS, |out| {
        if as_json {
            return json_line(
                out,
                &json!({"fresh": fresh, "stale": stale, "tasks": tasks}),
            );
        }
        for (t, s, r) in rows.iter().filter(|r| r.1 != "fresh") {
            writeln!(out, "{s:7} {}", t.id)?;
            for reason in r {
                writeln!(out, "        {reason}")?;
            }
        }
        writeln!(out, "{fresh} of {} tasks up to date", rows.len())?;
        Ok(())
    })
}

pub fn explain(g: &Global, task: &str, as_json: bool) -> anyhow::Result<ExitCode> {
    let session = open_session(g)?;
    let id = TaskId(task.trim_end_matches('/').to_string());
    let i = session.graph().position(&id).ok_or_else(|| {
        anyhow::anyhow!("no task {id} in this pipeline (see `scaredc dag --tasks`)")
    })?;
    let spec = &session.tasks()[i];
    // The key as it would be computed now, from the upstream results in the out tree.
    let (upstream, incomplete) = session
        .materialised_upstream(i)
        .with_context(|| format!("task {id} cannot be keyed yet"))?;
    let key = session.key_for(spec, &upstream, &incomplete)?;
    let kh = key.hash();
    let checked = session.check(spec, &key, kh)?;
    let verdict = checked.state().reasons(Wording::Explain);
    let result = match checked {
        crate::engine::session::Verdict::Hit { record, .. } => Some(record),
        crate::engine::session::Verdict::Run(_) => None,
    };
    // What the result says about itself: a refusal, and for a registration
    // the ladder's attempts and which won.
    let mut outcome: Vec<String> = Vec::new();
    if let Some(rec) = &result {
        if let Some(r) = &rec.refused {
            outcome.push(format!("refused: {r}"));
        }
        let kind = session.config().stage(&spec.stage).map(|s| s.kind.as_str());
        if let (Some(crate::stages::kinds::COLMAP), Some(seq)) =
            (kind, spec.group.as_deref().and_then(SequenceId::parse))
        {
            let path = session.out_path(&crate::stages::colmap::registration_json(&seq));
            if let Ok(reg) = crate::domain::core::json::read_json::<
                crate::domain::colmap::driver::Registration,
            >(&path)
            {
                outcome.extend(crate::domain::colmap::driver::describe_attempts(&reg));
            }
        }
        // For a release: where its original labels came from and how the
        // corrected ones compared with them.
        if let (Some(crate::stages::kinds::REPROJECT), Some(seq)) =
            (kind, spec.group.as_deref().and_then(SequenceId::parse))
        {
            let path = session.out_path(&crate::stages::reproject::frame_log_path(&seq));
            if let Ok(log) = crate::domain::reproject::release::FrameLog::read(&path) {
                outcome.extend(crate::domain::reproject::label_gate::describe_labels(&log));
            }
        }
    }
    let overrides = session
        .config()
        .override_patterns(&spec.stage, spec.group.as_deref());
    emit(ExitCode::SUCCESS, |out| {
        if as_json {
            let v = json!({"key_hash": kh, "key": key, "overrides": overrides, "resources": spec.resources, "state": verdict});
            return json_line(out, &v);
        }
        writeln!(out, "task      {}", key.task)?;
        writeln!(out, "key       {kh}")?;
        writeln!(out, "schema    {}", key.schema)?;
        writeln!(
            out,
            "stage     {} (implementation version {})",
            key.stage, key.version
        )?;
        writeln!(
            out,
            "params    {}",
            serde_json::to_string_pretty(&key.params)?.replace('\n', "\n          ")
        )?;
        if !overrides.is_empty() {
            writeln!(out, "overrides {}", overrides.join(", "))?;
        }
        for (name, r) in &key.resolved {
            writeln!(out, "auto      {name}: auto -> {} ({})", r.value, r.because)?;
        }
        if !key.incomplete.is_empty() {
            writeln!(out, "incomplete {} upstream tasks", key.incomplete.len())?;
            for (t, why) in &key.incomplete {
                let first = first_line(why);
                writeln!(out, "          {t}: {first}")?;
            }
        }
        writeln!(out, "inputs    {} files", key.inputs.len())?;
        for (p, h) in &key.inputs {
            writeln!(out, "          {h}  {p}")?;
        }
        writeln!(
            out,
            "upstream  {} tasks (hash of their output manifest)",
            key.upstream.len()
        )?;
        for (t, h) in &key.upstream {
            writeln!(out, "          {h}  {t}")?;
        }
        writeln!(
            out,
            "tools     {}",
            if key.tools.is_empty() { "none" } else { "" }
        )?;
        for (t, v) in &key.tools {
            writeln!(out, "          {t}: {v}")?;
        }
        let r = spec.resources;
        writeln!(
            out,
            "resources threads {}, mem {} MB, time {} min, gpus {} (not in the key)",
            r.threads, r.mem_mb, r.time_min, r.gpus
        )?;
        writeln!(out, "state     {}", verdict.join("; "))?;
        for line in &outcome {
            writeln!(out, "result    {line}")?;
        }
        Ok(())
    })
}

pub fn dag(g: &Global, format: DagFormat, tasks: bool) -> anyhow::Result<ExitCode> {
    let session = open_session(g)?;
    let specs = session.tasks();
    let (nodes, edges): (Vec<String>, Vec<(usize, usize)>) = if tasks {
        let nodes = specs.iter().map(|t| t.id.to_string()).collect();
        let edges = (0..specs.len())
            .flat_map(|i| session.graph().deps(i).iter().map(move |&d| (d, i)))
            .collect();
        (nodes, edges)
    } else {
        let stages: Vec<String> = session
            .config()
            .stages_in_order()
            .iter()
            .map(|s| s.name.clone())
            .collect();
        let pos = |s: &str| stages.iter().position(|n| n == s).expect("planned stage");
        let mut edges = std::collections::BTreeSet::new();
        for decl in session.config().stages_in_order() {
            for a in &decl.after {
                edges.insert((pos(a), pos(&decl.name)));
            }
        }
        for (i, t) in specs.iter().enumerate() {
            for &d in session.graph().deps(i) {
                edges.insert((pos(&specs[d].stage), pos(&t.stage)));
            }
        }
        (stages, edges.into_iter().collect())
    };
    emit(ExitCode::SUCCESS, |out| {
        match format {
            DagFormat::Dot => {
                writeln!(out, "digraph scaredc {{\n  rankdir=LR;")?;
                for n in &nodes {
                    writeln!(out, "  {};", serde_json::to_string(n)?)?;
                }
                for (a, b) in &edges {
                    writeln!(
                        out,
                        "  {} -> {};",
                        serde_json::to_string(&nodes[*a])?,
                        serde_json::to_string(&nodes[*b])?
                    )?;
                }
                writeln!(out, "}}")?;
            }
            DagFormat::Mermaid => {
                writeln!(out, "graph LR")?;
                for (i, n) in nodes.iter().enumerate() {
                    writeln!(out, "  n{i}[\"{}\"]", n.replace('"', "#quot;"))?;
                }
                for (a, b) in &edges {
                    writeln!(out, "  n{a} --> n{b}")?;
                }
            }
        }
        Ok(())
    })
}

pub fn provenance(
    g: &Global,
    path: &Path,
    as_json: bool,
    format: ProvFormat,
) -> anyhow::Result<ExitCode> {
    let config = load_config(g)?;
    let cache = Cache::open(&config.cache)?;
    let out = crate::engine::outtree::OutTree::new(&config.out);
    if format == ProvFormat::RoCrate && !as_json {
        return ro_crate(g, &cache, &out, path);
    }
    let rel = out_relative(&config.out, path)?;
    let mut owner = None;
    for (task, key) in out.states()? {
        if let Some(rec) = cache.read_action(&key)?
            && rec.manifest.contains_key(&rel)
        {
            owner = Some((task, rec));
            break;
        }
    }
    let (_, rec) = owner.ok_or_else(|| {
        anyhow::anyhow!(
            "{rel} is not an output of any task in {}",
            config.out.display()
        )
    })?;
    let on_disk = crate::engine::hash::hash_file(&out.path_of(&rel)).ok();
    if on_disk != Some(rec.manifest[&rel].hash) {
        eprintln!(
            "warning: {rel} in the out tree differs from what its task produced; this is the produced file's provenance"
        );
    }
    let trace = provenance::trace(&cache, &rec, &rel)?;
    let format = if as_json { ProvFormat::Json } else { format };
    emit(ExitCode::SUCCESS, |out| match format {
        ProvFormat::Tree => Ok(out.write_all(provenance::render_tree(&trace).as_bytes())?),
        ProvFormat::Json => json_line(out, &trace),
        ProvFormat::ProvJson => json_line(out, &provenance::prov_json(&trace)),
        ProvFormat::RoCrate => unreachable!("handled above"),
    })
}

/// `provenance --format ro-crate OUT`: (re)writes the release's crate,
/// preview and `SHA256SUMS` at the root of the out tree and prints the crate.
fn ro_crate(
    g: &Global,
    cache: &Cache,
    out: &crate::engine::outtree::OutTree,
    path: &Path,
) -> anyhow::Result<ExitCode> {
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if !same(path, out.root()) {
        anyhow::bail!(
            "--format ro-crate describes a whole release: give the out tree {}, not {}",
            out.root().display(),
            path.display()
        );
    }
    let m = rocrate::write_release_metadata(out, cache, &g.pipeline)?;
    emit(ExitCode::SUCCESS, |w| json_line(w, &m.crate_json))
}

/// An output path given on the command line, as an out-tree-relative path.
fn out_relative(out_root: &Path, path: &Path) -> anyhow::Result<String> {
    let root = out_root
        .canonicalize()
        .with_context(|| format!("no out tree at {}", out_root.display()))?;
    let candidates = [path.to_path_buf(), out_root.join(path)];
    for c in candidates {
        if let Ok(abs) = c.canonicalize()
            && let Ok(rel) = abs.strip_prefix(&root)
        {
            return rel
                .to_str()
                .map(str::to_string)
                .ok_or_else(|| anyhow::anyhow!("non-UTF-8 path {}", rel.display()));
        }
    }
    anyhow::bail!(
        "{} is not a file in the out tree {}",
        path.display(),
        out_root.display()
    )
}

pub fn gc(g: &Global, dry_run: bool, as_json: bool) -> anyhow::Result<ExitCode> {
    let config = load_config(g)?;
    let cache = Cache::open(&config.cache)?;
    let _lock = DirLock::acquire_cache(cache.root())?;
    let mut stat = StatCache::load(&cache.statcache_path());
    let r = maintenance::gc(&cache, &mut stat, dry_run)?;
    emit(ExitCode::SUCCESS, |out| {
        if as_json {
            return json_line(out, &gc_json(&r, dry_run));
        }
        let verb = if dry_run { "would remove" } else { "removed" };
        writeln!(
            out,
            "{verb} {} action records and {} objects ({}); kept {} action records and {} objects ({})",
            r.removed_actions,
            r.removed_objects,
            human_bytes(r.removed_bytes),
            r.kept_actions,
            r.kept_objects,
            human_bytes(r.kept_bytes)
        )?;
        Ok(())
    })
}

/// `gc --json`: the report as counts and bytes (with `--dry-run`, what
/// would be removed).
fn gc_json(r: &maintenance::GcReport, dry_run: bool) -> serde_json::Value {
    json!({
        "dry_run": dry_run,
        "removed": {"actions": r.removed_actions, "objects": r.removed_objects, "bytes": r.removed_bytes},
        "kept": {"actions": r.kept_actions, "objects": r.kept_objects, "bytes": r.kept_bytes},
    })
}

fn human_bytes(b: u64) -> String {
    const UNITS: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {}", UNITS[u])
    }
}

pub fn verify(g: &Global, as_json: bool) -> anyhow::Result<ExitCode> {
    let config = load_config(g)?;
    let cache = Cache::open(&config.cache)?;
    let r = maintenance::verify(&cache)?;
    emit(failure_code(!r.ok()), |out| {
        if as_json {
            return json_line(out, &verify_json(&r));
        }
        for p in &r.corrupt {
            writeln!(out, "corrupt {}", p.display())?;
        }
        for (k, p) in &r.missing {
            writeln!(out, "missing object of {p} (action {})", k.short())?;
        }
        writeln!(
            out,
            "{} objects checked, {} corrupt, {} missing",
            r.objects_checked,
            r.corrupt.len(),
            r.missing.len()
        )?;
        Ok(())
    })
}

/// `verify --json`: `ok`, the count checked, corrupt object paths and
/// missing objects by action record and output path (both sorted).
fn verify_json(r: &maintenance::VerifyReport) -> serde_json::Value {
    let missing: Vec<_> = r
        .missing
        .iter()
        .map(|(k, p)| json!({"action": k, "path": p}))
        .collect();
    json!({
        "ok": r.ok(),
        "objects_checked": r.objects_checked,
        "corrupt": r.corrupt,
        "missing": missing,
    })
}

pub fn clean(g: &Global, as_json: bool) -> anyhow::Result<ExitCode> {
    let config = load_config(g)?;
    let cache = Cache::open(&config.cache)?;
    let out = crate::engine::outtree::OutTree::new(&config.out);
    // clean only reads the cache: runs on other out trees may go on.
    let _locks = (
        DirLock::acquire(&out.lock_path())?,
        SharedLock::acquire(cache.root())?,
    );
    let n = maintenance::clean(&cache, &out)?;
    emit(ExitCode::SUCCESS, |w| {
        if as_json {
            return json_line(w, &json!({"removed_files": n, "out": config.out}));
        }
        writeln!(w, "removed {n} files from {}", config.out.display())?;
        Ok(())
    })
}

/// Runs without the run lock (the driver that submitted this job holds it),
/// under the task's lock. Leaves the stat cache alone: the driver saved it
/// before submitting, and is its only writer.
pub fn exec_task(g: &Global, task: &str, key: &str) -> anyhow::Result<ExitCode> {
    let session = open_session(g)?;
    let key = ContentHash::from_hex(key)
        .ok_or_else(|| anyhow::anyhow!("--key {key} is not a blake3 hex digest"))?;
    let id = TaskId(task.to_string());
    // `scancel` and the time limit send SIGTERM: stop the children, remove
    // the scratch dirs, release the task lock.
    interrupt::install().context("cannot install the signal handlers")?;
    match session.exec_task(&id, key) {
        Ok(()) => Ok(ExitCode::SUCCESS),
        Err(e) => {
            eprintln!("error: {}", crate::engine::scheduler::failure_message(&e));
            Ok(ExitCode::from(
                interrupt::received().map_or(1, |s| s.exit_code()),
            ))
        }
    }
}

/// What a SLURM job runs: this very binary, told the same pipeline and roots
/// (absolute: the job starts elsewhere), `exec-task TASK --key HASH`.
fn worker_command(session: &Session) -> anyhow::Result<WorkerCommand> {
    let config = session.config();
    let exe = std::env::current_exe().context("cannot locate the scaredc binary")?;
    let pipeline = std::path::absolute(&config.path)
        .with_context(|| format!("cannot resolve {}", config.path.display()))?;
    let prefix: Vec<String> = [
        exe.as_path(),
        Path::new("-p"),
        &pipeline,
        Path::new("--dataset"),
        &config.dataset,
        Path::new("--out"),
        &config.out,
        Path::new("--cache"),
        &config.cache,
    ]
    .iter()
    .map(|p| p.to_string_lossy().into_owned())
    .collect();
    Ok(WorkerCommand::new(move |task, key| {
        let mut argv = prefix.clone();
        argv.extend([
            "exec-task".to_string(),
            task.as_str().to_string(),
            "--key".to_string(),
            key.to_hex(),
        ]);
        argv
    }))
}
