//! `[ros2]`: how the cell joins a lab's ROS 2 system over rmw_zenoh (`condex-ros2`): the
//! router, the domain, the node's name, and what crosses, each topic with its rate and QoS.

use anyhow::{Result, bail};
use condex_ros2::{Connection, Durability, History, Mode, NodeInfo, Qos, Reliability};
use serde::{Deserialize, Serialize};
use std::time::Duration;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModeConfig {
    #[default]
    Peer,
    Client,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReliabilityConfig {
    #[default]
    Reliable,
    BestEffort,
}

/// One topic condex publishes: its name, at most how often, and its QoS (volatile, keep
/// last `depth`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Topic {
    /// Absolute (`/joint_states`) or relative to `namespace` (`camera/depth/image`).
    pub topic: String,
    pub max_rate_hz: f64,
    #[serde(default)]
    pub reliability: ReliabilityConfig,
    pub depth: u32,
}

impl Ros2Topic {
    pub fn qos(&self) -> Qos {
        Qos {
            reliability: match self.reliability {
                ReliabilityConfig::Reliable => Reliability::Reliable,
                ReliabilityConfig::BestEffort => Reliability::BestEffort,
            },
            durability: Durability::Volatile,
            history: History::KeepLast(self.depth),
        }
    }
}

/// What goes out, each absent one not published (no `[ros2.out]` at all: [`Ros2Out::standard`]).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Out {
    /// `sensor_msgs/JointState` from `arm/state`.
    pub joint_states: Option<Ros2Topic>,
    /// `tf2_msgs/TFMessage`: base to TCP and base to camera, from `arm/state` and the hand-eye
    /// calibration.
    pub tf: Option<Ros2Topic>,
    /// `sensor_msgs/Image` 32FC1 (meters) from `camera/depth`.
    pub depth_image: Option<Ros2Topic>,
    /// `sensor_msgs/CameraInfo` with each depth image.
    pub camera_info: Option<Ros2Topic>,
    /// `visualization_msgs/MarkerArray` of `grasp/candidates`: an arrow per candidate
    /// (approach, colored red to green by quality), the chosen one blue.
    pub grasp_markers: Option<Ros2Topic>,
    /// `condex_msgs/GraspOutcome` of `grasp/outcome`.
    pub grasp_outcome: Option<Ros2Topic>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Config {
    /// ROS_DOMAIN_ID: 0..=232.
    pub domain_id: u32,
    /// The node's namespace (`/` or `/a/b`) and name, as `ros2 node list` shows them.
    pub namespace: String,
    pub node_name: String,
    #[serde(default)]
    pub mode: ModeConfig,
    /// The lab's zenoh router (`rmw_zenohd` listens on tcp/localhost:7447).
    pub connect: Vec<String>,
    /// A peer's own endpoints, for the other peers the router tells it of.
    #[serde(default = "default_listen")]
    pub listen: Vec<String>,
    #[serde(default = "default_connect_timeout_s")]
    pub connect_timeout_s: f64,
    /// TLS with mutual authentication to the router (`[ros2.tls]`; the endpoints are then
    /// `tls/HOST:PORT`): absent, plain TCP.
    #[serde(default)]
    pub tls: Option<condex_link::TlsConfig>,
    /// The TF frames condex names: the TCP and the depth camera's optical frame (the base is
    /// the robot model's base link). Names of condex's own, so they never clash with a
    /// robot_state_publisher's or a camera driver's frames.
    #[serde(default = "default_tcp_frame")]
    pub tcp_frame: String,
    #[serde(default = "default_camera_frame")]
    pub camera_frame: String,
    /// At most this many candidates drawn (the best first).
    #[serde(default = "default_max_markers")]
    pub max_markers: usize,
    #[serde(default = "Ros2Out::standard")]
    pub out: Ros2Out,
}

