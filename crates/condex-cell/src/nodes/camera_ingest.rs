//! The `camera-ingest` node: raw depth frames from the camera backend (the sim camera of
//! `sim-hw` now; replay and real drivers behind the same `Camera` trait) become metric
//! `DepthFrame`s: meters, out-of-range readings treated as holes, every hole filled. The
//! conversion writes straight into the loaned shared-memory sample, so the frame is read once
//! and written once. A frame of the wrong size, or with too many holes, is rejected, counted
//! and logged, never passed on.

use super::{Housekeeping, NodeContext};
use anyhow::{Context, Result};
use condex_camera::CameraCalibration;
use condex_camera::ingest::{inpaint, to_metric};
use condex_hw::Camera;
use condex_hw::bus_backend::BusCamera;
use condex_msgs::{DepthFrame, RawDepthFrame, now_ns};
use std::time::Duration;

pub fn run(ctx: NodeContext) -> Result<()> {
    let cfg = ctx.config.camera_ingest.clone();
    let path = &ctx.config.calibration.camera;
    let calibration = CameraCalibration::load(path).with_context(|| format!("the camera calibration (field `calibration.camera` = {})", path.display()))?;
    let k = calibration.intrinsics;
    let mut camera = BusCamera::open(&ctx.bus, &ctx.topics)?;
    let mut frames = ctx.bus.publisher::<DepthFrame>(&ctx.topics.depth, "camera_depth_optical_frame")?;
    let mut housekeeping = Housekeeping::new(&ctx)?;
    let (mut published, mut rejected) = (0u64, 0u64);
    tracing::info!("ready: expecting {}x{} frames", k.width, k.height);
    println!("condex node camera-ingest ready");
    while !ctx.bus.termination_requested() && !camera.termination_requested() {
        housekeeping.tick(&ctx.bus, now_ns())?;
        let mut outcome: Result<bool, String> = Ok(false);
        let mut on_frame = |raw: &RawDepthFrame| {
            if raw.width != k.width || raw.height != k.height {
                outcome = Err(format!("a {}x{} frame (the camera is calibrated for {}x{})", raw.width, raw.height, k.width, k.height));
                return;
            }
            let n = (k.width * k.height) as usize;
            let sent = frames.send_if(|m| {
                m.width = k.width;
                m.height = k.height;
                m.intrinsics = [k.fx, k.fy, k.cx, k.cy];
                m.capture_stamp_ns = raw.header.stamp_ns;
                let holes = to_metric(raw.pixels(), raw.depth_unit_m, cfg.min_depth_m, cfg.max_depth_m, &mut m.depth_m[..n]);
                let fraction = holes as f64 / n as f64;
                if fraction > cfg.max_hole_fraction {
                    outcome = Err(format!("{:.0}% of the frame is holes (camera_ingest.max_hole_fraction = {})", fraction * 100.0, cfg.max_hole_fraction));
                    return false;
                }
                inpaint(&mut m.depth_m[..n], k.width as usize, k.height as usize)
            });
            match sent {
                Ok(true) => outcome = Ok(true),
                Ok(false) => {
                    if outcome.is_ok() {
                        outcome = Err("no valid pixel".into());
                    }
                }
                Err(e) => outcome = Err(format!("cannot publish: {e}")),
            }
        };
        if !camera.next_frame(Duration::from_millis(500), &mut on_frame)? {
            continue;
        }
        match outcome {
            Ok(true) => published += 1,
            Ok(false) => {}
            Err(why) => {
                rejected += 1;
                if rejected <= 5 || rejected.is_power_of_two() {
                    tracing::warn!(rejected, "rejected {why}");
                }
            }
        }
    }
    tracing::info!("stopping: {published} frames published, {rejected} rejected");
    Ok(())
}
