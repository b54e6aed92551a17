//! [`DeviceClock`]: the control loop's time on a device that paces it.
//!
//! A robot that sends its state every millisecond (a Franka) runs the loop on its own clock:
//! one state, one command, and the robot differentiates the commands over its own ticks and
//! checks its velocity, acceleration and jerk limits in them. So while the loop follows a
//! motion, its time advances by exactly the robot's elapsed time from one state to the next:
//! a motion within the limits on the loop's time is within them on the robot's, however the
//! robot's clock runs against this host's (franka-sim on a loaded two-core host ticks at
//! 0.4-0.9 of real time; a robot at 1 kHz is within parts per million of it), and however the
//! host's receive times jitter (tens of microseconds, milliseconds under load).
//!
//! While the arm is idle (no motion to keep smooth) a time more than
//! [`IDLE_SNAP_NS`] off the receive time is set to it, so each motion starts on this host's
//! clock. The motion's chunks are stamped in the loop's time, not this host's: arm-control
//! publishes it with each state (`ArmState::control_time_ns`), and the trajectory node times
//! its chunks on it. A motion on a slow robot clock takes longer in wall time, as it must.

/// While idle, a loop time further than this from the receive time is set to it, ns.
pub const IDLE_SNAP_NS: u64 = 1_000_000;
/// A device clock that runs backwards or jumps by more than this is a new start: the loop
/// time is set to the receive time.
const MAX_GAP_NS: u64 = 100_000_000;

/// The loop time of each device state (see the [module documentation](self)).
#[derive(Clone, Debug, Default)]
pub struct DeviceClock {
    /// The last device time and the loop time given to it (ns).
    last: Option<(u64, u64)>,
}

impl DeviceClock {
    pub fn new() -> Self {
        Self::default()
    }

    /// The loop time, ns, of the state the device stamped `device_ns` and this host received
    /// at `received_ns`; `idle`: no motion is being followed, so the time may be set to the
    /// receive time. The same device time again gives the same loop time.
    pub fn observe(&mut self, device_ns: u64, received_ns: u64, idle: bool) -> u64 {
        let now = match self.last {
            None => received_ns,
            Some((last_device, last_loop)) if device_ns >= last_device && device_ns - last_device <= MAX_GAP_NS => {
                let now = last_loop + (device_ns - last_device);
                if idle && now.abs_diff(received_ns) > IDLE_SNAP_NS { received_ns } else { now }
            }
            Some(_) => received_ns,
        };
        self.last = Some((device_ns, now));
        now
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

    const IDLE: u64 = 2_000;

    /// Device ticks of 1 ms received every `host_period_ns` with jitter: idle for the first
    /// [`IDLE`], then following a motion for `moving`, then idle again; (received, loop) times.
    fn run(moving: u64, host_period_ns: f64, jitter_ns: u64) -> Vec<(u64, u64)> {
        let mut clock = DeviceClock::new();
        (0..IDLE + moving + IDLE)
            .map(|k| {
                let received = 1_000 * MS + (k as f64 * host_period_ns) as u64 + jitter(k, jitter_ns);
                (received, clock.observe(5 * MS + k * MS, received, k < IDLE || k >= IDLE + moving))
            })
            .collect()
    }

    #[test]
    fn a_motion_is_timed_in_the_robots_ticks_whatever_the_receive_jitter_and_the_hosts_rate() {
        for host_period_ns in [1e6, 1e9 / 850.0, 1e9 / 400.0] {
            let times = run(5_000, host_period_ns, 300_000);
            let motion = &times[IDLE as usize..(2 * IDLE) as usize + 3_000];
            for w in motion[..5_000].windows(2) {
                assert_eq!(w[1].1 - w[0].1, MS, "one robot tick, one millisecond of motion ({host_period_ns} ns a state)");
            }
            // It starts on this host's clock.
            assert!(motion[0].1.abs_diff(motion[0].0) <= IDLE_SNAP_NS + MS, "{:?}", motion[0]);
        }
    }

    #[test]
    fn idle_the_loop_time_keeps_within_a_millisecond_of_the_receive_times() {
        for host_period_ns in [1e6, 1e9 / 400.0, 1e9 / 1200.0] {
            let times = run(3_000, host_period_ns, 300_000);
            for &(received, t) in times[..IDLE as usize].iter().chain(&times[(IDLE + 3_000 + 1) as usize..]) {
                assert!(t.abs_diff(received) <= IDLE_SNAP_NS, "{t} vs {received} ({host_period_ns} ns a state)");
            }
        }
    }

    #[test]
    fn a_skipped_state_is_two_steps_and_a_restart_resets() {
        let mut clock = DeviceClock::new();
        let a = clock.observe(10 * MS, 500 * MS, false);
        let b = clock.observe(11 * MS, 501 * MS + 400_000, false);
        let c = clock.observe(13 * MS, 503 * MS, false);
        assert_eq!((b - a, c - b), (MS, 2 * MS));
        assert_eq!(clock.observe(13 * MS, 504 * MS, false), c, "the same state, the same time");
        assert_eq!(clock.observe(2 * MS, 900 * MS, false), 900 * MS, "the device restarted");
        assert_eq!(clock.observe(500 * MS, 901 * MS, false), 901 * MS, "the device clock jumped");
    }
}
