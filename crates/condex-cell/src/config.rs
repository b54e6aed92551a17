//! `config/cell.toml`: the settings of every node of the cell, and the `[hardware]` section
//! that picks the backend of each device. Unknown fields and bad values are errors naming
//! the field.

use crate::NodeName;
use anyhow::{Context, Result, bail};
use condex_control::ArmControlConfig;
use condex_model::Method;
use condex_motion::{GraspMotionConfig, RobotModel};
use condex_sim::SimConfig;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

pub const DEFAULT_CELL_TOML: &str = include_str!("../../../config/cell.toml");

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CellConfig {
    /// Absent in configs (and recordings) from before it: every device simulated.
    #[serde(default)]
    pub hardware: HardwareConfig,
    pub bus: BusConfig,
    pub launcher: LauncherConfig,
    pub recorder: RecorderConfig,
    pub robot: RobotConfig,
    pub calibration: CalibrationConfig,
    pub arm_control: ArmControlConfig,
    pub camera_ingest: CameraIngestConfig,
    pub grasp_planner: GraspPlannerConfig,
    pub trajectory: TrajectoryConfig,
    pub sim_hw: SimHwConfig,
    /// ROS 2 over rmw_zenoh (`condex node ros2`): absent, the cell speaks no ROS 2.
    #[serde(default)]
    pub ros2: Option<crate::ros2::Ros2Config>,
}

/// The arm's backend.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArmBackend {
    /// The simulated arm of the `sim-hw` node (`condex-hw-sim`).
    #[default]
    Sim,
    /// A Franka FR3 or Panda over FCI (`condex-hw-franka`), at `[hardware.franka]`; the
    /// model is `robot.model`.
    Franka,
    /// An arm through its ROS 2 driver's `joint_trajectory_controller` (`condex-hw-ros2`:
    /// ur_robot_driver's scaled one by default), at `[hardware.ros2_arm]`, on the ROS 2 system
    /// of `[ros2]`: the controller runs the 1 kHz loop and takes each motion whole.
    Ros2,
}

impl ArmBackend {
    /// Whether the arm's own controller takes each motion whole ([`condex_hw::TrajectoryArm`])
    /// instead of a setpoint each cycle.
    pub fn takes_whole_motions(self) -> bool {
        self == ArmBackend::Ros2
    }

    pub fn name(self) -> &'static str {
        match self {
            ArmBackend::Sim => "sim",
            ArmBackend::Franka => "franka",
            ArmBackend::Ros2 => "ros2",
        }
    }
}

/// The gripper's backend.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GripperBackend {
    /// The simulated parallel-jaw hand of the `sim-hw` node (`condex-hw-sim`).
    #[default]
    Sim,
    /// The Franka Hand (`condex-hw-franka`), on the robot at `[hardware.franka]`.
    Franka,
    /// A Robotiq 2F-85 or 2F-140 over Modbus RTU (`condex-hw-robotiq`), at
    /// `[hardware.robotiq]`.
    Robotiq,
}

/// The depth camera's backend.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CameraBackend {
    /// The simulated depth camera of the `sim-hw` node (`condex-hw-sim`).
    #[default]
    Sim,
    /// An Intel RealSense D4xx, or a librealsense recording of one (`condex-hw-realsense`),
    /// at `[hardware.realsense]`.
    Realsense,
    /// A depth camera through its ROS 2 driver (`condex-hw-ros2`: `sensor_msgs/Image` and
    /// `CameraInfo`, realsense2_camera's topics by default), at `[hardware.ros2_camera]`, on
    /// the ROS 2 system of `[ros2]`.
    Ros2,
}

/// `[hardware]`: which backend drives each device. Only [`crate::hardware`] turns these into
/// devices; nothing else in the cell names a backend.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardwareConfig {
    #[serde(default)]
    pub arm: ArmBackend,
    #[serde(default)]
    pub gripper: GripperBackend,
    #[serde(default)]
    pub camera: CameraBackend,
    /// The Franka robot, for `arm = "franka"` or `gripper = "franka"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub franka: Option<FrankaConfig>,
    /// The RealSense camera, for `camera = "realsense"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realsense: Option<RealsenseConfig>,
    /// The Robotiq gripper, for `gripper = "robotiq"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robotiq: Option<RobotiqConfig>,
    /// The ROS 2 camera driver's topics, for `camera = "ros2"` (absent: realsense2_camera's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2_camera: Option<crate::ros2::Ros2CameraConfig>,
    /// The ROS 2 arm driver's topics and the watch over its motions, for `arm = "ros2"`
    /// (absent: ur_robot_driver's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ros2_arm: Option<crate::ros2::Ros2ArmConfig>,
    /// The simulation config whose `[gripper]` is the hand's geometry (shared by the
    /// simulator, the planner's sampler and the trajectory's openings: the hand that labeled
    /// the training data) and whose world the simulated devices run. Absent: the embedded
    /// `config/sim.toml`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sim_config: Option<PathBuf>,
}

/// `[hardware.franka]`: where the Franka robot is reached.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrankaConfig {
    /// The robot's FCI address, `HOST` or `HOST:PORT` (the control unit's network port, not
    /// the arm base's).
    pub host: String,
    /// `enforce` (a real robot: a PREEMPT_RT kernel and SCHED_FIFO, or the arm refuses to
    /// start) or `ignore` (a simulator).
    #[serde(default)]
    pub realtime: condex_hw_franka::Realtime,
}

/// `[hardware.realsense]`: which RealSense, its stream and filters, and the Python its camera
/// process runs on.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealsenseConfig {
    /// The camera's serial number; absent: the only RealSense attached.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub serial: Option<String>,
    /// A librealsense recording (`.db3`) to play instead of a camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub playback: Option<PathBuf>,
    /// Play the recording at its own rate (false: as fast as it is read).
    #[serde(default = "yes")]
    pub playback_realtime: bool,
    /// The Z16 depth stream: its size must be the camera calibration's.
    #[serde(default = "default_realsense_width")]
    pub width: u32,
    #[serde(default = "default_realsense_height")]
    pub height: u32,
    #[serde(default = "default_realsense_fps")]
    pub fps: u32,
    /// librealsense's filters, applied in this order: `temporal`, `hole-filling`.
    #[serde(default)]
    pub filters: Vec<condex_hw_realsense::Filter>,
    /// librealsense's hole-filling mode: 0 from the left, 1 the farthest around, 2 the nearest.
    #[serde(default = "default_hole_filling_mode")]
    pub hole_filling_mode: u8,
    /// Where the device's intrinsics are written at each start, with their provenance.
    #[serde(default = "default_intrinsics_dir")]
    pub intrinsics_dir: PathBuf,
    /// The Python with pyrealsense2 and iceoryx2 (`scripts/realsense/setup.sh` installs it).
    #[serde(default = "default_realsense_python")]
    pub python: PathBuf,
}

fn yes() -> bool {
    true
}
fn default_realsense_width() -> u32 {
    640
}
fn default_realsense_height() -> u32 {
    480
}
fn default_realsense_fps() -> u32 {
    30
}
fn default_hole_filling_mode() -> u8 {
    1
}
fn default_intrinsics_dir() -> PathBuf {
    "calibration".into()
}
fn default_realsense_python() -> PathBuf {
    "target/realsense/venv/bin/python".into()
}

impl RealsenseConfig {
    /// The backend's options.
    pub fn options(&self) -> condex_hw_realsense::Options {
        let source = match &self.playback {
            Some(path) => condex_hw_realsense::Source::Playback { path: path.clone(), realtime: self.playback_realtime },
            None => condex_hw_realsense::Source::Camera { serial: self.serial.clone() },
        };
        let mut o = condex_hw_realsense::Options::new(self.python.clone(), source);
        (o.width, o.height, o.fps) = (self.width, self.height, self.fps);
        o.filters = self.filters.clone();
        o.hole_filling_mode = self.hole_filling_mode;
        o.intrinsics_dir = Some(self.intrinsics_dir.clone());
        o
    }

    fn validate(&self) -> Result<()> {
        if self.serial.is_some() && self.playback.is_some() {
            bail!("section `[hardware.realsense]`: give `serial` (a camera) or `playback` (a recording), not both");
        }
        if let Some(p) = &self.playback
            && !p.is_file()
        {
            bail!("field `hardware.realsense.playback`: {} is not a file (a librealsense .db3 recording)", p.display());
        }
        if self.width == 0
            || self.height == 0
            || self.width as usize > condex_msgs::FRAME_WIDTH
            || self.height as usize > condex_msgs::FRAME_HEIGHT
        {
            bail!(
                "fields `hardware.realsense.width`/`height`: {}x{} is not within 1x1..={}x{} (a D4xx: 640x480, 480x270 or 424x240)",
                self.width,
                self.height,
                condex_msgs::FRAME_WIDTH,
                condex_msgs::FRAME_HEIGHT
            );
        }
        if ![6, 15, 30, 60, 90].contains(&self.fps) {
            bail!("field `hardware.realsense.fps`: {} is not a D4xx depth rate (6, 15, 30, 60 or 90)", self.fps);
        }
        if self.hole_filling_mode > 2 {
            bail!("field `hardware.realsense.hole_filling_mode`: {} is not 0, 1 or 2", self.hole_filling_mode);
        }
        Ok(())
    }
}

