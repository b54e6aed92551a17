//! Forward kinematics against Franka's DH table, the Jacobian against finite differences, and
//! inverse kinematics round trips.

use condex_motion::kinematics::pose_distance;
use condex_motion::{DOF, IkError, IkOptions, Joints, Robot};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Franka's modified (Craig) DH parameters: (a_{i-1}, d_i, alpha_{i-1}) for joints 1..7 and
/// the flange, from https://frankaemika.github.io/docs/control_parameters.html.
const DH: [(f64, f64, f64); 8] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
    (0.0, 0.107, 0.0),
];

/// `base_from_flange` from the DH table: T_i = RotX(alpha) TransX(a) RotZ(theta) TransZ(d).
fn dh_flange(q: &Joints) -> Isometry3<f64> {
    let mut t = Isometry3::identity();
    for (i, &(a, d, alpha)) in DH.iter().enumerate() {
        let theta = if i < DOF { q[i] } else { 0.0 };
        t = t
            * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha))
            * Translation3::new(a, 0.0, 0.0)
            * Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta))
            * Translation3::new(0.0, 0.0, d);
    }
    t
}

fn random_joints(robot: &Robot, rng: &mut ChaCha8Rng) -> Joints {
    let limits = robot.limits();
    std::array::from_fn(|i| rng.random_range(limits.position_min[i]..=limits.position_max[i]))
}

#[test]
fn flange_at_zero_is_at_franka_documented_position() {
    let robot = Robot::panda();
    let flange = robot.fk_flange(&[0.0; DOF]);
    let p = flange.translation.vector;
    assert!((p - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-12, "flange at q = 0: {p}");
    // At q = 0 the flange points down (z axis of the flange = -z of the base).
    let z = flange.rotation * Vector3::z();
    assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12, "flange z axis {z}");
}

#[test]
fn fk_matches_dh_table_and_hand_offset() {
    let robot = Robot::panda();
    let tcp_from_flange_expected =
        Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4))
            * Translation3::new(0.0, 0.0, 0.1034);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut configurations = vec![robot.home(), [0.0; DOF]];
    configurations.extend((0..50).map(|_| random_joints(&robot, &mut rng)));
    for q in configurations {
        let expected_flange = dh_flange(&q);
        let (dp, dr) = pose_distance(&robot.fk_flange(&q), &expected_flange);
        assert!(dp < 1e-12 && dr < 1e-9, "flange mismatch at {q:?}: {dp} m, {dr} rad");
        let (dp, dr) = pose_distance(&robot.fk(&q), &(expected_flange * tcp_from_flange_expected));
        assert!(dp < 1e-12 && dr < 1e-9, "TCP mismatch at {q:?}: {dp} m, {dr} rad");
    }
}

#[test]
fn home_tcp_is_in_front_of_the_robot_pointing_down() {
    let robot = Robot::panda();
    let tcp = robot.fk(&robot.home());
    let p = tcp.translation.vector;
    // Independently from the DH table: ~0.307 m in front, centered, ~0.487 m up (flange 0.59 m
    // minus the 0.1034 m hand).
    let expected = (dh_flange(&robot.home()) * Translation3::new(0.0, 0.0, 0.1034)).translation.vector;
    assert!((p - expected).norm() < 1e-12);
    assert!((p.x - 0.307).abs() < 0.005 && p.y.abs() < 0.001 && (p.z - 0.487).abs() < 0.005, "home TCP at {p}");
    let z = tcp.rotation * Vector3::z();
    assert!(z.z < -0.999, "home TCP z axis {z} should point down");
}

#[test]
fn jacobian_matches_finite_differences_of_fk() {
    let robot = Robot::panda();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let h = 1e-6;
    for _ in 0..20 {
        let q = random_joints(&robot, &mut rng);
        let jacobian = robot.jacobian(&q);
        let base = robot.fk(&q);
        for i in 0..DOF {
            let mut q_plus = q;
            let mut q_minus = q;
            q_plus[i] += h;
            q_minus[i] -= h;
            let (plus, minus) = (robot.fk(&q_plus), robot.fk(&q_minus));
            let linear = (plus.translation.vector - minus.translation.vector) / (2.0 * h);
            let angular = (plus.rotation * minus.rotation.inverse()).scaled_axis() / (2.0 * h);
            let column = jacobian.column(i);
            assert!((column.fixed_rows::<3>(0) - linear).norm() < 1e-7, "joint {i} linear: {} vs {linear}", column.fixed_rows::<3>(0));
            assert!((column.fixed_rows::<3>(3) - angular).norm() < 1e-7, "joint {i} angular: {} vs {angular}", column.fixed_rows::<3>(3));
        }
        let _ = base;
    }
}

