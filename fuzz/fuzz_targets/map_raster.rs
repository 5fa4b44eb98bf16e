//! The elevation-raster decoders (raw layout, `.npy` and GeoTIFF): any bytes, split anywhere,
//! decode the same way, and an accepted map round-trips and has finite features.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| causalnav_fuzz::check_map_raster(data));
