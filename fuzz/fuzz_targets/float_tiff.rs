//! `cargo fuzz run float_tiff`: the `float_tiff` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("float_tiff", data));
