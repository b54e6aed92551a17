//! The calibration files a cell reads and the calibration inputs a lab writes: the camera
//! calibration, the hand-eye file, the hand-eye poses and the sphere points, from any text.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let p = Path::new("fuzz.toml");
    let _ = condex_camera::CameraCalibration::from_toml_str(text, p);
    if let Ok(f) = toml::from_str::<condex_camera::hand_eye::HandEyeFile>(text) {
        let _ = f.mount_transform(p);
    }
    if let Ok(pairs) = condex_camera::hand_eye::PosesFile::parse(text, p)
        && let Ok(t) = toml::from_str::<condex_camera::hand_eye::PosesFile>(text)
    {
        let _ = condex_camera::hand_eye::solve(t.mount, &pairs);
    }
    if let Ok((mount, pairs)) = condex_camera::target::PointsFile::parse(text, p) {
        let _ = condex_camera::target::solve_points(mount, &pairs);
    }
});
