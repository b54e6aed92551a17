//! `condex cell up` as a real process tree on the simulated backend: it grasps objects with
//! regrasping and stops with the arm at rest; a kill -9 of the grasp planner or the camera
//! ingest mid-run never makes the arm move without a command, and the cell resumes when the
//! launcher has restarted the node; a kill -9 of the launcher stops every node; bad config
//! and missing files are named before any node starts. Every run is recorded: the MCAP file
//! holds exactly the grasps the bus carried, and a killed recorder's file is recovered up to
//! its last chunk while the restarted recorder goes on in a new file; `replay --check` of a
//! recording with no grasp command is an error, not a pass.
//!
//! The tests run one at a time (each runs two 1 kHz processes on a 2-core machine).

mod common;

use condex_bus::{Bus, Topics};
use condex_msgs::{ArmState, GraspCommand, GraspOutcome, Heartbeat, Phase};
use std::collections::HashMap;
use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

struct Launcher {
    child: Child,
    out: PathBuf,
    run_dir: PathBuf,
}

impl Launcher {
    fn start(tag: &str, ns: &str, extra: &[&str]) -> Self {
        let logs = common::test_log_dir(&format!("cell/{tag}"));
        let out = logs.join("cell-up.out");
        let file = std::fs::File::create(&out).unwrap();
        let child = common::command()
            .args(["cell", "up", "--namespace", ns, "--run-id", "run", "--logs-dir"])
            .arg(&logs)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        Self { child, out, run_dir: logs.join("run") }
    }

    fn output(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }

    /// The launcher's output and every node log, for a failure message.
    fn everything(&self) -> String {
        let mut s = format!("--- cell up ---\n{}", self.output());
        for n in NODES {
            let log = std::fs::read_to_string(self.run_dir.join(format!("{n}.log"))).unwrap_or_default();
            let tail: Vec<&str> = log.lines().rev().take(40).collect();
            s += &format!("--- {n} (last lines) ---\n{}\n", tail.into_iter().rev().collect::<Vec<_>>().join("\n"));
        }
        s
    }

    fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        common::try_wait_for(timeout, || self.child.try_wait().unwrap())
    }
}

impl Drop for Launcher {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child; its nodes get SIGTERM when it dies.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        if self.wait_exit(Duration::from_secs(30)).is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn alive(pid: u32) -> bool {
    // Zombies (exited, not yet reaped) count as gone.
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| s.split_whitespace().nth(2).is_none_or(|state| state != "Z"))
}

/// The test's view of the cell's bus.
struct Observer {
    _bus: Bus,
    heartbeats: condex_bus::Subscriber<Heartbeat>,
    commands: condex_bus::Subscriber<GraspCommand>,
    outcomes: condex_bus::Subscriber<GraspOutcome>,
    arm: condex_bus::Subscriber<ArmState>,
    since_ns: u64,
    pids: HashMap<String, u32>,
    last_arm: std::cell::Cell<Option<ArmState>>,
}

impl Observer {
    fn new(ns: &str) -> Self {
        let bus = Bus::open("test-observer", ns).unwrap();
        let t = Topics::default();
        Self {
            heartbeats: bus.subscriber(&t.heartbeat).unwrap(),
            commands: bus.subscriber(&t.grasp_command).unwrap(),
            outcomes: bus.subscriber(&t.grasp_outcome).unwrap(),
            arm: bus.subscriber(&t.arm_state).unwrap(),
            _bus: bus,
            since_ns: condex_msgs::now_ns(),
            pids: HashMap::new(),
            last_arm: std::cell::Cell::new(None),
        }
    }

    fn poll_heartbeats(&mut self) {
        while let Some(h) = self.heartbeats.receive().unwrap() {
            self.pids.insert(h.node.as_str().to_string(), h.pid);
        }
    }

    fn next_command(&self) -> Option<GraspCommand> {
        self.commands.receive().unwrap().map(|c| *c)
    }

    fn next_outcome(&self) -> Option<GraspOutcome> {
        while let Some(o) = self.outcomes.receive().unwrap() {
            if o.header.stamp_ns >= self.since_ns {
                return Some(*o);
            }
        }
        None
    }

    /// Whether the newest arm state (the last one seen, when nothing new arrived) shows
    /// motion: a motion phase, or joints moving.
    fn moving(&self) -> bool {
        if let Some(s) = self.arm.latest().unwrap() {
            self.last_arm.set(Some(*s));
        }
        self.last_arm.get().is_none_or(|s| s.phase != Phase::None.code() || s.dq.iter().any(|v| v.abs() > 1e-3))
    }
}

