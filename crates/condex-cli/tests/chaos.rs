//! `condex cell up` under injected faults and under CPU starvation, judged from its recordings
//! by `condex record check` (a checker that shares nothing with the control loop but the robot
//! model).
//!
//! - A short soak: config/cell-soak.toml at a faster pace (a fault every 5-10 s: kills, stalls
//!   and e-stops) over 20 objects. Every object is done, no limit is broken, every outcome the
//!   bus carried and every fault are in the recordings, a node exits only when it is killed (a
//!   stalled one runs on), every grasp left without an outcome names the fault that stopped
//!   it, each node's memory and descriptors are sampled and plotted, and no iceoryx2 resource
//!   is left after the stop.
//! - Starvation: the 1 kHz loops at normal priority beside a busy process per core. The cell
//!   either goes on or stops the arm in a controlled way and faults; the recording shows no
//!   command outside the limits either way.
//!
//! The tests run one at a time (each runs two 1 kHz processes on a 2-core machine).

mod common;

use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::Duration;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// `cell up` with `config`; its output, its exit and its run folder.
fn cell_up(tag: &str, config: &str, objects: u32, timeout: Duration) -> (bool, String, PathBuf) {
    let logs = common::test_log_dir(&format!("chaos/{tag}"));
    let config_path = logs.join("cell.toml");
    std::fs::write(&config_path, config).unwrap();
    let out = logs.join("cell-up.out");
    let file = std::fs::File::create(&out).unwrap();
    let mut child = common::command()
        .args(["cell", "up", "--run-id", "run", "--namespace", &format!("it-chaos-{tag}-{}", std::process::id()), "--logs-dir"])
        .arg(&logs)
        .args(["--objects", &objects.to_string(), "--config"])
        .arg(&config_path)
        .stdout(file.try_clone().unwrap())
        .stderr(file)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let status = common::try_wait_for(timeout, || child.try_wait().unwrap());
    let run_dir = logs.join("run");
    let Some(status) = status else {
        let _ = child.kill();
        let _ = child.wait();
        panic!("cell up did not finish within {timeout:?}\n{}", everything(&out, &run_dir));
    };
    (status.success(), everything(&out, &run_dir), run_dir)
}

/// The launcher's output and the end of every node log, for a failure message.
fn everything(out: &Path, run_dir: &Path) -> String {
    let mut s = format!("--- cell up ---\n{}", std::fs::read_to_string(out).unwrap_or_default());
    for n in ["recorder", "sim-hw", "arm-control", "trajectory", "camera-ingest", "grasp-planner"] {
        let log = std::fs::read_to_string(run_dir.join(format!("{n}.log"))).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(25).collect();
        s += &format!("--- {n} (last lines) ---\n{}\n", tail.into_iter().rev().collect::<Vec<_>>().join("\n"));
    }
    s
}

/// `condex record check --json` of the run's recordings: its success, and each file's report.
fn record_check(recordings: &[PathBuf]) -> (bool, Vec<Value>, String) {
    let mut args = vec!["record".to_string(), "check".to_string(), "--json".to_string()];
    args.extend(recordings.iter().map(|p| p.display().to_string()));
    let out = common::command().args(&args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let reports = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("record check --json: {e}\n{}", common::text(&out)));
    (out.status.success(), reports, common::text(&out))
}

fn summary(run_dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap()).unwrap()
}

fn recordings(s: &Value) -> Vec<PathBuf> {
    s["recordings"].as_array().unwrap().iter().map(|p| PathBuf::from(p.as_str().unwrap())).collect()
}

