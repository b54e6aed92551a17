//! [`RealsenseCamera`]: the camera process started, watched and ended, and its frames taken
//! from the bus as a [`Camera`].

use condex_bus::{Bus, Subscriber};
use condex_hw::{Camera, HwError, Intrinsics};
use condex_msgs::RawDepthFrame;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

/// The camera process's script, carried in the binary.
pub const NODE_SCRIPT: &str = include_str!("../python/realsense_node.py");

/// The bus topic the camera process publishes on (under the cell's namespace).
pub const TOPIC: &str = "hw/realsense/raw_depth";

/// Where the frames come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Source {
    /// A camera: the one with this serial number, or the only one attached.
    Camera { serial: Option<String> },
    /// A librealsense recording (`.db3`), played once.
    Playback { path: PathBuf, realtime: bool },
}

/// A librealsense post-processing filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Filter {
    /// librealsense's temporal filter (smooths each pixel over the last frames).
    Temporal,
    /// librealsense's hole filling (fills missing pixels from their neighbours).
    HoleFilling,
}

impl Filter {
    fn name(self) -> &'static str {
        match self {
            Filter::Temporal => "temporal",
            Filter::HoleFilling => "hole-filling",
        }
    }
}

/// How to start the camera.
#[derive(Clone, Debug)]
pub struct Options {
    /// The Python that has pyrealsense2 and iceoryx2 (`scripts/realsense/setup.sh` makes one).
    pub python: PathBuf,
    pub source: Source,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// Applied in the order given.
    pub filters: Vec<Filter>,
    /// librealsense's hole-filling mode (0 from the left, 1 the farthest around, 2 the nearest).
    pub hole_filling_mode: u8,
    /// Where the device's intrinsics are written, with their provenance.
    pub intrinsics_dir: Option<PathBuf>,
    /// How long the camera may take to start streaming.
    pub start_timeout: Duration,
}

impl Options {
    /// A 640x480 Z16 stream at 30 fps from `source`, no filters.
    pub fn new(python: PathBuf, source: Source) -> Self {
        Options {
            python,
            source,
            width: 640,
            height: 480,
            fps: 30,
            filters: Vec::new(),
            hole_filling_mode: 1,
            intrinsics_dir: None,
            start_timeout: Duration::from_secs(30),
        }
    }

    fn name(&self) -> String {
        match &self.source {
            Source::Camera { serial: Some(s) } => format!("RealSense {s}"),
            Source::Camera { serial: None } => "RealSense".into(),
            Source::Playback { path, .. } => format!("RealSense recording {}", path.display()),
        }
    }
}

/// What the camera process said when it started streaming.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct Ready {
    /// The device in words (`the RealSense 123456789` or `the recording FILE`).
    pub device: String,
    pub name: String,
    pub serial: String,
    pub firmware: String,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    pub depth_unit_m: f64,
    /// fx, fy, cx, cy, pixels.
    pub intrinsics: [f64; 4],
    pub distortion: String,
    pub intrinsics_file: Option<PathBuf>,
}

#[derive(serde::Deserialize)]
#[serde(tag = "event", rename_all = "lowercase")]
enum Event {
    Ready(Ready),
    Error {
        message: String,
    },
    End,
    #[serde(other)]
    Other,
}

/// A RealSense depth camera (or recording) as a [`Camera`].
pub struct RealsenseCamera {
    device: String,
    child: Child,
    stdin: Option<ChildStdin>,
    events: Receiver<Event>,
    frames: Subscriber<RawDepthFrame>,
    waitset: condex_bus::WaitSet,
    ready: Ready,
    terminated: bool,
    ended: bool,
    last_seq: Option<u64>,
    /// Frames the camera numbered but this side never saw (gaps in the frame numbers).
    pub dropped: u64,
    pub received: u64,
}

