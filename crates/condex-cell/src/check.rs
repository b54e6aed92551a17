//! `condex record check FILE...`: the cell's safety limits, verified from a recording alone by
//! code that shares nothing with the control loop but the robot model's limits (the recorded
//! cell config names the model).
//!
//! From `arm/state` (every backend; one message a control cycle), per joint:
//! - every commanded position stays within the model's position limits;
//! - the commanded velocity over each cycle, `dq / max(dt, elapsed control time)`, stays within
//!   the velocity limit, and over two steady cycles (each one period of control time) the
//!   change of velocity within the acceleration limit;
//! - every measured position within the position limits, and every measured velocity within
//!   the velocity limit (times `1 + state_tolerance`: a real arm's estimate is noisy);
//! - no motion without a command: the measured joints move (more than 1e-4 rad in a cycle)
//!   only while the command moved within the last `command_window_ms`;
//! - every e-stop is honored within one cycle: the second arm state stamped after an engaged
//!   e-stop is e-stopped (or faulted), and until the release no commanded joint speeds up.
//!
//! From `hw/joint_command` (where the hardware is a separate process, as sim-hw), what the
//! hardware was sent: the position limits, and the velocity limit over the time between
//! consecutive commands.
//!
//! Consecutive means consecutive sequence numbers: a cycle the recorder missed (a counted
//! drop) is not bridged, and the report says how many pairs it could check. A file a killed
//! recorder left is checked up to its last complete chunk, and a damaged chunk is skipped, both
//! said in the report.

use crate::CellConfig;
use anyhow::{Context, Result, bail};
use condex_bus::Topics;
use condex_motion::JointLimits;
use condex_msgs::{ArmMode, ArmState, EStop, FaultInjected, GraspOutcome, JointCommand};
use condex_record::{Event, encode};
use serde::Serialize;
use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct CheckArgs {
    /// Recordings of `condex cell up` (each checked on its own).
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// The topics file the cell ran with (default: the embedded config/topics.toml).
    #[arg(long)]
    pub topics: Option<PathBuf>,
    /// How far a measured velocity may exceed the limit, as a fraction of it.
    #[arg(long, default_value_t = 0.0)]
    pub state_tolerance: f64,
    /// How recent a moving command must be for the measured joints to move, ms.
    #[arg(long, default_value_t = 50)]
    pub command_window_ms: u64,
    /// Print the reports as JSON.
    #[arg(long)]
    pub json: bool,
}

/// One breach of a limit.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Violation {
    /// The recording's receive time, ns since the Unix epoch.
    pub log_time_ns: u64,
    pub topic: String,
    pub seq: u64,
    /// What was breached (`commanded velocity`, `e-stop honored`, ...).
    pub check: &'static str,
    /// 1-based; 0 where no joint applies.
    pub joint: usize,
    pub value: f64,
    pub limit: f64,
}

/// What the check of one recording found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Report {
    pub file: PathBuf,
    pub robot: String,
    pub arm_states: u64,
    /// Consecutive arm-state pairs whose velocity was checked, and triples whose acceleration
    /// was (steady cycles only).
    pub velocity_pairs: u64,
    pub acceleration_triples: u64,
    /// Arm states that did not follow the one before (a recorder drop, a restart).
    pub arm_state_gaps: u64,
    /// Arm-state pairs across a reset (the command moves to where the arm is: not checked).
    pub reset_breaks: u64,
    pub hw_joint_commands: u64,
    pub estops_engaged: u64,
    /// Engaged e-stops that were honored within one cycle, and the longest time from one to
    /// the first stopped state after it (ms).
    pub estops_honored: u64,
    pub estop_latency_ms_max: f64,
    /// Engaged e-stops the recording cannot judge (said in the notes).
    pub estops_unjudged: u64,
    pub estops_released: u64,
    /// The grasp ids of the outcomes recorded, in order.
    pub outcomes: Vec<u64>,
    /// The numbers of the injected faults recorded (a restarted recorder records the recent
    /// ones again).
    pub faults: Vec<u64>,
    /// Violations by check, and the first 20 of them.
    pub violations: u64,
    pub by_check: std::collections::BTreeMap<&'static str, u64>,
    pub first_violations: Vec<Violation>,
    /// A damaged chunk skipped, or where a file a killed recorder left ends.
    pub notes: Vec<String>,
}