const NODES: [&str; 6] = ["recorder", "sim-hw", "arm-control", "trajectory", "camera-ingest", "grasp-planner"];

/// The grasp ids of a recording's commands and outcomes, and its per-topic message counts.
fn recorded_grasps(path: &std::path::Path) -> (Vec<u64>, Vec<u64>, HashMap<String, u64>) {
    let (mut commands, mut outcomes, mut counts) = (Vec::new(), Vec::new(), HashMap::new());
    condex_record::walk(path, |e| {
        if let condex_record::Event::Message { channel, data, .. } = e {
            *counts.entry(channel.topic.clone()).or_insert(0) += 1;
            match channel.topic.as_str() {
                "grasp/command" => commands.push(serde_json::from_slice::<GraspCommand>(data).unwrap().grasp_id),
                "grasp/outcome" => outcomes.push(serde_json::from_slice::<GraspOutcome>(data).unwrap().grasp_id),
                _ => {}
            }
        }
        std::ops::ControlFlow::Continue(())
    })
    .unwrap()
    .unwrap_or_else(|d| panic!("{} is damaged: {d:?}", path.display()));
    (commands, outcomes, counts)
}

fn wait_all_nodes(obs: &mut Observer, cell: &Launcher) {
    common::try_wait_for(Duration::from_secs(180), || {
        obs.poll_heartbeats();
        NODES.iter().all(|n| obs.pids.contains_key(*n)).then_some(())
    })
    .unwrap_or_else(|| panic!("not every node came up\n{}", cell.everything()));
}

