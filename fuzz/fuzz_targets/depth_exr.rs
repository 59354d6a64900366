//! `cargo fuzz run depth_exr`: the `depth_exr` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("depth_exr", data));
