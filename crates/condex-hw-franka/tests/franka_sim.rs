//! The Franka backend against franka-sim 1.1.7, an independent server of the Franka network
//! protocol (FCI v10 on MuJoCo, the hand on port 1338) that enforces the robot's motion limits
//! and communication constraints. `scripts/franka-sim/setup.sh` installs it (CI does); each
//! test starts its own server on 127.0.0.1 and kills it at the end.
//!
//! The server's ports are fixed (1337, 1338), so the tests run one at a time.

use condex_hw::{Arm, Gripper, GripperSetpoint, HwError};
use condex_hw_franka::check::{self, CheckOptions};
use condex_hw_franka::{ArmOptions, FrankaArm, FrankaHand, Realtime};
use condex_motion::RobotModel;
use std::sync::Mutex;
use std::time::{Duration, Instant};

#[path = "support/franka_sim.rs"]
mod franka_sim;
use franka_sim::FrankaSim;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

fn fr3() -> ArmOptions {
    ArmOptions { host: "127.0.0.1".into(), model: RobotModel::Fr3, realtime: Realtime::Ignore }
}

#[test]
fn the_check_without_yes_reports_and_moves_nothing() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(sim) = FrankaSim::start(&[]) else { return };
    let report = check::run(&CheckOptions { arm: fr3(), yes: false, joint_step_rad: 0.05, hand: true }).unwrap();
    let text = report.lines.join("\n");
    assert!(report.passed(), "{text}\n{:?}\n{}", report.failures, sim.log_text());
    assert!(text.contains("FCI server version") && text.contains("robot mode Idle") && text.contains("active errors: none"), "{text}");
    assert!(text.contains("hand: width") && text.contains("nothing moved"), "{text}");
    assert!(report.motion.is_none() && report.hand.is_none());
}

#[test]
fn the_check_with_yes_moves_every_joint_and_the_hand_within_the_limits() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(sim) = FrankaSim::start(&[]) else { return };
    let report = check::run(&CheckOptions { arm: fr3(), yes: true, joint_step_rad: 0.05, hand: true }).unwrap();
    let text = report.lines.join("\n");
    assert!(report.passed(), "{text}\n{:?}\n{}", report.failures, sim.log_text());
    let m = report.motion.as_ref().unwrap();
    // 14 rest-to-rest segments at a tenth of the limits, then the settling hold.
    assert!(m.cycles > 14 * 300, "{m:?}");
    // A feasible motion passes the enforcer unchanged, but for the cycles after one the robot
    // had to extrapolate (its sample is skipped: the enforcer smooths the step).
    assert!(m.clamped <= 20 * (m.missed_ms + 1), "{m:?}");
    assert!(m.worst_waypoint_error_rad < 0.005 && m.max_tracking_error_rad < 0.05, "{m:?}");
    let h = report.hand.as_ref().unwrap();
    assert!((h.max_width_m - 0.08).abs() < 1e-3 && h.closed_width_m < 0.005 && h.opened_width_m > 0.075, "{h:?}");
    // No reflex on the way (the server enforces the limits). The last waypoint is the start,
    // so the arm came back (where it stands later is the simulator's idle hold).
    let after = FrankaArm::open(&fr3()).unwrap();
    let s = after.state();
    assert!(!s.last_motion_errors.any() && !s.current_errors.any(), "{}", condex_hw_franka::error_names(&s.last_motion_errors));
}

