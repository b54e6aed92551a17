//! The UR5e model: the shipped file against Universal Robots' published DH table (an
//! independent statement of the same kinematics), its six joints in condex's seven slots (the
//! seventh held at 0 by FK, the Jacobian, IK and planning), and a whole pick planned on it.

use condex_motion::kinematics::pose_distance;
use condex_motion::{DOF, GraspMotionConfig, JointSample, Joints, PlaceTarget, Robot, RobotModel, plan_grasp};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// UR's DH parameters for the UR5e (universal-robots.com, "DH parameters for calculations of
/// kinematics and dynamics"): d, a, alpha per joint.
const DH_D: [f64; 6] = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
const DH_A: [f64; 6] = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
const DH_ALPHA: [f64; 6] = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];

/// The tool flange in UR's "Base" frame by the standard DH product Rz(q) Tz(d) Tx(a) Rx(alpha).
fn dh_base_from_tool0(q: &Joints) -> Isometry3<f64> {
    (0..6).fold(Isometry3::identity(), |t, i| {
        t * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), q[i]))
            * Isometry3::translation(DH_A[i], 0.0, DH_D[i])
            * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), DH_ALPHA[i]))
    })
}

fn random_joints(robot: &Robot, rng: &mut ChaCha8Rng) -> Joints {
    let limits = robot.limits();
    std::array::from_fn(|i| if i < robot.dof() { rng.random_range(limits.position_min[i]..=limits.position_max[i]) } else { 0.0 })
}

#[test]
fn the_shipped_file_is_six_named_joints_with_the_seventh_slot_held_at_zero() {
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/ur5e.urdf");
    let robot = Robot::load(file).expect("config/robots/ur5e.urdf is valid");
    let embedded = RobotModel::Ur5e.robot();
    assert_eq!((robot.limits(), robot.home()), (embedded.limits(), embedded.home()));
    assert_eq!(robot.fk(&robot.home()), embedded.fk(&embedded.home()));
    assert_eq!(robot.dof(), 6);
    let names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"];
    assert_eq!(robot.joint_names(), names.map(String::from).as_slice());
    assert_eq!(robot.frame_names(), ("base_link", "tool0", "gripper_tcp"));
    let l = robot.limits();
    assert_eq!((l.position_min[6], l.position_max[6]), (0.0, 0.0), "the seventh slot cannot move");
    assert!(l.velocity[6] > 0.0 && l.acceleration[6] > 0.0 && l.jerk[6] > 0.0, "a planner still takes it");
    assert_eq!(l.velocity[..6], [PI; 6]);
    assert_eq!((l.position_min[2], l.position_max[2]), (-PI, PI), "the elbow: +-180 deg");
    assert_eq!(robot.home()[6], 0.0);
    assert_eq!("UR5e".parse::<RobotModel>().unwrap(), RobotModel::Ur5e);
}

#[test]
fn forward_kinematics_matches_urs_dh_table_everywhere() {
    let robot = Robot::ur5e();
    // base_link is REP-103 (x forward); UR's Base is it turned pi about z.
    let base_link_from_base = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI));
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let q = random_joints(&robot, &mut rng);
        let (dp, dr) = pose_distance(&robot.fk_flange(&q), &(base_link_from_base * dh_base_from_tool0(&q)));
        assert!(dp < 1e-9 && dr < 1e-9, "q = {q:?}: {dp} m, {dr} rad");
        // The TCP: 0.174 m along tool0's z.
        let tcp_in_tool0 = robot.fk_flange(&q).inverse() * robot.fk(&q);
        assert!((tcp_in_tool0.translation.vector - Vector3::new(0.0, 0.0, 0.174)).norm() < 1e-12);
    }
    // The all-zero posture, by the table: tool0 at (a2 + a3, -(d4 + d6), d1 - d5) in UR's
    // Base, which is (0.8172, 0.2329, 0.0628) in base_link.
    let zero = robot.fk_flange(&[0.0; DOF]).translation.vector;
    assert!((zero - Vector3::new(0.8172, 0.2329, 0.0628)).norm() < 1e-4, "{zero:?}");
}

#[test]
fn home_points_the_gripper_down_in_front_of_the_base() {
    let robot = Robot::ur5e();
    let home = robot.fk(&robot.home());
    let z = home.rotation * Vector3::z();
    assert!(z.dot(&-Vector3::z()) > 0.999, "the approach axis points down: {z:?}");
    let p = home.translation.vector;
    assert!(p.x > 0.3 && p.z > 0.2 && p.z < 0.6, "in front of the base, above the table: {p:?}");
}

#[test]
fn the_jacobian_ignores_the_seventh_slot_and_ik_never_moves_it() {
    let robot = Robot::ur5e();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut solved = 0;
    for _ in 0..60 {
        let q = random_joints(&robot, &mut rng);
        assert!(robot.jacobian(&q).column(6).iter().all(|&v| v == 0.0));
        let target = robot.fk(&q);
        // Seeded near the answer, as a tracking solve is: the solution is one of the arm's own.
        let seed: Joints = std::array::from_fn(|i| if i < 6 { q[i] + rng.random_range(-0.2..0.2) } else { 0.0 });
        let Ok(solution) = robot.ik(&target, &seed) else { continue };
        solved += 1;
        assert_eq!(solution[6], 0.0);
        let (dp, dr) = pose_distance(&robot.fk(&solution), &target);
        assert!(dp < 1e-5 && dr < 1e-4, "{dp} m, {dr} rad");
    }
    assert!(solved >= 55, "IK from a near seed solved {solved} of 60");
}

#[test]
fn a_pick_in_front_of_the_base_is_planned_within_the_limits_with_the_seventh_slot_still() {
    let robot = Robot::ur5e();
    let start = JointSample::at_rest(robot.home());
    let grasp = Isometry3::from_parts(Translation3::new(0.55, 0.05, 0.03), UnitQuaternion::from_euler_angles(PI, 0.0, 0.3));
    // The default place is a Panda posture: a UR5e places at a pose (config/cell-ur-ros2.toml's).
    let config =
        GraspMotionConfig { place: PlaceTarget::Pose { xyz_m: [0.3, -0.35, 0.35], rpy_rad: [PI, 0.0, 0.0] }, ..Default::default() };
    let plan = plan_grasp(&robot, &start, &grasp, &config).expect("a pick the UR5e reaches");
    let mut n = 0;
    for (_, s) in plan.samples() {
        n += 1;
        assert_eq!((s.q[6], s.dq[6]), (0.0, 0.0));
        assert!(robot.within_limits(&s.q));
        assert!((0..6).all(|j| s.dq[j].abs() <= robot.limits().velocity[j] + 1e-9));
    }
    assert!(n > 1000, "{n} samples");
}