#[test]
fn cell_up_grasps_objects_with_regrasping_and_stops_at_rest() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let ns = format!("it-cellup-{}", std::process::id());
    let mut obs = Observer::new(&ns);
    let mut cell = Launcher::start("up", &ns, &["--objects", "2"]);
    let mut commands = Vec::new();
    let mut outcomes = Vec::new();
    let status = common::try_wait_for(Duration::from_secs(400), || {
        while let Some(c) = obs.next_command() {
            commands.push(c);
        }
        while let Some(o) = obs.next_outcome() {
            outcomes.push(o);
        }
        obs.poll_heartbeats();
        cell.child.try_wait().unwrap()
    })
    .unwrap_or_else(|| panic!("cell up did not finish 2 objects in 400 s\n{}", cell.everything()));
    let out = cell.output();
    assert!(status.success(), "cell up failed\n{}", cell.everything());
    for line in [
        "objects: 2",
        "success on the first attempt: ",
        "success within 3 attempts: ",
        "mean attempts per object: ",
        "frame to command p50: ",
        "cycle time per attempt p50: ",
    ] {
        assert!(out.contains(line), "the summary lacks {line:?}\n{out}");
    }
    assert!(out.contains("the arm is at rest"), "{out}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(cell.run_dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["summary"]["objects"], 2);
    // The run's config names the kernels "auto" resolved to on this CPU, for the replay below.
    let effective = std::fs::read_to_string(cell.run_dir.join("cell.toml")).unwrap();
    let resolved = condex_cell::config::Inference::of(condex_model::TrunkKernel::best_available()).name();
    assert!(effective.contains(&format!("inference = \"{resolved}\"")), "the run's cell.toml does not name {resolved:?}:\n{effective}");
    // The recorder and the simulated camera's thread took the niceness the config gives them
    // (or said why not).
    let log = |node: &str| std::fs::read_to_string(cell.run_dir.join(format!("{node}.log"))).unwrap();
    let recorder_log = log("recorder");
    assert!(
        recorder_log.contains("at nice 5 (field `launcher.nice`)") || recorder_log.contains("field `launcher.nice` asks for 5"),
        "{recorder_log}"
    );
    let sim_log = log("sim-hw");
    assert!(
        sim_log.contains("camera's thread at nice 5 (field `sim_hw.camera_nice`)") || sim_log.contains("`sim_hw.camera_nice` asks for 5"),
        "{sim_log}"
    );
    // The recording holds exactly the grasps the bus carried, the frames, and no drops.
    let mcap = cell.run_dir.join("cell.mcap");
    assert!(out.contains(&format!("recording: {}", mcap.display())), "{out}");
    let (rec_commands, rec_outcomes, counts) = recorded_grasps(&mcap);
    assert_eq!(rec_commands, commands.iter().map(|c| c.grasp_id).collect::<Vec<_>>());
    assert_eq!(rec_outcomes, outcomes.iter().map(|o| o.grasp_id).collect::<Vec<_>>());
    for topic in [
        "camera/raw_depth",
        "camera/depth",
        "camera/depth/calibration",
        "arm/state",
        "arm/setpoints",
        "tf",
        "grasp/scene",
        "grasp/candidates",
    ] {
        assert!(counts.get(topic).copied().unwrap_or(0) > 0, "nothing recorded on {topic}: {counts:?}");
    }
    let info = common::condex(&["record", "info", mcap.to_str().unwrap()]);
    let text = common::text(&info);
    assert!(info.status.success() && text.contains("camera/raw_depth") && text.contains("foxglove.RawImage"), "{text}");
    assert!(
        text.contains("dropped: 0"),
        "the recorder dropped messages:\n{text}\n{}",
        std::fs::read_to_string(cell.run_dir.join("recorder.log")).unwrap_or_default()
    );
    // Hardware-in-the-loop replay of the recording: the real ingest, planner and trajectory
    // on the recorded frames, arm states and outcomes reproduce every command bit for bit...
    let replay_logs = common::test_log_dir("cell/up-replay");
    let replay = |extra: &[&str]| {
        common::command()
            .args([
                "replay",
                mcap.to_str().unwrap(),
                "--check",
                "--speed",
                "4",
                "--namespace",
                &format!("it-replay-{}", std::process::id()),
                "--logs-dir",
            ])
            .arg(&replay_logs)
            .args(extra)
            .output()
            .unwrap()
    };
    let r = replay(&["--run-id", "same"]);
    let text = common::text(&r);
    let n = commands.len();
    assert!(r.status.success() && text.contains(&format!("replayed {n} grasp commands: {n} identical, 0 different")), "{text}");
    // ...and the check fails, naming the first difference, when the stack plans otherwise
    // (another planner seed).
    let base = std::fs::read_to_string(common::repo("config/cell.toml")).unwrap();
    assert!(base.contains("\nseed = 0\n"));
    let other = replay_logs.join("seed7.toml");
    std::fs::write(&other, base.replacen("\nseed = 0\n", "\nseed = 7\n", 1)).unwrap();
    let r = replay(&["--run-id", "seed7", "--config", other.to_str().unwrap()]);
    let text = common::text(&r);
    assert!(!r.status.success() && text.contains("replay check failed at the first difference: grasp 1 (object 1, attempt 1)"), "{text}");
    for n in NODES {
        assert!(cell.run_dir.join(format!("{n}.log")).exists(), "no log for {n}");
        assert!(!alive(obs.pids[n]), "{n} still runs after cell up exited");
    }
    // Every executed grasp was commanded; a failure is followed by a regrasp of the same
    // object (attempt + 1, another grasp), a success or the last attempt by the next object.
    assert!(!outcomes.is_empty());
    for (i, o) in outcomes.iter().enumerate() {
        let c = commands.iter().find(|c| c.grasp_id == o.grasp_id).unwrap_or_else(|| panic!("outcome {} without a command", o.grasp_id));
        assert_eq!((c.object_id, c.attempt), (o.object_id, o.attempt));
        assert!(c.frame_stamp_ns > 0 && c.frame_stamp_ns < c.header.stamp_ns, "the command names the frame it was planned on");
        if let Some(next) = outcomes.get(i + 1) {
            let nc = commands.iter().find(|c| c.grasp_id == next.grasp_id).unwrap();
            if o.success == 0 && o.attempt < 3 {
                assert_eq!((nc.object_id, nc.attempt), (o.object_id, o.attempt + 1), "a regrasp of the same object");
                let moved = (nc.grasp_in_base.to_isometry().translation.vector - c.grasp_in_base.to_isometry().translation.vector).norm();
                let turned = nc.grasp_in_base.to_isometry().rotation.angle_to(&c.grasp_in_base.to_isometry().rotation);
                assert!(moved > 1e-4 || turned > 1e-3, "the regrasp repeats the failed grasp");
            } else {
                assert_eq!((nc.object_id, nc.attempt), (o.object_id + 1, 1), "the next object");
            }
        }
    }
}

