//! Fixed-rate loops: absolute deadlines on CLOCK_MONOTONIC (a late cycle does not shift the
//! ones after it), sleeping until shortly before each deadline and spinning the rest, because
//! a plain sleep on a shared VM wakes up 100+ us late.

use condex_msgs::now_ns;

/// How many missed deadlines a catching-up loop runs through back to back before it skips.
pub const MAX_CATCH_UP: u64 = 20;

/// Ticks at a fixed period; `wait()` returns at each deadline, with how late it was.
///
/// Two policies for a late loop. [`Ticker::new`] catches up: the missed deadlines run back to
/// back (up to [`MAX_CATCH_UP`] behind), right for a simulator whose time must keep up with
/// the wall clock. [`Ticker::skipping`] skips them: right for a loop that commands hardware,
/// which takes the newest command each of its own cycles, so a burst of commands would be a
/// jump in real time; the skipped cycles are counted, and the controller's limit enforcer
/// makes the stream catch up within the velocity and acceleration limits.
pub struct Ticker {
    period_ns: u64,
    spin_ns: u64,
    next_ns: u64,
    max_catch_up: u64,
    /// Cycles whose deadline had already passed by more than a period (skipped forward).
    pub overruns: u64,
}

impl Ticker {
    /// `spin_us`: how long before the deadline to stop sleeping and spin (0 = sleep only).
    pub fn new(period_s: f64, spin_us: u64) -> Self {
        let period_ns = (period_s * 1e9).round() as u64;
        Self { period_ns, spin_ns: spin_us * 1000, next_ns: now_ns() + period_ns, max_catch_up: MAX_CATCH_UP, overruns: 0 }
    }

    /// A ticker that skips missed deadlines instead of running them back to back.
    pub fn skipping(period_s: f64, spin_us: u64) -> Self {
        Self { max_catch_up: 0, ..Self::new(period_s, spin_us) }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The deadline `wait` will return at.
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    /// Blocks until the next deadline; returns (deadline, lateness in ns).
    pub fn wait(&mut self) -> (u64, u64) {
        let deadline = self.next_ns;
        let wake = deadline.saturating_sub(self.spin_ns);
        let now = now_ns();
        if now < wake {
            sleep_until(wake);
        }
        let mut now = now_ns();
        while now < deadline {
            std::hint::spin_loop();
            now = now_ns();
        }
        let late = now - deadline;
        self.next_ns += self.period_ns;
        if now > self.next_ns + self.max_catch_up * self.period_ns {
            // Behind by more than the policy allows: skip the missed deadlines.
            let missed = (now - self.next_ns) / self.period_ns + 1;
            self.overruns += missed;
            self.next_ns += missed * self.period_ns;
        }
        (deadline, late)
    }
}

/// Puts the calling thread under SCHED_FIFO at `priority` (1-99), as a 1 kHz loop on a
/// robot PC runs; the kernel's RT throttling still leaves 5% to everything else. Fails
/// (e.g. without CAP_SYS_NICE or an rtprio limit) with the OS's reason; the loop then runs
/// at normal priority and is more exposed to other load.
pub fn try_realtime_priority(priority: i32) -> Result<(), String> {
    set_scheduler(libc::SCHED_FIFO, priority)
}

/// Sets the calling thread's niceness (-20..19; on Linux each thread has its own, and the
/// threads it starts afterwards inherit it). Below the current value needs CAP_SYS_NICE or
/// an RLIMIT_NICE allowance; fails with the OS's reason.
pub fn set_nice(nice: i32) -> Result<(), String> {
    // SAFETY: setpriority on the calling thread (who = 0) is a plain syscall with no pointers.
    let rc = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error().to_string()) }
}

/// The calling thread's niceness.
pub fn nice() -> i32 {
    // SAFETY: getpriority on the calling thread is a plain syscall with no pointers (-1 is a
    // valid niceness, so errno is not consulted: for the calling thread it cannot fail).
    unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
}

/// Puts the calling thread back on normal (SCHED_OTHER) scheduling, e.g. a worker spawned by
/// a real-time thread, which inherits its policy.
pub fn normal_priority() -> Result<(), String> {
    set_scheduler(libc::SCHED_OTHER, 0)
}

fn set_scheduler(policy: libc::c_int, priority: i32) -> Result<(), String> {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: sched_setscheduler on the calling thread (pid 0) with a valid param.
    let rc = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error().to_string()) }
}

/// Sleeps until `deadline_ns` on CLOCK_MONOTONIC (absolute, so no drift).
pub fn sleep_until(deadline_ns: u64) {
    let ts =
        libc::timespec { tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t, tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long };
    loop {
        // SAFETY: plain syscall with a valid timespec; a null remainder is allowed for TIMER_ABSTIME.
        let rc = unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
        if rc != libc::EINTR {
            break;
        }
    }
}

/// Percentiles of a set of samples (sorted in place).
pub fn percentiles(samples: &mut [u64], ps: &[f64]) -> Vec<u64> {
    samples.sort_unstable();
    ps.iter()
        .map(|p| {
            if samples.is_empty() {
                0
            } else {
                let i = ((p / 100.0) * (samples.len() - 1) as f64).round() as usize;
                samples[i.min(samples.len() - 1)]
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_do_not_drift() {
        let mut t = Ticker::new(0.002, 300);
        let start = t.next_deadline_ns();
        let mut last = 0;
        for _ in 0..50 {
            last = t.wait().0;
        }
        // Every deadline lies on the grid start + k * period (a skipped overrun jumps whole
        // periods), so lateness never accumulates.
        assert_eq!((last - start) % 2_000_000, 0);
        assert_eq!(last - start, (49 + t.overruns) * 2_000_000);
    }

    #[test]
    fn a_short_stall_catches_up_cycle_by_cycle() {
        let mut t = Ticker::new(0.001, 0);
        let (first, _) = t.wait();
        std::thread::sleep(std::time::Duration::from_millis(5));
        let deadlines: Vec<u64> = (0..5).map(|_| t.wait().0).collect();
        assert_eq!(deadlines, (1..=5).map(|k| first + k * 1_000_000).collect::<Vec<_>>());
        assert_eq!(t.overruns, 0);
    }

    #[test]
    fn a_skipping_ticker_never_bursts() {
        let mut t = Ticker::skipping(0.001, 0);
        t.wait();
        std::thread::sleep(std::time::Duration::from_millis(5));
        t.wait();
        let (next, _) = t.wait();
        assert!(t.overruns >= 3, "{}", t.overruns);
        assert!(next + 1_000_000 >= now_ns(), "the next deadline is not in the past");
    }

    #[test]
    fn a_long_stall_skips_missed_cycles() {
        let mut t = Ticker::new(0.001, 0);
        t.wait();
        std::thread::sleep(std::time::Duration::from_millis(50));
        t.wait();
        assert!(t.overruns >= 20, "{}", t.overruns);
        assert!(t.next_deadline_ns() > now_ns());
    }

    #[test]
    fn percentiles_pick_ranks() {
        let mut v: Vec<u64> = (1..=100).rev().collect();
        assert_eq!(percentiles(&mut v, &[0.0, 50.0, 99.0, 100.0]), vec![1, 51, 99, 100]);
    }
}
