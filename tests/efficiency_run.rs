//! The efficiency options of `mbns run` (`loop.search = "imagine"`, the `greedy` and
//! `empty-cells` transfer rules, `loop.anchor`, `loop.drop_refused_end`, `loop.drop_early_end`,
//! `model.history`, `model.linear`): the same bits on 1 and 2 threads, the same results after SIGKILL and resume,
//! and `mbns ratio` against a baseline run.

use std::path::Path;
use std::process::Command;

use mbns::data::npz::Npz;

mod common;
use common::{kill_when_exists, mbns, metrics_without_times, ok, s};

const BASE: &str = r#"
seed = 5
[env]
name = "redundant_arm"
[init]
method = "random-policies"
episodes = 6
[model]
members = 3
hidden = [32, 32]
max_epochs = 10
[ns]
mu = 10
lambda = 20
generations = 4
k = 5
[loop]
iterations = 100
real_budget = 36
n_transfer = 10
search = "imagine"
imagine_add = 4
drop_refused_end = true
model_termination = true
model_projection = true
"#;

const OUTPUTS: [&str; 6] = [
    "summary.json",
    "archive.npz",
    "model_archive.npz",
    "data.npz",
    "model.mbns",
    "evaluated.npz",
];

fn same_outputs(a: &Path, b: &Path, what: &str) {
    for f in OUTPUTS {
        let same = std::fs::read(a.join(f)).unwrap() == std::fs::read(b.join(f)).unwrap();
        assert!(same, "{f} differs: {what}");
    }
    assert_eq!(metrics_without_times(a), metrics_without_times(b), "{what}");
}

fn run_threads(cfg: &Path, out: &Path, threads: usize) {
    let o = Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(["run", s(cfg), "--out", s(out), "--quiet"])
        .env("RAYON_NUM_THREADS", threads.to_string())
        .output()
        .unwrap();
    ok(&o);
}

#[test]
fn efficiency_options_are_thread_independent_and_resume_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    for (name, extra, model) in [
        ("greedy", "transfer = \"greedy\"\n", ""),
        (
            "cells",
            "transfer = \"empty-cells\"\nanchor = true\ntransfer_k = 2\n",
            "",
        ),
        (
            "history",
            "transfer = \"greedy\"\ndrop_early_end = true\n",
            "history = true\nlinear = true\n",
        ),
    ] {
        let early = name == "history";
        let cfg = dir.path().join(format!("{name}.toml"));
        let text = BASE
            .replace("[loop]\n", &format!("[loop]\n{extra}"))
            .replace("[model]\n", &format!("[model]\n{model}"));
        std::fs::write(&cfg, text).unwrap();
        let (one, two) = (
            dir.path().join(format!("{name}1")),
            dir.path().join(format!("{name}2")),
        );
        run_threads(&cfg, &one, 1);
        run_threads(&cfg, &two, 2);
        same_outputs(&one, &two, &format!("{name}: 1 vs 2 threads"));

        // The budget is spent exactly, in iterations of at most n_transfer.
        let ev = Npz::read(one.join("evaluated.npz")).unwrap();
        let (shape, it) = ev.ints("iteration").unwrap();
        assert_eq!(shape, vec![36]);
        assert_eq!(it.iter().filter(|&&i| i < 0).count(), 6);
        for k in 0..3 {
            assert_eq!(
                it.iter().filter(|&&i| i == k).count(),
                10,
                "{name}: iteration {k}"
            );
        }
        // Refused ends are dropped: each transferred episode that ended before the horizon on a
        // move refused outright (its last state repeated) keeps one transition less; with
        // drop_early_end, every episode that ended before the horizon does.
        let (_, lengths) = Npz::read(one.join("data.npz")).unwrap().ints("lengths").unwrap();
        let arch = Npz::read(one.join("archive.npz")).unwrap();
        let (_, real_len) = arch.ints("lengths").unwrap();
        let (shape, states) = arch.floats("states").unwrap();
        let (h, o) = (shape[1] - 1, shape[2]);
        assert_eq!(lengths.len(), 36);
        let mut dropped = 0;
        for (i, (kept, real)) in lengths[6..].iter().zip(&real_len).enumerate() {
            let l = *real as usize;
            let st = &states[i * (h + 1) * o..(i + 1) * (h + 1) * o];
            let stayed = l < h && (early || st[(l - 1) * o..l * o] == st[l * o..(l + 1) * o]);
            dropped += usize::from(stayed);
            assert_eq!(*kept, real - i64::from(stayed), "{name}: episode {i}");
        }
        assert!(dropped > 0, "{name}: no refused end to drop");
        if early {
            // The model reads the step before: its header says so, and its input is twice as wide.
            let m = mbns::model::EnsembleModel::load(one.join("model.mbns")).unwrap();
            assert!(m.config.history && m.norm.history && m.norm.linear.is_some());
            assert_eq!(m.net.arch.in_dim, 2 * (m.obs_dim + m.act_dim));
        }

        let cut = dir.path().join(format!("{name}cut"));
        let first = cut.join("checkpoints").join("iter-0001");
        kill_when_exists(&["run", s(&cfg), "--out", s(&cut), "--quiet"], &first);
        ok(&mbns(&["run", "--resume", s(&cut), "--quiet"]));
        same_outputs(&one, &cut, &format!("{name}: resumed after SIGKILL"));
    }
}