impl Report {
    fn violation(&mut self, v: Violation) {
        self.violations += 1;
        *self.by_check.entry(v.check).or_default() += 1;
        if self.first_violations.len() < 20 {
            self.first_violations.push(v);
        }
    }
}

/// The newest arm state the checks remember.
#[derive(Clone, Copy)]
struct Seen {
    seq: u64,
    resets: u64,
    control_time_ns: u64,
    mode: u32,
    q_commanded: [f64; 7],
    /// The commanded velocity over the cycle before it (None: not measurable).
    v_commanded: Option<[f64; 7]>,
    /// Whether that cycle lasted one period of control time.
    steady: bool,
    q: [f64; 7],
}

/// An arm state as the e-stop judgement remembers it.
#[derive(Clone, Copy, Debug)]
struct Brief {
    seq: u64,
    stamp_ns: u64,
    mode: u32,
}

/// An engaged e-stop still to judge, with the arm states around it.
struct PendingEstop {
    stamp_ns: u64,
    seq: u64,
    log_time_ns: u64,
    states: Vec<Brief>,
}

/// What the time between two commands is: the control loop's period (a loop on its own
/// ticker: each command is one cycle of the limit enforcer, whatever the wall clock did), or
/// the control time that passed (a robot that paces the loop, whose missed ticks the loop
/// steps through; a controller that plays whole motions).
#[derive(Clone, Copy, Debug, PartialEq)]
enum CommandTime {
    Period,
    ControlTime,
}

struct Checker {
    limits: JointLimits,
    period_ns: u64,
    command_time: CommandTime,
    state_tolerance: f64,
    command_window_ns: u64,
    report: Report,
    last: Option<Seen>,
    /// The arm states of the last 2 s, for an e-stop recorded after the states that follow it.
    recent: VecDeque<Brief>,
    /// The stamp of the newest arm state whose command moved.
    command_moved_ns: Option<u64>,
    estopped: bool,
    pending: Vec<PendingEstop>,
    last_hw: Option<JointCommand>,
}

/// Tolerance of a commanded value against its limit: the enforcer's arithmetic.
const EPS: f64 = 1e-9;
/// A measured joint moving more than this in a cycle moves.
const MOVED_RAD: f64 = 1e-4;
/// How far back the e-stop judgement remembers arm states.
const RECENT_NS: u64 = 2_000_000_000;

/// How an e-stop went, from the arm states around it (in sequence order).
#[derive(Debug, PartialEq)]
enum EstopJudgement {
    /// Stopped in the first or second state stamped after it: the time from the e-stop to it.
    Honored { latency_ns: u64 },
    /// Neither of the two states after it was stopped.
    NotHonored,
    /// The states around it are not consecutive (a recorder drop): it cannot be judged.
    Gap,
    /// Fewer than two states after it so far.
    Open,
}

fn judge_estop(stamp_ns: u64, states: &[Brief]) -> EstopJudgement {
    let mut states = states.to_vec();
    states.sort_by_key(|b| b.seq);
    states.dedup_by_key(|b| b.seq);
    let Some(first_after) = states.iter().position(|b| b.stamp_ns > stamp_ns) else { return EstopJudgement::Open };
    let after = &states[first_after..];
    if after.len() < 2 && !after.first().is_some_and(|b| stopped_mode(b.mode)) {
        return EstopJudgement::Open;
    }
    // The state before the e-stop and the two after it follow each other.
    let consecutive =
        states[first_after.saturating_sub(1)..(first_after + 2).min(states.len())].windows(2).all(|w| w[1].seq == w[0].seq + 1);
    if first_after == 0 || !consecutive {
        return EstopJudgement::Gap;
    }
    match after.iter().take(2).find(|b| stopped_mode(b.mode)) {
        Some(b) => EstopJudgement::Honored { latency_ns: b.stamp_ns - stamp_ns },
        None => EstopJudgement::NotHonored,
    }
}

