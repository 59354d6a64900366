//! The `colmap` command line: version probe, the params that decide every
//! option passed, the command builders for one sequence, and log handling.
//!
//! The pipeline is COLMAP's incremental SfM (Schönberger and Frahm,
//! "Structure-from-Motion Revisited", CVPR 2016), as the SCARED-C paper runs
//! it: left frames plus the keyframe image, one shared camera seeded from the
//! dataset's calibration and refined in bundle adjustment.
//!
//! Builders return [`std::process::Command`]s; a stage runs them through the
//! engine (which logs and records them), [`run_plan`] runs them directly for
//! tests and benchmarks. Flags measured on COLMAP 3.8 (CPU, headless):
//! extraction and matching need `use_gpu 0`, else they abort without a
//! display; `mapper --output_path` must exist; glog writes its log files into
//! `/tmp` unless `--log_to_stderr 1`.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::ladder::MatcherChoice;
use super::{ColmapError, KEYFRAME_IMAGE_NAME, frame_image_name};
use crate::domain::core::geometry::PinholeIntrinsics;
use crate::domain::core::types::FrameIndex;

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

/// `SiftExtraction.first_octave`, or `auto`: chosen from the image width
/// ([`FirstOctave::for_width`]) by the stage at plan time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FirstOctave {
    #[default]
    Auto,
    Value(i32),
}

/// Images narrower than this get SIFT on the upsampled image (octave -1).
/// At 320x256 octave 0 biased the scale by +0.4..1.2 % and put camera
/// centres 0.14-0.24 mm off, octave -1 within 0.15 % and 0.04-0.05 mm
/// (docs/GUIDE.md); at SCARED's 1280x1024, octave 0 keeps thousands of
/// features per image at about a third of the cost of -1.
pub const OCTAVE_UPSAMPLE_BELOW_WIDTH: u32 = 960;

impl FirstOctave {
    /// The octave `auto` means for images `width` px wide.
    pub fn for_width(width: u32) -> i32 {
        if width < OCTAVE_UPSAMPLE_BELOW_WIDTH {
            -1
        } else {
            0
        }
    }

    /// This octave for images `width` px wide.
    pub fn resolve(self, width: u32) -> i32 {
        match self {
            FirstOctave::Auto => Self::for_width(width),
            FirstOctave::Value(v) => v,
        }
    }
}

impl Serialize for FirstOctave {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            FirstOctave::Auto => s.serialize_str("auto"),
            FirstOctave::Value(v) => s.serialize_i32(*v),
        }
    }
}

/// The raw TOML form of a param that is `"auto"` or an integer; each such
/// param checks the string and the range and words its own error.
#[derive(Deserialize)]
#[serde(untagged)]
enum AutoOrInt {
    Int(i64),
    Str(String),
}

impl<'de> Deserialize<'de> for FirstOctave {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match AutoOrInt::deserialize(d)? {
            AutoOrInt::Str(s) if s == "auto" => Ok(FirstOctave::Auto),
            AutoOrInt::Int(v) if (-1..=8).contains(&v) => Ok(FirstOctave::Value(v as i32)),
            _ => Err(serde::de::Error::custom(
                "first_octave must be \"auto\" or an integer from -1 to 8",
            )),
        }
    }
}

/// `SiftExtraction.max_image_size` (longest side SIFT sees; larger images
/// are downscaled and the keypoints scaled back), or `auto`: chosen from
/// the image size ([`MaxImageSize::for_size`]) by the stage at plan time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MaxImageSize {
    #[default]
    Auto,
    Value(u32),
}

/// `auto` never downscales below this longest side: under it SIFT already
/// runs on the upsampled image ([`OCTAVE_UPSAMPLE_BELOW_WIDTH`]) and every
/// pixel counts.
pub const MAX_IMAGE_SIZE_FLOOR: u32 = 1280;

impl MaxImageSize {
    /// The longest side `auto` means for images of `width` x `height`: the
    /// full image. Downscaling is a param for studies (docs/GUIDE.md, "Full
    /// scale"); no reduced size has yet been measured to keep the accuracy.
    pub fn for_size(width: u32, height: u32) -> u32 {
        width.max(height).max(MAX_IMAGE_SIZE_FLOOR)
    }

    /// This size for images of `width` x `height`.
    pub fn resolve(self, width: u32, height: u32) -> u32 {
        match self {
            MaxImageSize::Auto => Self::for_size(width, height),
            MaxImageSize::Value(v) => v,
        }
    }
}

impl Serialize for MaxImageSize {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            MaxImageSize::Auto => s.serialize_str("auto"),
            MaxImageSize::Value(v) => s.serialize_u32(*v),
        }
    }
}

impl<'de> Deserialize<'de> for MaxImageSize {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match AutoOrInt::deserialize(d)? {
            AutoOrInt::Str(s) if s == "auto" => Ok(MaxImageSize::Auto),
            AutoOrInt::Int(v) if (64..=100_000).contains(&v) => Ok(MaxImageSize::Value(v as u32)),
            _ => Err(serde::de::Error::custom(
                "max_image_size must be \"auto\" or a size in pixels from 64 to 100000",
            )),
        }
    }
}

/// A cost param that is `"auto"` (resolved from the images at plan time by
/// [`ColmapParams::resolve_auto`], so the resolved value is in the task key
/// and `explain` shows it) or a value given in the pipeline.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Auto<T> {
    #[default]
    Auto,
    Value(T),
}

impl<T: Copy> Auto<T> {
    /// The value, or `auto_value` where it is `auto`.
    pub fn or(self, auto_value: T) -> T {
        match self {
            Auto::Auto => auto_value,
            Auto::Value(v) => v,
        }
    }

    /// The value for a command line; `auto` there is a planning bug.
    fn resolved(self, name: &str) -> Result<T, ColmapError> {
        match self {
            Auto::Value(v) => Ok(v),
            Auto::Auto => Err(ColmapError::Params(format!(
                "{name} = \"auto\" must be resolved before planning"
            ))),
        }
    }
}

impl<T: Serialize> Serialize for Auto<T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Auto::Auto => s.serialize_str("auto"),
            Auto::Value(v) => v.serialize(s),
        }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Auto<T> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw<T> {
            Value(T),
            Str(String),
        }
        match Raw::<T>::deserialize(d)? {
            Raw::Value(v) => Ok(Auto::Value(v)),
            Raw::Str(s) if s == "auto" => Ok(Auto::Auto),
            Raw::Str(s) => Err(serde::de::Error::custom(format!(
                "expected \"auto\" or a number, got \"{s}\""
            ))),
        }
    }
}

/// Images at least this wide get the cost-bounded configuration from
/// `auto` ([`ColmapParams::resolve_auto`]): 2048 features, overlap 5,
/// global bundle adjustment at 1.4x growth with 2 refinements, stopping at
/// a function tolerance of [`GLOBAL_FUNCTION_TOLERANCE`]. Measured on
/// 1280x1024 synthetic sequences of 40 and 101 frames (docs/GUIDE.md, "Full
/// scale"): about 0.4x COLMAP's CPU time for camera centres within the
/// run-to-run spread. Narrower images keep the thorough configuration
/// (4096 features, overlap 10, COLMAP's bundle-adjustment defaults), which
/// costs under 2 CPU seconds per frame there and was measured more accurate
/// at 320x256.
pub const COST_BOUNDED_FROM_WIDTH: u32 = 960;

/// The global bundle adjustment's function tolerance from
/// [`COST_BOUNDED_FROM_WIDTH`]: measured at no loss of accuracy on 1280x1024
/// sequences of 40 and 101 frames, and what bounds the mapper on a
/// 1000-frame sweep (docs/GUIDE.md §10, "Long sequences").
pub const GLOBAL_FUNCTION_TOLERANCE: f64 = 1e-5;

/// Sequences of at least this many frames are mapped on a subset from
/// `map_every = "auto"` ([`ColmapParams::resolve_frame_count`]): below it
/// the mapper's cost is a minor part of COLMAP's, and every frame takes part
/// in bundle adjustment.
pub const MAP_SUBSET_FROM_FRAMES: usize = 300;

/// `map_every = "auto"` for a sequence of `frames` frames.
pub fn auto_map_every(frames: usize) -> u32 {
    if frames >= MAP_SUBSET_FROM_FRAMES {
        MAP_SUBSET_STRIDE
    } else {
        1
    }
}

/// The stride of that subset: the mapper sees every third frame. With
/// sequential overlap 5 each mapped frame is still matched with its two
/// mapped neighbours (docs/GUIDE.md §10, "Long sequences").
pub const MAP_SUBSET_STRIDE: u32 = 3;

/// How image pairs are chosen for feature matching.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Matcher {
    /// Each frame against its `overlap` successors in file-name order (video).
    Sequential,
    /// All pairs: quadratic in the frame count (~0.25 CPU-s per pair on
    /// 640x512), only for short sequences.
    Exhaustive,
}

/// Which frames the keyframe image is explicitly matched against.
///
/// The sequential matcher orders images by file name, and `keyframe.png`
/// sorts after every `frame*.png`: without explicit pairs the keyframe is
/// only matched with the last frames of the video, wherever it was taken.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum KeyframePairs {
    /// The keyframe against every frame (one extra pair per frame).
    All,
    /// The keyframe against the `count` frames nearest by index to
    /// `around_frame` (where the keyframe sits in the video; usually set per
    /// sequence).
    Nearest {
        count: u32,
        around_frame: FrameIndex,
    },
}