impl Ros2Out {
    /// Every topic, as config/ros2.toml lists them.
    pub fn standard() -> Self {
        let t = |topic: &str, max_rate_hz, reliability, depth| Some(Ros2Topic { topic: topic.into(), max_rate_hz, reliability, depth });
        use ReliabilityConfig::{BestEffort, Reliable};
        Self {
            joint_states: t("/joint_states", 50.0, Reliable, 10),
            tf: t("/tf", 50.0, Reliable, 100),
            depth_image: t("condex/depth/image", 10.0, BestEffort, 5),
            camera_info: t("condex/depth/camera_info", 10.0, BestEffort, 5),
            grasp_markers: t("condex/grasp_candidates", 10.0, Reliable, 1),
            grasp_outcome: t("condex/grasp_outcome", 100.0, Reliable, 32),
        }
    }
}

fn default_listen() -> Vec<String> {
    vec!["tcp/localhost:0".into()]
}
fn default_connect_timeout_s() -> f64 {
    5.0
}
fn default_tcp_frame() -> String {
    "condex_tcp".into()
}
fn default_camera_frame() -> String {
    "condex_camera_optical".into()
}
fn default_max_markers() -> usize {
    50
}

impl Ros2Config {
    pub fn node_info(&self) -> Result<NodeInfo> {
        NodeInfo::new(self.domain_id, &self.namespace, &self.node_name).map_err(|e| anyhow::anyhow!("section `[ros2]`: {e}"))
    }

    pub fn connection(&self) -> Connection {
        Connection {
            mode: match self.mode {
                ModeConfig::Peer => Mode::Peer,
                ModeConfig::Client => Mode::Client,
            },
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            connect_timeout: Duration::from_secs_f64(self.connect_timeout_s),
            tls: self.tls.clone(),
        }
    }

    /// Every (field, topic) that goes out.
    pub fn topics(&self) -> Vec<(&'static str, &Ros2Topic)> {
        let o = &self.out;
        [
            ("joint_states", &o.joint_states),
            ("tf", &o.tf),
            ("depth_image", &o.depth_image),
            ("camera_info", &o.camera_info),
            ("grasp_markers", &o.grasp_markers),
            ("grasp_outcome", &o.grasp_outcome),
        ]
        .into_iter()
        .filter_map(|(n, t)| t.as_ref().map(|t| (n, t)))
        .collect()
    }

    pub fn validate(&self) -> Result<()> {
        let info = self.node_info()?;
        if self.connect.is_empty() {
            bail!("field `ros2.connect`: give the zenoh router, e.g. [\"tcp/localhost:7447\"]");
        }
        for (name, list) in [("connect", &self.connect), ("listen", &self.listen)] {
            for (i, e) in list.iter().enumerate() {
                condex_link::check_endpoint(e, self.tls.is_some()).map_err(|m| anyhow::anyhow!("field `ros2.{name}[{i}]`: {m}"))?;
            }
        }
        if let Some(t) = &self.tls {
            t.validate("ros2.tls")?;
            // A peer dials the peers the router tells it of, and a dialing TLS side trusts the
            // public web CAs besides the lab's (zenoh 1.10's TLS client): with TLS, the link
            // goes through the configured router alone.
            if self.mode != ModeConfig::Client {
                bail!(
                    "field `ros2.mode`: with [ros2.tls] give \"client\" (everything through the configured router, which checks every peer's certificate)"
                );
            }
        }
        if !(self.connect_timeout_s.is_finite() && (0.1..=600.0).contains(&self.connect_timeout_s)) {
            bail!("field `ros2.connect_timeout_s`: {} is not in [0.1, 600]", self.connect_timeout_s);
        }
        for (field, frame) in [("tcp_frame", &self.tcp_frame), ("camera_frame", &self.camera_frame)] {
            if frame.is_empty() || !frame.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/') {
                bail!("field `ros2.{field}`: {frame:?} is not a TF frame name (letters, digits, '_', '/')");
            }
        }
        if !(1..=512).contains(&self.max_markers) {
            bail!("field `ros2.max_markers`: {} is not in 1..=512", self.max_markers);
        }
        for (field, t) in self.topics() {
            info.resolve(&t.topic).map_err(|e| anyhow::anyhow!("field `ros2.out.{field}.topic`: {e}"))?;
            if !(t.max_rate_hz.is_finite() && (0.01..=1000.0).contains(&t.max_rate_hz)) {
                bail!("field `ros2.out.{field}.max_rate_hz`: {} is not in [0.01, 1000]", t.max_rate_hz);
            }
            if !(1..=1000).contains(&t.depth) {
                bail!("field `ros2.out.{field}.depth`: {} is not in 1..=1000", t.depth);
            }
        }
        if self.out.camera_info.is_some() && self.out.depth_image.is_none() {
            bail!("field `ros2.out.camera_info`: the camera info goes with each depth image; give `ros2.out.depth_image` too");
        }
        Ok(())
    }
}

