//! The dataset schema parser: never panics, and a valid schema survives a JSON round trip.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| causalnav_fuzz::check_schema(data));
