//! `camera-ingest` as a process: metric frames with every hole filled, and frames of the
//! wrong size or with NaN fields rejected (counted, logged), never passed on; fed by the sim
//! camera of `sim-hw`, it sees the object on the table.

mod common;

use common::{NodeProcess, wait_for};
use condex_bus::{Bus, Topics};
use condex_msgs::{DepthFrame, RawDepthFrame};
use std::time::Duration;

#[test]
fn ingest_fills_holes_and_rejects_bad_frames() {
    let ns = format!("it-ingest-{}", std::process::id());
    let logs = common::test_log_dir("camera_ingest/bad-frames");
    let node = NodeProcess::spawn("camera-ingest", &ns, &logs);
    let bus = Bus::open("test", &ns).unwrap();
    let topics = Topics::default();
    let mut raw = bus.publisher::<RawDepthFrame>(&topics.raw_depth, "camera").unwrap();
    let depth = bus.subscriber::<DepthFrame>(&topics.depth).unwrap();
    let heartbeat = bus.subscriber::<condex_msgs::Heartbeat>(&topics.heartbeat).unwrap();
    wait_for("camera-ingest's heartbeat", Duration::from_secs(30), || heartbeat.receive().unwrap().map(|_| ()));
    let good = |f: &mut RawDepthFrame| {
        f.width = 640;
        f.height = 480;
        f.depth_unit_m = 0.001;
        for (i, d) in f.data.iter_mut().enumerate() {
            // A 0.6 m plane with a dropped-out block of pixels and a few out-of-range spikes.
            let (x, y) = (i % 640, i / 640);
            *d = if (100..140).contains(&x) && (200..260).contains(&y) {
                0
            } else if i % 997 == 0 {
                9000
            } else {
                600
            };
        }
    };
    // Wrong size, then a NaN unit, then a good frame: only the good one comes out.
    raw.send_with(|f| {
        good(f);
        f.width = 320;
        f.height = 240;
    })
    .unwrap();
    raw.send_with(|f| {
        good(f);
        f.depth_unit_m = f32::NAN;
    })
    .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    raw.send_with(good).unwrap();
    let frame = wait_for("a metric frame", Duration::from_secs(10), || depth.receive().unwrap().map(|f| f.pixels().to_vec()));
    assert_eq!(frame.len(), 640 * 480);
    assert!(frame.iter().all(|&d| (d - 0.6).abs() < 1e-6), "every hole filled with the plane's depth");
    std::thread::sleep(Duration::from_millis(200));
    assert!(depth.receive().unwrap().is_none(), "the bad frames were not passed on");
    drop(node);
    let log = std::fs::read_to_string(logs.join("camera-ingest.log")).unwrap();
    assert!(log.contains("rejected a 320x240 frame"), "{log}");
    assert!(log.contains("depth_unit_m"), "the NaN field is named: {log}");
}

#[test]
fn the_sim_camera_through_ingest_sees_the_object() {
    let ns = format!("it-ingest-sim-{}", std::process::id());
    let logs = common::test_log_dir("camera_ingest/sim");
    let _nodes = [NodeProcess::spawn("sim-hw", &ns, &logs), NodeProcess::spawn("camera-ingest", &ns, &logs)];
    let bus = Bus::open("test", &ns).unwrap();
    let depth = bus.subscriber::<DepthFrame>(&Topics::default().depth).unwrap();
    let frame = wait_for("a frame from the sim camera", Duration::from_secs(60), || depth.latest().unwrap().map(|f| f.pixels().to_vec()));
    let (near, far) = frame.iter().fold((f32::MAX, 0.0f32), |(a, b), &d| (a.min(d), b.max(d)));
    assert!(frame.iter().all(|&d| d > 0.0), "no holes");
    assert!(far > 0.59 && far < 0.62, "the table at ~0.6 m: {far}");
    assert!(near < 0.59, "the object stands above the table: nearest {near}");
}
