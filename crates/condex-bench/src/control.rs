//! `condex bench control`: how late a 1 kHz loop wakes up while another process loads a
//! core, for three ways of waiting side by side in one run (plain sleep until the deadline;
//! sleep until `spin_us` before it and spin; the same under SCHED_FIFO, as arm-control and
//! sim-hw run), and ruckig's update time for the 7-DoF Panda (a new target each call, so each
//! call computes a whole time-optimal trajectory; and the sampling call of a running one).

use anyhow::{Context, Result};
use condex_hw::rt::{Ticker, percentiles, try_realtime_priority};
use condex_motion::Robot;
use rand::{RngExt, SeedableRng};
use serde_json::json;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

#[derive(clap::Args)]
pub struct BenchControlArgs {
    /// Seconds the production loop (sleep + spin, SCHED_FIFO) runs.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// Seconds each comparison loop runs.
    #[arg(long, default_value_t = 10.0)]
    pub compare_seconds: f64,
    #[arg(long, default_value_t = 200)]
    pub spin_us: u64,
    #[arg(long, default_value_t = 20)]
    pub realtime_priority: i32,
    /// Run without the core-loading process.
    #[arg(long)]
    pub no_load: bool,
    #[arg(long, default_value = "logs/bench-control.json")]
    pub out: PathBuf,
    /// (internal) Busy-loop one core for this many seconds.
    #[arg(long, hide = true)]
    pub burn: Option<f64>,
}

fn burn(seconds: f64) {
    let end = Instant::now() + std::time::Duration::from_secs_f64(seconds);
    let mut x = 0u64;
    while Instant::now() < end {
        for _ in 0..10_000 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
    }
}

/// Runs a 1 kHz loop for `seconds` on a fresh thread; returns lateness samples (ns).
pub(crate) fn loop_lateness(seconds: f64, spin_us: u64, priority: Option<i32>) -> Result<(Vec<u64>, Option<String>, u64)> {
    std::thread::Builder::new()
        .name("bench-1khz".into())
        .spawn(move || {
            let rt = priority.map(|p| try_realtime_priority(p).err()).unwrap_or(None);
            let mut ticker = Ticker::new(0.001, spin_us);
            let n = (seconds * 1000.0) as usize;
            let mut late = Vec::with_capacity(n);
            for _ in 0..n {
                late.push(ticker.wait().1);
            }
            (late, rt, ticker.overruns)
        })?
        .join()
        .map_err(|_| anyhow::anyhow!("the loop thread panicked"))
}

fn lateness_json(mut late: Vec<u64>, overruns: u64) -> serde_json::Value {
    let p = percentiles(&mut late, &[50.0, 99.0, 100.0]);
    json!({ "p50_us": p[0] as f64 / 1e3, "p99_us": p[1] as f64 / 1e3, "max_us": p[2] as f64 / 1e3, "cycles": late.len(), "overruns": overruns })
}

pub fn run(a: &BenchControlArgs) -> Result<()> {
    if let Some(s) = a.burn {
        burn(s);
        return Ok(());
    }
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let total = a.seconds + 2.0 * a.compare_seconds + 5.0;
    let mut load = if a.no_load {
        None
    } else {
        Some(
            Command::new(std::env::current_exe()?)
                .args(["bench", "control", "--burn", &total.to_string()])
                .stdout(Stdio::null())
                .spawn()
                .context("starting the load process")?,
        )
    };
    let variants = [
        ("sleep", a.compare_seconds, 0, None),
        ("sleep+spin", a.compare_seconds, a.spin_us, None),
        ("sleep+spin+fifo", a.seconds, a.spin_us, Some(a.realtime_priority)),
    ];
    let mut loops = Vec::new();
    for (name, seconds, spin, prio) in variants {
        let (late, rt_error, overruns) = loop_lateness(seconds, spin, prio)?;
        let j = lateness_json(late, overruns);
        println!(
            "control loop {name} ({seconds} s{}): lateness p50 {:.1} us, p99 {:.1} us, max {:.1} us, {} overruns",
            if a.no_load { "" } else { ", a core loaded" },
            j["p50_us"].as_f64().unwrap_or(0.0),
            j["p99_us"].as_f64().unwrap_or(0.0),
            j["max_us"].as_f64().unwrap_or(0.0),
            overruns
        );
        if let Some(e) = &rt_error {
            println!("  (SCHED_FIFO refused: {e}; ran at normal priority)");
        }
        loops.push(
            json!({ "variant": name, "seconds": seconds, "spin_us": spin, "fifo_priority": prio, "fifo_error": rt_error, "lateness": j }),
        );
    }
    if let Some(l) = &mut load {
        let _ = l.kill();
        let _ = l.wait();
    }

    // ruckig, 7 DoF, the Panda's limits at the trajectory node's scale.
    let robot = Robot::panda();
    let l = robot.limits();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut ruckig = ruckig::Ruckig::new_direct(7, 0.001);
    let mut input = ruckig::InputParameter::new(7);
    let mut output = ruckig::OutputParameter::new_direct(7);
    input.max_velocity = l.velocity.iter().map(|v| v * 0.5).collect();
    input.max_acceleration = l.acceleration.iter().map(|v| v * 0.3).collect();
    input.max_jerk = l.jerk.iter().map(|v| v * 0.1).collect();
    input.current_position = robot.home().to_vec();
    let (mut calc, mut step) = (Vec::new(), Vec::new());
    for k in 0..20_000 {
        if k % 2 == 0 {
            input.target_position = (0..7).map(|j| rng.random_range(l.position_min[j] * 0.8..l.position_max[j] * 0.8)).collect();
        }
        let t = Instant::now();
        let r = ruckig.update(&mut input, &mut output);
        let ns = t.elapsed().as_nanos() as u64;
        if !matches!(r, ruckig::Result::Working | ruckig::Result::Finished) {
            anyhow::bail!("ruckig failed: {r:?}");
        }
        if output.new_calculation {
            calc.push(ns)
        } else {
            step.push(ns)
        }
        output.pass_to_input(&mut input);
    }
    let pc = percentiles(&mut calc, &[50.0, 99.0]);
    let ps = percentiles(&mut step, &[50.0, 99.0]);
    println!("ruckig update, new target (7 DoF): p50 {:.1} us, p99 {:.1} us", pc[0] as f64 / 1e3, pc[1] as f64 / 1e3);
    println!("ruckig update, running trajectory (7 DoF): p50 {:.1} us, p99 {:.1} us", ps[0] as f64 / 1e3, ps[1] as f64 / 1e3);
    let report = json!({
        "loops": loops,
        "ruckig": {
            "new_target": { "p50_us": pc[0] as f64 / 1e3, "p99_us": pc[1] as f64 / 1e3, "n": calc.len() },
            "running": { "p50_us": ps[0] as f64 / 1e3, "p99_us": ps[1] as f64 / 1e3, "n": step.len() },
        },
        "machine": crate::machine_note(),
    });
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}
