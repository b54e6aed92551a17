//! [`DeviceClock`]: the control loop's time on a device that paces it.
//!
//! A robot that sends its state every millisecond (a Franka) runs the loop on its own clock:
//! one state, one command, and the robot differentiates the commands over its own ticks. The
//! motion the loop follows is stamped in this host's clock (the trajectory node's chunks), so
//! the loop needs a time for each state that is both
//! - **smooth in the robot's ticks**: consecutive states one tick apart must get times one
//!   tick apart, or a setpoint sampled at them jumps (the host's receive time jitters by tens
//!   of microseconds, by milliseconds under load, and a sample rounded at a jittered time is
//!   an acceleration spike the robot refuses);
//! - **locked to this host's clock**: the robot's clock may run at another rate (franka-sim on
//!   a loaded host ticks 15 % slow), and a loop time that drifts from the chunks' clock falls
//!   out of them.
//!
//! Each tick advances the time by the device's elapsed time times a rate. The rate is the
//! host's receive times over the device's across the last [`WINDOW`] states, plus a term that
//! pulls the time toward the receive times within about 0.2 s; while the loop
//! follows a motion it changes by at most [`MAX_RATE_STEP`] a tick, so one tick's time step
//! differs from the one before by at most [`MAX_STEP_CHANGE_NS`]: a setpoint moving at
//! 1 rad/s sees at most 1 rad/s^2 from the clock. While the arm is idle (no motion to keep
//! smooth) the rate is the measured one at once, and a time more than a millisecond off is
//! set to the receive time.

/// States the rate is measured over.
pub const WINDOW: usize = 512;
/// How much the rate may change per tick while a motion is followed (fraction).
pub const MAX_RATE_STEP: f64 = 1e-3;
/// The largest change of a 1 ms tick's time step from the step before, ns.
pub const MAX_STEP_CHANGE_NS: f64 = MAX_RATE_STEP * 1e6;
/// The range of the rate (host ns per device ns): a device four times slower or faster than
/// this host's clock is followed (franka-sim beside a whole cell on two cores ticks at
/// 360-740 Hz; a robot at 1 kHz is within parts per million of 1).
const MIN_RATE: f64 = 0.25;
const MAX_RATE: f64 = 4.0;
/// The phase error (receive time minus loop time) is corrected over this many ticks.
const PHASE_TICKS: f64 = 200.0;
/// The largest rate offset the phase correction may add.
const MAX_PHASE_RATE: f64 = 0.02;
/// A device clock that runs backwards or jumps by more than this is a new start: the loop
/// time is set to the receive time.
const MAX_GAP_NS: u64 = 100_000_000;

/// The loop time of each device state (see the [module documentation](self)).
#[derive(Clone, Debug)]
pub struct DeviceClock {
    /// The last device time, the loop time given to it (ns), and the rate (host ns per device
    /// ns).
    last: Option<(u64, f64, f64)>,
    /// The last [`WINDOW`] (device, received) times, a ring.
    history: Box<[(u64, u64); WINDOW]>,
    len: usize,
    next: usize,
}

impl Default for DeviceClock {
    fn default() -> Self {
        Self { last: None, history: Box::new([(0, 0); WINDOW]), len: 0, next: 0 }
    }
}

