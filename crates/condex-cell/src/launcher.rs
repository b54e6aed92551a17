//! `condex cell up`: the robot cell as one command. It checks the config, the checkpoint and
//! the calibrations before anything starts, then starts every node as a child process in the
//! configured order (each once the previous said it is ready), supervises them (a restart
//! policy per node), counts the grasps from the bus, and stops when the objects are done, on
//! Ctrl-C/SIGTERM, or when something it cannot fix happens.
//!
//! A stop is orderly: the planner goes first (no new grasps), a grasp in progress may finish
//! and the arm return home, else an e-stop brakes it to rest; then the other nodes stop in
//! reverse start order. Children run in their own process group (a terminal's Ctrl-C reaches
//! only the launcher, which orders the stop) and get SIGTERM if the launcher dies, even by
//! kill -9.
//!
//! Each run writes `<logs_dir>/<run-id>/`: one log per node, the effective `cell.toml`, and
//! `summary.json` with the figures the summary prints.

use crate::cell_config::{CellConfig, Restart};
use crate::nodes::NodeName;
use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_msgs::{ArmMode, ArmState, EStop, GraspCommand, GraspOutcome, Phase};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct CellUpArgs {
    /// Cell config (default: the embedded config/cell.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Topics file (default: the embedded config/topics.toml).
    #[arg(long)]
    pub topics: Option<PathBuf>,
    /// Objects to grasp (each until a success or grasp_planner.max_attempts); 0 = until
    /// Ctrl-C.
    #[arg(long, default_value_t = 10)]
    pub objects: u32,
    /// Overrides grasp_planner.planner.
    #[arg(long, value_parser = ["condex", "dexnet"])]
    pub planner: Option<String>,
    /// Overrides bus.namespace.
    #[arg(long)]
    pub namespace: Option<String>,
    /// Overrides launcher.logs_dir.
    #[arg(long)]
    pub logs_dir: Option<PathBuf>,
    /// Name of this run's log folder (default: UTC date and time, and the planner).
    #[arg(long)]
    pub run_id: Option<String>,
    /// Record the run to this MCAP file (default: <logs_dir>/<run-id>/cell.mcap).
    #[arg(long, conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Do not record the run.
    #[arg(long)]
    pub no_record: bool,
    /// The grasp planner runs on another machine: instead of the local grasp-planner, the
    /// zenoh bridge (`--bridge`, which must take grasp/command in) takes its place.
    #[arg(long, requires = "bridge")]
    pub remote_planner: bool,
    /// The bridge config for `--remote-planner`.
    #[arg(long)]
    pub bridge: Option<PathBuf>,
}

/// One grasp the cell executed, as the bus saw it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct GraspRecord {
    pub grasp_id: u64,
    pub object_id: u64,
    pub attempt: u32,
    pub success: bool,
    /// Frame stamp -> command stamp.
    pub frame_to_command_ms: Option<f64>,
    /// Command -> outcome.
    pub execution_s: Option<f64>,
}

/// The run's figures.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Summary {
    pub objects: usize,
    pub attempts: usize,
    pub first_attempt_success: f64,
    /// Success rate of the k-th attempt, over the objects that got a k-th attempt: (rate, n).
    pub success_by_attempt: Vec<(f64, usize)>,
    pub success_within_3: f64,
    pub success_within_max: f64,
    pub mean_attempts: f64,
    pub frame_to_command_ms_p50: f64,
    pub frame_to_command_ms_p99: f64,
    pub execution_s_p50: f64,
    /// Outcome to outcome: a whole attempt (plan, execute, return home).
    pub cycle_s_p50: f64,
    pub object_time_s_mean: f64,
}

/// The `q` quantile of `v` (nearest rank); NaN for no samples.
pub fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

