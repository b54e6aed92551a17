//! How each message is stored: the channel catalogue and the encoders.
//!
//! | content | message encoding | schema | why |
//! | --- | --- | --- | --- |
//! | raw depth (`RawDepthFrame`) | protobuf | `foxglove.RawImage`, `16UC1` | Foxglove shows it; exact (u16 pixels, stamp, frame id; `depth_unit_m` in the channel metadata, the header's `seq` in the MCAP sequence) so replay can feed it to camera-ingest |
//! | metric depth (`DepthFrame`) | protobuf | `foxglove.RawImage`, `32FC1` (+ `foxglove.CameraCalibration` on `<topic>/calibration`) | what the planner saw, in Foxglove's Image and 3D panels |
//! | every other message | json | `jsonschema` titled `condex.<Type>` | Foxglove's Raw Messages and Plot panels; any language decodes it; `serde_json` writes the shortest text that reads back to the same `f64`, so a decoded message is bit-for-bit the published one |
//! | grasps (from `GraspCommand`, `GraspOutcome`) | protobuf | `foxglove.SceneUpdate` on `grasp/scene` | the chosen grasp as a gripper in the base frame, colored by predicted quality, then green/red by outcome |
//! | transforms | protobuf | `foxglove.FrameTransform` on `tf` | `world -> base` and `base -> camera` (calibration), `base -> tcp` (arm state) |
//!
//! Every channel of a condex message carries `condex_layout` (the message layout version,
//! [`condex_msgs::wire::LAYOUT_VERSION`]) and `condex_type` in its metadata: a reader refuses a
//! recording of another layout with both versions named.

use condex_msgs::{DepthFrame, GraspCandidates, GraspCommand, GraspOutcome, Message, Pose, RawDepthFrame};
use foxglove::Encode;
use foxglove::messages as fg;
use std::collections::BTreeMap;

/// Channel metadata key: the condex message layout version of the channel's messages.
pub const META_LAYOUT: &str = "condex_layout";
/// Channel metadata key: the condex message type (`ArmState`, ...).
pub const META_TYPE: &str = "condex_type";
/// Channel metadata key of raw depth channels: meters per raw unit.
pub const META_DEPTH_UNIT: &str = "depth_unit_m";
/// The MCAP profile written in the header.
pub const PROFILE: &str = "condex";

/// What a channel holds and how it is encoded.
#[derive(Clone, Debug, PartialEq)]
pub enum Content {
    /// A condex message as JSON.
    Json { type_name: &'static str },
    /// `RawDepthFrame` as `foxglove.RawImage` 16UC1.
    RawDepth { depth_unit_m: f32 },
    /// `DepthFrame` as `foxglove.RawImage` 32FC1.
    Depth,
    /// A Foxglove message derived from cell messages, for viewing only.
    Foxglove(View),
}

/// The Foxglove views of a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    /// `foxglove.SceneUpdate`: the grasps.
    Scene,
    /// `foxglove.FrameTransform`: world, base, camera, tcp.
    Transforms,
    /// `foxglove.CameraCalibration`: the depth frames' intrinsics.
    Calibration,
}

/// One channel of a recording: its topic, content, schema and metadata.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelSpec {
    pub topic: String,
    pub content: Content,
}

impl ChannelSpec {
    /// A JSON channel of condex message `T`.
    pub fn json<T: Message>(topic: &str) -> Self {
        Self { topic: topic.to_string(), content: Content::Json { type_name: T::NAME } }
    }

    pub fn raw_depth(topic: &str, depth_unit_m: f32) -> Self {
        Self { topic: topic.to_string(), content: Content::RawDepth { depth_unit_m } }
    }

    pub fn depth(topic: &str) -> Self {
        Self { topic: topic.to_string(), content: Content::Depth }
    }

    pub fn view(topic: &str, view: View) -> Self {
        Self { topic: topic.to_string(), content: Content::Foxglove(view) }
    }