/// `[hardware.ros2_camera]`: the topics of the camera's ROS 2 driver, for `camera = "ros2"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2CameraConfig {
    /// `sensor_msgs/Image` depth, 16UC1 (mm) or 32FC1 (m): realsense2_camera's
    /// `/camera/camera/depth/image_rect_raw` by default.
    #[serde(default = "default_image_topic")]
    pub image_topic: String,
    /// Its `sensor_msgs/CameraInfo`: the intrinsics.
    #[serde(default = "default_info_topic")]
    pub camera_info_topic: String,
    /// The subscription's QoS as its liveliness token advertises it (rmw_zenoh matches no QoS:
    /// any publisher on the topic reaches it); `depth` is how many frames may wait.
    #[serde(default = "default_best_effort")]
    pub reliability: ReliabilityConfig,
    #[serde(default = "default_camera_depth")]
    pub depth: u32,
    /// camera-ingest's node name on the ROS 2 graph (in `[ros2]`'s namespace).
    #[serde(default = "default_camera_node")]
    pub node_name: String,
    /// How long camera-ingest waits for the first camera info at start.
    #[serde(default = "default_camera_start_s")]
    pub start_timeout_s: f64,
}

fn default_image_topic() -> String {
    "/camera/camera/depth/image_rect_raw".into()
}
fn default_info_topic() -> String {
    "/camera/camera/depth/camera_info".into()
}
fn default_best_effort() -> ReliabilityConfig {
    ReliabilityConfig::BestEffort
}
fn default_camera_depth() -> u32 {
    5
}
fn default_camera_node() -> String {
    "condex_camera_ingest".into()
}
fn default_camera_start_s() -> f64 {
    10.0
}

impl Default for Ros2CameraConfig {
    fn default() -> Self {
        Self {
            image_topic: default_image_topic(),
            camera_info_topic: default_info_topic(),
            reliability: default_best_effort(),
            depth: default_camera_depth(),
            node_name: default_camera_node(),
            start_timeout_s: default_camera_start_s(),
        }
    }
}

impl Ros2CameraConfig {
    pub fn validate(&self, ros2: &NodeInfo) -> Result<()> {
        for (field, topic) in [("image_topic", &self.image_topic), ("camera_info_topic", &self.camera_info_topic)] {
            ros2.resolve(topic).map_err(|e| anyhow::anyhow!("field `hardware.ros2_camera.{field}`: {e}"))?;
        }
        NodeInfo::new(ros2.domain_id, &ros2.namespace, &self.node_name)
            .map_err(|e| anyhow::anyhow!("field `hardware.ros2_camera.node_name`: {e}"))?;
        if !(1..=100).contains(&self.depth) {
            bail!("field `hardware.ros2_camera.depth`: {} is not in 1..=100", self.depth);
        }
        if !(self.start_timeout_s.is_finite() && (0.1..=600.0).contains(&self.start_timeout_s)) {
            bail!("field `hardware.ros2_camera.start_timeout_s`: {} is not in [0.1, 600]", self.start_timeout_s);
        }
        Ok(())
    }

