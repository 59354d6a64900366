//! The stereo utility commands through the real binary: `scaredc stereo` on
//! a synthetic rectified pair, `scaredc eval-disparity` on hand-made files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use scaredc::domain::core::types::Grid;
use scaredc::domain::formats::disparity_files::{read_disparity, write_disparity};
use scaredc::domain::formats::rasters::write_rgb_png;

fn scaredc(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_scaredc"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("scaredc runs")
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Smooth texture (sum of sines at a few scales) with a little hashed noise.
fn texture(x: f64, y: f64) -> u8 {
    let waves = [
        (0.31, 0.17, 0.0),
        (0.13, -0.41, 1.0),
        (0.57, 0.23, 2.0),
        (-0.07, 0.09, 3.0),
        (0.91, -0.66, 4.0),
    ];
    let v: f64 = waves
        .iter()
        .map(|&(a, b, p)| (a * x + b * y + p).sin())
        .sum();
    let h = ((x as u64).wrapping_mul(73856093) ^ (y as u64).wrapping_mul(19349663)) % 7;
    (128.0 + 22.0 * v + h as f64).clamp(0.0, 255.0) as u8
}

const DISPARITY: u32 = 8;

/// A rectified pair of a fronto-parallel plane 8 px of disparity away: the
/// right image at x shows what the left shows at x + 8.
fn write_pair(dir: &Path) -> (PathBuf, PathBuf) {
    let (w, h) = (128u32, 80u32);
    let img = |shift: u32| {
        Grid::from_vec(
            w,
            h,
            (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .map(|(x, y)| [texture((x + shift) as f64, y as f64); 3])
                .collect(),
        )
    };
    let (l, r) = (dir.join("left.png"), dir.join("right.png"));
    write_rgb_png(&l, &img(0)).unwrap();
    write_rgb_png(&r, &img(DISPARITY)).unwrap();
    (l, r)
}

#[test]
fn stereo_matches_a_synthetic_pair_in_every_output_format() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path());
    let run = |out: &str| {
        let o = scaredc(
            dir.path(),
            &[
                "stereo",
                "left.png",
                "right.png",
                "--out",
                out,
                "--max-disp",
                "32",
            ],
        );
        assert!(o.status.success(), "{}", text(&o));
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("max_disp 32"),
            "{}",
            text(&o)
        );
        read_disparity(&dir.path().join(out)).unwrap()
    };
    let d = run("d.pfm");
    assert_eq!((d.width, d.height), (128, 80));
    // Away from the left border (no match there) and the image edges.
    let interior: Vec<f32> = (8..72)
        .flat_map(|y| (16..120).map(move |x| (x, y)))
        .map(|(x, y)| *d.get(x, y))
        .collect();
    let good = interior
        .iter()
        .filter(|&&v| (v - DISPARITY as f32).abs() < 1.0)
        .count();
    assert!(
        good as f64 > 0.95 * interior.len() as f64,
        "{good} of {} within 1 px",
        interior.len()
    );
    assert_eq!(run("d.tiff"), d);
    assert_eq!(run("d.exr"), d);
}

#[test]
fn stereo_refuses_an_unknown_output_format_and_a_missing_image() {
    let dir = tempfile::tempdir().unwrap();
    write_pair(dir.path());
    let o = scaredc(
        dir.path(),
        &["stereo", "left.png", "right.png", "--out", "d.png"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("d.png: unsupported disparity format"),
        "{}",
        text(&o)
    );
    let o = scaredc(
        dir.path(),
        &["stereo", "left.png", "nope.png", "--out", "d.pfm"],
    );
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("nope.png"), "{}", text(&o));
}

#[test]
fn eval_disparity_reports_known_errors() {
    let dir = tempfile::tempdir().unwrap();
    let save = |name: &str, v: &[f32]| {
        write_disparity(
            &dir.path().join(name),
            &Grid::from_vec(v.len() as u32, 1, v.to_vec()),
        )
        .unwrap();
    };
    // Errors 0.5, 0, (no prediction), 3 (not Bad-3: it must exceed 3), (no truth).
    save("pred.pfm", &[10.5, 20.0, 0.0, 13.0, 5.0]);
    save("gt.pfm", &[10.0, 20.0, 7.0, 10.0, f32::NAN]);
    save("gt.tiff", &[10.0, 20.0, 7.0, 10.0, 0.0]);

    let o = scaredc(
        dir.path(),
        &["eval-disparity", "pred.pfm", "gt.pfm", "--json"],
    );
    assert!(o.status.success(), "{}", text(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (r["gt_pixels"].as_u64(), r["evaluated_pixels"].as_u64()),
        (Some(4), Some(3))
    );
    let m = &r["metrics"];
    let close = |k: &str, want: f64| {
        let got = m[k].as_f64().unwrap();
        assert!((got - want).abs() < 1e-9, "{k}: {got} vs {want}");
    };
    close("epe", 3.5 / 3.0);
    close("rmse", ((0.25 + 9.0) / 3.0f64).sqrt());
    close("bad1", 1.0 / 3.0);
    close("bad2", 1.0 / 3.0);
    close("bad3", 0.0);
    close("d1_kitti", 0.0);

    // Text output, TIFF ground truth.
    let o = scaredc(dir.path(), &["eval-disparity", "pred.pfm", "gt.tiff"]);
    assert!(o.status.success(), "{}", text(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("3 of 4 ground-truth pixels evaluated"),
        "{out}"
    );
    assert!(out.contains("EPE        1.1667 px"), "{out}");

    // Nothing to evaluate: the command ran, but the answer is a failure.
    save("empty.pfm", &[0.0; 5]);
    let o = scaredc(dir.path(), &["eval-disparity", "empty.pfm", "gt.pfm"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    // Different sizes are an error, never a crop.
    save("short.pfm", &[1.0; 3]);
    let o = scaredc(dir.path(), &["eval-disparity", "short.pfm", "gt.pfm"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(
        text(&o).contains("prediction is 3x1 but ground truth is 5x1"),
        "{}",
        text(&o)
    );
}
