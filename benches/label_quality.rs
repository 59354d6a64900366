//! Per-frame label score (`domain::reproject::label_quality`): ms per 1280x1024 frame on
//! a rayon pool of 1 thread and of 2 threads, for a few strides.
//!
//! Run with `cargo bench --bench label_quality`. The keyframe is a fully valid
//! 1280x1024 plane at 80 mm with a smooth texture; the frame is the same image
//! (the score's cost does not depend on the content, only on how many points
//! land and how many windows count). Prints wall and process CPU time per
//! frame: the machine is shared, so CPU time is the steadier figure.

use std::hint::black_box;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use rayon::ThreadPoolBuilder;
use scaredc::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use scaredc::domain::core::types::{Grid, RgbImage, XyzImage};
use scaredc::domain::reproject::label_quality::{LabelScorer, ScoreParams};

const ROUNDS: usize = 10;

fn intrinsics() -> PinholeIntrinsics {
    PinholeIntrinsics {
        width: 1280,
        height: 1024,
        fx: 1035.30811,
        fy: 1035.08765,
        cx: 596.955017,
        cy: 520.410034,
    }
}

fn scene(k: &PinholeIntrinsics) -> (RgbImage, XyzImage) {
    let mut img = Grid::filled(k.width, k.height, [0u8; 3]);
    let mut pts = Grid::filled(k.width, k.height, [0.0f32; 3]);
    for v in 0..k.height {
        for u in 0..k.width {
            let (x, y) = (u as f64, v as f64);
            let g = 128.0
                + 40.0 * (0.3 * x).sin() * (0.35 * y).cos()
                + 25.0 * (0.5 * x + 0.3 * y).sin();
            let g = g.round().clamp(0.0, 255.0) as u8;
            *img.get_mut(u, v) = [g, g, g];
            let p = k.unproject(x, y, 80.0);
            *pts.get_mut(u, v) = [p.x as f32, p.y as f32, p.z as f32];
        }
    }
    (img, pts)
}

fn process_cpu_time() -> Duration {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime failed");
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

fn main() {
    let k = intrinsics();
    let (img, pts) = scene(&k);
    let pose = Rigid3::from_rotation_translation(
        UnitQuaternion::from_euler_angles(0.002, -0.001, 0.003),
        Vector3::new(0.3, -0.2, 1.0),
    );
    for threads in [1, 2] {
        let pool = ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        for stride in [1, 2, 4, 7, 8] {
            let params = ScoreParams {
                stride,
                ..ScoreParams::default()
            };
            let scorer = LabelScorer::new(&img, &pts, &params).unwrap();
            pool.install(|| {
                black_box(scorer.score(&img, &pose, &k));
                let (wall, cpu) = (Instant::now(), process_cpu_time());
                let mut windows = 0;
                for _ in 0..ROUNDS {
                    windows = black_box(scorer.score(&img, &pose, &k)).unwrap().windows;
                }
                let per = |d: Duration| d.as_secs_f64() * 1e3 / ROUNDS as f64;
                println!(
                    "threads {threads} stride {stride}: {:.1} ms wall, {:.1} ms cpu per 1280x1024 frame ({windows} windows)",
                    per(wall.elapsed()),
                    per(process_cpu_time() - cpu)
                );
            });
        }
    }
}
