//! `condex cell new-object` against a running `grasp-planner` process: the planner takes the
//! operator's message and starts a new context; without a planner in the namespace the
//! command is a one-line error that says what to do.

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