/// Waits up to 2 s for the process to end, then kills it.
fn reap(child: &mut Child) -> String {
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(2) {
        if let Ok(Some(status)) = child.try_wait() {
            return status.to_string();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    child.wait().map(|s| format!("{s}, killed after 2 s")).unwrap_or_default()
}

fn device_error(device: &str, message: impl Into<String>) -> HwError {
    HwError::Device { device: device.into(), message: message.into() }
}

impl RealsenseCamera {
    /// Starts the camera process and waits until it streams.
    pub fn open(bus: &Bus, options: &Options) -> Result<Self, HwError> {
        let device = options.name();
        if !options.python.exists() {
            return Err(device_error(
                &device,
                format!(
                    "{} does not exist: run scripts/realsense/setup.sh (pyrealsense2 and iceoryx2 in a venv), or set hardware.realsense.python",
                    options.python.display()
                ),
            ));
        }
        // Subscribe before the process publishes, so no first frame is missed.
        let frames = bus.subscriber::<RawDepthFrame>(TOPIC).map_err(|e| device_error(&device, e.to_string()))?;
        let waitset = bus.waitset().map_err(|e| device_error(&device, e.to_string()))?;
        let mut cmd = Command::new(&options.python);
        cmd.arg("-c").arg(NODE_SCRIPT).args(["--namespace", bus.namespace(), "--topic", TOPIC]);
        cmd.args(["--width", &options.width.to_string(), "--height", &options.height.to_string(), "--fps", &options.fps.to_string()]);
        match &options.source {
            Source::Camera { serial: Some(s) } => {
                cmd.args(["--serial", s]);
            }
            Source::Camera { serial: None } => {}
            Source::Playback { path, realtime } => {
                cmd.arg("--playback").arg(path).args(["--playback-realtime", if *realtime { "1" } else { "0" }]);
            }
        }
        if !options.filters.is_empty() {
            let names: Vec<_> = options.filters.iter().map(|f| f.name()).collect();
            cmd.args(["--filters", &names.join(","), "--hole-filling-mode", &options.hole_filling_mode.to_string()]);
        }
        if let Some(dir) = &options.intrinsics_dir {
            cmd.arg("--intrinsics-dir").arg(dir);
        }
        let mut child = cmd
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| device_error(&device, format!("cannot start the camera process with {}: {e}", options.python.display())))?;
        let stdout = child.stdout.take().expect("piped");
        let (tx, events) = channel();
        std::thread::Builder::new()
            .name("realsense-events".into())
            .spawn(move || {
                for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                    match serde_json::from_str::<Event>(&line) {
                        Ok(e) => {
                            if tx.send(e).is_err() {
                                return;
                            }
                        }
                        Err(_) => tracing::info!("realsense: {line}"),
                    }
                }
            })
            .map_err(|e| device_error(&device, format!("cannot start a thread: {e}")))?;
        let stdin = child.stdin.take();
        let started = Instant::now();
        let ready = loop {
            match events.recv_timeout(Duration::from_millis(100)) {
                Ok(Event::Ready(r)) => break r,
                Ok(Event::Error { message }) => {
                    reap(&mut child);
                    return Err(device_error(&device, message));
                }
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => {
                    if let Ok(Some(status)) = child.try_wait() {
                        return Err(device_error(
                            &device,
                            format!("the camera process exited ({status}) before it streamed; its log is above"),
                        ));
                    }
                    if started.elapsed() > options.start_timeout {
                        let _ = child.kill();
                        let _ = child.wait();
                        return Err(device_error(
                            &device,
                            format!("the camera did not start streaming in {} s", options.start_timeout.as_secs()),
                        ));
                    }
                }
                Err(RecvTimeoutError::Disconnected) => {
                    let status = reap(&mut child);
                    return Err(device_error(
                        &device,
                        format!("the camera process exited ({status}) before it streamed; its log is above"),
                    ));
                }
            }
        };
        let device = format!("RealSense {} {} ({})", ready.name, ready.serial, ready.device);
        tracing::info!(
            "{device}: streaming {}x{} Z16 at {} fps, depth unit {} m, fx {:.2} fy {:.2} cx {:.2} cy {:.2}, firmware {}{}",
            ready.width,
            ready.height,
            ready.fps,
            ready.depth_unit_m,
            ready.intrinsics[0],
            ready.intrinsics[1],
            ready.intrinsics[2],
            ready.intrinsics[3],
            ready.firmware,
            ready.intrinsics_file.as_ref().map(|p| format!("; intrinsics written to {}", p.display())).unwrap_or_default()
        );
        Ok(RealsenseCamera {
            device,
            child,
            stdin,
            events,
            frames,
            waitset,
            ready,
            terminated: false,
            ended: false,
            last_seq: None,
            dropped: 0,
            received: 0,
        })
    }

    /// What the camera reported at start.
    pub fn ready(&self) -> &Ready {
        &self.ready
    }

    /// The camera process's id.
    pub fn process_id(&self) -> u32 {
        self.child.id()
    }

    /// A recording played to its end.
    pub fn ended(&self) -> bool {
        self.ended
    }

    fn take(&mut self, f: &RawDepthFrame, on_frame: &mut dyn FnMut(&RawDepthFrame)) {
        if let Some(last) = self.last_seq
            && f.header.seq > last + 1
        {
            let gap = f.header.seq - last - 1;
            self.dropped += gap;
            tracing::warn!("{}: {gap} frames dropped before frame {} ({} in all)", self.device, f.header.seq, self.dropped);
        }
        self.last_seq = Some(f.header.seq);
        self.received += 1;
        on_frame(f);
    }

    /// Reads the process's news: an error ends the camera, the end of a recording is noted.
    /// After a stop request the process may end on its own (it saw the signal too): no error.
    fn check_process(&mut self) -> Result<(), HwError> {
        if self.terminated {
            return Ok(());
        }
        while let Ok(e) = self.events.try_recv() {
            match e {
                Event::Error { message } => return Err(device_error(&self.device, message)),
                Event::End => {
                    if !self.ended {
                        tracing::info!("{}: the recording ended after {} frames", self.device, self.received);
                    }
                    self.ended = true;
                }
                Event::Ready(_) | Event::Other => {}
            }
        }
        if !self.ended
            && let Ok(Some(status)) = self.child.try_wait()
        {
            return Err(device_error(&self.device, format!("the camera process exited ({status}); its log is above")));
        }
        Ok(())
    }
}

