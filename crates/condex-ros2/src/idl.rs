//! Message definitions (`.msg`) and their RIHS01 type hashes.
//!
//! ROS 2 since Iron names every type's wire form by a hash of its type description: the type's
//! fields (name, type id, capacities, nested type name) and those of every type it refers to,
//! written as JSON the way rosidl writes it and hashed with SHA-256 (REP 2011, `RIHS01_` and
//! 64 hex digits). Two peers whose definitions differ in any field get different hashes, so
//! their data keys differ and they never exchange samples.
//!
//! The definitions condex speaks are carried in the crate (`interfaces/`, ROS 2 Jazzy's, and
//! condex's own `condex_msgs`); [`type_hash`] parses them and hashes them here, at run time.
//! Default values and constants are not part of the hash, as in rosidl.

use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::fmt::Write;

macro_rules! interface {
    ($name:literal) => {
        ($name, include_str!(concat!("../interfaces/", $name, ".msg")))
    };
}
/// Every definition carried: (`package/msg/Name`, its `.msg` text).
pub const INTERFACES: &[(&str, &str)] = &[
    interface!("builtin_interfaces/msg/Duration"),
    interface!("builtin_interfaces/msg/Time"),
    interface!("condex_msgs/msg/GraspOutcome"),
    interface!("geometry_msgs/msg/Point"),
    interface!("geometry_msgs/msg/Pose"),
    interface!("geometry_msgs/msg/Quaternion"),
    interface!("geometry_msgs/msg/Transform"),
    interface!("geometry_msgs/msg/TransformStamped"),
    interface!("geometry_msgs/msg/Vector3"),
    interface!("sensor_msgs/msg/CameraInfo"),
    interface!("sensor_msgs/msg/CompressedImage"),
    interface!("sensor_msgs/msg/Image"),
    interface!("sensor_msgs/msg/JointState"),
    interface!("sensor_msgs/msg/RegionOfInterest"),
    interface!("std_msgs/msg/ColorRGBA"),
    interface!("std_msgs/msg/Header"),
    interface!("std_msgs/msg/String"),
    interface!("std_msgs/msg/Float64"),
    interface!("tf2_msgs/msg/TFMessage"),
    interface!("trajectory_msgs/msg/JointTrajectory"),
    interface!("trajectory_msgs/msg/JointTrajectoryPoint"),
    interface!("visualization_msgs/msg/Marker"),
    interface!("visualization_msgs/msg/MarkerArray"),
    interface!("visualization_msgs/msg/MeshFile"),
    interface!("visualization_msgs/msg/UVCoordinate"),
];

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdlError {
    #[error("no definition of {0} is carried (crates/condex-ros2/interfaces/)")]
    Unknown(String),
    #[error("{type_name}, line {line}: {message}")]
    Syntax { type_name: String, line: usize, message: String },
}

/// rosidl's field type ids (`type_description_interfaces/msg/FieldType`).
fn base_type_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        // .msg `char` is uint8 in ROS 2 (rosidl_adapter maps it so).
        "uint8" | "char" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        "wstring" => 18,
        _ => return None,
    })
}
const NESTED_TYPE: u8 = 1;
const BOUNDED_STRING: u8 = 21;
const BOUNDED_WSTRING: u8 = 22;
const ARRAY: u8 = 48;
const BOUNDED_SEQUENCE: u8 = 96;
const UNBOUNDED_SEQUENCE: u8 = 144;

#[derive(Debug, Clone, PartialEq, Eq)]
struct FieldType {
    type_id: u8,
    capacity: u64,
    string_capacity: u64,
    nested_type_name: String,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    ty: FieldType,
}