    /// (schema name, schema encoding, schema data, message encoding).
    pub fn schema(&self) -> (String, String, Vec<u8>, String) {
        match &self.content {
            Content::Json { type_name } => {
                let schema = serde_json::json!({
                    "title": format!("condex.{type_name}"),
                    "description": format!("condex message {type_name}, layout {} (crates/condex-msgs)", condex_msgs::wire::LAYOUT_VERSION),
                    "type": "object",
                });
                (
                    format!("condex.{type_name}"),
                    "jsonschema".into(),
                    serde_json::to_vec(&schema).expect("a JSON value serializes"),
                    "json".into(),
                )
            }
            Content::RawDepth { .. } | Content::Depth => foxglove_schema::<fg::RawImage>(),
            Content::Foxglove(View::Scene) => foxglove_schema::<fg::SceneUpdate>(),
            Content::Foxglove(View::Transforms) => foxglove_schema::<fg::FrameTransform>(),
            Content::Foxglove(View::Calibration) => foxglove_schema::<fg::CameraCalibration>(),
        }
    }

    pub fn metadata(&self) -> BTreeMap<String, String> {
        let mut m = BTreeMap::new();
        let layout = condex_msgs::wire::LAYOUT_VERSION.to_string();
        match &self.content {
            Content::Json { type_name } => {
                m.insert(META_LAYOUT.into(), layout);
                m.insert(META_TYPE.into(), type_name.to_string());
            }
            Content::RawDepth { depth_unit_m } => {
                m.insert(META_LAYOUT.into(), layout);
                m.insert(META_TYPE.into(), RawDepthFrame::NAME.into());
                m.insert(META_DEPTH_UNIT.into(), format!("{depth_unit_m:?}"));
            }
            Content::Depth => {
                m.insert(META_LAYOUT.into(), layout);
                m.insert(META_TYPE.into(), DepthFrame::NAME.into());
            }
            Content::Foxglove(_) => {}
        }
        m
    }
}

fn foxglove_schema<T: Encode>() -> (String, String, Vec<u8>, String) {
    let s = T::get_schema().expect("Foxglove's message types have schemas");
    (s.name, s.encoding, s.data.into_owned(), T::get_message_encoding())
}

fn encode_foxglove<T: Encode>(msg: &T) -> Vec<u8> {
    let mut buf = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    msg.encode(&mut buf).expect("a Vec grows to fit any message");
    buf
}

