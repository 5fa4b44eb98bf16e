//! The job-spec parser and its validation against a dataset schema: never panics, and an
//! accepted spec survives the JSON round trip the job store puts it through.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| causalnav_fuzz::check_job_spec(data));
