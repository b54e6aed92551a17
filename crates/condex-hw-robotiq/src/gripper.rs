//! [`RobotiqGripper`]: a 2F gripper as a [`Gripper`].
//!
//! [`RobotiqGripper::open`] connects and activates the gripper (unless it is active already:
//! a restart of the node must not open the fingers on a held object). A worker thread then
//! owns the link: every [`Options::poll_period`] it writes the newest command, if one came,
//! and reads the status. [`Gripper::read`] returns the newest status without waiting, and
//! [`Gripper::command`] only hands the command over, so the 1 kHz loop never waits on the
//! serial line.
//!
//! A major fault (gFLT 0x0A-0x0F), a link that closes, or three failed transactions in a row
//! end the worker: every later call reports it, naming the gripper, its port and the fault.

use crate::link::{Link, LinkError, Port};
use crate::model::{Calibration, Model};
use crate::registers::{Activation, Command, DEFAULT_SLAVE, FaultClass, Status};
use condex_hw::{Gripper, GripperReading, GripperSetpoint, HwError};
use condex_msgs::now_ns;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Failed transactions in a row that end the link (one can be noise on the line).
pub const MAX_FAILED_IN_A_ROW: u32 = 3;

/// Where the gripper is and how it is driven.
#[derive(Clone, Debug)]
pub struct Options {
    pub port: Port,
    pub slave: u8,
    pub model: Model,
    pub calibration: Calibration,
    /// The deadline of one Modbus transaction.
    pub timeout: Duration,
    /// How often the worker reads the status (and writes a new command).
    pub poll_period: Duration,
    /// How long the activation may take (a 2F-85 takes a few seconds).
    pub activation_timeout: Duration,
}

impl Options {
    /// The defaults for a gripper on `port`: slave 9, 100 ms per transaction, status every
    /// 10 ms, 15 s to activate.
    pub fn new(port: Port, model: Model, calibration: Calibration) -> Self {
        Options {
            port,
            slave: DEFAULT_SLAVE,
            model,
            calibration,
            timeout: Duration::from_millis(100),
            poll_period: Duration::from_millis(10),
            activation_timeout: Duration::from_secs(15),
        }
    }

    /// The gripper's name in messages: model, port and slave.
    pub fn device(&self) -> String {
        format!("{} at {} (slave {})", self.model, self.port, self.slave)
    }
}

/// A single-threaded tokio runtime for the link's async calls.
pub(crate) fn runtime(device: &str) -> Result<tokio::runtime::Runtime, HwError> {
    tokio::runtime::Builder::new_current_thread().enable_io().enable_time().build().map_err(|e| HwError::link(device, e))
}

pub(crate) fn link_error(device: &str, e: LinkError) -> HwError {
    HwError::Device { device: device.into(), message: e.to_string() }
}

