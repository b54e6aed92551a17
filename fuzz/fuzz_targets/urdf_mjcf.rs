//! The object files the simulator reads: any text as URDF and as MJCF, to parts or a named
//! error.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = condex_sim::urdf::read_urdf(text, Path::new("fuzz.urdf"));
        let _ = condex_sim::mjcf::read_mjcf(text, Path::new("fuzz.xml"));
    }
});