#[test]
fn killed_planner_and_ingest_restart_and_the_arm_never_moves_without_a_command() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let ns = format!("it-cellkill-{}", std::process::id());
    let mut obs = Observer::new(&ns);
    let mut cell = Launcher::start("kill", &ns, &["--objects", "0"]);
    wait_all_nodes(&mut obs, &cell);
    let fail = |what: &str, cell: &Launcher| -> ! { panic!("{what}\n{}", cell.everything()) };

    // A grasp in flight: kill -9 the planner.
    let first =
        common::try_wait_for(Duration::from_secs(120), || obs.next_command()).unwrap_or_else(|| fail("no first grasp command", &cell));
    let planner_pid = obs.pids["grasp-planner"];
    // SAFETY: kill(2) on a node of this test's cell.
    unsafe { libc::kill(planner_pid as i32, libc::SIGKILL) };
    // The grasp in flight is finished; then the arm rests until the restarted planner
    // commands the next grasp.
    let outcome = common::try_wait_for(Duration::from_secs(60), || obs.next_outcome())
        .unwrap_or_else(|| fail("the grasp in flight has no outcome", &cell));
    assert_eq!(outcome.grasp_id, first.grasp_id);
    // kill -9 the recorder too (the first command went to its file seconds ago): the launcher
    // starts a new one on cell.1.mcap, and the killed file is recovered below.
    obs.poll_heartbeats();
    let recorder_pid = obs.pids["recorder"];
    // SAFETY: as above.
    unsafe { libc::kill(recorder_pid as i32, libc::SIGKILL) };
    // At rest: no motion phase and no measured velocity for 100 ms on end. One still sample is
    // not rest: sim-hw measures the velocity of each of its own steps, and the last command of
    // a motion can land a step after arm-control has reported the motion over (seen in CI:
    // 0.0015 rad/s one sample after a still one).
    let mut still_since: Option<Instant> = None;
    common::try_wait_for(Duration::from_secs(30), || {
        if obs.moving() {
            still_since = None;
            return None;
        }
        (still_since.get_or_insert_with(Instant::now).elapsed() >= Duration::from_millis(100)).then_some(())
    })
    .unwrap_or_else(|| fail("the arm does not come to rest", &cell));
    let next = common::try_wait_for(Duration::from_secs(120), || {
        if let Some(c) = obs.next_command() {
            return Some(c);
        }
        assert!(!obs.moving(), "the arm moved without a command after the planner was killed\n{}", cell.everything());
        std::thread::sleep(Duration::from_millis(2));
        None
    })
    .unwrap_or_else(|| fail("no grasp command after the planner's restart", &cell));
    obs.poll_heartbeats();
    assert_ne!(obs.pids["grasp-planner"], planner_pid, "a new planner process");
    // The restarted planner carries on from the outcome history.
    let expected =
        if outcome.success == 1 || outcome.attempt >= 3 { (outcome.object_id + 1, 1) } else { (outcome.object_id, outcome.attempt + 1) };
    assert_eq!((next.object_id, next.attempt), expected, "the restarted planner resumes where the cell was");
    assert!(next.grasp_id > first.grasp_id);
    // kill -9 the ingest while that grasp runs: the next grasp needs a frame taken after the
    // arm is back at rest, which only a restarted ingest can deliver.
    obs.poll_heartbeats();
    let ingest_pid = obs.pids["camera-ingest"];
    // SAFETY: as above.
    unsafe { libc::kill(ingest_pid as i32, libc::SIGKILL) };
    let killed_ns = condex_msgs::now_ns();
    let resumed = common::try_wait_for(Duration::from_secs(60), || obs.next_outcome())
        .unwrap_or_else(|| fail("no outcome after the planner's restart", &cell));
    assert_eq!(resumed.grasp_id, next.grasp_id);
    let after = common::try_wait_for(Duration::from_secs(120), || obs.next_command())
        .unwrap_or_else(|| fail("no grasp command after the ingest's restart", &cell));
    obs.poll_heartbeats();
    assert_ne!(obs.pids["camera-ingest"], ingest_pid, "a new ingest process");
    assert!(after.frame_stamp_ns > killed_ns, "planned on a frame from after the kill");
    common::try_wait_for(Duration::from_secs(60), || obs.next_outcome().filter(|o| o.grasp_id == after.grasp_id))
        .unwrap_or_else(|| fail("no outcome after the ingest's restart", &cell));

    // SIGTERM: the cell stops cleanly, the arm at rest, every node gone.
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(cell.child.id() as i32, libc::SIGTERM) };
    let status = cell.wait_exit(Duration::from_secs(60)).unwrap_or_else(|| fail("cell up did not stop within 60 s of SIGTERM", &cell));
    assert!(status.success(), "{}", cell.everything());
    assert!(cell.output().contains("restarting"), "{}", cell.output());
    assert!(!obs.moving(), "the arm is at rest after the stop: {:?}\n{}", obs.last_arm.get(), cell.everything());
    for n in NODES {
        assert!(!alive(obs.pids[n]), "{n} still runs");
    }
    assert_ne!(obs.pids["recorder"], recorder_pid, "a new recorder process");
    // The killed recorder's file: damaged at a named offset, recovered up to its last chunk,
    // which holds the first command. The new recorder's file is complete and holds the rest.
    let killed = cell.run_dir.join("cell.mcap");
    let info = common::condex(&["record", "info", killed.to_str().unwrap()]);
    let text = common::text(&info);
    assert!(!info.status.success() && text.contains("damaged at byte offset") && text.contains("record recover"), "{text}");
    let recovered = cell.run_dir.join("cell.recovered.mcap");
    let r = common::condex(&["record", "recover", killed.to_str().unwrap()]);
    assert!(r.status.success(), "{}", common::text(&r));
    let (early, _, _) = recorded_grasps(&recovered);
    assert!(early.contains(&first.grasp_id), "the recovered file lacks the first command: {early:?}");
    let (late, late_outcomes, _) = recorded_grasps(&cell.run_dir.join("cell.1.mcap"));
    assert!(
        late.contains(&after.grasp_id) && late_outcomes.contains(&after.grasp_id),
        "the second recording lacks the last grasp: {late:?}"
    );
}

