//! Hard cases: per-sequence options that make a synthetic sequence fail the
//! way real endoscopic structure-from-motion fails.
//!
//! SCARED has sequences that plain COLMAP cannot register, or registers
//! wrongly (the SCARED-C paper co-registered only 11 of 88 frames of dataset
//! 2 keyframe 1). A tool that decides whether to publish a sequence's labels
//! has to be tested on such sequences with known truth, so `synth` can turn
//! any generated sequence into one of these cases (`SynthConfig::cases`,
//! `scaredc synth --case dataset_N/keyframe_M=CASE`). Everything else about
//! the sequence (its scene, trajectory and drift streams, file layout and
//! ground truth) stays as for a normal sequence, and a case only changes the
//! sequence it is given to.
//!
//! | case | what it mimics |
//! |---|---|
//! | `textureless` | a view without usable texture: fluid or smoke in front of the lens, or the tip pressed against uniform mucosa. Uniform tissue colour, matte, so the images are smooth shading plus sensor noise and SIFT finds nothing that matches between frames: COLMAP must fail ("no initial pair"), and the sequence must be refused. |

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

use super::scene::{Albedo, Appearance, Gloss};

/// A failure mode of endoscopic SfM that a synthetic sequence can be given.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HardCase {
    /// No usable texture: uniform albedo and no glints, only shading and noise.
    Textureless,
}

impl HardCase {
    /// Every case, in documentation order.
    pub const ALL: [HardCase; 1] = [HardCase::Textureless];

    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            HardCase::Textureless => "textureless",
        }
    }

    /// How the tissue looks in this case.
    pub fn appearance(self) -> Appearance {
        match self {
            // Matte too: glints are texture (SIFT finds blobs on them, and
            // they match between neighbouring frames), so a sequence meant
            // to have none must not have them.
            HardCase::Textureless => Appearance {
                albedo: Albedo::Contrast(0.0),
                gloss: Gloss::Matte,
            },
        }
    }
}

