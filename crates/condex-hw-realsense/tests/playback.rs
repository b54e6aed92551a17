//! The RealSense backend on librealsense recordings: each test writes a recording of
//! synthetic frames with librealsense's own software device and recorder
//! (`scripts/realsense/make_recording.py`), and plays it back through the real camera
//! process (pyrealsense2 2.59, iceoryx2's Python bindings) into the bus.

#[path = "support/realsense.rs"]
mod support;

use condex_bus::Bus;
use condex_hw::{Camera, HwError};
use condex_hw_realsense::{Filter, Options, RealsenseCamera, Source, check};
use std::path::Path;
use std::time::{Duration, Instant};

fn options(python: &Path, recording: &Path) -> Options {
    Options::new(python.to_owned(), Source::Playback { path: recording.to_owned(), realtime: true })
}

fn bus(tag: &str) -> Bus {
    Bus::open("test", &format!("it-rs-{tag}-{}", std::process::id())).unwrap()
}

/// Every frame until the recording ends (at most 10 s): (seq, stamp, device stamp, unit,
/// the raw pixels at the box's center, at the table, in the hole column).
fn play(camera: &mut RealsenseCamera) -> Vec<(u64, u64, u64, f32, u16, u16, u16)> {
    let mut frames = Vec::new();
    let started = Instant::now();
    while !camera.ended() && started.elapsed() < Duration::from_secs(10) {
        camera
            .next_frame(Duration::from_millis(200), &mut |f| {
                let w = f.width as usize;
                let px = f.pixels();
                let at = |x: usize, y: usize| px[y * w + x];
                frames.push((f.header.seq, f.header.stamp_ns, f.device_stamp_ns, f.depth_unit_m, at(320, 240), at(20, 20), at(160, 100)));
            })
            .unwrap();
    }
    frames
}

#[test]
fn a_recording_plays_back_with_its_frame_numbers_stamps_depth_and_intrinsics() {
    let Some(python) = support::python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = support::make_recording(&python, dir.path(), "scene.db3", &[]);
    let mut o = options(&python, &rec);
    o.intrinsics_dir = Some(dir.path().join("calibration"));
    let bus = bus("play");
    let mut camera = RealsenseCamera::open(&bus, &o).unwrap();
    let k = camera.intrinsics().unwrap();
    assert_eq!((k.width, k.height), (640, 480));
    assert!((k.fx - 612.5).abs() < 1e-4 && (k.fy - 611.5).abs() < 1e-4, "{k:?}");
    assert!((k.cx - 318.25).abs() < 1e-4 && (k.cy - 241.75).abs() < 1e-4, "{k:?}");
    assert_eq!(camera.ready().serial, "SYNTH0001");

    let frames = play(&mut camera);
    assert!(camera.ended());
    assert_eq!(frames.len(), 30, "{:?}", frames.iter().map(|f| f.0).collect::<Vec<_>>());
    assert_eq!(camera.dropped, 0);
    for (i, &(seq, stamp, device_ns, unit, box_px, table_px, hole_px)) in frames.iter().enumerate() {
        let n = i as u64 + 1;
        assert_eq!(seq, n, "the camera's frame numbers");
        assert!((unit - 0.001).abs() < 1e-9, "{unit}");
        // The box's depth grows by a unit a frame: 0.550 m + n mm; the table is at 0.600 m.
        assert_eq!(box_px, 550 + n as u16);
        assert!((f64::from(box_px) * f64::from(unit) - (0.550 + n as f64 * 1e-3)).abs() < 1e-6);
        assert_eq!((table_px, hole_px), (600, 0));
        let expected_device_ns = ((1000.0 + (n - 1) as f64 * 1000.0 / 30.0) * 1e6) as i64;
        assert!((device_ns as i64 - expected_device_ns).abs() < 1000, "frame {n}: device stamp {device_ns} ns");
        assert!(stamp > 0 && (i == 0 || stamp > frames[i - 1].1), "stamps increase");
    }
    // Played at its own rate: 29 frame intervals of 33 ms.
    let span_ms = (frames[29].1 - frames[0].1) as f64 / 1e6;
    assert!((700.0..2000.0).contains(&span_ms), "{span_ms} ms");

    let written = dir.path().join("calibration/realsense-SYNTH0001-640x480.toml");
    let text = std::fs::read_to_string(&written).unwrap();
    for needle in ["serial SYNTH0001", "firmware 5.16.0.1", "640x480 Z16", "librealsense 2.59", "fx = 612.5", "cy = 241.75", "date = \"20"]
    {
        assert!(text.contains(needle), "{needle} not in {}:\n{text}", written.display());
    }
    let v: toml::Value = toml::from_str(&text).unwrap();
    assert_eq!(v["intrinsics"]["width"].as_integer(), Some(640));
    assert_eq!(v["intrinsics"]["cx"].as_float(), Some(318.25));
}

