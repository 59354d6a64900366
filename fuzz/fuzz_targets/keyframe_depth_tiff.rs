//! `cargo fuzz run keyframe_depth_tiff`: the `keyframe_depth_tiff` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("keyframe_depth_tiff", data));