/// Every COLMAP option scaredc passes, so that all of them are in the task
/// key and the provenance record.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ColmapParams {
    pub matcher: Matcher,
    /// `SequentialMatching.overlap`. 2-3 failed to initialise on test
    /// videos; 5 and more worked.
    /// `auto`: 10, or 5 from [`COST_BOUNDED_FROM_WIDTH`].
    pub overlap: Auto<u32>,
    /// `SequentialMatching.quadratic_overlap`: also match at 2^k offsets.
    /// Off by default: it doubles the matching cost.
    pub quadratic_overlap: bool,
    /// `SequentialMatching.loop_detection`; needs `vocab_tree_path` (which the
    /// stage must also declare as an input so that it is hashed).
    pub loop_detection: bool,
    pub vocab_tree_path: Option<String>,
    pub keyframe_pairs: KeyframePairs,
    /// `SiftExtraction.first_octave`: -1 (COLMAP's default) upsamples the
    /// image first, 0 does not; at 1280x1024, 0 leaves plenty of features
    /// at a third of the cost. `auto` ([`FirstOctave::for_width`]) must be
    /// resolved before planning COLMAP's commands.
    pub first_octave: FirstOctave,
    /// `SiftExtraction.max_num_features`: the matching cost grows with its
    /// square (docs/GUIDE.md, "COLMAP's cost"). `auto`: 4096, or 2048 from
    /// [`COST_BOUNDED_FROM_WIDTH`].
    pub max_num_features: Auto<u32>,
    /// `SiftExtraction.max_image_size`; `auto` must be resolved before
    /// planning, like `first_octave`.
    pub max_image_size: MaxImageSize,
    /// `Mapper.ba_local_num_images` (COLMAP's default 6 when unset).
    pub ba_local_num_images: Option<u32>,
    /// `Mapper.ba_global_images_ratio` and `Mapper.ba_global_points_ratio`:
    /// a global bundle adjustment whenever the model grew by this factor
    /// (COLMAP's default 1.1 when unset). Larger values bound the mapper's
    /// cost on long sequences; the mapper still ends with a global one.
    /// `auto`: COLMAP's default (not passed), or 1.4 from
    /// [`COST_BOUNDED_FROM_WIDTH`].
    pub ba_global_images_ratio: Auto<Option<f64>>,
    pub ba_global_points_ratio: Auto<Option<f64>>,
    /// `Mapper.ba_global_max_refinements`. `auto`: COLMAP's default 5 (not
    /// passed), or 2 from [`COST_BOUNDED_FROM_WIDTH`].
    pub ba_global_max_refinements: Auto<Option<u32>>,
    /// `Mapper.ba_global_function_tolerance`: a global bundle adjustment
    /// stops once an iteration improves the cost by less than this fraction
    /// (COLMAP's default 0: on to the gradient tolerance). On a long sweep
    /// the iterations after the second or third gain under 1e-5 each while
    /// costing a minute or more (docs/GUIDE.md §10, "Long sequences").
    /// `auto`: COLMAP's default (not passed), or 1e-5 from
    /// [`COST_BOUNDED_FROM_WIDTH`].
    pub ba_global_function_tolerance: Auto<Option<f64>>,
    /// `Mapper.ba_global_max_num_iterations` (COLMAP's default 50 when
    /// unset); out of the key when unset, so that existing keys stay.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ba_global_max_num_iterations: Option<u32>,
    /// The mapper builds the model from every `map_every`-th frame (by
    /// position in the sequence, the last one included) and the keyframe;
    /// `image_registrator` then registers every other frame against that
    /// model (absolute pose and its refinement, no bundle adjustment, no
    /// new points). The mapper's bundle adjustments grow faster than the
    /// frame count, so this bounds COLMAP's cost on long sequences.
    /// `auto`: 1 (every frame mapped) below [`MAP_SUBSET_FROM_FRAMES`]
    /// frames, [`MAP_SUBSET_STRIDE`] from it; resolved from the frame count
    /// when the task runs ([`ColmapParams::resolve_frame_count`]).
    pub map_every: Auto<u32>,
    /// `Mapper.ba_refine_focal_length`. The paper refines the calibration
    /// during bundle adjustment.
    pub refine_focal: bool,
    /// `Mapper.ba_refine_principal_point` (COLMAP's default is off; the
    /// paper refines it because the optical centre is off the image centre).
    pub refine_principal_point: bool,
    /// Threads for extraction, matching and mapping; the stage should declare
    /// the same number as the task's resources.
    pub threads: u32,
    /// Fewer frames registered with the keyframe than this fails the sequence.
    pub min_registered: usize,
    /// `Mapper.init_min_tri_angle` (degrees; COLMAP 3.8's default 16 when
    /// unset). Lower values let the mapper start on short sweeps.
    pub init_min_tri_angle: Option<f64>,
    /// `Mapper.init_min_num_inliers` (COLMAP's default 100 when unset).
    pub init_min_num_inliers: Option<u32>,
    /// The registration ladder ([`super::ladder`]): configurations tried
    /// after this one, in order, until one passes the quality gate. Each
    /// entry changes only what it names.
    pub ladder: Vec<super::ladder::Attempt>,
    /// At most this many configurations are tried (this one included).
    pub max_attempts: usize,
    /// The quality gate every attempt must pass to be published.
    pub gate: super::ladder::GateParams,
    /// Run every configuration of the ladder even after one passed (the
    /// winner is chosen among all): for measuring the gate, at the cost of
    /// every attempt's COLMAP time.
    pub try_every_attempt: bool,
    /// `matcher = "wide"` in a ladder step: exhaustive up to this many
    /// frames, sequential with 3x the overlap and quadratic overlap beyond.
    pub exhaustive_max_frames: usize,
}

impl Default for ColmapParams {
    fn default() -> Self {
        ColmapParams {
            matcher: Matcher::Sequential,
            overlap: Auto::Auto,
            quadratic_overlap: false,
            loop_detection: false,
            vocab_tree_path: None,
            keyframe_pairs: KeyframePairs::All,
            first_octave: FirstOctave::Auto,
            max_num_features: Auto::Auto,
            max_image_size: MaxImageSize::Auto,
            ba_local_num_images: None,
            ba_global_images_ratio: Auto::Auto,
            ba_global_points_ratio: Auto::Auto,
            ba_global_max_refinements: Auto::Auto,
            ba_global_function_tolerance: Auto::Auto,
            ba_global_max_num_iterations: None,
            map_every: Auto::Auto,
            refine_focal: true,
            refine_principal_point: true,
            threads: 2,
            min_registered: 10,
            init_min_tri_angle: None,
            init_min_num_inliers: None,
            ladder: super::ladder::default_ladder(),
            max_attempts: 5,
            gate: super::ladder::GateParams::default(),
            try_every_attempt: false,
            exhaustive_max_frames: 150,
        }
    }
}

/// One `auto` param as [`ColmapParams::resolve_auto`] resolved it.
#[derive(Clone, Debug, PartialEq)]
pub struct AutoResolved {
    pub name: &'static str,
    pub value: serde_json::Value,
}

impl ColmapParams {
    /// These params with every `auto` resolved for `width` x `height`
    /// images ([`Self::resolve_auto`]).
    pub fn with_auto_resolved(mut self, width: u32, height: u32) -> Self {
        self.resolve_auto(width, height);
        self
    }

    /// Resolves every `auto` cost param from the image size (`width` x
    /// `height`, the sequence's frames), returning what it resolved, in
    /// name order. Params given in the pipeline are left alone.
    pub fn resolve_auto(&mut self, width: u32, height: u32) -> Vec<AutoResolved> {
        let mut out = Vec::new();
        let mut note =
            |name: &'static str, v: serde_json::Value| out.push(AutoResolved { name, value: v });
        if self.first_octave == FirstOctave::Auto {
            let v = FirstOctave::Auto.resolve(width);
            self.first_octave = FirstOctave::Value(v);
            note("first_octave", v.into());
        }
        if self.max_image_size == MaxImageSize::Auto {
            let v = MaxImageSize::Auto.resolve(width, height);
            self.max_image_size = MaxImageSize::Value(v);
            note("max_image_size", v.into());
        }
        let bounded = width >= COST_BOUNDED_FROM_WIDTH;
        fn pick<T>(bounded: bool, thorough: T, cheap: T) -> T {
            if bounded { cheap } else { thorough }
        }
        if self.overlap == Auto::Auto {
            let v = pick(bounded, 10, 5);
            self.overlap = Auto::Value(v);
            note("overlap", v.into());
        }
        if self.max_num_features == Auto::Auto {
            let v = pick(bounded, 4096, 2048);
            self.max_num_features = Auto::Value(v);
            note("max_num_features", v.into());
        }
        for (name, field) in [
            ("ba_global_images_ratio", &mut self.ba_global_images_ratio),
            ("ba_global_points_ratio", &mut self.ba_global_points_ratio),
        ] {
            if *field == Auto::Auto {
                let v = pick(bounded, None, Some(1.4));
                *field = Auto::Value(v);
                note(name, v.map_or("colmap's default".into(), Into::into));
            }
        }
        if self.ba_global_function_tolerance == Auto::Auto {
            let v = pick(bounded, None, Some(GLOBAL_FUNCTION_TOLERANCE));
            self.ba_global_function_tolerance = Auto::Value(v);
            note(
                "ba_global_function_tolerance",
                v.map_or("colmap's default".into(), Into::into),
            );
        }
        if self.ba_global_max_refinements == Auto::Auto {
            let v = pick(bounded, None, Some(2));
            self.ba_global_max_refinements = Auto::Value(v);
            note(
                "ba_global_max_refinements",
                v.map_or("colmap's default".into(), Into::into),
            );
        }
        out.sort_by_key(|r| r.name);
        out
    }