/// 200 random configurations inside the limits -> FK -> IK -> FK. From a seed near the
/// solution (every joint perturbed by up to 0.2 rad) all must be solved; from home, a high
/// fraction (the solver's restarts cover the joint space, but a pose whose only solutions lie
/// in a corner of the joint box may need more restarts than the default).
#[test]
fn ik_round_trips_random_configurations() {
    let robot = Robot::panda();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut solved_near = 0;
    let mut solved_home = 0;
    let mut worst = (0.0f64, 0.0f64);
    let mut iterations = 0usize;
    // CONDEX_IK_ROUND_TRIPS=5000 for a longer measurement.
    let n: usize = std::env::var("CONDEX_IK_ROUND_TRIPS").ok().and_then(|s| s.parse().ok()).unwrap_or(200);
    let mut attempts_from_home = vec![0usize; 32];
    let started = std::time::Instant::now();
    for _ in 0..n {
        let q_true = random_joints(&robot, &mut rng);
        let target = robot.fk(&q_true);
        let near_seed = robot.limits().clamp(&std::array::from_fn(|i| q_true[i] + rng.random_range(-0.2..=0.2)));
        for (seed, counter) in [(near_seed, &mut solved_near), (robot.home(), &mut solved_home)] {
            match robot.ik_with(&target, &seed, &IkOptions::default()) {
                Ok(solution) => {
                    assert!(robot.within_limits(&solution.q));
                    let (dp, dr) = pose_distance(&robot.fk(&solution.q), &target);
                    assert!(dp < 1e-4 && dr.to_degrees() < 0.1, "IK error {dp} m {dr} rad");
                    worst = (worst.0.max(dp), worst.1.max(dr.to_degrees()));
                    iterations += solution.iterations;
                    if seed == robot.home() {
                        attempts_from_home[solution.attempts.min(31)] += 1;
                    }
                    *counter += 1;
                }
                Err(e) => eprintln!("not solved from {}: {e}", if seed == robot.home() { "home" } else { "near seed" }),
            }
        }
    }
    eprintln!(
        "IK round trips: {solved_near}/{n} from a near seed, {solved_home}/{n} from home; worst error {:.2e} m, {:.2e} deg; {:.1} iterations per solve; {:.1} ms total",
        worst.0,
        worst.1,
        iterations as f64 / (solved_near + solved_home) as f64,
        started.elapsed().as_secs_f64() * 1e3
    );
    eprintln!("attempts needed from home (index = attempts): {attempts_from_home:?}");
    assert_eq!(solved_near, n, "every pose must be solved from a nearby seed");
    assert!(solved_home as f64 >= 0.95 * n as f64, "from home only {solved_home}/{n} solved");
}

#[test]
fn ik_from_the_solution_returns_it() {
    let robot = Robot::panda();
    let q = robot.home();
    let solution = robot.ik(&robot.fk(&q), &q).expect("home is reachable from home");
    assert_eq!(solution, q);
}

#[test]
fn pose_two_meters_away_is_unreachable_with_a_clear_message() {
    let robot = Robot::panda();
    let target = Isometry3::translation(2.0, 0.0, 0.5);
    let error = robot.ik(&target, &robot.home()).expect_err("2 m is beyond the Panda's reach");
    match &error {
        IkError::Unreachable { position_error_m, distance_from_shoulder_m, .. } => {
            assert!(*position_error_m > 0.9, "position error {position_error_m}");
            assert!(*distance_from_shoulder_m > 1.9);
        }
        other => panic!("expected Unreachable, got {other:?}"),
    }
    let message = error.to_string();
    assert!(message.contains("out of reach") && message.contains("0.855"), "{message}");
}

#[test]
fn reachable_distance_but_impossible_orientation_reports_errors() {
    let robot = Robot::panda();
    // Right at the base, inside the first link: no configuration reaches it.
    let target = Isometry3::translation(0.0, 0.0, 0.05);
    let error = robot.ik(&target, &robot.home()).expect_err("inside the base is unreachable");
    match &error {
        IkError::Unreachable { position_error_m, attempts, closest_q, .. } => {
            assert!(*position_error_m > 1e-3);
            assert!(*attempts > 1, "restarts were tried");
            assert!(robot.within_limits(closest_q));
        }
        other => panic!("expected Unreachable, got {other:?}"),
    }
    assert!(error.to_string().contains("unreachable within the joint limits"), "{error}");
}

#[test]
fn non_finite_target_or_seed_is_an_error() {
    let robot = Robot::panda();
    let nan_target = Isometry3::translation(f64::NAN, 0.0, 0.5);
    assert!(matches!(robot.ik(&nan_target, &robot.home()), Err(IkError::NonFinite { what: "target pose translation", .. })));
    let mut bad_rotation = robot.fk(&robot.home());
    bad_rotation.rotation = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::INFINITY, 0.0, 0.0, 0.0));
    assert!(matches!(robot.ik(&bad_rotation, &robot.home()), Err(IkError::NonFinite { what: "target pose rotation", .. })));
    let mut seed = robot.home();
    seed[3] = f64::NEG_INFINITY;
    let error = robot.ik(&robot.fk(&robot.home()), &seed).expect_err("infinite seed");
    assert!(matches!(error, IkError::NonFinite { what: "seed", index: 3, .. }));
    assert!(error.to_string().contains("finite"));
}

#[test]
fn within_limits_and_limits_are_the_panda_values() {
    let robot = Robot::panda();
    let limits = robot.limits();
    assert_eq!(limits.position_min, [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]);
    assert_eq!(limits.position_max, [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]);
    assert_eq!(limits.velocity, [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]);
    assert_eq!(limits.acceleration, [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]);
    assert_eq!(limits.jerk, [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]);
    assert_eq!(robot.home(), [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]);
    assert!(robot.within_limits(&robot.home()));
    assert!(!robot.within_limits(&[0.0; DOF]), "q4 = 0 is above joint 4's upper limit");
    let mut nan = robot.home();
    nan[0] = f64::NAN;
    assert!(!robot.within_limits(&nan));
    assert_eq!(robot.frame_names(), ("panda_link0", "panda_link8", "panda_hand_tcp"));
}
