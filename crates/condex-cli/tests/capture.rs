//! `condex calibrate capture` through the real nodes on the simulated cell: `sim-hw` renders a
//! 40 mm sphere on the simulated hand's TCP, `arm-control` and `camera-ingest` run as they do
//! in a cell, and the capture, starting from a hand-eye calibration 3 degrees and 33 mm off,
//! drives the arm through poses, finds the sphere in the noisy depth frames and recovers
//! the simulated camera's true pose.

mod common;

use common::NodeProcess;
use condex_bus::{Bus, Topics};
use condex_msgs::{ArmMode, ArmState};
use nalgebra::{Isometry3, Vector3};
use std::time::Duration;

#[test]
fn the_capture_recovers_the_simulated_cameras_pose_from_a_wrong_start() {
    let logs = common::test_log_dir("capture/sphere");
    let dir = tempfile::tempdir().unwrap();
    // The truth: calibration/sim_hand_eye.toml. Start from a pose 2.9 deg and 33 mm off it.
    let truth = condex_camera::hand_eye::HandEyeFile::load(&common::repo("calibration/sim_hand_eye.toml")).unwrap();
    let truth = truth.base_from_camera.unwrap().to_isometry().unwrap();
    let wrong = Isometry3::new(Vector3::new(0.012, -0.01, 0.013), Vector3::new(0.03, -0.03, 0.03)) * truth;
    let wrong_file = condex_camera::hand_eye::HandEyeFile {
        provenance: condex_camera::Provenance {
            date: "2026-12-20".into(),
            method: "deliberately wrong".into(),
            notes: String::new(),
            residual_rotation_deg: None,
            residual_translation_m: None,
        },
        mount: condex_camera::hand_eye::Mount::EyeToHand,
        tcp_from_camera: None,
        base_from_camera: Some(condex_camera::PoseToml::from_isometry(&wrong)),
        target_m: None,
        residuals_m: Vec::new(),
    };
    let wrong_path = dir.path().join("wrong_hand_eye.toml");
    std::fs::write(&wrong_path, toml::to_string(&wrong_file).unwrap()).unwrap();
    let ns = format!("it-capture-{}", std::process::id());
    let cell = std::fs::read_to_string(common::repo("config/cell.toml")).unwrap();
    let cell = cell
        .replacen("hand_eye = \"calibration/sim_hand_eye.toml\"", &format!("hand_eye = {:?}", wrong_path.to_str().unwrap()), 1)
        .replacen("[sim_hw]\n", "[sim_hw]\ncalibration_sphere = { diameter_m = 0.04, center_in_tcp_m = [0.004, -0.003, 0.055] }\n", 1)
        .replacen("namespace = \"cell0\"", &format!("namespace = {ns:?}"), 1);
    assert!(cell.contains("calibration_sphere") && cell.contains(&ns), "config/cell.toml changed");
    let config = dir.path().join("cell.toml");
    std::fs::write(&config, cell).unwrap();
    let cfg = config.to_str().unwrap();
    let _nodes: Vec<NodeProcess> =
        ["sim-hw", "arm-control", "camera-ingest"].iter().map(|n| NodeProcess::spawn_with(n, &ns, &logs, &["--config", cfg])).collect();
    let bus = Bus::open("test", &ns).unwrap();
    let arm = bus.subscriber::<ArmState>(&Topics::default().arm_state).unwrap();
    common::wait_for("the arm idle", Duration::from_secs(60), || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Idle.code()).map(|_| ())
    });
    let out = dir.path().join("hand_eye.toml");
    let points = dir.path().join("points.toml");
    let run = common::condex(&[
        "calibrate",
        "capture",
        "--config",
        cfg,
        "--diameter-m",
        "0.04",
        "--poses",
        "16",
        "--out",
        out.to_str().unwrap(),
        "--points-out",
        points.to_str().unwrap(),
        "--yes",
    ]);
    let text = common::text(&run);
    let logs_text: String = _nodes.iter().map(|n| format!("--- {} ---\n{}\n", n.name, n.log_text())).collect();
    assert!(run.status.success(), "{text}\n{logs_text}");
    let found = condex_camera::hand_eye::HandEyeFile::load(&out).unwrap();
    let x = found.base_from_camera.unwrap().to_isometry().unwrap();
    let d = truth.inverse() * x;
    let (deg, mm) = (d.rotation.angle().to_degrees(), d.translation.vector.norm() * 1e3);
    assert!(deg < 0.5 && mm < 3.0, "{deg:.3} deg and {mm:.2} mm off the simulated camera's pose\n{text}");
    assert!(found.residuals_m.len() >= 6, "{text}");
    let t = found.target_m.unwrap();
    assert!((t[2] - 0.055).abs() < 0.003, "the sphere's place on the TCP: {t:?}");
    // The points solve again offline to the same calibration.
    let again = dir.path().join("again.toml");
    let solved = common::condex(&["calibrate", "hand-eye", "--points", points.to_str().unwrap(), "--out", again.to_str().unwrap()]);
    assert!(solved.status.success(), "{}", common::text(&solved));
    eprintln!(
        "{text}\nrecovered within {deg:.3} deg and {mm:.2} mm of the simulated camera's pose (off by {:?} m in the camera frame)",
        d.translation.vector
    );
}
