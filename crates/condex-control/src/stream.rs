//! Trajectory streaming: a planned grasp motion (1 kHz joint samples, each with its phase)
//! handed to the 1 kHz controller as overlapping chunks of setpoints, each from a few ms in
//! the past to `lookahead` samples ahead, so a control cycle running late still finds its
//! sample in the newest chunk and a short stall of the stream does not run a chunk out.
//!
//! A new plan while moving is spliced onto the running motion at the new plan's start (the
//! new plan starts from the old one's sample there), so the stream stays one continuous
//! motion on one time grid and the arm never jumps.

use condex_hw::GripperSetpoint;
use condex_motion::{GraspPlan, JointSample, Phase};
use condex_msgs::{JointSetpoints, SETPOINT_CHUNK};

/// How far into the past each chunk reaches.
pub const BACKLOG_NS: u64 = 4_000_000;

/// The message phase code of a motion phase.
pub fn phase_code(p: Phase) -> u32 {
    use condex_msgs::Phase as W;
    match p {
        Phase::ToPregrasp => W::ToPregrasp,
        Phase::Approach => W::Approach,
        Phase::Close => W::Close,
        Phase::Lift => W::Lift,
        Phase::Place => W::Place,
        Phase::Open => W::Open,
        Phase::Home => W::Home,
    }
    .code()
}

/// A motion being streamed.
#[derive(Clone, Debug)]
pub struct Motion {
    pub grasp_id: u64,
    /// The grasp's width: the fingers open for it on the way to the pregrasp.
    pub width_m: f64,
    samples: Vec<(Phase, JointSample)>,
    /// Time of the first sample, and the samples' spacing.
    t0_ns: u64,
    dt_ns: u64,
    /// The phase whose gripper command was sent last.
    last_phase: Option<Phase>,
}

impl Motion {
    /// The motion to stream: `plan` from `t0_ns` on; when it replaces `previous`, that
    /// motion's samples from `now_ns` (less the backlog) up to the new plan's start come first.
    pub fn splice(plan: &GraspPlan, previous: Option<&Motion>, grasp_id: u64, width_m: f64, t0_ns: u64, dt_ns: u64, now_ns: u64) -> Motion {
        let new = plan.samples().map(|(p, s)| (p, *s));
        match previous {
            // The old motion ended before the new one starts: nothing to splice.
            Some(old) if old.index_at(t0_ns) >= old.samples.len() => {
                Motion { grasp_id, width_m, samples: new.collect(), t0_ns, dt_ns, last_phase: None }
            }
            Some(old) => {
                let from = old.index_at(now_ns.saturating_sub(BACKLOG_NS)).min(old.samples.len() - 1);
                let start = old.index_at(t0_ns).clamp(from, old.samples.len() - 1);
                let samples = old.samples[from..start].iter().copied().chain(new).collect();
                Motion { grasp_id, width_m, samples, t0_ns: old.t0_ns + from as u64 * dt_ns, dt_ns, last_phase: old.last_phase }
            }
            None => Motion { grasp_id, width_m, samples: new.collect(), t0_ns, dt_ns, last_phase: None },
        }
    }

    /// A plain joint motion (no gripper) in one phase, from `t0_ns` on.
    pub fn from_samples(grasp_id: u64, phase: Phase, samples: &[JointSample], t0_ns: u64, dt_ns: u64) -> Motion {
        Motion { grasp_id, width_m: 0.0, samples: samples.iter().map(|s| (phase, *s)).collect(), t0_ns, dt_ns, last_phase: None }
    }

    pub fn t0_ns(&self) -> u64 {
        self.t0_ns
    }

    fn index_at(&self, t_ns: u64) -> usize {
        (t_ns.saturating_sub(self.t0_ns) / self.dt_ns) as usize
    }

    /// Whether the motion's last sample lies before `t_ns`.
    pub fn finished_at(&self, t_ns: u64) -> bool {
        self.index_at(t_ns) >= self.samples.len()
    }

    /// The motion's state at `t_ns` (its last sample once finished).
    pub fn sample_at(&self, t_ns: u64) -> JointSample {
        self.samples[self.index_at(t_ns).min(self.samples.len() - 1)].1
    }

    /// The phase at `t_ns` (the last one once finished).
    pub fn phase_at(&self, t_ns: u64) -> Phase {
        self.samples[self.index_at(t_ns).min(self.samples.len() - 1)].0
    }

    /// The gripper command due at `now_ns`, once per phase entered: open for the approach
    /// (`approach_opening_m`), close with `force_n`, open fully (`max_opening_m`) to release.
    pub fn gripper_due(
        &mut self,
        now_ns: u64,
        approach_opening_m: f64,
        max_opening_m: f64,
        speed_m_s: f64,
        force_n: f64,
    ) -> Option<GripperSetpoint> {
        let phase = self.phase_at(now_ns);
        if self.last_phase == Some(phase) {
            return None;
        }
        self.last_phase = Some(phase);
        match phase {
            Phase::ToPregrasp => Some(GripperSetpoint::Move { width_m: approach_opening_m, speed_m_s }),
            Phase::Close => Some(GripperSetpoint::Grasp { width_m: 0.0, speed_m_s, force_n }),
            Phase::Open => Some(GripperSetpoint::Move { width_m: max_opening_m, speed_m_s }),
            _ => None,
        }
    }

    /// How many chunks [`Motion::write_whole_chunk`] writes the whole motion in.
    pub fn whole_chunks(&self) -> usize {
        self.samples.len().div_ceil(SETPOINT_CHUNK)
    }