/// `[hardware.robotiq]`: where the Robotiq gripper is reached and how its counts map to widths.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotiqConfig {
    /// A serial device at 115200 8N1 (`/dev/ttyUSB0`, better its `/dev/serial/by-id/...` name),
    /// or RTU frames over TCP (`tcp://HOST:PORT`: a gateway or a robot controller's RS485
    /// tunnel).
    pub port: String,
    /// `2f-85` or `2f-140`.
    #[serde(default)]
    pub model: condex_hw_robotiq::Model,
    /// The Modbus slave id (9 as shipped).
    #[serde(default = "default_robotiq_slave")]
    pub slave: u8,
    /// The position counts of the fully open and the fully closed fingers, as `condex hw check
    /// robotiq --yes` measures them (about 3 and 228 on a 2F-85).
    pub open_count: u8,
    pub closed_count: u8,
    /// The deadline of one Modbus transaction, ms (three missed in a row stop the cell).
    #[serde(default = "default_robotiq_timeout_ms")]
    pub timeout_ms: u64,
}

fn default_robotiq_slave() -> u8 {
    condex_hw_robotiq::registers::DEFAULT_SLAVE
}

fn default_robotiq_timeout_ms() -> u64 {
    100
}

impl RobotiqConfig {
    /// The backend's options (after [`CellConfig::validate`] has checked the fields).
    pub fn options(&self) -> Result<condex_hw_robotiq::Options> {
        let port = self.port.parse::<condex_hw_robotiq::Port>().map_err(|e| anyhow::anyhow!("field `hardware.robotiq.port`: {e}"))?;
        let calibration = condex_hw_robotiq::Calibration { open_count: self.open_count, closed_count: self.closed_count };
        let mut o = condex_hw_robotiq::Options::new(port, self.model, calibration);
        o.slave = self.slave;
        o.timeout = std::time::Duration::from_millis(self.timeout_ms);
        Ok(o)
    }
}

impl HardwareConfig {
    /// Whether any device is simulated, so the cell needs the `sim-hw` node.
    pub fn needs_sim_hw(&self) -> bool {
        self.arm == ArmBackend::Sim || self.gripper == GripperBackend::Sim || self.camera == CameraBackend::Sim
    }

    /// The simulation config (`sim_config`, or the embedded default).
    pub fn load_sim_config(&self) -> Result<SimConfig> {
        SimConfig::load(self.sim_config.as_deref()).with_context(|| match &self.sim_config {
            Some(p) => format!("field `hardware.sim_config` = {}", p.display()),
            None => "the embedded config/sim.toml".into(),
        })
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    pub namespace: String,
}

/// What `condex cell up` does when a node exits on its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// Start it again (after `restart_delay_ms`), up to `max_restarts` times in a run.
    Always,
    /// Stop the whole cell: the node is one the cell cannot run safely without.
    StopCell,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LauncherConfig {
    /// Node start order; each must say it is ready before the next starts.
    pub order: Vec<NodeName>,
    pub ready_timeout_s: u64,
    /// Per node: `always` or `stop-cell`.
    pub restart: BTreeMap<NodeName, Restart>,
    pub max_restarts: u32,
    pub restart_delay_ms: u64,
    /// On Ctrl-C/SIGTERM: let a grasp in progress finish for up to this long, then e-stop
    /// and wait for the arm to rest.
    pub finish_grasp_timeout_s: u64,
    /// A node that has not exited this long after SIGTERM gets SIGKILL.
    pub stop_timeout_s: u64,
    /// The cell is stopped when no grasp outcome arrives for this long (a stuck cell).
    pub stall_timeout_s: u64,
    /// Run logs go to `<logs_dir>/<run-id>/`.
    pub logs_dir: PathBuf,
    /// Per node: its CPU niceness (-20..19; absent: unchanged, the launcher's). A node sets
    /// it on itself before it starts a thread, so all its threads have it; a thread under
    /// SCHED_FIFO is not affected by it, a loop whose SCHED_FIFO was refused is. Below the
    /// current value needs CAP_SYS_NICE or an RLIMIT_NICE allowance; refused, the node says
    /// so and keeps its niceness.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub nice: BTreeMap<NodeName, i32>,
    /// Faults injected into the running nodes (a soak, a test); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub faults: Option<FaultsConfig>,
}

/// `[launcher.faults]`: the launcher kills or stalls a random node at random intervals, from a
/// seed, so a soak shows what the cell survives and a failing run can be repeated.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultsConfig {
    pub seed: u64,
    /// The time between faults, uniform in [min, max], s; the first comes this long after the
    /// cell runs.
    pub interval_s: [f64; 2],
    /// What a fault does: `kill` (SIGKILL; only to a node whose restart policy is `always`),
    /// `stall` (SIGSTOP, then SIGCONT after `stall_ms`), or `estop` (the e-stop topic engaged
    /// for `stall_ms`, then released: only with the simulated arm).
    pub kinds: Vec<condex_msgs::FaultKind>,
    /// How long a stall or an e-stop lasts, uniform in [min, max], ms.
    pub stall_ms: [u64; 2],
    /// The nodes faults go to.
    pub nodes: Vec<NodeName>,
}

impl FaultsConfig {
    /// The kinds of fault node `n` may get under `restart`: a kill only where the restart
    /// policy brings the node back (an e-stop goes to no node).
    pub fn kinds_for(&self, n: NodeName, restart: &BTreeMap<NodeName, Restart>) -> Vec<condex_msgs::FaultKind> {
        use condex_msgs::FaultKind;
        let bridge_policy = if n == NodeName::Bridge { NodeName::GraspPlanner } else { n };
        self.kinds
            .iter()
            .copied()
            .filter(|k| match k {
                FaultKind::Kill => restart.get(&bridge_policy) == Some(&Restart::Always),
                FaultKind::Stall => true,
                FaultKind::Estop => false,
            })
            .collect()
    }

