//! The release report as one self-contained HTML page (`REPORT/index.html`):
//! the paper's headline and per-keyframe tables (SCARED-C, Tables 1 and 4),
//! and per sequence the registration ladder, the scale diagnostics (the
//! ratio histogram of eq. 1 at the keyframe's points), the per-frame label
//! quality and stereo EPE, excluded frames, thumbnails of overlays and error
//! maps, and the sequences that did not make it.
//!
//! No script, no network: plots are inline SVG ([`svg`]), links are
//! relative to the page, the CSS is inline with a print stylesheet. Every
//! figure links to the provenance of the file it shows (the caller says
//! where: the release's RO-Crate preview). The readers here take views of the
//! upstream JSON files with only the fields the page shows, so the page does
//! not break when a stage adds a field.

pub mod page;
pub mod svg;

use std::fmt::Write as _;
use std::path::Path;

use serde::Deserialize;

use crate::domain::formats::error::FormatError;
use crate::domain::reproject::release::FrameLog;
use crate::domain::witness::CalibrationRecord;

/// One row of a stereo table (metrics `None` where nothing was evaluated).
#[derive(Clone, Debug, PartialEq)]
pub struct TableRow {
    pub sequence: Option<String>,
    pub variant: String,
    pub epe: Option<f64>,
    pub abs_rel: Option<f64>,
    /// Fractions in [0, 1].
    pub delta1: Option<f64>,
    pub rmse: Option<f64>,
    pub bad3: Option<f64>,
    pub rmse_mm: Option<f64>,
    pub mae_mm: Option<f64>,
    pub pixels: u64,
    pub frames: usize,
}

/// `registration.json` as the report shows it.
#[derive(Clone, Debug, Deserialize)]
pub struct Registration {
    pub registered: Vec<u32>,
    #[serde(default)]
    pub excluded: Vec<serde_json::Value>,
    pub winner: Option<usize>,
    pub attempts: Vec<Attempt>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Attempt {
    pub name: String,
    pub outcome: serde_json::Value,
}

/// `scale.json` as the report shows it.
#[derive(Clone, Debug, Deserialize)]
pub struct Scale {
    pub scale: f64,
    pub diagnostics: ScaleDiagnostics,
}

#[derive(Clone, Debug, Deserialize)]
pub struct ScaleDiagnostics {
    pub points_observed: usize,
    pub points_used: usize,
    pub ratios: Option<Ratios>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Ratios {
    pub relative_spread: f64,
    pub bootstrap_std_error: f64,
    pub p05: f64,
    pub p95: f64,
    pub histogram: Option<Histogram>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Histogram {
    pub lo: f64,
    pub hi: f64,
    pub counts: Vec<usize>,
}

/// Per-frame stereo EPE of one variant, read from `metrics.json`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameSeries {
    pub points: Vec<(u32, f64)>,
    /// Frames excluded from the evaluation (low ground-truth coverage).
    pub excluded: Vec<u32>,
}

/// Reads a JSON view, naming the file on error.
pub fn read_view<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| FormatError::invalid(path, e.to_string()))
}

/// The per-frame disparity EPE of `variant` in an eval `metrics.json`.
pub fn read_epe(path: &Path, variant: &str) -> Result<FrameSeries, FormatError> {
    let v: serde_json::Value = read_view(path)?;
    let d = &v["variants"][variant]["disparity"];
    let frame_no = |f: &serde_json::Value| -> Option<u32> {
        match f {
            serde_json::Value::String(s) => s.parse().ok(),
            serde_json::Value::Number(n) => n.as_u64().map(|n| n as u32),
            _ => None,
        }
    };
    let mut s = FrameSeries::default();
    for f in d["frames"].as_array().into_iter().flatten() {
        if let (Some(i), Some(e)) = (frame_no(&f["frame"]), f["metrics"]["epe"].as_f64()) {
            s.points.push((i, e));
        }
    }
    for f in d["excluded"].as_array().into_iter().flatten() {
        if let Some(i) = frame_no(&f["frame"]).or_else(|| frame_no(f)) {
            s.excluded.push(i);
        }
    }
    Ok(s)
}

/// One thumbnail in a sequence's strip.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    /// "overlay 000005", "error map 000005".
    pub caption: String,
    /// Out-tree-relative paths of the full image and its thumbnail.
    pub full: String,
    pub thumb: String,
}