    /// Fills `m` with the `k`-th of the motion's consecutive chunks (samples `k *`
    /// [`SETPOINT_CHUNK`] on), for an arm that takes the whole motion before it starts
    /// ([`condex_hw::TrajectoryArm`]); `last` set on the final one. False once `k` is past it.
    pub fn write_whole_chunk(&self, k: usize, m: &mut JointSetpoints) -> bool {
        let i0 = k * SETPOINT_CHUNK;
        if i0 >= self.samples.len() {
            return false;
        }
        self.fill(i0, (i0 + SETPOINT_CHUNK).min(self.samples.len()), m);
        true
    }

    /// Fills `m` with the chunk due at `now_ns`: from the backlog to `lookahead` samples ahead,
    /// at most [`SETPOINT_CHUNK`]; `last` set on the chunk that ends the motion.
    pub fn write_chunk(&self, now_ns: u64, lookahead: usize, m: &mut JointSetpoints) {
        let i0 = self.index_at(now_ns.saturating_sub(BACKLOG_NS));
        let end = (i0 + lookahead + (BACKLOG_NS / self.dt_ns) as usize).min(self.samples.len()).min(i0 + SETPOINT_CHUNK);
        self.fill(i0, end, m);
    }

    /// Fills `m` with samples `i0..end` (none where `i0` is past `end`); `last` set when
    /// `end` is the motion's end.
    fn fill(&self, i0: usize, end: usize, m: &mut JointSetpoints) {
        let chunk = &self.samples[i0.min(end)..end];
        m.grasp_id = self.grasp_id;
        m.t0_ns = self.t0_ns + i0 as u64 * self.dt_ns;
        m.dt_ns = self.dt_ns as u32;
        m.count = chunk.len() as u32;
        for (k, (p, s)) in chunk.iter().enumerate() {
            m.phase[k] = phase_code(*p);
            m.q[k] = s.q;
            m.dq[k] = s.dq;
        }
        m.last = (end == self.samples.len()) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_motion::{GraspMotionConfig, Robot, plan_grasp};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    const MS: u64 = 1_000_000;

    fn plan_from(start: &JointSample, x: f64) -> GraspPlan {
        let grasp =
            Isometry3::from_parts(Translation3::new(x, 0.0, 0.05), UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0));
        plan_grasp(&Robot::panda(), start, &grasp, &GraspMotionConfig::default()).unwrap()
    }

    fn chunk() -> Box<JointSetpoints> {
        condex_msgs::boxed_zeroed::<JointSetpoints>()
    }

    #[test]
    fn chunks_reach_back_the_backlog_and_ahead_the_lookahead_and_the_last_says_so() {
        let home = JointSample::at_rest(Robot::panda().home());
        let plan = plan_from(&home, 0.55);
        let n = plan.samples().count();
        let m = Motion::splice(&plan, None, 3, 0.03, 100 * MS, MS, 100 * MS);
        let mut c = chunk();
        m.write_chunk(150 * MS, 110, &mut c);
        assert_eq!(c.grasp_id, 3);
        assert_eq!(c.t0_ns, 146 * MS, "4 ms of backlog");
        assert_eq!(c.count, 114);
        assert_eq!(c.last, 0);
        let samples: Vec<_> = plan.samples().map(|(_, s)| s.q).collect();
        assert_eq!(c.q[0], samples[46]);
        let end = 100 * MS + (n as u64 - 1) * MS;
        m.write_chunk(end, 110, &mut c);
        assert_eq!(c.last, 1, "the chunk that ends the motion");
        assert_eq!(c.q[c.count as usize - 1], samples[n - 1]);
        assert!(!m.finished_at(end) && m.finished_at(end + MS));
    }

    #[test]
    fn a_replan_is_spliced_at_its_start_so_the_stream_stays_continuous() {
        let home = JointSample::at_rest(Robot::panda().home());
        let first = Motion::splice(&plan_from(&home, 0.55), None, 1, 0.03, 0, MS, 0);
        // The new plan starts 150 ms from now (t = 500 ms), from the old motion's state there.
        let start = first.sample_at(650 * MS);
        let second = plan_from(&start, 0.5);
        let m = Motion::splice(&second, Some(&first), 2, 0.03, 650 * MS, MS, 500 * MS);
        assert_eq!(m.t0_ns(), 496 * MS, "the old motion from the backlog on");
        assert_eq!(m.sample_at(600 * MS).q, first.sample_at(600 * MS).q, "before the splice: the old motion");
        assert_eq!(m.sample_at(650 * MS).q, second.samples().next().unwrap().1.q, "at the splice: the new plan's first sample");
        assert_eq!(m.grasp_id, 2);
    }

    #[test]
    fn the_gripper_is_commanded_once_per_phase_entered() {
        let home = JointSample::at_rest(Robot::panda().home());
        let plan = plan_from(&home, 0.55);
        let mut m = Motion::splice(&plan, None, 1, 0.03, 0, MS, 0);
        let first = m.gripper_due(0, 0.054, 0.08, 0.1, 40.0);
        assert_eq!(first, Some(GripperSetpoint::Move { width_m: 0.054, speed_m_s: 0.1 }), "open for the approach");
        assert_eq!(m.gripper_due(MS, 0.054, 0.08, 0.1, 40.0), None, "once");
        let close_at = plan.samples().position(|(p, _)| p == Phase::Close).unwrap() as u64 * MS;
        assert_eq!(
            m.gripper_due(close_at, 0.054, 0.08, 0.1, 40.0),
            Some(GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.1, force_n: 40.0 })
        );
    }
}
