//! `condex cell up`: the robot cell as one command, in four phases.
//!
//! 1. [`preflight`]: the config with the command-line overrides, the topics, and everything a
//!    node would refuse at start (the checkpoint, the calibrations, the bridge config) are
//!    checked before anything starts; the run's folder and its effective config are written.
//! 2. [`Cell::start`]: every node as a child process in `launcher.order`, each once the
//!    previous one said on the bus that it is ready (its first heartbeat). `sim-hw` runs only
//!    where the `[hardware]` section simulates a device.
//! 3. [`Cell::supervise`]: the restart policy of each node, the grasps counted from the bus,
//!    until the objects are done, Ctrl-C/SIGTERM, a fault, a stall, or a node the cell cannot
//!    run without exits.
//! 4. [`Cell::shutdown`]: the planner goes first (no new grasps), a grasp in progress may
//!    finish and the arm return home, else an e-stop brakes it to rest; then the other nodes
//!    stop in reverse start order; the summary is printed and written.
//!
//! Each run writes `<logs_dir>/<run-id>/`: one log per node, the effective `cell.toml`, and
//! `summary.json` with the figures the summary prints.

use crate::config::{CellConfig, Inference, LauncherConfig, Restart};
use crate::nodes::NodeName;
use crate::process::{NodeChild, Readiness, log_tail, spawn, stop_child};
use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Publisher, Subscriber, Topics};
use condex_model::Method;
use condex_msgs::{ArmMode, ArmState, EStop, GraspCommand, GraspOutcome, Phase};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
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
    #[arg(long, value_parser = parse_method)]
    pub planner: Option<Method>,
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
        let done: Vec<&Vec<&GraspRecord>> =
            by_object.values().filter(|a| a.iter().any(|g| g.success) || a.len() as u32 >= max_attempts).collect();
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
                let start =
                    grasps.iter().position(|g| g.grasp_id == *first).and_then(|i| i.checked_sub(1)).and_then(|i| outcome_times_s.get(i));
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
            object_time_s_mean: if object_times.is_empty() {
                f64::NAN
            } else {
                object_times.iter().sum::<f64>() / object_times.len() as f64
            },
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
        let fig = |name: &str, v: f64, decimals: usize, unit: &str| {
            if v.is_finite() { format!("{name}: {v:.decimals$} {unit}") } else { format!("{name}: -") }
        };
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

