//! The ROS 2 messages condex sends and takes, field for field as their `.msg` definitions in
//! `interfaces/` say, with their CDR form.

use crate::cdr::{CdrError, CdrReader, CdrWriter};

/// A ROS 2 message type: its name, and its CDR form.
pub trait RosMessage: Sized {
    /// `package/msg/Name`, as in `interfaces/`.
    const TYPE_NAME: &'static str;

    fn write(&self, w: &mut CdrWriter);
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError>;

    /// The whole CDR payload.
    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.write(&mut w);
        w.finish()
    }

    /// A whole payload: the header, this message, at most padding after it.
    fn decode(payload: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(payload)?;
        let m = Self::read(&mut r)?;
        r.finish()?;
        Ok(m)
    }
}

/// Reads and writes a sequence of messages.
fn write_seq<T: RosMessage>(w: &mut CdrWriter, v: &[T]) {
    w.count(v.len());
    for x in v {
        x.write(w);
    }
}

fn read_seq<T: RosMessage>(r: &mut CdrReader<'_>, min_size: usize, field: &'static str) -> Result<Vec<T>, CdrError> {
    let n = r.count(min_size, field)?;
    (0..n).map(|_| T::read(r)).collect()
}

/// Implements [`RosMessage`] for a struct from its fields, each with its CDR writer and
/// reader method; `nested` fields are messages themselves.
macro_rules! message {
    ($ty:ident, $name:literal { $($field:ident : $kind:tt),* $(,)? }) => {
        impl RosMessage for $ty {
            const TYPE_NAME: &'static str = $name;
            fn write(&self, w: &mut CdrWriter) {
                $( message!(@write w, self.$field, $kind); )*
            }
            fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
                Ok(Self { $( $field: message!(@read r, $field, $kind), )* })
            }
        }
    };
    (@write $w:ident, $v:expr, nested) => { $v.write($w) };
    (@write $w:ident, $v:expr, (seq $min:literal)) => { write_seq($w, &$v) };
    (@write $w:ident, $v:expr, f64_array) => { $w.f64_array(&$v) };
    (@write $w:ident, $v:expr, string) => { $w.string(&$v) };
    (@write $w:ident, $v:expr, bytes) => { $w.bytes(&$v) };
    (@write $w:ident, $v:expr, f64_seq) => { $w.f64_seq(&$v) };
    (@write $w:ident, $v:expr, string_seq) => { $w.string_seq(&$v) };
    (@write $w:ident, $v:expr, $m:ident) => { $w.$m($v) };
    (@read $r:ident, $f:ident, nested) => { RosMessage::read($r)? };
    (@read $r:ident, $f:ident, (seq $min:literal)) => { read_seq($r, $min, stringify!($f))? };
    (@read $r:ident, $f:ident, f64_array) => { $r.f64_array(stringify!($f))? };
    (@read $r:ident, $f:ident, $m:ident) => { $r.$m(stringify!($f))? };
}

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch of the clock (ROS
/// time: the system clock, UTC).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}
message!(Time, "builtin_interfaces/msg/Time" { sec: i32, nanosec: u32 });

impl Time {
    pub fn from_ns(ns: i64) -> Self {
        Self { sec: ns.div_euclid(1_000_000_000) as i32, nanosec: ns.rem_euclid(1_000_000_000) as u32 }
    }
    pub fn as_ns(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}
message!(Duration, "builtin_interfaces/msg/Duration" { sec: i32, nanosec: u32 });

impl Duration {
    pub fn from_ns(ns: i64) -> Self {
        let t = Time::from_ns(ns);
        Self { sec: t.sec, nanosec: t.nanosec }
    }
    pub fn as_ns(self) -> i64 {
        Time { sec: self.sec, nanosec: self.nanosec }.as_ns()
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}
message!(Header, "std_msgs/msg/Header" { stamp: nested, frame_id: string });

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StringMsg {
    pub data: String,
}
message!(StringMsg, "std_msgs/msg/String" { data: string });

/// `std_msgs/msg/Float64` (a UR's speed scaling, in percent).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Float64Msg {
    pub data: f64,
}
message!(Float64Msg, "std_msgs/msg/Float64" { data: f64 });

/// `std_msgs/msg/ColorRGBA`, each channel 0..1.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ColorRgba {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}
message!(ColorRgba, "std_msgs/msg/ColorRGBA" { r: f32, g: f32, b: f32, a: f32 });

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}
message!(Vector3, "geometry_msgs/msg/Vector3" { x: f64, y: f64, z: f64 });

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}
message!(Point, "geometry_msgs/msg/Point" { x: f64, y: f64, z: f64 });

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}
message!(Quaternion, "geometry_msgs/msg/Quaternion" { x: f64, y: f64, z: f64, w: f64 });

impl Default for Quaternion {
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}
message!(Pose, "geometry_msgs/msg/Pose" { position: nested, orientation: nested });

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}
message!(Transform, "geometry_msgs/msg/Transform" { translation: nested, rotation: nested });

