//! The installed COLMAP's version (`colmap -h`'s header) and the option
//! names that changed with it: COLMAP 3.13 renamed the device and thread
//! options of feature extraction and matching ([`OptionPrefix`]), so every
//! plan ([`super::plan`]) names them as the probed version expects.

use std::fmt;
use std::path::Path;
use std::process::{Command, Stdio};

use serde::{Deserialize, Serialize};

use super::ColmapError;

/// The installed COLMAP's version, as `colmap -h` reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct ColmapVersion {
    pub major: u32,
    pub minor: u32,
    pub patch: u32,
}

/// Prefixes of the option groups COLMAP renamed: `use_gpu`, `num_threads`
/// (and `gpu_index`, `max_image_size`, `max_num_matches`) moved from
/// `SiftExtraction.*` / `SiftMatching.*` to `FeatureExtraction.*` /
/// `FeatureMatching.*` (COLMAP PR #3465, first released in 3.13.0; 3.12.6
/// still takes the old names, 3.13 rejects them). SIFT-specific options
/// (`SiftExtraction.first_octave`, `SiftExtraction.max_num_features`) kept
/// their names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OptionPrefix {
    pub extraction: &'static str,
    pub matching: &'static str,
}

impl ColmapVersion {
    /// First version with the `FeatureExtraction.*` / `FeatureMatching.*` names.
    pub const RENAMED_OPTIONS: ColmapVersion = ColmapVersion {
        major: 3,
        minor: 13,
        patch: 0,
    };

    pub fn new(major: u32, minor: u32, patch: u32) -> Self {
        ColmapVersion {
            major,
            minor,
            patch,
        }
    }

    /// Finds `COLMAP <major>.<minor>[.<patch>]` in `colmap -h` output. 3.8
    /// prints it on the first line (`COLMAP 3.8 -- Structure-from-Motion
    /// ...`); 3.13 behind a glog prefix (`I2026... option_manager.cc:937]
    /// COLMAP 3.13.0 (Commit ...)`); development builds add `.dev0`.
    pub fn parse(help_text: &str) -> Option<Self> {
        help_text.lines().find_map(|line| {
            line.match_indices("COLMAP ").find_map(|(i, m)| {
                let word = line[i + m.len()..].split_whitespace().next()?;
                let mut nums = word.split('.').map_while(|p| p.parse::<u32>().ok());
                let (major, minor) = (nums.next()?, nums.next()?);
                Some(ColmapVersion::new(major, minor, nums.next().unwrap_or(0)))
            })
        })
    }

    /// Runs `<program> -h` and parses its output.
    pub fn probe(program: &Path) -> Result<Self, ColmapError> {
        let out = Command::new(program)
            .arg("-h")
            .stdin(Stdio::null())
            .output()
            .map_err(|source| ColmapError::Spawn {
                program: program.to_path_buf(),
                source,
            })?;
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        Self::parse(&text).ok_or_else(|| ColmapError::UnknownVersion {
            program: program.to_path_buf(),
            head: text.lines().take(3).collect::<Vec<_>>().join(" / "),
        })
    }

    pub fn option_prefix(&self) -> OptionPrefix {
        if *self >= Self::RENAMED_OPTIONS {
            OptionPrefix {
                extraction: "FeatureExtraction",
                matching: "FeatureMatching",
            }
        } else {
            OptionPrefix {
                extraction: "SiftExtraction",
                matching: "SiftMatching",
            }
        }
    }
}

impl fmt::Display for ColmapVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_versions_of_all_header_styles() {
        let v38 = "COLMAP 3.8 -- Structure-from-Motion and Multi-View Stereo\n              (Commit Unknown on Unknown without CUDA)\n";
        assert_eq!(ColmapVersion::parse(v38), Some(ColmapVersion::new(3, 8, 0)));
        let v313 = "I20260221 20:49:56.229118 18720 option_manager.cc:937] COLMAP 3.13.0 (Commit 0b31f98 on 2025-11-07 without CUDA)\n";
        assert_eq!(
            ColmapVersion::parse(v313),
            Some(ColmapVersion::new(3, 13, 0))
        );
        let dev = "COLMAP 3.14.0.dev0 -- Structure-from-Motion and Multi-View Stereo";
        assert_eq!(
            ColmapVersion::parse(dev),
            Some(ColmapVersion::new(3, 14, 0))
        );
        assert_eq!(
            ColmapVersion::parse("COLMAP 4.0.4"),
            Some(ColmapVersion::new(4, 0, 4))
        );
        assert_eq!(
            ColmapVersion::parse("COLMAP -- no number here\nusage: ..."),
            None
        );
        assert_eq!(ColmapVersion::parse("colmap: command not found"), None);
    }

    #[test]
    fn option_prefix_follows_the_rename() {
        let sift = OptionPrefix {
            extraction: "SiftExtraction",
            matching: "SiftMatching",
        };
        let feature = OptionPrefix {
            extraction: "FeatureExtraction",
            matching: "FeatureMatching",
        };
        assert_eq!(ColmapVersion::new(3, 8, 0).option_prefix(), sift);
        assert_eq!(ColmapVersion::new(3, 12, 6).option_prefix(), sift);
        assert_eq!(ColmapVersion::new(3, 13, 0).option_prefix(), feature);
        assert_eq!(ColmapVersion::new(4, 0, 4).option_prefix(), feature);
    }

    #[test]
    fn probes_the_installed_colmap() {
        let v = ColmapVersion::probe(Path::new("colmap")).unwrap();
        assert_eq!(
            v.option_prefix().extraction,
            "SiftExtraction",
            "installed colmap is {v}"
        );
        let missing = ColmapVersion::probe(Path::new("/nonexistent/colmap")).unwrap_err();
        assert!(matches!(missing, ColmapError::Spawn { .. }), "{missing}");
    }
}