fn parse_method(s: &str) -> Result<Method, String> {
    s.parse()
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

/// What preflight settled: the run as it will go.
pub struct RunPlan {
    pub config: CellConfig,
    pub topics: Topics,
    /// `--topics`, passed on to the nodes.
    pub topics_path: Option<PathBuf>,
    pub run_id: String,
    pub run_dir: PathBuf,
    /// The effective config every node reads.
    pub config_path: PathBuf,
    pub recording: Option<PathBuf>,
    /// `--remote-planner`: the bridge config of the bridge that takes the planner's place.
    pub bridge: Option<PathBuf>,
    /// Objects to grasp; 0 = until Ctrl-C.
    pub objects: u32,
}

impl RunPlan {
    /// The nodes to start, in order: `launcher.order`, less the recorder when not recording
    /// and sim-hw when no device is simulated, with the bridge in the planner's place for a
    /// remote planner.
    pub fn nodes(&self) -> Vec<NodeName> {
        let hw = &self.config.hardware;
        self.config
            .launcher
            .order
            .iter()
            .filter(|&&n| match n {
                NodeName::Recorder => self.recording.is_some(),
                NodeName::SimHw => hw.needs_sim_hw(),
                _ => true,
            })
            .map(|&n| if n == NodeName::GraspPlanner && self.bridge.is_some() { NodeName::Bridge } else { n })
            .collect()
    }

    /// The node's command-line arguments beyond the common ones.
    fn node_args(&self, name: NodeName, restarts: u32) -> Vec<std::ffi::OsString> {
        match (name, &self.recording, &self.bridge) {
            (NodeName::Recorder, Some(first), _) => vec!["--record".into(), recording_path(first, restarts).into()],
            (NodeName::Bridge, _, Some(b)) => vec!["--bridge".into(), b.into()],
            _ => Vec::new(),
        }
    }

    fn spawn(&self, name: NodeName, log: &Path, restarts: u32) -> Result<std::process::Child> {
        spawn(name, &self.config_path, self.topics_path.as_deref(), &self.config.bus.namespace, log, &self.node_args(name, restarts))
    }
}

/// Phase 1: the config, the overrides and every file a node would refuse, checked before any
/// node runs; the run's folder and effective config written.
pub fn preflight(a: &CellUpArgs) -> Result<RunPlan> {
    let mut config = CellConfig::load(a.config.as_deref())?;
    if let Some(p) = a.planner {
        config.grasp_planner.planner = p;
    }
    if let Some(ns) = &a.namespace {
        config.bus.namespace = ns.clone();
    }
    if let Some(d) = &a.logs_dir {
        config.launcher.logs_dir = d.clone();
    }
    config.validate().context("the cell config with the command-line overrides")?;
    let topics = Topics::load(a.topics.as_deref())?;
    config.hardware.load_sim_config()?;
    let mut kernel = None;
    let bridge = match (&a.bridge, a.remote_planner) {
        (Some(path), true) => {
            let b = condex_bus::bridge::BridgeConfig::load(Some(path), &topics)?;
            if !b.into_cell.iter().any(|t| t.topic == topics.grasp_command) {
                bail!(
                    "--remote-planner: the bridge config {} does not take {:?} in (add it to `into_cell`, with [auth])",
                    path.display(),
                    topics.grasp_command
                );
            }
            // The planner runs elsewhere, but this cell's camera-ingest and its recording use the
            // calibrations: they are checked here as for a local planner.
            crate::nodes::grasp_planner::PlannerSetup::calibrations(&config)?;
            Some(path.clone())
        }
        (Some(_), false) => bail!("--bridge is for --remote-planner (a bridge for telemetry alone runs as `condex node bridge`)"),
        _ => {
            kernel = Some(crate::nodes::grasp_planner::PlannerSetup::load(&config)?.model.net.inference_kernel());
            None
        }
    };
    let run_id =
        a.run_id.clone().unwrap_or_else(|| format!("{}-{}", condex_record::time::utc_stamp(), config.grasp_planner.planner.name()));
    let run_dir = config.launcher.logs_dir.join(&run_id);
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating the run's log folder {}", run_dir.display()))?;
    // The effective config names the kernel "auto" resolved to on this machine (for this
    // checkpoint), so the recording replays with the scores it was made with, or says why
    // it cannot. A remote planner resolves it on its own machine.
    if config.grasp_planner.inference == Inference::Auto
        && let Some(kernel) = kernel
    {
        config.grasp_planner.inference = Inference::of(kernel);
    }
    let config_path = run_dir.join("cell.toml");
    std::fs::write(&config_path, toml::to_string(&config)?).with_context(|| format!("writing {}", config_path.display()))?;
    let recording = (!a.no_record).then(|| a.record.clone().unwrap_or_else(|| run_dir.join("cell.mcap")));
    if let Some(r) = recording.as_ref().filter(|r| r.exists()) {
        bail!("the recording {} exists: a recording is never overwritten; give another --record path or --run-id", r.display());
    }
    if let Some(r) = &recording
        && let Some(dir) = r.parent().filter(|d| !d.as_os_str().is_empty())
    {
        std::fs::create_dir_all(dir).with_context(|| format!("creating the recording's folder {}", dir.display()))?;
    }
    Ok(RunPlan { config, topics, topics_path: a.topics.clone(), run_id, run_dir, config_path, recording, bridge, objects: a.objects })
}

#[derive(Debug, PartialEq)]
pub enum StopReason {
    Done,
    Signal,
    Failed(String),
}

/// The running cell: its nodes and what the launcher reads from the bus.
pub struct Cell {
    bus: Bus,
    readiness: Readiness,
    outcomes: Subscriber<GraspOutcome>,
    commands: Subscriber<GraspCommand>,
    arm: Subscriber<ArmState>,
    estop: Publisher<EStop>,
    started_ns: u64,
    t0: Instant,
    children: Vec<NodeChild>,
    grasps: Vec<GraspRecord>,
    outcome_times_s: Vec<f64>,
    /// Each grasp command seen, in order, and whether its outcome came (a restarted planner
    /// may use a grasp id again, so they are not keyed by it).
    commanded: Vec<(Commanded, bool)>,
    /// The newest grasp command (a newer one replaces the motion of an older).
    last_command: Option<LastCommand>,
    /// `launcher.faults`: the faults it injects once the cell runs.
    faults: Option<crate::faults::FaultInjector>,
    /// The nodes' memory and descriptors, every [`RESOURCE_SAMPLE`].
    resources: crate::resources::Sampler,
    /// The machine's iceoryx2 entries before the nodes started.
    ipc_entries_before: u64,
}

/// How long a fault's effects last after it ends (a killed node's restart and readiness), s.
const FAULT_AFTERMATH_S: f64 = 5.0;

/// A fault of arm-control this soon after an injected fault (s) is the injected fault's doing.
const SOAK_RESET_WINDOW_S: f64 = 15.0;

/// How often the launcher samples its nodes' memory and descriptors.
const RESOURCE_SAMPLE: Duration = Duration::from_secs(5);

/// A grasp command the launcher saw.
#[derive(Clone, Copy, Debug)]
struct Commanded {
    grasp_id: u64,
    object_id: u64,
    attempt: u32,
    /// Seconds since the start.
    at_s: f64,
    frame_to_command_ms: Option<f64>,
}

/// A grasp that was commanded and has no outcome: its motion was stopped (a fault, an
/// e-stop), or the cell stopped first. The planner plans the same attempt again.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Abandoned {
    pub grasp_id: u64,
    pub object_id: u64,
    pub attempt: u32,
    /// Seconds since the start.
    pub commanded_at_s: f64,
    pub reason: String,
}

