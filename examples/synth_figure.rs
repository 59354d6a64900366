//! Writes `docs/img/synth_overview.png`: a synthetic SCARED frame, its
//! sequence's keyframe structured-light depth, and how far SCARED-style
//! "original" depth (keyframe depth moved with the kinematic pose) is from
//! the true depth of that frame.
//!
//! `cargo run --release --example synth_figure [out.png]` (needs ffmpeg).

use anyhow::Context;
use scaredc::domain::core::types::{FrameIndex, Grid, RgbImage, SequenceId, xyz_is_valid};
use scaredc::domain::dataset::scared::{
    PerFrameKind, SequenceFiles, read_keyframe_depth, read_scene_points,
};
use scaredc::domain::formats::rasters::{read_depth_exr, read_rgb_png, write_rgb_png};
use scaredc::domain::frames::video::{extract_stereo_frames, frame_png_path, probe_video};
use scaredc::domain::synth::{SynthConfig, generate, true_depth_path};

/// A perceptually ordered ramp (dark blue -> teal -> yellow), t in [0, 1].
fn ramp(t: f32) -> [u8; 3] {
    const STOPS: [[f32; 3]; 5] = [
        [30., 20., 90.],
        [40., 90., 160.],
        [40., 160., 140.],
        [150., 210., 70.],
        [250., 230., 40.],
    ];
    let x = t.clamp(0.0, 1.0) * 4.0;
    let i = (x.floor() as usize).min(3);
    let f = x - i as f32;
    std::array::from_fn(|c| (STOPS[i][c] * (1.0 - f) + STOPS[i + 1][c] * f) as u8)
}

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "docs/img/synth_overview.png".to_string());
    let cfg = SynthConfig {
        datasets: vec![1],
        keyframes: 1,
        ..SynthConfig::default()
    };
    let tmp = tempfile::tempdir()?;
    let data = tmp.path().join("scared");
    generate(&cfg, &data)?;
    let seq = SequenceId::new(1, 1);
    let files = SequenceFiles::locate(&data.join(seq.rel_dir()))?;
    let last = FrameIndex(cfg.frames - 1);

    // The last frame's left image, from the video as the pipeline sees it.
    let video = files.video.as_ref().context("no rgb.mp4")?;
    let (left_dir, right_dir) = (tmp.path().join("l"), tmp.path().join("r"));
    std::fs::create_dir(&left_dir)?;
    std::fs::create_dir(&right_dir)?;
    let status =
        extract_stereo_frames(video, &probe_video(video)?, &left_dir, &right_dir).status()?;
    anyhow::ensure!(status.success(), "ffmpeg failed");
    let frame = read_rgb_png(&frame_png_path(&left_dir, last))?;

    // Keyframe depth, holes black.
    let kf = read_keyframe_depth(&files.left_depth)?;
    let (lo, hi) = kf
        .data
        .iter()
        .filter(|p| xyz_is_valid(p))
        .fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p[2]), b.max(p[2])));
    let kf_panel: Vec<[u8; 3]> = kf
        .data
        .iter()
        .map(|p| {
            if xyz_is_valid(p) {
                ramp((p[2] - lo) / (hi - lo))
            } else {
                [0, 0, 0]
            }
        })
        .collect();

    // |original - true| depth of the last frame, 0 to 6 mm.
    let sp = files.scene_points.as_ref().context("no scene points")?;
    let points = sp.materialize(PerFrameKind::ScenePoints, &tmp.path().join("sp"))?;
    let (original, _) = read_scene_points(&points.last().context("no frames")?.1)?;
    let true_depth = read_depth_exr(&true_depth_path(&data, seq, last))?;
    let err_panel: Vec<[u8; 3]> = original
        .data
        .iter()
        .zip(&true_depth.data)
        .map(|(p, z)| {
            if xyz_is_valid(p) && *z > 0.0 {
                ramp((p[2] - z).abs() / 6.0)
            } else {
                [0, 0, 0]
            }
        })
        .collect();

    // Side by side.
    let (w, h) = (frame.width as usize, frame.height as usize);
    let gap = 4;
    let panels = [&frame.data, &kf_panel, &err_panel];
    let width = 3 * w + 2 * gap;
    let mut data = vec![[255u8; 3]; width * h];
    for (k, panel) in panels.iter().enumerate() {
        for y in 0..h {
            let x0 = k * (w + gap);
            data[y * width + x0..y * width + x0 + w].copy_from_slice(&panel[y * w..(y + 1) * w]);
        }
    }
    let figure: RgbImage = Grid::from_vec(width as u32, h as u32, data);
    if let Some(dir) = std::path::Path::new(&out).parent() {
        std::fs::create_dir_all(dir)?;
    }
    write_rgb_png(std::path::Path::new(&out), &figure)?;
    println!(
        "wrote {out}: frame {last}, keyframe depth {lo:.0}-{hi:.0} mm, |original - true| depth 0-6 mm"
    );
    Ok(())
}