#[test]
fn a_recording_of_the_wrong_resolution_or_format_is_refused_naming_it() {
    let Some(python) = support::python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let bus = bus("wrong");
    let small = support::make_recording(&python, dir.path(), "small.db3", &["--width", "424", "--height", "240", "--frames", "3"]);
    let e = RealsenseCamera::open(&bus, &options(&python, &small)).err().unwrap().to_string();
    assert!(e.contains("small.db3") && e.contains("no 640x480 Z16 depth stream") && e.contains("424x240 z16 30 fps"), "{e}");

    let ir = support::make_recording(&python, dir.path(), "ir.db3", &["--format", "y8", "--frames", "3"]);
    let e = RealsenseCamera::open(&bus, &options(&python, &ir)).err().unwrap().to_string();
    assert!(e.contains("ir.db3") && e.contains("has no depth stream") && e.contains("infrared y8"), "{e}");

    let e = RealsenseCamera::open(&bus, &options(&python, &dir.path().join("none.db3"))).err().unwrap().to_string();
    assert!(e.contains("none.db3 does not exist"), "{e}");
    let junk = dir.path().join("junk.db3");
    std::fs::write(&junk, b"not a recording").unwrap();
    let e = RealsenseCamera::open(&bus, &options(&python, &junk)).err().unwrap().to_string();
    assert!(e.contains("junk.db3 cannot be read by librealsense"), "{e}");

    let e = RealsenseCamera::open(&bus, &options(&dir.path().join("no-python"), &small)).err().unwrap().to_string();
    assert!(e.contains("scripts/realsense/setup.sh"), "{e}");
    // No camera attached here: a live source says so.
    let live = Options::new(python.clone(), Source::Camera { serial: None });
    let e = RealsenseCamera::open(&bus, &live).err().unwrap().to_string();
    assert!(e.contains("no RealSense camera is attached"), "{e}");
}

#[test]
fn librealsense_hole_filling_runs_when_configured() {
    let Some(python) = support::python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = support::make_recording(&python, dir.path(), "holes.db3", &["--frames", "10"]);
    let bus = bus("filters");
    let mut raw = RealsenseCamera::open(&bus, &options(&python, &rec)).unwrap();
    assert!(play(&mut raw).iter().all(|f| f.6 == 0), "the hole column is empty unfiltered");
    drop(raw);
    let mut o = options(&python, &rec);
    o.filters = vec![Filter::Temporal, Filter::HoleFilling];
    let mut filtered = RealsenseCamera::open(&bus, &o).unwrap();
    let frames = play(&mut filtered);
    assert!(!frames.is_empty());
    assert!(
        frames.iter().all(|f| f.6 == 600),
        "hole-filling fills the column from the table around it: {:?}",
        frames.iter().map(|f| f.6).collect::<Vec<_>>()
    );
}

#[test]
fn a_camera_process_that_dies_is_an_error_not_a_hang() {
    let Some(python) = support::python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = support::make_recording(&python, dir.path(), "long.db3", &["--frames", "100"]);
    let bus = bus("die");
    let mut camera = RealsenseCamera::open(&bus, &options(&python, &rec)).unwrap();
    let mut got = 0;
    while got < 3 {
        got += usize::from(camera.next_frame(Duration::from_millis(200), &mut |_| {}).unwrap());
    }
    support::kill(camera.process_id());
    let started = Instant::now();
    let e: HwError = loop {
        match camera.next_frame(Duration::from_millis(100), &mut |_| {}) {
            Err(e) => break e,
            Ok(_) => assert!(started.elapsed() < Duration::from_secs(3), "no error 3 s after the kill"),
        }
    };
    assert!(e.to_string().contains("the camera process exited"), "{e}");
}

#[test]
fn the_check_reports_rate_drops_valid_pixels_and_center_depth() {
    let Some(python) = support::python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let rec = support::make_recording(&python, dir.path(), "check.db3", &[]);
    let r = check::run(&options(&python, &rec), 10.0).unwrap();
    assert_eq!((r.frames, r.dropped), (30, 0));
    assert!((20.0..40.0).contains(&r.fps), "{}", r.fps);
    // One column of 640 is a hole.
    assert!((r.valid_share - 639.0 / 640.0).abs() < 1e-9, "{}", r.valid_share);
    assert!((r.center_depth_m.unwrap() - 0.580).abs() < 1e-6, "{:?}", r.center_depth_m);
    assert!(r.stamps_increase);
    assert!(check::list(&python).unwrap().is_empty());
}
