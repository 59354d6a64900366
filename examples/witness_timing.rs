//! Time per stage of the stereo witness on one pair: building the
//! rectification maps (once per sequence), rectifying the pair, detecting
//! corners, building the two-level pyramid and matching. A one-off
//! measurement, not a test: the figures depend on the machine and its load.
//!
//! `cargo run --release --example witness_timing -- CALIBRATION LEFT.png RIGHT.png [REPEATS]`
//! (CALIBRATION an `endoscope_calibration.yaml` or a `frame_data` JSON).
//! Prints the median over REPEATS (default 7) runs of each stage in ms.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use scaredc::domain::formats::rasters::read_rgb_png;
use scaredc::domain::stereo::rectify::{RectifyOptions, RectifyScaling};
use scaredc::domain::witness::corners::detect_corners;
use scaredc::domain::witness::matcher::{PairPyramid, match_corners};
use scaredc::domain::witness::{StereoWitness, read_rig};

fn median_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (calib, left, right, repeats) = match args.as_slice() {
        [c, l, r] => (c, l, r, 7),
        [c, l, r, n] => (c, l, r, n.parse().context("REPEATS")?),
        _ => anyhow::bail!("usage: witness_timing CALIBRATION LEFT.png RIGHT.png [REPEATS]"),
    };
    let left = read_rgb_png(&PathBuf::from(left))?;
    let right = read_rgb_png(&PathBuf::from(right))?;
    let calib = read_rig(&PathBuf::from(calib), left.width, left.height)?;
    let options = RectifyOptions {
        scaling: RectifyScaling::Alpha(0.0),
        ..RectifyOptions::default()
    };
    let (mut maps, mut rectify, mut detect, mut pyramid, mut matching) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut matched = 0;
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    for _ in 0..repeats {
        let t = Instant::now();
        let witness = StereoWitness::new(&calib, &options)?;
        maps.push(ms(t));
        let t = Instant::now();
        let (l, r) = witness.rectify(&left, &right)?;
        rectify.push(ms(t));
        let p = witness.params();
        let t = Instant::now();
        let corners = detect_corners(&l, &p.corners);
        detect.push(ms(t));
        let t = Instant::now();
        let rig = witness.rig();
        let pyr = PairPyramid::new(
            l,
            r,
            p.coarse_factor,
            rig.valid_roi_left,
            rig.valid_roi_right,
        );
        pyramid.push(ms(t));
        let t = Instant::now();
        let (m, _) = match_corners(&pyr, &corners, p);
        matching.push(ms(t));
        matched = m.len();
    }
    println!(
        "{}x{}, {} threads, {matched} matches, median of {repeats} runs (ms):",
        left.width,
        left.height,
        rayon::current_num_threads()
    );
    println!(
        "  rectification maps (once per sequence) {:8.1}",
        median_ms(maps)
    );
    let per_frame = [
        ("rectify (luma + remap)", median_ms(rectify)),
        ("detect corners", median_ms(detect)),
        ("pyramid + area tables", median_ms(pyramid)),
        ("match", median_ms(matching)),
    ];
    for (name, v) in per_frame {
        println!("  {name:<38} {v:8.1}");
    }
    println!(
        "  per frame                              {:8.1}",
        per_frame.iter().map(|(_, v)| v).sum::<f64>()
    );
    Ok(())
}
