//! The `report` stage's HTML page (`REPORT/index.html`, REPORT the stage's
//! name): gathers, through the task's declared upstream files, what
//! `domain::report_html` shows, writes the thumbnails and the page.
//!
//! The page links every figure to its file's entry in the release's RO-Crate
//! preview (`ro-crate-preview.html`, written by the engine after the run):
//! provenance is release-level, so a cached report never shows a stale one.

use anyhow::Context;

use super::colmap::registration_json;
use super::eval::{error_map_png, metrics_json};
use super::reproject::overlay_path;
use super::scale::scale_json;
use crate::domain::release::FrameLog;
use crate::domain::report_html::{self as page, Figure, Report, SequenceSection};
use crate::domain::types::{FrameIndex, SequenceId};
use crate::engine::rocrate::{CRATE_PREVIEW, preview_anchor};
use crate::engine::task::{TaskContext, TaskId};

/// Width of the thumbnails in the strips (px).
const THUMB_WIDTH: u32 = 240;

/// The page of report stage `dir`, out-tree-relative.
pub fn index_html(dir: &str) -> String {
    format!("{dir}/index.html")
}

/// The upstream tasks of one sequence that completed (`None`: failed,
/// refused, skipped or absent), and why the others did not.
pub struct SequenceDeps {
    pub seq: SequenceId,
    pub colmap: Option<TaskId>,
    pub scale: Option<TaskId>,
    pub reproject: Option<TaskId>,
    pub eval: Option<TaskId>,
    pub causes: Vec<String>,
}

/// Writes `dir/index.html` and its thumbnails into the task's staging dir.
pub fn write_page(
    ctx: &TaskContext,
    dir: &str,
    eval: &str,
    headline: Vec<page::TableRow>,
    per_keyframe: Vec<page::TableRow>,
    deps: &[SequenceDeps],
) -> anyhow::Result<()> {
    let mut sequences = Vec::new();
    for d in deps {
        sequences.push(section(ctx, dir, eval, d)?);
    }
    let report = Report {
        title: "SCARED-C release report".to_string(),
        headline,
        per_keyframe,
        tables_file: crate::domain::report::headline_json(eval),
        per_keyframe_file: crate::domain::report::per_keyframe_json(eval),
        sequences,
    };
    let up = "../".repeat(dir.split('/').count());
    let href = |rel: &str| format!("{up}{rel}");
    let prov = |rel: &str| format!("{up}{CRATE_PREVIEW}#{}", preview_anchor(rel));
    let html = page::render(&report, &href, &prov);
    let path = ctx.out_dir().join(index_html(dir));
    std::fs::create_dir_all(path.parent().expect("page dir"))?;
    std::fs::write(&path, html).with_context(|| format!("writing {}", path.display()))
}

fn section(
    ctx: &TaskContext,
    dir: &str,
    eval: &str,
    d: &SequenceDeps,
) -> anyhow::Result<SequenceSection> {
    let seq = &d.seq;
    let mut s = SequenceSection {
        sequence: seq.rel_dir(),
        causes: d.causes.clone(),
        ..Default::default()
    };
    if let Some(t) = &d.colmap {
        let rel = registration_json(seq);
        s.registration = Some((page::read_view(&ctx.upstream_file(t, &rel)?)?, rel));
    }
    if let Some(t) = &d.scale {
        let rel = scale_json(seq);
        s.scale = Some((page::read_view(&ctx.upstream_file(t, &rel)?)?, rel));
    }
    let mut frames: Vec<FrameIndex> = Vec::new();
    if let Some(t) = &d.reproject {
        let rel = super::reproject::frame_log_path(seq);
        let log = FrameLog::read(&ctx.upstream_file(t, &rel)?)?;
        for f in log.registered() {
            let o = overlay_path(seq, f);
            if ctx.upstream(t)?.contains_key(&o) {
                frames.push(f);
                let thumb = format!("{dir}/thumbs/{}/overlay_{}.png", seq.rel_dir(), f.0);
                write_thumb(ctx, &ctx.upstream_file(t, &o)?, &thumb)?;
                s.figures.push(Figure {
                    caption: format!("overlay, frame {}", f.0),
                    full: o,
                    thumb,
                });
            }
        }
        s.frame_log = Some((log, rel));
    }
    if let Some(t) = &d.eval {
        let rel = metrics_json(eval, seq);
        let path = ctx.upstream_file(t, &rel)?;
        s.epe = Some((
            page::read_epe(&path, "original")?,
            page::read_epe(&path, "corrected")?,
            rel,
        ));
        let manifest = ctx.upstream(t)?;
        let mut maps: Vec<(u32, String)> = manifest
            .keys()
            .filter_map(|p| {
                let f: u32 = p
                    .strip_prefix(&format!("{}/{eval}/error_map_", seq.rel_dir()))?
                    .strip_suffix(".png")?
                    .parse()
                    .ok()?;
                (error_map_png(eval, seq, FrameIndex(f)) == *p).then(|| (f, p.clone()))
            })
            .collect();
        maps.sort();
        for (f, p) in maps {
            let thumb = format!("{dir}/thumbs/{}/error_map_{f}.png", seq.rel_dir());
            write_thumb(ctx, &ctx.upstream_file(t, &p)?, &thumb)?;
            s.figures.push(Figure {
                caption: format!("error map, frame {f}"),
                full: p,
                thumb,
            });
        }
    }
    Ok(s)
}

fn write_thumb(ctx: &TaskContext, full: &std::path::Path, rel: &str) -> anyhow::Result<()> {
    let bytes = page::thumbnail(full, THUMB_WIDTH)?;
    let path = ctx.out_dir().join(rel);
    std::fs::create_dir_all(path.parent().expect("thumb dir"))?;
    std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))
}
