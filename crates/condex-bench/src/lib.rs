//! The benchmarks behind `condex bench ...`: one module a benchmark, each printing one figure
//! a line (name, value, unit) and writing the same as JSON with a note of the machine it ran
//! on. Performance figures come from here (and `benches/`), never from timed tests.

pub mod bridge;
pub mod cell;
pub mod control;
pub mod cpu;
pub mod flood;
pub mod franka;
pub mod ipc;
pub mod model;
pub mod record;
pub mod sim;

use serde_json::json;

/// What a figure was measured on: the CPU model, its cores, the load average at the time.
pub fn machine_note() -> serde_json::Value {
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    json!({ "cpu": cpu::model_name(), "cores": cores, "loadavg": load.split_whitespace().take(3).collect::<Vec<_>>().join(" ") })
}
