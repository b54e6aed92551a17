//! Joint motions, Cartesian lines and grasp plans: limits, continuity, start and end states.

use condex_motion::grasp::{GraspMotionConfig, Phase, PlaceTarget, plan_grasp};
use condex_motion::kinematics::pose_distance;
use condex_motion::{
    CONTROL_DT_S, CartesianLimits, DOF, JointSample, Joints, LimitScale, MotionError, Robot, cartesian_line, check_limits, joint_motion,
};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

const DT: f64 = CONTROL_DT_S;

/// A top-down grasp (TCP z pointing down) at `xyz`, the hand's fingers along base y.
fn top_down_grasp(x: f64, y: f64, z: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0))
}

fn assert_continuous_and_within(samples: &[JointSample], robot: &Robot, scale: &LimitScale) {
    if let Err(violation) = check_limits(samples, &robot.limits().scaled(scale), DT) {
        panic!("limit violation: {violation}");
    }
}

fn assert_ends_at_rest(samples: &[JointSample], target: &Joints) {
    let last = samples.last().expect("non-empty");
    assert!(last.is_at_rest(0.0), "last sample not at rest: {last:?}");
    assert_eq!(&last.q, target);
}

#[test]
fn joint_motion_from_rest_stays_within_scaled_limits_and_ends_at_target() {
    let robot = Robot::panda();
    let scale = LimitScale::default();
    let start = JointSample::at_rest(robot.home());
    let target = [1.2, 0.3, -0.5, -1.8, 0.4, 2.2, -0.3];
    let samples = joint_motion(&robot, &start, &target, &scale, DT).expect("plannable");
    assert_eq!(samples[0], start);
    assert_ends_at_rest(&samples, &target);
    assert_continuous_and_within(&samples, &robot, &scale);
    // Joint 1 moves 1.2 rad at <= 1.0875 rad/s: the motion cannot be faster than that.
    let duration_s = (samples.len() - 1) as f64 * DT;
    assert!(duration_s > 1.2 / (2.175 * 0.5) && duration_s < 4.0, "duration {duration_s} s");
    // Time-optimal: the limiting joint uses its full scaled velocity or acceleration.
    let scaled = robot.limits().scaled(&scale);
    let peak_ratio = samples
        .iter()
        .flat_map(|s| (0..DOF).map(move |j| (s.dq[j].abs() / scaled.velocity[j]).max(s.ddq[j].abs() / scaled.acceleration[j])))
        .fold(0.0, f64::max);
    assert!(peak_ratio > 0.99, "peak fraction of the scaled limits {peak_ratio}");
}

#[test]
fn joint_motion_to_the_start_is_a_single_sample() {
    let robot = Robot::panda();
    let start = JointSample::at_rest(robot.home());
    let samples = joint_motion(&robot, &start, &robot.home(), &LimitScale::default(), DT).expect("trivial");
    assert_eq!(samples, vec![start]);
}

#[test]
fn replanning_from_a_moving_state_is_continuous() {
    let robot = Robot::panda();
    let scale = LimitScale::default();
    let first_target = [1.0, 0.2, 0.3, -1.5, 0.2, 2.0, 0.0];
    let first = joint_motion(&robot, &JointSample::at_rest(robot.home()), &first_target, &scale, DT).expect("plannable");
    // Replan from the middle of the first motion (moving, accelerating) to a new target.
    let mid = first[first.len() / 3];
    assert!(mid.dq.iter().any(|v| v.abs() > 0.1), "the mid state moves: {mid:?}");
    let second_target = [-0.5, -0.3, 0.0, -2.0, 0.0, 1.8, 0.5];
    let second = joint_motion(&robot, &mid, &second_target, &scale, DT).expect("replannable");
    assert_eq!(second[0], mid);
    let mut stitched: Vec<JointSample> = first[..=first.len() / 3].to_vec();
    stitched.extend_from_slice(&second[1..]);
    assert_continuous_and_within(&stitched, &robot, &scale);
    assert_ends_at_rest(&stitched, &second_target);
}

