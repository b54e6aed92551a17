//! [`Ros2Camera`]: a depth camera through its ROS 2 driver (`realsense2_camera`, or any driver
//! that publishes `sensor_msgs/Image` depth and its `sensor_msgs/CameraInfo`), as a
//! [`Camera`].
//!
//! - Depth: `16UC1` in millimeters (realsense2_camera's `depth/image_rect_raw`) is taken as it
//!   is; `32FC1` in meters is stored in units of 0.1 mm (up to 6.55 m; NaN, infinite and
//!   non-positive depths become 0, no depth). Other encodings, big-endian data, a step or a
//!   data length that do not match the size, and frames larger than a condex frame are
//!   dropped, counted and logged.
//! - Intrinsics: from the first `CameraInfo` (`k`: fx, fy, cx, cy), which opening waits for
//!   and camera-ingest checks against the calibration. While a newer camera info differs from
//!   it (another size, or intrinsics off by more than 0.5%), frames are dropped and the change
//!   logged: the planner never plans on a frame whose intrinsics are not its calibration's.
//! - Stamps: the header gets the driver's stamp (ROS time) moved onto this host's
//!   CLOCK_MONOTONIC, `device_stamp_ns` the driver's stamp itself; `seq` is the publisher's
//!   sequence number, and a gap in it counts the frames lost on the way.

use condex_hw::{Camera, HwError, Intrinsics};
use condex_msgs::{FRAME_HEIGHT, FRAME_WIDTH, RawDepthFrame, now_ns};
use condex_ros2::msgs::{CameraInfo, Image};
use condex_ros2::node::system_time_ns;
use condex_ros2::{Connection, NodeInfo, Qos, RosNode, RosSubscriber};
use std::time::{Duration, Instant};

/// Meters per raw unit of a frame converted from `32FC1`.
pub const FLOAT_DEPTH_UNIT_M: f32 = 0.0001;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("encoding {0:?} is not a depth encoding condex takes (16UC1 in mm, 32FC1 in m)")]
    Encoding(String),
    #[error("big-endian image data")]
    BigEndian,
    #[error("{width}x{height} is larger than a condex frame ({FRAME_WIDTH}x{FRAME_HEIGHT}) or empty")]
    Size { width: u32, height: u32 },
    #[error("step {step} with {len} data bytes does not fit {width}x{height} {encoding}")]
    Layout { step: u32, len: usize, width: u32, height: u32, encoding: String },
}

/// Fills `out` (its size, depth unit and pixels) from a depth image.
pub fn convert(image: &Image, out: &mut RawDepthFrame) -> Result<(), FrameError> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 || w > FRAME_WIDTH || h > FRAME_HEIGHT {
        return Err(FrameError::Size { width: image.width, height: image.height });
    }
    if image.is_bigendian != 0 {
        return Err(FrameError::BigEndian);
    }
    let bytes_per_pixel = match image.encoding.as_str() {
        "16UC1" | "mono16" => 2,
        "32FC1" => 4,
        other => return Err(FrameError::Encoding(other.to_owned())),
    };
    let step = image.step as usize;
    let fits = step >= w * bytes_per_pixel && step.checked_mul(h).is_some_and(|n| n <= image.data.len());
    if !fits {
        return Err(FrameError::Layout {
            step: image.step,
            len: image.data.len(),
            width: image.width,
            height: image.height,
            encoding: image.encoding.clone(),
        });
    }
    out.width = image.width;
    out.height = image.height;
    let pixels = &mut out.data[..w * h];
    for (y, row_out) in pixels.chunks_exact_mut(w).enumerate() {
        let row = &image.data[y * step..y * step + w * bytes_per_pixel];
        if bytes_per_pixel == 2 {
            for (o, b) in row_out.iter_mut().zip(row.chunks_exact(2)) {
                *o = u16::from_le_bytes([b[0], b[1]]);
            }
        } else {
            for (o, b) in row_out.iter_mut().zip(row.chunks_exact(4)) {
                let m = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
                let units = m / FLOAT_DEPTH_UNIT_M;
                *o = if m.is_finite() && m > 0.0 && units < f32::from(u16::MAX) { units.round() as u16 } else { 0 };
            }
        }
    }
    out.data[w * h..].fill(0);
    out.depth_unit_m = if bytes_per_pixel == 2 { 0.001 } else { FLOAT_DEPTH_UNIT_M };
    Ok(())
}

