//! Hostile input and faults in `mbns sweep` / `mbns report` (issue 14): absurd grid sizes,
//! a bad user test file, a failed report, shared files of sharded sweeps, nested errors.

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{mbns, ok, rejected, s};

const GRID: &str = r#"
seed = 5
[model]
members = 2
hidden = [16, 16]
max_epochs = 3
[ns]
mu = 8
lambda = 16
generations = 2
k = 4
[sweep]
envs = ["redundant_arm"]
inits = ["random-actions", "rarph"]
episodes = [2]
repetitions = 2
[sweep.test]
n = 5
generations = 2
"#;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// `mbns` with a fixed memory limit, so the verdict does not depend on the machine.
fn mbns_limited(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(args)
        .env("MBNS_MAX_MEMORY", "8G")
        .output()
        .unwrap()
}

/// Defect 2: absurd `bins` or `repetitions` are a one-line exit-2 error naming the key and the
/// memory, before anything is allocated or created.
#[test]
fn absurd_bins_and_repetitions_are_refused_up_front() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    for (from, to, key, why) in [
        (
            "repetitions = 2",
            "repetitions = 1000000000000",
            "sweep.repetitions",
            "memory",
        ),
        (
            "repetitions = 2",
            "repetitions = 2\nbins = 100000000",
            "sweep.bins",
            "memory",
        ),
        (
            "repetitions = 2",
            "repetitions = 9223372036854775807\n\"model.members\" = [2, 3]",
            "sweep.repetitions",
            "overflows",
        ),
    ] {
        let cfg = write(t, "big.toml", &GRID.replace(from, to));
        let out = t.join("out");
        let t0 = std::time::Instant::now();
        let o = mbns_limited(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]);
        rejected(&o, key);
        assert!(String::from_utf8_lossy(&o.stderr).contains(why), "{o:?}");
        assert!(t0.elapsed().as_secs() < 10, "refused before enumerating the grid");
        assert!(!out.exists());
    }
}

/// Defect 10: a bad `sweep.test` file is found before `sweep.json`, `cells/` or `test/` exist.
#[test]
fn a_bad_test_file_is_found_before_anything_is_created() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    for (name, bytes) in [
        ("garbage.npz", b"PK\x03\x04 not a zip at all".to_vec()),
        ("empty.npz", vec![]),
    ] {
        std::fs::write(t.join(name), &bytes).unwrap();
        let cfg = write(
            t,
            "own.toml",
            &GRID.replace(
                "[sweep.test]\nn = 5\ngenerations = 2",
                &format!("[sweep.test]\nredundant_arm = \"{name}\""),
            ),
        );
        let out = t.join("out");
        let o = mbns(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]);
        rejected(&o, name);
        for made in ["sweep.json", "cells", "test"] {
            assert!(!out.join(made).exists(), "{name}: {made} exists");
        }
    }
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

/// Defect 10: a failed `report` leaves none of its outputs half-made: no new file, the previous
/// report untouched, no temporary left.
#[test]
fn a_failed_report_leaves_nothing_half_made() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cfg = write(t, "g.toml", GRID);
    let out = t.join("out");
    ok(&mbns(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]));
    let before = entries(&out);
    // `plots` is a file: the plots cannot go in, so nothing may be written.
    std::fs::write(out.join("plots"), "in the way").unwrap();
    let o = mbns(&["report", s(&out), "--quiet"]);
    rejected(&o, "plots");
    let mut expect = before.clone();
    expect.push("plots".into());
    expect.sort();
    assert_eq!(
        entries(&out),
        expect,
        "no results.csv, report.md or temporary left"
    );

    // A good report, then a failing one: the good one stays whole.
    std::fs::remove_file(out.join("plots")).unwrap();
    ok(&mbns(&["report", s(&out), "--quiet"]));
    let csv = std::fs::read(out.join("results.csv")).unwrap();
    let md = std::fs::read(out.join("report.md")).unwrap();
    let listing = entries(&out);
    let plot = out.join("plots/redundant_arm_actions.png");
    std::fs::remove_file(&plot).unwrap();
    std::fs::create_dir(&plot).unwrap(); // a directory where a plot goes
    let o = mbns(&["report", s(&out), "--quiet"]);
    rejected(&o, "redundant_arm_actions.png");
    assert_eq!(std::fs::read(out.join("results.csv")).unwrap(), csv);
    assert_eq!(std::fs::read(out.join("report.md")).unwrap(), md);
    assert_eq!(entries(&out), listing);
    assert!(
        !entries(&out.join("plots")).iter().any(|n| n.starts_with('.')),
        "no temporary plot"
    );
}

/// Issue 14: the shared files of a sweep (`sweep.json`, the test set) are written once and
/// checked, not rewritten, by later shards; a test set made from another specification is refused.
#[test]
fn shared_files_are_written_once_and_checked() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cfg = write(t, "g.toml", GRID);
    let out = t.join("out");
    ok(&mbns(&[
        "sweep",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--shard",
        "0/2",
    ]));
    let id = |p: &Path| {
        let m = std::fs::metadata(p).unwrap();
        (m.ino(), m.mtime_nsec(), m.mtime())
    };
    let (sj, ts) = (out.join("sweep.json"), out.join("test/redundant_arm.npz"));
    let (a, b) = (id(&sj), id(&ts));
    std::thread::sleep(std::time::Duration::from_millis(20));
    ok(&mbns(&[
        "sweep",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--shard",
        "1/2",
    ]));
    ok(&mbns(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]));
    assert_eq!(id(&sj), a, "sweep.json not rewritten");
    assert_eq!(id(&ts), b, "the test set not rewritten");
    assert!(
        !entries(&out.join("test")).iter().any(|n| n.starts_with('.')),
        "no temporary left"
    );
    // Another test specification into the same folder: refused, naming the file.
    let other = write(t, "n6.toml", &GRID.replace("n = 5", "n = 6"));
    let o = mbns(&["sweep", s(&other), "--out", s(&out), "--quiet"]);
    rejected(&o, "test/redundant_arm.npz");
    assert_eq!(id(&ts), b);
    assert!(
        out.join("cells/redundant_arm-rarph-e2-r1/result.json").exists(),
        "the refusal removed no finished cell"
    );
}

/// Nested errors: a cell configuration that fails its check keeps the cause as the error's
/// `source`, not as a flattened string, and the CLI prints it once, on one line.
#[test]
fn cell_config_errors_keep_their_source() {
    let text = GRID.replace(
        "repetitions = 2",
        "repetitions = 2\nmethods = [\"model\", { name = \"ns\", method = \"real-ns\", set = { \"loop.real_budget\" = 3 } }]",
    );
    let e = mbns::experiment::sweep::Sweep::from_toml(&text, Path::new(".")).unwrap_err();
    let top = e.to_string();
    assert!(
        top.starts_with("sweep.methods[1] (ns) (cell redundant_arm-ns-r0)"),
        "{top}"
    );
    let src = std::error::Error::source(&e).expect("a source").to_string();
    assert!(src.starts_with("loop.real_budget: 3 is less than"), "{src}");
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write(tmp.path(), "b.toml", &text);
    let o = mbns(&["sweep", s(&cfg), "--out", s(&tmp.path().join("o")), "--quiet"]);
    rejected(&o, "loop.real_budget");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.matches("is less than").count(), 1, "{err}");
}