impl Summary {
    /// Figures over the objects that are done (a success, or `max_attempts` failures).
    pub fn of(grasps: &[GraspRecord], outcome_times_s: &[f64], max_attempts: u32) -> Self {
        let mut by_object: BTreeMap<u64, Vec<&GraspRecord>> = BTreeMap::new();
        for g in grasps {
            by_object.entry(g.object_id).or_default().push(g);
        }
        let done: Vec<&Vec<&GraspRecord>> = by_object.values().filter(|a| a.iter().any(|g| g.success) || a.len() as u32 >= max_attempts).collect();
        let n = done.len().max(1) as f64;
        let succeeded_by = |k: u32| done.iter().filter(|a| a.iter().any(|g| g.success && g.attempt <= k)).count() as f64 / n;
        let mut success_by_attempt = Vec::new();
        for k in 1..=max_attempts {
            let tried: Vec<&&GraspRecord> = done.iter().flat_map(|a| a.iter().filter(move |g| g.attempt == k)).collect();
            if tried.is_empty() {
                break;
            }
            success_by_attempt.push((tried.iter().filter(|g| g.success).count() as f64 / tried.len() as f64, tried.len()));
        }
        let latencies: Vec<f64> = grasps.iter().filter_map(|g| g.frame_to_command_ms).collect();
        let executions: Vec<f64> = grasps.iter().filter_map(|g| g.execution_s).collect();
        let cycles: Vec<f64> = outcome_times_s.windows(2).map(|w| w[1] - w[0]).collect();
        let object_times: Vec<f64> = done
            .iter()
            .filter_map(|a| {
                let ids: Vec<u64> = a.iter().map(|g| g.grasp_id).collect();
                let first = ids.iter().min()?;
                let last = ids.iter().max()?;
                let t = |id: &u64| grasps.iter().position(|g| g.grasp_id == *id).and_then(|i| outcome_times_s.get(i));
                // Per object: from the outcome before its first grasp to its last outcome.
                let start = grasps.iter().position(|g| g.grasp_id == *first).and_then(|i| i.checked_sub(1)).and_then(|i| outcome_times_s.get(i));
                Some(t(last)? - start?)
            })
            .collect();
        Summary {
            objects: done.len(),
            attempts: done.iter().map(|a| a.len()).sum(),
            first_attempt_success: succeeded_by(1),
            success_by_attempt,
            success_within_3: succeeded_by(3),
            success_within_max: succeeded_by(max_attempts),
            mean_attempts: done.iter().map(|a| a.len()).sum::<usize>() as f64 / n,
            frame_to_command_ms_p50: quantile(&latencies, 0.5),
            frame_to_command_ms_p99: quantile(&latencies, 0.99),
            execution_s_p50: quantile(&executions, 0.5),
            cycle_s_p50: quantile(&cycles, 0.5),
            object_time_s_mean: if object_times.is_empty() { f64::NAN } else { object_times.iter().sum::<f64>() / object_times.len() as f64 },
        }
    }

    /// One figure a line.
    pub fn lines(&self) -> Vec<String> {
        let mut out = vec![
            format!("objects: {}", self.objects),
            format!("attempts: {}", self.attempts),
            format!("success on the first attempt: {:.2}", self.first_attempt_success),
        ];
        for (k, (rate, n)) in self.success_by_attempt.iter().enumerate() {
            out.push(format!("success rate of attempt {}: {:.2} (of {n})", k + 1, rate));
        }
        // A figure with no samples (one attempt has no cycle time; the first object, which has
        // no outcome before it, no time per object) prints as "-".
        let fig = |name: &str, v: f64, decimals: usize, unit: &str| if v.is_finite() { format!("{name}: {v:.decimals$} {unit}") } else { format!("{name}: -") };
        out.extend([
            format!("success within 3 attempts: {:.2}", self.success_within_3),
            format!("mean attempts per object: {:.2}", self.mean_attempts),
            fig("frame to command p50", self.frame_to_command_ms_p50, 0, "ms"),
            fig("frame to command p99", self.frame_to_command_ms_p99, 0, "ms"),
            fig("grasp execution p50", self.execution_s_p50, 1, "s"),
            fig("cycle time per attempt p50", self.cycle_s_p50, 1, "s"),
            fig("time per object mean", self.object_time_s_mean, 1, "s"),
        ]);
        out
    }
}

