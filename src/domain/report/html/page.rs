//! The report's HTML page as files (`REPORT/index.html` and its
//! thumbnails): each sequence's section assembled from what its completed
//! upstream tasks published ([`SequenceSources`], resolved by the `report`
//! stage), rendered by [`super::render`].
//!
//! The page links every figure to its file's entry in the release's RO-Crate
//! preview (the caller's `provenance` link, written by the engine after the
//! run): provenance is release-level, so a cached report never shows a
//! stale one.

use std::path::Path;

use anyhow::Context;

use super::{Figure, Report, SequenceSection, TableRow, read_epe, read_view, render, thumbnail};
use crate::domain::keyframe::release::KeyframeSummary;
use crate::domain::report::sources::{SequenceSources, Upstream, UpstreamFile};
use crate::domain::report::{headline_json, per_keyframe_json};
use crate::domain::reproject::release::FrameLog;

/// Width of the thumbnails in the strips (px).
const THUMB_WIDTH: u32 = 240;

/// The page of report stage `dir`, out-tree-relative.
pub(super) fn index_html(dir: &str) -> String {
    format!("{dir}/index.html")
}

/// Where the page goes and what it reports on.
#[derive(Clone, Copy, Debug)]
pub struct PageJob<'a> {
    /// The out tree (the task's staging dir).
    pub out: &'a Path,
    /// The page's directory (the report stage's name).
    pub dir: &'a str,
    /// The eval stage whose tables it shows.
    pub eval: &'a str,
}

/// Writes `dir/index.html` and its thumbnails. `provenance(rel)` is the
/// out-tree-relative link to a file's provenance.
pub fn write_page(
    job: &PageJob,
    headline: Vec<TableRow>,
    per_keyframe: Vec<TableRow>,
    sources: &[SequenceSources],
    provenance: &dyn Fn(&str) -> String,
) -> anyhow::Result<()> {
    // A dataset that carries its own ground truth is synthetic (real SCARED
    // has none): none of its sequences is SCARED's, refused ones included.
    let mut synthetic = false;
    for s in sources {
        if let Upstream::Done(e) = &s.eval {
            let v: serde_json::Value = read_view(&e.metrics.path)?;
            synthetic |= v["depth_vs_true"]
                .as_object()
                .is_some_and(|m| !m.is_empty());
        }
    }
    let mut sequences = Vec::new();
    for s in sources {
        sequences.push(section(job, s, synthetic)?);
    }
    let report = Report {
        title: "SCARED-C release report".to_string(),
        headline,
        per_keyframe,
        tables_file: headline_json(job.eval),
        per_keyframe_file: per_keyframe_json(job.eval),
        sequences,
    };
    let up = "../".repeat(job.dir.split('/').count());
    let href = |rel: &str| format!("{up}{rel}");
    let prov = |rel: &str| format!("{up}{}", provenance(rel));
    let html = render(&report, &href, &prov);
    let path = job.out.join(index_html(job.dir));
    std::fs::create_dir_all(path.parent().expect("page dir"))?;
    std::fs::write(&path, html).with_context(|| format!("writing {}", path.display()))
}

/// Why the sequence's tasks did not complete: one line each, sorted.
fn causes(s: &SequenceSources) -> Vec<String> {
    let mut causes: Vec<String> = [
        s.colmap.cause(),
        s.scale.cause(),
        s.reproject.cause(),
        s.eval.cause(),
    ]
    .into_iter()
    .flatten()
    .map(|c| c.line())
    .collect();
    causes.sort();
    causes.dedup();
    causes
}

fn section(job: &PageJob, s: &SequenceSources, synthetic: bool) -> anyhow::Result<SequenceSection> {
    let (dir, seq) = (job.dir, s.seq.rel_dir());
    let mut section = SequenceSection {
        sequence: seq.clone(),
        causes: causes(s),
        ..Default::default()
    };
    if let Upstream::Done(f) = &s.colmap {
        section.registration = Some((read_view(&f.path)?, f.rel.clone()));
    }
    if let Upstream::Done(f) = &s.scale {
        section.scale = Some((read_view(&f.path)?, f.rel.clone()));
    }
    if let Upstream::Done(r) = &s.reproject {
        let log = FrameLog::read(&r.frame_log.path)?;
        for f in log.registered() {
            if let Some(o) = r.overlays.get(&f) {
                let thumb = format!("{dir}/thumbs/{seq}/overlay_{}.png", f.0);
                let caption = format!("overlay, frame {}", f.0);
                section.figures.push(figure(job, o, thumb, caption)?);
            }
        }
        section.frame_log = Some((log, r.frame_log.rel.clone()));
    }
    if let Upstream::Done(k) = &s.keyframe {
        let summary: KeyframeSummary = crate::domain::core::json::read_json(&k.path)?;
        section.calibration = Some((summary.calibration_check, k.rel.clone()));
    }
    if let Upstream::Done(e) = &s.eval {
        let path = &e.metrics.path;
        let (original, corrected) = (read_epe(path, "original")?, read_epe(path, "corrected")?);
        section.epe = Some((original, corrected, e.metrics.rel.clone()));
        for (f, m) in &e.error_maps {
            let thumb = format!("{dir}/thumbs/{seq}/error_map_{}.png", f.0);
            let caption = format!("error map, frame {}", f.0);
            section.figures.push(figure(job, m, thumb, caption)?);
        }
    }
    let video = section
        .frame_log
        .as_ref()
        .map_or(0, |(l, _)| l.registered().len());
    let keyframe = usize::from(matches!(s.keyframe, Upstream::Done(_)));
    let (paper, note) = crate::domain::report::summary::paper_count(s.seq, synthetic);
    let paper = paper.map_or_else(|| note.unwrap_or_default(), |n| n.to_string());
    section.counts = Some((if video > 0 { video } else { keyframe }, paper));
    Ok(section)
}

/// Writes the thumbnail of `full` at `thumb` (out-tree-relative).
fn figure(
    job: &PageJob,
    full: &UpstreamFile,
    thumb: String,
    caption: String,
) -> anyhow::Result<Figure> {
    let bytes = thumbnail(&full.path, THUMB_WIDTH)?;
    let path = job.out.join(&thumb);
    std::fs::create_dir_all(path.parent().expect("thumb dir"))?;
    std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
    Ok(Figure {
        caption,
        full: full.rel.clone(),
        thumb,
    })
}
