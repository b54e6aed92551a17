//! The TOML configs of the simulation (`config/sim.toml`: the trial protocol, the gripper, the
//! camera, each with its ranges) and of a pick's motion (`[trajectory.motion]`), from any text:
//! parsed and validated to a config or a named error, never a panic or a hang.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = condex_sim::SimConfig::from_toml_str(text, Path::new("fuzz.toml"));
    let _ = condex_motion::GraspMotionConfig::from_toml_str(text, "fuzz.toml");
});