/// A node's child process and its log.
pub(crate) struct NodeChild {
    pub name: NodeName,
    pub child: Child,
    pub log: PathBuf,
    pub restarts: u32,
}

/// The recording of the recorder's `start`-th run (0: the first): `cell.mcap`, then
/// `cell.1.mcap`, ... (a killed recorder's file stays as it was, for `condex record recover`).
fn recording_path(first: &Path, start: u32) -> PathBuf {
    if start == 0 {
        return first.to_owned();
    }
    let stem = first.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "cell".into());
    first.with_file_name(format!("{stem}.{start}.mcap"))
}

/// The node's command-line arguments beyond the common ones.
fn node_args(name: NodeName, recording: Option<&Path>, bridge: Option<&Path>, restarts: u32) -> Vec<std::ffi::OsString> {
    match (name, recording, bridge) {
        (NodeName::Recorder, Some(first), _) => vec!["--record".into(), recording_path(first, restarts).into()],
        (NodeName::Bridge, _, Some(b)) => vec!["--bridge".into(), b.into()],
        _ => Vec::new(),
    }
}

pub(crate) fn spawn(name: NodeName, config: &Path, topics: Option<&Path>, namespace: &str, log: &Path, extra: &[std::ffi::OsString]) -> Result<Child> {
    use std::os::unix::process::CommandExt;
    let file = std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| format!("opening {}", log.display()))?;
    let exe = std::env::current_exe().context("finding the condex binary")?;
    let mut cmd = Command::new(exe);
    cmd.args(["node", name.as_str(), "--namespace", namespace, "--config"]).arg(config);
    if let Some(t) = topics {
        cmd.arg("--topics").arg(t);
    }
    cmd.args(extra);
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "info,zenoh=warn");
    }
    cmd.stdin(std::process::Stdio::null()).stdout(file.try_clone()?).stderr(file);
    let parent = std::process::id() as i32;
    // SAFETY: only async-signal-safe calls (setpgid, prctl, getppid) between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            // Own process group: a terminal's Ctrl-C goes to the launcher only.
            libc::setpgid(0, 0);
            // SIGTERM when the launcher dies, however it dies.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() != parent {
                return Err(std::io::Error::other("the launcher exited while starting the node"));
            }
            Ok(())
        });
    }
    cmd.spawn().with_context(|| format!("starting node {}", name.as_str()))
}