#[test]
fn a_short_soak_under_kills_stalls_and_estops_keeps_every_limit_and_loses_nothing() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let config = format!(
        "inherit = {:?}\n\n[launcher.faults]\nseed = 11\ninterval_s = [5.0, 10.0]\nkinds = [\"kill\", \"stall\", \"estop\"]\nstall_ms = [50, 1500]\nnodes = [\"recorder\", \"trajectory\", \"camera-ingest\", \"grasp-planner\", \"arm-control\"]\n",
        common::repo("config/cell-soak.toml").display().to_string()
    );
    let objects = 20;
    let ipc_before = condex_cell::resources::ipc_entries();
    let (ok, text, run_dir) = cell_up("soak", &config, objects, Duration::from_secs(1500));
    // No iceoryx2 resource is left after the stop, though nodes were killed.
    assert_eq!(condex_cell::resources::ipc_entries(), ipc_before, "iceoryx2 entries left after the run\n{text}");
    assert!(ok, "cell up failed under faults\n{text}");
    let s = summary(&run_dir);
    assert_eq!(s["summary"]["objects"], objects, "{text}");
    let faults = s["faults"].as_array().unwrap();
    let kinds: BTreeSet<&str> = faults.iter().map(|f| f["kind"].as_str().unwrap()).collect();
    assert!(faults.len() >= 10 && kinds.len() == 3, "{} faults of kinds {kinds:?}: too few to judge\n{text}", faults.len());

    // A node exits only when it is killed: a stalled one runs on when continued.
    let mut kills: BTreeMap<&str, u64> = BTreeMap::new();
    for f in faults.iter().filter(|f| f["kind"] == "kill") {
        *kills.entry(f["node"].as_str().unwrap()).or_default() += 1;
    }
    for (node, restarts) in s["restarts"].as_object().unwrap() {
        assert_eq!(restarts.as_u64().unwrap(), kills.get(node.as_str()).copied().unwrap_or(0), "{node}'s restarts are its kills\n{text}");
    }

    // Every limit holds, checked from the recordings alone; each e-stop was honored.
    let files = recordings(&s);
    assert_eq!(files.len() as u64, kills.get("recorder").copied().unwrap_or(0) + 1, "a recording per recorder run");
    let (checked, reports, check_text) = record_check(&files);
    assert!(checked, "limit violations in the recordings\n{check_text}");
    let sum = |field: &str| reports.iter().map(|r| r[field].as_u64().unwrap()).sum::<u64>();
    assert!(sum("arm_states") > 100_000 && sum("acceleration_triples") > 100_000, "{check_text}");
    let estops = faults.iter().filter(|f| f["kind"] == "estop").count() as u64;
    assert!(sum("estops_engaged") >= estops, "every injected e-stop is in a recording\n{check_text}");

    // Nothing lost: every outcome the launcher saw on the bus, and every fault, is recorded.
    let recorded = |field: &str| -> BTreeSet<u64> {
        reports.iter().flat_map(|r| r[field].as_array().unwrap().iter().map(|v| v.as_u64().unwrap())).collect()
    };
    let outcomes = recorded("outcomes");
    for g in s["grasps"].as_array().unwrap() {
        assert!(outcomes.contains(&g["grasp_id"].as_u64().unwrap()), "grasp {} has no recorded outcome\n{check_text}", g["grasp_id"]);
    }
    let recorded_faults = recorded("faults");
    for f in faults {
        assert!(recorded_faults.contains(&f["number"].as_u64().unwrap()), "fault {} is not in the recordings\n{check_text}", f["number"]);
    }

    // Every object is accounted for: its grasps have outcomes, or were abandoned with a reason
    // that names the fault that stopped them.
    for a in s["abandoned"].as_array().unwrap() {
        let reason = a["reason"].as_str().unwrap();
        assert!(reason.starts_with("after fault "), "grasp {} was abandoned without a fault: {reason}\n{text}", a["grasp_id"]);
    }
    assert!(text.contains(&format!("faults injected: {}", faults.len())), "{text}");
    // Each node's memory and descriptors were sampled and plotted.
    for node in ["recorder", "sim-hw", "arm-control", "trajectory", "camera-ingest", "grasp-planner"] {
        assert!(s["resources"][node]["samples"].as_u64().unwrap() > 10, "{node}: {}", s["resources"]);
    }
    assert!(run_dir.join("resources.png").is_file() && run_dir.join("resources.csv").is_file());
    // A stall of arm-control past the simulated arm's 250 ms deadline in a motion stops the
    // arm and faults it (the soak resets it); the run above finished, so each was reset.
    let arm_log = std::fs::read_to_string(run_dir.join("arm-control.log")).unwrap();
    let deadline_faults = arm_log.matches("after its deadline (at most").count();
    let arm_stalls: Vec<u64> =
        faults.iter().filter(|f| f["kind"] == "stall" && f["node"] == "arm-control").map(|f| f["stall_ms"].as_u64().unwrap()).collect();
    println!("arm-control stalls {arm_stalls:?}, deadline faults {deadline_faults}, soak resets {}", s["soak_resets"]);
    assert!(deadline_faults as u64 <= s["soak_resets"].as_u64().unwrap(), "{text}");
    // The arm moves most of the time: of several stalls past the deadline, one lands in a
    // motion (seed 11 gave 7 of 8 on 2026-12-24).
    if arm_stalls.iter().filter(|&&ms| ms > 400).count() >= 3 {
        assert!(deadline_faults >= 1, "no stall of arm-control faulted the arm: {arm_stalls:?}\n{arm_log}");
    }
}

