//! Helpers for the integration tests: the real `condex` binary, built once per test run in
//! the same profile as the tests.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Path of the `condex` binary (built on first use).
pub fn condex_bin() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        // target/<profile>/deps/<test> -> target/<profile>
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>").to_owned();
        let profile = profile_dir.file_name().and_then(|n| n.to_str()).unwrap_or("debug").to_owned();
        let mut cmd = Command::new(env!("CARGO"));
        cmd.args(["build", "--quiet", "-p", "condex-cli", "--bin", "condex"]);
        if profile != "debug" {
            cmd.args(["--profile", if profile == "release" { "release" } else { &profile }]);
        }
        let status = cmd.status().expect("running cargo build");
        assert!(status.success(), "building the condex binary failed");
        profile_dir.join("condex")
    })
    .clone()
}

pub fn condex(args: &[&str]) -> Output {
    Command::new(condex_bin()).args(args).env("RUST_LOG", "warn").output().expect("running condex")
}

pub fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}