/// The newest grasp command, as far as the launcher can tell how it went.
#[derive(Clone, Copy, Debug)]
struct LastCommand {
    grasp_id: u64,
    at: Instant,
    /// Arm-control has reported a motion of this grasp.
    taken_up: bool,
    /// Its outcome came.
    done: bool,
}

impl LastCommand {
    /// Still to finish: its outcome has not come, and either the arm took it up or it is
    /// too new to tell (a refused command is never taken up: 3 s is well past the
    /// trajectory's planning time).
    fn pending(&self) -> bool {
        !self.done && (self.taken_up || self.at.elapsed() < Duration::from_secs(3))
    }
}

impl Cell {
    /// Phase 2: the nodes in order, each once the previous is ready. A node that fails to
    /// get ready is returned as the error beside the cell, whose started nodes the shutdown
    /// stops.
    pub fn start(plan: &RunPlan) -> Result<(Self, Option<anyhow::Error>)> {
        let topics = &plan.topics;
        let ns = &plan.config.bus.namespace;
        let bus = Bus::open("cell-up", ns)?;
        bus.reap_dead_peers();
        // One cell a namespace: a second one's nodes would command the same arm.
        let cell_nodes: Vec<String> = bus
            .live_peers()
            .into_iter()
            .filter(|p| {
                let name = p.rsplit('/').next().unwrap_or_default();
                name == "cell-up" || NodeName::CELL.iter().any(|n| n.as_str() == name)
            })
            .collect();
        if !cell_nodes.is_empty() {
            bail!(
                "a cell is already running in namespace {ns:?} ({}): stop it first, or start this one in another namespace (`--namespace NAME`, or `[bus] namespace`)",
                cell_nodes.join(", ")
            );
        }
        let mut cell = Cell {
            readiness: Readiness::open(&bus, topics)?,
            outcomes: bus.subscriber::<GraspOutcome>(&topics.grasp_outcome)?,
            commands: bus.subscriber::<GraspCommand>(&topics.grasp_command)?,
            arm: bus.subscriber::<ArmState>(&topics.arm_state)?,
            estop: bus.publisher::<EStop>(&topics.estop, "")?,
            bus,
            started_ns: condex_msgs::now_ns(),
            t0: Instant::now(),
            children: Vec::new(),
            grasps: Vec::new(),
            outcome_times_s: Vec::new(),
            commanded: Vec::new(),
            last_command: None,
            faults: None,
            resources: crate::resources::Sampler::new(&plan.run_dir.join("resources.csv")),
            ipc_entries_before: crate::resources::ipc_entries(),
        };
        let ready_timeout = Duration::from_secs(plan.config.launcher.ready_timeout_s);
        for name in plan.nodes() {
            let log = plan.run_dir.join(format!("{}.log", name.as_str()));
            let child = plan.spawn(name, &log, 0)?;
            tracing::info!("started {} (pid {})", name.as_str(), child.id());
            cell.children.push(NodeChild { name, child, log, restarts: 0 });
            let c = cell.children.last_mut().expect("just pushed");
            match cell.readiness.wait(c, ready_timeout, &cell.bus) {
                Ok(true) => {}
                Ok(false) => return Ok((cell, Some(anyhow::anyhow!("stopped by a signal while starting node {}", name.as_str())))),
                Err(e) => return Ok((cell, Some(e))),
            }
            println!("  {} ready", name.as_str());
        }
        Ok((cell, None))
    }