/// A time in ns (any clock) as a Foxglove timestamp.
pub fn timestamp(ns: u64) -> fg::Timestamp {
    fg::Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

pub fn json<T: serde::Serialize>(msg: &T) -> Vec<u8> {
    serde_json::to_vec(msg).expect("condex messages serialize (validated: no NaN)")
}

fn image(frame_id: &str, stamp_ns: u64, width: u32, height: u32, encoding: &str, bytes_per_pixel: u32, data: Vec<u8>) -> Vec<u8> {
    encode_foxglove(&fg::RawImage {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: frame_id.to_string(),
        width,
        height,
        encoding: encoding.to_string(),
        step: width * bytes_per_pixel,
        data: foxglove::bytes::Bytes::from(data),
    })
}

/// A raw frame as `foxglove.RawImage` 16UC1 (little-endian u16), stamped `stamp_ns`.
pub fn raw_depth(frame: &RawDepthFrame, stamp_ns: u64) -> Vec<u8> {
    let data: Vec<u8> = frame.pixels().iter().flat_map(|v| v.to_le_bytes()).collect();
    image(frame.header.frame_id.as_str(), stamp_ns, frame.width, frame.height, "16UC1", 2, data)
}

/// A metric frame as `foxglove.RawImage` 32FC1 (meters), stamped `stamp_ns`.
pub fn depth(frame: &DepthFrame, stamp_ns: u64) -> Vec<u8> {
    let data: Vec<u8> = frame.pixels().iter().flat_map(|v| v.to_le_bytes()).collect();
    image(frame.header.frame_id.as_str(), stamp_ns, frame.width, frame.height, "32FC1", 4, data)
}

/// The frame's pinhole intrinsics as `foxglove.CameraCalibration` (no distortion: the frame is
/// rectified).
pub fn calibration(frame: &DepthFrame, stamp_ns: u64) -> Vec<u8> {
    let [fx, fy, cx, cy] = frame.intrinsics;
    encode_foxglove(&fg::CameraCalibration {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: frame.header.frame_id.as_str().to_string(),
        width: frame.width,
        height: frame.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    })
}

fn fg_pose(p: &Pose) -> fg::Pose {
    let [x, y, z] = p.translation_m;
    let [qx, qy, qz, qw] = p.rotation_xyzw;
    fg::Pose { position: Some(fg::Vector3 { x, y, z }), orientation: Some(fg::Quaternion { x: qx, y: qy, z: qz, w: qw }) }
}

/// `parent -> child` as `foxglove.FrameTransform`.
pub fn transform(parent: &str, child: &str, parent_from_child: &Pose, stamp_ns: u64) -> Vec<u8> {
    let p = fg_pose(parent_from_child);
    encode_foxglove(&fg::FrameTransform {
        timestamp: Some(timestamp(stamp_ns)),
        parent_frame_id: parent.to_string(),
        child_frame_id: child.to_string(),
        translation: p.position,
        rotation: p.orientation,
    })
}

/// A parallel-jaw gripper at `grasp` (TCP frame: z = approach, y = closing direction):
/// a palm and two fingers `width_m` apart.
fn gripper_cubes(grasp: &Pose, width_m: f64, color: fg::Color) -> Vec<fg::CubePrimitive> {
    let iso = grasp.to_isometry();
    let cube = |offset: [f64; 3], size: [f64; 3]| {
        let center = iso * nalgebra_point(offset);
        let pose = Pose { translation_m: [center.x, center.y, center.z], rotation_xyzw: grasp.rotation_xyzw };
        fg::CubePrimitive { pose: Some(fg_pose(&pose)), size: Some(fg::Vector3 { x: size[0], y: size[1], z: size[2] }), color: Some(color) }
    };
    let half = width_m / 2.0 + 0.005;
    vec![
        cube([0.0, 0.0, -0.05], [0.02, width_m + 0.02, 0.01]),
        cube([0.0, half, -0.02], [0.02, 0.01, 0.05]),
        cube([0.0, -half, -0.02], [0.02, 0.01, 0.05]),
    ]
}

fn nalgebra_point(p: [f64; 3]) -> nalgebra::Point3<f64> {
    nalgebra::Point3::new(p[0], p[1], p[2])
}

fn entity(frame_id: &str, stamp_ns: u64, grasp_id: u64, cubes: Vec<fg::CubePrimitive>, text: String, at: &Pose) -> Vec<u8> {
    let mut label_at = *at;
    label_at.translation_m[2] += 0.08;
    encode_foxglove(&fg::SceneUpdate {
        deletions: vec![],
        entities: vec![fg::SceneEntity {
            timestamp: Some(timestamp(stamp_ns)),
            frame_id: frame_id.to_string(),
            id: format!("grasp-{grasp_id}"),
            lifetime: None,
            frame_locked: true,
            cubes,
            texts: vec![fg::TextPrimitive {
                pose: Some(fg_pose(&label_at)),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(fg::Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 }),
                text,
            }],
            ..Default::default()
        }],
    })
}

/// Every scored candidate as a bar between the finger contacts (the TCP's y axis, the
/// finger opening long), red (quality 0) to green (1); one entity, replaced at each plan.
pub fn candidates_scene(c: &GraspCandidates, stamp_ns: u64) -> Vec<u8> {
    let n = (c.count as usize).min(condex_msgs::MAX_CANDIDATES);
    let cubes = (0..n)
        .map(|i| {
            let q = c.quality[i].clamp(0.0, 1.0) as f64;
            fg::CubePrimitive {
                pose: Some(fg_pose(&c.grasp_in_base[i])),
                size: Some(fg::Vector3 { x: 0.002, y: c.width_m[i] as f64, z: 0.002 }),
                color: Some(fg::Color { r: 1.0 - q, g: q, b: 0.1, a: 0.6 }),
            }
        })
        .collect();
    encode_foxglove(&fg::SceneUpdate {
        deletions: vec![],
        entities: vec![fg::SceneEntity {
            timestamp: Some(timestamp(stamp_ns)),
            frame_id: c.header.frame_id.as_str().to_string(),
            id: "candidates".into(),
            frame_locked: true,
            cubes,
            metadata: vec![fg::KeyValuePair {
                key: "grasp".into(),
                value: format!("object {} attempt {}: {n} candidates", c.object_id, c.attempt),
            }],
            ..Default::default()
        }],
    })
}