/// Everything the page shows about one sequence (`None`: no such result).
#[derive(Clone, Debug, Default)]
pub struct SequenceSection {
    pub sequence: String,
    pub registration: Option<(Registration, String)>,
    pub scale: Option<(Scale, String)>,
    pub frame_log: Option<(FrameLog, String)>,
    /// The calibration check of the keyframe pair, and its `keyframe.json`.
    pub calibration: Option<(CalibrationRecord, String)>,
    /// EPE of the original and corrected labels, and the metrics file.
    pub epe: Option<(FrameSeries, FrameSeries, String)>,
    pub figures: Vec<Figure>,
    /// Why it is incomplete: one line per failed or refused task.
    pub causes: Vec<String>,
    /// Frames published (as the paper counts them) and the SCARED-C
    /// paper's count or why there is none (`summary::paper_count`).
    pub counts: Option<(usize, String)>,
}

/// The whole page.
pub struct Report {
    pub title: String,
    /// The headline (pooled) and per-keyframe tables, with the files they come from.
    pub headline: Vec<TableRow>,
    pub per_keyframe: Vec<TableRow>,
    pub tables_file: String,
    pub per_keyframe_file: String,
    pub sequences: Vec<SequenceSection>,
}

/// The tables as shown, from the report's rows.
impl From<&crate::domain::report::TableRow> for TableRow {
    fn from(r: &crate::domain::report::TableRow) -> Self {
        TableRow {
            sequence: r.sequence.clone(),
            variant: r.variant.name().to_string(),
            epe: r.epe,
            abs_rel: r.abs_rel,
            delta1: r.delta1,
            rmse: r.rmse,
            bad3: r.bad3,
            rmse_mm: r.rmse_mm,
            mae_mm: r.mae_mm,
            pixels: r.pixels,
            frames: r.frames,
        }
    }
}

/// Downscales a PNG to at most `max_width` px wide (aspect kept), as PNG bytes.
pub fn thumbnail(path: &Path, max_width: u32) -> Result<Vec<u8>, FormatError> {
    let img = image::open(path).map_err(|e| FormatError::invalid(path, e.to_string()))?;
    let w = img.width().min(max_width).max(1);
    let h = ((img.height() as u64 * w as u64) / img.width().max(1) as u64).max(1) as u32;
    let small = img.resize_exact(w, h, image::imageops::FilterType::Triangle);
    let mut bytes = Vec::new();
    small
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|e| FormatError::invalid(path, e.to_string()))?;
    Ok(bytes)
}

pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.digits$}"))
}

fn pct(v: Option<f64>) -> String {
    v.map_or("–".to_string(), |v| format!("{:.1}", 100.0 * v))
}

const CSS: &str = "body{font:14px/1.45 system-ui,sans-serif;color:#222;max-width:1240px;margin:0 auto;padding:0 16px}\
h1{font-size:24px}h2{font-size:19px;border-top:2px solid #ccc;padding-top:8px;margin-top:28px}h3{font-size:15px;margin:14px 0 4px}\
table{border-collapse:collapse;margin:6px 0;font-size:13px}th,td{border:1px solid #ccc;padding:2px 7px}td.n{text-align:right;font-variant-numeric:tabular-nums}\
th{background:#f2f2f2}td{overflow-wrap:anywhere}.grid{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}.grid>div{flex:1 1 380px;min-width:0}\
svg{max-width:100%;height:auto}.strip{display:flex;flex-wrap:wrap;gap:8px}figure{margin:0;font-size:12px}figure img{display:block;border:1px solid #ccc}\
.bad{color:#a00}.src{font-size:12px;color:#555}nav a{margin-right:10px}\
@media print{body{max-width:none;font-size:11px}nav{display:none}h2{break-before:page}.grid>div,figure,table{break-inside:avoid}a{color:inherit;text-decoration:none}}";