    fn done_objects(&self, max_attempts: u32) -> usize {
        Summary::of(&self.grasps, &self.outcome_times_s, max_attempts).objects
    }

    /// Takes the grasp commands and outcomes off the bus: each outcome of this run becomes a
    /// [`GraspRecord`] and a progress line. True if an outcome came.
    fn take_grasps(&mut self, plan: &RunPlan) -> Result<bool> {
        while let Some(c) = self.commands.receive()? {
            let latency = (c.frame_stamp_ns > 0).then(|| c.header.stamp_ns.saturating_sub(c.frame_stamp_ns) as f64 * 1e-6);
            let at_s = self.t0.elapsed().as_secs_f64();
            self.commanded.push((
                Commanded { grasp_id: c.grasp_id, object_id: c.object_id, attempt: c.attempt, at_s, frame_to_command_ms: latency },
                false,
            ));
            self.last_command = Some(LastCommand { grasp_id: c.grasp_id, at: Instant::now(), taken_up: false, done: false });
        }
        let mut progress = false;
        while let Some(o) = self.outcomes.receive()? {
            if let Some(l) = self.last_command.as_mut().filter(|l| l.grasp_id == o.grasp_id) {
                l.done = true;
            }
            if o.header.stamp_ns < self.started_ns || o.object_id == 0 {
                continue; // the history of an earlier run, or a grasp nobody planned
            }
            let now_s = self.t0.elapsed().as_secs_f64();
            // The newest command of this id without an outcome.
            let command = self.commanded.iter_mut().rev().find(|(c, done)| c.grasp_id == o.grasp_id && !done);
            let (at, latency) = command.map_or((None, None), |(c, done)| {
                *done = true;
                (Some(c.at_s), c.frame_to_command_ms)
            });
            self.grasps.push(GraspRecord {
                grasp_id: o.grasp_id,
                object_id: o.object_id,
                attempt: o.attempt,
                success: o.success == 1,
                frame_to_command_ms: latency,
                execution_s: at.map(|t| now_s - t),
            });
            self.outcome_times_s.push(now_s);
            progress = true;
            let max_attempts = plan.config.grasp_planner.max_attempts;
            println!(
                "  object {} attempt {}: {} ({} of {} objects done)",
                o.object_id,
                o.attempt,
                if o.success == 1 { "success" } else { "failure" },
                self.done_objects(max_attempts),
                if plan.objects == 0 { "-".to_string() } else { plan.objects.to_string() }
            );
        }
        Ok(progress)
    }

