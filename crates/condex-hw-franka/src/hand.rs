//! [`FrankaHand`]: the Franka Hand as a [`Gripper`].
//!
//! The hand's move, grasp and homing commands block until the fingers stop, and the 1 kHz loop
//! must not: a worker thread runs them one at a time (a newer command replaces one still
//! queued), a second thread sends stop (which ends a running move or grasp), and a third reads
//! the hand's state stream. [`Gripper::read`] returns the newest state without waiting.

use crate::device_name;
use condex_hw::{Gripper, GripperReading, GripperSetpoint, HwError};
use condex_motion::RobotModel;
use condex_msgs::now_ns;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// What the threads share.
#[derive(Default)]
struct Shared {
    reading: Mutex<Option<GripperReading>>,
    /// The link failed (the reader's or a command's error): every later call reports it.
    failed: Mutex<Option<String>>,
    /// Moves and grasps sent and not yet finished (or dropped).
    pending: AtomicU64,
    /// The force of the grasp that holds (the hand measures none), N, as f64 bits.
    holding_force_bits: AtomicU64,
    /// Bumped by each stop: a queued command from before it is dropped.
    generation: AtomicU64,
    quit: AtomicBool,
}

/// The Franka Hand on the robot at a host.
pub struct FrankaHand {
    device: String,
    shared: Arc<Shared>,
    commands: Option<Sender<(u64, GripperSetpoint)>>,
    stops: Option<Sender<()>>,
    last: Option<GripperSetpoint>,
    max_width_m: f64,
    threads: Vec<JoinHandle<()>>,
}

impl FrankaHand {
    /// Connects to the hand (port 1338 of `host`), homes it (the fingers open fully and close
    /// once: keep the space between them clear), and starts its threads.
    pub fn open(host: &str, model: RobotModel) -> Result<Self, HwError> {
        let device = format!("{} hand", device_name(model, host));
        let gripper = franka::Gripper::new(host).map_err(|e| HwError::Device {
            device: device.clone(),
            message: format!("cannot connect: {e}; is the hand attached and enabled in Desk (End effector: Franka Hand)?"),
        })?;
        tracing::info!("{device}: server version {}; homing", gripper.server_version());
        let homed = gripper.homing().map_err(|e| HwError::Device { device: device.clone(), message: format!("homing failed: {e}") })?;
        if !homed {
            return Err(HwError::Device { device, message: "homing did not finish: check that nothing blocks the fingers".into() });
        }
        let state = gripper.read_once().map_err(|e| HwError::link(device.clone(), e))?;
        tracing::info!("{device}: homed, max width {:.4} m", state.max_width);
        let gripper = Arc::new(gripper);
        let shared = Arc::new(Shared::default());
        let (commands, command_rx) = channel();
        let (stops, stop_rx) = channel();
        let threads = vec![
            spawn("franka-hand-state", {
                let (g, s, d) = (gripper.clone(), shared.clone(), device.clone());
                move || read_states(&g, &s, &d)
            }),
            spawn("franka-hand-commands", {
                let (g, s, d) = (gripper.clone(), shared.clone(), device.clone());
                move || run_commands(&g, &s, &d, command_rx)
            }),
            spawn("franka-hand-stop", {
                let (g, d) = (gripper, device.clone());
                move || run_stops(&g, &d, stop_rx)
            }),
        ];
        Ok(Self { device, shared, commands: Some(commands), stops: Some(stops), last: None, max_width_m: state.max_width, threads })
    }

    /// The opening homing measured, m.
    pub fn max_width_m(&self) -> f64 {
        self.max_width_m
    }

    /// A move or grasp is running or queued.
    pub fn busy(&self) -> bool {
        self.shared.pending.load(Ordering::Acquire) > 0
    }

    fn failed(&self) -> Option<HwError> {
        let failed = self.shared.failed.lock().unwrap_or_else(|e| e.into_inner());
        failed.as_ref().map(|why| HwError::Device { device: self.device.clone(), message: why.clone() })
    }
}

fn spawn(name: &str, f: impl FnOnce() + Send + 'static) -> JoinHandle<()> {
    std::thread::Builder::new().name(name.into()).spawn(f).expect("spawning a hand thread")
}

fn fail(shared: &Shared, why: String) {
    let mut failed = shared.failed.lock().unwrap_or_else(|e| e.into_inner());
    failed.get_or_insert(why);
}