/// The fields of one `.msg` (constants and defaults left out).
fn parse(type_name: &str, text: &str) -> Result<Vec<Field>, IdlError> {
    let package = type_name.split('/').next().unwrap_or_default();
    let err = |line: usize, message: String| IdlError::Syntax { type_name: type_name.to_owned(), line, message };
    let mut fields = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or_default().trim();
        if line.is_empty() {
            continue;
        }
        let mut parts = line.split_whitespace();
        let (Some(ty), Some(name)) = (parts.next(), parts.next()) else {
            return Err(err(i + 1, format!("{line:?} is not `type name`")));
        };
        if name.contains('=') || parts.clone().next().is_some_and(|p| p.starts_with('=')) {
            continue; // a constant
        }
        if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') || name.starts_with(|c: char| c.is_ascii_digit()) {
            return Err(err(i + 1, format!("{name:?} is not a field name")));
        }
        let (element, increment, capacity) = match ty.split_once('[') {
            None => (ty, 0, 0),
            Some((element, rest)) => {
                let inner = rest.strip_suffix(']').ok_or_else(|| err(i + 1, format!("{ty:?}: an array ends in ]")))?;
                let number = |s: &str| s.parse::<u64>().map_err(|_| err(i + 1, format!("{ty:?}: {s:?} is not a size")));
                match inner {
                    "" => (element, UNBOUNDED_SEQUENCE, 0),
                    _ => match inner.strip_prefix("<=") {
                        Some(bound) => (element, BOUNDED_SEQUENCE, number(bound)?),
                        None => (element, ARRAY, number(inner)?),
                    },
                }
            }
        };
        let (base, string_capacity) = match element.split_once("<=") {
            Some((s, bound)) if s == "string" || s == "wstring" => {
                let bound = bound.parse::<u64>().map_err(|_| err(i + 1, format!("{element:?}: {bound:?} is not a bound")))?;
                (s, bound)
            }
            _ => (element, 0),
        };
        let (type_id, nested_type_name) = match base_type_id(base) {
            Some(_) if string_capacity > 0 => (if base == "string" { BOUNDED_STRING } else { BOUNDED_WSTRING }, String::new()),
            Some(id) => (id, String::new()),
            None => {
                let nested = match base.split_once('/') {
                    Some((pkg, name)) if !name.contains('/') => format!("{pkg}/msg/{name}"),
                    None => format!("{package}/msg/{base}"),
                    Some(_) => return Err(err(i + 1, format!("{base:?} is not a type (`Name` or `package/Name`)"))),
                };
                (NESTED_TYPE, nested)
            }
        };
        fields.push(Field {
            name: name.to_owned(),
            ty: FieldType { type_id: type_id + increment, capacity, string_capacity, nested_type_name },
        });
    }
    if fields.is_empty() {
        // rosidl gives an empty message one uint8 member.
        fields.push(Field {
            name: "structure_needs_at_least_one_member".into(),
            ty: FieldType { type_id: 3, capacity: 0, string_capacity: 0, nested_type_name: String::new() },
        });
    }
    Ok(fields)
}

fn definition(type_name: &str) -> Result<&'static str, IdlError> {
    INTERFACES.iter().find(|(n, _)| *n == type_name).map(|(_, t)| *t).ok_or_else(|| IdlError::Unknown(type_name.to_owned()))
}

/// The type and, recursively, every type it refers to, by name.
fn describe(type_name: &str, out: &mut BTreeMap<String, Vec<Field>>) -> Result<(), IdlError> {
    if out.contains_key(type_name) {
        return Ok(());
    }
    let fields = parse(type_name, definition(type_name)?)?;
    out.insert(type_name.to_owned(), fields.clone());
    for f in &fields {
        if !f.ty.nested_type_name.is_empty() {
            describe(&f.ty.nested_type_name, out)?;
        }
    }
    Ok(())
}

fn write_struct(json: &mut String, name: &str, fields: &[Field]) {
    // Python's json.dumps with its default separators, as rosidl writes it; names are
    // ASCII identifiers and `package/msg/Name`, which need no escaping.
    let _ = write!(json, "{{\"type_name\": \"{name}\", \"fields\": [");
    for (i, f) in fields.iter().enumerate() {
        if i > 0 {
            json.push_str(", ");
        }
        let t = &f.ty;
        let _ = write!(
            json,
            "{{\"name\": \"{}\", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": \"{}\"}}}}",
            f.name, t.type_id, t.capacity, t.string_capacity, t.nested_type_name
        );
    }
    json.push_str("]}");
}