/// Renders the page. `href(rel)` turns an out-tree-relative path into a link
/// from the page; `provenance(rel)` links to the provenance of that file.
pub fn render(
    r: &Report,
    href: &dyn Fn(&str) -> String,
    provenance: &dyn Fn(&str) -> String,
) -> String {
    let mut h = String::new();
    let src = |h: &mut String, rel: &str| {
        let _ = write!(
            h,
            "<p class=\"src\">from <a href=\"{}\">{}</a> · <a href=\"{}\">provenance</a></p>",
            esc(&href(rel)),
            esc(rel),
            esc(&provenance(rel))
        );
    };
    let _ = write!(
        h,
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{}</title><style>{CSS}</style></head><body>\n<h1>{}</h1>\n<nav><a href=\"#headline\">Headline</a><a href=\"#per-keyframe\">Per keyframe</a>",
        esc(&r.title),
        esc(&r.title)
    );
    for s in &r.sequences {
        let _ = write!(
            h,
            "<a href=\"#{}\">{}</a>",
            anchor(&s.sequence),
            esc(&s.sequence)
        );
    }
    h.push_str("<a href=\"#incomplete\">Incomplete</a></nav>\n");

    h.push_str(
        "<h2 id=\"headline\">Headline: stereo predictions against each label (pooled)</h2>\n",
    );
    table(&mut h, &r.headline, false);
    src(&mut h, &r.tables_file);
    h.push_str("<h2 id=\"per-keyframe\">Per keyframe</h2>\n");
    table(&mut h, &r.per_keyframe, true);
    src(&mut h, &r.per_keyframe_file);

    for s in &r.sequences {
        sequence(&mut h, s, href, provenance);
    }

    h.push_str("<h2 id=\"incomplete\">Incomplete sequences</h2>\n");
    let incomplete: Vec<&SequenceSection> = r
        .sequences
        .iter()
        .filter(|s| !s.causes.is_empty())
        .collect();
    if incomplete.is_empty() {
        h.push_str("<p>None: every sequence has its results.</p>\n");
    } else {
        h.push_str("<table id=\"incomplete-table\"><tr><th>Sequence</th><th>Why</th></tr>");
        for s in incomplete {
            let _ = write!(
                h,
                "<tr><td><a href=\"#{}\">{}</a></td><td>{}</td></tr>",
                anchor(&s.sequence),
                esc(&s.sequence),
                s.causes
                    .iter()
                    .map(|c| esc(c))
                    .collect::<Vec<_>>()
                    .join("<br>")
            );
        }
        h.push_str("</table>\n");
    }
    h.push_str("</body></html>\n");
    h
}

fn anchor(seq: &str) -> String {
    format!("seq-{}", seq.replace('/', "-"))
}

fn table(h: &mut String, rows: &[TableRow], per_sequence: bool) {
    h.push_str("<table><tr>");
    if per_sequence {
        h.push_str("<th>Sequence</th>");
    }
    h.push_str(
        "<th>Labels</th><th>EPE (px) ↓</th><th>Abs. Rel. ↓</th><th>δ&lt;1.25 (%) ↑</th><th>RMSE (px) ↓</th>\
<th>Bad-3 (%) ↓</th><th>RMSE (mm) ↓</th><th>MAE (mm) ↓</th><th>Pixels</th><th>Frames</th></tr>",
    );
    for row in rows {
        h.push_str("<tr>");
        if per_sequence {
            let _ = write!(
                h,
                "<td>{}</td>",
                esc(row.sequence.as_deref().unwrap_or("mean"))
            );
        }
        let _ = write!(
            h,
            "<td>{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td>\
<td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td><td class=\"n\">{}</td></tr>",
            esc(&row.variant),
            num(row.epe, 3),
            num(row.abs_rel, 3),
            pct(row.delta1),
            num(row.rmse, 3),
            pct(row.bad3),
            num(row.rmse_mm, 2),
            num(row.mae_mm, 2),
            row.pixels,
            row.frames
        );
    }
    h.push_str("</table>\n");
}

fn sequence(
    h: &mut String,
    s: &SequenceSection,
    href: &dyn Fn(&str) -> String,
    provenance: &dyn Fn(&str) -> String,
) {
    let link = |rel: &str| {
        format!(
            "<p class=\"src\">from <a href=\"{}\">{}</a> · <a href=\"{}\">provenance</a></p>",
            esc(&href(rel)),
            esc(rel),
            esc(&provenance(rel))
        )
    };
    let _ = writeln!(
        h,
        "<h2 id=\"{}\">{}</h2>",
        anchor(&s.sequence),
        esc(&s.sequence)
    );
    for c in &s.causes {
        let _ = write!(h, "<p class=\"bad\">{}</p>", esc(c));
    }
    if let Some((published, paper)) = &s.counts {
        let _ = write!(
            h,
            "<p>published <b>{published}</b> frames (as the SCARED-C paper counts them); the paper's table: <b>{}</b></p>",
            esc(paper)
        );
    }
    if let Some((c, file)) = &s.calibration {
        let class = if c.passed { "src" } else { "bad" };
        let _ = write!(
            h,
            "<p class=\"{class}\">Calibration check (keyframe pair's stereo matches): {}</p>{}",
            esc(&c.describe()),
            link(file)
        );
    }
    h.push_str("<div class=\"grid\">");
    registration_panel(h, s, &link, href);
    scale_panel(h, s, &link);
    quality_panel(h, s, &link);
    epe_panel(h, s, &link);
    h.push_str("</div>\n");
    excluded_table(h, s);
    figure_strip(h, s, href, provenance);
}