    /// Phase 3: until the objects are done, a signal, or something the launcher cannot fix.
    pub fn supervise(&mut self, plan: &RunPlan) -> Result<StopReason> {
        let l = &plan.config.launcher;
        let max_attempts = plan.config.grasp_planner.max_attempts;
        let mut last_progress = Instant::now();
        let mut pending_restart: Vec<(usize, Instant)> = Vec::new();
        let mut last_mode = None;
        let mut last_reap = Instant::now();
        let mut last_sample: Option<Instant> = None;
        println!("cell running (Ctrl-C stops it with the arm at rest)");
        if let Some(f) = &l.faults {
            println!(
                "injecting faults (launcher.faults, seed {}): {} every {}-{} s into {}",
                f.seed,
                f.kinds.iter().map(|k| k.name().to_lowercase()).collect::<Vec<_>>().join(" or "),
                f.interval_s[0],
                f.interval_s[1],
                f.nodes.iter().map(|n| n.as_str()).collect::<Vec<_>>().join(", ")
            );
            self.faults = Some(crate::faults::FaultInjector::new(f, &l.restart, &self.bus, &plan.topics, self.t0)?);
        }
        loop {
            std::thread::sleep(Duration::from_millis(20));
            if self.bus.termination_requested() {
                return Ok(StopReason::Signal);
            }
            if last_reap.elapsed() > Duration::from_secs(1) {
                self.bus.reap_dead_peers();
                self.readiness.update()?;
                last_reap = Instant::now();
            }
            if self.take_grasps(plan)? {
                last_progress = Instant::now();
            }
            if plan.objects > 0 && self.done_objects(max_attempts) >= plan.objects as usize {
                return Ok(StopReason::Done);
            }
            if let Some(s) = self.arm.latest()? {
                let mode = ArmMode::from_code(s.mode);
                if mode != last_mode && mode == Some(ArmMode::Faulted) {
                    // A soak on the simulated arm stands in for the operator: a fault that follows
                    // one it injected (a motion lost with an object in the hand) is reset.
                    let injected = (plan.config.hardware.arm == crate::config::ArmBackend::Sim)
                        .then(|| self.faults.as_ref().and_then(|f| f.within(self.t0.elapsed().as_secs_f64(), SOAK_RESET_WINDOW_S)))
                        .flatten();
                    match injected {
                        Some(number) => {
                            println!("  arm-control faulted after fault {number}: the soak resets it (the e-stop topic released)");
                            tracing::warn!(
                                fault = number,
                                "arm-control faulted after an injected fault: releasing the e-stop topic to reset it"
                            );
                            self.estop.send_with(|m| {
                                m.engaged = 0;
                                m.reason = condex_msgs::Name::new("cell up: soak reset");
                            })?;
                            if let Some(f) = &mut self.faults {
                                f.soak_resets += 1;
                            }
                        }
                        None => {
                            return Ok(StopReason::Failed(
                                "arm-control faulted (its log says why); the cell stopped with the arm at rest: check the cell, then start it again".into(),
                            ));
                        }
                    }
                }
                last_mode = mode;
            }
            if last_progress.elapsed() > Duration::from_secs(l.stall_timeout_s) {
                return Ok(StopReason::Failed(format!(
                    "no grasp outcome for {} s (launcher.stall_timeout_s): the cell is stuck; see the node logs in {}",
                    l.stall_timeout_s,
                    plan.run_dir.display()
                )));
            }
            if let Some(why) = self.exited(l, &mut pending_restart)? {
                return Ok(StopReason::Failed(why));
            }
            if let Some(f) = &mut self.faults {
                let restarting: Vec<usize> = pending_restart.iter().map(|(i, _)| *i).collect();
                f.step(&mut self.children, &restarting)?;
            }
            if last_sample.is_none_or(|t| t.elapsed() >= RESOURCE_SAMPLE) {
                self.resources.sample(self.t0.elapsed().as_secs_f64(), &self.children);
                last_sample = Some(Instant::now());
            }
            let now = Instant::now();
            let due: Vec<usize> = pending_restart.iter().filter(|(_, t)| *t <= now).map(|(i, _)| *i).collect();
            pending_restart.retain(|(_, t)| *t > now);
            for i in due {
                if !self.restart(plan, i)? {
                    return Ok(StopReason::Signal);
                }
                last_progress = Instant::now();
            }
        }
    }

