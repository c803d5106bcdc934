//! Helpers shared by the end-to-end tests: they run the real `audio2rig` binary.

pub mod daemon;

use std::path::PathBuf;
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The `audio2rig` binary of this build profile, built on first use. The tests live in their own
/// package, so cargo does not build the binary for them; `cargo build` here is a no-op when it
/// is up to date.
pub fn binary() -> PathBuf {
    static BIN: OnceLock<PathBuf> = OnceLock::new();
    BIN.get_or_init(|| {
        let exe = std::env::current_exe().expect("the test knows its own path");
        // target/<profile>/deps/<test> -> target/<profile>
        let profile_dir = exe
            .parent()
            .and_then(|d| d.parent())
            .expect("test binaries live in target/<profile>/deps");
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut build = Command::new(cargo);
        build.args(["build", "--quiet", "-p", "audio2rig", "--bin", "audio2rig"]);
        if profile_dir.file_name().is_some_and(|n| n == "release") {
            build.arg("--release");
        }
        let status = build.status().expect("cargo runs");
        assert!(status.success(), "building the audio2rig binary failed");
        profile_dir.join("audio2rig")
    })
    .clone()
}

/// Runs `audio2rig` with `args`, returning its output; panics with both streams if it fails.
pub fn run_ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "audio2rig {args:?} failed:\nstdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs `audio2rig` with `args`.
pub fn run(args: &[&str]) -> Output {
    Command::new(binary())
        .args(args)
        .output()
        .expect("the audio2rig binary runs")
}