#[test]
fn joint_motion_rejects_bad_input_with_named_arguments() {
    let robot = Robot::panda();
    let scale = LimitScale::default();
    let start = JointSample::at_rest(robot.home());
    let mut nan_target = robot.home();
    nan_target[2] = f64::NAN;
    let error = joint_motion(&robot, &start, &nan_target, &scale, DT).expect_err("NaN target");
    assert!(error.to_string().contains("target_q"), "{error}");
    let outside = [0.0; DOF];
    let error = joint_motion(&robot, &start, &outside, &scale, DT).expect_err("q4 = 0 is outside");
    assert!(error.to_string().contains("joint 4"), "{error}");
    let error = joint_motion(&robot, &start, &robot.home(), &LimitScale { velocity: 1.5, ..scale }, DT).expect_err("scale > 1");
    assert!(error.to_string().contains("velocity"), "{error}");
    let error = joint_motion(&robot, &start, &robot.home(), &scale, 0.0).expect_err("dt = 0");
    assert!(error.to_string().contains("dt_s"), "{error}");
    let mut moving_nan = start;
    moving_nan.dq[0] = f64::INFINITY;
    assert!(matches!(joint_motion(&robot, &moving_nan, &robot.home(), &scale, DT), Err(MotionError::InvalidInput { .. })));
}

/// Distance of `p` from the segment `a`-`b`.
fn distance_to_segment(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

#[test]
fn cartesian_line_keeps_the_tcp_on_the_line() {
    let robot = Robot::panda();
    let scale = LimitScale::default();
    let start_q = robot.home();
    let start = robot.fk(&start_q);
    // 20 cm sideways and 10 cm down, turning the hand 30 degrees about the vertical.
    let goal = Translation3::new(0.05, 0.2, -0.1) * start * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5);
    let samples = cartesian_line(&robot, &start_q, &goal, &CartesianLimits::default(), &scale, DT).expect("feasible line");
    assert_eq!(samples[0], JointSample::at_rest(start_q));
    assert!(samples.last().is_some_and(|s| s.is_at_rest(0.0)));
    assert_continuous_and_within(&samples, &robot, &scale);
    let (a, b) = (Point3::from(start.translation.vector), Point3::from(goal.translation.vector));
    let mut worst_m = 0.0f64;
    for s in &samples {
        let tcp = robot.fk(&s.q);
        worst_m = worst_m.max(distance_to_segment(&Point3::from(tcp.translation.vector), &a, &b));
    }
    assert!(worst_m < 0.5e-3, "TCP left the line by {worst_m} m");
    let (dp, dr) = pose_distance(&robot.fk(&samples.last().unwrap().q), &goal);
    assert!(dp < 1e-6 && dr < 1e-6, "end pose off by {dp} m, {dr} rad");
    // 0.2236 m at <= 0.1 m/s takes more than 2.2 s.
    assert!(samples.len() as f64 * DT > 2.2);
}

#[test]
fn cartesian_line_slows_down_for_the_joint_limits() {
    let robot = Robot::panda();
    // Fast Cartesian limits with a tiny joint velocity fraction: the joints bind.
    let fast = CartesianLimits { speed_m_s: 1.0, acceleration_m_s2: 5.0, jerk_m_s3: 50.0, ..CartesianLimits::default() };
    let scale = LimitScale { velocity: 0.05, acceleration: 0.3, jerk: 0.1 };
    let start_q = robot.home();
    let goal = Translation3::new(0.0, 0.0, -0.15) * robot.fk(&start_q);
    let samples = cartesian_line(&robot, &start_q, &goal, &fast, &scale, DT).expect("feasible after slowing down");
    assert_continuous_and_within(&samples, &robot, &scale);
    // At the requested 1 m/s the line would take well under a second.
    assert!(samples.len() as f64 * DT > 1.0, "{} samples", samples.len());
}

#[test]
fn cartesian_line_out_of_the_workspace_fails_clearly() {
    let robot = Robot::panda();
    let start_q = robot.home();
    let goal = Translation3::new(1.0, 0.0, 0.0) * robot.fk(&start_q);
    let error = cartesian_line(&robot, &start_q, &goal, &CartesianLimits::default(), &LimitScale::default(), DT)
        .expect_err("1.3 m ahead is unreachable");
    let message = error.to_string();
    assert!(matches!(error, MotionError::CartesianInfeasible { .. }), "{message}");
    assert!(message.contains("lost the line"), "{message}");
}

fn plan_default(robot: &Robot, current: &JointSample, grasp: &Isometry3<f64>) -> condex_motion::GraspPlan {
    plan_grasp(robot, current, grasp, &GraspMotionConfig::default()).unwrap_or_else(|e| panic!("plan failed: {e}"))
}