/// The commanded grasp, colored from red (quality 0) to blue (1).
pub fn grasp_command_scene(cmd: &GraspCommand, stamp_ns: u64) -> Vec<u8> {
    let q = cmd.quality.clamp(0.0, 1.0) as f64;
    let color = fg::Color { r: 1.0 - q, g: 0.3, b: q, a: 0.8 };
    let text = format!("object {} attempt {}: q = {:.2}", cmd.object_id, cmd.attempt, cmd.quality);
    entity(
        cmd.header.frame_id.as_str(),
        stamp_ns,
        cmd.grasp_id,
        gripper_cubes(&cmd.grasp_in_base, cmd.width_m, color),
        text,
        &cmd.grasp_in_base,
    )
}

/// The executed grasp again, green on success, red on failure.
pub fn grasp_outcome_scene(out: &GraspOutcome, frame_id: &str, stamp_ns: u64) -> Vec<u8> {
    let ok = out.success == 1;
    let color = if ok { fg::Color { r: 0.1, g: 0.9, b: 0.1, a: 0.8 } } else { fg::Color { r: 0.9, g: 0.1, b: 0.1, a: 0.8 } };
    let text = format!("object {} attempt {}: {}", out.object_id, out.attempt, if ok { "success" } else { "failure" });
    entity(frame_id, stamp_ns, out.grasp_id, gripper_cubes(&out.grasp_in_base, 0.08, color), text, &out.grasp_in_base)
}

/// A recorded raw frame (a `foxglove.RawImage` 16UC1 of a raw depth channel) back into `out`:
/// pixels, size and unit exactly as recorded; `header.seq` from the MCAP sequence.
pub fn decode_raw_depth(
    data: &[u8],
    depth_unit_m: f32,
    sequence: u32,
    publish_time_ns: u64,
    out: &mut RawDepthFrame,
) -> Result<(), String> {
    use foxglove::Decode;
    let img = fg::RawImage::decode(data).map_err(|e| format!("not a foxglove.RawImage: {e}"))?;
    if img.encoding != "16UC1" {
        return Err(format!("encoding {:?}, expected \"16UC1\"", img.encoding));
    }
    let n = img.width as usize * img.height as usize;
    if img.width as usize > condex_msgs::FRAME_WIDTH
        || img.height as usize > condex_msgs::FRAME_HEIGHT
        || img.step != img.width * 2
        || img.data.len() != n * 2
    {
        return Err(format!(
            "a {}x{} image with step {} and {} bytes is not a raw depth frame of at most {}x{}",
            img.width,
            img.height,
            img.step,
            img.data.len(),
            condex_msgs::FRAME_WIDTH,
            condex_msgs::FRAME_HEIGHT
        ));
    }
    out.header = condex_msgs::Header { seq: sequence as u64, stamp_ns: publish_time_ns, frame_id: condex_msgs::Name::new(&img.frame_id) };
    out.width = img.width;
    out.height = img.height;
    out.depth_unit_m = depth_unit_m;
    for (o, b) in out.data.iter_mut().zip(img.data.chunks_exact(2)) {
        *o = u16::from_le_bytes([b[0], b[1]]);
    }
    out.data[n..].fill(0);
    Ok(())
}

