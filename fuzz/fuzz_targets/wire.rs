//! The wire form of `condex_msgs::wire`, as the zenoh bridge takes it in from the network:
//! any bytes decode into every message type (and its `validate()`) to a value or an error.
#![no_main]

use condex_msgs::*;
use libfuzzer_sys::fuzz_target;

fn one<T: Message>(data: &[u8]) {
    if let Ok(m) = wire::decode::<T>(data) {
        // A decoded message was validated; it encodes back to the same bytes.
        assert_eq!(wire::encode(m.as_ref()), data);
    }
}

fuzz_target!(|data: &[u8]| {
    let _ = wire::peek_type(data);
    one::<ArmState>(data);
    one::<JointSetpoints>(data);
    one::<GripperCommand>(data);
    one::<GripperState>(data);
    one::<GraspCommand>(data);
    one::<GraspOutcome>(data);
    one::<GraspCandidates>(data);
    one::<Heartbeat>(data);
    one::<EStop>(data);
    one::<NewObject>(data);
    one::<FaultInjected>(data);
    one::<JointCommand>(data);
    one::<JointState>(data);
    // The frames are 0.6 and 1.2 MB: only inputs of their size reach their payload check.
    one::<RawDepthFrame>(data);
    one::<DepthFrame>(data);
});
