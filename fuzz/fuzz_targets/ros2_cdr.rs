//! The CDR decoders of condex-ros2 (what a ROS 2 peer sends the cell), and rmw_zenoh's
//! attachment. The first byte picks the message type, the rest is the payload. A payload that
//! decodes must encode to bytes that decode to the same encoding (nothing lost or invented).
#![no_main]

use condex_ros2::RosMessage;
use condex_ros2::graph::Attachment;
use condex_ros2::msgs::{CameraInfo, GraspOutcome, Image, JointState, JointTrajectory, MarkerArray, TfMessage};
use libfuzzer_sys::fuzz_target;

fn check<T: RosMessage>(payload: &[u8]) {
    if let Ok(m) = T::decode(payload) {
        let bytes = m.encode();
        let again = T::decode(&bytes).expect("an encoding decodes");
        assert_eq!(again.encode(), bytes, "{}: the encoding changed on a round trip", T::TYPE_NAME);
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&kind, payload)) = data.split_first() else { return };
    match kind % 8 {
        0 => check::<JointState>(payload),
        1 => check::<Image>(payload),
        2 => check::<CameraInfo>(payload),
        3 => check::<TfMessage>(payload),
        4 => check::<MarkerArray>(payload),
        5 => check::<JointTrajectory>(payload),
        6 => check::<GraspOutcome>(payload),
        _ => {
            if let Ok(a) = Attachment::decode(payload) {
                assert_eq!(Attachment::decode(&a.encode()), Ok(a));
            }
        }
    }
});