    fn validate(&self, l: &LauncherConfig, arm: ArmBackend, recorded: &[String]) -> Result<()> {
        let restart = &l.restart;
        if self.kinds.contains(&condex_msgs::FaultKind::Estop) && arm != ArmBackend::Sim {
            bail!(
                "field `launcher.faults.kinds`: \"estop\" engages and releases the e-stop by itself, which is only for the simulated arm (`hardware.arm = \"sim\"`)"
            );
        }
        if arm != ArmBackend::Sim
            && let Some(i) = self.nodes.iter().position(|n| matches!(n, NodeName::ArmControl | NodeName::SimHw))
        {
            bail!(
                "field `launcher.faults.nodes[{i}]`: faults to {} are only for the simulated arm (`hardware.arm = \"sim\"`): a real arm must not lose its controller on purpose",
                self.nodes[i].as_str()
            );
        }
        if !recorded.iter().any(|t| t == "faults") {
            bail!("field `recorder.topics`: add \"faults\", so the recording says which faults were injected when (`launcher.faults`)");
        }
        if self.stall_ms[1] as f64 >= l.stall_timeout_s as f64 * 1000.0 / 2.0 {
            bail!(
                "field `launcher.faults.stall_ms[1]`: {} ms must be well under `launcher.stall_timeout_s` ({} s), or a stall would stop the cell",
                self.stall_ms[1],
                l.stall_timeout_s
            );
        }
        let [lo, hi] = self.interval_s;
        range("launcher.faults.interval_s[0]", lo, 0.5, 86_400.0)?;
        range("launcher.faults.interval_s[1]", hi, lo, 86_400.0)?;
        let [lo, hi] = self.stall_ms;
        range("launcher.faults.stall_ms[0]", lo as f64, 1.0, 60_000.0)?;
        range("launcher.faults.stall_ms[1]", hi as f64, lo as f64, 60_000.0)?;
        if self.kinds.is_empty() {
            bail!("field `launcher.faults.kinds`: give at least one of \"kill\", \"stall\", \"estop\"");
        }
        let node_faults = self.kinds.iter().any(|k| *k != condex_msgs::FaultKind::Estop);
        if node_faults && self.nodes.is_empty() {
            bail!("field `launcher.faults.nodes`: give the nodes kills and stalls go to");
        }
        for (i, n) in self.nodes.iter().enumerate() {
            if !NodeName::CELL.contains(n) {
                bail!("field `launcher.faults.nodes[{i}]`: {:?} is not a node `cell up` starts", n.as_str());
            }
            if self.nodes[..i].contains(n) {
                bail!("field `launcher.faults.nodes[{i}]`: {:?} is listed twice", n.as_str());
            }
            if node_faults && self.kinds_for(*n, restart).is_empty() {
                bail!(
                    "field `launcher.faults.nodes[{i}]`: {:?} can get no fault: its restart policy is stop-cell, so a kill would stop the cell; add \"stall\" to `launcher.faults.kinds`, or take it off the list",
                    n.as_str()
                );
            }
        }
        Ok(())
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecorderConfig {
    /// Topic fields of config/topics.toml to record.
    pub topics: Vec<String>,
    pub chunk_size_kib: u64,
    pub zstd_level: u32,
    pub flush_interval_ms: u64,
    pub queue_messages: usize,
    pub poll_us: u64,
    pub tcp_transform_rate_hz: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationConfig {
    /// Camera intrinsics and `world_from_camera` (world = the table frame, z up).
    pub camera: std::path::PathBuf,
    /// `condex calibrate hand-eye` output: `base_from_camera` or `tcp_from_camera`.
    pub hand_eye: std::path::PathBuf,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// The arm's model (`panda` or `fr3`): its kinematics and limits, for the planner's IK,
    /// the trajectories and the limit enforcer. Absent: `panda`.
    #[serde(default)]
    pub model: RobotModel,
    pub world_from_base_translation_m: [f64; 3],
    pub world_from_base_rpy_rad: [f64; 3],
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIngestConfig {
    pub min_depth_m: f32,
    pub max_depth_m: f32,
    pub max_hole_fraction: f64,
}

/// How a grasp is chosen among the candidates (`condex_planner::Policy`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    /// Score `num_candidates` antipodal samples, take the best.
    Rank,
    /// gqcnn's cross-entropy method (`cem_*`).
    Cem,
}

/// The kernels the planner scores on (`condex_model::TrunkKernel`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Inference {
    /// The fastest this CPU has for the checkpoint: AMX, else AVX2, else the reference.
    Auto,
    /// The bf16 AMX trunk; an error on a CPU without AMX.
    Bf16,
    /// The f32 AVX2/FMA trunk; an error on a CPU without AVX2 and FMA.
    Avx2,
    /// The f32 reference kernels (candle + gemm), on any CPU.
    F32,
    /// f32 on the first NVIDIA GPU, every layer on candle's CUDA ops: a build with
    /// `--features cuda` and a GPU required.
    Cuda,
}

impl Inference {
    pub fn name(self) -> &'static str {
        match self {
            Inference::Auto => "auto",
            Inference::Bf16 => "bf16",
            Inference::Avx2 => "avx2",
            Inference::F32 => "f32",
            Inference::Cuda => "cuda",
        }
    }

    /// The CPU kernel this names; `None` for `auto` and `cuda`.
    pub fn kernel(self) -> Option<condex_model::TrunkKernel> {
        use condex_model::TrunkKernel;
        match self {
            Inference::Auto | Inference::Cuda => None,
            Inference::Bf16 => Some(TrunkKernel::Amx),
            Inference::Avx2 => Some(TrunkKernel::Avx2),
            Inference::F32 => Some(TrunkKernel::Reference),
        }
    }

    /// The value that names `kernel` (what `cell up` records for `auto`).
    pub fn of(kernel: condex_model::TrunkKernel) -> Self {
        use condex_model::TrunkKernel;
        match kernel {
            TrunkKernel::Amx => Inference::Bf16,
            TrunkKernel::Avx2 => Inference::Avx2,
            TrunkKernel::Reference => Inference::F32,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspPlannerConfig {
    pub planner: Method,
    pub condex_checkpoint: std::path::PathBuf,
    pub dexnet_checkpoint: std::path::PathBuf,
    /// Absent in configs (and recordings) from before IGML: the shipped checkpoint.
    #[serde(default = "default_igml_checkpoint")]
    pub igml_checkpoint: std::path::PathBuf,
    /// `auto` (the fastest kernel this CPU has: the bf16 AMX trunk, else the f32 AVX2 one,
    /// else the reference), `bf16` (AMX required), `avx2` (AVX2 and FMA required), `f32`
    /// (the reference kernels) or `cuda` (the first NVIDIA GPU; a `--features cuda` build).
    /// `cell up` records what `auto` resolved to. Absent in configs and recordings from
    /// before it: `f32`, the arithmetic they were made with.
    #[serde(default = "default_inference")]
    pub inference: Inference,
    pub num_candidates: usize,
    pub policy: PolicyKind,
    pub cem_seeds: usize,
    pub cem_iterations: usize,
    pub cem_elite_fraction: f64,
    pub cem_samples: usize,
    pub max_attempts: u32,
    /// When a new context starts: `per-object` (after a success or `max_attempts` failures,
    /// and when told), `operator` (only when told: `condex cell new-object`) or
    /// `scene-change` (when the object seen after a successful place is not the size the
    /// placed one was, and when told). Absent: `per-object`.
    #[serde(default)]
    pub context_rule: condex_planner::ContextRule,
    /// Under `scene-change`: an object whose length, width or height differs by more than
    /// this from the placed one's is another object, m. Absent: 0.01.
    #[serde(default = "default_scene_change_m")]
    pub scene_change_m: f64,
    pub settle_ms: u64,
    pub grasp_timeout_s: u64,
    pub seed: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryConfig {
    pub lookahead_ms: u64,
    pub send_period_ms: u64,
    pub start_delay_ms: u64,
    pub grasp_force_n: f64,
    pub gripper_speed_m_s: f64,
    pub realtime_priority: i32,
    /// `[trajectory.motion]`: how a pick moves (`condex_motion::GraspMotionConfig`: the
    /// approach and lift, the shares of the joint limits, the holds, the place). Absent
    /// fields: its defaults.
    #[serde(default)]
    pub motion: GraspMotionConfig,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimHwConfig {
    /// A calibration target the simulated camera renders, on the TCP or fixed in the cell
    /// (`condex calibrate capture`); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_sphere: Option<CalibrationSphere>,
    /// The simulated camera rides on the TCP at this pose (`tcp_from_camera`: a wrist camera,
    /// eye-in-hand); absent: it stands fixed above the table (eye-to-hand).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_on_tcp: Option<condex_camera::PoseToml>,
    pub rate_hz: f64,
    pub spin_us: u64,
    pub realtime_priority: i32,
    pub hold_after_ms: u64,
    pub camera_rate_hz: f64,
    /// The camera thread's CPU niceness (-20..19): the simulated camera stands in for a
    /// camera's own processor, so it can yield to the cell's nodes. Absent in configs and
    /// recordings from before it: 0.
    #[serde(default)]
    pub camera_nice: i32,
    pub object_categories: Vec<String>,
    pub object_instance: u32,
    pub object_seed: u64,
}

/// `sim_hw.calibration_sphere`: a sphere for the hand-eye capture, held by the simulated hand
/// (`center_in_tcp_m`, for the fixed camera) or fixed in the cell (`center_in_base_m`, for
/// the camera on the TCP). Exactly one of the two.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSphere {
    pub diameter_m: f64,
    /// Its center in the TCP frame, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_in_tcp_m: Option<[f64; 3]>,
    /// Its center in the robot's base frame, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_in_base_m: Option<[f64; 3]>,
}

/// Where the simulated calibration sphere is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SpherePlace {
    OnTcp(nalgebra::Vector3<f64>),
    InBase(nalgebra::Point3<f64>),
}

impl CalibrationSphere {
    /// Its place (the config check refuses both or neither).
    pub fn place(&self) -> SpherePlace {
        match (self.center_in_tcp_m, self.center_in_base_m) {
            (_, Some(b)) => SpherePlace::InBase(b.into()),
            (Some(t), None) => SpherePlace::OnTcp(t.into()),
            (None, None) => SpherePlace::OnTcp(nalgebra::Vector3::zeros()),
        }
    }
}

/// The dotted name of the field whose value is at byte `offset` of a TOML text: its table's
/// header, its key, and within an inline table the inner key (`launcher.restart.sim-hw`).
fn field_at(text: &str, offset: usize) -> Option<String> {
    let offset = offset.min(text.len());
    let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1);
    let before = &text[line_start..offset];
    let (outer, rest) = before.split_once('=')?;
    let mut path: Vec<String> = Vec::new();
    if let Some(section) = text[..line_start].lines().rev().map(str::trim).find(|l| l.starts_with('[')) {
        path.push(section.trim_matches(|c| c == '[' || c == ']').trim().to_string());
    }
    path.push(outer.trim().to_string());
    if rest.contains('{') {
        let inner = rest.rsplit(['{', ',']).next()?;
        if let Some((key, _)) = inner.split_once('=') {
            path.push(key.trim().to_string());
        }
    }
    Some(path.join("."))
}

fn range(field: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
    if !(value.is_finite() && value >= lo && value <= hi) {
        bail!("field `{field}`: {value} is not in [{lo}, {hi}]");
    }
    Ok(())
}

impl CellConfig {
    pub fn load(path: Option<&Path>) -> Result<Self> {
        let (text, name) = match path {
            None => (DEFAULT_CELL_TOML.to_string(), "config/cell.toml (embedded)".to_string()),
            Some(p) => (
                condex_files::read_to_string(p, condex_files::CONFIG_MAX_BYTES)
                    .with_context(|| format!("reading the cell config {}", p.display()))?,
                p.display().to_string(),
            ),
        };
        let parse_error = |text: &str, name: &str, e: toml::de::Error| {
            let field = e.span().and_then(|span| field_at(text, span.start));
            let at = field.map(|f| format!(", field `{f}`")).unwrap_or_default();
            anyhow::anyhow!("cell config {name}{at}: {e}")
        };
        let table: toml::Table = toml::from_str(&text).map_err(|e| parse_error(&text, &name, e))?;
        let config: CellConfig = if table.contains_key(INHERIT) {
            let merged = Self::inherited(table, path.and_then(Path::parent).unwrap_or(Path::new(".")), &name, 0)?;
            CellConfig::deserialize(merged).map_err(|e| anyhow::anyhow!("cell config {name} (with what it inherits): {e}"))?
        } else {
            toml::from_str(&text).map_err(|e| parse_error(&text, &name, e))?
        };
        config.validate().with_context(|| format!("cell config {name}"))?;
        Ok(config)
    }

    /// `table` laid over the config its `inherit` names (a path relative to `dir`), and that
    /// over what it inherits in turn: tables merge key by key, anything else is replaced.
    fn inherited(mut table: toml::Table, dir: &Path, name: &str, depth: usize) -> Result<toml::Table> {
        let Some(base) = table.remove(INHERIT) else { return Ok(table) };
        let Some(base) = base.as_str() else { bail!("cell config {name}, field `{INHERIT}`: give a path to the config it builds on") };
        if depth >= 8 {
            bail!("cell config {name}: `{INHERIT}` goes more than 8 files deep (a loop?)");
        }
        let base_path = dir.join(base);
        let text = condex_files::read_to_string(&base_path, condex_files::CONFIG_MAX_BYTES)
            .with_context(|| format!("cell config {name}, field `{INHERIT}`: reading {}", base_path.display()))?;
        let base_name = base_path.display().to_string();
        let base_table: toml::Table = toml::from_str(&text).map_err(|e| {
            let at = e.span().and_then(|span| field_at(&text, span.start)).map(|f| format!(", field `{f}`")).unwrap_or_default();
            anyhow::anyhow!("cell config {base_name}{at} (inherited by {name}): {e}")
        })?;
        let mut merged = Self::inherited(base_table, base_path.parent().unwrap_or(Path::new(".")), &base_name, depth + 1)?;
        merge(&mut merged, table);
        Ok(merged)
    }

    pub fn validate(&self) -> Result<()> {
        let ns = &self.bus.namespace;
        if ns.is_empty() || ns.len() > 64 || !ns.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            bail!("field `bus.namespace`: {ns:?} must be 1-64 letters, digits, '-' or '_'");
        }
        if let Some(r) = &self.ros2 {
            r.validate()?;
        }
        let l = &self.launcher;
        let nodes = NodeName::CELL.map(|n| n.as_str()).join(", ");
        for (i, n) in l.order.iter().enumerate() {
            if !NodeName::CELL.contains(n) {
                bail!("field `launcher.order[{i}]`: {:?} is not a node `cell up` starts ({nodes})", n.as_str());
            }
            if l.order[..i].contains(n) {
                bail!("field `launcher.order[{i}]`: {:?} is listed twice", n.as_str());
            }
        }
        if let Some(missing) = NodeName::CELL.iter().find(|n| !l.order.contains(n)) {
            bail!("field `launcher.order`: {:?} is missing (give every node: {nodes})", missing.as_str());
        }
        if let Some(n) = l.restart.keys().find(|n| !NodeName::CELL.contains(n)) {
            bail!("field `launcher.restart.{}`: not a node `cell up` starts ({nodes})", n.as_str());
        }
        if let Some(missing) = NodeName::CELL.iter().find(|n| !l.restart.contains_key(n)) {
            bail!("field `launcher.restart`: no policy for {:?} (always or stop-cell)", missing.as_str());
        }
        range("launcher.ready_timeout_s", l.ready_timeout_s as f64, 1.0, 3600.0)?;
        range("launcher.max_restarts", l.max_restarts as f64, 0.0, 1000.0)?;
        range("launcher.restart_delay_ms", l.restart_delay_ms as f64, 0.0, 60_000.0)?;
        range("launcher.finish_grasp_timeout_s", l.finish_grasp_timeout_s as f64, 0.0, 600.0)?;
        range("launcher.stop_timeout_s", l.stop_timeout_s as f64, 1.0, 600.0)?;
        range("launcher.stall_timeout_s", l.stall_timeout_s as f64, 10.0, 86_400.0)?;
        for (node, nice) in &l.nice {
            range(&format!("launcher.nice.{}", node.as_str()), *nice as f64, -20.0, 19.0)?;
        }
        if let Some(f) = &l.faults {
            f.validate(l, self.hardware.arm, &self.recorder.topics)?;
        }
        let r = &self.recorder;
        for (i, t) in r.topics.iter().enumerate() {
            if !crate::nodes::recorder::RECORDABLE.contains(&t.as_str()) {
                bail!(
                    "field `recorder.topics[{i}]`: {t:?} is not a topic of config/topics.toml ({})",
                    crate::nodes::recorder::RECORDABLE.join(", ")
                );
            }
            if r.topics[..i].contains(t) {
                bail!("field `recorder.topics[{i}]`: {t:?} is listed twice");
            }
        }
        range("recorder.chunk_size_kib", r.chunk_size_kib as f64, 64.0, 1024.0 * 1024.0)?;
        range("recorder.zstd_level", r.zstd_level as f64, 0.0, 19.0)?;
        range("recorder.flush_interval_ms", r.flush_interval_ms as f64, 10.0, 60_000.0)?;
        range("recorder.queue_messages", r.queue_messages as f64, 16.0, 1e6)?;
        range("recorder.poll_us", r.poll_us as f64, 100.0, 20_000.0)?;
        range("recorder.tcp_transform_rate_hz", r.tcp_transform_rate_hz, 0.1, 1000.0)?;
        for (i, v) in self.robot.world_from_base_translation_m.iter().enumerate() {
            range(&format!("robot.world_from_base_translation_m[{i}]"), *v, -5.0, 5.0)?;
        }
        for (i, v) in self.robot.world_from_base_rpy_rad.iter().enumerate() {
            range(&format!("robot.world_from_base_rpy_rad[{i}]"), *v, -7.0, 7.0)?;
        }
        let a = &self.arm_control;
        range("arm_control.rate_hz", a.rate_hz, 100.0, 4000.0)?;
        self.validate_hardware()?;
        range("arm_control.spin_us", a.spin_us as f64, 0.0, 1000.0)?;
        range("arm_control.realtime_priority", a.realtime_priority as f64, 0.0, 99.0)?;
        range("arm_control.setpoint_timeout_ms", a.setpoint_timeout_ms as f64, 2.0, 500.0)?;
        if let Some(ms) = a.hardware_timeout_ms {
            range("arm_control.hardware_timeout_ms", ms as f64, 2.0, 5000.0)?;
        }
        if let Some(ms) = a.max_late_ms {
            range("arm_control.max_late_ms", ms as f64, 1.0, 5000.0)?;
        }
        range("arm_control.min_grasp_width_m", a.min_grasp_width_m, 0.0, 0.05)?;
        range("arm_control.max_in_hand_rotation_deg", a.max_in_hand_rotation_deg, 0.0, 180.0)?;
        range("arm_control.max_gripper_force_n", a.max_gripper_force_n, 1.0, 70.0)?;
        let c = &self.camera_ingest;
        range("camera_ingest.min_depth_m", c.min_depth_m as f64, 0.0, 10.0)?;
        range("camera_ingest.max_depth_m", c.max_depth_m as f64, c.min_depth_m as f64 + 0.01, 20.0)?;
        range("camera_ingest.max_hole_fraction", c.max_hole_fraction, 0.0, 1.0)?;
        let g = &self.grasp_planner;
        range("grasp_planner.num_candidates", g.num_candidates as f64, 1.0, 5000.0)?;
        range("grasp_planner.cem_seeds", g.cem_seeds as f64, 1.0, 5000.0)?;
        range("grasp_planner.cem_iterations", g.cem_iterations as f64, 0.0, 20.0)?;
        range("grasp_planner.cem_elite_fraction", g.cem_elite_fraction, 0.01, 1.0)?;
        range("grasp_planner.cem_samples", g.cem_samples as f64, 1.0, 5000.0)?;
        range("grasp_planner.max_attempts", g.max_attempts as f64, 1.0, condex_msgs::OUTCOME_HISTORY as f64)?;
        range("grasp_planner.scene_change_m", g.scene_change_m, 0.002, 0.1)?;
        range("grasp_planner.settle_ms", g.settle_ms as f64, 0.0, 10_000.0)?;
        range("grasp_planner.grasp_timeout_s", g.grasp_timeout_s as f64, 1.0, 3600.0)?;
        let t = &self.trajectory;
        range("trajectory.lookahead_ms", t.lookahead_ms as f64, 2.0, condex_msgs::SETPOINT_CHUNK as f64 - 4.0)?;
        if t.lookahead_ms <= a.setpoint_timeout_ms {
            bail!(
                "field `trajectory.lookahead_ms`: {} must exceed arm_control.setpoint_timeout_ms ({}), or a short stall of the stream runs the chunk out before the watchdog would",
                t.lookahead_ms,
                a.setpoint_timeout_ms
            );
        }
        range("trajectory.send_period_ms", t.send_period_ms as f64, 1.0, t.lookahead_ms as f64 / 2.0)?;
        range("trajectory.start_delay_ms", t.start_delay_ms as f64, 1.0, 1000.0)?;
        range("trajectory.grasp_force_n", t.grasp_force_n, 1.0, a.max_gripper_force_n)?;
        range("trajectory.gripper_speed_m_s", t.gripper_speed_m_s, 0.001, 0.2)?;
        range("trajectory.realtime_priority", t.realtime_priority as f64, 0.0, 99.0)?;
        t.motion.validate().map_err(|e| anyhow::anyhow!("section `[trajectory.motion]`: {e}"))?;
        let s = &self.sim_hw;
        range("sim_hw.rate_hz", s.rate_hz, 100.0, 4000.0)?;
        range("sim_hw.spin_us", s.spin_us as f64, 0.0, 1000.0)?;
        range("sim_hw.realtime_priority", s.realtime_priority as f64, 0.0, 99.0)?;
        range("sim_hw.hold_after_ms", s.hold_after_ms as f64, 1.0, 1000.0)?;
        range("sim_hw.camera_rate_hz", s.camera_rate_hz, 0.1, 90.0)?;
        range("sim_hw.camera_nice", s.camera_nice as f64, -20.0, 19.0)?;
        // The objects come from the simulation config the simulated devices run.
        let categories = self.hardware.load_sim_config()?.letters.categories;
        if s.object_categories.is_empty() {
            bail!("field `sim_hw.object_categories`: give at least one Letters category ({})", categories.join(", "));
        }
        if let Some(c) = s.object_categories.iter().find(|c| !categories.contains(c)) {
            bail!("field `sim_hw.object_categories`: {c:?} is not a Letters category ({})", categories.join(", "));
        }
        range("sim_hw.object_instance", s.object_instance as f64, 0.0, 1000.0)?;
        if let Some(c) = &s.calibration_sphere {
            if self.hardware.arm != ArmBackend::Sim {
                bail!(
                    "field `sim_hw.calibration_sphere`: the simulated sphere is seen with the simulated arm; with hardware.arm = \"{}\" the simulated camera never sees it move: remove it",
                    self.hardware.arm.name()
                );
            }
            range("sim_hw.calibration_sphere.diameter_m", c.diameter_m, 0.005, 0.3)?;
            match (c.center_in_tcp_m, c.center_in_base_m) {
                (Some(_), Some(_)) | (None, None) => bail!(
                    "field `sim_hw.calibration_sphere`: give one of `center_in_tcp_m` (a sphere in the hand, for a fixed camera) and `center_in_base_m` (a sphere fixed in the cell, for a camera on the arm)"
                ),
                (Some(t), None) => {
                    if s.camera_on_tcp.is_some() {
                        bail!(
                            "field `sim_hw.calibration_sphere.center_in_tcp_m`: with the camera on the TCP (`sim_hw.camera_on_tcp`) a sphere in the hand never moves in its view: fix it in the cell with `center_in_base_m`"
                        );
                    }
                    for (i, v) in t.iter().enumerate() {
                        range(&format!("sim_hw.calibration_sphere.center_in_tcp_m[{i}]"), *v, -0.5, 0.5)?;
                    }
                }
                (None, Some(b)) => {
                    if s.camera_on_tcp.is_none() {
                        bail!(
                            "field `sim_hw.calibration_sphere.center_in_base_m`: a sphere fixed in the cell never moves in the fixed camera's view: hold it on the TCP with `center_in_tcp_m`, or mount the camera on the TCP with `sim_hw.camera_on_tcp`"
                        );
                    }
                    for (i, v) in b.iter().enumerate() {
                        range(&format!("sim_hw.calibration_sphere.center_in_base_m[{i}]"), *v, -2.0, 2.0)?;
                    }
                }
            }
        }
        if let Some(pose) = &s.camera_on_tcp {
            if self.hardware.arm != ArmBackend::Sim {
                bail!(
                    "field `sim_hw.camera_on_tcp`: the simulated camera can ride on the simulated arm only; with hardware.arm = \"{}\" remove it",
                    self.hardware.arm.name()
                );
            }
            let iso = pose.to_isometry().map_err(|m| anyhow::anyhow!("field `sim_hw.camera_on_tcp`: {m}"))?;
            if iso.translation.vector.norm() > 0.5 {
                bail!(
                    "field `sim_hw.camera_on_tcp.translation_m`: the camera is {:.3} m from the TCP; a wrist camera is within 0.5 m",
                    iso.translation.vector.norm()
                );
            }
        }
        Ok(())
    }

    /// The simulated camera and the hand-eye calibration agree: eye-in-hand exactly when the
    /// camera rides on the TCP (`sim_hw.camera_on_tcp`). Nothing to check with a real camera.
    pub fn check_sim_camera_mount(&self, mount: &condex_camera::hand_eye::CameraMount) -> Result<()> {
        use condex_camera::hand_eye::CameraMount;
        if self.hardware.camera != CameraBackend::Sim {
            return Ok(());
        }
        let path = self.calibration.hand_eye.display();
        match (mount, self.sim_hw.camera_on_tcp.is_some()) {
            (CameraMount::EyeToHand { .. }, true) => bail!(
                "{path} (field `calibration.hand_eye`) is an eye-to-hand calibration, but the simulated camera rides on the TCP (`sim_hw.camera_on_tcp`): give an eye-in-hand one (mount = \"eye-in-hand\", tcp_from_camera)"
            ),
            (CameraMount::EyeInHand { .. }, false) => bail!(
                "{path} (field `calibration.hand_eye`) is an eye-in-hand calibration, but the simulated camera stands fixed above the table: mount it on the TCP with `sim_hw.camera_on_tcp`, or give an eye-to-hand calibration"
            ),
            _ => Ok(()),
        }
    }

    /// The combinations of `[hardware]` the cell can run.
    fn validate_hardware(&self) -> Result<()> {
        let h = &self.hardware;
        let franka = h.arm == ArmBackend::Franka || h.gripper == GripperBackend::Franka;
        match &h.franka {
            None if franka => {
                bail!("section `[hardware.franka]` is missing: arm or gripper = \"franka\" needs `host = \"<the robot's FCI address>\"`")
            }
            Some(f) if f.host.trim().is_empty() => bail!("field `hardware.franka.host`: give the robot's FCI address (HOST or HOST:PORT)"),
            _ => {}
        }
        if h.arm == ArmBackend::Franka && self.arm_control.rate_hz != 1000.0 {
            bail!(
                "field `arm_control.rate_hz`: {} with hardware.arm = \"franka\": a Franka sends its state at 1000 Hz and paces the loop; set 1000",
                self.arm_control.rate_hz
            );
        }
        if h.arm == ArmBackend::Franka && h.gripper == GripperBackend::Sim {
            bail!(
                "section `[hardware]`: arm = \"franka\" with gripper = \"sim\": the simulated hand is on the simulated arm; use gripper = \"franka\""
            );
        }
        let share = self.trajectory.motion.joint_scale.acceleration;
        let most = condex_hw_franka::arm::COMMAND_SCALE.acceleration;
        if h.arm == ArmBackend::Franka && share > most {
            bail!(
                "field `trajectory.motion.joint_scale.acceleration`: {share} with hardware.arm = \"franka\": the enforcer keeps a Franka's commands within {most} of the acceleration limit (room for its rate limiter), so every planned command would be clamped; give at most {most}"
            );
        }
        // A section is checked where its device is in use (a replay keeps the sections of the
        // run it replays, with camera = "sim").
        match h.realsense.as_ref().filter(|_| h.camera == CameraBackend::Realsense) {
            None if h.camera == CameraBackend::Realsense => bail!(
                "section `[hardware.realsense]` is missing: camera = \"realsense\" needs it (its fields all have defaults: `[hardware.realsense]` alone takes the only camera attached, 640x480 at 30 fps)"
            ),
            Some(r) => r.validate()?,
            None => {}
        }
        if h.camera == CameraBackend::Ros2 {
            let Some(r) = &self.ros2 else {
                bail!(
                    "section `[ros2]` is missing: camera = \"ros2\" reaches the camera's ROS 2 driver through the router, domain and namespace it gives (see config/ros2.toml)"
                );
            };
            h.ros2_camera.clone().unwrap_or_default().validate(&r.node_info()?)?;
        }
        if h.arm == ArmBackend::Ros2 {
            let Some(r) = &self.ros2 else {
                bail!(
                    "section `[ros2]` is missing: arm = \"ros2\" reaches the arm's ROS 2 driver through the router, domain and namespace it gives (see config/cell-ur-ros2.toml)"
                );
            };
            let arm = h.ros2_arm.clone().unwrap_or_default();
            arm.validate(&r.node_info()?)?;
            let info = r.node_info()?;
            if let Some(out) = &r.out.joint_states
                && info.resolve(&out.topic).ok() == info.resolve(&arm.joint_states_topic).ok()
            {
                bail!(
                    "field `ros2.out.joint_states`: `condex node ros2` would publish the arm's joint states back onto its driver's topic {:?}; give a [ros2.out] without joint_states (the driver publishes them; config/cell-ur-ros2.toml's)",
                    out.topic
                );
            }
            if h.gripper == GripperBackend::Franka {
                bail!(
                    "section `[hardware]`: arm = \"ros2\" with gripper = \"franka\": the Franka Hand is on a Franka arm; use gripper = \"robotiq\""
                );
            }
            if h.gripper == GripperBackend::Sim {
                bail!(
                    "section `[hardware]`: arm = \"ros2\" with gripper = \"sim\": the simulated hand is on the simulated arm; use gripper = \"robotiq\" (on a UR's tool flange: RTU over TCP to the robot's RS485 URCap, port 54321)"
                );
            }
        }
        if h.arm == ArmBackend::Franka && self.robot.model == RobotModel::Ur5e {
            bail!("field `robot.model`: \"ur5e\" with hardware.arm = \"franka\": a Franka is a panda or an fr3");
        }
        if h.arm == ArmBackend::Sim && self.robot.model.robot().dof() != condex_motion::DOF {
            bail!(
                "field `robot.model`: \"{}\" with hardware.arm = \"sim\": the simulated arm is a seven-joint Franka (panda or fr3); a {}-joint arm runs through its driver (arm = \"ros2\")",
                self.robot.model,
                self.robot.model.robot().dof()
            );
        }
        if let condex_motion::PlaceTarget::Joints { q_rad } = &self.trajectory.motion.place {
            let robot = self.robot.model.robot();
            if !robot.within_limits(q_rad) {
                bail!(
                    "field `trajectory.motion.place.q_rad`: {q_rad:?} is outside the {}'s joint limits (the default place is a Franka posture; for another arm give a pose: kind = \"pose\", xyz_m, rpy_rad)",
                    self.robot.model
                );
            }
        }
        if matches!(h.camera, CameraBackend::Realsense | CameraBackend::Ros2) && h.arm == ArmBackend::Sim {
            bail!(
                "section `[hardware]`: camera = \"{}\" with arm = \"sim\": the simulated arm grasps the simulated world, which a real camera does not see; use camera = \"sim\", or a real arm",
                if h.camera == CameraBackend::Ros2 { "ros2" } else { "realsense" }
            );
        }
        match h.robotiq.as_ref().filter(|_| h.gripper == GripperBackend::Robotiq) {
            None if h.gripper == GripperBackend::Robotiq => bail!(
                "section `[hardware.robotiq]` is missing: gripper = \"robotiq\" needs `port`, `open_count` and `closed_count` (`condex hw check robotiq --port PORT --yes` measures the counts)"
            ),
            Some(r) => {
                r.options()?;
                condex_hw_robotiq::Calibration { open_count: r.open_count, closed_count: r.closed_count }
                    .validate()
                    .map_err(|e| anyhow::anyhow!("fields `hardware.robotiq.open_count`/`closed_count`: {e}"))?;
                if r.slave == 0 || r.slave > 247 {
                    bail!("field `hardware.robotiq.slave`: {} is not a Modbus slave id (1 to 247; 9 as shipped)", r.slave);
                }
                range("hardware.robotiq.timeout_ms", r.timeout_ms as f64, 10.0, 2000.0)?;
                let opening = h.load_sim_config()?.gripper.max_opening_m;
                if h.gripper == GripperBackend::Robotiq && opening > r.model.stroke_m() + 1e-9 {
                    bail!(
                        "section `[hardware.robotiq]`: the {} opens {:.0} mm, but the hand's geometry (the `[gripper]` of hardware.sim_config) opens {:.0} mm; give a sim config whose gripper matches this one",
                        r.model,
                        r.model.stroke_m() * 1e3,
                        opening * 1e3
                    );
                }
            }
            None => {}
        }
        if h.gripper == GripperBackend::Robotiq && h.arm == ArmBackend::Sim {
            bail!(
                "section `[hardware]`: gripper = \"robotiq\" with arm = \"sim\": the simulated arm carries the simulated hand, and the grasp outcomes would come from a gripper the simulated objects never meet; use gripper = \"sim\", or a real arm"
            );
        }
        if h.gripper == GripperBackend::Franka && h.arm == ArmBackend::Sim {
            bail!(
                "section `[hardware]`: gripper = \"franka\" with arm = \"sim\": the Franka Hand is on a Franka arm; use arm = \"franka\" or gripper = \"sim\""
            );
        }
        Ok(())
    }

    pub fn world_from_base(&self) -> Isometry3<f64> {
        let [x, y, z] = self.robot.world_from_base_translation_m;
        let [r, p, yaw] = self.robot.world_from_base_rpy_rad;
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(r, p, yaw))
    }
}

/// The top-level key of a cell config that builds on another: `inherit = "cell-franka.toml"`.
pub const INHERIT: &str = "inherit";

/// Lays `over` onto `base`: tables merge key by key, any other value replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

fn default_igml_checkpoint() -> PathBuf {
    "models/letters-igml.safetensors".into()
}

fn default_scene_change_m() -> f64 {
    0.01
}

fn default_inference() -> Inference {
    Inference::F32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_config_is_valid() {
        CellConfig::load(None).unwrap();
    }

    #[test]
    fn bad_values_and_unknown_fields_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cell.toml");
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("setpoint_timeout_ms = 100", "setpoint_timeout_ms = 0")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(e.contains("arm_control.setpoint_timeout_ms") && e.contains("cell.toml"), "{e}");
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("inference = \"auto\"", "inference = \"bf8\"")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(e.contains("grasp_planner.inference"), "{e}");
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("[sim_hw]", "[sim_hw]\nbogus = 1")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(e.contains("bogus"), "{e}");
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("policy = \"rank\"", "policy = \"best\"")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(
            e.contains("field `grasp_planner.policy`") && e.contains("best") && e.contains("cem"),
            "an unknown policy is an error, not rank: {e}"
        );
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("arm = \"sim\"", "arm = \"ur5\"")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(e.contains("field `hardware.arm`") && e.contains("ur5") && e.contains("sim"), "{e}");
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("order = [\"recorder\",", "order = [\"recorder\", \"camera\",")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(e.contains("field `launcher.order`") && e.contains("camera"), "{e}");
        std::fs::write(&p, DEFAULT_CELL_TOML.replace("grasp-planner = \"always\"", "grasp-planner = \"sometimes\"")).unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&p)).unwrap_err());
        assert!(e.contains("field `launcher.restart.grasp-planner`") && e.contains("stop-cell"), "{e}");
    }

    #[test]
    fn a_config_without_a_hardware_section_is_all_simulated() {
        let start = DEFAULT_CELL_TOML.find("[hardware]").unwrap();
        let end = DEFAULT_CELL_TOML[start..].find("\n[bus]").unwrap() + start;
        let old = format!("{}{}", &DEFAULT_CELL_TOML[..start], &DEFAULT_CELL_TOML[end..]);
        let c: CellConfig = toml::from_str(&old).unwrap();
        assert_eq!((c.hardware.arm, c.hardware.gripper, c.hardware.camera), (ArmBackend::Sim, GripperBackend::Sim, CameraBackend::Sim));
        assert!(c.hardware.sim_config.is_none());
        // The effective config written for a run reads back the same.
        let back: CellConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back.launcher.order, c.launcher.order);
        assert_eq!(back.launcher.restart, c.launcher.restart);
    }

    #[test]
    fn the_simulated_sphere_and_wrist_camera_are_checked_naming_the_field() {
        let with = |lines: &str| {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("cell.toml");
            std::fs::write(&p, DEFAULT_CELL_TOML.replacen("[sim_hw]\n", &format!("[sim_hw]\n{lines}\n"), 1)).unwrap();
            CellConfig::load(Some(&p)).map_err(|e| format!("{e:#}"))
        };
        let camera = "camera_on_tcp = { translation_m = [0.06, 0.0, -0.09], rotation_xyzw = [0.0, 0.0, 0.7071068, 0.7071068] }";
        let fixed = "calibration_sphere = { diameter_m = 0.04, center_in_base_m = [0.4, 0.05, 0.2] }";
        let held = "calibration_sphere = { diameter_m = 0.04, center_in_tcp_m = [0.0, 0.0, 0.05] }";
        let c = with(&format!("{camera}\n{fixed}")).unwrap();
        assert!(c.sim_hw.camera_on_tcp.is_some());
        assert_eq!(c.sim_hw.calibration_sphere.unwrap().place(), SpherePlace::InBase(nalgebra::Point3::new(0.4, 0.05, 0.2)));
        assert_eq!(
            with(held).unwrap().sim_hw.calibration_sphere.unwrap().place(),
            SpherePlace::OnTcp(nalgebra::Vector3::new(0.0, 0.0, 0.05))
        );
        let e = with(&format!("{camera}\n{held}")).unwrap_err();
        assert!(e.contains("sim_hw.calibration_sphere.center_in_tcp_m") && e.contains("center_in_base_m"), "{e}");
        let e = with("calibration_sphere = { diameter_m = 0.04 }").unwrap_err();
        assert!(e.contains("sim_hw.calibration_sphere") && e.contains("one of"), "{e}");
        let e = with("calibration_sphere = { diameter_m = 0.04, center_in_tcp_m = [0.0, 0.0, 0.05], center_in_base_m = [0.4, 0.0, 0.2] }")
            .unwrap_err();
        assert!(e.contains("one of"), "{e}");
        let e = with(fixed).unwrap_err();
        assert!(e.contains("sim_hw.calibration_sphere.center_in_base_m") && e.contains("camera_on_tcp"), "{e}");
        let e = with(&format!("{camera}\ncalibration_sphere = {{ diameter_m = 0.04, center_in_base_m = [400.0, 0.0, 0.2] }}")).unwrap_err();
        assert!(e.contains("sim_hw.calibration_sphere.center_in_base_m[0]"), "{e}");
        let e = with("camera_on_tcp = { translation_m = [0.06, 0.0, -0.09], rotation_xyzw = [0.0, 0.0, 0.0, 0.0] }").unwrap_err();
        assert!(e.contains("sim_hw.camera_on_tcp"), "{e}");
        let e = with("camera_on_tcp = { translation_m = [60.0, 0.0, -90.0], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }").unwrap_err();
        assert!(e.contains("sim_hw.camera_on_tcp"), "{e}");
    }

    const FRANKA_TOML: &str = include_str!("../../../config/cell-franka.toml");

    fn franka_error(text: &str) -> String {
        assert_ne!(text, FRANKA_TOML, "the test changed nothing");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cell-franka.toml");
        std::fs::write(&p, text).unwrap();
        format!("{:#}", CellConfig::load(Some(&p)).unwrap_err())
    }

    /// The Franka config with a Robotiq gripper at `section` (the `[hardware.robotiq]` body).
    fn with_robotiq(section: &str) -> String {
        FRANKA_TOML.replacen("gripper = \"franka\"", "gripper = \"robotiq\"", 1).replacen(
            "\n[bus]",
            &format!("\n[hardware.robotiq]\n{section}\n\n[bus]"),
            1,
        )
    }

    fn load_text(text: &str) -> Result<CellConfig> {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cell.toml");
        std::fs::write(&p, text).unwrap();
        CellConfig::load(Some(&p))
    }

    #[test]
    fn niceness_is_per_node_within_the_os_range() {
        let shipped = CellConfig::load(None).unwrap();
        assert_eq!(shipped.launcher.nice.get(&NodeName::Recorder), Some(&5));
        for n in [NodeName::GraspPlanner, NodeName::ArmControl, NodeName::SimHw, NodeName::Trajectory] {
            assert_eq!(shipped.launcher.nice.get(&n), None, "{n:?} keeps the launcher's niceness");
        }
        assert_eq!(shipped.sim_hw.camera_nice, 5);
        let text = include_str!("../../../config/cell.toml");
        let line = "nice = { recorder = 5 }\n";
        assert!(text.contains(line));
        let with = |other: &str| load_text(&text.replacen(line, &format!("{other}\n"), 1));
        for (bad, field) in
            [("nice = { recorder = 20 }", "launcher.nice.recorder"), ("nice = { grasp-planner = -21 }", "launcher.nice.grasp-planner")]
        {
            let e = format!("{:#}", with(bad).unwrap_err());
            assert!(e.contains(field), "{bad}: {e}");
        }
        let e = format!("{:#}", with("nice = { planner = 1 }").unwrap_err());
        assert!(e.contains("planner"), "{e}");
        let c = with("nice = { grasp-planner = -5, recorder = 19 }").unwrap();
        assert_eq!(c.launcher.nice.get(&NodeName::GraspPlanner), Some(&-5));
        assert_eq!(c.launcher.nice.get(&NodeName::Recorder), Some(&19));
        let e = format!("{:#}", load_text(&text.replacen("camera_nice = 5", "camera_nice = 20", 1)).unwrap_err());
        assert!(e.contains("sim_hw.camera_nice"), "{e}");
    }

    #[test]
    fn the_soak_config_injects_faults_and_faults_a_node_cannot_survive_are_refused() {
        let soak = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cell-soak.toml");
        let c = CellConfig::load(Some(&soak)).unwrap();
        let f = c.launcher.faults.as_ref().expect("the soak injects faults");
        assert_eq!(f.kinds, [condex_msgs::FaultKind::Kill, condex_msgs::FaultKind::Stall]);
        assert!(!c.recorder.topics.contains(&"raw_depth".to_string()), "a long soak records no frames");
        assert!(CellConfig::load(None).unwrap().launcher.faults.is_none(), "the cell injects none by default");
        let with = |faults: &str, extra: &str| {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("cell.toml");
            std::fs::write(&p, format!("inherit = {:?}\n{extra}\n[launcher.faults]\nseed = 1\n{faults}\n", soak.display().to_string()))
                .unwrap();
            CellConfig::load(Some(&p)).map_err(|e| format!("{e:#}"))
        };
        let base = "interval_s = [5.0, 10.0]\nstall_ms = [10, 100]";
        let ok = with(&format!("{base}\nkinds = [\"stall\", \"estop\"]\nnodes = [\"arm-control\"]"), "").unwrap();
        let f = ok.launcher.faults.unwrap();
        assert_eq!(f.kinds_for(NodeName::ArmControl, &ok.launcher.restart), [condex_msgs::FaultKind::Stall]);
        for (faults, extra, named) in [
            ("kinds = [\"kill\"]\nnodes = [\"arm-control\"]", "", "launcher.faults.nodes[0]"),
            ("kinds = [\"kill\"]\nnodes = [\"trajectory\", \"trajectory\"]", "", "listed twice"),
            ("kinds = []\nnodes = [\"trajectory\"]", "", "launcher.faults.kinds"),
            ("kinds = [\"stall\"]\nnodes = []", "", "launcher.faults.nodes"),
            ("kinds = [\"explode\"]\nnodes = [\"trajectory\"]", "", "explode"),
            (
                "kinds = [\"estop\"]\nnodes = []",
                "[hardware]\narm = \"franka\"\n[hardware.franka]\nhost = \"127.0.0.1\"",
                "the simulated arm",
            ),
            (
                "kinds = [\"stall\"]\nnodes = [\"arm-control\"]",
                "[hardware]\narm = \"franka\"\n[hardware.franka]\nhost = \"127.0.0.1\"",
                "a real arm must not lose its controller",
            ),
            ("kinds = [\"stall\"]\nnodes = [\"trajectory\"]", "[recorder]\ntopics = [\"arm_state\"]", "add \"faults\""),
        ] {
            let e = with(&format!("{base}\n{faults}"), extra).unwrap_err();
            assert!(e.contains(named), "{faults}: {e}");
        }
        let e = with("interval_s = [10.0, 5.0]\nstall_ms = [10, 100]\nkinds = [\"stall\"]\nnodes = [\"trajectory\"]", "").unwrap_err();
        assert!(e.contains("launcher.faults.interval_s[1]"), "{e}");
        let e = with(
            "interval_s = [5.0, 10.0]\nstall_ms = [10, 40000]\nkinds = [\"stall\"]\nnodes = [\"trajectory\"]",
            "[launcher]\nstall_timeout_s = 60",
        )
        .unwrap_err();
        assert!(e.contains("launcher.stall_timeout_s"), "{e}");
    }

    #[test]
    fn the_ur_robotiq_realsense_config_inherits_the_ur_config_and_picks_the_realsense() {
        let c = CellConfig::load(Some(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cell-ur-robotiq-realsense.toml"))).unwrap();
        assert_eq!(
            (c.hardware.arm, c.hardware.gripper, c.hardware.camera),
            (ArmBackend::Ros2, GripperBackend::Robotiq, CameraBackend::Realsense)
        );
        assert_eq!(c.robot.model, RobotModel::Ur5e);
        assert!(c.hardware.robotiq.as_ref().unwrap().port.ends_with(":54321"), "the gripper through the UR's RS485 URCap");
        assert_eq!(c.calibration.camera, Path::new("calibration/realsense.toml"));
        assert!(c.ros2.is_some(), "the arm's driver is on ROS 2");
    }

    #[test]
    fn the_franka_realsense_config_inherits_the_franka_config_and_picks_the_realsense() {
        let c = CellConfig::load(Some(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/cell-franka-realsense.toml"))).unwrap();
        assert_eq!(
            (c.hardware.arm, c.hardware.gripper, c.hardware.camera),
            (ArmBackend::Franka, GripperBackend::Franka, CameraBackend::Realsense)
        );
        let r = c.hardware.realsense.as_ref().unwrap();
        assert_eq!((r.width, r.height, r.fps, r.serial.as_deref()), (640, 480, 30, None));
        // The rest is cell-franka.toml's, [calibration] merged key by key.
        let franka = load_text(FRANKA_TOML).unwrap();
        assert_eq!(c.hardware.franka.as_ref().unwrap().host, franka.hardware.franka.as_ref().unwrap().host);
        assert_eq!(c.arm_control.rate_hz, franka.arm_control.rate_hz);
        assert_eq!(c.calibration.camera, Path::new("calibration/realsense.toml"));
        assert_eq!(c.robot.model, franka.robot.model);
    }

    #[test]
    fn an_inherited_config_merges_tables_and_names_the_file_of_an_error() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("base.toml"), FRANKA_TOML).unwrap();
        let child = |body: &str| {
            let p = dir.path().join("site.toml");
            std::fs::write(&p, format!("inherit = \"base.toml\"\n{body}")).unwrap();
            CellConfig::load(Some(&p))
        };
        let c = child("[bus]\nnamespace = \"site3\"").unwrap();
        assert_eq!(c.bus.namespace, "site3");
        assert_eq!(c.hardware.arm, ArmBackend::Franka);
        let e = format!("{:#}", child("[bus]\nnamespace = \"site3\"\nbogus = 1").unwrap_err());
        assert!(e.contains("site.toml") && e.contains("bogus"), "{e}");
        let e = format!("{:#}", child("[hardware]\ncamera = \"realsense\"\n[hardware.realsense]\nfps = 31").unwrap_err());
        assert!(e.contains("hardware.realsense.fps"), "{e}");
        std::fs::write(dir.path().join("loop.toml"), "inherit = \"loop.toml\"").unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&dir.path().join("loop.toml"))).unwrap_err());
        assert!(e.contains("more than 8 files deep"), "{e}");
        std::fs::write(dir.path().join("orphan.toml"), "inherit = \"missing.toml\"").unwrap();
        let e = format!("{:#}", CellConfig::load(Some(&dir.path().join("orphan.toml"))).unwrap_err());
        assert!(e.contains("orphan.toml") && e.contains("missing.toml"), "{e}");
    }

    #[test]
    fn a_realsense_camera_is_refused_on_the_simulated_arm_or_with_bad_fields() {
        let e = |t: &str| format!("{:#}", load_text(t).unwrap_err());
        let rs = FRANKA_TOML.replacen("camera = \"sim\"", "camera = \"realsense\"", 1);
        assert!(e(&rs).contains("section `[hardware.realsense]` is missing"), "{}", e(&rs));
        let with = |section: &str| rs.replacen("\n[bus]", &format!("\n[hardware.realsense]\n{section}\n\n[bus]"), 1);
        assert!(load_text(&with("")).is_ok());
        assert!(e(&with("width = 1280\nheight = 720")).contains("hardware.realsense.width"));
        assert!(e(&with("serial = \"1\"\nplayback = \"x.db3\"")).contains("not both"));
        assert!(e(&with("playback = \"/nonexistent.db3\"")).contains("hardware.realsense.playback"));
        assert!(e(&with("filters = [\"median\"]")).contains("median"));
        assert!(e(&with("hole_filling_mode = 3")).contains("hole_filling_mode"));
        let on_sim = with("").replacen("arm = \"franka\"", "arm = \"sim\"", 1).replacen("gripper = \"franka\"", "gripper = \"sim\"", 1);
        assert!(e(&on_sim).contains("camera = \"realsense\" with arm = \"sim\""), "{}", e(&on_sim));
    }

    #[test]
    fn a_robotiq_gripper_is_configured_or_refused_by_field() {
        let ok = "port = \"/dev/ttyUSB0\"\nopen_count = 3\nclosed_count = 228";
        let c = load_text(&with_robotiq(ok)).unwrap();
        assert_eq!(c.hardware.gripper, GripperBackend::Robotiq);
        let r = c.hardware.robotiq.as_ref().unwrap();
        assert_eq!((r.slave, r.timeout_ms, r.model), (9, 100, condex_hw_robotiq::Model::TwoF85));
        assert_eq!(r.options().unwrap().port, condex_hw_robotiq::Port::Serial("/dev/ttyUSB0".into()));
        let tcp = load_text(&with_robotiq(&format!("{ok}\nport = \"tcp://10.0.0.5:54321\"").replacen("port = \"/dev/ttyUSB0\"\n", "", 1)))
            .unwrap();
        assert_eq!(tcp.hardware.robotiq.unwrap().options().unwrap().port, condex_hw_robotiq::Port::Tcp("10.0.0.5:54321".into()));

        let e = |t: &str| format!("{:#}", load_text(t).unwrap_err());
        let missing = FRANKA_TOML.replacen("gripper = \"franka\"", "gripper = \"robotiq\"", 1);
        assert!(e(&missing).contains("section `[hardware.robotiq]` is missing"), "{}", e(&missing));
        let bad_port = e(&with_robotiq("port = \"ttyUSB0\"\nopen_count = 3\nclosed_count = 228"));
        assert!(bad_port.contains("hardware.robotiq.port"), "{bad_port}");
        let bad_counts = e(&with_robotiq("port = \"/dev/ttyUSB0\"\nopen_count = 200\nclosed_count = 100"));
        assert!(bad_counts.contains("open_count") && bad_counts.contains("hw check robotiq"), "{bad_counts}");
        let bad_slave = e(&with_robotiq(&format!("{ok}\nslave = 0")));
        assert!(bad_slave.contains("hardware.robotiq.slave"), "{bad_slave}");
        let no_counts = e(&with_robotiq("port = \"/dev/ttyUSB0\""));
        assert!(no_counts.contains("open_count"), "{no_counts}");
        let on_sim = e(&with_robotiq(ok).replacen("arm = \"franka\"", "arm = \"sim\"", 1));
        assert!(on_sim.contains("gripper = \"robotiq\" with arm = \"sim\""), "{on_sim}");
    }

    #[test]
    fn the_franka_config_is_valid_and_picks_the_fr3_and_its_hand() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("cell-franka.toml");
        std::fs::write(&p, FRANKA_TOML).unwrap();
        let c = CellConfig::load(Some(&p)).unwrap();
        assert_eq!((c.hardware.arm, c.hardware.gripper), (ArmBackend::Franka, GripperBackend::Franka));
        assert_eq!(c.robot.model, RobotModel::Fr3);
        let f = c.hardware.franka.as_ref().unwrap();
        assert_eq!((f.host.as_str(), f.realtime), ("172.16.0.2", condex_hw_franka::Realtime::Enforce));
        assert!(c.trajectory.motion.joint_scale.acceleration < 0.8, "within the enforcer's share on a Franka");
        assert!(c.hardware.needs_sim_hw(), "the camera is still the simulated one");
        // The embedded cell is the Panda's, and reads back its model.
        assert_eq!(CellConfig::load(None).unwrap().robot.model, RobotModel::Panda);
    }

    #[test]
    fn a_franka_cell_it_cannot_run_is_refused_naming_the_section() {
        let start = FRANKA_TOML.find("\n[hardware.franka]").unwrap();
        let end = FRANKA_TOML[start..].find("\n[bus]").unwrap() + start;
        let e = franka_error(&format!("{}{}", &FRANKA_TOML[..start], &FRANKA_TOML[end..]));
        assert!(e.contains("[hardware.franka]") && e.contains("host"), "{e}");
        let e = franka_error(&FRANKA_TOML.replace("[arm_control]\nrate_hz = 1000.0", "[arm_control]\nrate_hz = 500.0"));
        assert!(e.contains("arm_control.rate_hz") && e.contains("1000"), "{e}");
        let e = franka_error(&FRANKA_TOML.replace("arm = \"franka\"", "arm = \"sim\""));
        assert!(e.contains("gripper = \"franka\" with arm = \"sim\""), "{e}");
        let e = franka_error(&FRANKA_TOML.replace("gripper = \"franka\"", "gripper = \"sim\""));
        assert!(e.contains("arm = \"franka\" with gripper = \"sim\""), "{e}");
        let e = franka_error(&FRANKA_TOML.replace("acceleration = 0.2,", "acceleration = 0.9,"));
        assert!(e.contains("trajectory.motion.joint_scale.acceleration") && e.contains("0.8"), "{e}");
        let e = franka_error(&FRANKA_TOML.replace("model = \"fr3\"", "model = \"ur5\""));
        assert!(e.contains("robot.model") || e.contains("ur5"), "{e}");
        let e = franka_error(&FRANKA_TOML.replace("realtime = \"enforce\"", "realtime = \"sometimes\""));
        assert!(e.contains("hardware.franka.realtime") || e.contains("sometimes"), "{e}");
    }
}