/// `geometry_msgs/msg/TransformStamped`: `child_frame_id` in `header.frame_id`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}
message!(TransformStamped, "geometry_msgs/msg/TransformStamped" { header: nested, child_frame_id: string, transform: nested });

/// `tf2_msgs/msg/TFMessage`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}
// A TransformStamped is at least 8 (stamp) + 5 + 5 (two empty strings) + 56 bytes.
message!(TfMessage, "tf2_msgs/msg/TFMessage" { transforms: (seq 74) });

/// `sensor_msgs/msg/JointState`: rad, rad/s and N m for revolute joints.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}
message!(JointState, "sensor_msgs/msg/JointState" {
    header: nested, name: string_seq, position: f64_seq, velocity: f64_seq, effort: f64_seq,
});

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    /// `16UC1` (depth in millimeters), `32FC1` (depth in meters), ...
    pub encoding: String,
    pub is_bigendian: u8,
    /// Bytes per row.
    pub step: u32,
    pub data: Vec<u8>,
}
message!(Image, "sensor_msgs/msg/Image" {
    header: nested, height: u32, width: u32, encoding: string, is_bigendian: u8, step: u32, data: bytes,
});

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}
message!(RegionOfInterest, "sensor_msgs/msg/RegionOfInterest" {
    x_offset: u32, y_offset: u32, height: u32, width: u32, do_rectify: bool,
});

/// `sensor_msgs/msg/CameraInfo`: `k` is the row-major 3x3 camera matrix (fx 0 cx; 0 fy cy;
/// 0 0 1), `p` the 3x4 projection.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}
message!(CameraInfo, "sensor_msgs/msg/CameraInfo" {
    header: nested, height: u32, width: u32, distortion_model: string, d: f64_seq,
    k: f64_array, r: f64_array, p: f64_array, binning_x: u32, binning_y: u32, roi: nested,
});

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}
message!(CompressedImage, "sensor_msgs/msg/CompressedImage" { header: nested, format: string, data: bytes });

/// `visualization_msgs/msg/UVCoordinate`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UvCoordinate {
    pub u: f32,
    pub v: f32,
}
message!(UvCoordinate, "visualization_msgs/msg/UVCoordinate" { u: f32, v: f32 });

/// `visualization_msgs/msg/MeshFile`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MeshFile {
    pub filename: String,
    pub data: Vec<u8>,
}
message!(MeshFile, "visualization_msgs/msg/MeshFile" { filename: string, data: bytes });

/// `visualization_msgs/msg/Marker`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    /// [`Marker::ARROW`], [`Marker::SPHERE`], ...
    pub type_: i32,
    /// [`Marker::ADD`], [`Marker::DELETE`], [`Marker::DELETEALL`].
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRgba,
    /// Zero: until replaced.
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRgba>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UvCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}
message!(Marker, "visualization_msgs/msg/Marker" {
    header: nested, ns: string, id: i32, type_: i32, action: i32, pose: nested, scale: nested,
    color: nested, lifetime: nested, frame_locked: bool, points: (seq 24), colors: (seq 16),
    texture_resource: string, texture: nested, uv_coordinates: (seq 8), text: string,
    mesh_resource: string, mesh_file: nested, mesh_use_embedded_materials: bool,
});

impl Marker {
    pub const ARROW: i32 = 0;
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const CYLINDER: i32 = 3;
    pub const LINE_LIST: i32 = 5;
    pub const ADD: i32 = 0;
    pub const DELETE: i32 = 2;
    pub const DELETEALL: i32 = 3;
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}
// A Marker is well over 200 bytes; 100 is a safe lower bound.
message!(MarkerArray, "visualization_msgs/msg/MarkerArray" { markers: (seq 100) });

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointTrajectoryPoint {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    pub accelerations: Vec<f64>,
    pub effort: Vec<f64>,
    pub time_from_start: Duration,
}
message!(JointTrajectoryPoint, "trajectory_msgs/msg/JointTrajectoryPoint" {
    positions: f64_seq, velocities: f64_seq, accelerations: f64_seq, effort: f64_seq, time_from_start: nested,
});

/// `trajectory_msgs/msg/JointTrajectory`: a zero `header.stamp` means "start now".
#[derive(Debug, Clone, Default, PartialEq)]
pub struct JointTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<JointTrajectoryPoint>,
}
message!(JointTrajectory, "trajectory_msgs/msg/JointTrajectory" {
    header: nested, joint_names: string_seq, points: (seq 24),
});

