//! `cargo fuzz run colmap_cameras_txt`: the `colmap_cameras_txt` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("colmap_cameras_txt", data));
