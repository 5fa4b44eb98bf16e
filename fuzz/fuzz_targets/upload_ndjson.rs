//! The upload framer and the ndjson decoder: any bytes, split anywhere, decode the same way.
#![no_main]
use causalnav::ingest::UploadFormat;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| causalnav_fuzz::check_upload(UploadFormat::Ndjson, data));