/// The "from FILE · provenance" line under a panel.
type Link<'a> = &'a dyn Fn(&str) -> String;

/// The attempts of the registration and which won.
fn registration_panel(h: &mut String, s: &SequenceSection, link: Link, href: Link) {
    h.push_str("<div><h3>Registration</h3>");
    match &s.registration {
        Some((reg, file)) => {
            let total = reg.registered.len() + reg.excluded.len();
            let _ = write!(
                h,
                "<p>registered <b>{} of {}</b> frames; winner: {}</p><table><tr><th>#</th><th>Attempt</th><th>Outcome</th></tr>",
                reg.registered.len(),
                total,
                reg.winner
                    .and_then(|w| reg.attempts.get(w))
                    .map_or("none".to_string(), |a| esc(&a.name))
            );
            for (i, a) in reg.attempts.iter().enumerate() {
                let mark = if Some(i) == reg.winner { " ✔" } else { "" };
                let text = outcome_text(&a.outcome);
                let shown = truncated(&text, MAX_OUTCOME_CHARS);
                let log = log_of(&a.outcome).map_or(String::new(), |l| {
                    format!(" <a href=\"{}\">log</a>", esc(&href(&l)))
                });
                let _ = write!(
                    h,
                    "<tr><td class=\"n\">{i}</td><td>{}{mark}</td><td title=\"{}\">{}{log}</td></tr>",
                    esc(&a.name),
                    esc(&text),
                    esc(&shown)
                );
            }
            h.push_str("</table>");
            h.push_str(&link(file));
        }
        None => h.push_str("<p>no registration result</p>"),
    }
    h.push_str("</div>");
}

/// The scale with its ratio histogram.
fn scale_panel(h: &mut String, s: &SequenceSection, link: Link) {
    h.push_str("<div><h3>Scale (mm per model unit)</h3>");
    match &s.scale {
        Some((sc, file)) => {
            let d = &sc.diagnostics;
            let _ = write!(
                h,
                "<p>s = <b>{:.5}</b> from {} of {} points",
                sc.scale, d.points_used, d.points_observed
            );
            if let Some(r) = &d.ratios {
                let _ = write!(
                    h,
                    "; spread (p95−p5)/s = {:.4}; bootstrap s.e. = {:.2e}</p>",
                    r.relative_spread, r.bootstrap_std_error
                );
                if let Some(hist) = &r.histogram {
                    h.push_str(&svg::histogram(
                        hist.lo,
                        hist.hi,
                        &hist.counts,
                        &[(r.p05, "p5"), (sc.scale, "s"), (r.p95, "p95")],
                        "ratio metric / unscaled depth",
                    ));
                }
            } else {
                h.push_str("</p>");
            }
            h.push_str(&link(file));
        }
        None => h.push_str("<p>no scale result</p>"),
    }
    h.push_str("</div>");
}

/// The label quality per frame, corrected and original.
fn quality_panel(h: &mut String, s: &SequenceSection, link: Link) {
    h.push_str("<div><h3>Label quality (photometric score, 1 = perfect)</h3>");
    match &s.frame_log {
        Some((log, file)) => {
            let q = log.quality();
            let series =
                |pick: fn(&crate::domain::reproject::release::LabelQuality) -> Option<f64>| {
                    q.iter()
                        .filter_map(|(f, v)| pick(v).map(|y| (f.0 as f64, y)))
                        .collect::<Vec<_>>()
                };
            h.push_str(&svg::lines(
                &[
                    ("corrected", "#1b7837", series(|v| v.corrected)),
                    ("original", "#b2182b", series(|v| v.original)),
                ],
                "frame",
                "score",
            ));
            stereo_agreement_plot(h, log);
            h.push_str(&link(file));
        }
        None => h.push_str("<p>no frame log</p>"),
    }
    h.push_str("</div>");
}

