//! What scaredc's own COLMAP-side code costs per sequence, next to COLMAP:
//! reading and writing a sparse model of SCARED size (binary and text),
//! choosing the model, recovering the scale on a full-size keyframe depth
//! map, and building the command plan. For reference it also times
//! `colmap model_converter` (bin -> txt) on the same model.
//!
//! Run: `cargo bench --bench colmap_overhead` (prints figures; no
//! thresholds). The model is synthetic: 500 images of 1280x1024 with 4,000
//! keypoints each, 100,000 points with tracks of 5.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use nalgebra::Vector3;
use scaredc::domain::colmap::{
    Camera, CameraModel, ColmapParams, ColmapVersion, ColmapWorkspace, FirstOctave, Image,
    KEYFRAME_IMAGE_NAME, MaxImageSize, Model, Point2D, Point3D, TrackElement, frame_image_name,
    plan_colmap, select_model,
};
use scaredc::domain::core::geometry::PinholeIntrinsics;
use scaredc::domain::core::types::{FrameIndex, XyzImage};
use scaredc::domain::scale::recover::{ScaleParams, recover_scale};

const IMAGES: u32 = 500;
const KEYPOINTS: usize = 4000;
const POINTS: u64 = 100_000;
const TRACK: u32 = 5;

fn intrinsics() -> PinholeIntrinsics {
    PinholeIntrinsics {
        width: 1280,
        height: 1024,
        fx: 1035.3,
        fy: 1035.1,
        cx: 596.96,
        cy: 520.41,
    }
}

/// A consistent model: point j is seen by images j, j+1, ... (mod IMAGES),
/// each at the next free keypoint; the rest of the keypoints see nothing.
/// Image 1 is the keyframe, at the world origin looking down +z.
fn synthetic_model() -> Model {
    let k = intrinsics();
    let mut model = Model::default();
    model.cameras.insert(
        1,
        Camera {
            camera_id: 1,
            model: CameraModel::Pinhole,
            width: 1280,
            height: 1024,
            params: k.to_colmap().to_vec(),
        },
    );
    let mut keypoints: Vec<Vec<Point2D>> = vec![Vec::new(); IMAGES as usize];
    for j in 0..POINTS {
        // Spread over the keyframe's view at 50-100 mm.
        let (u, v) = ((j * 37 % 1280) as f64, (j * 91 % 1024) as f64);
        let xyz = k.unproject(u, v, 50.0 + (j % 50) as f64);
        let mut track = Vec::new();
        for m in 0..TRACK {
            let image = (j as u32 + m) % IMAGES;
            let kp = &mut keypoints[image as usize];
            track.push(TrackElement {
                image_id: image + 1,
                point2d_idx: kp.len() as u32,
            });
            kp.push(Point2D {
                xy: [u + 0.5, v + 0.5],
                point3d_id: Some(j),
            });
        }
        model.points3d.insert(
            j,
            Point3D {
                point3d_id: j,
                xyz: xyz.into(),
                rgb: [128; 3],
                error: 0.7,
                track,
            },
        );
    }
    for (i, mut kp) in keypoints.into_iter().enumerate() {
        kp.resize(
            KEYPOINTS.max(kp.len()),
            Point2D {
                xy: [10.5, 20.5],
                point3d_id: None,
            },
        );
        let id = i as u32 + 1;
        let name = if id == 1 {
            KEYFRAME_IMAGE_NAME.to_string()
        } else {
            frame_image_name(FrameIndex(id))
        };
        let shift = Vector3::new(0.1 * i as f64, 0.0, 0.0);
        let image = Image {
            image_id: id,
            qvec: [1.0, 0.0, 0.0, 0.0],
            tvec: (-shift).into(),
            camera_id: 1,
            name,
            points2d: kp,
        };
        model.images.insert(id, image);
    }
    model
}

fn time<T>(label: &str, bytes: u64, f: impl FnOnce() -> T) -> T {
    let start = Instant::now();
    let out = f();
    let s = start.elapsed().as_secs_f64();
    if bytes > 0 {
        println!(
            "{label:<44} {:>9.1} ms  {:>7.0} MB/s",
            s * 1e3,
            bytes as f64 / 1e6 / s
        );
    } else {
        println!("{label:<44} {:>9.1} ms", s * 1e3);
    }
    out
}

fn dir_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().metadata().unwrap().len())
        .sum()
}

fn main() {
    let tmp = tempfile::tempdir().unwrap();
    let model = time("build synthetic model", 0, synthetic_model);
    let sparse = tmp.path().join("sparse");
    let bin = sparse.join("0");
    time("write binary model", 0, || {
        model.write_binary(&bin).unwrap()
    });
    let bin_bytes = dir_bytes(&bin);
    println!("  binary model: {:.1} MB", bin_bytes as f64 / 1e6);
    let read = time(
        "read binary model (with reference checks)",
        bin_bytes,
        || Model::read_binary(&bin).unwrap(),
    );
    assert_eq!(read.images.len(), model.images.len());

    let txt = tmp.path().join("txt");
    time("write text model", 0, || model.write_text(&txt).unwrap());
    let txt_bytes = dir_bytes(&txt);
    println!("  text model: {:.1} MB", txt_bytes as f64 / 1e6);
    time("read text model (with reference checks)", txt_bytes, || {
        Model::read_text(&txt).unwrap()
    });

    let conv = tmp.path().join("conv");
    std::fs::create_dir_all(&conv).unwrap();
    time(
        "reference: colmap model_converter bin -> txt",
        bin_bytes,
        || {
            let status = Command::new("colmap")
                .args([
                    "model_converter",
                    "--log_to_stderr",
                    "1",
                    "--output_type",
                    "TXT",
                    "--input_path",
                ])
                .arg(&bin)
                .arg("--output_path")
                .arg(&conv)
                .output()
                .expect("colmap is installed")
                .status;
            assert!(status.success());
        },
    );

    let frames: Vec<FrameIndex> = (2..=IMAGES).map(FrameIndex).collect();
    let seq = time("select_model (reads the model)", bin_bytes, || {
        select_model(&sparse, &frames, &BTreeMap::new(), 10).unwrap()
    });

    let k = intrinsics();
    let mut depth = XyzImage::filled(k.width, k.height, [0.0, 0.0, 75.0]);
    depth
        .data
        .iter_mut()
        .step_by(97)
        .for_each(|p| *p = [f32::NAN; 3]);
    let kf = seq.keyframe();
    let observed = kf.observed_point_ids().len();
    let rec = time(
        &format!("recover_scale ({observed} points, 1280x1024 depth)"),
        0,
        || {
            recover_scale(
                &seq.model,
                kf,
                &depth,
                &ScaleParams {
                    max_spread: 10.0,
                    ..Default::default()
                },
            )
            .unwrap()
        },
    );
    println!(
        "  scale {:.4}, bootstrap se {:.2e}",
        rec.scale,
        rec.diagnostics.ratios.unwrap().bootstrap_std_error
    );

    let ws = ColmapWorkspace::new(tmp.path().join("ws"));
    let plan = time("plan_colmap (2,000 frames)", 0, || {
        let frames: Vec<FrameIndex> = (0..2000).map(FrameIndex).collect();
        plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 8, 0),
            &ColmapParams {
                first_octave: FirstOctave::Value(0),
                max_image_size: MaxImageSize::Value(3200),
                ..Default::default()
            }
            .with_auto_resolved(320, 256),
            &ws,
            &k,
            &frames,
        )
        .unwrap()
    });
    println!(
        "  {} steps, pairs file {} bytes",
        plan.steps.len(),
        plan.pairs_file.map_or(0, |p| p.len())
    );
}