    /// Resolves `map_every = "auto"` from the sequence's frame count (the
    /// frames are known only when the task runs; the count is a function of
    /// the task's inputs, so the key still decides it). Returns the value.
    pub fn resolve_frame_count(&mut self, frames: usize) -> u32 {
        let v = self.map_every.or(auto_map_every(frames));
        self.map_every = Auto::Value(v);
        v
    }

    /// The frames the mapper sees (all of them unless `map_every` > 1):
    /// every `map_every`-th of `frames` (sorted) by position, and the last.
    pub fn mapped_frames(&self, frames: &[FrameIndex]) -> Vec<FrameIndex> {
        let k = self.map_every.or(auto_map_every(frames.len())).max(1) as usize;
        let mut out: Vec<FrameIndex> = frames.iter().copied().step_by(k).collect();
        if let Some(last) = frames.last()
            && out.last() != Some(last)
        {
            out.push(*last);
        }
        out
    }

    pub fn validate(&self) -> Result<(), ColmapError> {
        let bad = |m: &str| Err(ColmapError::Params(m.to_string()));
        if self.overlap == Auto::Value(0) {
            return bad("overlap must be at least 1 (5 or more recommended)");
        }
        if self.loop_detection && self.vocab_tree_path.as_deref().unwrap_or("").is_empty() {
            return bad("loop_detection needs vocab_tree_path");
        }
        if let KeyframePairs::Nearest { count: 0, .. } = self.keyframe_pairs {
            return bad("keyframe_pairs nearest count must be at least 1");
        }
        if self.max_num_features == Auto::Value(0) {
            return bad("max_num_features must be at least 1");
        }
        if self.map_every == Auto::Value(0) {
            return bad("map_every must be at least 1");
        }
        if let (Auto::Value(k), Auto::Value(o)) = (self.map_every, self.overlap)
            && self.matcher == Matcher::Sequential
            && k > o
        {
            return Err(ColmapError::Params(format!(
                "map_every ({k}) must not exceed overlap ({o}): the mapped frames would share no matches"
            )));
        }
        if self.ba_local_num_images == Some(0) {
            return bad("ba_local_num_images must be at least 1");
        }
        if let Auto::Value(Some(t)) = self.ba_global_function_tolerance
            && !((0.0..1.0).contains(&t))
        {
            return Err(ColmapError::Params(format!(
                "ba_global_function_tolerance must be in [0, 1) (got {t})"
            )));
        }
        if self.ba_global_max_num_iterations == Some(0) {
            return bad("ba_global_max_num_iterations must be at least 1");
        }
        for (name, r) in [
            (
                "ba_global_images_ratio",
                self.ba_global_images_ratio.or(None),
            ),
            (
                "ba_global_points_ratio",
                self.ba_global_points_ratio.or(None),
            ),
        ] {
            if let Some(r) = r
                && !(r > 1.0 && r.is_finite())
            {
                return Err(ColmapError::Params(format!(
                    "{name} must be greater than 1 (got {r})"
                )));
            }
        }
        if self.threads == 0 {
            return bad("threads must be at least 1");
        }
        if self.min_registered == 0 {
            return bad("min_registered must be at least 1");
        }
        if self.max_attempts == 0 {
            return bad("max_attempts must be at least 1");
        }
        if let Some(a) = self.init_min_tri_angle
            && !(a > 0.0 && a < 90.0)
        {
            return bad("init_min_tri_angle must be in (0, 90) degrees");
        }
        self.gate.validate().map_err(ColmapError::Params)?;
        Ok(())
    }
}

/// The folder one COLMAP run works in. Use a scratch folder, not the task's
/// staging folder: the database and the linked images are not outputs.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ColmapWorkspace {
    pub root: PathBuf,
    /// The mapper's output folder below `root` (one per ladder attempt).
    sparse: String,
}

impl ColmapWorkspace {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        ColmapWorkspace {
            root: root.into(),
            sparse: "sparse".to_string(),
        }
    }

    /// The same images and database, with the mapper writing to `sparse_NAME`.
    pub fn with_sparse(&self, name: &str) -> Self {
        ColmapWorkspace {
            root: self.root.clone(),
            sparse: format!("sparse_{name}"),
        }
    }

    pub fn images_dir(&self) -> PathBuf {
        self.root.join("images")
    }

    pub fn database_path(&self) -> PathBuf {
        self.root.join("database.db")
    }

    pub fn pairs_path(&self) -> PathBuf {
        self.root.join("keyframe_pairs.txt")
    }

    /// The images the mapper maps when `map_every` > 1 (one name a line).
    pub fn image_list_path(&self) -> PathBuf {
        self.root.join("mapped_images.txt")
    }

    /// Where `image_registrator` writes the model with every frame it
    /// registered (`registered_NAME/0`), next to the mapper's `sparse_NAME`.
    pub fn registered_dir(&self) -> PathBuf {
        self.root
            .join(self.sparse.replacen("sparse", "registered", 1))
    }

    /// Where the mapper writes `0/`, `1/`, ...
    pub fn sparse_dir(&self) -> PathBuf {
        self.root.join(&self.sparse)
    }

    /// Links the frames and the keyframe into `images/` under the names
    /// [`frame_image_name`] and [`KEYFRAME_IMAGE_NAME`], after checking that
    /// each is a PNG of the calibrated size (one shared camera needs one
    /// size). Returns the frames, sorted.
    pub fn link_images(
        &self,
        frames: &[(FrameIndex, PathBuf)],
        keyframe_image: &Path,
        intrinsics: &PinholeIntrinsics,
    ) -> Result<Vec<FrameIndex>, ColmapError> {
        let dir = self.images_dir();
        std::fs::create_dir_all(&dir).map_err(|source| ColmapError::Io {
            path: dir.clone(),
            source,
        })?;
        let mut sorted: Vec<&(FrameIndex, PathBuf)> = frames.iter().collect();
        sorted.sort_by_key(|(f, _)| *f);
        if let Some(w) = sorted.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(ColmapError::Input {
                path: w[1].1.clone(),
                message: format!("frame {} given twice", w[1].0),
            });
        }
        let items = sorted
            .iter()
            .map(|(f, p)| (frame_image_name(*f), p.as_path()));
        for (name, src) in items.chain(std::iter::once((
            KEYFRAME_IMAGE_NAME.to_string(),
            keyframe_image,
        ))) {
            check_image(src, intrinsics)?;
            let src = std::fs::canonicalize(src).map_err(|source| ColmapError::Io {
                path: src.to_path_buf(),
                source,
            })?;
            let dst = dir.join(&name);
            if dst.symlink_metadata().is_ok() {
                std::fs::remove_file(&dst).map_err(|source| ColmapError::Io {
                    path: dst.clone(),
                    source,
                })?;
            }
            std::os::unix::fs::symlink(&src, &dst).map_err(|source| ColmapError::Io {
                path: dst.clone(),
                source,
            })?;
        }
        Ok(sorted.iter().map(|(f, _)| *f).collect())
    }
}

fn check_image(path: &Path, k: &PinholeIntrinsics) -> Result<(), ColmapError> {
    let input = |message: String| ColmapError::Input {
        path: path.to_path_buf(),
        message,
    };
    if path
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase())
        != Some("png".into())
    {
        return Err(input("expected a .png image".into()));
    }
    let (w, h) =
        image::image_dimensions(path).map_err(|e| input(format!("cannot read image size: {e}")))?;
    if (w, h) != (k.width, k.height) {
        return Err(input(format!(
            "image is {w}x{h} but the calibration is for {}x{}",
            k.width, k.height
        )));
    }
    Ok(())
}

/// The keyframe-to-frame pairs for `matches_importer --match_type pairs`,
/// sorted by frame.
pub fn keyframe_pairs(frames: &[FrameIndex], pairs: &KeyframePairs) -> Vec<(String, String)> {
    let mut chosen: Vec<FrameIndex> = frames.to_vec();
    chosen.sort();
    chosen.dedup();
    if let KeyframePairs::Nearest {
        count,
        around_frame,
    } = pairs
    {
        chosen.sort_by_key(|f| (f.0.abs_diff(around_frame.0), f.0));
        chosen.truncate(*count as usize);
        chosen.sort();
    }
    chosen
        .into_iter()
        .map(|f| (KEYFRAME_IMAGE_NAME.to_string(), frame_image_name(f)))
        .collect()
}

/// One COLMAP invocation; `name` is the subcommand, which also names its log.
#[derive(Debug)]
pub struct ColmapStep {
    pub name: &'static str,
    pub command: Command,
}

