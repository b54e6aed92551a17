//! The self-test a lab runs first on a new cell (`condex hw check franka`).
//!
//! Without `yes`: connect, report the server's version, the robot mode, the joint positions
//! and any active error, and move nothing. With `yes`: one slow jerk-limited motion that moves
//! each joint by `joint_step_rad` and back (every sample through the limit enforcer, then the
//! robot), then the hand homed, closed and opened; the report has the figures, and
//! [`Report::passed`] is false on any reflex, error or missed target.

use crate::arm::{ArmOptions, FrankaArm};
use crate::{device_name, error_names, not_ready};
use condex_hw::{Arm, HwError};
use condex_motion::{CONTROL_DT_S, JointSample, Joints, LimitEnforcer, LimitScale, Robot, joint_motion};
use std::fmt::Write as _;

/// What to check.
#[derive(Clone, Debug)]
pub struct CheckOptions {
    pub arm: ArmOptions,
    /// Move the arm and the hand.
    pub yes: bool,
    /// How far each joint moves, rad.
    pub joint_step_rad: f64,
    /// Check the hand too.
    pub hand: bool,
}

/// The figures of a motion check.
#[derive(Clone, Debug, Default)]
pub struct MotionFigures {
    pub cycles: u64,
    /// The robot's `control_command_success_rate` at the end of the motion.
    pub success_rate: f64,
    /// Largest |measured - commanded| over the joints and cycles, rad.
    pub max_tracking_error_rad: f64,
    /// State-to-command time, µs.
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    /// Gaps in the robot's clock (cycles it saw no command for), ms.
    pub missed_ms: u64,
    /// The worst distance from a waypoint when the motion passed it, rad.
    pub worst_waypoint_error_rad: f64,
    /// Commands the enforcer changed (0 for a feasible motion).
    pub clamped: u64,
}

/// The hand's widths through homing, closing and opening, m.
#[derive(Clone, Debug, Default)]
pub struct HandFigures {
    pub max_width_m: f64,
    pub closed_width_m: f64,
    pub opened_width_m: f64,
}

/// What the check found.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// Lines for a person, in order.
    pub lines: Vec<String>,
    /// Every failure, in words.
    pub failures: Vec<String>,
    pub motion: Option<MotionFigures>,
    pub hand: Option<HandFigures>,
}

impl Report {
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }

    fn say(&mut self, line: String) {
        tracing::info!("{line}");
        self.lines.push(line);
    }

    fn fail(&mut self, why: String) {
        tracing::error!("{why}");
        self.failures.push(why);
    }
}

/// How close the arm must come to each waypoint, rad.
const WAYPOINT_TOLERANCE_RAD: f64 = 0.005;
/// The most missed ticks the enforcer steps through at once (the robot stops itself after a
/// few).
const MAX_CATCH_UP_TICKS: usize = 20;
/// How long the motion rests at each waypoint, ms (cycles).
const DWELL_MS: usize = 250;
/// The largest share of commands the robot may miss in the check.
const MIN_SUCCESS_RATE: f64 = 0.95;

