//! The Franka Research 3 model: the shipped file, its limits (Franka's rectangular box), the
//! Panda's kinematics, inverse kinematics inside the FR3's limits, and [`RobotModel`].

use condex_motion::kinematics::pose_distance;
use condex_motion::urdf::{FR3_URDF, PANDA_URDF};
use condex_motion::{DOF, Joints, MotionError, Robot, RobotModel};
use nalgebra::{Translation3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Franka's "rectangular" (position-independent) FR3 limits, control-parameters-joint-fr3-rectangular.csv.
const RECT_Q_MIN: Joints = [-2.3093, -1.5133, -2.4937, -2.7478, -2.4800, 0.8521, -2.6895];
const RECT_Q_MAX: Joints = [2.3093, 1.5133, 2.4937, -0.4461, 2.4800, 4.2094, 2.6895];
const RECT_DQ_MAX: Joints = [2.0, 1.0, 1.5, 1.25, 3.0, 1.5, 3.0];
/// The datasheet (position-dependent) FR3 limits, control-parameters-joint-fr3.csv.
const DATASHEET_Q_MIN: Joints = [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159];
const DATASHEET_Q_MAX: Joints = [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159];
const DATASHEET_DQ_MAX: Joints = [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26];

fn fr3_file() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/fr3.urdf")
}

fn random_joints(robot: &Robot, rng: &mut ChaCha8Rng) -> Joints {
    let limits = robot.limits();
    std::array::from_fn(|i| rng.random_range(limits.position_min[i]..=limits.position_max[i]))
}

#[test]
fn shipped_file_loads_and_matches_the_embedded_model() {
    let robot = Robot::load(fr3_file()).expect("config/robots/fr3.urdf is valid");
    let embedded = Robot::fr3();
    assert_eq!(robot.limits(), embedded.limits());
    assert_eq!(robot.home(), embedded.home());
    assert_eq!(robot.fk(&robot.home()), embedded.fk(&embedded.home()));
    assert_eq!(embedded.name(), "fr3");
    let names: Vec<String> = (1..=DOF).map(|i| format!("fr3_joint{i}")).collect();
    assert_eq!(embedded.joint_names(), names.as_slice());
    assert_eq!(embedded.frame_names(), ("fr3_link0", "fr3_link8", "fr3_hand_tcp"));
    assert!(robot.source_name().ends_with("fr3.urdf"));
    assert!(embedded.source_name().contains("fr3.urdf"));
}

#[test]
fn limits_are_franka_rectangular_box_with_constant_acceleration_and_jerk() {
    let robot = Robot::fr3();
    let limits = robot.limits();
    assert_eq!(limits.position_min, RECT_Q_MIN);
    assert_eq!(limits.position_max, RECT_Q_MAX);
    assert_eq!(limits.velocity, RECT_DQ_MAX);
    assert_eq!(limits.acceleration, [10.0; DOF]);
    assert_eq!(limits.jerk, [5000.0; DOF]);
}

#[test]
fn rectangular_box_lies_strictly_inside_the_datasheet_envelope() {
    let limits = Robot::fr3().limits().clone();
    for i in 0..DOF {
        assert!(DATASHEET_Q_MIN[i] < limits.position_min[i], "joint {}", i + 1);
        assert!(limits.position_max[i] < DATASHEET_Q_MAX[i], "joint {}", i + 1);
        assert!(limits.velocity[i] < DATASHEET_DQ_MAX[i], "joint {}", i + 1);
    }
    // The datasheet corners are outside the box the model uses.
    assert!(!Robot::fr3().within_limits(&DATASHEET_Q_MIN));
    assert!(!Robot::fr3().within_limits(&DATASHEET_Q_MAX));
}

#[test]
fn joint6_range_differs_from_the_panda() {
    let fr3 = Robot::fr3();
    let panda = Robot::panda();
    assert_eq!(fr3.limits().position_min[5], 0.8521);
    assert_eq!(panda.limits().position_min[5], -0.0175);
    assert_ne!(fr3.limits().position_min[5], panda.limits().position_min[5]);
    // The datasheet lower limit of joint 6 is outside the box used.
    let mut q = fr3.home();
    q[5] = 0.5445;
    assert!(!fr3.within_limits(&q), "q6 = 0.5445 (datasheet minimum) must be outside the rectangular box");
    q[5] = 0.8521;
    assert!(fr3.within_limits(&q));
    // A Panda posture with joint 6 near zero is not an FR3 posture.
    q[5] = 0.2;
    assert!(panda.within_limits(&q) && !fr3.within_limits(&q));
}

#[test]
fn home_is_the_panda_home_and_inside_the_limits() {
    let robot = Robot::fr3();
    assert_eq!(robot.home(), [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]);
    assert_eq!(robot.home(), Robot::panda().home());
    assert!(robot.within_limits(&robot.home()));
    let limits = robot.limits();
    for (i, q) in robot.home().iter().enumerate() {
        assert!(limits.position_min[i] < *q && *q < limits.position_max[i], "home joint {} = {q} at or outside the box", i + 1);
    }
}

