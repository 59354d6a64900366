//! `cargo fuzz run frame_data_tar_gz`: the `frame_data_tar_gz` reader of `scaredc::domain::fuzz::READERS`.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| scaredc_fuzz::run("frame_data_tar_gz", data));