fn read_states(gripper: &franka::Gripper, shared: &Shared, device: &str) {
    while !shared.quit.load(Ordering::Acquire) {
        match gripper.read_once() {
            Ok(s) => {
                let force_n = if s.is_grasped { f64::from_bits(shared.holding_force_bits.load(Ordering::Acquire)) } else { 0.0 };
                let reading = GripperReading {
                    width_m: s.width,
                    force_n,
                    moving: shared.pending.load(Ordering::Acquire) > 0,
                    object_detected: s.is_grasped,
                    in_hand_rotation_rad: None,
                    stamp_ns: now_ns(),
                };
                *shared.reading.lock().unwrap_or_else(|e| e.into_inner()) = Some(reading);
            }
            Err(e) => {
                if !shared.quit.load(Ordering::Acquire) {
                    tracing::error!("{device}: the hand's state stream failed: {e}");
                    fail(shared, format!("the hand's state stream failed: {e}"));
                }
                return;
            }
        }
    }
}

fn run_commands(gripper: &franka::Gripper, shared: &Shared, device: &str, rx: Receiver<(u64, GripperSetpoint)>) {
    while let Ok(mut next) = rx.recv() {
        // The newest queued command wins.
        let mut taken = 1;
        while let Ok(newer) = rx.try_recv() {
            next = newer;
            taken += 1;
        }
        let (generation, setpoint) = next;
        if generation == shared.generation.load(Ordering::Acquire) && !shared.quit.load(Ordering::Acquire) {
            execute(gripper, shared, device, generation, setpoint);
        }
        shared.pending.fetch_sub(taken, Ordering::AcqRel);
    }
}

fn execute(gripper: &franka::Gripper, shared: &Shared, device: &str, generation: u64, setpoint: GripperSetpoint) {
    let result = match setpoint {
        GripperSetpoint::Move { width_m, speed_m_s } => {
            shared.holding_force_bits.store(0f64.to_bits(), Ordering::Release);
            gripper.move_gripper(width_m, speed_m_s)
        }
        GripperSetpoint::Grasp { width_m, speed_m_s, force_n } => {
            shared.holding_force_bits.store(force_n.to_bits(), Ordering::Release);
            // Any width counts as grasped by the hand's rule; the loop judges the width.
            gripper.grasp(width_m, speed_m_s, force_n, 0.005, 1.0)
        }
        GripperSetpoint::Stop => Ok(true),
    };
    match result {
        Ok(done) => tracing::info!("{device}: {setpoint:?} finished ({})", if done { "reached" } else { "stopped early" }),
        // A stop ends a running move or grasp with an error on the hand's side: not a failure.
        Err(e) if generation != shared.generation.load(Ordering::Acquire) => tracing::info!("{device}: {setpoint:?} ended by a stop ({e})"),
        Err(franka::FrankaError::Command(e)) => tracing::warn!("{device}: {setpoint:?} failed: {e}"),
        Err(e) => {
            tracing::error!("{device}: {setpoint:?}: {e}");
            fail(shared, format!("{setpoint:?}: {e}"));
        }
    }
}

fn run_stops(gripper: &franka::Gripper, device: &str, rx: Receiver<()>) {
    while rx.recv().is_ok() {
        while rx.try_recv().is_ok() {}
        if let Err(e) = gripper.stop() {
            tracing::warn!("{device}: stop: {e}");
        }
    }
}

impl Gripper for FrankaHand {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
        if let Some(e) = self.failed() {
            return Err(e);
        }
        Ok(*self.shared.reading.lock().unwrap_or_else(|e| e.into_inner()))
    }

    fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError> {
        if let Some(e) = self.failed() {
            return Err(e);
        }
        // The loop repeats a command while it stands (an e-stop's stop every 100 ms): each new
        // one goes once.
        if self.last.as_ref() == Some(setpoint) {
            return Ok(());
        }
        self.last = Some(*setpoint);
        let gone = || HwError::Device { device: self.device.clone(), message: "the hand's threads stopped".into() };
        match setpoint {
            GripperSetpoint::Stop => {
                self.shared.generation.fetch_add(1, Ordering::AcqRel);
                self.stops.as_ref().ok_or_else(gone)?.send(()).map_err(|_| gone())
            }
            s => {
                self.shared.pending.fetch_add(1, Ordering::AcqRel);
                let generation = self.shared.generation.load(Ordering::Acquire);
                self.commands.as_ref().ok_or_else(gone)?.send((generation, *s)).map_err(|_| gone())
            }
        }
    }
}

impl Drop for FrankaHand {
    fn drop(&mut self) {
        self.shared.quit.store(true, Ordering::Release);
        // Closing the channels ends the command and stop threads; the state thread ends at the
        // hand's next state (a few ms). A move still running finishes on the hand.
        self.commands = None;
        self.stops = None;
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}