/// Beside the photometric score: each frame's label / stereo depth
/// (median over its matches), corrected and original.
fn stereo_agreement_plot(h: &mut String, log: &FrameLog) {
    let s = &log.stereo_agreement;
    if s.is_empty() {
        return;
    }
    let series =
        |pick: fn(&crate::domain::reproject::stereo_agreement::FrameStereo) -> Option<f64>| {
            s.iter()
                .filter_map(|f| pick(f).map(|y| (f.frame.0 as f64, y)))
                .collect::<Vec<_>>()
        };
    h.push_str("<h3>Stereo agreement (label / the frame's own stereo depth, 1 = agree; frames are judged against the reference)</h3>");
    let mut lines = vec![
        (
            "corrected",
            "#1b7837",
            series(|f| f.corrected.map(|a| a.median_ratio)),
        ),
        (
            "original",
            "#b2182b",
            series(|f| f.original.map(|a| a.median_ratio)),
        ),
    ];
    // The sequence's reference as a level line across the measured frames:
    // a rig's common scale error moves it and the frames together.
    if let (Some(r), Some(first), Some(last)) = (log.stereo_reference, s.first(), s.last()) {
        let level = vec![
            (first.frame.0 as f64, r.median_ratio),
            (last.frame.0 as f64, r.median_ratio),
        ];
        lines.push(("reference", "#762a83", level));
    }
    h.push_str(&svg::lines(&lines, "frame", "label / stereo"));
}

/// The stereo EPE per frame, corrected and original.
fn epe_panel(h: &mut String, s: &SequenceSection, link: Link) {
    h.push_str("<div><h3>Stereo EPE per frame (px)</h3>");
    match &s.epe {
        Some((orig, corr, file)) => {
            let pts = |s: &FrameSeries| s.points.iter().map(|(f, e)| (*f as f64, *e)).collect();
            h.push_str(&svg::lines(
                &[
                    ("corrected", "#1b7837", pts(corr)),
                    ("original", "#b2182b", pts(orig)),
                ],
                "frame",
                "EPE (px)",
            ));
            h.push_str(&link(file));
        }
        None => h.push_str("<p>no stereo evaluation</p>"),
    }
    h.push_str("</div>");
}

/// The frames left out of the release and of the stereo evaluation, why.
fn excluded_table(h: &mut String, s: &SequenceSection) {
    let mut excluded: Vec<(String, String)> = Vec::new();
    if let Some((log, _)) = &s.frame_log {
        for (f, reason) in log.excluded() {
            excluded.push((f.to_string(), reason.to_string()));
        }
    }
    if let Some((orig, corr, _)) = &s.epe {
        let mut ev: Vec<u32> = orig
            .excluded
            .iter()
            .chain(&corr.excluded)
            .copied()
            .collect();
        ev.sort();
        ev.dedup();
        for f in ev {
            excluded.push((
                format!("{f:06}"),
                "stereo evaluation: ground truth covers too little of the image".to_string(),
            ));
        }
    }
    h.push_str("<h3>Excluded frames</h3>");
    if excluded.is_empty() {
        h.push_str("<p>none</p>");
    } else {
        h.push_str("<table><tr><th>Frame</th><th>Reason</th></tr>");
        for (f, r) in &excluded {
            let _ = write!(h, "<tr><td>{}</td><td>{}</td></tr>", esc(f), esc(r));
        }
        h.push_str("</table>");
    }
}

/// The thumbnails, each linking to its full figure and its provenance.
fn figure_strip(
    h: &mut String,
    s: &SequenceSection,
    href: &dyn Fn(&str) -> String,
    provenance: &dyn Fn(&str) -> String,
) {
    if !s.figures.is_empty() {
        h.push_str("<h3>Overlays (original | corrected) and error maps (original | corrected)</h3><div class=\"strip\">");
        for f in &s.figures {
            let _ = write!(
                h,
                "<figure><a href=\"{}\"><img src=\"{}\" alt=\"{}\"></a><figcaption>{} · <a href=\"{}\">provenance</a></figcaption></figure>",
                esc(&href(&f.full)),
                esc(&href(&f.thumb)),
                esc(&f.caption),
                esc(&f.caption),
                esc(&provenance(&f.full))
            );
        }
        h.push_str("</div>\n");
    }
}

/// An attempt's outcome is cut here in the table (a failed first attempt's
/// "no good initial image pair" reason ran under the scale histogram at
/// 1280 px); the cell's title and `registration.json`, linked under the
/// table, hold the whole text.
const MAX_OUTCOME_CHARS: usize = 90;