/// Two camera infos of one stream: the same size, and focal lengths and principal point
/// within 0.5% (camera-ingest's tolerance against the calibration).
fn agree(a: &Intrinsics, b: &Intrinsics) -> bool {
    let close = |x: f64, y: f64| (x - y).abs() <= 0.005 * y.abs().max(1.0);
    (a.width, a.height) == (b.width, b.height) && close(a.fx, b.fx) && close(a.fy, b.fy) && close(a.cx, b.cx) && close(a.cy, b.cy)
}

/// The intrinsics a camera info gives, if it is a usable pinhole model.
pub fn intrinsics(info: &CameraInfo) -> Option<Intrinsics> {
    let k = &info.k;
    let i = Intrinsics { width: info.width, height: info.height, fx: k[0], fy: k[4], cx: k[2], cy: k[5] };
    let ok = [i.fx, i.fy, i.cx, i.cy].iter().all(|v| v.is_finite()) && i.fx > 0.0 && i.fy > 0.0 && i.width > 0 && i.height > 0;
    ok.then_some(i)
}

/// Where the camera's driver publishes.
#[derive(Debug, Clone)]
pub struct CameraOptions {
    pub connection: Connection,
    /// This node, as the ROS 2 graph shows it.
    pub node: NodeInfo,
    /// realsense2_camera's: `/camera/camera/depth/image_rect_raw`.
    pub image_topic: String,
    /// realsense2_camera's: `/camera/camera/depth/camera_info`.
    pub info_topic: String,
    pub qos: Qos,
    /// How long opening waits for the first camera info.
    pub start_timeout: Duration,
}

/// Frames dropped since the start, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CameraCounts {
    pub frames: u64,
    /// Sequence-number gaps: frames the driver sent that never came.
    pub lost: u64,
    /// Frames that did not convert (encoding, size, layout) or are not the camera info's size.
    pub unusable: u64,
    /// Frames that came while the newest camera info differed from the first one.
    pub bad_info: u64,
}

pub struct Ros2Camera {
    _node: RosNode,
    images: RosSubscriber<Image>,
    infos: RosSubscriber<CameraInfo>,
    image_topic: String,
    /// The first camera info's: what camera-ingest checked against the calibration at start.
    intrinsics: Intrinsics,
    /// Why frames are refused: the newest camera info is not the first one's.
    info_changed: Option<String>,
    frame: Box<RawDepthFrame>,
    last_seq: Option<(i64, [u8; 16])>,
    counts: CameraCounts,
}

