//! LimitEnforcer: random and adversarial command streams never produce an output outside the
//! position, velocity or acceleration limits; feasible commands pass unchanged; stops end at rest.

#![allow(clippy::needless_range_loop)] // per-joint loops index several arrays

use condex_motion::{CONTROL_DT_S, DOF, JointLimits, JointSample, Joints, LimitEnforcer, LimitScale, Robot, joint_motion};
use proptest::prelude::*;

const DT: f64 = CONTROL_DT_S;
const MARGIN: f64 = 0.01;
const RELATIVE_TOLERANCE: f64 = 1e-9;

/// Checks outputs against the limits the way the hardware sees them: velocity and acceleration
/// by finite differences of consecutive outputs, starting from `start`.
struct Monitor {
    limits: JointLimits,
    q: Joints,
    v: Joints,
}

impl Monitor {
    fn new(limits: &JointLimits, start: &JointSample) -> Self {
        Monitor { limits: limits.clone(), q: start.q, v: start.dq }
    }

    fn check(&mut self, q: &Joints) -> Result<(), String> {
        for j in 0..DOF {
            let (lo, hi) = (self.limits.position_min[j] + MARGIN, self.limits.position_max[j] - MARGIN);
            if !(q[j] >= lo && q[j] <= hi) {
                return Err(format!("joint {} position {} outside [{lo}, {hi}]", j + 1, q[j]));
            }
            let v = (q[j] - self.q[j]) / DT;
            if v.abs() > self.limits.velocity[j] * (1.0 + RELATIVE_TOLERANCE) {
                return Err(format!("joint {} velocity {v} above {}", j + 1, self.limits.velocity[j]));
            }
            let a = (v - self.v[j]) / DT;
            if a.abs() > self.limits.acceleration[j] * (1.0 + RELATIVE_TOLERANCE) {
                return Err(format!("joint {} acceleration {a} above {}", j + 1, self.limits.acceleration[j]));
            }
            self.v[j] = v;
        }
        self.q = *q;
        Ok(())
    }

    fn at_rest(&self) -> bool {
        self.v.iter().all(|&v| v == 0.0)
    }
}

/// Longest controlled stop: the fastest joint at full speed braking at its acceleration limit.
fn max_stop_steps(limits: &JointLimits) -> usize {
    (0..DOF).map(|j| (limits.velocity[j] / (limits.acceleration[j] * DT)).ceil() as usize + 2).max().unwrap_or(0)
}

/// Runs `commands` through a fresh enforcer at `start`, checking every output, then stops.
fn run(commands: &[Joints], start: &Joints) -> Result<(), String> {
    let robot = Robot::panda();
    let limits = robot.limits();
    let mut enforcer = LimitEnforcer::new(limits, DT, MARGIN, start).map_err(|e| e.to_string())?;
    let mut monitor = Monitor::new(limits, &JointSample::at_rest(*start));
    for (k, command) in commands.iter().enumerate() {
        let out = enforcer.enforce(command);
        monitor.check(&out.q).map_err(|e| format!("command {k}: {e}"))?;
        if command.iter().any(|v| !v.is_finite()) && !(out.non_finite_input && out.clamped) {
            return Err(format!("command {k}: non-finite input not reported"));
        }
    }
    for step in 0..=max_stop_steps(limits) {
        if monitor.at_rest() {
            if !enforcer.is_at_rest() {
                return Err("monitor sees rest but the enforcer does not".into());
            }
            // Once at rest, it stays there.
            let q = enforcer.stop_step();
            monitor.check(&q)?;
            return if monitor.at_rest() { Ok(()) } else { Err("moved after reaching rest".into()) };
        }
        let q = enforcer.stop_step();
        monitor.check(&q).map_err(|e| format!("stop step {step}: {e}"))?;
    }
    Err(format!("not at rest after {} stop steps", max_stop_steps(limits)))
}

/// One command of an adversarial stream, built from a kind and seven random numbers in [-1, 1].
fn command(kind: u8, r: &[f64; DOF], k: usize, previous: &Joints, home: &Joints) -> Joints {
    match kind % 9 {
        // A huge jump anywhere, far beyond the limits.
        0 => r.map(|x| x * 20.0),
        // Extreme finite values (overflow bait).
        8 => std::array::from_fn(|j| [f64::MAX, -f64::MAX, 1e300, -1e300, f64::MIN_POSITIVE, 1e-300, 0.0][(j + k) % 7] * r[j].signum()),
        // NaN, or +-infinity, in one joint.
        1 => {
            let mut c = *previous;
            c[k % DOF] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][k % 3];
            c
        }
        // Slightly beyond the position limits (upper or lower by sign of r).
        2 => std::array::from_fn(|j| if r[j] >= 0.0 { 3.1 + r[j] } else { -3.1 + r[j] }),
        // Bang-bang oscillation between two far points.
        3 => std::array::from_fn(|j| if k.is_multiple_of(2) { home[j] + 1.5 } else { home[j] - 1.5 }),
        // Small random walk from the previous command.
        4 | 5 => std::array::from_fn(|j| previous[j] + 0.002 * r[j]),
        // Hold the previous command.
        6 => *previous,
        // Back home.
        _ => *home,
    }
}