#[test]
fn grasp_plan_has_every_phase_in_order_and_is_continuous() {
    let robot = Robot::panda();
    let config = GraspMotionConfig::default();
    let current = JointSample::at_rest(robot.home());
    let grasp = top_down_grasp(0.5, 0.1, 0.05);
    let plan = plan_default(&robot, &current, &grasp);

    let phases: Vec<Phase> = plan.segments.iter().map(|s| s.phase).collect();
    assert_eq!(phases, Phase::ALL.to_vec());
    let all: Vec<JointSample> = plan.samples().map(|(_, s)| *s).collect();
    assert_eq!(all.len(), plan.sample_count());
    assert_eq!(all[0], current);
    assert_continuous_and_within(&all, &robot, &config.joint_scale);
    assert_ends_at_rest(&all, &robot.home());
    assert!((plan.duration_s() - (all.len() - 1) as f64 * DT).abs() < 1e-9);

    // The approach ends at the grasp; the pregrasp is 10 cm above it (z of the grasp points down).
    let approach = plan.segment(Phase::Approach).unwrap();
    let pregrasp_q = plan.segment(Phase::ToPregrasp).unwrap().samples.last().unwrap().q;
    let pregrasp = robot.fk(&pregrasp_q);
    assert!((pregrasp.translation.vector - Vector3::new(0.5, 0.1, 0.15)).norm() < 1e-5, "pregrasp at {}", pregrasp.translation.vector);
    let grasp_q = approach.samples.last().unwrap().q;
    let (dp, dr) = pose_distance(&robot.fk(&grasp_q), &grasp);
    assert!(dp < 1e-5 && dr < 1e-5, "grasp reached to {dp} m {dr} rad");

    // Close and open hold still for 0.5 s.
    for phase in [Phase::Close, Phase::Open] {
        let segment = plan.segment(phase).unwrap();
        assert_eq!(segment.samples.len(), 500);
        assert!(segment.samples.iter().all(|s| s.is_at_rest(0.0) && s.q == segment.samples[0].q));
    }
    assert!((plan.phase_duration_s(Phase::Close) - 0.5).abs() < 1e-9);

    // The lift ends 15 cm above the grasp with the same orientation.
    let lifted_q = plan.segment(Phase::Lift).unwrap().samples.last().unwrap().q;
    let (dp, dr) = pose_distance(&robot.fk(&lifted_q), &(Translation3::new(0.0, 0.0, 0.15) * grasp));
    assert!(dp < 1e-5 && dr < 1e-5);

    // The place segment ends at the configured posture.
    let PlaceTarget::Joints { q_rad } = config.place else { unreachable!() };
    assert_eq!(plan.segment(Phase::Place).unwrap().samples.last().unwrap().q, q_rad);
}

#[test]
fn grasp_plan_approach_and_lift_are_straight_vertical_lines() {
    let robot = Robot::panda();
    let grasp = top_down_grasp(0.45, -0.15, 0.1);
    let plan = plan_default(&robot, &JointSample::at_rest(robot.home()), &grasp);
    for phase in [Phase::Approach, Phase::Lift] {
        for s in &plan.segment(phase).unwrap().samples {
            let p = robot.fk(&s.q).translation.vector;
            let horizontal = ((p.x - 0.45).powi(2) + (p.y + 0.15).powi(2)).sqrt();
            assert!(horizontal < 0.5e-3, "{phase}: TCP {horizontal} m off the vertical");
        }
    }
}

#[test]
fn grasp_plan_from_a_moving_state_starts_there_and_is_continuous() {
    let robot = Robot::panda();
    let config = GraspMotionConfig::default();
    let earlier = joint_motion(&robot, &JointSample::at_rest(robot.home()), &[0.6, 0.0, 0.0, -2.0, 0.0, 2.0, 0.8], &config.joint_scale, DT)
        .expect("plannable");
    let moving = earlier[earlier.len() / 2];
    let plan = plan_default(&robot, &moving, &top_down_grasp(0.4, 0.3, 0.08));
    let all: Vec<JointSample> = plan.samples().map(|(_, s)| *s).collect();
    assert_eq!(all[0], moving);
    assert_continuous_and_within(&all, &robot, &config.joint_scale);
    assert_ends_at_rest(&all, &robot.home());
}

#[test]
fn grasp_plan_to_a_place_pose() {
    let robot = Robot::panda();
    let config = GraspMotionConfig {
        place: PlaceTarget::Pose { xyz_m: [0.3, -0.4, 0.3], rpy_rad: [std::f64::consts::PI, 0.0, 0.0] },
        ..GraspMotionConfig::default()
    };
    let plan = plan_grasp(&robot, &JointSample::at_rest(robot.home()), &top_down_grasp(0.5, 0.0, 0.1), &config).expect("plannable");
    let placed_q = plan.segment(Phase::Place).unwrap().samples.last().unwrap().q;
    let p = robot.fk(&placed_q).translation.vector;
    assert!((p - Vector3::new(0.3, -0.4, 0.3)).norm() < 1e-5, "placed at {p}");
}