    pub fn options(&self, ros2: &Ros2Config) -> Result<condex_hw_ros2::CameraOptions> {
        let node = NodeInfo::new(ros2.domain_id, &ros2.namespace, &self.node_name).map_err(|e| anyhow::anyhow!("{e}"))?;
        let qos = Ros2Topic { topic: String::new(), max_rate_hz: 1.0, reliability: self.reliability, depth: self.depth }.qos();
        Ok(condex_hw_ros2::CameraOptions {
            connection: ros2.connection(),
            node,
            image_topic: self.image_topic.clone(),
            info_topic: self.camera_info_topic.clone(),
            qos,
            start_timeout: Duration::from_secs_f64(self.start_timeout_s),
        })
    }
}

/// `[hardware.ros2_arm]`: the arm's ROS 2 driver (ur_robot_driver's topics by default) and
/// how condex watches the motions it hands the controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2ArmConfig {
    /// `sensor_msgs/JointState`: the joint_state_broadcaster's `/joint_states`.
    #[serde(default = "default_joint_states_topic")]
    pub joint_states_topic: String,
    /// The controller's `trajectory_msgs/JointTrajectory` input:
    /// `/scaled_joint_trajectory_controller/joint_trajectory` (ur_robot_driver's default
    /// controller); `/joint_trajectory_controller/joint_trajectory` for a plain one.
    #[serde(default = "default_trajectory_topic")]
    pub trajectory_topic: String,
    /// `std_msgs/Float64` speed scaling in percent (ur_robot_driver's
    /// speed_scaling_state_broadcaster); `""` for a controller that does not scale.
    #[serde(default = "default_speed_scaling_topic")]
    pub speed_scaling_topic: String,
    /// The controller's update rate (ur_robot_driver: 500 Hz): one trajectory point a period.
    #[serde(default = "default_controller_rate_hz")]
    pub controller_rate_hz: f64,
    /// arm-control's node name on the ROS 2 graph (in `[ros2]`'s namespace).
    #[serde(default = "default_arm_node")]
    pub node_name: String,
    /// How long arm-control waits for the first joint state at start.
    #[serde(default = "default_arm_start_s")]
    pub start_timeout_s: f64,
    /// How far any joint may be from the motion before the arm is stopped and faulted, rad.
    #[serde(default = "default_tracking_tolerance_rad")]
    pub tracking_tolerance_rad: f64,
    /// How far the joint states may lag the motion, ms.
    #[serde(default = "default_max_lag_ms")]
    pub max_lag_ms: u64,
    /// How long the arm may take to stand on the motion's end, ms.
    #[serde(default = "default_settle_timeout_ms")]
    pub settle_timeout_ms: u64,
}

fn default_tracking_tolerance_rad() -> f64 {
    condex_control::MotionWatch::default().tracking_tolerance_rad
}
fn default_max_lag_ms() -> u64 {
    condex_control::MotionWatch::default().max_lag_ms
}
fn default_settle_timeout_ms() -> u64 {
    condex_control::MotionWatch::default().settle_timeout_ms
}

fn default_joint_states_topic() -> String {
    "/joint_states".into()
}
fn default_trajectory_topic() -> String {
    "/scaled_joint_trajectory_controller/joint_trajectory".into()
}
fn default_speed_scaling_topic() -> String {
    "/speed_scaling_state_broadcaster/speed_scaling".into()
}
fn default_controller_rate_hz() -> f64 {
    500.0
}
fn default_arm_node() -> String {
    "condex_arm_control".into()
}
fn default_arm_start_s() -> f64 {
    10.0
}

impl Default for Ros2ArmConfig {
    fn default() -> Self {
        Self {
            joint_states_topic: default_joint_states_topic(),
            trajectory_topic: default_trajectory_topic(),
            speed_scaling_topic: default_speed_scaling_topic(),
            controller_rate_hz: default_controller_rate_hz(),
            node_name: default_arm_node(),
            start_timeout_s: default_arm_start_s(),
            tracking_tolerance_rad: default_tracking_tolerance_rad(),
            max_lag_ms: default_max_lag_ms(),
            settle_timeout_ms: default_settle_timeout_ms(),
        }
    }
}