/// Everything one sequence's COLMAP run needs: the files to write first, then
/// the commands in order. [`prepare`](Self::prepare) writes the files; run
/// the steps in order, each must exit 0.
#[derive(Debug)]
pub struct ColmapPlan {
    pub workspace: ColmapWorkspace,
    /// Contents of [`ColmapWorkspace::pairs_path`], if the matcher needs it.
    pub pairs_file: Option<String>,
    /// Contents of [`ColmapWorkspace::image_list_path`] when the mapper maps
    /// a subset (`map_every` > 1); the frames outside it are left to
    /// [`registrator_step`].
    pub image_list_file: Option<String>,
    pub steps: Vec<ColmapStep>,
}

impl ColmapPlan {
    /// Writes the pairs file and creates the mapper's output folder (which
    /// COLMAP requires to exist). The image folder must already be filled
    /// ([`ColmapWorkspace::link_images`]).
    pub fn prepare(&self) -> Result<(), ColmapError> {
        let ws = &self.workspace;
        for (text, path) in [
            (&self.pairs_file, ws.pairs_path()),
            (&self.image_list_file, ws.image_list_path()),
        ] {
            if let Some(text) = text {
                std::fs::write(&path, text).map_err(|source| ColmapError::Io { path, source })?;
            }
        }
        let sparse = ws.sparse_dir();
        std::fs::create_dir_all(&sparse).map_err(|source| ColmapError::Io {
            path: sparse,
            source,
        })
    }
}

/// Builds the COLMAP run of one sequence: feature extraction with one shared
/// PINHOLE camera seeded from `seed` (converted to COLMAP's pixel-centre
/// convention), matching, the keyframe pairs, and incremental mapping.
pub fn plan_colmap(
    program: &Path,
    version: ColmapVersion,
    params: &ColmapParams,
    workspace: &ColmapWorkspace,
    seed: &PinholeIntrinsics,
    frames: &[FrameIndex],
) -> Result<ColmapPlan, ColmapError> {
    params.validate()?;
    if frames.is_empty() {
        return Err(ColmapError::Params(
            "a sequence needs at least one frame".into(),
        ));
    }
    let prefix = version.option_prefix();
    let threads = params.threads.to_string();
    let (pe, pm) = (prefix.extraction, prefix.matching);
    let base = |name: &'static str| colmap_command(program, name, workspace);
    let matching_opts = |c: &mut Command| {
        c.arg(format!("--{pm}.use_gpu"))
            .arg("0")
            .arg(format!("--{pm}.num_threads"))
            .arg(&threads);
    };

    let mut steps = Vec::new();
    steps.push(extraction_step(
        base("feature_extractor"),
        workspace,
        params,
        seed,
        &threads,
        pe,
    )?);

    let mut pairs_file = None;
    match params.matcher {
        Matcher::Sequential => {
            let mut seq = base("sequential_matcher");
            matching_opts(&mut seq);
            seq.arg("--SequentialMatching.overlap")
                .arg(params.overlap.resolved("overlap")?.to_string())
                .args([
                    "--SequentialMatching.quadratic_overlap",
                    flag(params.quadratic_overlap),
                ])
                .args([
                    "--SequentialMatching.loop_detection",
                    flag(params.loop_detection),
                ]);
            if let (true, Some(path)) = (params.loop_detection, &params.vocab_tree_path) {
                seq.arg("--SequentialMatching.vocab_tree_path").arg(path);
            }
            steps.push(ColmapStep {
                name: "sequential_matcher",
                command: seq,
            });

            let pairs = keyframe_pairs(frames, &params.keyframe_pairs);
            pairs_file = Some(pairs.iter().map(|(a, b)| format!("{a} {b}\n")).collect());
            let mut import = base("matches_importer");
            import
                .arg("--match_list_path")
                .arg(workspace.pairs_path())
                .args(["--match_type", "pairs"]);
            matching_opts(&mut import);
            steps.push(ColmapStep {
                name: "matches_importer",
                command: import,
            });
        }
        Matcher::Exhaustive => {
            // Exhaustive matching already covers every keyframe pair.
            let mut ex = base("exhaustive_matcher");
            matching_opts(&mut ex);
            steps.push(ColmapStep {
                name: "exhaustive_matcher",
                command: ex,
            });
        }
    }

    let mut mapper = base("mapper");
    let mapped = params.mapped_frames(frames);
    let image_list_file = (mapped.len() < frames.len()).then(|| {
        mapper
            .arg("--image_list_path")
            .arg(workspace.image_list_path());
        let names = mapped.iter().map(|f| frame_image_name(*f));
        let mut text: String = names.map(|n| n + "\n").collect();
        text.push_str(KEYFRAME_IMAGE_NAME);
        text.push('\n');
        text
    });
    steps.push(mapper_step(mapper, workspace, params, &threads)?);

    Ok(ColmapPlan {
        workspace: workspace.clone(),
        pairs_file,
        image_list_file,
        steps,
    })
}

/// `colmap NAME` on the workspace's database, logging to stderr (which the
/// runner captures; glog would otherwise write into `/tmp`).
fn colmap_command(program: &Path, name: &str, workspace: &ColmapWorkspace) -> Command {
    let mut c = Command::new(program);
    c.arg(name)
        .args(["--log_to_stderr", "1"])
        .arg("--database_path")
        .arg(workspace.database_path());
    c
}

/// Registers the frames the mapper did not map (`map_every` > 1) against
/// the model in `model_dir`, writing the model with them to
/// `workspace.registered_dir()/0` (which must exist): COLMAP's
/// `image_registrator`, absolute pose from the 2D-3D matches and its
/// refinement per image, no bundle adjustment and no new points, so the
/// mapped frames' poses and the points stay as mapped.
pub fn registrator_step(
    program: &Path,
    params: &ColmapParams,
    workspace: &ColmapWorkspace,
    model_dir: &Path,
) -> ColmapStep {
    let mut c = colmap_command(program, "image_registrator", workspace);
    c.arg("--input_path")
        .arg(model_dir)
        .arg("--output_path")
        .arg(workspace.registered_dir().join("0"))
        .arg("--Mapper.num_threads")
        .arg(params.threads.to_string());
    ColmapStep {
        name: "image_registrator",
        command: c,
    }
}

/// Feature extraction with one shared PINHOLE camera seeded from `seed`
/// (`extract`: the command so far, `pe`: the version's option prefix).
fn extraction_step(
    mut extract: Command,
    workspace: &ColmapWorkspace,
    params: &ColmapParams,
    seed: &PinholeIntrinsics,
    threads: &str,
    pe: &str,
) -> Result<ColmapStep, ColmapError> {
    let camera: Vec<String> = seed.to_colmap().iter().map(|v| v.to_string()).collect();
    extract
        .arg("--image_path")
        .arg(workspace.images_dir())
        .args([
            "--ImageReader.single_camera",
            "1",
            "--ImageReader.camera_model",
            "PINHOLE",
        ])
        .arg("--ImageReader.camera_params")
        .arg(camera.join(","))
        .arg(format!("--{pe}.use_gpu"))
        .arg("0")
        .arg(format!("--{pe}.num_threads"))
        .arg(threads)
        .arg("--SiftExtraction.first_octave")
        .arg(match params.first_octave {
            FirstOctave::Value(v) => v.to_string(),
            FirstOctave::Auto => {
                return Err(ColmapError::Params(
                    "first_octave = \"auto\" must be resolved from the image size before planning"
                        .into(),
                ));
            }
        })
        .arg("--SiftExtraction.max_num_features")
        .arg(
            params
                .max_num_features
                .resolved("max_num_features")?
                .to_string(),
        )
        .arg(format!("--{pe}.max_image_size"))
        .arg(match params.max_image_size {
            MaxImageSize::Value(v) => v.to_string(),
            MaxImageSize::Auto => {
                return Err(ColmapError::Params(
                    "max_image_size = \"auto\" must be resolved from the image size before planning"
                        .into(),
                ));
            }
        });
    Ok(ColmapStep {
        name: "feature_extractor",
        command: extract,
    })
}

/// Incremental mapping, refining the intrinsics `params` lets it refine
/// (`mapper`: the command so far).
fn mapper_step(
    mut mapper: Command,
    workspace: &ColmapWorkspace,
    params: &ColmapParams,
    threads: &str,
) -> Result<ColmapStep, ColmapError> {
    mapper
        .arg("--image_path")
        .arg(workspace.images_dir())
        .arg("--output_path")
        .arg(workspace.sparse_dir())
        .arg("--Mapper.num_threads")
        .arg(threads)
        .args(["--Mapper.ba_refine_focal_length", flag(params.refine_focal)])
        .args([
            "--Mapper.ba_refine_principal_point",
            flag(params.refine_principal_point),
        ])
        .args(["--Mapper.ba_refine_extra_params", "0"]);
    if let Some(a) = params.init_min_tri_angle {
        mapper.arg("--Mapper.init_min_tri_angle").arg(a.to_string());
    }
    if let Some(n) = params.init_min_num_inliers {
        mapper
            .arg("--Mapper.init_min_num_inliers")
            .arg(n.to_string());
    }
    let optional = [
        (
            "ba_local_num_images",
            params.ba_local_num_images.map(|v| v.to_string()),
        ),
        (
            "ba_global_images_ratio",
            params
                .ba_global_images_ratio
                .resolved("ba_global_images_ratio")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_points_ratio",
            params
                .ba_global_points_ratio
                .resolved("ba_global_points_ratio")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_max_refinements",
            params
                .ba_global_max_refinements
                .resolved("ba_global_max_refinements")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_function_tolerance",
            params
                .ba_global_function_tolerance
                .resolved("ba_global_function_tolerance")?
                .map(|v| v.to_string()),
        ),
        (
            "ba_global_max_num_iterations",
            params.ba_global_max_num_iterations.map(|v| v.to_string()),
        ),
    ];
    for (name, value) in optional {
        if let Some(v) = value {
            mapper.arg(format!("--Mapper.{name}")).arg(v);
        }
    }
    Ok(ColmapStep {
        name: "mapper",
        command: mapper,
    })
}

