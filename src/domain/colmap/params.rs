//! The `colmap` stage's params ([`ColmapParams`]): every option scaredc
//! passes to COLMAP, the rules that resolve the `auto` ones from the image
//! size and the frame count at plan time (so the task key holds what was
//! resolved), and their validation. Where the ladder's attempts vary them
//! is [`super::attempts`]; how they become command lines is [`super::plan`].

use serde::{Deserialize, Serialize};

use super::ColmapError;
use crate::domain::core::types::FrameIndex;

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
pub(super) const OCTAVE_UPSAMPLE_BELOW_WIDTH: u32 = 960;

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
pub(super) const MAX_IMAGE_SIZE_FLOOR: u32 = 1280;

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
    pub(super) fn resolved(self, name: &str) -> Result<T, ColmapError> {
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
pub(super) fn auto_map_every(frames: usize) -> u32 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::test_support::frame_indices as frames;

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
}