/// A config file's text for a bridge on loopback `port`.
fn bridge_toml(cell_id: &str, side: &str, listen: &str, connect: &str, body: &str) -> String {
    format!(
        "cell_id = \"{cell_id}\"\nside = \"{side}\"\nmode = \"peer\"\nlisten = [{listen}]\nconnect = [{connect}]\nmulticast_scouting = false\n{body}"
    )
}

#[test]
fn a_remote_planner_behind_the_bridge_runs_the_cell() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let pid = std::process::id();
    let (ns_cell, ns_remote, cell_id) = (format!("it-rcell-{pid}"), format!("it-rplan-{pid}"), format!("itr{pid}"));
    let dir = common::test_log_dir("cell/remote-planner");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("\"tcp/127.0.0.1:{port}\"");
    std::fs::write(dir.join("users.txt"), "planner:planner-pw\n").unwrap();
    std::fs::write(dir.join("cell-users.txt"), "cell:cell-pw\n").unwrap();
    // The robot PC: telemetry out, only authenticated grasp commands in.
    let out: String = [("camera/depth", 30.0), ("arm/state", 50.0), ("gripper/state", 50.0), ("grasp/outcome", 1000.0)]
        .iter()
        .map(|(t, hz)| format!("[[out]]\ntopic = \"{t}\"\nmax_rate_hz = {hz:?}\n"))
        .collect();
    let cell_side = bridge_toml(
        &cell_id,
        "cell",
        &endpoint,
        "",
        &format!(
            "{out}[[into_cell]]\ntopic = \"grasp/command\"\nmax_rate_hz = 10.0\nfrom = [\"planner\"]\n[auth]\nuser = \"cell\"\npassword = \"cell-pw\"\ndictionary_file = {:?}\n",
            dir.join("users.txt")
        ),
    );
    std::fs::write(dir.join("cell-bridge.toml"), cell_side).unwrap();
    // The remote machine (another process tree on loopback): its own bus, the planner on it.
    let inputs: String = ["camera/depth", "arm/state", "gripper/state", "grasp/outcome"]
        .iter()
        .map(|t| format!("[[into_cell]]\ntopic = \"{t}\"\nmax_rate_hz = 1000.0\n"))
        .collect();
    let remote_side = bridge_toml(
        &cell_id,
        "remote",
        "",
        &endpoint,
        &format!(
            "{inputs}[[out]]\ntopic = \"grasp/command\"\nmax_rate_hz = 100.0\n[auth]\nuser = \"planner\"\npassword = \"planner-pw\"\ndictionary_file = {:?}\n",
            dir.join("cell-users.txt")
        ),
    );
    std::fs::write(dir.join("remote-bridge.toml"), remote_side).unwrap();
    let remote_planner_seen = Observer::new(&ns_remote);
    let mut remote: Vec<common::NodeProcess> = Vec::new();
    remote.push(common::NodeProcess::spawn_with(
        "bridge",
        &ns_remote,
        &dir,
        &["--bridge", dir.join("remote-bridge.toml").to_str().unwrap()],
    ));
    remote.push(common::NodeProcess::spawn("grasp-planner", &ns_remote, &dir));
    let obs = Observer::new(&ns_cell);
    let bridge = dir.join("cell-bridge.toml");
    let mut cell = Launcher::start("remote", &ns_cell, &["--objects", "1", "--remote-planner", "--bridge", bridge.to_str().unwrap()]);
    let mut commands = Vec::new();
    let status = common::try_wait_for(Duration::from_secs(300), || {
        while let Some(c) = obs.next_command() {
            commands.push(c);
        }
        cell.child.try_wait().unwrap()
    })
    .unwrap_or_else(|| {
        panic!(
            "cell up with a remote planner did not finish an object in 300 s\n{}\n--- remote ---\n{}",
            cell.everything(),
            remote.iter().map(|n| n.log_text()).collect::<Vec<_>>().join("\n")
        )
    });
    assert!(status.success(), "{}", cell.everything());
    let out = cell.output();
    assert!(out.contains("objects: 1") && out.contains("bridge ready"), "{out}");
    assert!(!cell.run_dir.join("grasp-planner.log").exists(), "no planner ran in the cell");
    // Every command the cell executed came from the remote planner, over zenoh: the remote
    // bus saw the same grasp first.
    assert!(!commands.is_empty());
    let remote_commands: Vec<GraspCommand> = std::iter::from_fn(|| remote_planner_seen.next_command()).collect();
    for c in &commands {
        assert!(
            remote_commands.iter().any(|r| r.grasp_id == c.grasp_id && r.grasp_in_base == c.grasp_in_base && r.crop == c.crop),
            "grasp {} did not come from the remote planner",
            c.grasp_id
        );
        assert_eq!(c.header.frame_id.as_str(), "panda_link0");
    }
    for n in &mut remote {
        n.terminate(Duration::from_secs(20));
    }
}

