//! `cargo fuzz run colmap_cameras_bin`: the `colmap_cameras_bin` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("colmap_cameras_bin", data));
