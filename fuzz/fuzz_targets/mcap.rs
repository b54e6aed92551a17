//! Recordings: `record info`, `record recover` and the replay's reader walk any bytes as an
//! MCAP file to a result or a named error (damaged chunks skipped), never a panic, a hang or an
//! unbounded allocation.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::ops::ControlFlow;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("condex-fuzz-mcap-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("in.mcap");
    std::fs::write(&path, data).unwrap();
    let _ = condex_record::read::walk(&path, |_| ControlFlow::Continue(()));
    let _ = condex_record::read::info(&path);
    let _ = condex_record::read::recover(&path, &dir.join("out.mcap"));
});
