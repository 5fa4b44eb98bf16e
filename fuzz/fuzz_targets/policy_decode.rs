//! The policy decoder: never panics on any bytes, and what it accepts re-encodes to itself.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| causalnav_fuzz::check_policy(data));
