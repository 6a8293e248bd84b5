#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| wysiwyd_server::fuzzing::rle(data));