    /// Applies each exited node's restart policy: schedules restarts, or says why the cell
    /// must stop.
    fn exited(&mut self, l: &LauncherConfig, pending_restart: &mut Vec<(usize, Instant)>) -> Result<Option<String>> {
        for (i, c) in self.children.iter_mut().enumerate() {
            if pending_restart.iter().any(|(j, _)| *j == i) {
                continue;
            }
            let Some(status) = c.child.try_wait()? else { continue };
            // The bridge stands in for the planner, and restarts like it.
            let policy = l.restart[&if c.name == NodeName::Bridge { NodeName::GraspPlanner } else { c.name }];
            match policy {
                Restart::Always if c.restarts < l.max_restarts => {
                    tracing::warn!(
                        "{} exited ({status}); restarting it in {} ms ({} of {} restarts)",
                        c.name.as_str(),
                        l.restart_delay_ms,
                        c.restarts + 1,
                        l.max_restarts
                    );
                    println!("  {} exited ({status}): restarting", c.name.as_str());
                    pending_restart.push((i, Instant::now() + Duration::from_millis(l.restart_delay_ms)));
                }
                Restart::Always => {
                    return Ok(Some(format!(
                        "{} exited ({status}) after {} restarts (launcher.max_restarts); the end of its log:\n{}",
                        c.name.as_str(),
                        c.restarts,
                        log_tail(&c.log, 15)
                    )));
                }
                Restart::StopCell => {
                    return Ok(Some(format!(
                        "{} exited ({status}) and its restart policy is stop-cell; the end of its log:\n{}",
                        c.name.as_str(),
                        log_tail(&c.log, 15)
                    )));
                }
            }
        }
        Ok(None)
    }

    /// Starts node `i` again and waits for it; false when a signal came meanwhile.
    fn restart(&mut self, plan: &RunPlan, i: usize) -> Result<bool> {
        let c = &mut self.children[i];
        c.child = plan.spawn(c.name, &c.log, c.restarts + 1)?;
        c.restarts += 1;
        tracing::info!("restarted {} (pid {})", c.name.as_str(), c.child.id());
        match self.readiness.wait(c, Duration::from_secs(plan.config.launcher.ready_timeout_s), &self.bus) {
            Ok(ready) => Ok(ready),
            Err(e) => {
                // Its exit is seen (and its restart policy applied) on the next round.
                tracing::error!("{e:#}");
                Ok(true)
            }
        }
    }