/// The configurations to try, in order: the configured params, then the
/// ladder ([`super::ladder`]), at most `max_attempts` in all. `frames` is the sequence's frame
/// count (for `wide`). Each returned param set has an empty ladder.
pub fn attempts(base: &ColmapParams, frames: usize) -> Vec<(String, ColmapParams)> {
    let mut plain = base.clone();
    plain.ladder.clear();
    let mut out = vec![("as configured".to_string(), plain.clone())];
    for a in &base.ladder {
        let mut p = plain.clone();
        match a.matcher {
            Some(MatcherChoice::Sequential) => p.matcher = Matcher::Sequential,
            Some(MatcherChoice::Exhaustive) => p.matcher = Matcher::Exhaustive,
            Some(MatcherChoice::Wide) if frames <= base.exhaustive_max_frames => {
                p.matcher = Matcher::Exhaustive
            }
            Some(MatcherChoice::Wide) => {
                p.matcher = Matcher::Sequential;
                p.overlap = match base.overlap {
                    Auto::Value(v) => Auto::Value(v * 3),
                    Auto::Auto => Auto::Auto,
                };
                p.quadratic_overlap = true;
            }
            None => {}
        }
        if let Some(v) = a.overlap {
            p.overlap = Auto::Value(v);
        }
        if let Some(v) = a.quadratic_overlap {
            p.quadratic_overlap = v;
        }
        if let Some(v) = a.refine_focal {
            p.refine_focal = v;
        }
        if let Some(v) = a.refine_principal_point {
            p.refine_principal_point = v;
        }
        if a.init_min_tri_angle.is_some() {
            p.init_min_tri_angle = a.init_min_tri_angle;
        }
        if a.init_min_num_inliers.is_some() {
            p.init_min_num_inliers = a.init_min_num_inliers;
        }
        // A step that changes nothing would only repeat a failure.
        if out.iter().any(|(_, q)| *q == p) {
            continue;
        }
        let name = if a.name.is_empty() {
            format!("attempt {}", out.len() + 1)
        } else {
            a.name.clone()
        };
        out.push((name, p));
    }
    out.truncate(base.max_attempts);
    out
}

/// A boolean COLMAP option's value.
fn flag(b: bool) -> &'static str {
    if b { "1" } else { "0" }
}

/// Wall time of one step of [`run_plan`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StepTiming {
    pub name: &'static str,
    pub seconds: f64,
}

/// Runs a plan without the engine (tests, benchmarks): prepares it, then runs
/// each step with stdout and stderr captured to `log_dir/<step>.log`. A step
/// that exits non-zero fails with the tail of its log.
pub fn run_plan(plan: &mut ColmapPlan, log_dir: &Path) -> Result<Vec<StepTiming>, ColmapError> {
    plan.prepare()?;
    std::fs::create_dir_all(log_dir).map_err(|source| ColmapError::Io {
        path: log_dir.to_path_buf(),
        source,
    })?;
    let mut timings = Vec::new();
    for step in &mut plan.steps {
        let log = log_dir.join(format!("{}.log", step.name));
        let file = std::fs::File::create(&log).map_err(|source| ColmapError::Io {
            path: log.clone(),
            source,
        })?;
        let err_file = file.try_clone().map_err(|source| ColmapError::Io {
            path: log.clone(),
            source,
        })?;
        let start = Instant::now();
        let status = step
            .command
            .stdin(Stdio::null())
            .stdout(file)
            .stderr(err_file)
            .status()
            .map_err(|source| ColmapError::Spawn {
                program: PathBuf::from(step.command.get_program()),
                source,
            })?;
        timings.push(StepTiming {
            name: step.name,
            seconds: start.elapsed().as_secs_f64(),
        });
        if !status.success() {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            return Err(ColmapError::Failed {
                step: step.name,
                status: status
                    .code()
                    .map_or("a signal".to_string(), |c| format!("status {c}")),
                log,
                tail: log_tail(&text, 15),
            });
        }
    }
    Ok(timings)
}

/// The last `n` lines of a log.
pub fn log_tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Features per image from a `feature_extractor` log (`Name: ...` followed
/// by `Features: N`; glog prefixes are ignored). COLMAP does not fail on an
/// image without features (black or textureless frames), so this is how
/// such frames are told apart from frames the mapper could not register.
pub fn feature_counts_from_log(log: &str) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    let mut name: Option<String> = None;
    for line in log.lines() {
        if let Some(i) = line.find("Name:") {
            name = Some(line[i + 5..].trim().to_string());
        } else if let Some(i) = line.find("Features:")
            && let (Some(n), Ok(count)) = (name.take(), line[i + 9..].trim().parse::<usize>())
        {
            counts.insert(n, count);
        }
    }
    counts
}

/// One global bundle adjustment of a `mapper` log: how many images were
/// registered when it ran, and what its solves cost.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalAdjustment {
    /// Images registered when it ran (the count of the last
    /// `Registering image #ID (N)` before it; 2 after the initial pair).
    pub images: usize,
    /// Solves at that size (COLMAP refines a global adjustment up to
    /// `ba_global_max_refinements` times, re-filtering in between).
    pub solves: usize,
    /// LM iterations over those solves.
    pub iterations: usize,
    /// Solver seconds over those solves (Ceres' own `Time`).
    pub seconds: f64,
}