proptest! {
    // PROPTEST_CASES=5000 for a longer run.
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(96),
        ..ProptestConfig::default()
    })]

    #[test]
    fn adversarial_streams_stay_within_limits(
        kinds in prop::collection::vec((0u8..9, 1usize..60), 1..12),
        randoms in prop::collection::vec(prop::array::uniform7(-1.0f64..1.0), 64),
    ) {
        let robot = Robot::panda();
        let home = robot.home();
        // Runs of the same kind of command, so every behaviour lasts long enough to matter.
        let mut commands = Vec::new();
        let mut previous = home;
        for (run_index, &(kind, length)) in kinds.iter().enumerate() {
            for i in 0..length {
                let k = commands.len();
                let c = command(kind, &randoms[(run_index * 7 + i) % randoms.len()], k, &previous, &home);
                if c.iter().all(|v| v.is_finite()) {
                    previous = c;
                }
                commands.push(c);
            }
        }
        prop_assert_eq!(run(&commands, &home), Ok(()));
    }

    #[test]
    fn random_commands_from_random_starts_stay_within_limits(
        start_fraction in prop::array::uniform7(0.0f64..1.0),
        commands in prop::collection::vec(prop::array::uniform7(-4.0f64..4.0), 1..300),
    ) {
        let robot = Robot::panda();
        let limits = robot.limits();
        let start: Joints = std::array::from_fn(|j| {
            let (lo, hi) = (limits.position_min[j] + MARGIN, limits.position_max[j] - MARGIN);
            lo + start_fraction[j] * (hi - lo)
        });
        prop_assert_eq!(run(&commands, &start), Ok(()));
    }
}

#[test]
fn feasible_trajectory_passes_unchanged() {
    let robot = Robot::panda();
    let samples =
        joint_motion(&robot, &JointSample::at_rest(robot.home()), &[1.0, 0.5, -0.5, -1.5, 0.5, 2.0, 0.0], &LimitScale::default(), DT)
            .expect("plannable");
    let mut enforcer = LimitEnforcer::new(robot.limits(), DT, MARGIN, &robot.home()).expect("valid");
    for (k, s) in samples.iter().enumerate().skip(1) {
        let out = enforcer.enforce(&s.q);
        assert!(!out.clamped, "sample {k} clamped");
        assert_eq!(out.q, s.q, "sample {k} changed");
    }
}

#[test]
fn non_finite_command_decelerates_and_is_reported() {
    let robot = Robot::panda();
    let samples = joint_motion(&robot, &JointSample::at_rest(robot.home()), &[1.0, 0.5, -0.5, -1.5, 0.5, 2.0, 0.0], &LimitScale::FULL, DT)
        .expect("plannable");
    let mut enforcer = LimitEnforcer::new(robot.limits(), DT, MARGIN, &robot.home()).expect("valid");
    for s in &samples[1..samples.len() / 2] {
        enforcer.enforce(&s.q);
    }
    let speed_before: f64 = enforcer.last().dq.iter().map(|v| v.abs()).sum();
    assert!(speed_before > 0.5);
    let mut command = samples[samples.len() / 2].q;
    command[4] = f64::NAN;
    let out = enforcer.enforce(&command);
    assert!(out.non_finite_input && out.clamped);
    assert!(out.q.iter().all(|v| v.is_finite()));
    let speed_after: f64 = enforcer.last().dq.iter().map(|v| v.abs()).sum();
    assert!(speed_after < speed_before, "{speed_after} >= {speed_before}");
}

#[test]
fn step_command_is_reached_without_overshoot() {
    let robot = Robot::panda();
    let home = robot.home();
    let mut target = home;
    target[0] += 1.0;
    target[5] -= 0.5;
    let mut enforcer = LimitEnforcer::new(robot.limits(), DT, MARGIN, &home).expect("valid");
    let mut monitor = Monitor::new(robot.limits(), &JointSample::at_rest(home));
    let mut reached_at = None;
    for k in 0..3000 {
        let out = enforcer.enforce(&target);
        monitor.check(&out.q).expect("within limits");
        assert!(out.q[0] <= target[0] + 1e-9 && out.q[5] >= target[5] - 1e-9, "overshoot at step {k}: {:?}", out.q);
        if out.q == target && reached_at.is_none() {
            reached_at = Some(k);
        }
    }
    // Bang-bang at the full limits takes ~0.6 s for joint 1 (1 rad at 2.175 rad/s, 15 rad/s^2).
    let k = reached_at.expect("target reached");
    assert!(k < 1000, "reached after {k} steps");
    assert!(enforcer.is_at_rest());
}