    /// Phase 4: the orderly stop, then the summary (printed, and in `summary.json`).
    pub fn shutdown(mut self, plan: &RunPlan, reason: StopReason, plot: ResourcePlot) -> Result<()> {
        let l = &plan.config.launcher;
        println!(
            "stopping the cell ({})",
            match &reason {
                StopReason::Done => "the objects are done",
                StopReason::Signal => "signal",
                StopReason::Failed(_) => "error",
            }
        );
        let stop_timeout = Duration::from_secs(l.stop_timeout_s);
        // A stalled node is continued first: it could neither finish nor stop.
        if let Some(f) = &mut self.faults
            && let Err(e) = f.resume(&mut self.children)
        {
            tracing::warn!("ending the injected fault: {e:#}");
        }
        // No new grasps: the planner (or the bridge that brings a remote planner's) goes first.
        if let Some(c) = self.children.iter_mut().find(|c| matches!(c.name, NodeName::GraspPlanner | NodeName::Bridge)) {
            stop_child(c, stop_timeout);
        }
        let arm_alive = self.children.iter_mut().any(|c| c.name == NodeName::ArmControl && matches!(c.child.try_wait(), Ok(None)));
        if arm_alive {
            self.bring_to_rest(plan, Duration::from_secs(l.finish_grasp_timeout_s))?;
        }
        for c in self.children.iter_mut().rev() {
            stop_child(c, stop_timeout);
        }

        let max_attempts = plan.config.grasp_planner.max_attempts;
        let summary = Summary::of(&self.grasps, &self.outcome_times_s, max_attempts);
        let abandoned = self.abandoned();
        let resources = self.resources.per_node();
        let ipc_entries_after = crate::resources::ipc_entries();
        let recordings: Vec<PathBuf> = match (&plan.recording, self.children.iter().find(|c| c.name == NodeName::Recorder)) {
            (Some(first), Some(c)) => (0..=c.restarts).map(|i| recording_path(first, i)).collect(),
            _ => Vec::new(),
        };
        let planner = plan.config.grasp_planner.planner.name();
        let json = serde_json::json!({
            "run_id": plan.run_id,
            "planner": planner,
            "policy": plan.config.grasp_planner.policy,
            "context_rule": plan.config.grasp_planner.context_rule,
            "objects_requested": plan.objects,
            "summary": summary,
            "grasps": self.grasps,
            "restarts": self.children.iter().map(|c| (c.name.as_str(), c.restarts)).collect::<BTreeMap<_, _>>(),
            "stop": format!("{reason:?}"),
            "recordings": recordings,
            "faults": self.faults.as_ref().map(|f| f.injected.clone()).unwrap_or_default(),
            "soak_resets": self.faults.as_ref().map_or(0, |f| f.soak_resets),
            "abandoned": abandoned,
            "resources": resources,
            "ipc_entries": {
                "before_start": self.ipc_entries_before,
                "max_while_running": self.resources.ipc_entries.iter().map(|e| e.1).max().unwrap_or(0),
                "after_stop": ipc_entries_after,
            },
        });
        let summary_path = plan.run_dir.join("summary.json");
        std::fs::write(&summary_path, serde_json::to_string_pretty(&json)?)
            .with_context(|| format!("writing {}", summary_path.display()))?;
        println!(
            "summary ({planner} planner, context rule {}, {}):",
            plan.config.grasp_planner.context_rule.name(),
            summary_path.display()
        );
        for line in summary.lines() {
            println!("{line}");
        }
        println!("grasps abandoned (commanded, no outcome): {}", abandoned.len());
        for (node, r) in &resources {
            println!(
                "{node}: {:.1} -> {:.1} MiB resident ({:+.2} MiB/h), {} -> {} descriptors ({:+.1}/h)",
                r.rss_kib_first as f64 / 1024.0,
                r.rss_kib_last as f64 / 1024.0,
                r.rss_kib_per_hour / 1024.0,
                r.fds_first,
                r.fds_last,
                r.fds_per_hour
            );
        }
        println!("iceoryx2 entries on this machine: {} before the start, {ipc_entries_after} after the stop", self.ipc_entries_before);
        plot(&plan.run_dir, &self.resources.series());
        if let Some(f) = &self.faults {
            println!("faults injected: {} (arm-control reset after them: {})", f.injected.len(), f.soak_resets);
        }
        for r in &recordings {
            println!("recording: {} (`condex record info {}`; open it in Foxglove)", r.display(), r.display());
        }
        match reason {
            StopReason::Failed(why) => bail!("the cell stopped: {why}"),
            StopReason::Done | StopReason::Signal => Ok(()),
        }
    }
}

impl Cell {
    /// The grasps of this run that were commanded and have no outcome, each with what stopped
    /// it as far as the launcher knows: the faults injected while it was the newest grasp, or
    /// shortly before it (a node killed just before a command is still restarting when it
    /// comes).
    fn abandoned(&self) -> Vec<Abandoned> {
        let times: Vec<f64> = self.commanded.iter().map(|(c, _)| c.at_s).collect();
        self.commanded
            .iter()
            .enumerate()
            .filter(|(_, (c, done))| !done && c.object_id != 0)
            .map(|(i, (c, _))| {
                let until = times.get(i + 1).copied().unwrap_or(f64::INFINITY);
                let faults: Vec<String> = self
                    .faults
                    .iter()
                    .flat_map(|f| &f.injected)
                    .filter(|f| f.at_s + f.stall_ms as f64 * 1e-3 + FAULT_AFTERMATH_S >= c.at_s && f.at_s < until)
                    .map(|f| {
                        let when = f.at_s - c.at_s;
                        let when = if when >= 0.0 {
                            format!("{when:.1} s after the command")
                        } else {
                            format!("{:.1} s before the command", -when)
                        };
                        format!("fault {} ({} of {}, {when})", f.number, f.kind.name().to_lowercase(), f.node)
                    })
                    .collect();
                let reason = match (faults.is_empty(), until.is_finite()) {
                    (false, _) => format!("after {}", faults.join(", ")),
                    (true, true) => "no outcome, and no fault injected: the planner planned again (see its log)".into(),
                    (true, false) => "the cell stopped before its outcome".into(),
                };
                Abandoned { grasp_id: c.grasp_id, object_id: c.object_id, attempt: c.attempt, commanded_at_s: c.at_s, reason }
            })
            .collect()
    }
}