/// Runs the check. A connection that fails is the error; everything after it is in the report.
pub fn run(options: &CheckOptions) -> Result<Report, HwError> {
    let a = &options.arm;
    let mut report = Report::default();
    let mut arm = FrankaArm::open(a)?;
    let s = *arm.state();
    report.say(format!(
        "{}: FCI server version {} ({:?}), robot mode {:?}",
        device_name(a.model, &a.host),
        arm.robot().server_version(),
        arm.robot().fci_version(),
        s.robot_mode
    ));
    report.say(format!("joint positions (rad): {}", fmt_joints(&s.q)));
    report.say(format!("active errors: {}; last motion's errors: {}", error_names(&s.current_errors), error_names(&s.last_motion_errors)));
    if let Some(why) = not_ready(&s, &a.host) {
        report.fail(why);
        return Ok(report);
    }
    if !options.yes {
        if options.hand {
            match franka::Gripper::new(&a.host).and_then(|g| g.read_once()) {
                Ok(h) => report
                    .say(format!("hand: width {:.4} m of {:.4} m, grasped: {}, {} °C", h.width, h.max_width, h.is_grasped, h.temperature)),
                Err(e) => report.fail(format!("hand: {e}")),
            }
        }
        report.say("nothing moved (add --yes to move each joint and the hand)".into());
        return Ok(report);
    }
    let robot = a.model.robot();
    match joint_check(&mut arm, &robot, options.joint_step_rad) {
        Ok(figures) => {
            report.say(format!(
                "motion: {} cycles, command success rate {:.4}, largest tracking error {:.5} rad, worst waypoint error {:.5} rad, \
                 state-to-command p50 {:.0} µs p99 {:.0} µs, {} ms without a command, {} commands clamped",
                figures.cycles,
                figures.success_rate,
                figures.max_tracking_error_rad,
                figures.worst_waypoint_error_rad,
                figures.latency_p50_us,
                figures.latency_p99_us,
                figures.missed_ms,
                figures.clamped
            ));
            if figures.worst_waypoint_error_rad > WAYPOINT_TOLERANCE_RAD {
                report.fail(format!(
                    "a waypoint was missed by {:.4} rad (tolerance {WAYPOINT_TOLERANCE_RAD} rad)",
                    figures.worst_waypoint_error_rad
                ));
            }
            if figures.success_rate < MIN_SUCCESS_RATE {
                report.fail(format!(
                    "the robot received only {:.1} % of the commands in time (at least {:.0} % expected): see docs/hardware.md on real-time settings",
                    100.0 * figures.success_rate,
                    100.0 * MIN_SUCCESS_RATE
                ));
            }
            report.motion = Some(figures);
        }
        Err(e) => report.fail(format!("motion: {e}")),
    }
    drop(arm);
    if options.hand {
        match hand_check(&a.host) {
            Ok(h) => {
                report.say(format!(
                    "hand: homed to {:.4} m, closed to {:.4} m, opened to {:.4} m",
                    h.max_width_m, h.closed_width_m, h.opened_width_m
                ));
                if h.opened_width_m < 0.9 * h.max_width_m || h.closed_width_m > 0.1 * h.max_width_m {
                    report.fail("hand: the fingers did not reach the commanded widths".into());
                }
                report.hand = Some(h);
            }
            Err(e) => report.fail(format!("hand: {e}")),
        }
    }
    Ok(report)
}

fn max_abs_diff(a: &Joints, b: &Joints) -> f64 {
    (0..7).map(|j| (a[j] - b[j]).abs()).fold(0.0, f64::max)
}

fn fmt_joints(q: &Joints) -> String {
    let mut s = String::new();
    for (i, v) in q.iter().enumerate() {
        let _ = write!(s, "{}{v:.4}", if i > 0 { " " } else { "" });
    }
    s
}

/// The waypoints: each joint out by `step` (inward where the limit is near) and back.
pub fn waypoints(robot: &Robot, q0: &Joints, step_rad: f64) -> Vec<Joints> {
    let limits = robot.limits();
    let mut out = Vec::with_capacity(14);
    for j in 0..7 {
        let mut q = *q0;
        let room_up = limits.position_max[j] - q0[j];
        q[j] += if room_up > 2.0 * step_rad { step_rad } else { -step_rad };
        out.push(q);
        out.push(*q0);
    }
    out
}

/// One slow motion through [`waypoints`], streamed at the robot's pace through the limit
/// enforcer.
fn joint_check(arm: &mut FrankaArm, robot: &Robot, step_rad: f64) -> Result<MotionFigures, HwError> {
    let device = || "joint check".to_string();
    let q0 = arm.state().q;
    let scale = LimitScale { velocity: 0.1, acceleration: 0.1, jerk: 0.05 };
    let mut samples: Vec<JointSample> = vec![JointSample::at_rest(q0)];
    let mut marks = Vec::new();
    for w in waypoints(robot, &q0, step_rad) {
        let start = *samples.last().expect("one sample at least");
        let segment = joint_motion(robot, &start, &w, &scale, CONTROL_DT_S)
            .map_err(|e| HwError::Device { device: device(), message: e.to_string() })?;
        samples.extend_from_slice(&segment[1..]);
        marks.push((samples.len() - 1, w));
        samples.extend(std::iter::repeat_n(JointSample::at_rest(w), DWELL_MS));
    }
    let (mut f, measured) = stream(arm, robot, samples.len() + 300, |i| samples[i.min(samples.len() - 1)].q)?;
    // Each waypoint is a stop of the motion: the arm, which lags its command (more so on a
    // loaded host), comes closest to it while the motion dwells there.
    f.worst_waypoint_error_rad = marks
        .iter()
        .map(|(k, w)| measured.iter().skip(*k).take(DWELL_MS + 1).map(|q| max_abs_diff(q, w)).fold(f64::INFINITY, f64::min))
        .fold(0.0, f64::max);
    Ok(f)
}