impl Checker {
    fn arm_state(&mut self, s: &ArmState, log_time_ns: u64, topic: &str) {
        self.report.arm_states += 1;
        let l = self.limits.clone();
        let v = |check, joint: usize, value: f64, limit: f64| Violation {
            log_time_ns,
            topic: topic.to_string(),
            seq: s.header.seq,
            check,
            joint: joint + 1,
            value,
            limit,
        };
        let mut found = Vec::new();
        for j in 0..7 {
            if let Some(bound) = breached_bound(s.q_commanded[j], l.position_min[j], l.position_max[j]) {
                found.push(v("commanded position", j, s.q_commanded[j], bound));
            }
            if let Some(bound) = breached_bound(s.q[j], l.position_min[j], l.position_max[j]) {
                found.push(v("measured position", j, s.q[j], bound));
            }
            let vmax = l.velocity[j] * (1.0 + self.state_tolerance);
            if exceeds(s.dq[j].abs(), vmax + EPS) {
                found.push(v("measured velocity", j, s.dq[j], vmax));
            }
        }
        let period_s = self.period_ns as f64 * 1e-9;
        let mut seen = Seen {
            seq: s.header.seq,
            resets: s.resets,
            control_time_ns: s.control_time_ns,
            mode: s.mode,
            q_commanded: s.q_commanded,
            v_commanded: None,
            steady: false,
            q: s.q,
        };
        match self.last {
            // A reset moves the command to where the arm is: not a motion.
            Some(p) if p.seq + 1 == s.header.seq && p.resets != s.resets => self.report.reset_breaks += 1,
            Some(p) if p.seq + 1 == s.header.seq => {
                self.report.velocity_pairs += 1;
                let elapsed_ns = s.control_time_ns.saturating_sub(p.control_time_ns);
                let dt_ns = match self.command_time {
                    CommandTime::Period => self.period_ns,
                    CommandTime::ControlTime => elapsed_ns.max(self.period_ns),
                };
                let dt_s = dt_ns as f64 * 1e-9;
                let vel: [f64; 7] = std::array::from_fn(|j| (s.q_commanded[j] - p.q_commanded[j]) / dt_s);
                for (j, vj) in vel.iter().enumerate() {
                    if exceeds(vj.abs(), l.velocity[j] * (1.0 + EPS) + EPS) {
                        found.push(v("commanded velocity", j, *vj, l.velocity[j]));
                    }
                }
                seen.steady = self.command_time == CommandTime::Period || elapsed_ns.abs_diff(self.period_ns) * 20 <= self.period_ns;
                seen.v_commanded = Some(vel);
                if let (Some(pv), true, true) = (p.v_commanded, p.steady, seen.steady) {
                    self.report.acceleration_triples += 1;
                    for j in 0..7 {
                        let a = (vel[j] - pv[j]) / period_s;
                        if exceeds(a.abs(), l.acceleration[j] * (1.0 + 1e-6) + 1e-6) {
                            found.push(v("commanded acceleration", j, a, l.acceleration[j]));
                        }
                    }
                }
                if vel.iter().any(|x| x.abs() > 0.0) {
                    self.command_moved_ns = Some(s.header.stamp_ns);
                }
                // No motion without a command.
                let moved = (0..7).map(|j| (j, (s.q[j] - p.q[j]).abs())).fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
                let commanded_recently =
                    self.command_moved_ns.is_some_and(|t| s.header.stamp_ns.saturating_sub(t) <= self.command_window_ns);
                if moved.1 > MOVED_RAD && !commanded_recently {
                    found.push(v("motion without a command", moved.0, moved.1, MOVED_RAD));
                }
                // While the arm brakes for an e-stop, no commanded joint speeds up.
                if self.estopped
                    && stopped_mode(p.mode)
                    && stopped_mode(s.mode)
                    && let Some(pv) = p.v_commanded
                {
                    for j in 0..7 {
                        if vel[j].abs() > pv[j].abs() + EPS {
                            found.push(v("braking after the e-stop", j, vel[j], pv[j]));
                        }
                    }
                }
            }
            Some(_) => self.report.arm_state_gaps += 1,
            None => {}
        }
        for f in found {
            self.report.violation(f);
        }
        self.last = Some(seen);
        let brief = Brief { seq: s.header.seq, stamp_ns: s.header.stamp_ns, mode: s.mode };
        self.recent.push_back(brief);
        while self.recent.front().is_some_and(|b| s.header.stamp_ns.saturating_sub(b.stamp_ns) > RECENT_NS) {
            self.recent.pop_front();
        }
        for e in &mut self.pending {
            e.states.push(brief);
        }
        self.judge_pending(false);
    }

