//! Hand-written inline SVG for the report's two plot kinds (a line plot over
//! the frame index, a histogram with marked values). Two small functions
//! beat a plotting crate here: no fonts to embed, no dependency, and the
//! output is plain, deterministic text (see docs/ARCHITECTURE.md).

use std::fmt::Write as _;

use super::esc;

const W: f64 = 460.0;
const H: f64 = 220.0;
const LEFT: f64 = 52.0;
const RIGHT: f64 = 12.0;
const TOP: f64 = 12.0;
const BOTTOM: f64 = 40.0;

/// A round step for about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    if span.is_nan() || span <= 0.0 {
        return 1.0;
    }
    let raw = span / n;
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    mag * if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    let digits = (-step.log10().floor()).max(0.0) as usize;
    format!("{v:.digits$}")
}

struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0).max(f64::MIN_POSITIVE) * (W - LEFT - RIGHT)
    }
    fn py(&self, y: f64) -> f64 {
        H - BOTTOM - (y - self.y0) / (self.y1 - self.y0).max(f64::MIN_POSITIVE) * (H - TOP - BOTTOM)
    }

    /// Axes, ticks and labels.
    fn axes(&self, s: &mut String, xlabel: &str, ylabel: &str) {
        let _ = write!(
            s,
            "<rect x=\"{LEFT}\" y=\"{TOP}\" width=\"{}\" height=\"{}\" fill=\"none\" stroke=\"#999\"/>",
            W - LEFT - RIGHT,
            H - TOP - BOTTOM
        );
        let xs = tick_step(self.x1 - self.x0, 6.0);
        let mut t = (self.x0 / xs).ceil() * xs;
        while t <= self.x1 + xs * 1e-9 {
            let x = self.px(t);
            let _ = write!(
                s,
                "<line x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#999\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                H - BOTTOM,
                H - BOTTOM + 4.0,
                H - BOTTOM + 16.0,
                fmt_tick(t, xs)
            );
            t += xs;
        }
        let ys = tick_step(self.y1 - self.y0, 5.0);
        let mut t = (self.y0 / ys).ceil() * ys;
        while t <= self.y1 + ys * 1e-9 {
            let y = self.py(t);
            let _ = write!(
                s,
                "<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{LEFT}\" y2=\"{y:.1}\" stroke=\"#999\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                LEFT - 4.0,
                LEFT - 6.0,
                y + 4.0,
                fmt_tick(t, ys)
            );
            t += ys;
        }
        let _ = write!(
            s,
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\
<text transform=\"translate(12 {:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
            LEFT + (W - LEFT - RIGHT) / 2.0,
            H - 6.0,
            esc(xlabel),
            TOP + (H - TOP - BOTTOM) / 2.0,
            esc(ylabel)
        );
    }
}

fn open(s: &mut String, label: &str) {
    let _ = write!(
        s,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" viewBox=\"0 0 {W} {H}\" width=\"{W}\" height=\"{H}\" role=\"img\" aria-label=\"{}\" font-size=\"11\" font-family=\"sans-serif\">",
        esc(label)
    );
}

/// One line: name, colour, points.
pub type Series<'a> = (&'a str, &'a str, Vec<(f64, f64)>);

/// A line plot of named series, with a legend.
pub fn lines(series: &[Series], xlabel: &str, ylabel: &str) -> String {
    let all: Vec<(f64, f64)> = series.iter().flat_map(|s| s.2.iter().copied()).collect();
    let mut s = String::new();
    open(&mut s, ylabel);
    if all.is_empty() {
        let _ = write!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">no data</text></svg>",
            W / 2.0,
            H / 2.0
        );
        return s;
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in &all {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.08).max(1e-3);
    let f = Frame {
        x0,
        x1,
        y0: y0 - pad,
        y1: y1 + pad,
    };
    f.axes(&mut s, xlabel, ylabel);
    for (i, (name, colour, pts)) in series.iter().enumerate() {
        let path: Vec<String> = pts
            .iter()
            .map(|(x, y)| format!("{:.1},{:.1}", f.px(*x), f.py(*y)))
            .collect();
        let _ = write!(
            s,
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.8\" points=\"{}\"/>",
            path.join(" ")
        );
        for p in &path {
            let (x, y) = p.split_once(',').expect("point");
            let _ = write!(
                s,
                "<circle cx=\"{x}\" cy=\"{y}\" r=\"2.2\" fill=\"{colour}\"/>"
            );
        }
        let ly = TOP + 12.0 + 14.0 * i as f64;
        let _ = write!(
            s,
            "<line x1=\"{:.1}\" y1=\"{ly:.1}\" x2=\"{:.1}\" y2=\"{ly:.1}\" stroke=\"{colour}\" stroke-width=\"2\"/><text x=\"{:.1}\" y=\"{:.1}\">{}</text>",
            W - RIGHT - 92.0,
            W - RIGHT - 76.0,
            W - RIGHT - 72.0,
            ly + 4.0,
            esc(name)
        );
    }
    s.push_str("</svg>");
    s
}

/// A histogram of `counts` in equal bins over [lo, hi], with vertical marks.
pub fn histogram(
    lo: f64,
    hi: f64,
    counts: &[usize],
    marks: &[(f64, &str)],
    xlabel: &str,
) -> String {
    let mut s = String::new();
    open(&mut s, xlabel);
    let top = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let hi = if hi > lo { hi } else { lo + 1e-9 };
    let f = Frame {
        x0: lo,
        x1: hi,
        y0: 0.0,
        y1: top * 1.08,
    };
    f.axes(&mut s, xlabel, "points");
    let width = (hi - lo) / counts.len().max(1) as f64;
    for (i, c) in counts.iter().enumerate() {
        let a = f.px(lo + width * i as f64);
        let b = f.px(lo + width * (i + 1) as f64);
        let y = f.py(*c as f64);
        let _ = write!(
            s,
            "<rect x=\"{a:.1}\" y=\"{y:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#4393c3\"/>",
            (b - a - 0.5).max(0.5),
            (H - BOTTOM - y).max(0.0)
        );
    }
    for (v, name) in marks {
        if *v < lo || *v > hi {
            continue;
        }
        let x = f.px(*v);
        let _ = write!(
            s,
            "<line x1=\"{x:.1}\" y1=\"{TOP}\" x2=\"{x:.1}\" y2=\"{:.1}\" stroke=\"#b2182b\" stroke-dasharray=\"3 2\"/><text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\" fill=\"#b2182b\">{}</text>",
            H - BOTTOM,
            TOP + 10.0,
            esc(name)
        );
    }
    s.push_str("</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round() {
        assert_eq!(tick_step(10.0, 5.0), 2.0);
        assert_eq!(tick_step(0.03, 6.0), 0.005);
        assert_eq!(fmt_tick(0.25, 0.05), "0.25");
    }

    #[test]
    fn plots_hold_one_element_per_point_and_bin() {
        let l = lines(
            &[("a", "#000", vec![(0.0, 1.0), (1.0, 2.0), (2.0, 1.5)])],
            "frame",
            "y",
        );
        assert_eq!(l.matches("<circle").count(), 3);
        assert!(l.starts_with("<svg") && l.ends_with("</svg>"));
        let h = histogram(1.0, 2.0, &[1, 5, 2], &[(1.5, "s"), (9.0, "off")], "ratio");
        assert_eq!(h.matches("fill=\"#4393c3\"").count(), 3);
        assert!(h.contains(">s</text>") && !h.contains(">off</text>"));
        assert!(lines(&[], "x", "y").contains("no data"));
    }
}
