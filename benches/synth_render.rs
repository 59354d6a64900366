//! Render speed of the synthetic SCARED generator: one 640x512 (SCARED/2)
//! view and one stereo frame (left + right), ray cast with rayon.
//!
//! `cargo bench --bench synth_render` prints wall-clock and process CPU
//! milliseconds per view (CPU time is the honest figure on a shared machine).

use scaredc::domain::synth::calibrations::scared_calibration;
use scaredc::domain::synth::render::{RayCamera, Shading, render};
use scaredc::domain::synth::rng::SplitMix64;
use scaredc::domain::synth::scene::Scene;
use scaredc::domain::synth::trajectory::{MotionConfig, random_trajectory};
use std::time::Instant;

fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct we pass.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

fn main() {
    let calib = scared_calibration(1).expect("dataset 1").scaled(0.5);
    let mut rng = SplitMix64::new(1);
    let t0 = Instant::now();
    let scene = Scene::random(&mut rng);
    println!(
        "scene build: {:.0} ms (once per sequence)",
        t0.elapsed().as_secs_f64() * 1e3
    );
    let traj = random_trajectory(&mut rng, 20, &MotionConfig::default());
    let left = RayCamera::new(calib.left, calib.left_distortion);
    let right = RayCamera::new(calib.right, calib.right_distortion);
    let threads = rayon::current_num_threads();
    let mut checksum = 0u64;
    let poses = &traj.frames_cam_from_world;
    // Warm-up: the texture mosaic and page faults.
    render(
        &scene,
        &left,
        &poses[0],
        &Shading {
            light: Default::default(),
            noise_key: 0,
            noise_sigma: 1.5,
        },
    );
    let (wall0, cpu0) = (Instant::now(), cpu_seconds());
    for (i, pose) in poses.iter().enumerate() {
        let light = pose.inverse().translation();
        for (eye, cam) in [&left, &right].into_iter().enumerate() {
            let cam_from_world = if eye == 0 {
                *pose
            } else {
                calib.right_from_left * *pose
            };
            let v = render(
                &scene,
                cam,
                &cam_from_world,
                &Shading {
                    light,
                    noise_key: (2 * i + eye) as u64,
                    noise_sigma: 1.5,
                },
            );
            checksum = checksum.wrapping_add(v.rgb.data.iter().map(|p| p[1] as u64).sum::<u64>());
        }
    }
    let views = 2 * poses.len();
    let (wall, cpu) = (wall0.elapsed().as_secs_f64(), cpu_seconds() - cpu0);
    println!(
        "synth_render {}x{}: {:.1} ms/view wall, {:.1} ms/view cpu ({} rayon threads); stereo frame {:.1} ms wall (checksum {checksum})",
        calib.left.width,
        calib.left.height,
        wall / views as f64 * 1e3,
        cpu / views as f64 * 1e3,
        threads,
        2.0 * wall / views as f64 * 1e3,
    );
}
