//! `ro-crate-preview.html`: per task execution what it ran with, read and
//! made, by part. A series is one line (pattern, count, size, first and
//! last file); a single file one line with its hashes. Every group of
//! files has an anchor, [`super::preview_anchor`] of any of its paths; the
//! files of a small numbered group (under [`super::parts::SERIES_MIN`])
//! have their own too. The parts a task read link to theirs, so the
//! provenance of any file can be walked up.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use super::entities::action_id;
use super::model::{Release, ReleaseFile, Section};
use super::parts::{Part, group_label, split};
use super::sha;
use super::{CRATE_METADATA, SHA256SUMS, WORKFLOW_FILE, preview_anchor};

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Element ids already used: a group made or read by several tasks is
/// anchored once, in the first task's section.
#[derive(Default)]
struct Ids(BTreeSet<String>);

impl Ids {
    /// ` id="…"` the first time `anchor` is seen, else nothing.
    fn attr(&mut self, anchor: String) -> String {
        if self.0.contains(&anchor) {
            String::new()
        } else {
            let a = format!(" id=\"{}\"", esc(&anchor));
            self.0.insert(anchor);
            a
        }
    }
}

pub(super) fn render(release: &Release, version: &str, commit: &str) -> String {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>Release provenance</title>\
<style>body{{font:14px/1.4 sans-serif;max-width:1200px;margin:1em auto;padding:0 1em}}\
code,td{{font-family:monospace;font-size:12px}}section{{border-top:1px solid #ccc;margin-top:1em}}\
li:target,tr:target{{background:#ffe9a8}}table{{border-collapse:collapse}}td{{padding:1px 6px;vertical-align:top}}\
@media print{{section{{break-inside:avoid}}}}</style></head><body>\n\
<h1>Release provenance</h1>\n<p>The human-readable view of <a href=\"{CRATE_METADATA}\">{CRATE_METADATA}</a> \
(Workflow Run Crate); checksums of every file in <a href=\"{SHA256SUMS}\">{SHA256SUMS}</a>; built with \
<a href=\"{WORKFLOW_FILE}\">{WORKFLOW_FILE}</a> by scaredc {} (git {}). A numbered series of files \
(per-frame files) is one line; <code>scaredc provenance FILE</code> gives any one file's record.</p>\n",
        esc(version),
        esc(commit)
    );
    let mut ids = Ids::default();
    for s in &release.sections {
        section(&mut h, s, release, &mut ids);
    }
    h.push_str("</body></html>\n");
    h
}

/// The table of a task execution: stage, key, run, tools, params, commands.
fn header(h: &mut String, s: &Section) {
    let r = s.rec;
    let task = r.key.task.to_string();
    let _ = write!(
        h,
        "<section id=\"{}\"><h2>task {}</h2>\n<table>\
<tr><td>stage</td><td>{} (version {})</td></tr>\
<tr><td>key</td><td>{}</td></tr><tr><td>ran</td><td>{} to {} on {}</td></tr>",
        esc(&action_id(&task)[1..]),
        esc(&task),
        esc(&r.key.stage),
        r.key.version,
        r.key_hash,
        esc(&r.run.started),
        esc(&r.run.ended),
        esc(&r.run.place())
    );
    for (t, v) in &r.key.tools {
        let _ = write!(h, "<tr><td>tool {}</td><td>{}</td></tr>", esc(t), esc(v));
    }
    let _ = write!(
        h,
        "<tr><td>params</td><td>{}</td></tr>",
        esc(&r.key.params.to_string())
    );
    for (n, rp) in &r.key.resolved {
        let _ = write!(
            h,
            "<tr><td>auto {}</td><td>{} ({})</td></tr>",
            esc(n),
            esc(&rp.value.to_string()),
            esc(&rp.because)
        );
    }
    if let Some(reason) = &r.refused {
        let _ = write!(h, "<tr><td>refused</td><td>{}</td></tr>", esc(reason));
    }
    for c in &r.run.commands {
        let _ = write!(
            h,
            "<tr><td>command</td><td>{}</td></tr>",
            esc(&c.argv.join(" "))
        );
    }
    h.push_str("</table>\n");
}

fn section(h: &mut String, s: &Section, release: &Release, ids: &mut Ids) {
    header(h, s);
    h.push_str("<h3>read</h3><ul>");
    for (part, read) in &s.inputs {
        match part {
            Part::File(rel) => {
                let hash = release.input_blake3(rel);
                let _ = write!(
                    h,
                    "<li>dataset <code>{}</code> blake3 {}</li>",
                    esc(rel),
                    &hash[..hash.len().min(12)]
                );
            }
            Part::Series { .. } => {
                let _ = write!(
                    h,
                    "<li>dataset <code>{}</code>: {} files</li>",
                    esc(&part.label()),
                    read.len()
                );
            }
        }
    }
    for part in &s.reads {
        let label = part.label();
        let _ = write!(
            h,
            "<li><a href=\"#{}\">{}</a></li>",
            esc(&preview_anchor(&label)),
            esc(&label)
        );
    }
    h.push_str("</ul>\n<h3>made</h3><ul>");
    made(h, s, release, ids);
    h.push_str("</ul></section>\n");
}

fn file_line(rel: &str, f: &ReleaseFile, id_attr: &str) -> String {
    format!(
        "<li{id_attr}><a href=\"{}\">{}</a> {} B, blake3 {}, sha256 {}</li>",
        esc(rel),
        esc(rel),
        f.size,
        &f.blake3.to_hex()[..12],
        &sha::hex(&f.sha256)[..12]
    )
}

/// The task's outputs: a series in one line; single files by group (a
/// numbered group's files under its anchor), each with its hashes.
fn made(h: &mut String, s: &Section, release: &Release, ids: &mut Ids) {
    // Group label -> the task's single files in it.
    let mut groups: BTreeMap<String, Vec<&str>> = BTreeMap::new();
    for (part, files) in &s.made {
        match part {
            Part::Series { dir, .. } => {
                let size: u64 = files.iter().map(|f| release.files[f].size).sum();
                let name = |m: Option<&&str>| m.map_or("", |m| split(m).1).to_string();
                let label = part.label();
                let _ = write!(
                    h,
                    "<li{}><a href=\"{}/\">{}</a>: {} files, {} to {}, {size} B</li>",
                    ids.attr(preview_anchor(&label)),
                    esc(dir),
                    esc(&label),
                    files.len(),
                    esc(&name(files.first())),
                    esc(&name(files.last()))
                );
            }
            Part::File(rel) => groups.entry(group_label(rel)).or_default().push(rel),
        }
    }
    for (label, files) in groups {
        match files.as_slice() {
            [one] => h.push_str(&file_line(
                one,
                &release.files[one],
                &ids.attr(preview_anchor(one)),
            )),
            many => {
                let _ = write!(
                    h,
                    "<li{}>{}: {} files<ul>",
                    ids.attr(preview_anchor(&label)),
                    esc(&label),
                    many.len()
                );
                for rel in many {
                    let attr = ids.attr(format!("f:{rel}"));
                    h.push_str(&file_line(rel, &release.files[rel], &attr));
                }
                h.push_str("</ul></li>");
            }
        }
    }
}
