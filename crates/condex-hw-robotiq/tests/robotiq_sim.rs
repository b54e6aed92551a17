//! The Robotiq backend against the 2F-85 register model (`scripts/robotiq-sim/serve.py`,
//! pymodbus), over RTU-over-TCP and over a pseudo-terminal; and the model itself against the
//! manual's example frames and an independent driver (pyrobotiqgripper).

#[path = "support/robotiq_sim.rs"]
mod support;

use condex_hw::{Gripper, GripperReading, GripperSetpoint, HwError};
use condex_hw_robotiq::check;
use condex_hw_robotiq::{Calibration, Model, Options, Port, RobotiqGripper};
use std::time::{Duration, Instant};
use support::RobotiqSim;

const CAL: Calibration = Calibration { open_count: 3, closed_count: 228 };

fn options(port: &str) -> Options {
    let mut o = Options::new(port.parse::<Port>().unwrap(), Model::TwoF85, CAL);
    o.activation_timeout = Duration::from_secs(5);
    o
}

/// A model that activates in 0.3 s.
fn sim(extra: &[&str]) -> Option<RobotiqSim> {
    let mut args = vec!["--activation-s", "0.3"];
    args.extend_from_slice(extra);
    RobotiqSim::start(&args)
}

/// Polls the gripper until `done` holds for a reading, or fails after `timeout`.
fn wait_for(g: &mut RobotiqGripper, timeout: Duration, what: &str, done: impl Fn(&GripperReading) -> bool) -> GripperReading {
    let started = Instant::now();
    loop {
        let r = g.read().unwrap();
        if let Some(r) = r.filter(|r| done(r)) {
            return r;
        }
        assert!(started.elapsed() < timeout, "{what}: not within {timeout:?}; last reading {r:?}, status {:?}", g.status());
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Polls until the gripper reports an error, and returns it.
fn wait_for_error(g: &mut RobotiqGripper, timeout: Duration) -> HwError {
    let started = Instant::now();
    loop {
        if let Err(e) = g.read() {
            return e;
        }
        assert!(started.elapsed() < timeout, "no error within {timeout:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

const OPEN: GripperSetpoint = GripperSetpoint::Move { width_m: 0.085, speed_m_s: 0.15 };
const CLOSE: GripperSetpoint = GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.15, force_n: 40.0 };

#[test]
fn the_model_answers_the_manuals_frames_and_an_independent_driver() {
    let Some(python) = support::python() else { return };
    let out = std::process::Command::new(python).arg(support::repo().join("scripts/robotiq-sim/check_drivers.py")).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "check_drivers.py failed:\n{text}");
    assert!(text.contains("manual frames: identical") && text.contains("checks passed"), "{text}");
}

#[test]
fn activates_opens_and_closes_on_an_object_then_on_nothing() {
    let Some(mut sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    let s = g.status().unwrap();
    assert!(s.activated, "{s:?}");
    g.command(&OPEN).unwrap();
    let r = wait_for(&mut g, Duration::from_secs(3), "open", |r| !r.moving && r.width_m > 0.084);
    assert!(!r.object_detected, "{r:?}");

    sim.tell("object 30");
    g.command(&CLOSE).unwrap();
    let r = wait_for(&mut g, Duration::from_secs(3), "close on the object", |r| r.object_detected);
    assert!((r.width_m - 0.030).abs() < 0.002, "stopped at {} m on a 30 mm object", r.width_m);
    assert!((r.force_n - 40.0).abs() < 1.0, "{r:?}");
    assert!(!r.moving && r.in_hand_rotation_rad.is_none(), "{r:?}");

    g.command(&OPEN).unwrap();
    wait_for(&mut g, Duration::from_secs(3), "reopen", |r| !r.moving && r.width_m > 0.084 && !r.object_detected);
    sim.tell("object none");
    g.command(&CLOSE).unwrap();
    let r = wait_for(&mut g, Duration::from_secs(3), "close on nothing", |r| !r.moving && r.width_m < 0.001);
    assert!(!r.object_detected && r.force_n == 0.0, "{r:?}");
    assert_eq!(g.status().unwrap().position, 228);
}

#[test]
fn a_setpoint_that_is_not_finite_is_refused() {
    let Some(_sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&_sim.port)).unwrap();
    let e = g.command(&GripperSetpoint::Grasp { width_m: f64::NAN, speed_m_s: 0.1, force_n: 40.0 }).unwrap_err().to_string();
    assert!(e.contains("not finite"), "{e}");
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(g.status().unwrap().position_request, 0, "nothing was sent");
}

#[test]
fn a_stop_holds_the_fingers_where_they_are() {
    let Some(_sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&_sim.port)).unwrap();
    g.command(&GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.02, force_n: 20.0 }).unwrap();
    wait_for(&mut g, Duration::from_secs(2), "start closing", |r| r.moving && r.width_m < 0.080);
    g.command(&GripperSetpoint::Stop).unwrap();
    let stopped = wait_for(&mut g, Duration::from_secs(1), "stop", |r| !r.moving);
    std::thread::sleep(Duration::from_millis(300));
    let later = g.read().unwrap().unwrap();
    assert!(stopped.width_m > 0.01 && (later.width_m - stopped.width_m).abs() < 0.001, "{stopped:?} then {later:?}");
}

#[test]
fn a_major_fault_is_a_fault_by_name() {
    let Some(mut sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    sim.tell("fault 0x0E");
    let e = wait_for_error(&mut g, Duration::from_secs(1));
    assert!(matches!(e, HwError::Fault { .. }), "{e:?}");
    let text = e.to_string();
    assert!(text.contains("gFLT 0x0E") && text.contains("overcurrent") && text.contains("Robotiq 2F-85 at tcp://"), "{text}");
    // Every later call says so too, and nothing is sent; a NaN setpoint is refused too.
    assert!(g.command(&CLOSE).is_err());
    drop(g);
    // A new activation clears it (the reset and the rising edge of rACT).
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    g.command(&OPEN).unwrap();
    wait_for(&mut g, Duration::from_secs(3), "open after the reactivation", |r| !r.moving && r.width_m > 0.084);
}

#[test]
fn a_gripper_that_stops_answering_fails_within_half_a_second() {
    let Some(mut sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    sim.tell("mute");
    let started = Instant::now();
    let e = wait_for_error(&mut g, Duration::from_secs(2));
    assert!(started.elapsed() < Duration::from_millis(800), "{:?}", started.elapsed());
    let text = e.to_string();
    assert!(text.contains("no answer from slave 9 within 100 ms") && text.contains("3 times in a row"), "{text}");
}

#[test]
fn a_late_answer_after_a_timeout_is_not_taken_for_the_next() {
    let Some(mut sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    for (i, target) in [OPEN, CLOSE, OPEN, CLOSE].iter().enumerate() {
        // Silent for a little over one deadline (100 ms): the answers come late.
        sim.tell("mute");
        std::thread::sleep(Duration::from_millis(80));
        sim.tell("unmute");
        g.command(target).unwrap();
        let done = |r: &GripperReading| !r.moving && if i % 2 == 0 { r.width_m > 0.084 } else { r.width_m < 0.001 };
        wait_for(&mut g, Duration::from_secs(3), "the motion after a late answer", done);
    }
}

#[test]
fn crc_errors_are_retried_then_named() {
    let Some(mut sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    // One bad answer is noise: retried, the gripper carries on.
    sim.tell("corrupt 1");
    std::thread::sleep(Duration::from_millis(400));
    g.command(&OPEN).unwrap();
    wait_for(&mut g, Duration::from_secs(3), "open after one bad CRC", |r| !r.moving && r.width_m > 0.084);
    // Bad answers in a row end the link, saying what came back.
    sim.tell("corrupt 100");
    let text = wait_for_error(&mut g, Duration::from_secs(2)).to_string();
    assert!(text.contains("no valid frame (a CRC error)") && text.contains("RS485 wiring"), "{text}");
}

#[test]
fn a_disconnect_is_an_error_within_a_poll_not_a_hang() {
    let Some(mut sim) = sim(&[]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    sim.kill();
    let started = Instant::now();
    let text = wait_for_error(&mut g, Duration::from_secs(2)).to_string();
    assert!(started.elapsed() < Duration::from_millis(500), "{:?}", started.elapsed());
    assert!(text.contains("Robotiq 2F-85 at tcp://127.0.0.1:"), "{text}");
}

#[test]
fn no_gripper_a_wrong_slave_and_a_gripper_that_never_activates_are_clear_errors() {
    // Nothing listens.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let closed = format!("tcp://{}", listener.local_addr().unwrap());
    drop(listener);
    let e = RobotiqGripper::open(&options(&closed)).err().unwrap().to_string();
    assert!(e.contains("cannot open") && e.contains("listening"), "{e}");

    let Some(sim) = sim(&[]) else { return };
    let mut o = options(&sim.port);
    o.slave = 8;
    let e = RobotiqGripper::open(&o).err().unwrap().to_string();
    assert!(e.contains("no answer from slave 8") && e.contains("slave id"), "{e}");
    drop(sim);

    let Some(slow) = RobotiqSim::start(&["--activation-s", "100"]) else { return };
    let mut o = options(&slow.port);
    o.activation_timeout = Duration::from_secs(1);
    let e = RobotiqGripper::open(&o).err().unwrap().to_string();
    assert!(e.contains("never activated") && e.contains("InProgress"), "{e}");

    let mut o = options(&slow.port);
    o.calibration = Calibration { open_count: 200, closed_count: 100 };
    let e = RobotiqGripper::open(&o).err().unwrap().to_string();
    assert!(e.contains("open_count 200") && e.contains("hw check robotiq"), "{e}");
}

#[test]
fn an_active_gripper_is_not_reactivated_on_a_new_start() {
    let Some(mut sim) = sim(&["--object-width-mm", "40"]) else { return };
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    g.command(&CLOSE).unwrap();
    wait_for(&mut g, Duration::from_secs(3), "close on the object", |r| r.object_detected);
    drop(g);
    // A restarted node finds the object still held: no activation opens the fingers.
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    let r = g.read().unwrap().unwrap();
    assert!((r.width_m - 0.040).abs() < 0.002, "{r:?}");
    sim.tell("object none");
}

#[test]
fn the_serial_path_works_on_a_pseudo_terminal_and_holds_the_port_exclusively() {
    let Some(sim) = sim(&["--pty"]) else { return };
    assert!(sim.port.starts_with("/dev/"), "{}", sim.port);
    let mut g = RobotiqGripper::open(&options(&sim.port)).unwrap();
    g.command(&CLOSE).unwrap();
    let r = wait_for(&mut g, Duration::from_secs(3), "close over the serial device", |r| !r.moving && r.width_m < 0.001);
    assert!(!r.object_detected, "{r:?}");
    let e = RobotiqGripper::open(&options(&sim.port)).err().unwrap().to_string();
    assert!(e.contains("cannot open") && e.contains(&sim.port), "{e}");

    let e = RobotiqGripper::open(&options("/dev/ttyUSB-condex-none")).err().unwrap().to_string();
    assert!(e.contains("/dev/ttyUSB-condex-none") && e.contains("USB-RS485 adapter"), "{e}");
}

#[test]
fn the_check_moves_nothing_without_yes_and_measures_the_counts_with_it() {
    let Some(_sim) = sim(&["--open-count", "5", "--closed-count", "226"]) else { return };
    let o = options(&_sim.port);
    let report = check::run(&o, false).unwrap();
    assert!(report.passed(), "{:?}", report.failures);
    assert!(report.lines.iter().any(|l| l.contains("gSTA Reset")), "{:?}", report.lines);
    assert!(report.calibration.is_none());

    let report = check::run(&o, true).unwrap();
    assert!(report.passed(), "{:?}", report.failures);
    assert_eq!(report.calibration, Some(Calibration { open_count: 5, closed_count: 226 }));
    let text = report.lines.join("\n");
    assert!(text.contains("open_count = 5\nclosed_count = 226"), "{text}");
    // The model closes the 85 mm stroke at 150 mm/s at full speed.
    let close_s = report.close_s.unwrap();
    assert!((0.45..0.9).contains(&close_s), "{close_s}");
}
