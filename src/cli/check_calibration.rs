//! `scaredc check-calibration`: the stereo witness on one pair and one
//! calibration, for a user to run before trusting a dataset (issue 24).
//!
//! Rectifies the pair with the calibration (Bouguet as OpenCV's
//! `stereoRectify` with alpha 0, the usual choice for SCARED: every
//! rectified pixel valid), matches corners along the rows with a vertical
//! search ([`crate::domain::witness`]) and reports the matches' vertical
//! offset, disparity and depth; with `--depth`, the agreement of the
//! keyframe's structured-light depth with the stereo depth. Exit status 0
//! when the checks pass, 1 when they fail (the figures and the reasons are
//! printed either way), 2 when the inputs cannot be read.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use serde::Serialize;

use super::args::CheckCalibrationArgs;
use super::output::{emit, json_line};
use crate::domain::raster_io::read_rgb_png;
use crate::domain::rectify::{RectifyOptions, RectifyScaling};
use crate::domain::scared::read_keyframe_depth;
use crate::domain::witness::{
    Agreement, CalibrationThresholds, CalibrationVerdict, LabelGrid, RectifiedRig, ScanEvidence,
    StereoWitness, WitnessFrame, WitnessSummary, check_calibration, label_agreement, read_rig,
};

/// What `--json` prints.
#[derive(Serialize)]
struct Report {
    calibration: PathBuf,
    left: PathBuf,
    right: PathBuf,
    depth: Option<PathBuf>,
    size: (u32, u32),
    rectification: RigFigures,
    summary: WitnessSummary,
    /// Scan / stereo, with `--depth`.
    scan: Option<Agreement>,
    thresholds: CalibrationThresholds,
    verdict: CalibrationVerdict,
}

#[derive(Serialize)]
struct RigFigures {
    alpha: f64,
    focal_px: f64,
    baseline_mm: f64,
}

impl RigFigures {
    fn of(rig: &RectifiedRig) -> Self {
        RigFigures {
            alpha: ALPHA,
            focal_px: rig.focal_px,
            baseline_mm: rig.baseline_mm,
        }
    }
}

/// OpenCV's `alpha` of the rectification (module doc).
const ALPHA: f64 = 0.0;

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
    let left = read_rgb_png(&a.left)?;
    let right = read_rgb_png(&a.right)?;
    anyhow::ensure!(
        (left.width, left.height) == (right.width, right.height),
        "{} is {}x{} but {} is {}x{}",
        a.left.display(),
        left.width,
        left.height,
        a.right.display(),
        right.width,
        right.height
    );
    let calib = read_rig(&a.calibration, left.width, left.height)?;
    let options = RectifyOptions {
        scaling: RectifyScaling::Alpha(ALPHA),
        ..RectifyOptions::default()
    };
    let witness = StereoWitness::new(&calib, &options)
        .with_context(|| format!("cannot use the calibration {}", a.calibration.display()))?;
    let frame = witness.measure(&left, &right).with_context(|| {
        format!(
            "cannot match {} with {}",
            a.left.display(),
            a.right.display()
        )
    })?;
    let scan = match &a.depth {
        Some(p) => Some(scan_agreement(&frame, p, (left.width, left.height))?),
        None => None,
    };
    let evidence = match &scan {
        Some(a) => ScanEvidence::Scan(a.as_ref()),
        None => ScanEvidence::None,
    };
    let verdict = check_calibration(&frame, evidence, &thresholds);
    if let Some(path) = &a.matches {
        write_matches(path, &frame)?;
    }
    let report = Report {
        calibration: a.calibration.clone(),
        left: a.left.clone(),
        right: a.right.clone(),
        depth: a.depth.clone(),
        size: (left.width, left.height),
        rectification: RigFigures::of(&frame.rig),
        summary: frame.summary,
        scan: scan.flatten(),
        thresholds,
        verdict,
    };
    let code = if report.verdict.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    };
    let scan_missing = a.depth.is_some() && report.scan.is_none();
    emit(code, |out| {
        if a.json {
            json_line(out, &report)
        } else {
            print_report(out, &report, scan_missing)
        }
    })
}

/// The scan's agreement, `Some(None)` when no match has a scan depth.
fn scan_agreement(
    frame: &WitnessFrame,
    path: &Path,
    size: (u32, u32),
) -> anyhow::Result<Option<Agreement>> {
    let xyz = read_keyframe_depth(path)?;
    anyhow::ensure!(
        (xyz.width, xyz.height) == size,
        "{} is {}x{}, the images are {}x{}",
        path.display(),
        xyz.width,
        xyz.height,
        size.0,
        size.1
    );
    Ok(label_agreement(frame, LabelGrid::LeftXyz(&xyz)))
}

/// Every match as CSV, in the frame's (v, u) order.
fn write_matches(path: &Path, frame: &WitnessFrame) -> anyhow::Result<()> {
    let mut text = String::from("u,v,disparity,dy,score,depth_mm\n");
    for m in &frame.matches {
        let depth = m.depth_mm.map_or(String::new(), |z| format!("{z:.4}"));
        text += &format!(
            "{},{},{:.4},{:.4},{:.4},{depth}\n",
            m.u, m.v, m.disparity, m.dy, m.score
        );
    }
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("-".to_string(), |v| format!("{v:+.digits$}"))
}

fn print_report(out: &mut dyn Write, r: &Report, scan_missing: bool) -> anyhow::Result<()> {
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
        opt(s.median_dy, 3),
        s.median_abs_dy.map_or("-".into(), |v| format!("{v:.3}")),
        r.verdict.dy_limit_px,
        s.dy_spread.map_or("-".into(), |v| format!("{v:.3}"))
    )?;
    writeln!(
        out,
        "disparity    median {} px, depth median {} mm",
        s.median_disparity.map_or("-".into(), |v| format!("{v:.2}")),
        s.median_depth_mm.map_or("-".into(), |v| format!("{v:.2}"))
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
    } else if scan_missing {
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
