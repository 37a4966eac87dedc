//! Helpers shared by the integration tests that drive the `mbns` binary.
#![allow(dead_code)] // each test file uses its own subset

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Runs `mbns` with `args` and waits for it.
pub fn mbns(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(args)
        .output()
        .expect("runs mbns")
}

/// Runs `mbns` with `args` and extra environment variables.
pub fn mbns_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_mbns"));
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("runs mbns")
}

/// Runs `mbns` with `args` on a rayon pool of `threads` threads.
pub fn mbns_threads(args: &[&str], threads: usize) -> Output {
    mbns_env(args, &[("RAYON_NUM_THREADS", &threads.to_string())])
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

/// [`rejected`], stricter: exactly one line.
pub fn rejected_one_line(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "'{needle}' in: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
}

/// The sorted file names in folder `d`.
pub fn files_in(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// `n × p` controller parameters uniform in `[-5, 5]`, seeded.
pub fn random_params(n: usize, p: usize, seed: u64) -> Vec<f64> {
    use rand::RngExt;
    let mut r = mbns::rng::rng(seed);
    (0..n * p).map(|_| r.random_range(-5.0..5.0)).collect()
}

/// A version-1 `.npy` image with the header the test wants (dtype descriptor, shape), whatever
/// the payload.
pub fn npy_bytes(descr: &str, shape: &str, payload: &[u8]) -> Vec<u8> {
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + dict.len() + 1) % 64 != 0 {
        dict.push(' ');
    }
    dict.push('\n');
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    v.extend_from_slice(dict.as_bytes());
    v.extend_from_slice(payload);
    v
}

/// A stored `.npz` of raw npy images (valid CRCs).
pub fn raw_npz(path: &Path, entries: &[(&str, Vec<u8>)]) {
    let f = std::fs::File::create(path).unwrap();
    let mut z = zip::ZipWriter::new(f);
    for (name, bytes) in entries {
        z.start_file(
            format!("{name}.npy"),
            zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored),
        )
        .unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap();
}

/// Files made by `mbns` for tests that need real inputs: gathered data, a model and test
/// trajectories, in a temporary folder.
pub struct Fixture {
    pub _dir: tempfile::TempDir,
    pub d: PathBuf,
    pub data: PathBuf,
    pub model: PathBuf,
    pub traj: PathBuf,
}

/// Data from 6 arm episodes (RARPH), a tiny model trained on it, and test trajectories (the
/// committed example archive's controllers replayed, a stored file).
pub fn fixture() -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_path_buf();
    let data = d.join("d.npz");
    ok(&mbns(&[
        "gather",
        "--env",
        "redundant_arm",
        "--init",
        "rarph",
        "--episodes",
        "6",
        "--out",
        s(&data),
        "-q",
    ]));
    let model = d.join("m.mbns");
    ok(&mbns(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&model),
        "--opt",
        "hidden=[8]",
        "--opt",
        "members=2",
        "--opt",
        "weight_decay=[0,0]",
        "--opt",
        "max_epochs=2",
        "-q",
    ]));
    let archive = Path::new(env!("CARGO_MANIFEST_DIR")).join("archives/redundant_arm/archive.npz");
    let traj = d.join("t.npz");
    ok(&mbns(&[
        "rollout",
        "--env",
        "redundant_arm",
        "--params",
        s(&archive),
        "--out",
        s(&traj),
        "-q",
    ]));
    Fixture {
        _dir: dir,
        d,
        data,
        model,
        traj,
    }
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