/// A busy process per core, at normal priority, until dropped.
struct Stress(Vec<Child>);

impl Stress {
    fn start(n: usize) -> Self {
        Self((0..n).map(|_| Command::new("sh").args(["-c", "while :; do :; done"]).spawn().unwrap()).collect())
    }
}

impl Drop for Stress {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn under_cpu_starvation_the_loop_goes_on_or_stops_the_arm_and_never_breaks_a_limit() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The 1 kHz loops at normal priority: they compete with the load like any process. The
    // loop keeps a real position-streamed arm's deadline (a Franka's: 20 ms), not the
    // simulated arm's lenient one.
    let config = format!(
        "inherit = {:?}\n\n[arm_control]\nrealtime_priority = 0\nmax_late_ms = 20\n\n[sim_hw]\nrealtime_priority = 0\n",
        common::repo("config/cell.toml").display().to_string()
    );
    let stress = Stress::start(std::thread::available_parallelism().map_or(2, |n| n.get()));
    let (ok, text, run_dir) = cell_up("starved", &config, 2, Duration::from_secs(900));
    drop(stress);
    let s = summary(&run_dir);
    let arm_log = std::fs::read_to_string(run_dir.join("arm-control.log")).unwrap();
    if !ok {
        // The only acceptable failure: arm-control stopped the arm and faulted, because a cycle
        // ran past its deadline, the simulated arm's state went stale, or the setpoints starved
        // while the hand may hold the object.
        assert!(text.contains("arm-control faulted"), "cell up failed otherwise under load\n{text}");
        assert!(
            ["after its deadline", "stopped reporting joint state", "setpoints stopped while moving"].iter().any(|w| arm_log.contains(w)),
            "faulted for another reason\n{arm_log}"
        );
    } else {
        assert_eq!(s["summary"]["objects"], 2, "{text}");
    }
    let (checked, reports, check_text) = record_check(&recordings(&s));
    assert!(checked, "limit violations under load\n{check_text}");
    assert!(reports[0]["arm_states"].as_u64().unwrap() > 1000, "{check_text}");
    let count = |what: &str| -> u64 {
        arm_log.lines().filter_map(|l| l.split(what).next()?.rsplit(", ").next()?.parse().ok()).next_back().unwrap_or(0)
    };
    println!(
        "under load: cell up {}, arm-control overruns {}, cycles past the 20 ms deadline {}",
        if ok { "finished" } else { "faulted" },
        count(" overruns"),
        count(" cycles past the deadline")
    );
}
