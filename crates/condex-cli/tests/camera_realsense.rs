//! `camera-ingest` on `camera = "realsense"`: a librealsense recording of synthetic frames
//! (written by librealsense's own software device and recorder) plays through the real camera
//! process into the bus, and camera-ingest turns it into metric frames that carry the device's
//! intrinsics to the planner; a camera calibration with other intrinsics is refused, naming
//! both.

mod common;

#[path = "../../condex-hw-realsense/tests/support/realsense.rs"]
mod realsense;

use common::NodeProcess;
use condex_bus::{Bus, Topics};
use condex_msgs::DepthFrame;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// config/cell-franka.toml with the RealSense playing `recording`, and `calibration` as the
/// camera calibration.
fn config(dir: &Path, python: &Path, recording: &Path, calibration: &Path) -> PathBuf {
    let text = std::fs::read_to_string(common::repo("config/cell-franka.toml")).unwrap();
    let section = format!(
        "[hardware.realsense]\nplayback = {:?}\npython = {:?}\nintrinsics_dir = {:?}\n\n[bus]",
        recording.to_str().unwrap(),
        python.to_str().unwrap(),
        dir.join("calibration").to_str().unwrap()
    );
    let text = text.replacen("camera = \"sim\"", "camera = \"realsense\"", 1).replacen("\n[bus]", &format!("\n{section}"), 1).replacen(
        "camera = \"calibration/sim_camera.toml\"",
        &format!("camera = {:?}", calibration.to_str().unwrap()),
        1,
    );
    assert!(text.contains("camera = \"realsense\"") && text.contains("[hardware.realsense]"), "config/cell-franka.toml changed");
    let path = dir.join("cell-realsense.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The simulated camera's calibration with other intrinsics.
fn calibration(dir: &Path, name: &str, fx: f64, fy: f64, cx: f64, cy: f64) -> PathBuf {
    let text = std::fs::read_to_string(common::repo("calibration/sim_camera.toml")).unwrap();
    let text = text
        .replacen("fx = 615.0", &format!("fx = {fx:?}"), 1)
        .replacen("fy = 615.0", &format!("fy = {fy:?}"), 1)
        .replacen("cx = 319.5", &format!("cx = {cx:?}"), 1)
        .replacen("cy = 239.5", &format!("cy = {cy:?}"), 1);
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_realsense_recording_reaches_the_planners_input_with_the_devices_intrinsics() {
    let Some(python) = realsense::python() else { return };
    let logs = common::test_log_dir("camera_realsense/playback");
    let dir = tempfile::tempdir().unwrap();
    let rec = realsense::make_recording(&python, dir.path(), "scene.db3", &["--frames", "60"]);
    // Within 0.5% of the recording's 612.5, 611.5, 318.25, 241.75: the same camera.
    let cal = calibration(dir.path(), "camera.toml", 613.0, 611.0, 318.0, 242.0);
    let cfg = config(dir.path(), &python, &rec, &cal);
    let ns = format!("it-realsense-{}", std::process::id());
    let bus = Bus::open("test", &ns).unwrap();
    let depth = bus.subscriber::<DepthFrame>(&Topics::default().depth).unwrap();
    let node = NodeProcess::spawn_with("camera-ingest", &ns, &logs, &["--config", cfg.to_str().unwrap()]);
    let mut frames = Vec::new();
    common::try_wait_for(Duration::from_secs(40), || {
        while let Some(f) = depth.receive().unwrap() {
            let center = f.pixels()[240 * 640 + 320];
            frames.push((f.intrinsics, f.capture_stamp_ns, center, f.width, f.height));
        }
        (frames.len() >= 20).then_some(())
    })
    .unwrap_or_else(|| panic!("{} metric frames; camera-ingest's log:\n{}", frames.len(), node.log_text()));
    for (i, &(k, stamp, center, w, h)) in frames.iter().enumerate() {
        assert_eq!((w, h), (640, 480));
        assert_eq!(k, [612.5, 611.5, 318.25, 241.75], "the device's intrinsics, not the calibration's");
        // The box at 0.550 m + 1 mm a frame: metric depth in meters.
        assert!((0.5505..0.612).contains(&center), "frame {i}: {center} m");
        assert!(i == 0 || stamp > frames[i - 1].1);
    }
    let log = node.log_text();
    assert!(log.contains("SYNTH0001") && log.contains("streaming 640x480 Z16 at 30 fps"), "{log}");
    let written = std::fs::read_to_string(dir.path().join("calibration/realsense-SYNTH0001-640x480.toml")).unwrap();
    assert!(written.contains("fx = 612.5"), "{written}");
}

#[test]
fn a_calibration_for_another_camera_is_refused_naming_both() {
    let Some(python) = realsense::python() else { return };
    let logs = common::test_log_dir("camera_realsense/mismatch");
    let dir = tempfile::tempdir().unwrap();
    let rec = realsense::make_recording(&python, dir.path(), "scene.db3", &["--frames", "5"]);
    // The simulated camera's intrinsics: fx is 0.4% off, but fy 0.57% (615 against 611.5):
    // not the same camera.
    let cal = calibration(dir.path(), "sim.toml", 615.0, 615.0, 319.5, 239.5);
    let cfg = config(dir.path(), &python, &rec, &cal);
    let ns = format!("it-realsense-bad-{}", std::process::id());
    let mut node = NodeProcess::spawn_with("camera-ingest", &ns, &logs, &["--config", cfg.to_str().unwrap()]);
    let status = common::try_wait_for(Duration::from_secs(40), || node.child.try_wait().unwrap()).expect("camera-ingest exits");
    assert!(!status.success());
    let log = node.log_text();
    assert!(
        log.contains("sim.toml has intrinsics 640x480 fx 615.00 fy 615.00")
            && log.contains("the camera reports 640x480 fx 612.50 fy 611.50"),
        "{log}"
    );
    assert!(log.contains("redo the hand-eye calibration"), "{log}");
}
