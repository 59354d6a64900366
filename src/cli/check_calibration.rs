//! `scaredc check-calibration`: the stereo witness on one pair and one
//! calibration, for a user to run before trusting a dataset (issue 24;
//! [`crate::domain::witness::pair_check`] does the work, this prints it).
//!
//! Exit status 0 when the checks pass, 1 when they fail (the figures and the
//! reasons are printed either way), 2 when the inputs cannot be read.

use std::io::Write;
use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;

use super::args::CheckCalibrationArgs;
use super::output::{emit, json_line};
use crate::domain::witness::{CalibrationThresholds, PairCheck, check_pair_files};

fn thresholds(a: &CheckCalibrationArgs) -> anyhow::Result<CalibrationThresholds> {
    let mut t = CalibrationThresholds::default();
    if let Some(v) = a.max_abs_dy {
        anyhow::ensure!(
            v.is_finite() && v > 0.0,
            "--max-abs-dy must be positive, not {v}"
        );
        t.max_median_abs_dy_px = v;
    }
    if let Some(v) = a.max_scale_error {
        anyhow::ensure!(
            v.is_finite() && v > 0.0 && v < 100.0,
            "--max-scale-error must be a percentage in (0, 100), not {v}"
        );
        t.max_abs_log_ratio = (1.0 + v / 100.0).ln();
    }
    Ok(t)
}

pub fn check_calibration_cmd(a: &CheckCalibrationArgs) -> anyhow::Result<ExitCode> {
    let thresholds = thresholds(a)?;
    let check = check_pair_files(
        &a.calibration,
        &a.left,
        &a.right,
        a.depth.as_deref(),
        &thresholds,
    )?;
    if let Some(path) = &a.matches {
        write_matches(path, &check)?;
    }
    let code = if check.verdict.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    };
    emit(code, |out| {
        if a.json {
            json_line(out, &check)
        } else {
            print_report(out, &check)
        }
    })
}

/// Every match as CSV, in the frame's (v, u) order.
fn write_matches(path: &Path, check: &PairCheck) -> anyhow::Result<()> {
    let mut text = String::from("u,v,disparity,dy,score,depth_mm\n");
    for m in &check.frame.matches {
        let depth = m.depth_mm.map_or(String::new(), |z| format!("{z:.4}"));
        text += &format!(
            "{},{},{:.4},{:.4},{:.4},{depth}\n",
            m.u, m.v, m.disparity, m.dy, m.score
        );
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn fixed(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:.digits$}"))
}

fn print_report(out: &mut dyn Write, r: &PairCheck) -> anyhow::Result<()> {
    let s = &r.summary;
    writeln!(
        out,
        "{} on {} | {} ({}x{})",
        r.calibration.display(),
        r.left.display(),
        r.right.display(),
        r.size.0,
        r.size.1
    )?;
    writeln!(
        out,
        "rectified (alpha {}): focal {:.2} px, baseline {:.4} mm",
        r.rectification.alpha, r.rectification.focal_px, r.rectification.baseline_mm
    )?;
    writeln!(out, "matches      {} of {} corners", s.matches, s.corners)?;
    writeln!(
        out,
        "dy           median {} px, median |dy| {} px (limit {:.2}), spread {} px   (dy = y_right - y_left)",
        s.median_dy.map_or("-".into(), |v| format!("{v:+.3}")),
        fixed(s.median_abs_dy, 3),
        r.verdict.dy_limit_px,
        fixed(s.dy_spread, 3)
    )?;
    writeln!(
        out,
        "disparity    median {} px, depth median {} mm",
        fixed(s.median_disparity, 2),
        fixed(s.median_depth_mm, 2)
    )?;
    if let Some(a) = &r.scan {
        let (lo, hi) = r.verdict.ratio_limits;
        writeln!(
            out,
            "scan/stereo  {:.4} +- {:.4} (limits {lo:.4}-{hi:.4}), spread {:.2} %, {} samples",
            a.median_ratio,
            a.median_ratio_se,
            100.0 * a.log_spread,
            a.count
        )?;
    } else if r.depth.is_some() {
        writeln!(out, "scan/stereo  no match has a scan depth")?;
    }
    if r.verdict.passed {
        writeln!(out, "PASS")?;
    } else {
        for reason in &r.verdict.reasons {
            writeln!(out, "FAIL: {reason}")?;
        }
    }
    Ok(())
}