/// A run's node resources, for the caller to plot: the run's folder, and each process's
/// samples (node, [(t_s, rss_kib, fds)]).
pub type ResourcePlot<'a> = &'a dyn Fn(&Path, &[(String, Vec<crate::resources::Sample>)]);

/// `condex cell up`: preflight, start, supervise, shutdown; `plot` draws the node resources
/// into the run's folder (the launcher draws nothing itself).
pub fn up(a: &CellUpArgs, plot: ResourcePlot) -> Result<()> {
    let plan = preflight(a)?;
    println!(
        "condex cell up: run {}, {} planner, {} objects, logs in {}",
        plan.run_id,
        plan.config.grasp_planner.planner.name(),
        if a.objects == 0 { "unlimited".to_string() } else { a.objects.to_string() },
        plan.run_dir.display()
    );
    let (mut cell, failed_start) = Cell::start(&plan)?;
    let reason = match failed_start {
        Some(e) => StopReason::Failed(format!("{e:#}")),
        None => cell.supervise(&plan).unwrap_or_else(|e| StopReason::Failed(format!("{e:#}"))),
    };
    cell.shutdown(&plan, reason, plot)
}

/// The arm at rest for the launcher: not braking, no motion phase, every joint still.
pub fn resting(s: &ArmState) -> bool {
    s.mode != ArmMode::Stopping.code() && s.phase == Phase::None.code() && s.joints_still()
}

impl Cell {
    /// Lets the grasp in progress finish for up to `finish`: the last command the stopped
    /// planner sent has its outcome (or was refused), and the arm rests for 200 ms on end (a
    /// command sent just before the planner stopped may not have moved the arm yet). Then an
    /// e-stop brakes it, and this waits for it to rest.
    fn bring_to_rest(&mut self, plan: &RunPlan, finish: Duration) -> Result<()> {
        let start = Instant::now();
        let mut rest_since: Option<Instant> = None;
        while start.elapsed() < finish {
            self.take_grasps(plan)?;
            let state = self.arm.latest()?;
            if let (Some(l), Some(s)) = (self.last_command.as_mut(), state.as_deref()) {
                l.taken_up |= s.grasp_id == l.grasp_id && s.phase != Phase::None.code();
            }
            let at_rest = state.is_some_and(|s| resting(&s));
            if !at_rest || self.last_command.is_some_and(|l| l.pending()) {
                rest_since = None;
            } else if rest_since.get_or_insert_with(Instant::now).elapsed() >= Duration::from_millis(200) {
                tracing::info!("the arm is at rest");
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        println!("the grasp in progress did not finish within {} s: e-stop", finish.as_secs());
        self.estop.send_with(|m| {
            m.engaged = 1;
            m.reason = condex_msgs::Name::new("cell up: stopping");
        })?;
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(5) {
            if self.arm.latest()?.is_some_and(|s| s.joints_still()) {
                tracing::info!("the arm is at rest (e-stopped)");
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        tracing::error!("the arm did not come to rest within 5 s of the e-stop");
        Ok(())
    }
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
        let grasps = [
            g(1, 1, 1, true),
            g(2, 2, 1, false),
            g(3, 2, 2, true),
            g(4, 3, 1, false),
            g(5, 3, 2, false),
            g(6, 3, 3, false),
            g(7, 4, 1, false),
        ];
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
}