/// Streams `target(i)` for the robot's ticks `i = 0..ticks` (its clock from the next state
/// on: a tick the robot extrapolated skips its target) through the limit enforcer (the
/// model's limits at the arm's [`Arm::command_scale`]) to the arm, then ends the motion. The
/// figures (without the waypoint error) and the measured position at each tick.
pub fn stream(
    arm: &mut FrankaArm,
    robot: &Robot,
    ticks: usize,
    target: impl Fn(usize) -> Joints,
) -> Result<(MotionFigures, Vec<Joints>), HwError> {
    let q0 = arm.state().q;
    let mut enforcer = LimitEnforcer::new(&robot.limits().scaled(&arm.command_scale()), CONTROL_DT_S, 0.01, &q0)
        .map_err(|e| HwError::Device { device: "the motion".into(), message: e.to_string() })?;
    let mut f = MotionFigures::default();
    let mut previous: Option<Joints> = None;
    let mut measured: Vec<Joints> = Vec::with_capacity(ticks);
    let t0_ms = arm.robot_time_ms() + 1;
    let mut next = 0;
    loop {
        let reading = arm.read()?.expect("a Franka arm always has a state");
        let i = arm.robot_time_ms().saturating_sub(t0_ms) as usize;
        if i >= ticks {
            break;
        }
        // Indexed by the robot's time; a skipped cycle repeats the reading before it.
        let last = measured.last().copied().unwrap_or(reading.q);
        measured.resize(i, last);
        measured.push(reading.q);
        if let Some(p) = previous {
            f.max_tracking_error_rad = f.max_tracking_error_rad.max(max_abs_diff(&reading.q, &p));
        }
        // The enforcer steps through every tick since the last command (the ticks the robot
        // extrapolated too), so its command moves as far as the robot's clock did, within the
        // limits each tick.
        let mut out = None;
        for k in next.max(i.saturating_sub(MAX_CATCH_UP_TICKS))..=i {
            let e = enforcer.enforce(&target(k));
            f.clamped += e.clamped as u64;
            out = Some(e.q);
        }
        next = i + 1;
        let out_q = out.expect("at least the tick itself");
        arm.command(&out_q, &[0.0; 7])?;
        previous = Some(out_q);
        f.cycles += 1;
    }
    arm.release()?;
    let stats = arm.stats();
    let mut latency: Vec<u64> = stats.latency_ns.iter().map(|&l| l as u64).collect();
    let p = condex_hw::rt::percentiles(&mut latency, &[50.0, 99.0]);
    f.latency_p50_us = p[0] as f64 * 1e-3;
    f.latency_p99_us = p[1] as f64 * 1e-3;
    f.success_rate = stats.success_rate.unwrap_or(0.0);
    f.missed_ms = stats.missed_ms;
    Ok((f, measured))
}

/// Homing, closing, opening, with the widths the hand reports.
fn hand_check(host: &str) -> Result<HandFigures, franka::FrankaError> {
    let g = franka::Gripper::new(host)?;
    g.homing()?;
    let max_width_m = g.read_once()?.max_width;
    g.move_gripper(0.0, 0.05)?;
    let closed_width_m = g.read_once()?.width;
    g.move_gripper(max_width_m, 0.05)?;
    let opened_width_m = g.read_once()?.width;
    Ok(HandFigures { max_width_m, closed_width_m, opened_width_m })
}