#[test]
fn fk_equals_the_panda_fk() {
    let fr3 = Robot::fr3();
    let panda = Robot::panda();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut postures = vec![[0.0; DOF], fr3.home(), RECT_Q_MIN, RECT_Q_MAX, [1.2, 0.3, -0.5, -1.8, 0.4, 2.2, -0.3]];
    postures.extend((0..50).map(|_| random_joints(&fr3, &mut rng)));
    for q in &postures {
        assert_eq!(fr3.fk(q), panda.fk(q), "TCP at {q:?}");
        assert_eq!(fr3.fk_flange(q), panda.fk_flange(q), "flange at {q:?}");
        assert_eq!(fr3.jacobian(q), panda.jacobian(q), "Jacobian at {q:?}");
    }
    assert_eq!(fr3.flange_from_tcp(), panda.flange_from_tcp());
    assert_eq!(fr3.max_reach_m(), panda.max_reach_m());
    let flange = fr3.fk_flange(&[0.0; DOF]).translation.vector;
    assert!((flange - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-12, "flange at q = 0: {flange}");
}

/// The URDF geometry (every `<origin>` and `<axis>`) is the Panda's, line for line.
#[test]
fn urdf_geometry_is_the_panda_geometry() {
    let geometry = |text: &str| -> Vec<String> {
        text.lines().map(str::trim).filter(|l| l.starts_with("<origin") || l.starts_with("<axis")).map(str::to_owned).collect()
    };
    let fr3 = geometry(FR3_URDF);
    assert_eq!(fr3.len(), 2 * DOF + 3);
    assert_eq!(fr3, geometry(PANDA_URDF));
}

#[test]
fn ik_on_reachable_poses_stays_within_fr3_limits() {
    let robot = Robot::fr3();
    let home_tcp = robot.fk(&robot.home());
    // Poses near home, shifted in the workspace.
    for offset in [[0.1, 0.1, -0.15], [0.0, -0.2, -0.1], [-0.1, 0.0, 0.1], [0.15, 0.0, -0.25]] {
        let target = Translation3::new(offset[0], offset[1], offset[2]) * home_tcp;
        let q = robot.ik(&target, &robot.home()).unwrap_or_else(|e| panic!("offset {offset:?} is reachable: {e}"));
        assert!(robot.within_limits(&q), "{q:?} outside the FR3 limits");
        let (dp, dr) = pose_distance(&robot.fk(&q), &target);
        assert!(dp < 1e-5 && dr < 1e-4, "IK error {dp} m {dr} rad");
    }
    // Round trips from random FR3 postures, seeded nearby.
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    for _ in 0..50 {
        let q_true = random_joints(&robot, &mut rng);
        let target = robot.fk(&q_true);
        let seed = robot.limits().clamp(&std::array::from_fn(|i| q_true[i] + rng.random_range(-0.2..=0.2)));
        let q = robot.ik(&target, &seed).unwrap_or_else(|e| panic!("FK of {q_true:?} is reachable: {e}"));
        assert!(robot.within_limits(&q), "{q:?} outside the FR3 limits");
        let (dp, dr) = pose_distance(&robot.fk(&q), &target);
        assert!(dp < 1e-5 && dr < 1e-4, "IK error {dp} m {dr} rad");
    }
}

#[test]
fn ik_never_returns_a_posture_outside_the_fr3_box() {
    // Poses the Panda reaches with joint 6 below the FR3's lower limit: the FR3 either finds
    // another posture inside its box or reports that it cannot.
    let fr3 = Robot::fr3();
    let panda = Robot::panda();
    for q6 in [0.0, 0.3, 0.6] {
        let mut q = panda.home();
        q[5] = q6;
        assert!(panda.within_limits(&q) && !fr3.within_limits(&q));
        if let Ok(solution) = fr3.ik(&panda.fk(&q), &fr3.home()) {
            assert!(fr3.within_limits(&solution), "{solution:?} outside the FR3 limits");
        }
    }
}

#[derive(Debug, PartialEq, Serialize, Deserialize)]
struct Config {
    robot: RobotModel,
}

#[test]
fn robot_model_names_parse_display_and_serde() {
    assert_eq!(RobotModel::ALL, [RobotModel::Panda, RobotModel::Fr3, RobotModel::Ur5e]);
    for model in RobotModel::ALL {
        assert_eq!(model.name().parse::<RobotModel>().expect("own name parses"), model);
        assert_eq!(model.to_string(), model.name());
        assert_eq!(model.robot().name(), model.name());
        assert_eq!(Robot::from_urdf_str(model.urdf(), "test").expect("embedded URDF").limits(), model.robot().limits());

        let text = toml::to_string(&Config { robot: model }).expect("serializes");
        assert_eq!(text.trim(), format!("robot = \"{}\"", model.name()));
        assert_eq!(toml::from_str::<Config>(&text).expect("round trips"), Config { robot: model });
    }
    assert_eq!(RobotModel::Fr3.robot(), Robot::fr3());
    assert_eq!(RobotModel::Panda.robot(), Robot::panda());
    assert_eq!(" FR3 ".parse::<RobotModel>().expect("case and whitespace ignored"), RobotModel::Fr3);

    let error = "ur5".parse::<RobotModel>().expect_err("not a shipped model");
    assert!(matches!(error, MotionError::InvalidInput { .. }));
    assert!(error.to_string().contains("ur5") && error.to_string().contains("panda, fr3"), "{error}");
    // serde takes the exact lowercase names only.
    assert!(toml::from_str::<Config>("robot = \"ur5\"").is_err());
    assert!(toml::from_str::<Config>("robot = \"Fr3\"").is_err());
}