impl Camera for RealsenseCamera {
    fn next_frame(&mut self, timeout: Duration, on_frame: &mut dyn FnMut(&RawDepthFrame)) -> Result<bool, HwError> {
        let bus_error = |e: condex_bus::BusError| device_error("RealSense frames", e.to_string());
        if let Some(f) = self.frames.receive().map_err(bus_error)? {
            self.take(&f, on_frame);
            return Ok(true);
        }
        self.check_process()?;
        let guard = self
            .waitset
            .attach_notification(self.frames.listener())
            .map_err(|e| device_error(&self.device, format!("cannot wait on {}: {e:?}", self.frames.topic())))?;
        // Only SIGINT/SIGTERM stop: a wait interrupted by another signal (the process was
        // stopped and continued) goes on.
        if let Ok(iceoryx2::waitset::WaitSetRunResult::TerminationRequest) =
            self.waitset.wait_and_process_once_with_timeout(|_| iceoryx2::prelude::CallbackProgression::Stop, timeout)
        {
            self.terminated = true;
        }
        drop(guard);
        self.frames.clear_events();
        match self.frames.receive().map_err(bus_error)? {
            Some(f) => {
                self.take(&f, on_frame);
                Ok(true)
            }
            None => {
                self.check_process()?;
                Ok(false)
            }
        }
    }

    fn termination_requested(&self) -> bool {
        self.terminated
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        let [fx, fy, cx, cy] = self.ready.intrinsics;
        Some(Intrinsics { width: self.ready.width, height: self.ready.height, fx, fy, cx, cy })
    }
}

impl Drop for RealsenseCamera {
    fn drop(&mut self) {
        // Closing its standard input ends the camera process; a stuck one is killed.
        drop(self.stdin.take());
        reap(&mut self.child);
    }
}