#[test]
fn killing_the_launcher_stops_every_node() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let ns = format!("it-celldie-{}", std::process::id());
    let mut obs = Observer::new(&ns);
    let mut cell = Launcher::start("die", &ns, &["--objects", "0"]);
    wait_all_nodes(&mut obs, &cell);
    cell.child.kill().unwrap();
    cell.child.wait().unwrap();
    let pids: Vec<(String, u32)> = obs.pids.iter().map(|(n, p)| (n.clone(), *p)).collect();
    common::try_wait_for(Duration::from_secs(30), || pids.iter().all(|(_, p)| !alive(*p)).then_some(())).unwrap_or_else(|| {
        panic!("nodes still running 30 s after the launcher died: {:?}", pids.iter().filter(|(_, p)| alive(*p)).collect::<Vec<_>>())
    });
}

#[test]
fn bad_config_and_missing_files_are_named_before_any_node_starts() {
    let dir = common::test_log_dir("cell/bad-config");
    let base = std::fs::read_to_string(common::repo("config/cell.toml")).unwrap();
    let cases = [
        ("num_candidates = 100", "num_candidates = 0", "grasp_planner.num_candidates"),
        ("policy = \"rank\"", "policy = \"best\"", "grasp_planner.policy"),
        ("max_restarts = 5", "max_restarts = 5\nbogus_field = 1", "bogus_field"),
        ("models/letters-condex-attentive.safetensors", "models/no-such.safetensors", "models/no-such.safetensors"),
        ("calibration/sim_hand_eye.toml", "calibration/no-such.toml", "calibration.hand_eye"),
        ("grasp-planner = \"always\"", "grasp-planner = \"sometimes\"", "sometimes"),
        ("\"new_object\", \"faults\"]", "\"new_objects\", \"faults\"]", "recorder.topics"),
    ];
    for (i, (from, to, named)) in cases.iter().enumerate() {
        assert!(base.contains(from), "config/cell.toml has no {from:?}");
        let path = dir.join(format!("bad{i}.toml"));
        std::fs::write(&path, base.replacen(from, to, 1)).unwrap();
        let started = Instant::now();
        let out = common::command()
            .args(["cell", "up", "--namespace", &format!("it-bad-{}", std::process::id()), "--logs-dir"])
            .arg(dir.join("runs"))
            .arg("--config")
            .arg(&path)
            .output()
            .unwrap();
        let text = common::text(&out);
        assert!(!out.status.success(), "case {i} was accepted");
        assert!(text.contains(named), "case {i}: the error does not name {named:?}:\n{text}");
        assert!(!text.contains("started sim-hw"), "case {i}: a node started:\n{text}");
        assert!(started.elapsed() < Duration::from_secs(30));
    }
    // With the planner on another machine (--remote-planner), this cell's calibrations are
    // checked all the same (camera-ingest and the recorder use them).
    std::fs::write(dir.join("users.txt"), "planner:pw\n").unwrap();
    let bridge = bridge_toml(
        "itbad",
        "cell",
        "\"tcp/127.0.0.1:7999\"",
        "",
        &format!(
            "[[into_cell]]\ntopic = \"grasp/command\"\nmax_rate_hz = 10.0\nfrom = [\"planner\"]\n[auth]\nuser = \"cell\"\npassword = \"pw\"\ndictionary_file = {:?}\n",
            dir.join("users.txt")
        ),
    );
    std::fs::write(dir.join("bridge.toml"), bridge).unwrap();
    assert!(base.contains("calibration/sim_camera.toml"));
    std::fs::write(dir.join("no-camera.toml"), base.replacen("calibration/sim_camera.toml", "calibration/no-such-camera.toml", 1)).unwrap();
    let out = common::command()
        .args(["cell", "up", "--remote-planner", "--namespace", &format!("it-bad-remote-{}", std::process::id()), "--logs-dir"])
        .arg(dir.join("runs"))
        .arg("--bridge")
        .arg(dir.join("bridge.toml"))
        .arg("--config")
        .arg(dir.join("no-camera.toml"))
        .output()
        .unwrap();
    let text = common::text(&out);
    assert!(!out.status.success() && text.contains("calibration.camera") && text.contains("no-such-camera.toml"), "{text}");
    assert!(!text.contains("started sim-hw"), "a node started:\n{text}");
    assert!(!dir.join("runs").exists(), "no run folder for a refused config");
}

