//! The `camera-ingest` node: raw depth frames from the camera of `hardware.camera` become
//! metric `DepthFrame`s: meters, out-of-range readings treated as holes, every hole filled.
//! The conversion writes straight into the loaned shared-memory sample, so the frame is read
//! once and written once. A frame of the wrong size, or with too many holes, is rejected,
//! counted and logged, never passed on.

use super::NodeContext;
use crate::config::CameraIngestConfig;
use crate::hardware;
use crate::runner::{Flow, Node, Pace, Telemetry, Tick};
use anyhow::{Context, Result};
use condex_bus::Publisher;
use condex_camera::ingest::{inpaint, to_metric};
use condex_camera::{CameraCalibration, CameraIntrinsics};
use condex_hw::Camera;
use condex_msgs::{DepthFrame, RawDepthFrame};
use std::time::Duration;

/// The calibration's intrinsics must be those the camera reports
/// ([`CameraIntrinsics::agrees_with`]): otherwise the calibration, and its hand-eye pose with
/// it, belongs to another camera or resolution.
fn check_intrinsics(k: &CameraIntrinsics, d: &condex_hw::Intrinsics, path: &std::path::Path) -> Result<CameraIntrinsics> {
    let device = CameraIntrinsics { width: d.width, height: d.height, fx: d.fx, fy: d.fy, cx: d.cx, cy: d.cy };
    if !device.agrees_with(k) {
        anyhow::bail!(
            "the camera calibration {} has intrinsics {}, but the camera reports {}: the calibration is for another camera or resolution; put the camera's [intrinsics] (written into hardware.realsense.intrinsics_dir) into it and redo the hand-eye calibration",
            path.display(),
            k.describe(),
            device.describe()
        );
    }
    Ok(device)
}

pub struct CameraIngest {
    cfg: CameraIngestConfig,
    k: CameraIntrinsics,
    camera: Box<dyn Camera>,
    frames: Publisher<DepthFrame>,
    published: u64,
    rejected: u64,
}

impl Node for CameraIngest {
    const NAME: crate::NodeName = crate::NodeName::CameraIngest;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let path = &ctx.config.calibration.camera;
        let calibration = CameraCalibration::load(path)
            .with_context(|| format!("the camera calibration (field `calibration.camera` = {})", path.display()))?;
        let mut k = calibration.intrinsics;
        let camera = hardware::open_camera(ctx)?;
        if let Some(device) = camera.intrinsics() {
            // The device's own figures go out with the frames (the calibration agrees).
            k = check_intrinsics(&k, &device, path)?;
        }
        let frames = ctx.bus.publisher::<DepthFrame>(&ctx.topics.depth, "camera_depth_optical_frame")?;
        tracing::info!("expecting {}x{} frames", k.width, k.height);
        Ok(Some(Self { cfg: ctx.config.camera_ingest.clone(), k, camera, frames, published: 0, rejected: 0 }))
    }

    fn pace(&self) -> Pace {
        Pace::SelfPaced
    }

    fn step(&mut self, _ctx: &NodeContext, _tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        let (k, cfg, frames) = (self.k, &self.cfg, &mut self.frames);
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
                    outcome = Err(format!(
                        "{:.0}% of the frame is holes (camera_ingest.max_hole_fraction = {})",
                        fraction * 100.0,
                        cfg.max_hole_fraction
                    ));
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
        let got = self.camera.next_frame(Duration::from_millis(100), &mut on_frame)?;
        if self.camera.termination_requested() {
            return Ok(Flow::Stop);
        }
        if !got {
            return Ok(Flow::Continue);
        }
        match outcome {
            Ok(true) => self.published += 1,
            Ok(false) => {}
            Err(why) => {
                self.rejected += 1;
                if self.rejected <= 5 || self.rejected.is_power_of_two() {
                    tracing::warn!(rejected = self.rejected, "rejected {why}");
                }
            }
        }
        Ok(Flow::Continue)
    }

    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        tracing::info!("stopping: {} frames published, {} rejected", self.published, self.rejected);
        Ok(())
    }
}
