//! The Robotiq gripper's status registers as they come off the line: every value decodes,
//! and the width mapping of any position count stays within the stroke.
#![no_main]

use condex_hw_robotiq::registers::{Command, Status};
use condex_hw_robotiq::{Calibration, Model};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: [u16; 6]| {
    let s = Status::from_registers([data[0], data[1], data[2]]);
    let c = Command::from_registers([data[3], data[4], data[5]]);
    assert_eq!(Command::from_registers(c.to_registers()), c);
    let cal = Calibration { open_count: (data[3] & 0x7F) as u8, closed_count: 128 + (data[4] & 0x7F) as u8 };
    for model in [Model::TwoF85, Model::TwoF140] {
        let w = cal.width_m(model, s.position);
        assert!((0.0..=model.stroke_m()).contains(&w), "{w}");
    }
});