#[test]
fn replay_check_of_a_recording_without_grasp_commands_checks_nothing_and_says_so() {
    let ns = format!("it-empty-recording-{}", std::process::id());
    let logs = common::test_log_dir("cell/empty-recording");
    let file = logs.join("empty.mcap");
    let mut recorder = common::NodeProcess::spawn_with("recorder", &ns, &logs, &["--record", file.to_str().unwrap()]);
    common::wait_for("the recorder to be ready", Duration::from_secs(60), || {
        recorder.log_text().contains("condex node recorder ready").then_some(())
    });
    std::thread::sleep(Duration::from_millis(300));
    let status = recorder.terminate(Duration::from_secs(10)).expect("the recorder stops on SIGTERM");
    assert!(status.success(), "{}", recorder.log_text());
    let out = common::condex(&["replay", file.to_str().unwrap(), "--check", "--namespace", &format!("{ns}-replay")]);
    let said = common::text(&out);
    assert!(!out.status.success(), "a check of nothing passed:\n{said}");
    assert!(said.contains("empty.mcap") && said.contains("no grasp command") && said.contains("would check nothing"), "{said}");
}

#[test]
fn cell_up_refuses_a_namespace_where_a_cell_runs_and_names_its_nodes() {
    let ns = format!("it-second-{}", std::process::id());
    let logs = common::test_log_dir("cell/second");
    let trajectory = common::NodeProcess::spawn("trajectory", &ns, &logs);
    common::wait_for("the trajectory node up", Duration::from_secs(60), || trajectory.log_text().contains("ready").then_some(()));
    let started = Instant::now();
    let out = common::command()
        .args(["cell", "up", "--namespace", &ns, "--run-id", "second", "--logs-dir"])
        .arg(&logs)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = common::text(&out);
    assert!(!out.status.success(), "a second cell started:\n{text}");
    assert!(
        text.contains(&format!("a cell is already running in namespace {ns:?}")) && text.contains(&format!("{ns}/trajectory")),
        "{text}"
    );
    assert!(!text.contains("started sim-hw") && !text.contains("started recorder"), "{text}");
    assert!(started.elapsed() < Duration::from_secs(60), "refused at once, not after a timeout");
}
