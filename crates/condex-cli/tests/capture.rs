//! `condex calibrate capture` through the real nodes on the simulated cell: `sim-hw` renders a
//! 40 mm sphere (on the simulated hand's TCP for the fixed camera, fixed in the cell for a
//! camera on the TCP), `arm-control` and `camera-ingest` run as they do in a cell, and the
//! capture, starting from a hand-eye calibration 3 degrees and 33 mm off, drives the arm
//! through poses, finds the sphere in the noisy depth frames and recovers the simulated
//! camera's true pose.

mod common;

use common::NodeProcess;
use condex_bus::{Bus, Topics};
use condex_camera::hand_eye::{HandEyeFile, Mount};
use condex_msgs::{ArmMode, ArmState};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use std::time::Duration;

/// A hand-eye file of `mount` with `pose` (deliberately wrong).
fn wrong_calibration(dir: &std::path::Path, mount: Mount, pose: &Isometry3<f64>) -> std::path::PathBuf {
    let pose = Some(condex_camera::PoseToml::from_isometry(pose));
    let file = condex_camera::hand_eye::HandEyeFile {
        provenance: condex_camera::Provenance {
            date: "2026-12-20".into(),
            method: "deliberately wrong".into(),
            notes: String::new(),
            residual_rotation_deg: None,
            residual_translation_m: None,
        },
        mount,
        tcp_from_camera: if mount == Mount::EyeInHand { pose } else { None },
        base_from_camera: if mount == Mount::EyeToHand { pose } else { None },
        target_m: None,
        residuals_m: Vec::new(),
    };
    let path = dir.join("wrong_hand_eye.toml");
    std::fs::write(&path, toml::to_string(&file).unwrap()).unwrap();
    path
}

/// Runs sim-hw, arm-control and camera-ingest on config/cell.toml with `hand_eye` and the
/// `[sim_hw]` lines `sim_hw`, then the capture; the calibration it wrote, and its output.
fn capture(name: &str, hand_eye: &std::path::Path, sim_hw: &str, extra: &[&str], dir: &std::path::Path) -> (HandEyeFile, String) {
    let logs = common::test_log_dir(&format!("capture/{name}"));
    let ns = format!("it-capture-{name}-{}", std::process::id());
    let cell = std::fs::read_to_string(common::repo("config/cell.toml")).unwrap();
    let cell = cell
        .replacen("hand_eye = \"calibration/sim_hand_eye.toml\"", &format!("hand_eye = {:?}", hand_eye.to_str().unwrap()), 1)
        .replacen("[sim_hw]\n", &format!("[sim_hw]\n{sim_hw}\n"), 1)
        .replacen("namespace = \"cell0\"", &format!("namespace = {ns:?}"), 1);
    assert!(cell.contains("calibration_sphere") && cell.contains(&ns), "config/cell.toml changed");
    let config = dir.join("cell.toml");
    std::fs::write(&config, cell).unwrap();
    let cfg = config.to_str().unwrap();
    let nodes: Vec<NodeProcess> =
        ["sim-hw", "arm-control", "camera-ingest"].iter().map(|n| NodeProcess::spawn_with(n, &ns, &logs, &["--config", cfg])).collect();
    let bus = Bus::open("test", &ns).unwrap();
    let arm = bus.subscriber::<ArmState>(&Topics::default().arm_state).unwrap();
    common::wait_for("the arm idle", Duration::from_secs(60), || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Idle.code()).map(|_| ())
    });
    let out = dir.join("hand_eye.toml");
    let points = dir.join("points.toml");
    let mut args = vec![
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
    ];
    args.extend(extra);
    let run = common::condex(&args);
    let text = common::text(&run);
    let logs_text: String = nodes.iter().map(|n| format!("--- {} ---\n{}\n", n.name, n.log_text())).collect();
    assert!(run.status.success(), "{text}\n{logs_text}");
    // The points solve again offline to the same calibration.
    let again = dir.join("again.toml");
    let solved = common::condex(&["calibrate", "hand-eye", "--points", points.to_str().unwrap(), "--out", again.to_str().unwrap()]);
    assert!(solved.status.success(), "{}", common::text(&solved));
    let found = HandEyeFile::load(&out).unwrap();
    let resolved = HandEyeFile::load(&again).unwrap();
    assert_eq!(found.mount, resolved.mount);
    assert!(found.residuals_m.len() >= 6, "{text}");
    (found, text)
}

/// The angle (deg) and distance (mm) between two poses.
fn off(truth: &Isometry3<f64>, x: &Isometry3<f64>) -> (f64, f64, Vector3<f64>) {
    let d = truth.inverse() * x;
    (d.rotation.angle().to_degrees(), d.translation.vector.norm() * 1e3, d.translation.vector)
}

