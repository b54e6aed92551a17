//! `condex`: the one binary of the stack, argument parsing and dispatch. Every user command
//! (object generation, data collection, dataset statistics, training, evaluations,
//! benchmarks, the demo, calibration, recordings, the cell, replay and the hardware checks) is a
//! subcommand, and
//! each node of the robot cell runs as `condex node <name>`. The work is done by the
//! libraries: `condex-cell` (the cell, its nodes, replay), `condex-eval`, `condex-bench`,
//! `condex-sim`, `condex-dataset`, `condex-model`, `condex-record`.

mod calibrate;
mod collect;
mod demo;
mod hw;
mod record;
mod stats;
mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};
use condex_bench as bench;
use condex_cell::{launcher, nodes, replay};
use condex_eval as eval;
use condex_sim::{DatasetKind, SimConfig};
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(name = "condex", version, about = "ConDex: meta-learned regrasping, from simulation to a robot cell")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Object datasets (Letters URDF, Bottles MJCF).
    Objects {
        #[command(subcommand)]
        command: ObjectsCommand,
    },
    /// Collect physics-simulated grasp trials on an object set (resumable).
    Collect(collect::CollectArgs),
    /// Inspect a collected dataset.
    Dataset {
        #[command(subcommand)]
        command: DatasetCommand,
    },
    /// Train ConDex, DexNet or IGML on a collected dataset.
    Train(train::TrainArgs),
    /// The paper's evaluation: error rate vs number of context trials; `eval grasp`: grasp accuracy in simulation (JSON + PNG).
    Eval(eval::EvalArgs),
    /// Benchmarks (one figure a line: name, value, unit; JSON beside).
    Bench {
        #[command(subcommand)]
        command: BenchCommand,
    },
    /// The data pipeline end to end on embedded defaults: generate Letters objects, collect
    /// trials, print the statistics and plot them.
    Demo(demo::DemoArgs),
    /// Calibration of the cell (hand-eye).
    Calibrate {
        #[command(subcommand)]
        command: CalibrateCommand,
    },
    /// The robot cell: `condex cell up` starts, supervises and stops every node.
    Cell {
        #[command(subcommand)]
        command: CellCommand,
    },
    /// MCAP recordings of the cell (`condex cell up` writes one per run).
    Record {
        #[command(subcommand)]
        command: RecordCommand,
    },
    /// Hardware-in-the-loop replay: a recording in place of the camera and arm, the real
    /// ingest, planner and trajectory nodes on it; `--check` compares every grasp command.
    Replay(replay::ReplayArgs),
    /// Run one node of the robot cell as this process.
    Node(nodes::NodeArgs),
    /// The cell's real hardware: self-tests and operator actions.
    Hw {
        #[command(subcommand)]
        command: HwCommand,
    },
}

#[derive(Subcommand)]
enum HwCommand {
    /// Connect and report; with `--yes`, move a little and measure.
    Check {
        #[command(subcommand)]
        device: hw::CheckCommand,
    },
    /// Clear a device's fault after its cause is fixed.
    Reset {
        #[command(subcommand)]
        device: hw::ResetCommand,
    },
}

#[derive(Subcommand)]
enum ObjectsCommand {
    /// Generate a dataset's objects with their per-part physics.
    Generate(GenerateArgs),
}

#[derive(clap::Args)]
struct GenerateArgs {
    /// letters (URDF) or bottles (MJCF).
    #[arg(long)]
    dataset: DatasetKind,
    /// Uniform density and one friction per object (for the "DexNet pretrained" baseline).
    #[arg(long)]
    homogeneous: bool,
    /// Instances per category (default from the config: 210 Letters, 84 Bottles).
    #[arg(long)]
    instances_per_category: Option<u32>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long)]
    out: PathBuf,
    /// Simulation config (default: the embedded config/sim.toml).
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Positive rates per category and overall, the physics sensitivity, and the plot.
    Stats(stats::StatsArgs),
}

#[derive(Subcommand)]
enum CellCommand {
    /// Start the cell (the simulated one on the embedded defaults), grasp `--objects` objects
    /// with regrasping, stop with the arm at rest and print the summary.
    Up(launcher::CellUpArgs),
    /// Tell a running cell's planner that a new object is on the table: its grasps start a
    /// new context (grasp_planner.context_rule).
    NewObject(condex_cell::operator::NewObjectArgs),
}

