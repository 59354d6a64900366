//! `scaredc stereo` and `scaredc eval-disparity`: the built-in matcher on one
//! rectified pair, and the disparity metrics of one prediction, for checking
//! a stereo model by hand (the `eval` stage does both per sequence).

use std::path::Path;
use std::process::ExitCode;

use anyhow::Context;

use super::args::StereoArgs;
use super::output::{emit, json_line};
use crate::domain::core::luma::grey_from_rgb;
use crate::domain::eval::SgmOptions;
use crate::domain::eval::metrics::evaluate_disparity_files;
use crate::domain::formats::disparity_files::{DisparityFormat, write_disparity};
use crate::domain::matcher::read_png_rgb;
use crate::domain::matcher::sgm::sgm_disparity;

pub fn stereo(a: &StereoArgs) -> anyhow::Result<ExitCode> {
    // Refuse a bad output name before the matching work.
    DisparityFormat::of(&a.out)?;
    let left = read_png_rgb(&a.left)?;
    let right = read_png_rgb(&a.right)?;
    let options = SgmOptions {
        max_disp: a.max_disp,
        scale: a.scale,
        ..SgmOptions::default()
    };
    let params = options.resolve(left.width);
    let disparity = sgm_disparity(&grey_from_rgb(&left), &grey_from_rgb(&right), &params)
        .with_context(|| {
            format!(
                "cannot match {} with {}",
                a.left.display(),
                a.right.display()
            )
        })?;
    write_disparity(&a.out, &disparity)?;
    let matched = disparity.data.iter().filter(|&&d| d > 0.0).count();
    eprintln!(
        "wrote {} ({}x{}, max_disp {}, scale {}): {} of {} pixels matched",
        a.out.display(),
        disparity.width,
        disparity.height,
        params.max_disp,
        params.scale,
        matched,
        disparity.data.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// Prints the metrics; exit status 1 when no pixel could be evaluated.
pub fn eval_disparity(pred: &Path, gt: &Path, json: bool) -> anyhow::Result<ExitCode> {
    let r = evaluate_disparity_files(pred, gt)?;
    if r.metrics.is_none() {
        eprintln!("no pixel has both a valid prediction and valid ground truth");
    }
    let code = if r.metrics.is_none() {
        ExitCode::from(1)
    } else {
        ExitCode::SUCCESS
    };
    emit(code, |out| {
        if json {
            return json_line(out, &r);
        }
        writeln!(
            out,
            "{} vs {}: {} of {} ground-truth pixels evaluated (coverage {:.1} %, density {:.1} %)",
            pred.display(),
            gt.display(),
            r.evaluated_pixels,
            r.gt_pixels,
            100.0 * r.gt_coverage,
            100.0 * r.prediction_density
        )?;
        if let Some(m) = &r.metrics {
            writeln!(out, "EPE        {:.4} px", m.epe)?;
            writeln!(out, "RMSE       {:.4} px", m.rmse)?;
            writeln!(out, "Bad-1      {:.2} %", 100.0 * m.bad1)?;
            writeln!(out, "Bad-2      {:.2} %", 100.0 * m.bad2)?;
            writeln!(out, "Bad-3      {:.2} %", 100.0 * m.bad3)?;
            writeln!(out, "D1 (KITTI) {:.2} %", 100.0 * m.d1_kitti)?;
        }
        Ok(())
    })
}
