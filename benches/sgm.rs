//! Speed of the built-in semi-global matcher on synthetic 640x512 pairs and
//! on a 1280x1024 (SCARED-size) pair with the default parameters.
//!
//! Run with `cargo bench --bench sgm`; prints the median wall time of 5 runs
//! (after one warm-up) per setting, in ms per pair.

use scaredc::domain::core::types::{GreyImage, Grid};
use scaredc::domain::matcher::sgm::{SgmParams, sgm_disparity};
use std::time::Instant;

/// Smoothed pseudo-random texture, and the same texture seen with a
/// disparity ramp of 20..60 px (so the matcher does real work).
fn pair(w: u32, h: u32) -> (GreyImage, GreyImage) {
    let mut s = 0x9e3779b97f4a7c15u64;
    let noise: Vec<f32> = (0..(w + 64) * h)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 56) as f32
        })
        .collect();
    let nw = (w + 64) as usize;
    let at = |x: usize, y: usize| noise[y.min(h as usize - 1) * nw + x.min(nw - 1)];
    let smooth =
        |x: usize, y: usize| (at(x, y) + at(x + 1, y) + at(x, y + 1) + at(x + 1, y + 1)) / 4.0;
    let left: Vec<f32> = (0..w * h)
        .map(|i| smooth((i % w) as usize + 64, (i / w) as usize))
        .collect();
    let right: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as usize, (i / w) as usize);
            let d = 20 + 40 * x / w as usize;
            smooth(x + 64 + d.min(63), y)
        })
        .collect();
    (Grid::from_vec(w, h, left), Grid::from_vec(w, h, right))
}

fn time_ms(l: &GreyImage, r: &GreyImage, params: &SgmParams) -> f64 {
    sgm_disparity(l, r, params).expect("valid parameters");
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(sgm_disparity(l, r, params).expect("valid parameters"));
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[2]
}

fn main() {
    println!(
        "sgm, {} rayon threads, median of 5 runs",
        rayon::current_num_threads()
    );
    let (l, r) = pair(640, 512);
    for (max_disp, scale) in [(64, 1.0), (128, 1.0), (128, 0.5)] {
        let params = SgmParams {
            max_disp,
            scale,
            ..Default::default()
        };
        let ms = time_ms(&l, &r, &params);
        println!("640x512   max_disp {max_disp:3} scale {scale:.2}: {ms:7.1} ms/pair");
    }
    // What the pipeline runs on SCARED frames: defaults (256 px matched at half size).
    let (l, r) = pair(1280, 1024);
    let params = SgmParams::default();
    let ms = time_ms(&l, &r, &params);
    println!(
        "1280x1024 defaults (max_disp {} scale {:.2}): {ms:7.1} ms/pair",
        params.max_disp, params.scale
    );
}