/// The JSON rosidl hashes for `type_name`.
pub fn type_description_json(type_name: &str) -> Result<String, IdlError> {
    let mut all = BTreeMap::new();
    describe(type_name, &mut all)?;
    let mut json = String::from("{\"type_description\": ");
    write_struct(&mut json, type_name, &all[type_name]);
    json.push_str(", \"referenced_type_descriptions\": [");
    for (i, (name, fields)) in all.iter().filter(|(n, _)| *n != type_name).enumerate() {
        if i > 0 {
            json.push_str(", ");
        }
        write_struct(&mut json, name, fields);
    }
    json.push_str("]}");
    Ok(json)
}

/// `RIHS01_<sha256 of the type description>` of a carried type (`sensor_msgs/msg/Image`).
pub fn type_hash(type_name: &str) -> Result<String, IdlError> {
    let digest = Sha256::digest(type_description_json(type_name)?.as_bytes());
    let mut s = String::with_capacity(7 + 64);
    s.push_str("RIHS01_");
    for b in digest {
        let _ = write!(s, "{b:02x}");
    }
    Ok(s)
}

/// The DDS name of a type, as rmw_zenoh puts it in keys: `sensor_msgs::msg::dds_::Image_`.
pub fn dds_type_name(type_name: &str) -> String {
    match type_name.rsplit_once('/') {
        Some((prefix, name)) => format!("{}::dds_::{name}_", prefix.replace('/', "::")),
        None => format!("{type_name}_"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hashes ROS 2 Jazzy gives these types (`ros2 topic info --verbose` prints the
    /// JointState one for `/joint_states`; rosbags 0.11.9 and rosidl agree on all of them).
    #[test]
    fn hashes_match_jazzy() {
        for (name, hash) in [
            ("std_msgs/msg/String", "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"),
            ("std_msgs/msg/Float64", "RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"),
            ("std_msgs/msg/Header", "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01"),
            ("sensor_msgs/msg/JointState", "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"),
            ("sensor_msgs/msg/Image", "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"),
            ("sensor_msgs/msg/CameraInfo", "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"),
            ("tf2_msgs/msg/TFMessage", "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
            ("visualization_msgs/msg/MarkerArray", "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"),
            ("trajectory_msgs/msg/JointTrajectory", "RIHS01_179b33eba59d676f6d967ac71fe35e7ca2f64b2f3928f4a018cec115e213796e"),
        ] {
            assert_eq!(type_hash(name).unwrap(), hash, "{name}");
        }
    }

    #[test]
    fn every_carried_definition_parses() {
        for (name, _) in INTERFACES {
            type_hash(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn array_kinds_and_bounds_get_their_ids() {
        let f = parse("p/msg/T", "float64[9] k\nfloat64[] d\nint32[<=3] b\nstring<=8 s\nstring<=4[2] t\nint32 C=3\nHeader h 1\n").unwrap();
        let ids: Vec<_> = f.iter().map(|f| (f.ty.type_id, f.ty.capacity, f.ty.string_capacity)).collect();
        assert_eq!(ids, [(59, 9, 0), (155, 0, 0), (102, 3, 0), (21, 0, 8), (69, 2, 4), (1, 0, 0)]);
        assert_eq!(f[5].ty.nested_type_name, "p/msg/Header");
        assert_eq!(dds_type_name("sensor_msgs/msg/Image"), "sensor_msgs::msg::dds_::Image_");
    }

    #[test]
    fn an_unknown_type_is_an_error() {
        assert_eq!(type_hash("nope_msgs/msg/Nope").unwrap_err(), IdlError::Unknown("nope_msgs/msg/Nope".into()));
    }
}
