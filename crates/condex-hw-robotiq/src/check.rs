//! The self-test `condex hw check robotiq` runs on a new gripper.
//!
//! Without `yes`: connect, read the status and time the status read, moving nothing (the
//! activation moves the fingers, so an inactive gripper stays inactive). With `yes`: activate
//! if needed, open fully, close fully on nothing, open again, and report the fully-open and
//! fully-closed counts (the [`Calibration`] for the cell config), the closing time and speed,
//! and any fault. [`Report::passed`] is false on a fault, an object between the fingers, or a
//! motion that never ends.

use crate::gripper::{Options, connect_and_activate, link_error, runtime};
use crate::link::Link;
use crate::model::Calibration;
use crate::registers::{Command, Status};
use condex_hw::HwError;
use std::time::{Duration, Instant};

/// What the check found.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// Lines for a person, in order.
    pub lines: Vec<String>,
    /// Every failure, in words.
    pub failures: Vec<String>,
    /// The counts measured with `yes`.
    pub calibration: Option<Calibration>,
    /// A full close on nothing at full speed, s.
    pub close_s: Option<f64>,
    /// Status read round trips, ms (median and worst of 20).
    pub read_ms_p50: f64,
    pub read_ms_max: f64,
}

impl Report {
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// How long a full stroke may take before the check calls it stuck.
const MOTION_TIMEOUT: Duration = Duration::from_secs(10);

/// Runs the check.
pub fn run(options: &Options, yes: bool) -> Result<Report, HwError> {
    let device = options.device();
    let rt = runtime(&device)?;
    rt.block_on(async {
        let mut report = Report::default();
        let mut link = Link::open(&options.port, options.slave, options.timeout).await.map_err(|e| link_error(&device, e))?;
        let mut times = Vec::new();
        let mut status = None;
        for _ in 0..20 {
            let t = Instant::now();
            status = Some(link.read_status().await.map_err(|e| link_error(&device, e))?);
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        (report.read_ms_p50, report.read_ms_max) = (times[times.len() / 2], times[times.len() - 1]);
        let status = status.expect("20 reads");
        report.lines.push(format!("{device}: answering; status read {:.1} ms median, {:.1} ms worst of 20", report.read_ms_p50, report.read_ms_max));
        report.lines.push(describe(&status));
        if !yes {
            report.lines.push("nothing moved: add --yes to activate, open and close the fingers (keep the space between them clear)".into());
            if let Some(f) = status.fault {
                report.failures.push(f.to_string());
            }
            return Ok(report);
        }
        drop(link);
        let (mut link, _) = connect_and_activate(options).await?;
        let full = |position| Command { activate: true, go_to: true, position, speed: 255, force: 0 };
        let (open, _) = go(&mut link, full(0), &device).await?;
        let (closed, close_s) = go(&mut link, full(255), &device).await?;
        let (reopened, _) = go(&mut link, full(0), &device).await?;
        for (what, s) in [("open", &open), ("closed", &closed), ("reopened", &reopened)] {
            if let Some(f) = s.fault {
                report.failures.push(format!("{what}: {f}"));
            }
            if s.object.object_detected() {
                report.failures.push(format!("{what}: the fingers stopped on something at count {}: clear the space between them", s.position));
            }
        }
        let calibration = Calibration { open_count: open.position, closed_count: closed.position };
        report.lines.push(format!(
            "fully open at count {}, fully closed at count {} (reopened at {}); full close at full speed in {close_s:.2} s ({:.0} mm/s over the {:.0} mm stroke)",
            open.position,
            closed.position,
            reopened.position,
            options.model.stroke_m() * 1e3 / close_s,
            options.model.stroke_m() * 1e3,
        ));
        match calibration.validate() {
            Ok(()) => {
                report.lines.push(format!(
                    "for the cell config, [hardware.robotiq]:\nopen_count = {}\nclosed_count = {}",
                    calibration.open_count, calibration.closed_count
                ));
                report.calibration = Some(calibration);
            }
            Err(e) => report.failures.push(e.to_string()),
        }
        report.close_s = Some(close_s);
        Ok(report)
    })
}

/// Sends a motion and waits for it to end; the final status and how long it took, s.
async fn go(link: &mut Link, command: Command, device: &str) -> Result<(Status, f64), HwError> {
    link.write_command(command).await.map_err(|e| link_error(device, e))?;
    let t = Instant::now();
    loop {
        let s = link.read_status().await.map_err(|e| link_error(device, e))?;
        // The echo of the request tells that the gripper took this command.
        if s.position_request == command.position && s.motion_done() {
            return Ok((s, t.elapsed().as_secs_f64()));
        }
        if t.elapsed() > MOTION_TIMEOUT {
            return Err(HwError::Device {
                device: device.into(),
                message: format!(
                    "the fingers did not reach count {} in {} s (at {})",
                    command.position,
                    MOTION_TIMEOUT.as_secs(),
                    s.position
                ),
            });
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// The status in words.
pub fn describe(s: &Status) -> String {
    format!(
        "status: gACT {} gSTA {:?} gGTO {} gOBJ {:?}; fault: {}; position {} (requested {}), current {} mA",
        u8::from(s.activated),
        s.activation,
        u8::from(s.go_to),
        s.object,
        s.fault.map_or("none".into(), |f| f.to_string()),
        s.position,
        s.position_request,
        u32::from(s.current) * 10,
    )
}