impl DeviceClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// The loop time, ns on this host's clock, of the state the device stamped `device_ns`
    /// and this host received at `received_ns`; `idle`: no motion is being followed, so the
    /// time may be corrected at once. The same device time again gives the same loop time.
    /// Does not allocate.
    pub fn observe(&mut self, device_ns: u64, received_ns: u64, idle: bool) -> u64 {
        let Some((last_device, last_loop, rate)) = self.last else {
            return self.restart(device_ns, received_ns, 1.0);
        };
        if device_ns == last_device {
            return last_loop as u64;
        }
        if device_ns < last_device || device_ns - last_device > MAX_GAP_NS {
            return self.restart(device_ns, received_ns, rate);
        }
        let (oldest_device, oldest_received) = self.history[if self.len < WINDOW { 0 } else { self.next }];
        self.history[self.next] = (device_ns, received_ns);
        self.next = (self.next + 1) % WINDOW;
        self.len = (self.len + 1).min(WINDOW);
        let measured =
            if self.len >= 64 { (received_ns as f64 - oldest_received as f64) / (device_ns - oldest_device) as f64 } else { rate }
                .clamp(MIN_RATE, MAX_RATE);
        let elapsed = (device_ns - last_device) as f64;
        let ticks = elapsed / 1e6;
        let (rate, now) = if idle {
            let now = last_loop + elapsed * measured;
            (measured, if (received_ns as f64 - now).abs() > 1e6 { received_ns as f64 } else { now })
        } else {
            let error = received_ns as f64 - (last_loop + elapsed * rate);
            let wanted = measured + (error / (PHASE_TICKS * 1e6)).clamp(-MAX_PHASE_RATE, MAX_PHASE_RATE);
            let rate = (rate + (wanted - rate).clamp(-MAX_RATE_STEP * ticks, MAX_RATE_STEP * ticks)).clamp(MIN_RATE, MAX_RATE);
            (rate, last_loop + elapsed * rate)
        };
        self.last = Some((device_ns, now, rate));
        now as u64
    }

    fn restart(&mut self, device_ns: u64, received_ns: u64, rate: f64) -> u64 {
        self.last = Some((device_ns, received_ns as f64, rate));
        self.history[0] = (device_ns, received_ns);
        self.len = 1;
        self.next = 1;
        received_ns
    }

    /// Host ns per device ns (1 until measured).
    pub fn rate(&self) -> f64 {
        self.last.map_or(1.0, |(_, _, r)| r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// A deterministic jitter in [0, amplitude) ns.
    fn jitter(k: u64, amplitude: u64) -> u64 {
        (k.wrapping_mul(2_654_435_761) >> 7) % amplitude
    }

    /// Runs `ticks` device ticks of 1 ms received every `host_period_ns` with jitter, idle
    /// for the first `IDLE`, then following a motion; the loop times of the motion.
    fn run(ticks: u64, host_period_ns: f64, jitter_ns: u64) -> Vec<u64> {
        let mut clock = DeviceClock::new();
        (0..ticks)
            .map(|k| clock.observe(5 * MS + k * MS, 1_000 * MS + (k as f64 * host_period_ns) as u64 + jitter(k, jitter_ns), k < IDLE))
            .skip(IDLE as usize)
            .collect()
    }

    const IDLE: u64 = 2_000;

    fn max_step_change(times: &[u64]) -> f64 {
        let steps: Vec<f64> = times.windows(2).map(|w| w[1] as f64 - w[0] as f64).collect();
        steps.windows(2).map(|s| (s[1] - s[0]).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn a_robot_at_1_khz_with_receive_jitter_gets_steps_of_1_ms() {
        let times = run(20_000, 1e6, 200_000);
        assert!(max_step_change(&times) <= MAX_STEP_CHANGE_NS + 1.0, "{}", max_step_change(&times));
        // Locked: within the jitter's mean (100 µs) plus a little of the receive times.
        for (k, &t) in times.iter().enumerate() {
            let received = 1_000 * MS + (k as u64 + IDLE) * MS;
            assert!((t as f64 - received as f64).abs() < 400_000.0, "tick {k}: {t} vs {received}");
        }
    }

    #[test]
    fn a_slow_device_clock_is_followed_at_the_host_rate() {
        // 850 states a second of the host's, each one device millisecond.
        let period = 1e9 / 850.0;
        let times = run(30_000, period, 300_000);
        assert!(max_step_change(&times) <= MAX_STEP_CHANGE_NS + 1.0);
        // Within a millisecond of the receive times (plus their mean jitter) all along.
        for (k, &t) in times.iter().enumerate() {
            let received = 1_000 * MS + ((k as u64 + IDLE) as f64 * period) as u64;
            assert!((t as f64 - received as f64).abs() < 1e6, "tick {k}: {t} vs {received}");
        }
        let last = times.len() - 1;
        let rate = (times[last] - times[last - 1000]) as f64 / (1000.0 * MS as f64);
        assert!((rate - period / 1e6).abs() < 0.01, "{rate}");
    }

    #[test]
    fn a_skipped_state_is_two_steps_and_a_restart_resets() {
        let mut clock = DeviceClock::new();
        let a = clock.observe(10 * MS, 500 * MS, false);
        let b = clock.observe(11 * MS, 501 * MS, false);
        let c = clock.observe(13 * MS, 503 * MS, false);
        assert_eq!(b - a, MS);
        assert!(((c - b) as f64 - 2e6).abs() < 300.0, "{}", c - b);
        assert_eq!(clock.observe(13 * MS, 504 * MS, false), c, "the same state, the same time");
        assert_eq!(clock.observe(2 * MS, 900 * MS, false), 900 * MS, "the device restarted");
    }
}