impl fmt::Display for HardCase {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown case name.
#[derive(Debug, thiserror::Error)]
#[error("unknown hard case '{name}' (known: {known})")]
pub struct UnknownCase {
    pub name: String,
    known: String,
}

impl FromStr for HardCase {
    type Err = UnknownCase;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        HardCase::ALL
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| UnknownCase {
                name: s.to_string(),
                known: HardCase::ALL.map(HardCase::name).join(", "),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::raster_io::read_rgb_png;
    use crate::domain::synth::{SynthConfig, SynthSummary, generate};
    use crate::domain::types::{FrameIndex, RgbImage, SequenceId};
    use crate::domain::video::{extract_stereo_frames, frame_png_path, probe_video};
    use std::collections::BTreeMap;
    use std::path::{Path, PathBuf};
    use std::sync::OnceLock;

    const FRAMES: u32 = 5;

    /// Sequence `dataset_8/keyframe_1` is normal; keyframe `i + 2` has case `ALL[i]`.
    fn normal() -> SequenceId {
        SequenceId::new(8, 1)
    }

    fn seq_of(case: HardCase) -> SequenceId {
        let i = HardCase::ALL.iter().position(|&c| c == case).unwrap();
        SequenceId::new(8, i as u32 + 2)
    }

    fn config() -> SynthConfig {
        SynthConfig {
            seed: 21,
            datasets: vec![8],
            keyframes: HardCase::ALL.len() as u32 + 1,
            frames: FRAMES,
            scale: 0.125,
            cases: HardCase::ALL
                .into_iter()
                .map(|c| (seq_of(c).rel_dir(), c))
                .collect(),
            ..SynthConfig::default()
        }
    }

    struct Generated {
        _dir: tempfile::TempDir,
        root: PathBuf,
        summary: SynthSummary,
    }

    /// One tiny dataset with a normal sequence and every case, shared.
    fn shared() -> &'static Generated {
        static G: OnceLock<Generated> = OnceLock::new();
        G.get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let root = dir.path().join("scared");
            let summary = generate(&config(), &root).unwrap();
            Generated {
                _dir: dir,
                root,
                summary,
            }
        })
    }

    /// The keyframe image and the decoded left video frames of `seq`.
    fn images(seq: SequenceId) -> (RgbImage, Vec<RgbImage>) {
        let seq_dir = shared().root.join(seq.rel_dir());
        let kf = read_rgb_png(&seq_dir.join("Left_Image.png")).unwrap();
        let video = seq_dir.join("data/rgb.mp4");
        let info = probe_video(&video).unwrap();
        let out = tempfile::tempdir().unwrap();
        let (l, r) = (out.path().join("l"), out.path().join("r"));
        std::fs::create_dir(&l).unwrap();
        std::fs::create_dir(&r).unwrap();
        let mut c = extract_stereo_frames(&video, &info, &l, &r);
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let frames = (0..FRAMES)
            .map(|i| read_rgb_png(&frame_png_path(&l, FrameIndex(i))).unwrap())
            .collect();
        (kf, frames)
    }

    fn grey(img: &RgbImage) -> Vec<f64> {
        img.data
            .iter()
            .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
            .collect()
    }

    /// Robust standard deviation (1.4826 MAD) of the grey image minus its
    /// 5x5 box mean, over the interior: the local detail SIFT feeds on,
    /// without the smooth shading and without the few thin fold lines.
    fn detail_sigma(img: &RgbImage) -> f64 {
        let (w, h) = (img.width as usize, img.height as usize);
        let g = grey(img);
        let mut d = Vec::new();
        for v in 2..h - 2 {
            for u in 2..w - 2 {
                let mut m = 0.0;
                for b in v - 2..=v + 2 {
                    for a in u - 2..=u + 2 {
                        m += g[b * w + a];
                    }
                }
                d.push(g[v * w + u] - m / 25.0);
            }
        }
        let median = |x: &mut Vec<f64>| {
            x.sort_by(f64::total_cmp);
            x[x.len() / 2]
        };
        let m = median(&mut d);
        let mut dev: Vec<f64> = d.iter().map(|x| (x - m).abs()).collect();
        1.4826 * median(&mut dev)
    }

    fn global_sigma(img: &RgbImage) -> f64 {
        let g = grey(img);
        let mean = g.iter().sum::<f64>() / g.len() as f64;
        (g.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / g.len() as f64).sqrt()
    }

    fn truth_is_bound(root: &Path, seq: SequenceId) {
        let dir = crate::domain::truth::locate(root, seq)
            .unwrap_or_else(|e| panic!("{seq}: {e}"))
            .unwrap_or_else(|| panic!("{seq}: no ground truth"));
        assert!(dir.join(crate::domain::synth::POSES_FILE).is_file());
    }

    #[test]
    fn every_sequence_records_its_case_and_keeps_bound_truth() {
        let g = shared();
        let recorded: BTreeMap<SequenceId, Option<HardCase>> = g
            .summary
            .sequences
            .iter()
            .map(|s| (s.sequence, s.case))
            .collect();
        assert_eq!(recorded[&normal()], None);
        for c in HardCase::ALL {
            assert_eq!(recorded[&seq_of(c)], Some(c));
        }
        for seq in recorded.keys() {
            truth_is_bound(&g.root, *seq);
        }
        // The recorded config carries the cases (synth compares it).
        let text = std::fs::read_to_string(g.root.join(crate::domain::synth::CONFIG_FILE)).unwrap();
        let back: SynthConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, config());
    }

    #[test]
    fn textureless_images_are_shading_and_noise_only() {
        let (kf, frames) = images(seq_of(HardCase::Textureless));
        let (nkf, nframes) = images(normal());
        let normal_detail = detail_sigma(&nkf);
        for (i, img) in std::iter::once(&kf).chain(&frames).enumerate() {
            let (d, s) = (detail_sigma(img), global_sigma(img));
            println!(
                "textureless image {i}: detail sigma {d:.3}, global sigma {s:.3} (grey levels)"
            );
            // Sensor noise alone gives 1.5 * 0.67 = 1.0 grey level of detail
            // (minus a little: the box mean contains the pixel).
            assert!(d < 1.2, "image {i}: detail sigma {d}");
            assert!(s < 12.0, "image {i}: global sigma {s}");
        }
        for img in std::iter::once(&nkf).chain(&nframes) {
            assert!(
                detail_sigma(img) > 4.0,
                "normal detail {}",
                detail_sigma(img)
            );
        }
        println!(
            "normal keyframe: detail sigma {normal_detail:.3}, global sigma {:.3}",
            global_sigma(&nkf)
        );
    }
}