#[derive(Subcommand)]
enum RecordCommand {
    /// Topics, message counts, time span, size, and what the recorder dropped.
    Info(record::InfoArgs),
    /// Copy every readable message of a damaged recording (a killed recorder's: up to its
    /// last complete chunk) into a complete file.
    Recover(record::RecoverArgs),
    /// Verify the safety limits from a recording alone: commanded and measured joints within
    /// the robot model's position, velocity and acceleration limits, no motion without a
    /// command, every e-stop honored within one cycle. Fails on any violation.
    Check(condex_cell::check::CheckArgs),
}

#[derive(Subcommand)]
enum CalibrateCommand {
    /// Solve AX = XB (Park-Martin) from robot/target pose pairs, or from sphere centers
    /// (`--points`); writes the hand-eye TOML.
    HandEye(calibrate::HandEyeArgs),
    /// Drive the arm through poses with a sphere in the camera's view, find it in each depth
    /// frame, and solve base_from_camera; writes the hand-eye TOML and the points.
    Capture(calibrate::CaptureArgs),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Grasp trials per second per core, rendering and sampling times.
    Sim(bench::sim::BenchSimArgs),
    /// Process-to-process latency: iceoryx2 vs zenoh vs a Unix socket, 1 KB to 4 MB.
    Ipc(bench::ipc::BenchIpcArgs),
    /// 1 kHz loop lateness under load, and ruckig's update time.
    Control(bench::control::BenchControlArgs),
    /// The GQ-CNN in candle: inference and training throughput, the planner's scoring call.
    Model(bench::model::BenchModelArgs),
    /// The cell's frame -> grasp command latency (ingest, segmentation, sampling, scoring)
    /// per policy.
    Cell(bench::cell::BenchCellArgs),
    /// Depth frames through the zenoh bridge to a loopback peer: latency p50/p99.
    Bridge(bench::bridge::BenchBridgeArgs),
    /// A flood of commands into the bridge: the 1 kHz loop's lateness and the planner's
    /// latency beside it, and what came into the cell.
    Flood(bench::flood::BenchFloodArgs),
    /// The recorder under a cell's traffic: MB/s written, compression, CPU share, drops.
    Record(bench::record::BenchRecordArgs),
    /// A Franka (or franka-sim) at the robot's pace for a minute with the planner scoring
    /// beside it: command success rate, missed ticks, state-to-command time, tracking error.
    Franka(bench::franka::BenchFrankaArgs),
}

/// Keeps the network's large tensors (several MB per layer at a planner's batch) in the heap:
/// by default glibc maps each one fresh and returns it on free, and zeroing the new pages took
/// a third of the grasp planner's scoring time. 32 MB is glibc's largest mmap threshold.
fn keep_large_allocations() {
    // SAFETY: mallopt only tunes the allocator; called before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
    }
}

/// `cell up`'s node resources as `resources.png` in the run's folder (a failure is said, the
/// run stands).
fn plot_resources(run_dir: &std::path::Path, series: &[(String, condex_eval::plot::ResourceSamples)]) {
    let png = run_dir.join("resources.png");
    match condex_eval::plot::node_resources("node resources over the run", series, &png) {
        Ok(()) => println!("node resources: {} (every sample: {})", png.display(), run_dir.join("resources.csv").display()),
        Err(e) => eprintln!("warning: {e:#}"),
    }
}

/// The log on stderr, filtered by `RUST_LOG` (default [`DEFAULT_LOG_FILTER`]), and beside it the
/// access control's refusals said with the peer's identity, whatever the filter hides of zenoh.
///
/// [`DEFAULT_LOG_FILTER`]: condex_cell::process::DEFAULT_LOG_FILTER
fn init_log() {
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| condex_cell::process::DEFAULT_LOG_FILTER.into());
    let most = filter.max_level_hint();
    let log = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_thread_names(true)
        .with_filter(filter);
    let refusals = condex_link::refusals::AccessRefusals::new().with_filter(condex_link::refusals::AccessRefusals::filter());
    tracing_subscriber::registry().with(log).with(refusals).init();
    // The refusals' filter raises the most verbose level to trace, which `init` passes on to
    // the `log` records of the dependencies: those stay at the log filter's level.
    if let Some(most) = most {
        use tracing::Level;
        log::set_max_level(match most.into_level() {
            None => log::LevelFilter::Off,
            Some(l) if l == Level::ERROR => log::LevelFilter::Error,
            Some(l) if l == Level::WARN => log::LevelFilter::Warn,
            Some(l) if l == Level::INFO => log::LevelFilter::Info,
            Some(l) if l == Level::DEBUG => log::LevelFilter::Debug,
            Some(_) => log::LevelFilter::Trace,
        });
    }
}