#[test]
fn ratio_compares_a_run_with_the_baselines_of_its_seed() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("r.toml");
    std::fs::write(&cfg, BASE.replace("[loop]\n", "[loop]\ntransfer = \"greedy\"\n")).unwrap();
    let run = dir.path().join("run");
    ok(&mbns(&["run", s(&cfg), "--out", s(&run), "--quiet"]));
    let base = dir.path().join("base");
    ok(&mbns(&[
        "run",
        s(&cfg),
        "--out",
        s(&base),
        "--quiet",
        "--set",
        "loop.method=random-policies",
        "--set",
        "loop.real_budget=400",
        "--set",
        "loop.batch=50",
    ]));
    let o = mbns(&["ratio", s(&run), "--baselines", s(&base), "--json"]);
    ok(&o);
    let text = String::from_utf8_lossy(&o.stdout);
    let lines: Vec<serde_json::Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 2);
    let r = &lines[0];
    // The same numbers from the files themselves.
    let cells = |d: &Path| {
        let (_, bd) = Npz::read(d.join("evaluated.npz")).unwrap().floats("bd").unwrap();
        bd.chunks_exact(2)
            .map(|b| {
                let c = |x: f64| ((x * 10.0) as usize).min(9);
                c(b[0]) * 10 + c(b[1])
            })
            .collect::<Vec<_>>()
    };
    let (rc, bc) = (cells(&run), cells(&base));
    let filled = rc.iter().collect::<std::collections::BTreeSet<_>>().len();
    assert_eq!(r["filled"], filled);
    let mut seen = std::collections::BTreeSet::new();
    let first = bc.iter().position(|c| {
        seen.insert(*c);
        seen.len() == filled
    });
    let n = first.map_or(401, |i| i + 1);
    assert_eq!(r["ratio"]["baseline_evaluations"], n);
    assert_eq!(r["ratio"]["lower_bound"], first.is_none());
    let ratio = r["ratio"]["ratio"].as_f64().unwrap();
    assert!((ratio - n as f64 / 36.0).abs() < 1e-12);
    assert_eq!(lines[1]["median_ratio"].as_f64().unwrap(), ratio);
    // A baseline of another seed is no baseline: a one-line error, exit 2.
    let other = dir.path().join("other");
    ok(&mbns(&[
        "run",
        s(&cfg),
        "--out",
        s(&other),
        "--quiet",
        "--set",
        "loop.method=random-policies",
        "--set",
        "seed=6",
        "--set",
        "loop.real_budget=20",
    ]));
    let o = mbns(&["ratio", s(&run), "--baselines", s(&other)]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("no baseline run of the same seed") && e.lines().count() == 1,
        "{e}"
    );
}
