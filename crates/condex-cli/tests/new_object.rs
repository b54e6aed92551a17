//! The planner's context rules against real processes: `condex cell new-object` against a
//! running `grasp-planner` (the planner takes the operator's message and starts a new
//! context; without a planner in the namespace the command is a one-line error that says what
//! to do), and the simulated cell under `context_rule = "scene-change"` (the object after a
//! successful place is another letter: a new context).

mod common;

use common::{NodeProcess, condex, text, wait_for};
use std::time::Duration;

#[test]
fn the_operator_starts_a_new_context_and_a_cell_that_is_not_running_is_named() {
    let ns = format!("it-new-object-{}", std::process::id());
    let refused = condex(&["cell", "new-object", "--namespace", &ns]);
    assert!(!refused.status.success());
    let why = text(&refused);
    assert!(why.contains("no grasp planner runs in namespace") && why.contains(&ns) && why.contains("condex cell up"), "{why}");

    let logs = common::test_log_dir("new_object/planner");
    let planner = NodeProcess::spawn("grasp-planner", &ns, &logs);
    wait_for("the planner to be ready", Duration::from_secs(60), || {
        planner.log_text().contains("condex node grasp-planner ready").then_some(())
    });
    let told = condex(&["cell", "new-object", "--namespace", &ns, "--reason", "test"]);
    assert!(told.status.success(), "{}", text(&told));
    wait_for("the planner to take the new object", Duration::from_secs(10), || {
        let log = planner.log_text();
        (log.contains("a new object: its grasps start a new context") && log.contains("object_id=2") && log.contains("reason=\"test\""))
            .then_some(())
    });
}

#[test]
fn under_the_scene_change_rule_another_object_after_a_place_starts_a_new_context() {
    let logs = common::test_log_dir("new_object/scene-change");
    let config = std::fs::read_to_string(common::repo("config/cell.toml")).unwrap();
    let config = config.replace("context_rule = \"per-object\"", "context_rule = \"scene-change\"");
    assert!(config.contains("context_rule = \"scene-change\""), "config/cell.toml changed its context_rule line");
    let config_path = logs.join("cell-scene-change.toml");
    std::fs::write(&config_path, config).unwrap();
    let ns = format!("it-scene-change-{}", std::process::id());
    let out = common::command()
        .args(["cell", "up", "--objects", "2", "--no-record", "--namespace", &ns, "--run-id", "run"])
        .arg("--config")
        .arg(&config_path)
        .arg("--logs-dir")
        .arg(&logs)
        .env("RUST_LOG", "info")
        .output()
        .unwrap();
    let printed = text(&out);
    assert!(out.status.success(), "{printed}");
    assert!(printed.contains("context rule scene-change"), "the summary names the rule\n{printed}");
    let planner = std::fs::read_to_string(logs.join("run/grasp-planner.log")).unwrap();
    // sim-hw puts the next letter (a G after the S) on the table after the first success.
    let changed = planner.lines().find(|l| l.contains("the scene changed after the place")).unwrap_or_else(|| panic!("{planner}"));
    assert!(changed.contains("object_id=2"), "{changed}");
    assert!(planner.contains("object_id=2") && planner.contains("planned in"), "{planner}");
}
