//! `condex calibrate hand-eye` end to end: a poses file in, the hand-eye TOML out.

mod common;

use nalgebra::{Isometry3, Vector3};

fn pose_toml(iso: &Isometry3<f64>) -> String {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    format!("{{ translation_m = [{}, {}, {}], rotation_xyzw = [{}, {}, {}, {}] }}", t.x, t.y, t.z, q.i, q.j, q.k, q.w)
}

#[test]
fn hand_eye_writes_the_transform_with_residuals() {
    let dir = tempfile::tempdir().unwrap();
    // The simulated cell's camera: 0.6 m above the table center, which is 0.55 m in front of the base.
    let base_from_camera = Isometry3::translation(0.55, 0.0, 0.0) * condex_camera::CameraCalibration::sim_default().world_from_camera;
    let tcp_from_target = Isometry3::new(Vector3::new(0.0, 0.0, 0.02), Vector3::zeros());
    let mut text = String::from("mount = \"eye-to-hand\"\n");
    for k in 0..15 {
        let a = k as f64;
        let base_from_tcp = Isometry3::new(
            Vector3::new(0.45 + 0.01 * a, -0.1 + 0.013 * a, 0.25 + 0.007 * (a * 1.3).sin()),
            Vector3::new(std::f64::consts::PI + 0.3 * (a * 0.7).sin(), 0.25 * (a * 1.1).cos(), 0.5 * (a * 0.4).sin()),
        );
        let camera_from_target = base_from_camera.inverse() * base_from_tcp * tcp_from_target;
        text +=
            &format!("[[pairs]]\nbase_from_tcp = {}\ncamera_from_target = {}\n", pose_toml(&base_from_tcp), pose_toml(&camera_from_target));
    }
    let poses = dir.path().join("poses.toml");
    std::fs::write(&poses, &text).unwrap();
    let out_path = dir.path().join("hand_eye.toml");
    let out = common::condex(&["calibrate", "hand-eye", "--poses", poses.to_str().unwrap(), "--out", out_path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", common::text(&out));
    assert!(common::text(&out).contains("residual rotation:"));
    let written: condex_camera::hand_eye::HandEyeFile = toml::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    let x = written.base_from_camera.expect("eye-to-hand writes base_from_camera").to_isometry().unwrap();
    assert!((x.translation.vector - base_from_camera.translation.vector).norm() < 1e-6);
    assert!(x.rotation.angle_to(&base_from_camera.rotation) < 1e-6);
    assert!(written.provenance.residual_translation_m.unwrap() < 1e-6);

    // A bad quaternion is an error naming the file and the pair.
    let broken = {
        let i = text.find("rotation_xyzw = [").unwrap() + "rotation_xyzw = [".len();
        format!("{}2.0{}", &text[..i], &text[text[i..].find(',').unwrap() + i..])
    };
    std::fs::write(&poses, broken).unwrap();
    let out = common::condex(&["calibrate", "hand-eye", "--poses", poses.to_str().unwrap(), "--out", out_path.to_str().unwrap()]);
    assert!(!out.status.success());
    let msg = common::text(&out);
    assert!(msg.contains("poses.toml") && msg.contains("pairs[0].base_from_tcp"), "{msg}");
}

#[test]
fn hand_eye_from_sphere_centers_writes_per_pose_residuals_and_refuses_an_outlier() {
    let dir = tempfile::tempdir().unwrap();
    let base_from_camera = Isometry3::translation(0.55, 0.0, 0.0) * condex_camera::CameraCalibration::sim_default().world_from_camera;
    let target_in_tcp = nalgebra::Point3::new(0.0, 0.01, 0.05);
    let points_file = |outlier: bool| {
        let mut text = String::from("mount = \"eye-to-hand\"\ndiameter_m = 0.04\n");
        for k in 0..12 {
            let a = k as f64;
            let base_from_tcp = Isometry3::new(
                Vector3::new(0.45 + 0.01 * a, -0.1 + 0.017 * a, 0.25 + 0.03 * (a * 1.3).sin()),
                Vector3::new(std::f64::consts::PI + 0.3 * (a * 0.7).sin(), 0.3 * (a * 1.1).cos(), 0.6 * (a * 0.4).sin()),
            );
            let mut seen = base_from_camera.inverse() * (base_from_tcp * target_in_tcp);
            if outlier && k == 7 {
                seen.x += 0.02;
            }
            text += &format!(
                "[[pairs]]\nbase_from_tcp = {}\ntarget_in_camera_m = [{}, {}, {}]\n",
                pose_toml(&base_from_tcp),
                seen.x,
                seen.y,
                seen.z
            );
        }
        let p = dir.path().join(if outlier { "outlier.toml" } else { "points.toml" });
        std::fs::write(&p, text).unwrap();
        p
    };
    let out_path = dir.path().join("hand_eye.toml");
    let good = points_file(false);
    let out = common::condex(&["calibrate", "hand-eye", "--points", good.to_str().unwrap(), "--out", out_path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", common::text(&out));
    assert!(common::text(&out).contains("pose 11: residual"), "{}", common::text(&out));
    let written: condex_camera::hand_eye::HandEyeFile = toml::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    let x = written.base_from_camera.unwrap().to_isometry().unwrap();
    assert!((x.translation.vector - base_from_camera.translation.vector).norm() < 1e-6);
    assert!(x.rotation.angle_to(&base_from_camera.rotation) < 1e-6);
    assert_eq!(written.residuals_m.len(), 12);
    let t = written.target_m.unwrap();
    assert!((t[1] - 0.01).abs() < 1e-6 && (t[2] - 0.05).abs() < 1e-6, "{t:?}");

    // One sphere detection 2 cm off: refused, naming the pose, and nothing written.
    let bad_out = dir.path().join("bad.toml");
    let bad = points_file(true);
    let out = common::condex(&["calibrate", "hand-eye", "--points", bad.to_str().unwrap(), "--out", bad_out.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(common::text(&out).contains("pose 7 is") && common::text(&out).contains("not written"), "{}", common::text(&out));
    assert!(!bad_out.exists());
}
