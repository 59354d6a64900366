use scaredc::domain::synth::{calibrations, render, rng::SplitMix64, scene::Scene, trajectory};
use std::time::Instant;
fn main() {
    let scale: f64 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(0.5);
    let seed: u64 = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(1);
    let calib = calibrations::scared_calibration(1).unwrap().scaled(scale);
    let mut rng = SplitMix64::new(seed);
    let t0 = Instant::now();
    let scene = Scene::random(&mut rng);
    eprintln!("scene {:?}", t0.elapsed());
    let traj = trajectory::random_trajectory(&mut rng, 20, &Default::default());
    let cam = render::CameraModel::new(calib.left, calib.left_distortion);
    for (name, pose) in [("kf", traj.keyframe_cam_from_world), ("f10", traj.frames_cam_from_world[10]), ("f19", traj.frames_cam_from_world[19])] {
        let t0 = Instant::now();
        let light = pose.inverse().translation();
        let v = render::render(&scene, &cam, &pose, &render::Shading { light, noise_key: 1, noise_sigma: 1.5 });
        eprintln!("{name} render {:?} evals/ray {}", t0.elapsed(), render::EVALS.swap(0, std::sync::atomic::Ordering::Relaxed) as f64 / render::RAYS.swap(0, std::sync::atomic::Ordering::Relaxed) as f64);
        let img = image::RgbImage::from_raw(v.rgb.width, v.rgb.height, v.rgb.data.iter().flatten().copied().collect()).unwrap();
        img.save(format!("/tmp/synth_{name}.png")).unwrap();
        let (mn, mx) = v.depth.data.iter().fold((f32::MAX, 0f32), |(a, b), &z| (a.min(z), b.max(z)));
        eprintln!("depth {mn}..{mx}");
        let zeros: Vec<(usize,usize)> = v.depth.data.iter().enumerate().filter(|(_, z)| **z == 0.0).map(|(i, _)| (i % v.depth.width as usize, i / v.depth.width as usize)).collect();
        eprintln!("misses {} {:?}", zeros.len(), &zeros[..zeros.len().min(10)]);
        for &(u, vv) in zeros.iter().take(3) {
            let ray = pose.inverse().rotation_matrix() * cam.ray(u as u32, vv as u32);
            let o = pose.inverse().translation();
            for k in 0..200 { let t = 40.0 + k as f64 * 0.5; let p = o + ray * t; let h = scene.surface.sample(nalgebra::Vector2::new(p.x, p.y)); if (p.z - h.z) > 0.0 { eprintln!("  first crossing near t={t} slope {}", h.grad.norm()); break; } }
        }
        let d: Vec<u8> = v.depth.data.iter().map(|&z| ((z - 40.0) / 110.0 * 255.0).clamp(0.0, 255.0) as u8).collect();
        image::GrayImage::from_raw(v.depth.width, v.depth.height, d).unwrap().save(format!("/tmp/synth_{name}_d.png")).unwrap();
    }
}
