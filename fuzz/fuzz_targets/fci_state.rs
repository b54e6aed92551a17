//! The Franka's FCI state (v10) and the hand's state as they arrive over UDP, from any bytes:
//! decoded by franka-rs, widened to the public state, and judged by the FR3 backend's checks
//! (whether the robot is ready, its error names). A short input is padded with zeros.
#![no_main]

use franka::wire::{gripper, robot};
use libfuzzer_sys::fuzz_target;
use zerocopy::FromBytes;

fn padded(data: &[u8], len: usize) -> Vec<u8> {
    let mut buf = data.to_vec();
    buf.resize(buf.len().max(len), 0);
    buf
}

fuzz_target!(|data: &[u8]| {
    let buf = padded(data, std::mem::size_of::<robot::RobotState>());
    if let Ok((wire, _)) = robot::RobotState::read_from_prefix(&buf) {
        let state = franka::RobotState::from_wire(&wire);
        let _ = condex_hw_franka::not_ready(&state, "fuzz");
        let _ = condex_hw_franka::error_names(&state.current_errors);
        let _ = condex_hw_franka::error_names(&state.last_motion_errors);
    }
    let buf = padded(data, std::mem::size_of::<gripper::GripperState>());
    if let Ok((wire, _)) = gripper::GripperState::read_from_prefix(&buf) {
        let _ = franka::GripperState::from(&wire);
    }
});
