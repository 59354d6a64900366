//! `cargo fuzz run opencv_yaml`: the `opencv_yaml` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("opencv_yaml", data));