#[test]
fn unreachable_grasp_or_pregrasp_fails_with_the_pose_named() {
    let robot = Robot::panda();
    let current = JointSample::at_rest(robot.home());
    let far = top_down_grasp(1.5, 0.0, 0.1);
    let error = plan_grasp(&robot, &current, &far, &GraspMotionConfig::default()).expect_err("1.5 m is out of reach");
    assert!(matches!(&error, MotionError::Ik { what, .. } if what == "grasp pose"), "{error}");
    assert!(error.to_string().contains("out of reach"), "{error}");

    // A top-down grasp at the top of the workspace: reachable (the Panda reaches top-down
    // poses up to z ~ 0.81 m at x = 0.3 m), but its pregrasp 10 cm higher is not.
    let high = top_down_grasp(0.3, 0.0, 0.78);
    robot.ik(&high, &robot.home()).expect("the grasp itself is reachable");
    let error = plan_grasp(&robot, &current, &high, &GraspMotionConfig::default()).expect_err("pregrasp too high");
    assert!(matches!(&error, MotionError::Ik { what, .. } if what.starts_with("pregrasp pose")), "{error}");
    assert!(error.to_string().contains("0.100 m back along the grasp's approach axis"), "{error}");
}

#[test]
fn grasp_config_validation_names_the_field() {
    let bad = GraspMotionConfig { lift_height_m: -0.1, ..GraspMotionConfig::default() };
    let error = bad.validate().expect_err("negative lift");
    assert!(matches!(&error, MotionError::Config { field, .. } if field == "lift_height_m"), "{error}");
    let bad = GraspMotionConfig { joint_scale: LimitScale { jerk: 0.0, ..LimitScale::default() }, ..GraspMotionConfig::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("`joint_scale.jerk`"));
    let bad = GraspMotionConfig {
        cartesian: CartesianLimits { speed_m_s: f64::NAN, ..CartesianLimits::default() },
        ..GraspMotionConfig::default()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("`cartesian.speed_m_s`"));
    GraspMotionConfig::default().validate().expect("defaults are valid");
}

#[test]
fn grasp_config_reads_toml_and_rejects_unknown_fields() {
    let config = GraspMotionConfig::from_toml_str(
        r#"
        approach_distance_m = 0.08
        lift_height_m = 0.2
        [joint_scale]
        velocity = 0.4
        [place]
        kind = "pose"
        xyz_m = [0.3, -0.4, 0.3]
        rpy_rad = [3.14159, 0.0, 0.0]
        "#,
        "test.toml",
    )
    .expect("valid TOML");
    assert_eq!(config.approach_distance_m, 0.08);
    assert_eq!(config.joint_scale, LimitScale { velocity: 0.4, ..LimitScale::default() });
    assert!(matches!(config.place, PlaceTarget::Pose { .. }));
    assert_eq!(config.close_hold_s, 0.5);

    let error = GraspMotionConfig::from_toml_str("approach_distance = 0.1", "test.toml").expect_err("unknown field");
    assert!(error.to_string().contains("test.toml") && error.to_string().contains("approach_distance"), "{error}");
    let error = GraspMotionConfig::from_toml_str("[place]\nkind = \"joints\"\nq_rad = [0,0,0,-1,0,1,0]\nextra = 1", "test.toml")
        .expect_err("unknown place field");
    assert!(error.to_string().contains("extra"), "{error}");
    let error = GraspMotionConfig::from_toml_str("close_hold_s = -1.0", "test.toml").expect_err("negative hold");
    assert!(error.to_string().contains("close_hold_s"), "{error}");
}

#[test]
fn check_limits_reports_jumps_and_overspeed() {
    let robot = Robot::panda();
    let limits = robot.limits();
    let home = robot.home();
    let mut jumped = home;
    jumped[2] += 0.01;
    let violation = check_limits(&[JointSample::at_rest(home), JointSample::at_rest(jumped)], limits, DT).expect_err("10 mrad in 1 ms");
    assert!(violation.to_string().contains("joint 3"), "{violation}");
    let mut fast = JointSample::at_rest(home);
    fast.dq[6] = 3.0;
    assert!(check_limits(&[fast], limits, DT).is_err());
    let mut outside = JointSample::at_rest(home);
    outside.q[3] = 0.0;
    assert!(check_limits(&[outside], limits, DT).unwrap_err().to_string().contains("outside"));
    check_limits(&[JointSample::at_rest(home); 3], limits, DT).expect("standing still is fine");
}