impl Ros2Camera {
    pub fn open(o: &CameraOptions) -> Result<Self, HwError> {
        let device = format!("ROS 2 camera {}", o.image_topic);
        let node = RosNode::open(&o.connection, o.node.clone()).map_err(|e| HwError::link(&device, e))?;
        let images = node.subscriber::<Image>(&o.image_topic, o.qos).map_err(|e| HwError::link(&device, e))?;
        let mut infos = node.subscriber::<CameraInfo>(&o.info_topic, o.qos).map_err(|e| HwError::link(&device, e))?;
        let until = Instant::now() + o.start_timeout;
        let intrinsics = loop {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let c = infos.counts();
                return Err(HwError::Device {
                    device,
                    message: format!(
                        "no usable sensor_msgs/CameraInfo on {} within {:?} ({} received, {} dropped); is the camera driver running, on this ROS_DOMAIN_ID and router?",
                        infos.topic().name,
                        o.start_timeout,
                        c.received,
                        c.dropped()
                    ),
                });
            }
            if let Some(i) = infos.recv_timeout(left).and_then(|r| intrinsics(&r.message)) {
                break i;
            }
        };
        tracing::info!(
            topic = %images.topic().name,
            "ROS 2 camera: {}x{} fx {:.2} fy {:.2} cx {:.2} cy {:.2} (from {})",
            intrinsics.width, intrinsics.height, intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, infos.topic().name
        );
        Ok(Self {
            _node: node,
            image_topic: images.topic().name.clone(),
            images,
            infos,
            intrinsics,
            info_changed: None,
            frame: condex_msgs::boxed_zeroed(),
            last_seq: None,
            counts: CameraCounts::default(),
        })
    }

    pub fn counts(&self) -> CameraCounts {
        self.counts
    }

    fn drop_frame(&mut self, why: String) {
        let dropped = self.counts.unusable + self.counts.bad_info;
        if dropped <= 5 || dropped.is_power_of_two() {
            tracing::warn!(topic = %self.image_topic, dropped, "a depth image was dropped: {why}");
        }
    }
}

