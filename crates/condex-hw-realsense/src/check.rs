//! The self-test `condex hw check realsense` runs: the attached cameras listed, then a few
//! seconds of the stream (or a recording played through) with the frame rate, the drops, the
//! share of valid pixels and the depth at the image center.

use crate::camera::{Options, Ready, RealsenseCamera};
use condex_bus::Bus;
use condex_hw::{Camera, HwError};
use std::process::Command;
use std::time::{Duration, Instant};

/// What the stream showed.
#[derive(Clone, Debug)]
pub struct Report {
    pub ready: Ready,
    pub frames: u64,
    pub dropped: u64,
    pub seconds: f64,
    /// Frames per second over the frames received.
    pub fps: f64,
    /// The share of pixels with a reading, over every frame.
    pub valid_share: f64,
    /// The median depth of the valid pixels in the 11x11 pixels at the image center, m, in the
    /// last frame (`None` if none of them is valid).
    pub center_depth_m: Option<f64>,
    /// The frames' stamps always increased.
    pub stamps_increase: bool,
}

/// The attached cameras, one line each (name, serial, firmware, USB type).
pub fn list(python: &std::path::Path) -> Result<Vec<String>, HwError> {
    let device = "RealSense";
    let out = Command::new(python)
        .arg("-c")
        .arg(crate::camera::NODE_SCRIPT)
        .arg("--list")
        .output()
        .map_err(|e| HwError::Device { device: device.into(), message: format!("cannot run {}: {e}", python.display()) })?;
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(text.lines().last().unwrap_or("")).map_err(|_| HwError::Device {
        device: device.into(),
        message: format!("the camera process listed nothing ({}): {}", out.status, String::from_utf8_lossy(&out.stderr)),
    })?;
    if let Some(m) = v.get("message").and_then(|m| m.as_str()) {
        return Err(HwError::Device { device: device.into(), message: m.into() });
    }
    let devices = v.get("devices").and_then(|d| d.as_array()).cloned().unwrap_or_default();
    Ok(devices
        .iter()
        .map(|d| {
            let f = |k: &str| d.get(k).and_then(|x| x.as_str()).unwrap_or("").to_string();
            format!("{} serial {} firmware {} USB {}", f("name"), f("serial"), f("firmware"), f("usb"))
        })
        .collect())
}

/// Streams for `seconds` (a recording: to its end, or `seconds`, whichever comes first), on
/// a bus namespace of its own (`hwcheck-<pid>`), so a running cell is not disturbed.
pub fn run(options: &Options, seconds: f64) -> Result<Report, HwError> {
    let bus = Bus::open("hw-check", &format!("hwcheck-{}", std::process::id()))
        .map_err(|e| HwError::Device { device: "RealSense".into(), message: e.to_string() })?;
    let mut camera = RealsenseCamera::open(&bus, options)?;
    let started = Instant::now();
    let (mut valid, mut pixels, mut center, mut last_stamp, mut stamps_increase) = (0u64, 0u64, None, 0u64, true);
    let (mut first_frame, mut last_frame) = (None, None);
    while started.elapsed().as_secs_f64() < seconds && !camera.ended() {
        camera.next_frame(Duration::from_millis(200), &mut |f| {
            let px = f.pixels();
            valid += px.iter().filter(|&&d| d != 0).count() as u64;
            pixels += px.len() as u64;
            stamps_increase &= f.header.stamp_ns > last_stamp;
            last_stamp = f.header.stamp_ns;
            let (w, h) = (f.width as usize, f.height as usize);
            let mut around: Vec<u16> = (h / 2 - 5..=h / 2 + 5)
                .flat_map(|y| (w / 2 - 5..=w / 2 + 5).map(move |x| (x, y)))
                .map(|(x, y)| px[y * w + x])
                .filter(|&d| d != 0)
                .collect();
            around.sort_unstable();
            center = around.get(around.len() / 2).map(|&d| f64::from(d) * f64::from(f.depth_unit_m));
            first_frame.get_or_insert_with(Instant::now);
            last_frame = Some(Instant::now());
        })?;
    }
    let frames = camera.received;
    let span = match (first_frame, last_frame) {
        (Some(a), Some(b)) => (b - a).as_secs_f64(),
        _ => 0.0,
    };
    Ok(Report {
        ready: camera.ready().clone(),
        frames,
        dropped: camera.dropped,
        seconds: started.elapsed().as_secs_f64(),
        fps: if frames > 1 && span > 0.0 { (frames - 1) as f64 / span } else { 0.0 },
        valid_share: if pixels > 0 { valid as f64 / pixels as f64 } else { 0.0 },
        center_depth_m: center,
        stamps_increase,
    })
}