pub(crate) fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// Waits for the "condex node <name> ready" line after `offset` in its log.
pub(crate) fn wait_ready(c: &mut NodeChild, offset: usize, timeout: Duration, bus: &Bus) -> Result<()> {
    let marker = format!("condex node {} ready", c.name.as_str());
    let start = Instant::now();
    loop {
        let text = std::fs::read(&c.log).unwrap_or_default();
        if String::from_utf8_lossy(&text[offset.min(text.len())..]).contains(&marker) {
            return Ok(());
        }
        if let Some(status) = c.child.try_wait()? {
            bail!("node {} exited while starting ({status}); the end of its log ({}):\n{}", c.name.as_str(), c.log.display(), log_tail(&c.log, 15));
        }
        if start.elapsed() > timeout {
            bail!("node {} did not get ready within {} s (launcher.ready_timeout_s); see {}", c.name.as_str(), timeout.as_secs(), c.log.display());
        }
        if bus.termination_requested() {
            bail!("stopped while starting node {}", c.name.as_str());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// SIGTERM, then SIGKILL after `timeout`.
pub(crate) fn stop_child(c: &mut NodeChild, timeout: Duration) {
    if let Ok(Some(_)) = c.child.try_wait() {
        return;
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(c.child.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Ok(Some(status)) = c.child.try_wait() {
            tracing::info!("{} stopped ({status})", c.name.as_str());
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::warn!("{} did not stop within {} s of SIGTERM: killing it", c.name.as_str(), timeout.as_secs());
    let _ = c.child.kill();
    let _ = c.child.wait();
}

/// `YYYYMMDD-HHMMSS` in UTC.
pub(crate) fn utc_stamp() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = crate::calibrate::civil_from_days(days);
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[derive(Debug, PartialEq)]
enum StopReason {
    Done,
    Signal,
    Failed(String),
}

pub fn up(a: &CellUpArgs) -> Result<()> {
    let mut config = CellConfig::load(a.config.as_deref())?;
    if let Some(p) = &a.planner {
        config.grasp_planner.planner = p.clone();
    }
    if let Some(ns) = &a.namespace {
        config.bus.namespace = ns.clone();
    }
    if let Some(d) = &a.logs_dir {
        config.launcher.logs_dir = d.clone();
    }
    config.validate().context("the cell config with the command-line overrides")?;
    let topics = Topics::load(a.topics.as_deref())?;
    // Everything a node would refuse at start, refused now, before any node runs.
    let bridge = match (&a.bridge, a.remote_planner) {
        (Some(path), true) => {
            let b = condex_bus::bridge::BridgeConfig::load(Some(path), &topics)?;
            if !b.into_cell.iter().any(|t| t.topic == topics.grasp_command) {
                bail!("--remote-planner: the bridge config {} does not take {:?} in (add it to `into_cell`, with [auth])", path.display(), topics.grasp_command);
            }
            Some(path.clone())
        }
        (Some(_), false) => bail!("--bridge is for --remote-planner (a bridge for telemetry alone runs as `condex node bridge`)"),
        _ => {
            let setup = crate::nodes::grasp_planner::PlannerSetup::load(&config)?;
            drop(setup);
            None
        }
    };
    let run_id = a.run_id.clone().unwrap_or_else(|| format!("{}-{}", utc_stamp(), config.grasp_planner.planner));
    let run_dir = config.launcher.logs_dir.join(&run_id);
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating the run's log folder {}", run_dir.display()))?;
    // The effective config names the arithmetic "auto" resolves to on this machine, so the
    // recording replays with the scores it was made with, or says why it cannot.
    if config.grasp_planner.inference == "auto" {
        config.grasp_planner.inference = if condex_model::amx::available() { "bf16" } else { "f32" }.into();
    }
    let config_path = run_dir.join("cell.toml");
    std::fs::write(&config_path, toml::to_string(&config)?).with_context(|| format!("writing {}", config_path.display()))?;
    let ns = config.bus.namespace.clone();
    let l = config.launcher.clone();
    let recording = (!a.no_record).then(|| a.record.clone().unwrap_or_else(|| run_dir.join("cell.mcap")));
    if let Some(r) = recording.as_ref().filter(|r| r.exists()) {
        bail!("the recording {} exists: a recording is never overwritten; give another --record path or --run-id", r.display());
    }
    if let Some(r) = &recording
        && let Some(dir) = r.parent().filter(|d| !d.as_os_str().is_empty())
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating the recording's folder {}", dir.display()))?;
    }
    let max_attempts = config.grasp_planner.max_attempts;
    println!("condex cell up: run {run_id}, {} planner, {} objects, logs in {}", config.grasp_planner.planner, if a.objects == 0 { "unlimited".to_string() } else { a.objects.to_string() }, run_dir.display());

    let bus = Bus::open("cell-up", &ns)?;
    bus.reap_dead_peers();
    let outcomes = bus.subscriber::<GraspOutcome>(&topics.grasp_outcome)?;
    let commands = bus.subscriber::<GraspCommand>(&topics.grasp_command)?;
    let arm = bus.subscriber::<ArmState>(&topics.arm_state)?;
    let mut estop = bus.publisher::<EStop>(&topics.estop, "")?;
    let started_ns = condex_msgs::now_ns();
    let t0 = Instant::now();

    let mut children: Vec<NodeChild> = Vec::new();
    let mut failure = None;
    for name in &l.order {
        let mut name = NodeName::parse(name).expect("validated");
        if name == NodeName::Recorder && recording.is_none() {
            continue;
        }
        if name == NodeName::GraspPlanner && bridge.is_some() {
            name = NodeName::Bridge;
        }
        let log = run_dir.join(format!("{}.log", name.as_str()));
        let child = spawn(name, &config_path, a.topics.as_deref(), &ns, &log, &node_args(name, recording.as_deref(), bridge.as_deref(), 0))?;
        tracing::info!("started {} (pid {})", name.as_str(), child.id());
        children.push(NodeChild { name, child, log, restarts: 0 });
        let c = children.last_mut().expect("just pushed");
        if let Err(e) = wait_ready(c, 0, Duration::from_secs(l.ready_timeout_s), &bus) {
            failure = Some(e);
            break;
        }
        println!("  {} ready", name.as_str());
    }

    let mut grasps: Vec<GraspRecord> = Vec::new();
    let mut outcome_times_s: Vec<f64> = Vec::new();
    let mut sent: BTreeMap<u64, (f64, Option<f64>)> = BTreeMap::new();
    let mut last_progress = Instant::now();
    let mut pending_restart: Vec<(usize, Instant)> = Vec::new();
    let mut last_mode = None;
    let mut last_reap = Instant::now();
    let reason = if let Some(e) = failure {
        StopReason::Failed(format!("{e:#}"))
    } else {
        println!("cell running (Ctrl-C stops it with the arm at rest)");
        loop {
            std::thread::sleep(Duration::from_millis(20));
            if bus.termination_requested() {
                break StopReason::Signal;
            }
            if last_reap.elapsed() > Duration::from_secs(1) {
                bus.reap_dead_peers();
                last_reap = Instant::now();
            }
            while let Some(c) = commands.receive()? {
                let latency = (c.frame_stamp_ns > 0).then(|| c.header.stamp_ns.saturating_sub(c.frame_stamp_ns) as f64 * 1e-6);
                sent.insert(c.grasp_id, (t0.elapsed().as_secs_f64(), latency));
            }
            while let Some(o) = outcomes.receive()? {
                if o.header.stamp_ns < started_ns || o.object_id == 0 {
                    continue; // the history of an earlier run, or a grasp nobody planned
                }
                let now_s = t0.elapsed().as_secs_f64();
                let (at, latency) = sent.get(&o.grasp_id).copied().map_or((None, None), |(t, l)| (Some(t), l));
                grasps.push(GraspRecord {
                    grasp_id: o.grasp_id,
                    object_id: o.object_id,
                    attempt: o.attempt,
                    success: o.success == 1,
                    frame_to_command_ms: latency,
                    execution_s: at.map(|t| now_s - t),
                });
                outcome_times_s.push(now_s);
                last_progress = Instant::now();
                let done = Summary::of(&grasps, &outcome_times_s, max_attempts).objects;
                println!(
                    "  object {} attempt {}: {} ({} of {} objects done)",
                    o.object_id,
                    o.attempt,
                    if o.success == 1 { "success" } else { "failure" },
                    done,
                    if a.objects == 0 { "-".to_string() } else { a.objects.to_string() }
                );
            }
            if a.objects > 0 && Summary::of(&grasps, &outcome_times_s, max_attempts).objects >= a.objects as usize {
                break StopReason::Done;
            }
            if let Some(s) = arm.latest()? {
                let mode = ArmMode::from_code(s.mode);
                if mode != last_mode && mode == Some(ArmMode::Faulted) {
                    break StopReason::Failed("arm-control faulted (its log says why); the cell stopped with the arm at rest: check the cell, then start it again".into());
                }
                last_mode = mode;
            }
            if last_progress.elapsed() > Duration::from_secs(l.stall_timeout_s) {
                break StopReason::Failed(format!("no grasp outcome for {} s (launcher.stall_timeout_s): the cell is stuck; see the node logs in {}", l.stall_timeout_s, run_dir.display()));
            }
            // Supervision.
            let mut stop = None;
            for (i, c) in children.iter_mut().enumerate() {
                if pending_restart.iter().any(|(j, _)| *j == i) {
                    continue;
                }
                let Some(status) = c.child.try_wait()? else { continue };
                // The bridge stands in for the planner, and restarts like it.
                let policy = l.restart[if c.name == NodeName::Bridge { NodeName::GraspPlanner.as_str() } else { c.name.as_str() }];
                match policy {
                    Restart::Always if c.restarts < l.max_restarts => {
                        tracing::warn!("{} exited ({status}); restarting it in {} ms ({} of {} restarts)", c.name.as_str(), l.restart_delay_ms, c.restarts + 1, l.max_restarts);
                        println!("  {} exited ({status}): restarting", c.name.as_str());
                        pending_restart.push((i, Instant::now() + Duration::from_millis(l.restart_delay_ms)));
                    }
                    Restart::Always => {
                        stop = Some(format!("{} exited ({status}) after {} restarts (launcher.max_restarts); the end of its log:\n{}", c.name.as_str(), c.restarts, log_tail(&c.log, 15)));
                    }
                    Restart::StopCell => {
                        stop = Some(format!("{} exited ({status}) and its restart policy is stop-cell; the end of its log:\n{}", c.name.as_str(), log_tail(&c.log, 15)));
                    }
                }
            }
            if let Some(why) = stop {
                break StopReason::Failed(why);
            }
            let now = Instant::now();
            let due: Vec<usize> = pending_restart.iter().filter(|(_, t)| *t <= now).map(|(i, _)| *i).collect();
            pending_restart.retain(|(_, t)| *t > now);
            for i in due {
                let c = &mut children[i];
                let offset = std::fs::metadata(&c.log).map(|m| m.len() as usize).unwrap_or(0);
                c.child = spawn(c.name, &config_path, a.topics.as_deref(), &ns, &c.log, &node_args(c.name, recording.as_deref(), bridge.as_deref(), c.restarts + 1))?;
                c.restarts += 1;
                tracing::info!("restarted {} (pid {})", c.name.as_str(), c.child.id());
                if let Err(e) = wait_ready(c, offset, Duration::from_secs(l.ready_timeout_s), &bus) {
                    tracing::error!("{e:#}");
                }
                last_progress = Instant::now();
            }
        }
    };

    // The orderly stop.
    println!("stopping the cell ({})", match &reason {
        StopReason::Done => "the objects are done".to_string(),
        StopReason::Signal => "signal".to_string(),
        StopReason::Failed(_) => "error".to_string(),
    });
    let stop_timeout = Duration::from_secs(l.stop_timeout_s);
    // No new grasps: the planner (or the bridge that brings a remote planner's) goes first.
    if let Some(c) = children.iter_mut().find(|c| matches!(c.name, NodeName::GraspPlanner | NodeName::Bridge)) {
        stop_child(c, stop_timeout);
    }
    let arm_alive = children.iter_mut().any(|c| c.name == NodeName::ArmControl && matches!(c.child.try_wait(), Ok(None)));
    if arm_alive {
        bring_to_rest(&arm, &mut estop, Duration::from_secs(l.finish_grasp_timeout_s))?;
    }
    for c in children.iter_mut().rev() {
        stop_child(c, stop_timeout);
    }

    let summary = Summary::of(&grasps, &outcome_times_s, max_attempts);
    let recordings: Vec<PathBuf> = match (&recording, children.iter().find(|c| c.name == NodeName::Recorder)) {
        (Some(first), Some(c)) => (0..=c.restarts).map(|i| recording_path(first, i)).collect(),
        _ => Vec::new(),
    };
    let json = serde_json::json!({
        "run_id": run_id,
        "planner": config.grasp_planner.planner,
        "policy": config.grasp_planner.policy,
        "objects_requested": a.objects,
        "summary": summary,
        "grasps": grasps,
        "restarts": children.iter().map(|c| (c.name.as_str(), c.restarts)).collect::<BTreeMap<_, _>>(),
        "stop": format!("{reason:?}"),
        "recordings": recordings,
    });
    let summary_path = run_dir.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&json)?).with_context(|| format!("writing {}", summary_path.display()))?;
    println!("summary ({} planner, {}):", config.grasp_planner.planner, summary_path.display());
    for line in summary.lines() {
        println!("{line}");
    }
    for r in &recordings {
        println!("recording: {} (`condex record info {}`; open it in Foxglove)", r.display(), r.display());
    }
    match reason {
        StopReason::Failed(why) => bail!("the cell stopped: {why}"),
        StopReason::Done | StopReason::Signal => Ok(()),
    }
}

pub(crate) fn resting(s: &ArmState) -> bool {
    s.mode != ArmMode::Stopping.code() && s.phase == Phase::None.code() && s.dq.iter().all(|v| v.abs() < 1e-3)
}

/// Lets a grasp in progress finish (the arm back home at rest) for up to `finish`; then an
/// e-stop brakes it, and this waits for it to rest.
fn bring_to_rest(arm: &condex_bus::Subscriber<ArmState>, estop: &mut condex_bus::Publisher<EStop>, finish: Duration) -> Result<()> {
    let start = Instant::now();
    while start.elapsed() < finish {
        if arm.latest()?.is_some_and(|s| resting(&s)) {
            tracing::info!("the arm is at rest");
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    println!("the arm is still moving after {} s: e-stop", finish.as_secs());
    estop.send_with(|m| {
        m.engaged = 1;
        m.reason = condex_msgs::Name::new("cell up: stopping");
    })?;
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(5) {
        if arm.latest()?.is_some_and(|s| s.dq.iter().all(|v| v.abs() < 1e-3)) {
            tracing::info!("the arm is at rest (e-stopped)");
            return Ok(());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::error!("the arm did not come to rest within 5 s of the e-stop");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn g(grasp_id: u64, object_id: u64, attempt: u32, success: bool) -> GraspRecord {
        GraspRecord { grasp_id, object_id, attempt, success, frame_to_command_ms: Some(grasp_id as f64), execution_s: Some(5.0) }
    }

    #[test]
    fn the_summary_counts_objects_attempts_and_rates() {
        // Object 1: first try. Object 2: fail, success. Object 3: three failures. Object 4:
        // one failure, still going (not counted).
        let grasps = [g(1, 1, 1, true), g(2, 2, 1, false), g(3, 2, 2, true), g(4, 3, 1, false), g(5, 3, 2, false), g(6, 3, 3, false), g(7, 4, 1, false)];
        let times = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0];
        let s = Summary::of(&grasps, &times, 3);
        assert_eq!(s.objects, 3);
        assert_eq!(s.attempts, 6);
        assert!((s.first_attempt_success - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.success_within_3 - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(s.success_by_attempt, vec![(1.0 / 3.0, 3), (0.5, 2), (0.0, 1)]);
        assert!((s.mean_attempts - 2.0).abs() < 1e-12);
        assert_eq!(s.cycle_s_p50, 10.0);
        // From the outcome before an object's first grasp to its last outcome. Object 2:
        // 10 -> 30 (20 s), object 3: 30 -> 60 (30 s); object 1 has no outcome before it.
        assert!((s.object_time_s_mean - 25.0).abs() < 1e-12);
        assert_eq!(s.lines().iter().find(|l| l.starts_with("success within 3")).unwrap(), "success within 3 attempts: 0.67");
    }

    #[test]
    fn utc_stamps_are_dates() {
        let s = utc_stamp();
        assert_eq!(s.len(), 15, "{s}");
        assert!(s.starts_with("20"), "{s}");
    }
}
