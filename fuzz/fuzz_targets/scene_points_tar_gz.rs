//! `cargo fuzz run scene_points_tar_gz`: the `scene_points_tar_gz` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("scene_points_tar_gz", data));