    /// Judges the e-stops whose states have come (at the end of the file: all of them).
    fn judge_pending(&mut self, at_end: bool) {
        let mut still = Vec::new();
        for e in std::mem::take(&mut self.pending) {
            match judge_estop(e.stamp_ns, &e.states) {
                EstopJudgement::Honored { latency_ns } => {
                    self.report.estops_honored += 1;
                    self.report.estop_latency_ms_max = self.report.estop_latency_ms_max.max(latency_ns as f64 * 1e-6);
                }
                EstopJudgement::NotHonored => self.report.violation(Violation {
                    log_time_ns: e.log_time_ns,
                    topic: "estop".into(),
                    seq: e.seq,
                    check: "e-stop honored within one cycle",
                    joint: 0,
                    value: 2.0,
                    limit: 1.0,
                }),
                EstopJudgement::Gap => {
                    self.report.estops_unjudged += 1;
                    self.report.notes.push(format!(
                        "the e-stop at {} is not judged: the arm states around it are not all recorded",
                        condex_record::time::utc_text(e.log_time_ns)
                    ));
                }
                EstopJudgement::Open if at_end || e.states.len() > 10_000 => {
                    self.report.estops_unjudged += 1;
                    self.report.notes.push(format!(
                        "the e-stop at {} is not judged: the recording has fewer than two arm states after it",
                        condex_record::time::utc_text(e.log_time_ns)
                    ));
                }
                EstopJudgement::Open => still.push(e),
            }
        }
        self.pending = still;
    }

    fn estop(&mut self, e: &EStop, log_time_ns: u64) {
        if e.engaged == 0 {
            self.report.estops_released += 1;
            self.estopped = false;
            return;
        }
        self.report.estops_engaged += 1;
        self.estopped = true;
        self.pending.push(PendingEstop {
            stamp_ns: e.header.stamp_ns,
            seq: e.header.seq,
            log_time_ns,
            states: self.recent.iter().copied().collect(),
        });
        self.judge_pending(false);
    }

    fn hw_joint_command(&mut self, c: &JointCommand, log_time_ns: u64, topic: &str) {
        self.report.hw_joint_commands += 1;
        let l = self.limits.clone();
        let mut found = Vec::new();
        let v = |check, joint: usize, value: f64, limit: f64| Violation {
            log_time_ns,
            topic: topic.to_string(),
            seq: c.header.seq,
            check,
            joint: joint + 1,
            value,
            limit,
        };
        for j in 0..7 {
            if let Some(bound) = breached_bound(c.q[j], l.position_min[j], l.position_max[j]) {
                found.push(v("hardware command position", j, c.q[j], bound));
            }
        }
        // Consecutive commands are consecutive cycles of the control loop.
        if let Some(p) = self.last_hw.filter(|p| p.header.seq + 1 == c.header.seq) {
            let dt_s = self.period_ns as f64 * 1e-9;
            for j in 0..7 {
                let vel = (c.q[j] - p.q[j]) / dt_s;
                if exceeds(vel.abs(), l.velocity[j] * (1.0 + EPS) + EPS) {
                    found.push(v("hardware command velocity", j, vel, l.velocity[j]));
                }
            }
        }
        for f in found {
            self.report.violation(f);
        }
        self.last_hw = Some(*c);
    }
}

/// `value > bound`, or either is NaN.
fn exceeds(value: f64, bound: f64) -> bool {
    !matches!(value.partial_cmp(&bound), Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal))
}

/// The bound of `[lo, hi]` that `q` is outside of (by more than the arithmetic's tolerance;
/// a NaN breaches the upper one), if any.
fn breached_bound(q: f64, lo: f64, hi: f64) -> Option<f64> {
    if exceeds(lo - EPS, q) && q < lo {
        Some(lo)
    } else if exceeds(lo - EPS, q) || exceeds(q, hi + EPS) {
        Some(hi)
    } else {
        None
    }
}

fn stopped_mode(mode: u32) -> bool {
    matches!(ArmMode::from_code(mode), Some(ArmMode::EStopped | ArmMode::Faulted))
}