fn main() {
    keep_large_allocations();
    init_log();
    // iceoryx2 prints its own warnings to stderr; ours go through tracing.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Objects { command: ObjectsCommand::Generate(a) } => generate(&a).map(|_| ()),
        Command::Collect(a) => collect::run(&a),
        Command::Dataset { command: DatasetCommand::Stats(a) } => stats::run(&a).map(|_| ()),
        Command::Bench { command: BenchCommand::Sim(a) } => bench::sim::run(&a),
        Command::Bench { command: BenchCommand::Ipc(a) } => bench::ipc::run(&a),
        Command::Bench { command: BenchCommand::Control(a) } => bench::control::run(&a),
        Command::Bench { command: BenchCommand::Model(a) } => bench::model::run(&a),
        Command::Bench { command: BenchCommand::Cell(a) } => bench::cell::run(&a),
        Command::Bench { command: BenchCommand::Record(a) } => bench::record::run(&a),
        Command::Bench { command: BenchCommand::Bridge(a) } => bench::bridge::run(&a),
        Command::Bench { command: BenchCommand::Flood(a) } => bench::flood::run(&a),
        Command::Bench { command: BenchCommand::Franka(a) } => bench::franka::run(&a),
        Command::Demo(a) => demo::run(&a),
        Command::Train(a) => train::run(&a),
        Command::Eval(a) => eval::run(&a),
        Command::Node(a) => nodes::run(&a),
        Command::Cell { command: CellCommand::Up(a) } => launcher::up(&a, &plot_resources),
        Command::Cell { command: CellCommand::NewObject(a) } => condex_cell::operator::new_object(&a),
        Command::Calibrate { command: CalibrateCommand::HandEye(a) } => calibrate::hand_eye(&a),
        Command::Calibrate { command: CalibrateCommand::Capture(a) } => calibrate::capture(&a),
        Command::Record { command: RecordCommand::Info(a) } => record::info(&a),
        Command::Replay(a) => replay::run(&a),
        Command::Record { command: RecordCommand::Recover(a) } => record::recover(&a),
        Command::Record { command: RecordCommand::Check(a) } => condex_cell::check::check(&a),
        Command::Hw { command: HwCommand::Check { device: hw::CheckCommand::Franka(a) } } => hw::check_franka(&a),
        Command::Hw { command: HwCommand::Check { device: hw::CheckCommand::Robotiq(a) } } => hw::check_robotiq(&a),
        Command::Hw { command: HwCommand::Check { device: hw::CheckCommand::Realsense(a) } } => hw::check_realsense(&a),
        Command::Hw { command: HwCommand::Reset { device: hw::ResetCommand::Franka(a) } } => hw::reset_franka(&a),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

fn generate(a: &GenerateArgs) -> Result<condex_sim::objects::ObjectsManifest> {
    let config = SimConfig::load(a.config.as_deref())?;
    if a.instances_per_category == Some(0) {
        anyhow::bail!("--instances-per-category must be at least 1");
    }
    let objects = condex_sim::objects::generate(a.dataset, a.homogeneous, a.instances_per_category, a.seed, &config);
    let manifest = condex_sim::objects::write_objects(&a.out, a.dataset, a.homogeneous, a.seed, &objects, &config)?;
    let per_split = |s| manifest.objects.iter().filter(|o| o.split == s).count();
    println!(
        "wrote {} {} objects{} to {} (train {}, ic {}, cc {})",
        manifest.objects.len(),
        a.dataset.name(),
        if a.homogeneous { " (homogeneous)" } else { "" },
        a.out.display(),
        per_split(condex_dataset::Split::Train),
        per_split(condex_dataset::Split::Ic),
        per_split(condex_dataset::Split::Cc),
    );
    Ok(manifest)
}

pub(crate) fn generate_objects(dataset: DatasetKind, instances: Option<u32>, seed: u64, out: &Path, config: Option<PathBuf>) -> Result<()> {
    generate(&GenerateArgs { dataset, homogeneous: false, instances_per_category: instances, seed, out: out.to_owned(), config })
        .map(|_| ())
}