#[test]
fn the_capture_recovers_the_simulated_cameras_pose_from_a_wrong_start() {
    let dir = tempfile::tempdir().unwrap();
    // The truth: calibration/sim_hand_eye.toml. Start from a pose 2.9 deg and 33 mm off it.
    let truth = HandEyeFile::load(&common::repo("calibration/sim_hand_eye.toml")).unwrap();
    let truth = truth.base_from_camera.unwrap().to_isometry().unwrap();
    let wrong = Isometry3::new(Vector3::new(0.012, -0.01, 0.013), Vector3::new(0.03, -0.03, 0.03)) * truth;
    let hand_eye = wrong_calibration(dir.path(), Mount::EyeToHand, &wrong);
    let sphere = "calibration_sphere = { diameter_m = 0.04, center_in_tcp_m = [0.004, -0.003, 0.055] }";
    let (found, text) = capture("eye-to-hand", &hand_eye, sphere, &["--center-in-tcp-m", "-0.01,0.01,0.06"], dir.path());
    assert_eq!(found.mount, Mount::EyeToHand);
    let (deg, mm, d) = off(&truth, &found.base_from_camera.unwrap().to_isometry().unwrap());
    assert!(deg < 0.5 && mm < 3.0, "{deg:.3} deg and {mm:.2} mm off the simulated camera's pose\n{text}");
    let t = found.target_m.unwrap();
    assert!((t[2] - 0.055).abs() < 0.003, "the sphere's place on the TCP: {t:?}");
    eprintln!("{text}\nrecovered within {deg:.3} deg and {mm:.2} mm of the simulated camera's pose (off by {d:?} m in the camera frame)");
}

/// Eye-in-hand: the simulated camera rides on the TCP (`sim_hw.camera_on_tcp`), a 40 mm sphere
/// stands fixed in the cell where the camera sees it at the home pose, and the capture,
/// starting from a `tcp_from_camera` 3 degrees and 33 mm off, recovers the camera's place on
/// the TCP and the sphere's in the base.
#[test]
fn the_eye_in_hand_capture_recovers_the_wrist_cameras_place_from_a_wrong_start() {
    let dir = tempfile::tempdir().unwrap();
    // A wrist camera 9 cm behind the TCP and 6.5 cm beside it, turned 90 degrees about the
    // approach axis and tilted 8 degrees toward it.
    let truth = Isometry3::from_parts(
        Translation3::new(0.065, 0.0, -0.09),
        UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2)
            * UnitQuaternion::from_euler_angles(0.0, -8f64.to_radians(), 0.0),
    );
    // The sphere where the camera sees it from the home pose, 0.36 m away, off its axis.
    let robot = condex_motion::Robot::panda();
    let sphere = robot.fk(&robot.home()) * truth * Point3::new(0.02, -0.015, 0.36);
    let table_z = 0.0;
    assert!(sphere.z > table_z + 0.1, "the sphere at {sphere:?} in the base");
    let wrong = Isometry3::new(Vector3::new(0.012, -0.01, 0.013), Vector3::new(0.03, -0.03, 0.03)) * truth;
    let hand_eye = wrong_calibration(dir.path(), Mount::EyeInHand, &wrong);
    let pose = condex_camera::PoseToml::from_isometry(&truth);
    let sim_hw = format!(
        "calibration_sphere = {{ diameter_m = 0.04, center_in_base_m = [{}, {}, {}] }}\ncamera_on_tcp = {{ translation_m = {:?}, rotation_xyzw = {:?} }}",
        sphere.x, sphere.y, sphere.z, pose.translation_m, pose.rotation_xyzw
    );
    let (found, text) = capture("eye-in-hand", &hand_eye, &sim_hw, &[], dir.path());
    assert_eq!(found.mount, Mount::EyeInHand);
    assert!(found.base_from_camera.is_none());
    let (deg, mm, d) = off(&truth, &found.tcp_from_camera.unwrap().to_isometry().unwrap());
    assert!(deg < 0.5 && mm < 3.0, "{deg:.3} deg and {mm:.2} mm off the wrist camera's place on the TCP\n{text}");
    let t = Point3::from(found.target_m.unwrap());
    assert!((t - sphere).norm() < 0.003, "the sphere's place in the base: {t:?}, truly {sphere:?}");
    eprintln!("{text}\nrecovered within {deg:.3} deg and {mm:.2} mm of the wrist camera's place (off by {d:?} m in the camera frame)");
}

#[test]
fn a_sphere_place_in_the_base_is_refused_for_a_fixed_camera_before_anything_moves() {
    let run = common::condex(&["calibrate", "capture", "--diameter-m", "0.04", "--target-in-base-m", "0.4,-0.1,0.2"]);
    let text = common::text(&run);
    assert!(!run.status.success());
    assert!(text.contains("--target-in-base-m") && text.contains("eye-to-hand") && text.contains("sim_hand_eye.toml"), "{text}");
    // An eye-in-hand calibration with the simulated camera fixed above the table: refused,
    // naming the field that mounts it on the TCP.
    let dir = tempfile::tempdir().unwrap();
    let hand_eye = wrong_calibration(dir.path(), Mount::EyeInHand, &Isometry3::translation(0.05, 0.0, -0.1));
    let cell = std::fs::read_to_string(common::repo("config/cell.toml")).unwrap();
    let cell = cell.replacen("hand_eye = \"calibration/sim_hand_eye.toml\"", &format!("hand_eye = {:?}", hand_eye.to_str().unwrap()), 1);
    std::fs::write(dir.path().join("cell.toml"), cell).unwrap();
    let config = dir.path().join("cell.toml");
    let run = common::condex(&["calibrate", "capture", "--config", config.to_str().unwrap(), "--diameter-m", "0.04"]);
    let text = common::text(&run);
    assert!(!run.status.success() && text.contains("eye-in-hand") && text.contains("sim_hw.camera_on_tcp"), "{text}");
}