/// The global bundle adjustments of a `mapper` log, in order, solves at
/// the same image count merged: each `Global bundle adjustment` heading,
/// then its `Bundle adjustment report`'s `Iterations` and `Time` lines
/// (glog prefixes are ignored). Why the mapper's cost grows faster than the
/// frame count on long sequences is read off these (docs/GUIDE.md §10).
pub fn global_adjustments_from_log(log: &str) -> Vec<GlobalAdjustment> {
    let mut out: Vec<GlobalAdjustment> = Vec::new();
    let mut images = 0;
    // Inside a global adjustment, before its report's `Time` line.
    let mut open: Option<usize> = None;
    let field = |line: &str, name: &str| -> Option<f64> {
        let (_, rest) = line.split_once(name)?;
        rest.trim_start()
            .strip_prefix(':')?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    for line in log.lines() {
        if let Some((_, rest)) = line.split_once("Registering image #")
            && let Some(n) = rest
                .split_once('(')
                .and_then(|(_, r)| r.split_once(')'))
                .and_then(|(n, _)| n.trim().parse().ok())
        {
            images = n;
        } else if line.contains("Initializing with image pair") {
            images = 2;
        } else if line.contains("Global bundle adjustment") {
            open = Some(0);
        } else if let Some(iterations) = open.as_mut() {
            if let Some(i) = field(line, "Iterations") {
                *iterations = i as usize;
            } else if let Some(t) = field(line, "Time") {
                let iterations = open.take().unwrap_or(0);
                match out.last_mut() {
                    Some(last) if last.images == images => {
                        last.solves += 1;
                        last.iterations += iterations;
                        last.seconds += t;
                    }
                    _ => out.push(GlobalAdjustment {
                        images,
                        solves: 1,
                        iterations,
                        seconds: t,
                    }),
                }
            }
        }
    }
    out
}

/// One line per global adjustment (`images=<n> solves=<s> iterations=<i>
/// seconds=<t>`), then `adjustments=<k> total_seconds=<t>`: how the bench
/// and `examples/global_ba` print them.
pub fn global_adjustment_lines(all: &[GlobalAdjustment]) -> Vec<String> {
    let mut lines: Vec<String> = all
        .iter()
        .map(|g| {
            format!(
                "images={} solves={} iterations={} seconds={:.1}",
                g.images, g.solves, g.iterations, g.seconds
            )
        })
        .collect();
    lines.push(format!(
        "adjustments={} total_seconds={:.1}",
        all.len(),
        all.iter().fold(0.0, |s, g| s + g.seconds)
    ));
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed() -> PinholeIntrinsics {
        PinholeIntrinsics {
            width: 1280,
            height: 1024,
            fx: 1035.30811,
            fy: 1035.08765,
            cx: 596.955017,
            cy: 520.410034,
        }
    }

    fn argv(cmd: &Command) -> Vec<std::ffi::OsString> {
        std::iter::once(cmd.get_program().to_owned())
            .chain(cmd.get_args().map(|a| a.to_owned()))
            .collect()
    }

    fn args_of(step: &ColmapStep) -> Vec<String> {
        argv(&step.command)
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect()
    }

    /// The value following `--flag` in a step's argv.
    fn value(step: &ColmapStep, flag: &str) -> Option<String> {
        let a = args_of(step);
        a.iter().position(|x| x == flag).map(|i| a[i + 1].clone())
    }

    fn frames(n: u32) -> Vec<FrameIndex> {
        (0..n).map(FrameIndex).collect()
    }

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

    #[test]
    fn plan_for_colmap_3_8_uses_sift_names_and_seeded_pinhole() {
        let ws = ColmapWorkspace::new("/w");
        let plan = plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 8, 0),
            &ColmapParams {
                first_octave: FirstOctave::Value(0),
                max_image_size: MaxImageSize::Value(3200),
                ..Default::default()
            }
            .with_auto_resolved(320, 256),
            &ws,
            &seed(),
            &frames(4),
        )
        .unwrap();
        let names: Vec<&str> = plan.steps.iter().map(|s| s.name).collect();
        assert_eq!(
            names,
            [
                "feature_extractor",
                "sequential_matcher",
                "matches_importer",
                "mapper"
            ]
        );
        let fe = &plan.steps[0];
        assert_eq!(args_of(fe)[1], "feature_extractor");
        // OpenCV cx 596.955017 becomes COLMAP's 597.455017.
        assert_eq!(
            value(fe, "--ImageReader.camera_params").unwrap(),
            "1035.30811,1035.08765,597.455017,520.910034"
        );
        assert_eq!(value(fe, "--ImageReader.single_camera").unwrap(), "1");
        assert_eq!(value(fe, "--SiftExtraction.use_gpu").unwrap(), "0");
        assert_eq!(value(fe, "--SiftExtraction.num_threads").unwrap(), "2");
        assert_eq!(value(fe, "--SiftExtraction.first_octave").unwrap(), "0");
        assert_eq!(value(fe, "--log_to_stderr").unwrap(), "1");
        let sm = &plan.steps[1];
        assert_eq!(value(sm, "--SiftMatching.use_gpu").unwrap(), "0");
        assert_eq!(value(sm, "--SequentialMatching.overlap").unwrap(), "10");
        assert_eq!(
            value(sm, "--SequentialMatching.loop_detection").unwrap(),
            "0"
        );
        let mi = &plan.steps[2];
        assert_eq!(
            value(mi, "--match_list_path").unwrap(),
            "/w/keyframe_pairs.txt"
        );
        assert_eq!(value(mi, "--match_type").unwrap(), "pairs");
        assert_eq!(value(mi, "--SiftMatching.use_gpu").unwrap(), "0");
        let map = &plan.steps[3];
        assert_eq!(value(map, "--output_path").unwrap(), "/w/sparse");
        assert_eq!(value(map, "--Mapper.ba_refine_focal_length").unwrap(), "1");
        assert_eq!(
            value(map, "--Mapper.ba_refine_principal_point").unwrap(),
            "1"
        );
        assert_eq!(value(map, "--Mapper.ba_refine_extra_params").unwrap(), "0");
        assert_eq!(value(map, "--Mapper.num_threads").unwrap(), "2");
        let pairs = plan.pairs_file.unwrap();
        assert_eq!(
            pairs.lines().next().unwrap(),
            "keyframe.png frame000000.png"
        );
        assert_eq!(pairs.lines().count(), 4);
    }

    #[test]
    fn plan_for_colmap_3_13_uses_feature_names_but_keeps_sift_options() {
        let ws = ColmapWorkspace::new("/w");
        let params = ColmapParams {
            matcher: Matcher::Exhaustive,
            threads: 8,
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(3200),
            ..Default::default()
        }
        .with_auto_resolved(320, 256);
        let plan = plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 13, 0),
            &params,
            &ws,
            &seed(),
            &frames(4),
        )
        .unwrap();
        let names: Vec<&str> = plan.steps.iter().map(|s| s.name).collect();
        assert_eq!(names, ["feature_extractor", "exhaustive_matcher", "mapper"]);
        assert!(plan.pairs_file.is_none());
        let fe = &plan.steps[0];
        assert_eq!(value(fe, "--FeatureExtraction.use_gpu").unwrap(), "0");
        assert_eq!(value(fe, "--FeatureExtraction.num_threads").unwrap(), "8");
        assert_eq!(
            value(fe, "--SiftExtraction.max_num_features").unwrap(),
            "4096"
        );
        assert!(value(fe, "--SiftExtraction.use_gpu").is_none());
        assert_eq!(
            value(&plan.steps[1], "--FeatureMatching.use_gpu").unwrap(),
            "0"
        );
        assert!(value(&plan.steps[1], "--SiftMatching.use_gpu").is_none());
    }

    #[test]
    fn nearest_pairs_surround_a_keyframe_in_the_middle() {
        let pairs = keyframe_pairs(
            &frames(20),
            &KeyframePairs::Nearest {
                count: 5,
                around_frame: FrameIndex(9),
            },
        );
        let partners: Vec<&str> = pairs.iter().map(|(_, b)| b.as_str()).collect();
        assert_eq!(
            partners,
            [
                "frame000007.png",
                "frame000008.png",
                "frame000009.png",
                "frame000010.png",
                "frame000011.png"
            ]
        );
        assert!(pairs.iter().all(|(a, _)| a == KEYFRAME_IMAGE_NAME));
        let all = keyframe_pairs(&[FrameIndex(3), FrameIndex(1)], &KeyframePairs::All);
        assert_eq!(all[0].1, "frame000001.png");
    }

    #[test]
    fn params_deserialise_with_defaults_and_reject_unknown_fields() {
        let p: ColmapParams = toml::from_str(
            "overlap = 7\nrefine_focal = false\nkeyframe_pairs = { nearest = { count = 30, around_frame = 120 } }\n",
        )
        .unwrap();
        assert_eq!(p.overlap, Auto::Value(7));
        assert!(!p.refine_focal && p.refine_principal_point);
        assert_eq!(
            p.keyframe_pairs,
            KeyframePairs::Nearest {
                count: 30,
                around_frame: FrameIndex(120)
            }
        );
        assert!(toml::from_str::<ColmapParams>("overlapp = 7\n").is_err());
        let json = serde_json::to_value(ColmapParams::default()).unwrap();
        assert_eq!(json["keyframe_pairs"], "all");
        assert_eq!(json["matcher"], "sequential");
        assert_eq!(json["first_octave"], "auto");
        let p: ColmapParams = toml::from_str("first_octave = -1\n").unwrap();
        assert_eq!(p.first_octave, FirstOctave::Value(-1));
        let p: ColmapParams = toml::from_str("first_octave = \"auto\"\n").unwrap();
        assert_eq!(p.first_octave, FirstOctave::Auto);
        assert!(toml::from_str::<ColmapParams>("first_octave = \"big\"\n").is_err());
        assert!(toml::from_str::<ColmapParams>("first_octave = -2\n").is_err());
        assert_eq!(FirstOctave::Auto.resolve(320), -1);
        assert_eq!(FirstOctave::Auto.resolve(1280), 0);
        assert_eq!(FirstOctave::Value(-1).resolve(1280), -1);
    }

    #[test]
    fn max_image_size_parses_and_auto_keeps_the_full_image() {
        let json = serde_json::to_value(ColmapParams::default()).unwrap();
        assert_eq!(json["max_image_size"], "auto");
        let p: ColmapParams = toml::from_str("max_image_size = 640\n").unwrap();
        assert_eq!(p.max_image_size, MaxImageSize::Value(640));
        assert!(toml::from_str::<ColmapParams>("max_image_size = 10\n").is_err());
        assert!(toml::from_str::<ColmapParams>("max_image_size = \"half\"\n").is_err());
        assert_eq!(MaxImageSize::Auto.resolve(1280, 1024), 1280);
        assert_eq!(MaxImageSize::Auto.resolve(320, 256), 1280);
        assert_eq!(MaxImageSize::Auto.resolve(1024, 2048), 2048);
        assert_eq!(MaxImageSize::Value(640).resolve(1280, 1024), 640);
    }

    #[test]
    fn mapper_bundle_adjustment_bounds_are_passed_only_when_set() {
        let ws = ColmapWorkspace::new("/w");
        let base = ColmapParams {
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(1280),
            ..Default::default()
        }
        .with_auto_resolved(320, 256);
        let plan = |p: &ColmapParams| {
            plan_colmap(
                Path::new("colmap"),
                ColmapVersion::new(3, 8, 0),
                p,
                &ws,
                &seed(),
                &frames(4),
            )
            .unwrap()
        };
        let default_plan = plan(&base);
        let mapper = default_plan.steps.last().unwrap();
        assert_eq!(value(mapper, "--Mapper.ba_global_images_ratio"), None);
        assert_eq!(
            value(&default_plan.steps[0], "--SiftExtraction.max_image_size").as_deref(),
            Some("1280")
        );
        let bounded = plan(&ColmapParams {
            ba_local_num_images: Some(5),
            ba_global_images_ratio: Auto::Value(Some(1.4)),
            ba_global_points_ratio: Auto::Value(Some(1.5)),
            ba_global_max_refinements: Auto::Value(Some(2)),
            ba_global_function_tolerance: Auto::Value(Some(1e-5)),
            ba_global_max_num_iterations: Some(10),
            ..base.clone()
        });
        assert_eq!(value(mapper, "--Mapper.ba_global_function_tolerance"), None);
        assert_eq!(value(mapper, "--Mapper.ba_global_max_num_iterations"), None);
        let mapper = bounded.steps.last().unwrap();
        for (flag, v) in [
            ("--Mapper.ba_local_num_images", "5"),
            ("--Mapper.ba_global_images_ratio", "1.4"),
            ("--Mapper.ba_global_points_ratio", "1.5"),
            ("--Mapper.ba_global_max_refinements", "2"),
            ("--Mapper.ba_global_function_tolerance", "0.00001"),
            ("--Mapper.ba_global_max_num_iterations", "10"),
        ] {
            assert_eq!(value(mapper, flag).as_deref(), Some(v), "{flag}");
        }
        let unresolved = ColmapParams {
            max_image_size: MaxImageSize::Auto,
            ..base
        };
        assert!(matches!(
            plan_colmap(
                Path::new("colmap"),
                ColmapVersion::new(3, 8, 0),
                &unresolved,
                &ws,
                &seed(),
                &frames(4)
            ),
            Err(ColmapError::Params(_))
        ));
    }

    /// A param added to `ColmapParams` must not change the keys of
    /// pipelines that do not set it (the key holds the serialized params,
    /// and a changed key reruns COLMAP for nothing): unset, the
    /// global adjustment's iteration cap is not serialized. The function
    /// tolerance is `auto` (serialized as such, resolved in the key).
    #[test]
    fn an_unset_iteration_cap_leaves_the_key_as_it_was_and_the_tolerance_is_auto() {
        let json = serde_json::to_value(ColmapParams::default()).unwrap();
        assert_eq!(json["ba_global_function_tolerance"], "auto", "{json}");
        assert!(json.get("ba_global_max_num_iterations").is_none(), "{json}");
        let set = ColmapParams {
            ba_global_function_tolerance: Auto::Value(Some(1e-6)),
            ba_global_max_num_iterations: Some(20),
            ..Default::default()
        };
        let json = serde_json::to_value(&set).unwrap();
        assert_eq!(json["ba_global_function_tolerance"], 1e-6);
        assert_eq!(json["ba_global_max_num_iterations"], 20);
        let back: ColmapParams = serde_json::from_value(json).unwrap();
        assert_eq!(back, set);
        let p: ColmapParams = toml::from_str("ba_global_function_tolerance = 0.0001\n").unwrap();
        assert_eq!(p.ba_global_function_tolerance, Auto::Value(Some(1e-4)));
    }

    #[test]
    fn invalid_params_are_refused() {
        let check = |p: ColmapParams| matches!(p.validate(), Err(ColmapError::Params(_)));
        assert!(check(ColmapParams {
            overlap: Auto::Value(0),
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            loop_detection: true,
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            threads: 0,
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            ba_global_images_ratio: Auto::Value(Some(1.0)),
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            ba_local_num_images: Some(0),
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            map_every: Auto::Value(0),
            ..Default::default()
        }));
        // Mapped frames 6 apart share no sequential matches at overlap 5.
        assert!(check(ColmapParams {
            map_every: Auto::Value(6),
            overlap: Auto::Value(5),
            ..Default::default()
        }));
        assert!(
            ColmapParams {
                map_every: Auto::Value(5),
                overlap: Auto::Value(5),
                ..Default::default()
            }
            .validate()
            .is_ok()
        );
        assert!(check(ColmapParams {
            ba_global_function_tolerance: Auto::Value(Some(1.0)),
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            ba_global_function_tolerance: Auto::Value(Some(f64::NAN)),
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            ba_global_max_num_iterations: Some(0),
            ..Default::default()
        }));
        assert!(check(ColmapParams {
            keyframe_pairs: KeyframePairs::Nearest {
                count: 0,
                around_frame: FrameIndex(0)
            },
            ..Default::default()
        }));
        assert!(
            ColmapParams {
                loop_detection: true,
                vocab_tree_path: Some("vt.bin".into()),
                ..Default::default()
            }
            .validate()
            .is_ok()
        );
    }

    #[test]
    fn feature_counts_parse_both_log_styles() {
        let log = "Processed file [1/2]\n  Name:            frame000000.png\n  Dimensions:      320 x 256\n  Features:        207\n\
                   I2026 feature_extraction.cc:1] Name:            keyframe.png\nI2026 feature_extraction.cc:2] Features:        0\n";
        let counts = feature_counts_from_log(log);
        assert_eq!(counts.get("frame000000.png"), Some(&207));
        assert_eq!(counts.get("keyframe.png"), Some(&0));
        assert_eq!(counts.len(), 2);
    }

    #[test]
    fn global_adjustments_are_read_by_image_count_with_refinements_merged() {
        let log = "\
Initializing with image pair #1001 and #596
Global bundle adjustment
   Iterations : 6
         Time : 0.01 [s]
==============================================================================
Registering image #3 (3)
==============================================================================
  => Image sees 120 / 900 points
I1219 incremental_mapper.cc:1] Registering image #4 (4)
==============================================================================
Global bundle adjustment
==============================================================================
iter      cost      cost_change  |gradient|   |step|    tr_ratio  tr_radius  ls_iter  iter_time  total_time
   0  1.2e+03    0.00e+00    1.0e+04   0.00e+00   0.00e+00  1.00e+04        0    1.0e-01    1.2e-01