/// A recorded JSON message back, validated.
pub fn decode_json<T: Message + serde::de::DeserializeOwned>(data: &[u8]) -> Result<T, String> {
    let m: T = serde_json::from_slice(data).map_err(|e| format!("not a {} in JSON: {e}", T::NAME))?;
    m.validate().map_err(|e| e.to_string())?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;

    #[test]
    fn a_gripper_state_recorded_before_the_rotation_sensor_reads_as_not_sensed() {
        let old = br#"{"header":{"seq":7,"stamp_ns":1,"frame_id":"panda_hand"},"width_m":0.031,"force_n":40.0,"moving":0,"object_detected":1,"_pad":[0,0,0,0,0,0]}"#;
        let s: condex_msgs::GripperState = decode_json(old).unwrap();
        assert_eq!((s.width_m, s.object_detected, s.rotation_sensed, s.in_hand_rotation_rad), (0.031, 1, 0, 0.0));
        let mut now = s;
        now.rotation_sensed = 1;
        now.in_hand_rotation_rad = 0.4;
        let back: condex_msgs::GripperState = decode_json(&serde_json::to_vec(&now).unwrap()).unwrap();
        assert_eq!(back, now);
        now.in_hand_rotation_rad = -1.0;
        let e = decode_json::<condex_msgs::GripperState>(&serde_json::to_vec(&now).unwrap()).unwrap_err();
        assert!(e.contains("in_hand_rotation_rad"), "{e}");
    }

    #[test]
    fn a_raw_frame_is_a_16uc1_image_with_its_exact_pixels() {
        let mut f = condex_msgs::boxed_zeroed::<RawDepthFrame>();
        f.width = 4;
        f.height = 2;
        f.data[..8].copy_from_slice(&[0, 1, 2, 3, 65535, 600, 601, 0]);
        f.header.frame_id = condex_msgs::Name::new("camera");
        let img = fg::RawImage::decode(raw_depth(&f, 1_500_000_001).as_slice()).unwrap();
        assert_eq!((img.width, img.height, img.step, img.encoding.as_str(), img.frame_id.as_str()), (4, 2, 8, "16UC1", "camera"));
        let px: Vec<u16> = img.data.chunks(2).map(|b| u16::from_le_bytes([b[0], b[1]])).collect();
        assert_eq!(px, [0, 1, 2, 3, 65535, 600, 601, 0]);
        let ts = img.timestamp.unwrap();
        assert_eq!((ts.sec(), ts.nsec()), (1, 500_000_001));
        let mut back = condex_msgs::boxed_zeroed::<RawDepthFrame>();
        decode_raw_depth(&raw_depth(&f, 7), 0.001, 9, 7, &mut back).unwrap();
        assert_eq!(back.pixels(), f.pixels());
        assert_eq!((back.header.seq, back.header.stamp_ns, back.header.frame_id.as_str(), back.depth_unit_m), (9, 7, "camera", 0.001));
        assert!(decode_raw_depth(b"garbage!", 0.001, 0, 0, &mut back).is_err());
    }

    proptest::proptest! {
        #[test]
        fn json_reads_back_bit_for_bit(q in proptest::array::uniform7(-1e6f64..1e6), dq in proptest::array::uniform7(proptest::num::f64::NORMAL | proptest::num::f64::SUBNORMAL | proptest::num::f64::ZERO), quality in 0f32..1.0) {
            let mut s = *condex_msgs::boxed_zeroed::<condex_msgs::ArmState>();
            s.tcp_in_base = Pose::IDENTITY;
            s.q = q;
            s.dq = dq;
            let back: condex_msgs::ArmState = decode_json(&json(&s)).unwrap();
            proptest::prop_assert_eq!(condex_msgs::wire::payload_bytes(&back), condex_msgs::wire::payload_bytes(&s));
            let mut c = *condex_msgs::boxed_zeroed::<GraspCommand>();
            c.grasp_in_base = Pose::IDENTITY;
            c.quality = quality;
            c.crop[7] = quality / 3.0;
            c.width_m = 0.05;
            let back: GraspCommand = decode_json(&json(&c)).unwrap();
            proptest::prop_assert_eq!(condex_msgs::wire::payload_bytes(&back), condex_msgs::wire::payload_bytes(&c));
        }
    }

    #[test]
    fn json_channels_name_type_and_layout() {
        let spec = ChannelSpec::json::<condex_msgs::ArmState>("arm/state");
        let (name, enc, _, msg_enc) = spec.schema();
        assert_eq!((name.as_str(), enc.as_str(), msg_enc.as_str()), ("condex.ArmState", "jsonschema", "json"));
        assert_eq!(spec.metadata()[META_LAYOUT], condex_msgs::wire::LAYOUT_VERSION.to_string());
        let (name, enc, data, msg_enc) = ChannelSpec::view("grasp/scene", View::Scene).schema();
        assert_eq!((name.as_str(), enc.as_str(), msg_enc.as_str()), ("foxglove.SceneUpdate", "protobuf", "protobuf"));
        assert!(!data.is_empty());
    }
}