impl Ros2ArmConfig {
    /// How arm-control watches the motions.
    pub fn watch(&self) -> condex_control::MotionWatch {
        condex_control::MotionWatch {
            tracking_tolerance_rad: self.tracking_tolerance_rad,
            max_lag_ms: self.max_lag_ms,
            settle_timeout_ms: self.settle_timeout_ms,
        }
    }

    pub fn validate(&self, ros2: &NodeInfo) -> Result<()> {
        let topics = [("joint_states_topic", &self.joint_states_topic), ("trajectory_topic", &self.trajectory_topic)];
        let scaling = Some(("speed_scaling_topic", &self.speed_scaling_topic)).filter(|(_, t)| !t.is_empty());
        for (field, topic) in topics.into_iter().chain(scaling) {
            ros2.resolve(topic).map_err(|e| anyhow::anyhow!("field `hardware.ros2_arm.{field}`: {e}"))?;
        }
        NodeInfo::new(ros2.domain_id, &ros2.namespace, &self.node_name)
            .map_err(|e| anyhow::anyhow!("field `hardware.ros2_arm.node_name`: {e}"))?;
        let range = |field: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(anyhow::anyhow!("field `hardware.ros2_arm.{field}`: {v} is not in [{lo}, {hi}]"))
            }
        };
        range("controller_rate_hz", self.controller_rate_hz, 10.0, 1000.0)?;
        range("start_timeout_s", self.start_timeout_s, 0.1, 600.0)?;
        range("tracking_tolerance_rad", self.tracking_tolerance_rad, 0.005, 0.3)?;
        range("max_lag_ms", self.max_lag_ms as f64, 1.0, 1000.0)?;
        range("settle_timeout_ms", self.settle_timeout_ms as f64, 10.0, 60_000.0)?;
        Ok(())
    }

    pub fn options(&self, ros2: &Ros2Config, robot: &condex_motion::Robot) -> Result<condex_hw_ros2::ArmOptions> {
        let joint_names = robot.joint_names();
        let node = NodeInfo::new(ros2.domain_id, &ros2.namespace, &self.node_name).map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(condex_hw_ros2::ArmOptions {
            connection: ros2.connection(),
            node,
            joint_names: joint_names.to_vec(),
            velocity_limits: robot.limits().velocity,
            joint_states_topic: self.joint_states_topic.clone(),
            trajectory_topic: self.trajectory_topic.clone(),
            speed_scaling_topic: Some(self.speed_scaling_topic.clone()).filter(|t| !t.is_empty()),
            controller_rate_hz: self.controller_rate_hz,
            qos: Qos::reliable(10),
            start_timeout: Duration::from_secs_f64(self.start_timeout_s),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CellConfig;
    use std::path::Path;

    fn repo(p: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(p)
    }

    #[test]
    fn config_ros2_toml_lists_the_standard_topics() {
        let c = CellConfig::load(Some(&repo("config/ros2.toml"))).unwrap();
        let r = c.ros2.unwrap();
        assert_eq!(r.out, Ros2Out::standard(), "config/ros2.toml and Ros2Out::standard say the same");
        assert_eq!(r.connect, ["tcp/localhost:7447"]);
        assert_eq!(r.node_info().unwrap().name, "condex");
    }

    #[test]
    fn bad_values_name_their_field() {
        let base = CellConfig::load(Some(&repo("config/ros2.toml"))).unwrap().ros2.unwrap();
        type Edit = Box<dyn Fn(&mut Ros2Config)>;
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|c| c.node_name = "9lives".into()), "node name"),
            (Box::new(|c| c.namespace = "lab".into()), "namespace"),
            (Box::new(|c| c.domain_id = 300), "domain id"),
            (Box::new(|c| c.connect = vec!["localhost:7447".into()]), "ros2.connect[0]"),
            (Box::new(|c| c.out.tf.as_mut().unwrap().max_rate_hz = 0.0), "ros2.out.tf.max_rate_hz"),
            (Box::new(|c| c.out.joint_states.as_mut().unwrap().topic = "/joint states".into()), "ros2.out.joint_states.topic"),
            (Box::new(|c| c.out.depth_image = None), "ros2.out.camera_info"),
            (Box::new(|c| c.tcp_frame = "a b".into()), "ros2.tcp_frame"),
        ];
        for (edit, field) in cases {
            let mut c = base.clone();
            edit(&mut c);
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{field}: {e}");
        }
    }

    #[test]
    fn with_tls_the_endpoints_are_tls_and_the_link_goes_through_the_router() {
        let dir = tempfile::tempdir().unwrap();
        let pem = |name: &str, kind: &str| {
            let p = dir.path().join(name);
            std::fs::write(&p, format!("-----BEGIN {kind}-----\nMIIB\n-----END {kind}-----\n")).unwrap();
            p
        };
        let mut c = CellConfig::load(Some(&repo("config/ros2.toml"))).unwrap().ros2.unwrap();
        c.tls = Some(condex_link::TlsConfig {
            root_ca_certificate: pem("ca.pem", "CERTIFICATE"),
            certificate: pem("cell.pem", "CERTIFICATE"),
            private_key: pem("cell.key", "PRIVATE KEY"),
        });
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("ros2.connect[0]") && e.contains("plaintext"), "{e}");
        c.connect = vec!["tls/robot.lab:7447".into()];
        c.listen = vec![];
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("ros2.mode") && e.contains("client"), "{e}");
        c.mode = ModeConfig::Client;
        c.validate().unwrap();
        c.connect = vec!["tls/robot.lab:7447#enable_mtls=false".into()];
        assert!(c.validate().unwrap_err().to_string().contains("override"));
    }

    #[test]
    fn a_ros2_camera_needs_the_ros2_section_and_a_real_arm() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: String| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let franka = repo("config/cell-franka.toml");
        let no_ros2 = write("a.toml", format!("inherit = {:?}\n[hardware]\ncamera = \"ros2\"\n", franka.to_str().unwrap()));
        let e = format!("{:#}", CellConfig::load(Some(&no_ros2)).unwrap_err());
        assert!(e.contains("section `[ros2]` is missing"), "{e}");
        let sim_arm =
            write("b.toml", format!("inherit = {:?}\n[hardware]\ncamera = \"ros2\"\n", repo("config/ros2.toml").to_str().unwrap()));
        let e = format!("{:#}", CellConfig::load(Some(&sim_arm)).unwrap_err());
        assert!(e.contains("camera = \"ros2\" with arm = \"sim\""), "{e}");
        let ok = CellConfig::load(Some(&repo("config/cell-franka-ros2.toml"))).unwrap();
        assert_eq!(ok.ros2.unwrap().out, Ros2Out::standard(), "no [ros2.out]: every topic");
        assert_eq!(ok.hardware.ros2_camera.unwrap_or_default().image_topic, "/camera/camera/depth/image_rect_raw");
    }

    #[test]
    fn the_ur_cell_loads_and_bad_ros2_arm_combinations_name_their_field() {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: String| {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            p
        };
        let ur = CellConfig::load(Some(&repo("config/cell-ur-ros2.toml"))).unwrap();
        assert_eq!(ur.robot.model, condex_motion::RobotModel::Ur5e);
        assert!(ur.hardware.arm.takes_whole_motions());
        assert!(!ur.hardware.needs_sim_hw(), "arm, gripper and camera are real");
        assert_eq!(ur.ros2.as_ref().unwrap().out.joint_states, None, "the driver publishes /joint_states");
        let arm = ur.hardware.ros2_arm.clone().unwrap();
        assert_eq!(arm, Ros2ArmConfig::default(), "the file spells out the defaults");
        let ur_path = repo("config/cell-ur-ros2.toml");
        let on = |extra: &str| {
            let p = write("x.toml", format!("inherit = {:?}\n{extra}", ur_path.to_str().unwrap()));
            format!("{:#}", CellConfig::load(Some(&p)).unwrap_err())
        };
        // A partial section takes the other fields' defaults; an unknown field is an error.
        let partial = write("p.toml", format!("inherit = {:?}\n", ur_path.to_str().unwrap()));
        let c = CellConfig::load(Some(&partial)).unwrap();
        assert_eq!(c.hardware.ros2_arm.unwrap().watch(), condex_control::MotionWatch::default());
        let text = std::fs::read_to_string(&ur_path).unwrap();
        let one_field = text.replace("tracking_tolerance_rad = 0.05\nmax_lag_ms = 150\nsettle_timeout_ms = 2000\n", "");
        let one_field =
            one_field.replace("inherit = \"cell.toml\"", &format!("inherit = {:?}", repo("config/cell.toml").to_str().unwrap()));
        let c = CellConfig::load(Some(&write("q.toml", one_field))).unwrap();
        assert_eq!(c.hardware.ros2_arm.unwrap().watch(), condex_control::MotionWatch::default());
        let e = on("[hardware.ros2_arm]\ntracking_tolerance = 0.1\n");
        assert!(e.contains("tracking_tolerance"), "{e}");
        let e = on("[hardware.ros2_arm]\ntracking_tolerance_rad = 2.0\n");
        assert!(e.contains("hardware.ros2_arm.tracking_tolerance_rad"), "{e}");
        let e = on("[hardware.ros2_arm]\ntrajectory_topic = \"no spaces allowed\"\n");
        assert!(e.contains("hardware.ros2_arm.trajectory_topic"), "{e}");
        let e = on("[hardware]\ngripper = \"sim\"\n");
        assert!(e.contains("arm = \"ros2\" with gripper = \"sim\""), "{e}");
        let e = on("[hardware]\ngripper = \"franka\"\n[hardware.franka]\nhost = \"172.16.0.2\"\n");
        assert!(e.contains("arm = \"ros2\" with gripper = \"franka\""), "{e}");
        let e = on(
            "[hardware]\narm = \"franka\"\ngripper = \"franka\"\n[hardware.franka]\nhost = \"172.16.0.2\"\n[arm_control]\nrate_hz = 1000.0\n",
        );
        assert!(e.contains("robot.model") && e.contains("a Franka is a panda or an fr3"), "{e}");
        let e = on("[ros2.out.joint_states]\ntopic = \"/joint_states\"\nmax_rate_hz = 50.0\nreliability = \"reliable\"\ndepth = 10\n");
        assert!(e.contains("ros2.out.joint_states") && e.contains("back onto its driver's topic"), "{e}");
        // Without its place pose, the UR cell would place at the default Franka posture.
        let text = std::fs::read_to_string(&ur_path).unwrap();
        let text = text.replace("inherit = \"cell.toml\"", &format!("inherit = {:?}", repo("config/cell.toml").to_str().unwrap()));
        let no_place: String = text.lines().filter(|l| !l.starts_with("place =")).map(|l| format!("{l}\n")).collect();
        let e = format!("{:#}", CellConfig::load(Some(&write("z.toml", no_place))).unwrap_err());
        assert!(e.contains("trajectory.motion.place.q_rad") && e.contains("ur5e"), "{e}");
        let e = on("[hardware]\narm = \"sim\"\ngripper = \"sim\"\ncamera = \"sim\"\n");
        assert!(e.contains("robot.model") && e.contains("seven-joint"), "{e}");
        let no_ros2 = text[..text.find("# The lab's ROS 2 system").unwrap()].replace("camera = \"ros2\"", "camera = \"sim\"");
        let no_ros2 = write("y.toml", no_ros2);
        let e = format!("{:#}", CellConfig::load(Some(&no_ros2)).unwrap_err());
        assert!(e.contains("section `[ros2]` is missing") && e.contains("arm = \"ros2\""), "{e}");
    }
}