/// `condex_msgs/msg/GraspOutcome` (condex's own, `interfaces/condex_msgs/msg/GraspOutcome.msg`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GraspOutcome {
    pub header: Header,
    pub grasp_id: u64,
    pub object_id: u64,
    pub attempt: u32,
    pub success: bool,
    pub width_m: f64,
    pub force_n: f64,
    pub grasp_in_base: Pose,
}
message!(GraspOutcome, "condex_msgs/msg/GraspOutcome" {
    header: nested, grasp_id: u64, object_id: u64, attempt: u32, success: bool, width_m: f64, force_n: f64,
    grasp_in_base: nested,
});

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header { stamp: Time { sec: 1_700_000_000, nanosec: 5 }, frame_id: "base".into() }
    }

    #[test]
    fn joint_state_bytes_are_the_cdr_ros_writes() {
        let m = JointState { header: header(), name: vec!["j1".into()], position: vec![0.5], velocity: vec![], effort: vec![] };
        let b = m.encode();
        let expected: Vec<u8> = [
            &[0u8, 1, 0, 0][..],
            &1_700_000_000i32.to_le_bytes(),
            &5u32.to_le_bytes(),
            &5u32.to_le_bytes(),
            b"base\0",
            &[0, 0, 0],
            &1u32.to_le_bytes(),
            &3u32.to_le_bytes(),
            b"j1\0",
            &[0],
            &1u32.to_le_bytes(),
            &[0, 0, 0, 0], // pad to 8 for the f64
            &0.5f64.to_le_bytes(),
            &0u32.to_le_bytes(),
            &0u32.to_le_bytes(),
        ]
        .concat();
        assert_eq!(b, expected);
        assert_eq!(JointState::decode(&b).unwrap(), m);
    }

    #[test]
    fn every_message_round_trips_and_every_truncation_is_an_error() {
        let marker = Marker {
            header: header(),
            ns: "grasps".into(),
            id: 3,
            points: vec![Point { x: 1.0, y: 2.0, z: 3.0 }],
            colors: vec![ColorRgba { r: 1.0, ..Default::default() }],
            text: "0.93".into(),
            ..Default::default()
        };
        type Decodes = Box<dyn Fn(&[u8]) -> bool>;
        let cases: Vec<(Vec<u8>, Decodes)> = vec![
            (MarkerArray { markers: vec![marker.clone(), marker] }.encode(), Box::new(|b| MarkerArray::decode(b).is_ok())),
            (
                CameraInfo { header: header(), width: 640, d: vec![0.0; 5], k: [1.0; 9], ..Default::default() }.encode(),
                Box::new(|b| CameraInfo::decode(b).is_ok()),
            ),
            (
                Image {
                    header: header(),
                    width: 2,
                    height: 1,
                    encoding: "16UC1".into(),
                    step: 4,
                    data: vec![1, 2, 3, 4],
                    ..Default::default()
                }
                .encode(),
                Box::new(|b| Image::decode(b).is_ok()),
            ),
            (
                TfMessage { transforms: vec![TransformStamped { header: header(), child_frame_id: "tcp".into(), ..Default::default() }] }
                    .encode(),
                Box::new(|b| TfMessage::decode(b).is_ok()),
            ),
            (
                JointTrajectory {
                    header: header(),
                    joint_names: vec!["a".into(), "b".into()],
                    points: vec![JointTrajectoryPoint {
                        positions: vec![0.1, 0.2],
                        time_from_start: Duration::from_ns(1_500_000_000),
                        ..Default::default()
                    }],
                }
                .encode(),
                Box::new(|b| JointTrajectory::decode(b).is_ok()),
            ),
            (
                GraspOutcome { header: header(), grasp_id: 7, success: true, width_m: 0.03, ..Default::default() }.encode(),
                Box::new(|b| GraspOutcome::decode(b).is_ok()),
            ),
        ];
        for (i, (bytes, decodes)) in cases.iter().enumerate() {
            assert!(decodes(bytes), "case {i} does not round-trip");
            // Cutting the payload anywhere before its last field's last byte breaks it (the
            // last 7 bytes may be padding only where the message ends in padding).
            for cut in 0..bytes.len().saturating_sub(8) {
                assert!(!decodes(&bytes[..cut]), "case {i} cut at {cut} of {} decodes", bytes.len());
            }
        }
    }

    #[test]
    fn time_splits_negative_and_positive_ns() {
        assert_eq!(Time::from_ns(1_500_000_000), Time { sec: 1, nanosec: 500_000_000 });
        assert_eq!(Time::from_ns(-1), Time { sec: -1, nanosec: 999_999_999 });
        assert_eq!(Time::from_ns(-1).as_ns(), -1);
    }

    #[test]
    fn type_names_have_definitions() {
        for name in [
            JointState::TYPE_NAME,
            Image::TYPE_NAME,
            CameraInfo::TYPE_NAME,
            TfMessage::TYPE_NAME,
            MarkerArray::TYPE_NAME,
            JointTrajectory::TYPE_NAME,
            GraspOutcome::TYPE_NAME,
            StringMsg::TYPE_NAME,
        ] {
            crate::idl::type_hash(name).unwrap();
        }
    }
}
