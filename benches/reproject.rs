//! Reprojection throughput: ms per 1280x1024 frame on a rayon pool of 1
//! thread and of 2 threads, and the speed-up between them, all measured in
//! one run (the machine is shared, so only ratios within a run mean much).
//!
//! Run with `cargo bench --bench reproject`. The keyframe is a fully valid
//! 1280x1024 curved surface at 60-100 mm (SCARED's range), frames move a few
//! mm and degrees from it, as neighbouring video frames do.
//!
//! Besides wall time it prints the process CPU time per frame: on a machine
//! whose other core is busy with someone else's build, 2 threads cannot beat
//! 1 on the wall clock, but CPU time per frame staying flat shows the work
//! itself scales (no contention between our own threads).

use std::hint::black_box;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use rayon::ThreadPoolBuilder;
use scaredc::domain::core::geometry::{PinholeIntrinsics, Rigid3};
use scaredc::domain::core::types::{FrameIndex, Grid, XyzImage};
use scaredc::domain::reproject::reprojector::{FrameJob, ReprojectParams, Reprojector};

const FRAMES: u32 = 24;
const ROUNDS: usize = 15;

fn intrinsics() -> PinholeIntrinsics {
    // SCARED datasets 1-3, left camera.
    PinholeIntrinsics {
        width: 1280,
        height: 1024,
        fx: 1035.30811,
        fy: 1035.08765,
        cx: 596.955017,
        cy: 520.410034,
    }
}

fn keyframe(k: &PinholeIntrinsics) -> XyzImage {
    let mut g = Grid::filled(k.width, k.height, [0.0f32; 3]);
    for v in 0..k.height {
        for u in 0..k.width {
            let (a, b) = (u as f64 / 97.0, v as f64 / 131.0);
            let z = 80.0 + 12.0 * a.sin() * b.cos() + 0.01 * (u as f64 - v as f64);
            let p = k.unproject(u as f64, v as f64, z);
            *g.get_mut(u, v) = [p.x as f32, p.y as f32, p.z as f32];
        }
    }
    g
}

fn jobs(k: &PinholeIntrinsics) -> Vec<FrameJob> {
    (0..FRAMES)
        .map(|i| {
            let s = i as f64 / FRAMES as f64 - 0.5;
            let rot = UnitQuaternion::from_euler_angles(0.03 * s, -0.05 * s, 0.08 * s);
            let t = Vector3::new(4.0 * s, -3.0 * s, 6.0 * s);
            FrameJob {
                frame: FrameIndex(i),
                frame_from_kf: Rigid3::from_rotation_translation(rot, t),
                intrinsics: *k,
            }
        })
        .collect()
}

/// CPU time used so far by all threads of this process.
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

/// Wall and CPU time of one pass over all jobs on `pool`.
fn run(pool: &rayon::ThreadPool, rep: &Reprojector, jobs: &[FrameJob]) -> (Duration, Duration) {
    pool.install(|| {
        let (start, cpu) = (Instant::now(), process_cpu_time());
        rep.reproject_each(jobs, |_, out| {
            black_box(out.depth.data[out.depth.data.len() / 2]);
            Ok::<_, ()>(())
        })
        .expect("sink never fails");
        (start.elapsed(), process_cpu_time() - cpu)
    })
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn best(v: &[f64]) -> f64 {
    v.iter().cloned().fold(f64::INFINITY, f64::min)
}

fn bench(name: &str, params: ReprojectParams, kf: &XyzImage, jobs: &[FrameJob]) {
    let rep = Reprojector::new(kf, params).expect("valid params");
    let one = ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool of 1");
    let two = ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("pool of 2");
    // Warm caches, page in the buffers of every worker.
    run(&one, &rep, jobs);
    run(&two, &rep, jobs);
    let per_frame = |d: Duration| d.as_secs_f64() * 1e3 / jobs.len() as f64;
    let (mut wall1, mut wall2, mut cpu1, mut cpu2, mut ratio) =
        (vec![], vec![], vec![], vec![], vec![]);
    // Interleaved so that load from other users hits both pools alike.
    for _ in 0..ROUNDS {
        let (w1, c1) = run(&one, &rep, jobs);
        let (w2, c2) = run(&two, &rep, jobs);
        wall1.push(per_frame(w1));
        wall2.push(per_frame(w2));
        cpu1.push(per_frame(c1));
        cpu2.push(per_frame(c2));
        ratio.push(w1.as_secs_f64() / w2.as_secs_f64());
    }
    println!(
        "{name}: {} points, {} frames x {ROUNDS} rounds (median, best)\n  \
         1 thread : {:6.2} {:6.2} ms/frame wall, {:6.2} {:6.2} ms/frame cpu\n  \
         2 threads: {:6.2} {:6.2} ms/frame wall, {:6.2} {:6.2} ms/frame cpu\n  \
         speed-up 2 vs 1 thread (wall): {:.2}x median of per-round ratios, {:.2}x best vs best \
         (2.00 = linear)",
        rep.point_count(),
        jobs.len(),
        median(&wall1),
        best(&wall1),
        median(&cpu1),
        best(&cpu1),
        median(&wall2),
        best(&wall2),
        median(&cpu2),
        best(&cpu2),
        median(&ratio),
        best(&wall1) / best(&wall2),
    );
}

fn main() {
    let k = intrinsics();
    let kf = keyframe(&k);
    let jobs = jobs(&k);
    bench(
        "reproject 1280x1024, fill off (default)",
        ReprojectParams::default(),
        &kf,
        &jobs,
    );
    bench(
        "reproject 1280x1024, fill = 2",
        ReprojectParams {
            fill: 2,
            ..ReprojectParams::default()
        },
        &kf,
        &jobs,
    );
}
