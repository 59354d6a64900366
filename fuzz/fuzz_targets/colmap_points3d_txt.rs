//! `cargo fuzz run colmap_points3d_txt`: the `colmap_points3d_txt` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("colmap_points3d_txt", data));