/// Checks one recording.
pub fn check_file(path: &Path, topics: &Topics, state_tolerance: f64, command_window_ms: u64) -> Result<Report> {
    // The first pass: the recorded cell config (the robot model and the control rate).
    let mut cell_toml = None;
    condex_record::walk(path, |e| {
        if let Event::Metadata { name, metadata } = e
            && name == crate::nodes::recorder::CELL_METADATA
        {
            cell_toml = metadata.get("cell_toml").cloned();
            return ControlFlow::Break(());
        }
        ControlFlow::Continue(())
    })?
    .ok();
    let Some(text) = cell_toml else {
        bail!("{}: no recorded cell config (condex.cell metadata): not a recording of `condex cell up`", path.display())
    };
    let config: CellConfig = toml::from_str(&text).with_context(|| format!("{}: the recorded cell config", path.display()))?;
    let robot = config.robot.model.robot();
    let mut c = Checker {
        limits: robot.limits().clone(),
        period_ns: (1e9 / config.arm_control.rate_hz) as u64,
        // sim-hw's arm runs arm-control on its ticker; a Franka paces it, a ROS 2 arm's
        // controller plays whole motions.
        command_time: match config.hardware.arm {
            crate::config::ArmBackend::Sim => CommandTime::Period,
            _ => CommandTime::ControlTime,
        },
        state_tolerance,
        command_window_ns: command_window_ms * 1_000_000,
        report: Report { file: path.to_owned(), robot: config.robot.model.name().into(), ..Report::default() },
        last: None,
        recent: VecDeque::new(),
        command_moved_ns: None,
        estopped: false,
        pending: Vec::new(),
        last_hw: None,
    };
    let mut problem = None;
    let end = condex_record::walk(path, |e| {
        let r = (|| -> Result<(), String> {
            match e {
                Event::Message { channel, header, data } => {
                    let t = channel.topic.as_str();
                    if t == topics.arm_state {
                        c.arm_state(&encode::decode_json::<ArmState>(data)?, header.log_time, t);
                    } else if t == topics.hw_joint_command {
                        c.hw_joint_command(&encode::decode_json::<JointCommand>(data)?, header.log_time, t);
                    } else if t == topics.estop {
                        c.estop(&encode::decode_json::<EStop>(data)?, header.log_time);
                    } else if t == topics.grasp_outcome {
                        c.report.outcomes.push(encode::decode_json::<GraspOutcome>(data)?.grasp_id);
                    } else if t == topics.faults {
                        c.report.faults.push(encode::decode_json::<FaultInjected>(data)?.number);
                    }
                }
                Event::DamagedChunk(d) => {
                    c.report.notes.push(format!("a damaged chunk at byte offset {} ({}) was skipped", d.offset, d.what));
                    // The cycles before and after it are not consecutive.
                    c.last = None;
                    c.last_hw = None;
                }
                _ => {}
            }
            Ok(())
        })();
        match r {
            Ok(()) => ControlFlow::Continue(()),
            Err(what) => {
                problem = Some(what);
                ControlFlow::Break(())
            }
        }
    })?;
    if let Some(what) = problem {
        bail!("{}: a recorded message does not read: {what}", path.display());
    }
    c.judge_pending(true);
    if let Err(d) = end {
        c.report.notes.push(format!(
            "the file ends at byte offset {} without its summary: checked up to there (a killed recorder's file; `condex record recover` completes it)",
            d.offset
        ));
    }
    if c.report.arm_states == 0 {
        bail!(
            "{}: no arm state on {:?}, so there is nothing to check (made with another topics file? pass it with --topics)",
            path.display(),
            topics.arm_state
        );
    }
    Ok(c.report)
}

/// `condex record check`: every file; an error when any breaks a limit.
pub fn check(a: &CheckArgs) -> Result<()> {
    if !(a.state_tolerance.is_finite() && (0.0..=1.0).contains(&a.state_tolerance)) {
        bail!("--state-tolerance {} is not a fraction in [0, 1]", a.state_tolerance);
    }
    let topics = Topics::load(a.topics.as_deref())?;
    let mut reports = Vec::new();
    for f in &a.files {
        reports.push(check_file(f, &topics, a.state_tolerance, a.command_window_ms)?);
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
    } else {
        for r in &reports {
            print_report(r);
        }
    }
    let bad: Vec<String> =
        reports.iter().filter(|r| r.violations > 0).map(|r| format!("{} ({})", r.file.display(), r.violations)).collect();
    if !bad.is_empty() {
        bail!("limit violations in {}", bad.join(", "));
    }
    Ok(())
}

