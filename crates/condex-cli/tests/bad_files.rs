//! Files that are not what they claim: a FIFO (which would hang a read), a device (which never
//! ends) and a huge sparse file (which would be read whole) are refused before any read, each
//! with an error naming the file.

mod common;

#[test]
fn a_fifo_a_device_and_a_huge_file_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("cell.toml");
    assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let out = common::condex(&["cell", "up", "--config", fifo.to_str().unwrap()]);
    let text = common::text(&out);
    assert!(!out.status.success() && text.contains("cell.toml") && text.contains("not a regular file"), "{text}");

    let out = common::condex(&["record", "info", "/dev/zero"]);
    let text = common::text(&out);
    assert!(!out.status.success() && text.contains("/dev/zero") && text.contains("not a regular file"), "{text}");

    let huge = dir.path().join("poses.toml");
    std::fs::File::create(&huge).unwrap().set_len(3 << 30).unwrap();
    let out = common::condex(&["calibrate", "hand-eye", "--poses", huge.to_str().unwrap()]);
    let text = common::text(&out);
    assert!(!out.status.success() && text.contains("poses.toml") && text.contains("3221225472 bytes"), "{text}");
}
