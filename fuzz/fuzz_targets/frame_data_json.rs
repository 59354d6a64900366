//! `cargo fuzz run frame_data_json`: the `frame_data_json` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("frame_data_json", data));