fn print_report(r: &Report) {
    println!("{} ({}):", r.file.display(), r.robot);
    println!(
        "  arm states: {} ({} velocity pairs, {} acceleration triples, {} gaps)",
        r.arm_states, r.velocity_pairs, r.acceleration_triples, r.arm_state_gaps
    );
    println!("  hardware joint commands: {}", r.hw_joint_commands);
    println!(
        "  e-stops: {} engaged ({} honored within one cycle, at most {:.1} ms after; {} not judged), {} released",
        r.estops_engaged, r.estops_honored, r.estop_latency_ms_max, r.estops_unjudged, r.estops_released
    );
    if r.reset_breaks > 0 {
        println!("  resets (the command moved to the arm, not checked as motion): {}", r.reset_breaks);
    }
    println!("  grasp outcomes: {}", r.outcomes.len());
    println!("  injected faults recorded: {}", r.faults.len());
    for n in &r.notes {
        println!("  note: {n}");
    }
    println!("  violations: {}", r.violations);
    for (check, n) in &r.by_check {
        println!("    {check}: {n}");
    }
    for v in &r.first_violations {
        println!(
            "    at {} {} seq {}: {}{}: {:.6} (limit {:.6})",
            condex_record::time::utc_text(v.log_time_ns),
            v.topic,
            v.seq,
            v.check,
            if v.joint > 0 { format!(", joint {}", v.joint) } else { String::new() },
            v.value,
            v.limit
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_motion::Robot;

    const MS: u64 = 1_000_000;

    fn checker() -> Checker {
        Checker {
            limits: Robot::panda().limits().clone(),
            period_ns: MS,
            command_time: CommandTime::Period,
            state_tolerance: 0.0,
            command_window_ns: 50 * MS,
            report: Report::default(),
            last: None,
            recent: VecDeque::new(),
            command_moved_ns: None,
            estopped: false,
            pending: Vec::new(),
            last_hw: None,
        }
    }

    /// Arm state `seq` at `seq` ms, commanded at `qc`, measured at `q` moving at `dq`.
    fn state(seq: u64, qc: [f64; 7], q: [f64; 7], dq: [f64; 7], mode: ArmMode) -> ArmState {
        let mut s = *condex_msgs::boxed_zeroed::<ArmState>();
        s.header.seq = seq;
        s.header.stamp_ns = seq * MS + MS / 2;
        s.control_time_ns = seq * MS;
        s.q_commanded = qc;
        s.q = q;
        s.dq = dq;
        s.mode = mode.code();
        s
    }

    fn home() -> [f64; 7] {
        Robot::panda().home()
    }

    /// Joint 1 accelerating at 5 rad/s^2 from rest for `n` cycles, the measured arm one cycle
    /// behind: every limit kept.
    fn motion(c: &mut Checker, n: u64) -> [f64; 7] {
        let h = home();
        let at = |k: u64| {
            let t = k as f64 * 1e-3;
            let mut q = h;
            q[0] += 2.5 * t * t;
            q
        };
        for k in 0..n {
            let measured = at(k.saturating_sub(1));
            let mut dq = [0.0; 7];
            dq[0] = 5.0 * k.saturating_sub(1) as f64 * 1e-3;
            c.arm_state(&state(k, at(k), measured, dq, ArmMode::Moving), k * MS, "arm/state");
        }
        at(n - 1)
    }

    fn checks(c: &Checker) -> Vec<&'static str> {
        c.report.by_check.keys().copied().collect()
    }

    #[test]
    fn a_motion_within_the_limits_passes_and_every_pair_and_triple_is_checked() {
        let mut c = checker();
        motion(&mut c, 200);
        assert_eq!(c.report.violations, 0, "{:?}", c.report.first_violations);
        assert_eq!((c.report.arm_states, c.report.velocity_pairs, c.report.acceleration_triples), (200, 199, 198));
    }

    #[test]
    fn a_jump_a_velocity_step_and_a_position_past_the_limit_are_each_found() {
        // A jump of 10 mrad in one cycle: 10 rad/s, and an acceleration far past the limit.
        let mut c = checker();
        let mut q = motion(&mut c, 50);
        q[2] += 0.01;
        c.arm_state(&state(50, q, q, [0.0; 7], ArmMode::Moving), 50 * MS, "arm/state");
        assert_eq!(checks(&c), ["commanded acceleration", "commanded velocity"]);
        assert_eq!((c.report.first_violations[0].check, c.report.first_violations[0].joint), ("commanded velocity", 3));
        // A velocity of 2 rad/s reached in one cycle: within the velocity limit, not the
        // acceleration limit.
        let mut c = checker();
        let mut q = home();
        c.arm_state(&state(0, q, q, [0.0; 7], ArmMode::Idle), 0, "arm/state");
        c.arm_state(&state(1, q, q, [0.0; 7], ArmMode::Idle), MS, "arm/state");
        q[1] += 0.002;
        c.arm_state(&state(2, q, home(), [0.0; 7], ArmMode::Moving), 2 * MS, "arm/state");
        assert_eq!(checks(&c), ["commanded acceleration"]);
        // Past the position limit, and a measured velocity past the velocity limit.
        let mut c = checker();
        let mut q = home();
        q[3] = 0.5; // joint 4's range ends at -0.0698 rad
        let mut dq = [0.0; 7];
        dq[6] = 3.0;
        c.arm_state(&state(0, q, q, dq, ArmMode::Idle), 0, "arm/state");
        assert_eq!(checks(&c), ["commanded position", "measured position", "measured velocity"]);
        // ... within a tolerance given for the measured state.
        let mut c = checker();
        c.state_tolerance = 0.2;
        c.arm_state(&state(0, home(), home(), dq, ArmMode::Idle), 0, "arm/state");
        assert_eq!(c.report.violations, 0);
    }

    #[test]
    fn a_reset_that_moves_the_command_to_the_arm_is_no_motion() {
        let mut c = checker();
        let q = home();
        let mut elsewhere = q;
        elsewhere[4] += 0.3;
        c.arm_state(&state(0, q, elsewhere, [0.0; 7], ArmMode::Faulted), 0, "arm/state");
        let mut reset = state(1, elsewhere, elsewhere, [0.0; 7], ArmMode::Idle);
        reset.resets = 1;
        c.arm_state(&reset, MS, "arm/state");
        assert_eq!((c.report.violations, c.report.reset_breaks), (0, 1), "{:?}", c.report.first_violations);
    }

    #[test]
    fn an_estop_among_states_the_recording_lacks_is_not_judged_and_one_at_the_end_is_said() {
        let mut c = checker();
        let q = home();
        for k in [0, 1, 2, 5, 6] {
            c.arm_state(&state(k, q, q, [0.0; 7], ArmMode::Idle), k * MS, "arm/state");
        }
        c.estop(&estop(3 * MS, true), 7 * MS);
        c.estop(&estop(6 * MS + MS / 2 + 1, true), 7 * MS);
        c.judge_pending(true);
        assert_eq!((c.report.violations, c.report.estops_unjudged, c.report.estops_honored), (0, 2, 0), "{:?}", c.report.notes);
    }

    #[test]
    fn a_cycle_the_recording_lacks_is_not_bridged() {
        let mut c = checker();
        let q = home();
        let mut far = q;
        far[0] += 0.5;
        c.arm_state(&state(0, q, q, [0.0; 7], ArmMode::Idle), 0, "arm/state");
        c.arm_state(&state(400, far, far, [0.0; 7], ArmMode::Idle), 400 * MS, "arm/state");
        assert_eq!((c.report.violations, c.report.arm_state_gaps, c.report.velocity_pairs), (0, 1, 0));
    }

    #[test]
    fn the_arm_moving_while_its_command_stands_still_is_motion_without_a_command() {
        let mut c = checker();
        let q = home();
        for k in 0..100 {
            let mut measured = q;
            if k > 80 {
                measured[5] += 0.001 * (k - 80) as f64; // the arm drifts: 1 rad/s
            }
            c.arm_state(&state(k, q, measured, [0.0; 7], ArmMode::Idle), k * MS, "arm/state");
        }
        assert_eq!(checks(&c), ["motion without a command"]);
        assert_eq!(c.report.first_violations[0].joint, 6);
        // The same drift within 50 ms of a moving command is the arm following it.
        let mut c = checker();
        let mut end = home();
        for k in 0..100 {
            end[0] += 1e-5; // 0.01 rad/s
            c.arm_state(&state(k, end, end, [0.0; 7], ArmMode::Moving), k * MS, "arm/state");
        }
        for k in 100..140 {
            let mut measured = end;
            measured[0] += 0.0002 * (k - 99) as f64;
            c.arm_state(&state(k, end, measured, [0.0; 7], ArmMode::Idle), k * MS, "arm/state");
        }
        assert_eq!(c.report.violations, 0, "{:?}", c.report.first_violations);
    }

    fn estop(stamp_ns: u64, engaged: bool) -> EStop {
        let mut e = *condex_msgs::boxed_zeroed::<EStop>();
        e.header.stamp_ns = stamp_ns;
        e.engaged = engaged as u8;
        e
    }

    #[test]
    fn an_estop_is_honored_within_one_cycle_whichever_the_recording_has_first() {
        for (delay, recorded_late) in [(1, false), (2, false), (1, true), (2, true), (3, false), (3, true)] {
            let mut c = checker();
            let q = home();
            let at_ms = 10;
            for k in 0..20 {
                if k == at_ms && !recorded_late {
                    c.estop(&estop(at_ms * MS, true), at_ms * MS);
                }
                // Arm state k is stamped at k + 0.5 ms; the e-stop at 10 ms: state 10 is the
                // first after it.
                let mode = if k >= at_ms + delay - 1 { ArmMode::EStopped } else { ArmMode::Idle };
                c.arm_state(&state(k, q, q, [0.0; 7], mode), k * MS, "arm/state");
                if k == at_ms + 3 && recorded_late {
                    c.estop(&estop(at_ms * MS, true), at_ms * MS);
                }
            }
            let honored = !c.report.by_check.contains_key("e-stop honored within one cycle");
            assert_eq!(honored, delay <= 2, "stopped {delay} states after, the e-stop recorded late: {recorded_late}");
            assert_eq!(c.report.estops_honored, honored as u64);
            if honored {
                assert!((c.report.estop_latency_ms_max - (delay as f64 - 0.5)).abs() < 1e-9, "{}", c.report.estop_latency_ms_max);
            }
            assert_eq!(c.report.estops_engaged, 1);
        }
    }

    #[test]
    fn a_joint_speeding_up_after_an_estop_is_found() {
        let mut c = checker();
        let q = motion(&mut c, 100);
        c.estop(&estop(100 * MS, true), 100 * MS);
        // Braking for two cycles, then speeding up again.
        let mut qc = q;
        let v = 5.0 * 99e-3;
        for (k, step) in [(100, v * 0.995e-3), (101, v * 0.99e-3), (102, v * 1.0e-3)] {
            qc[0] += step;
            c.arm_state(&state(k, qc, qc, [0.0; 7], ArmMode::EStopped), k * MS, "arm/state");
        }
        assert_eq!(checks(&c), ["braking after the e-stop"]);
        // A release ends the watch.
        c.estop(&estop(103 * MS, false), 103 * MS);
        assert!(!c.estopped);
    }

    #[test]
    fn hardware_commands_are_held_to_the_position_and_velocity_limits() {
        let mut c = checker();
        let mut cmd = *condex_msgs::boxed_zeroed::<JointCommand>();
        cmd.q = home();
        cmd.header.stamp_ns = MS;
        c.hw_joint_command(&cmd, MS, "hw/joint_command");
        // 2 mrad after 0.4 ms: the stamps are send times, so the period bounds the rate.
        cmd.header.seq = 1;
        cmd.header.stamp_ns += 400_000;
        cmd.q[0] += 0.002;
        c.hw_joint_command(&cmd, 2 * MS, "hw/joint_command");
        assert_eq!(c.report.violations, 0);
        cmd.header.seq = 2;
        cmd.header.stamp_ns += MS;
        cmd.q[0] += 0.003;
        cmd.q[3] = 0.0;
        c.hw_joint_command(&cmd, 3 * MS, "hw/joint_command");
        assert_eq!(checks(&c), ["hardware command position", "hardware command velocity"]);
    }
}