/// Connects to the gripper and activates it if it is not active: resets it (every command
/// register zero), sets rACT and waits for gSTA 3. Returns the link and the status once active.
pub(crate) async fn connect_and_activate(o: &Options) -> Result<(Link, Status), HwError> {
    let device = o.device();
    let mut link = Link::open(&o.port, o.slave, o.timeout).await.map_err(|e| link_error(&device, e))?;
    let status = link.read_status().await.map_err(|e| link_error(&device, e))?;
    let major = status.fault.filter(|f| f.class() == FaultClass::Major);
    if status.activated && status.activation == Activation::Complete && major.is_none() {
        tracing::info!("{device}: already active (at count {}), not reactivated", status.position);
        return Ok((link, status));
    }
    if let Some(f) = major {
        tracing::warn!("{device}: {f}; a reset and a new activation clear it");
    }
    tracing::info!("{device}: activating (the fingers open and close fully: keep the space between them clear)");
    link.write_command(Command::RESET).await.map_err(|e| link_error(&device, e))?;
    // The reset must show before the rising edge of rACT (a status from before it would
    // read as the activation's).
    let reset_at = Instant::now();
    loop {
        let s = link.read_status().await.map_err(|e| link_error(&device, e))?;
        if !s.activated && s.activation == Activation::Reset {
            break;
        }
        if reset_at.elapsed() > Duration::from_secs(2) {
            return Err(HwError::Device { device, message: format!("the gripper did not reset in 2 s ({})", crate::check::describe(&s)) });
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    link.write_command(Command { activate: true, ..Command::RESET }).await.map_err(|e| link_error(&device, e))?;
    let started = Instant::now();
    loop {
        let s = link.read_status().await.map_err(|e| link_error(&device, e))?;
        match s.fault {
            Some(f) if f.class() == FaultClass::Major => {
                return Err(HwError::Device { device, message: format!("the activation failed: {f}") });
            }
            Some(f) if f.class() == FaultClass::Minor => tracing::warn!("{device}: while activating: {f}"),
            _ => {}
        }
        if s.activated && s.activation == Activation::Complete && s.fault.is_none_or(|f| f.class() != FaultClass::Major) {
            tracing::info!("{device}: active after {:.2} s (at count {})", started.elapsed().as_secs_f64(), s.position);
            return Ok((link, s));
        }
        if started.elapsed() > o.activation_timeout {
            return Err(HwError::Device {
                device,
                message: format!(
                    "the gripper never activated: gSTA is {:?} after {:.0} s; power-cycle it and check that nothing blocks the fingers",
                    s.activation,
                    o.activation_timeout.as_secs_f64()
                ),
            });
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// What the worker and the caller share.
#[derive(Default)]
struct Shared {
    reading: Mutex<Option<GripperReading>>,
    status: Mutex<Option<Status>>,
    /// Why the worker ended, and whether it is the gripper's own fault (a reset is needed).
    failed: Mutex<Option<(bool, String)>>,
    quit: AtomicBool,
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A Robotiq 2F-85 or 2F-140 on a serial port or RTU over TCP.
pub struct RobotiqGripper {
    device: String,
    options: Options,
    shared: Arc<Shared>,
    commands: Option<Sender<Command>>,
    last: Option<GripperSetpoint>,
    /// The command registers as last handed over (rACT stays set in every one).
    command: Command,
    worker: Option<JoinHandle<()>>,
}

impl RobotiqGripper {
    /// Connects, activates (see [`connect_and_activate`]) and starts the worker.
    pub fn open(options: &Options) -> Result<Self, HwError> {
        let device = options.device();
        options.calibration.validate().map_err(|e| HwError::Device { device: device.clone(), message: e.to_string() })?;
        let rt = runtime(&device)?;
        let (link, status) = rt.block_on(connect_and_activate(options))?;
        let shared = Arc::new(Shared::default());
        publish(&shared, options, status, 0.0);
        // Hold still where the fingers are until the first command.
        let command = Command { activate: true, go_to: false, position: status.position, speed: 0, force: 0 };
        let (tx, rx) = channel();
        let worker = std::thread::Builder::new()
            .name("robotiq-link".into())
            .spawn({
                let (shared, options, device) = (shared.clone(), options.clone(), device.clone());
                move || rt.block_on(run(link, &options, &device, &shared, rx))
            })
            .map_err(|e| HwError::link(device.clone(), e))?;
        Ok(Self { device, options: options.clone(), shared, commands: Some(tx), last: None, command, worker: Some(worker) })
    }

    /// The newest status registers.
    pub fn status(&self) -> Option<Status> {
        *lock(&self.shared.status)
    }

    fn failed(&self) -> Result<(), HwError> {
        match &*lock(&self.shared.failed) {
            None => Ok(()),
            Some((true, message)) => Err(HwError::Fault { device: self.device.clone(), message: message.clone() }),
            Some((false, message)) => Err(HwError::Device { device: self.device.clone(), message: message.clone() }),
        }
    }
}

/// The reading a status makes.
fn publish(shared: &Shared, o: &Options, s: Status, holding_force_n: f64) {
    let reading = GripperReading {
        width_m: o.calibration.width_m(o.model, s.position),
        force_n: if s.object.object_detected() { holding_force_n } else { 0.0 },
        moving: s.moving(),
        object_detected: s.go_to && s.object.object_detected(),
        in_hand_rotation_rad: None,
        stamp_ns: now_ns(),
    };
    *lock(&shared.reading) = Some(reading);
    *lock(&shared.status) = Some(s);
}

async fn run(link: Link, o: &Options, device: &str, shared: &Shared, rx: Receiver<Command>) {
    let mut link = Some(link);
    let mut failed_in_a_row = 0;
    let mut pending: Option<Command> = None;
    let mut last_fault = None;
    let mut holding_force_n = 0.0;
    let mut next = tokio::time::Instant::now();
    while !shared.quit.load(Ordering::Acquire) {
        while let Ok(c) = rx.try_recv() {
            pending = Some(c);
        }
        let result = async {
            let l = match link.as_mut() {
                Some(l) => l,
                None => link.insert(Link::open(&o.port, o.slave, o.timeout).await?),
            };
            if let Some(c) = pending {
                l.write_command(c).await?;
                pending = None;
                holding_force_n = if c.go_to { o.model.force_n(c.force) } else { holding_force_n };
            }
            l.read_status().await
        }
        .await;
        match result {
            Ok(s) => {
                failed_in_a_row = 0;
                if s.fault != last_fault {
                    last_fault = s.fault;
                    if let Some(f) = s.fault {
                        match f.class() {
                            FaultClass::Major => {
                                tracing::error!("{device}: {f}");
                                *lock(&shared.failed) =
                                    Some((true, format!("{f}: the gripper needs a reset; restart the node to reactivate it")));
                                publish(shared, o, s, holding_force_n);
                                return;
                            }
                            FaultClass::Minor => tracing::warn!("{device}: {f}"),
                            FaultClass::Priority => tracing::debug!("{device}: {f}"),
                        }
                    }
                }
                publish(shared, o, s, holding_force_n);
            }
            Err(e) if e.transient() && failed_in_a_row + 1 < MAX_FAILED_IN_A_ROW => {
                failed_in_a_row += 1;
                tracing::warn!("{device}: {e} (retrying on a fresh link)");
                // A late answer must not be taken for the next one: a new link (a command not
                // yet acknowledged stays pending and goes again).
                if let Some(l) = link.take() {
                    match l.reopen().await {
                        Ok(l) => link = Some(l),
                        Err(e) => tracing::warn!("{device}: reopening: {e}"),
                    }
                }
            }
            Err(e) => {
                tracing::error!("{device}: {e}");
                let message = if e.transient() { format!("{e} ({MAX_FAILED_IN_A_ROW} times in a row)") } else { e.to_string() };
                *lock(&shared.failed) = Some((false, message));
                return;
            }
        }
        next += o.poll_period;
        let now = tokio::time::Instant::now();
        if next < now {
            next = now;
        }
        tokio::time::sleep_until(next).await;
    }
}

impl Gripper for RobotiqGripper {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
        self.failed()?;
        Ok(*lock(&self.shared.reading))
    }

    fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError> {
        self.failed()?;
        let finite = match *setpoint {
            GripperSetpoint::Move { width_m, speed_m_s } => width_m.is_finite() && speed_m_s.is_finite(),
            GripperSetpoint::Grasp { width_m, speed_m_s, force_n } => width_m.is_finite() && speed_m_s.is_finite() && force_n.is_finite(),
            GripperSetpoint::Stop => true,
        };
        if !finite {
            return Err(HwError::Device {
                device: self.device.clone(),
                message: format!("refused a setpoint that is not finite: {setpoint:?}"),
            });
        }
        // The loop repeats a command while it stands: each new one goes once.
        if self.last.as_ref() == Some(setpoint) {
            return Ok(());
        }
        self.last = Some(*setpoint);
        let (model, cal) = (self.options.model, self.options.calibration);
        self.command = match *setpoint {
            GripperSetpoint::Move { width_m, speed_m_s } => {
                Command { activate: true, go_to: true, position: cal.count(model, width_m), speed: model.speed_code(speed_m_s), force: 0 }
            }
            GripperSetpoint::Grasp { width_m, speed_m_s, force_n } => Command {
                activate: true,
                go_to: true,
                position: cal.count(model, width_m),
                speed: model.speed_code(speed_m_s),
                force: model.force_code(force_n),
            },
            GripperSetpoint::Stop => Command { go_to: false, ..self.command },
        };
        let gone = || HwError::Device { device: self.device.clone(), message: "the link's worker stopped".into() };
        self.commands.as_ref().ok_or_else(gone)?.send(self.command).map_err(|_| gone())
    }
}

impl Drop for RobotiqGripper {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::Release);
        self.commands = None;
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
    }
}
