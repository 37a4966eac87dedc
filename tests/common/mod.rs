//! Helpers shared by the integration tests that drive the `mbns` binary.
#![allow(dead_code)] // each test file uses its own subset

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs `mbns` with `args` and waits for it.
pub fn mbns(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(args)
        .output()
        .expect("runs mbns")
}

/// A path as `&str` (test paths are UTF-8).
pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Asserts success, showing both streams otherwise.
pub fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "exit {:?}\nstdout: {}\nstderr: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Asserts a user error: exit code 2, a short message containing `needle`, no panic.
pub fn rejected(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "'{needle}' in: {err}");
    assert!(
        !err.contains("panicked") && err.trim().lines().count() <= 3,
        "{err}"
    );
}

/// metrics.jsonl without the wall-clock fields, which legitimately differ between runs.
pub fn metrics_without_times(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().retain(|k, _| !k.ends_with("_seconds"));
            v
        })
        .collect()
}

/// Starts `mbns args`, SIGKILLs it as soon as `marker` exists (or when it ends by itself, or
/// after 300 s), and returns whether it was killed before finishing.
pub fn kill_when_exists(args: &[&str], marker: &Path) -> bool {
    kill_when(args, || marker.exists())
}

/// [`kill_when_exists`] with any condition.
pub fn kill_when(args: &[&str], mut ready: impl FnMut() -> bool) -> bool {
    let mut child = Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let mut finished = false;
    while !ready() && t0.elapsed() < Duration::from_secs(300) {
        if child.try_wait().unwrap().is_some() {
            finished = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if !finished {
        finished = child.try_wait().unwrap().is_some();
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    !finished
}