#[test]
fn brakes_before_the_position_limit() {
    let robot = Robot::panda();
    let limits = robot.limits();
    let home = robot.home();
    let mut enforcer = LimitEnforcer::new(limits, DT, MARGIN, &home).expect("valid");
    let mut monitor = Monitor::new(limits, &JointSample::at_rest(home));
    let mut beyond = home;
    beyond[0] = 100.0;
    let bound = limits.position_max[0] - MARGIN;
    let mut peak_velocity = 0.0f64;
    for _ in 0..4000 {
        let out = enforcer.enforce(&beyond);
        monitor.check(&out.q).expect("within limits");
        peak_velocity = peak_velocity.max(enforcer.last().dq[0]);
    }
    assert!((peak_velocity - limits.velocity[0]).abs() < 1e-9, "reached full speed {peak_velocity}");
    let final_q = enforcer.last().q[0];
    assert!(final_q <= bound && bound - final_q < 1e-3, "parked at {final_q}, bound {bound}");
    assert!(enforcer.is_at_rest());
}

#[test]
fn start_state_above_the_velocity_limit_is_braked_smoothly() {
    let robot = Robot::panda();
    let limits = robot.limits();
    let mut start = JointSample::at_rest(robot.home());
    start.dq[1] = 3.0; // above joint 2's 2.175 rad/s
    let mut enforcer = LimitEnforcer::with_state(limits, DT, MARGIN, &start).expect("valid");
    let mut v_last = start.dq[1];
    let mut q_last = start.q[1];
    for _ in 0..1000 {
        let q = enforcer.stop_step();
        let v = (q[1] - q_last) / DT;
        assert!(((v - v_last) / DT).abs() <= limits.acceleration[1] * (1.0 + RELATIVE_TOLERANCE));
        v_last = v;
        q_last = q[1];
    }
    assert!(enforcer.is_at_rest());
}

#[test]
fn invalid_construction_is_an_error() {
    let robot = Robot::panda();
    let limits = robot.limits();
    assert!(LimitEnforcer::new(limits, 0.0, MARGIN, &robot.home()).is_err());
    assert!(LimitEnforcer::new(limits, DT, -1.0, &robot.home()).is_err());
    assert!(LimitEnforcer::new(limits, DT, 10.0, &robot.home()).is_err());
    let mut nan = robot.home();
    nan[6] = f64::NAN;
    assert!(LimitEnforcer::new(limits, DT, MARGIN, &nan).is_err());
    let mut bad = limits.clone();
    bad.acceleration[2] = 0.0;
    assert!(LimitEnforcer::new(&bad, DT, MARGIN, &robot.home()).unwrap_err().to_string().contains("joint 3"));
}

#[test]
fn command_that_jumped_ahead_is_caught_up_and_then_tracked_exactly() {
    let robot = Robot::panda();
    let home = robot.home();
    let mut enforcer = LimitEnforcer::new(robot.limits(), DT, MARGIN, &home).expect("valid");
    let mut monitor = Monitor::new(robot.limits(), &JointSample::at_rest(home));
    // A feasible sine (1 rad/s, 2 rad/s^2 peaks) on joints 1 and 3, but offset by a 0.3 rad jump.
    let command_at = |k: usize| -> Joints {
        let t = k as f64 * DT;
        let mut q = home;
        q[0] += 0.3 + 0.5 * (2.0 * t).sin();
        q[2] -= 0.3 + 0.5 * (2.0 * t).sin();
        q
    };
    let mut last_clamped = None;
    for k in 1..4000 {
        let command = command_at(k);
        let out = enforcer.enforce(&command);
        monitor.check(&out.q).expect("within limits");
        if out.clamped {
            last_clamped = Some(k);
        } else {
            assert_eq!(out.q, command);
        }
    }
    let k = last_clamped.expect("the jump was clamped");
    assert!(k < 1000, "still catching up at step {k}");
}

#[test]
fn moving_start_state_passes_a_consistent_command_through() {
    let robot = Robot::panda();
    let samples =
        joint_motion(&robot, &JointSample::at_rest(robot.home()), &[1.0, 0.5, -0.5, -1.5, 0.5, 2.0, 0.0], &LimitScale::default(), DT)
            .expect("plannable");
    let middle = samples.len() / 2;
    let mut enforcer = LimitEnforcer::with_state(robot.limits(), DT, MARGIN, &samples[middle]).expect("valid");
    for s in &samples[middle + 1..] {
        let out = enforcer.enforce(&s.q);
        assert!(!out.clamped);
        assert_eq!(out.q, s.q);
    }
}

#[test]
fn extreme_finite_commands_never_produce_non_finite_output() {
    let robot = Robot::panda();
    let home = robot.home();
    let mut commands = Vec::new();
    for k in 0..400 {
        let big = if k % 2 == 0 { f64::MAX } else { -f64::MAX };
        commands.push(if k < 200 { [big; DOF] } else { [1e300; DOF] });
    }
    assert_eq!(run(&commands, &home), Ok(()));
}
