//! Inputs `fuzz/run.sh mcap` found that crashed the reader, each now a named error.

use std::ops::ControlFlow;
use std::path::Path;

fn found(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-found").join(name)
}

/// An attachment record too short for its header, data length and CRC: mcap 0.26's
/// `parse_record` sliced past its start and panicked ("slice index starts at 32 but ends at
/// 29"); `record info`, `record recover` and the replay's reader crashed on it.
#[test]
fn a_short_attachment_record_is_damage_not_a_panic() {
    let path = found("short-attachment.mcap");
    let dir = tempfile::tempdir().unwrap();
    let walked = condex_record::read::walk(&path, |_| ControlFlow::Continue(()));
    let text = format!("{walked:?}");
    eprintln!("{text}");
    assert!(text.contains("attachment record of"), "{text}");
    let _ = condex_record::read::info(&path);
    let _ = condex_record::read::recover(&path, &dir.path().join("out.mcap"));
}