Bundle adjustment report
------------------------
    Residuals : 4000
   Parameters : 2100
   Iterations : 3
         Time : 1.5 [s]
 Initial cost : 0.41 [px]
   Final cost : 0.40 [px]
  Termination : Convergence

==============================================================================
Global bundle adjustment
==============================================================================
Bundle adjustment report
------------------------
   Iterations : 2
         Time : 0.5 [s]
==============================================================================
Local bundle adjustment
==============================================================================
Registering image #9 (5)
Global bundle adjustment
I1219 bundle_adjustment.cc:1]    Iterations : 8
I1219 bundle_adjustment.cc:2]          Time : 12.25 [s]
";
        let got = global_adjustments_from_log(log);
        assert_eq!(
            got,
            [
                GlobalAdjustment {
                    images: 2,
                    solves: 1,
                    iterations: 6,
                    seconds: 0.01
                },
                GlobalAdjustment {
                    images: 4,
                    solves: 2,
                    iterations: 5,
                    seconds: 2.0
                },
                GlobalAdjustment {
                    images: 5,
                    solves: 1,
                    iterations: 8,
                    seconds: 12.25
                },
            ]
        );
        assert_eq!(
            global_adjustment_lines(&got[1..]),
            [
                "images=4 solves=2 iterations=5 seconds=2.0",
                "images=5 solves=1 iterations=8 seconds=12.2",
                "adjustments=2 total_seconds=14.2",
            ]
        );
        assert_eq!(
            global_adjustment_lines(&[]),
            ["adjustments=0 total_seconds=0.0"]
        );
        // A log without a global adjustment (it failed early) has none.
        assert!(global_adjustments_from_log("Registering image #1 (1)\n").is_empty());
    }

    #[test]
    fn log_tail_keeps_last_lines() {
        assert_eq!(log_tail("a\nb\nc\n", 2), "b\nc");
        assert_eq!(log_tail("a", 5), "a");
    }

    #[test]
    fn link_images_checks_size_and_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let small = dir.path().join("small.png");
        image::RgbImage::new(8, 4).save(&small).unwrap();
        let k = PinholeIntrinsics {
            width: 8,
            height: 4,
            fx: 10.0,
            fy: 10.0,
            cx: 3.5,
            cy: 1.5,
        };
        let ws = ColmapWorkspace::new(dir.path().join("ws"));
        let got = ws
            .link_images(
                &[
                    (FrameIndex(2), small.clone()),
                    (FrameIndex(1), small.clone()),
                ],
                &small,
                &k,
            )
            .unwrap();
        assert_eq!(got, [FrameIndex(1), FrameIndex(2)]);
        assert!(ws.images_dir().join("frame000002.png").exists());
        assert!(ws.images_dir().join(KEYFRAME_IMAGE_NAME).exists());
        let wrong = PinholeIntrinsics { width: 16, ..k };
        let err = ws
            .link_images(&[(FrameIndex(1), small.clone())], &small, &wrong)
            .unwrap_err();
        assert!(
            err.to_string().contains("small.png") && err.to_string().contains("8x4"),
            "{err}"
        );
        let twice = ws.link_images(
            &[
                (FrameIndex(1), small.clone()),
                (FrameIndex(1), small.clone()),
            ],
            &small,
            &k,
        );
        assert!(matches!(twice, Err(ColmapError::Input { .. })));
    }

    #[test]
    fn ladder_steps_change_only_what_they_name_and_wide_depends_on_length() {
        let base = ColmapParams {
            refine_focal: false,
            refine_principal_point: false,
            ..ColmapParams::default().with_auto_resolved(320, 256)
        };
        let short = attempts(&base, 30);
        assert_eq!(short.len(), 5);
        assert_eq!(short[0].1.matcher, Matcher::Sequential);
        assert_eq!(short[1].1.matcher, Matcher::Exhaustive);
        assert!(!short[1].1.refine_focal);
        assert!(short[2].1.refine_focal && short[2].1.refine_principal_point);
        assert_eq!(short[3].1.init_min_tri_angle, Some(4.0));
        assert!(!short[3].1.refine_focal);
        assert!(short.iter().all(|(_, p)| p.ladder.is_empty()));
        let long = attempts(&base, 1000);
        assert_eq!(long[1].1.matcher, Matcher::Sequential);
        assert_eq!(long[1].1.overlap, Auto::Value(30));
        assert!(long[1].1.quadratic_overlap);
        let capped = attempts(
            &ColmapParams {
                max_attempts: 2,
                ..base.clone()
            },
            30,
        );
        assert_eq!(capped.len(), 2);
        // With refinement already configured, the refine step repeats the
        // wide one and is dropped.
        let refined = attempts(&ColmapParams::default(), 30);
        assert_eq!(
            refined.len(),
            3,
            "{:?}",
            refined.iter().map(|a| &a.0).collect::<Vec<_>>()
        );
    }

    #[test]
    fn ladder_parses_from_toml_and_rejects_unknown_keys() {
        let p: ColmapParams = toml::from_str(
            "max_attempts = 2\nladder = [{ name = \"x\", matcher = \"exhaustive\", init_min_tri_angle = 2.0 }]\ngate = { max_excess_spread = 0.05 }\n",
        )
        .unwrap();
        assert_eq!(p.ladder.len(), 1);
        assert_eq!(p.gate.max_excess_spread, 0.05);
        assert!(toml::from_str::<ColmapParams>("ladder = [{ matchr = \"wide\" }]\n").is_err());
    }

    #[test]
    fn auto_cost_params_resolve_from_the_image_width_and_keep_what_is_set() {
        let mut small = ColmapParams::default();
        let got = small.resolve_auto(320, 256);
        let names: Vec<&str> = got.iter().map(|r| r.name).collect();
        assert_eq!(
            names,
            [
                "ba_global_function_tolerance",
                "ba_global_images_ratio",
                "ba_global_max_refinements",
                "ba_global_points_ratio",
                "first_octave",
                "max_image_size",
                "max_num_features",
                "overlap",
            ]
        );
        assert_eq!(small.overlap, Auto::Value(10));
        assert_eq!(small.max_num_features, Auto::Value(4096));
        assert_eq!(small.ba_global_images_ratio, Auto::Value(None));
        assert_eq!(small.ba_global_max_refinements, Auto::Value(None));
        assert_eq!(small.ba_global_function_tolerance, Auto::Value(None));
        let mut full = ColmapParams::default();
        full.resolve_auto(1280, 1024);
        assert_eq!(full.overlap, Auto::Value(5));
        assert_eq!(full.max_num_features, Auto::Value(2048));
        assert_eq!(full.ba_global_images_ratio, Auto::Value(Some(1.4)));
        assert_eq!(full.ba_global_points_ratio, Auto::Value(Some(1.4)));
        assert_eq!(full.ba_global_max_refinements, Auto::Value(Some(2)));
        assert_eq!(
            full.ba_global_function_tolerance,
            Auto::Value(Some(GLOBAL_FUNCTION_TOLERANCE))
        );
        assert_eq!(full.first_octave, FirstOctave::Value(0));
        // The boundary is the width, inclusive.
        let mut edge = ColmapParams::default();
        edge.resolve_auto(COST_BOUNDED_FROM_WIDTH, 100);
        assert_eq!(edge.overlap, Auto::Value(5));
        // A value given in the pipeline is never resolved over.
        let mut set = ColmapParams {
            overlap: Auto::Value(7),
            ba_global_images_ratio: Auto::Value(None),
            ..Default::default()
        };
        let got = set.resolve_auto(1280, 1024);
        assert!(
            got.iter()
                .all(|r| r.name != "overlap" && r.name != "ba_global_images_ratio")
        );
        assert_eq!(set.overlap, Auto::Value(7));
        assert_eq!(set.ba_global_images_ratio, Auto::Value(None));
        assert_eq!(set.ba_global_points_ratio, Auto::Value(Some(1.4)));
    }

    #[test]
    fn auto_cost_params_parse_and_an_unresolved_one_cannot_be_planned() {
        let p: ColmapParams = serde_json::from_str(
            r#"{"overlap": "auto", "max_num_features": 1024, "ba_global_images_ratio": 1.3}"#,
        )
        .unwrap();
        assert_eq!(p.overlap, Auto::Auto);
        assert_eq!(p.max_num_features, Auto::Value(1024));
        assert_eq!(p.ba_global_images_ratio, Auto::Value(Some(1.3)));
        let json = serde_json::to_value(&p).unwrap();
        assert_eq!(json["overlap"], "auto");
        assert_eq!(json["max_num_features"], 1024);
        let bad = serde_json::from_str::<ColmapParams>(r#"{"overlap": "many"}"#).unwrap_err();
        assert!(
            bad.to_string().contains("expected \"auto\" or a number"),
            "{bad}"
        );
        let ws = ColmapWorkspace::new("/w");
        let unresolved = ColmapParams {
            first_octave: FirstOctave::Value(0),
            max_image_size: MaxImageSize::Value(1280),
            ..Default::default()
        };
        let err = plan_colmap(
            Path::new("colmap"),
            ColmapVersion::new(3, 8, 0),
            &unresolved,
            &ws,
            &seed(),
            &frames(4),
        )
        .unwrap_err();
        assert!(err.to_string().contains("must be resolved"), "{err}");
    }

    #[test]
    fn map_every_auto_maps_every_third_frame_from_300_frames_and_keeps_what_is_set() {
        let mut short = ColmapParams::default();
        assert_eq!(short.resolve_frame_count(MAP_SUBSET_FROM_FRAMES - 1), 1);
        assert_eq!(short.map_every, Auto::Value(1));
        let mut long = ColmapParams::default();
        assert_eq!(long.resolve_frame_count(MAP_SUBSET_FROM_FRAMES), 3);
        let mut set = ColmapParams {
            map_every: Auto::Value(2),
            ..Default::default()
        };
        assert_eq!(set.resolve_frame_count(1000), 2);
        // Unresolved, the subset follows the same rule.
        assert_eq!(
            ColmapParams::default().mapped_frames(&frames(30)),
            frames(30)
        );
        assert_eq!(
            ColmapParams::default().mapped_frames(&frames(300)).len(),
            101, // 0, 3, ..., 297 and the last, 299
        );
    }

    #[test]
    fn the_mapped_subset_is_every_kth_frame_by_position_and_the_last() {
        let p = ColmapParams {
            map_every: Auto::Value(3),
            ..Default::default()
        };
        let idx = |v: &[u32]| v.iter().map(|&i| FrameIndex(i)).collect::<Vec<_>>();
        assert_eq!(p.mapped_frames(&frames(8)), idx(&[0, 3, 6, 7]));
        assert_eq!(p.mapped_frames(&frames(7)), idx(&[0, 3, 6]));
        // Positions, not frame numbers: a sequence with gaps keeps its stride.
        assert_eq!(
            p.mapped_frames(&idx(&[10, 11, 15, 16, 17])),
            idx(&[10, 16, 17])
        );
        assert_eq!(p.mapped_frames(&[]), Vec::<FrameIndex>::new());
    }

    #[test]
    fn a_mapped_subset_gives_the_mapper_an_image_list_with_the_keyframe() {
        let ws = ColmapWorkspace::new("/w").with_sparse("0");
        let plan = |k: u32| {
            let p = ColmapParams {
                map_every: Auto::Value(k),
                first_octave: FirstOctave::Value(0),
                max_image_size: MaxImageSize::Value(1280),
                ..Default::default()
            }
            .with_auto_resolved(320, 256);
            plan_colmap(
                Path::new("colmap"),
                ColmapVersion::new(3, 8, 0),
                &p,
                &ws,
                &seed(),
                &frames(7),
            )
            .unwrap()
        };
        let all = plan(1);
        assert_eq!(all.image_list_file, None);
        assert_eq!(value(all.steps.last().unwrap(), "--image_list_path"), None);

        let sub = plan(3);
        assert_eq!(
            sub.image_list_file.as_deref(),
            Some("frame000000.png\nframe000003.png\nframe000006.png\nkeyframe.png\n")
        );
        let mapper = sub.steps.last().unwrap();
        assert_eq!(mapper.name, "mapper");
        assert_eq!(
            value(mapper, "--image_list_path").as_deref(),
            Some("/w/mapped_images.txt")
        );
        // Every frame is still extracted and matched: the registrator needs
        // the unmapped frames' matches with the mapped ones.
        assert_eq!(value(&sub.steps[0], "--image_list_path"), None);

        let reg = registrator_step(
            Path::new("colmap"),
            &ColmapParams::default(),
            &ws,
            Path::new("/w/sparse_0/1"),
        );
        assert_eq!(reg.name, "image_registrator");
        assert_eq!(args_of(&reg)[1], "image_registrator");
        assert_eq!(
            value(&reg, "--input_path").as_deref(),
            Some("/w/sparse_0/1")
        );
        assert_eq!(
            value(&reg, "--output_path").as_deref(),
            Some("/w/registered_0/0")
        );
        assert_eq!(
            value(&reg, "--database_path").as_deref(),
            Some("/w/database.db")
        );
    }
}