impl Camera for Ros2Camera {
    fn next_frame(&mut self, timeout: Duration, on_frame: &mut dyn FnMut(&RawDepthFrame)) -> Result<bool, HwError> {
        let Some(r) = self.images.recv_timeout(timeout) else { return Ok(false) };
        if let Some(info) = self.infos.latest() {
            self.info_changed = match intrinsics(&info.message) {
                Some(i) if agree(&i, &self.intrinsics) => None,
                Some(i) => Some(format!(
                    "the driver's camera info changed from {}x{} fx {:.2} fy {:.2} cx {:.2} cy {:.2} to {}x{} fx {:.2} fy {:.2} cx {:.2} cy {:.2}; restart camera-ingest (and check the calibration)",
                    self.intrinsics.width,
                    self.intrinsics.height,
                    self.intrinsics.fx,
                    self.intrinsics.fy,
                    self.intrinsics.cx,
                    self.intrinsics.cy,
                    i.width,
                    i.height,
                    i.fx,
                    i.fy,
                    i.cx,
                    i.cy
                )),
                None => Some(format!("a camera info on {} is not a pinhole model (k = {:?})", self.infos.topic().name, info.message.k)),
            };
        }
        let a = r.attachment;
        // Frames lost on the way: a gap in one publisher's sequence numbers (a new publisher, or
        // numbers that go back, start the count afresh).
        if let Some((seq, gid)) = self.last_seq
            && gid == a.gid
            && let Some(gap) = a.sequence_number.checked_sub(seq).and_then(|d| d.checked_sub(1)).filter(|&g| g > 0)
        {
            self.counts.lost = self.counts.lost.saturating_add(gap as u64);
        }
        self.last_seq = Some((a.sequence_number, a.gid));
        let image = &r.message;
        if let Some(why) = &self.info_changed {
            self.counts.bad_info += 1;
            let why = why.clone();
            self.drop_frame(why);
            return Ok(false);
        }
        if (self.intrinsics.width, self.intrinsics.height) != (image.width, image.height) {
            self.counts.unusable += 1;
            self.drop_frame(format!(
                "{}x{}: not the camera info's {}x{}",
                image.width, image.height, self.intrinsics.width, self.intrinsics.height
            ));
            return Ok(false);
        }
        if let Err(e) = convert(image, &mut self.frame) {
            self.counts.unusable += 1;
            self.drop_frame(e.to_string());
            return Ok(false);
        }
        let stamp_ros_ns = image.header.stamp.as_ns();
        let offset = system_time_ns() - now_ns() as i64;
        self.frame.header.seq = a.sequence_number.max(0) as u64;
        self.frame.header.stamp_ns = stamp_ros_ns.saturating_sub(offset).max(0) as u64;
        self.frame.device_stamp_ns = stamp_ros_ns.max(0) as u64;
        self.counts.frames += 1;
        on_frame(&self.frame);
        Ok(true)
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        Some(self.intrinsics)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(encoding: &str, w: u32, h: u32, step: u32, data: Vec<u8>) -> Image {
        Image { width: w, height: h, step, encoding: encoding.into(), data, ..Default::default() }
    }

    #[test]
    fn millimeters_pass_through_and_meters_become_tenths_of_a_millimeter() {
        let mut out = condex_msgs::boxed_zeroed::<RawDepthFrame>();
        // 2x2 16UC1 with 2 bytes of row padding.
        let mm = image("16UC1", 2, 2, 6, vec![0x58, 0x02, 0x59, 0x02, 9, 9, 0, 0, 0xff, 0xff, 9, 9]);
        convert(&mm, &mut out).unwrap();
        assert_eq!(&out.data[..4], &[600, 601, 0, 65535]);
        assert_eq!(out.depth_unit_m, 0.001);
        let m: Vec<u8> = [0.6f32, f32::NAN, -1.0, 7.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        convert(&image("32FC1", 4, 1, 16, m), &mut out).unwrap();
        assert_eq!(&out.data[..4], &[6000, 0, 0, 0], "NaN, negative and beyond 6.55 m: no depth");
        assert_eq!(out.data[4], 0, "the rest of the frame is cleared");
        assert_eq!(out.depth_unit_m, FLOAT_DEPTH_UNIT_M);
    }

    #[test]
    fn unusable_images_are_errors() {
        let mut out = condex_msgs::boxed_zeroed::<RawDepthFrame>();
        assert!(matches!(convert(&image("rgb8", 1, 1, 3, vec![0; 3]), &mut out), Err(FrameError::Encoding(_))));
        assert!(matches!(convert(&image("16UC1", 2, 2, 4, vec![0; 6]), &mut out), Err(FrameError::Layout { .. })));
        assert!(matches!(convert(&image("16UC1", 2, 2, 2, vec![0; 8]), &mut out), Err(FrameError::Layout { .. })));
        assert!(matches!(convert(&image("16UC1", 1280, 720, 2560, vec![0; 2560 * 720]), &mut out), Err(FrameError::Size { .. })));
        let mut big = image("16UC1", 1, 1, 2, vec![0; 2]);
        big.is_bigendian = 1;
        assert_eq!(convert(&big, &mut out), Err(FrameError::BigEndian));
    }

    #[test]
    fn a_camera_info_without_a_focal_length_gives_no_intrinsics() {
        let mut info = CameraInfo { width: 640, height: 480, ..Default::default() };
        assert_eq!(intrinsics(&info), None);
        info.k = [612.0, 0.0, 320.0, 0.0, 611.0, 240.0, 0.0, 0.0, 1.0];
        let i = intrinsics(&info).unwrap();
        assert_eq!((i.fx, i.fy, i.cx, i.cy), (612.0, 611.0, 320.0, 240.0));
    }

    #[test]
    fn camera_infos_agree_within_half_a_percent_of_the_same_size() {
        let a = Intrinsics { width: 640, height: 480, fx: 615.0, fy: 615.0, cx: 319.5, cy: 239.5 };
        assert!(agree(&Intrinsics { fx: 617.0, ..a }, &a));
        assert!(!agree(&Intrinsics { fx: 619.0, ..a }, &a));
        assert!(!agree(&Intrinsics { width: 424, ..a }, &a));
    }

    proptest::proptest! {
        /// Whatever an image says of itself, converting it is a frame or an error, never a panic.
        #[test]
        fn any_image_converts_or_is_refused(w in 0u32..700, h in 0u32..500, step in 0u32..3000, len in 0usize..4000, float in proptest::bool::ANY) {
            let mut out = condex_msgs::boxed_zeroed::<RawDepthFrame>();
            let _ = convert(&image(if float { "32FC1" } else { "16UC1" }, w, h, step, vec![7; len]), &mut out);
        }
    }
}