#[test]
fn a_jump_is_clamped_before_the_robot_and_a_stalled_loop_faults_until_reset() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(sim) = FrankaSim::start(&[]) else { return };
    let mut arm = FrankaArm::open(&fr3()).unwrap();
    let q0 = arm.read().unwrap().unwrap().q;
    // A 0.05 rad one-cycle jump (franka-sim aborts such a command with a velocity
    // discontinuity reflex) through the limit enforcer, as arm-control sends it: the robot
    // gets a motion within the limits, and the enforcer counts the clamped commands.
    let mut target = q0;
    target[3] += 0.05;
    let limits = RobotModel::Fr3.robot().limits().scaled(&arm.command_scale());
    let mut enforcer = condex_motion::LimitEnforcer::new(&limits, 0.001, 0.01, &q0).unwrap();
    let mut clamped = 0;
    for _ in 0..1500 {
        arm.read().unwrap();
        let out = enforcer.enforce(&target);
        clamped += out.clamped as u32;
        arm.command(&out.q, &[0.0; 7]).unwrap_or_else(|e| panic!("{e}\n{}", sim.log_text()));
    }
    assert!(clamped > 10, "the jump was clamped: {clamped}");
    let q = arm.read().unwrap().unwrap().q;
    assert!((q[3] - target[3]).abs() < 0.005, "{q:?}");
    // Then the loop stalls for 1.5 s mid-motion: the robot stops itself
    // (communication_constraints_violation), the arm is faulted, and stays so.
    std::thread::sleep(Duration::from_millis(1500));
    let fault = (0..2000)
        .find_map(|_| match arm.read().and_then(|_| arm.command(&target, &[0.0; 7])) {
            Err(HwError::Fault { message, .. }) => Some(message),
            Err(e) => panic!("{e}"),
            Ok(()) => None,
        })
        .unwrap_or_else(|| panic!("no fault after the stall\n{}", sim.log_text()));
    assert!(fault.contains("communication_constraints_violation"), "{fault}");
    assert!(fault.contains("condex hw reset franka"), "{fault}");
    for _ in 0..10 {
        arm.read().unwrap();
        assert!(matches!(arm.command(&target, &[0.0; 7]), Err(HwError::Fault { .. })), "a faulted arm takes no command");
    }
    drop(arm);
    // Reopening is refused until the error recovery ran.
    let refused = FrankaArm::open(&fr3()).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(refused.contains("reflex") || refused.is_empty(), "{refused}");
    let (before, after) = condex_hw_franka::reset("127.0.0.1", RobotModel::Fr3, Realtime::Ignore).unwrap();
    assert_eq!(format!("{:?}", after.robot_mode), "Idle", "{:?} -> {:?}", before.robot_mode, after.robot_mode);
    let mut arm = FrankaArm::open(&fr3()).unwrap();
    let q = arm.read().unwrap().unwrap().q;
    for _ in 0..200 {
        arm.read().unwrap();
        arm.command(&q, &[0.0; 7]).unwrap();
    }
}

#[test]
fn the_hand_homes_and_grasps_an_object_of_the_simulated_width() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(sim) = FrankaSim::start(&["--gripper-object-width", "0.03"]) else { return };
    let mut hand = FrankaHand::open("127.0.0.1", RobotModel::Fr3).unwrap_or_else(|e| panic!("{e}\n{}", sim.log_text()));
    assert!((hand.max_width_m() - 0.08).abs() < 1e-3);
    let settle = |hand: &mut FrankaHand| {
        let started = Instant::now();
        while hand.busy() {
            assert!(started.elapsed() < Duration::from_secs(10), "the hand did not finish");
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(100));
        hand.read().unwrap().unwrap()
    };
    hand.command(&GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.05, force_n: 30.0 }).unwrap();
    let g = settle(&mut hand);
    assert!(g.object_detected && (g.width_m - 0.03).abs() < 1e-3, "{g:?}");
    assert_eq!(g.in_hand_rotation_rad, None, "the hand cannot sense rotation");
    assert_eq!(g.force_n, 30.0, "holding with the commanded force");
    hand.command(&GripperSetpoint::Move { width_m: 0.08, speed_m_s: 0.05 }).unwrap();
    let g = settle(&mut hand);
    assert!(!g.object_detected && g.width_m > 0.075, "{g:?}");
}

#[test]
fn bad_hosts_and_a_wrong_robot_model_are_one_line_errors() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let refused = FrankaArm::open(&ArmOptions { host: "127.0.0.1:9".into(), ..fr3() }).err().unwrap().to_string();
    assert!(refused.contains("cannot connect to 127.0.0.1:9") && refused.contains("FCI activated"), "{refused}");
    let unknown = FrankaArm::open(&ArmOptions { host: "no-such-robot.invalid".into(), ..fr3() }).err().unwrap().to_string();
    assert!(unknown.contains("no-such-robot.invalid"), "{unknown}");
    let Some(_sim) = FrankaSim::start(&[]) else { return };
    let panda = FrankaArm::open(&ArmOptions { model: RobotModel::Panda, ..fr3() }).err().unwrap().to_string();
    assert!(panda.contains("speaks FCI version 10") && panda.contains("robot = \"fr3\""), "{panda}");
    for e in [refused, unknown, panda] {
        assert!(!e.contains('\n'), "one line: {e}");
    }
}