/// The log a failed attempt's reason names (`... (log logs/colmap/SEQ/attempt_K/mapper.log): ...`).
fn log_of(o: &serde_json::Value) -> Option<String> {
    let reason = o["reason"].as_str()?;
    let (_, rest) = reason.split_once("(log ")?;
    let (path, _) = rest.split_once(')')?;
    path.starts_with("logs/").then(|| path.to_string())
}

/// `text` cut to `max` characters, with "…" when it was longer.
fn truncated(text: &str, max: usize) -> String {
    if text.chars().count() <= max {
        return text.to_string();
    }
    let mut t: String = text.chars().take(max - 1).collect();
    t.push('…');
    t
}

/// One line for an attempt's outcome in `registration.json`.
fn outcome_text(o: &serde_json::Value) -> String {
    match o["outcome"].as_str() {
        Some("failed") => format!(
            "failed: {}",
            o["reason"]
                .as_str()
                .unwrap_or("")
                .lines()
                .next()
                .unwrap_or("")
        ),
        Some("judged") => {
            let f = &o["figures"];
            let v = &o["verdict"];
            let mut t = format!(
                "{} of {} registered, spread {}, {} points, reprojection {} px",
                f["registered"],
                f["frames"],
                f["scale_spread"]
                    .as_f64()
                    .map_or("–".into(), |x| format!("{x:.4}")),
                f["scale_points"],
                f["mean_reprojection_px"]
                    .as_f64()
                    .map_or("–".into(), |x| format!("{x:.2}"))
            );
            let passed =
                v["quality"].as_bool() == Some(true) && v["coverage"].as_bool() == Some(true);
            t.push_str(if passed { ": passed" } else { ": did not pass" });
            for r in v["reasons"].as_array().into_iter().flatten() {
                if let Some(r) = r.as_str() {
                    t.push_str("; ");
                    t.push_str(r);
                }
            }
            t
        }
        _ => o.to_string(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn long_outcomes_are_cut_with_an_ellipsis() {
        let long = "failed: no good initial image pair found, ".repeat(5);
        let t = truncated(&long, MAX_OUTCOME_CHARS);
        assert_eq!(t.chars().count(), MAX_OUTCOME_CHARS);
        assert!(t.ends_with('…') && long.starts_with(t.trim_end_matches('…')));
        assert_eq!(truncated("short", MAX_OUTCOME_CHARS), "short");
        let o = serde_json::json!({"outcome": "failed", "reason": "colmap exited with status 1 (log logs/colmap/d/a_0/mapper.log):\nmore"});
        assert_eq!(log_of(&o).as_deref(), Some("logs/colmap/d/a_0/mapper.log"));
        assert_eq!(log_of(&serde_json::json!({"reason": "no log"})), None);
    }

    use super::*;

    fn row(variant: &str) -> TableRow {
        TableRow {
            sequence: None,
            variant: variant.into(),
            epe: Some(0.1234),
            abs_rel: None,
            delta1: Some(0.5),
            rmse: None,
            bad3: None,
            rmse_mm: None,
            mae_mm: None,
            pixels: 7,
            frames: 1,
        }
    }

    #[test]
    fn page_has_tables_plots_and_escaped_causes() {
        let mut log = FrameLog::new();
        log.register(crate::domain::core::types::FrameIndex(0))
            .unwrap();
        log.exclude(crate::domain::core::types::FrameIndex(1), "not registered")
            .unwrap();
        let r = Report {
            title: "T".into(),
            headline: vec![row("original"), row("corrected")],
            per_keyframe: vec![],
            tables_file: "eval/headline.json".into(),
            per_keyframe_file: "eval/per_keyframe.json".into(),
            sequences: vec![
                SequenceSection {
                    sequence: "dataset_1/keyframe_1".into(),
                    frame_log: Some((log, "dataset_1/keyframe_1/frame_log.json".into())),
                    ..Default::default()
                },
                SequenceSection {
                    sequence: "dataset_6/keyframe_1".into(),
                    causes: vec!["colmap refused: <no matches>".into()],
                    ..Default::default()
                },
            ],
        };
        let page = render(&r, &|p| format!("../{p}"), &|p| format!("../prov.html#{p}"));
        assert!(page.contains("<td class=\"n\">0.123</td>"), "{page}");
        assert!(page.contains("<td class=\"n\">50.0</td>"));
        assert!(page.contains("not registered"));
        assert!(page.contains("colmap refused: &lt;no matches&gt;"));
        assert!(page.contains("href=\"../prov.html#dataset_1/keyframe_1/frame_log.json\""));
        assert!(page.contains("@media print"));
        assert!(!page.contains("<script"));
    }
}
