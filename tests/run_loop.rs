//! `mbns run` end to end: every output, resume after SIGKILL, bad configurations.

use std::path::Path;

use mbns::data::npz::Npz;

mod common;
use common::{kill_when, kill_when_exists, mbns, metrics_without_times, s};

const SMALL: &str = r#"
seed = 3
[env]
name = "redundant_arm"
[init]
method = "rarph"
episodes = 5
[model]
members = 3
hidden = [32, 32]
max_epochs = 15
[ns]
mu = 12
lambda = 24
generations = 4
k = 5
[loop]
iterations = 3
transfer = "most-novel"
n_transfer = 6
real_budget = 40
"#;

/// [`SMALL`] with the committed example archive as its fixed test set.
fn small() -> String {
    let test = Path::new(env!("CARGO_MANIFEST_DIR")).join("archives/redundant_arm/archive.npz");
    format!("{SMALL}[eval]\ntest = {:?}\n", test.to_str().unwrap())
}

/// metrics.jsonl without the wall-clock fields, which legitimately differ between runs.

#[test]
fn a_small_run_writes_every_output_with_consistent_metrics() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, small()).unwrap();
    let out = dir.path().join("out");
    let o = mbns(&["run", s(&cfg), "--out", s(&out), "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // The resolved configuration parses back to the same values, defaults written out.
    let resolved = std::fs::read_to_string(out.join("config.toml")).unwrap();
    let back = mbns::experiment::RunConfig::from_toml(&resolved).unwrap();
    let orig = mbns::experiment::RunConfig::from_toml(&small()).unwrap();
    assert_eq!(back, orig);
    assert!(resolved.contains("weight_decay") && resolved.contains("lambda_add"));

    let m = metrics_without_times(&out);
    assert_eq!(m.len(), 4, "bootstrap search + 3 refinement iterations");
    let mut prev_evals = 5;
    for (k, line) in m.iter().enumerate() {
        assert_eq!(line["iteration"], k);
        let evals = line["real_evaluations"].as_u64().unwrap();
        let transferred = line["transferred"].as_u64().unwrap();
        assert_eq!(evals, prev_evals + transferred);
        assert!(transferred <= 6);
        prev_evals = evals;
        let q1 = line["bd_error_q1"].as_f64().unwrap();
        let med = line["bd_error_median"].as_f64().unwrap();
        let q3 = line["bd_error_q3"].as_f64().unwrap();
        assert!(0.0 <= q1 && q1 <= med && med <= q3, "{line}");
        let pe = line["prediction_errors"].as_array().unwrap();
        let hs: Vec<&str> = pe.iter().map(|h| h["horizon"].as_str().unwrap()).collect();
        assert_eq!(hs, ["1", "20", "full"]);
        assert!(pe.iter().all(|h| h["mean"].as_f64().unwrap().is_finite()));
        let conf: u64 = [
            "novel_model_and_real",
            "novel_model_only",
            "novel_real_only",
            "novel_neither",
        ]
        .iter()
        .map(|k| line[k].as_u64().unwrap())
        .sum();
        assert_eq!(conf, transferred);
        assert!(line["disagreement"].as_f64().unwrap() >= 0.0);
        // The fixed test set: the example archive's 66 policies, every iteration.
        let tq1 = line["test_bd_error_q1"].as_f64().unwrap();
        let tmed = line["test_bd_error_median"].as_f64().unwrap();
        let tq3 = line["test_bd_error_q3"].as_f64().unwrap();
        assert!(0.0 <= tq1 && tq1 <= tmed && tmed <= tq3, "{line}");
        let tpe = line["test_prediction_errors"].as_array().unwrap();
        assert_eq!(tpe.len(), 3);
        assert!(tpe.iter().all(|h| h["median"].as_f64().unwrap().is_finite()));
        assert!(line["real_archive_coverage"].as_f64().unwrap() > 0.0);
    }
    assert!(prev_evals <= 40);

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["real_evaluations"].as_u64().unwrap(), prev_evals);
    assert_eq!(summary["iterations"], 4);
    assert_eq!(
        summary["final_test_bd_error_median"],
        m[3]["test_bd_error_median"]
    );
    assert_eq!(summary["final_bd_error_median"], m[3]["bd_error_median"]);

    let archive = Npz::read(out.join("archive.npz")).unwrap();
    let n = archive.floats("params").unwrap().0[0];
    assert_eq!(n as u64, prev_evals - 5);
    assert_eq!(archive.floats("states").unwrap().0, vec![n, 251, 22]);
    let data = Npz::read(out.join("data.npz")).unwrap();
    let (_, lengths) = data.ints("lengths").unwrap();
    assert_eq!(
        lengths.len() as u64,
        prev_evals,
        "one episode per real evaluation"
    );
    let model_archive = Npz::read(out.join("model_archive.npz")).unwrap();
    assert_eq!(model_archive.floats("states").unwrap().0[1..], [251, 22]);
    let model = mbns::model::EnsembleModel::load(out.join("model.mbns")).unwrap();
    assert_eq!(model.env, "redundant_arm");
    assert_eq!(model.members(), 3);

    // Running again into the same folder replaces the run, to the same results.
    let first = std::fs::read(out.join("summary.json")).unwrap();
    let o = mbns(&["run", s(&cfg), "--out", s(&out), "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(std::fs::read(out.join("summary.json")).unwrap(), first);
    assert_eq!(metrics_without_times(&out), m);
}

#[test]
fn a_killed_run_resumes_to_the_same_results() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, small()).unwrap();
    let full = dir.path().join("full");
    let o = mbns(&["run", s(&cfg), "--out", s(&full), "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Kill a second run once its first iteration is checkpointed, then resume it.
    let cut = dir.path().join("cut");
    let first = cut.join("checkpoints").join("iter-0001");
    kill_when_exists(&["run", s(&cfg), "--out", s(&cut), "--quiet"], &first);
    assert!(!cut.join("summary.json").exists() || first.exists());
    let o = mbns(&["run", "--resume", s(&cut), "--quiet"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    for f in [
        "summary.json",
        "archive.npz",
        "model_archive.npz",
        "data.npz",
        "model.mbns",
        "evaluated.npz",
    ] {
        let same = std::fs::read(full.join(f)).unwrap() == std::fs::read(cut.join(f)).unwrap();
        assert!(same, "{f} differs after resume");
    }
    assert_eq!(metrics_without_times(&full), metrics_without_times(&cut));
}

#[test]
fn bad_configurations_are_one_line_errors_and_create_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("[loop]\nbogus_key = 1\n", "bogus_key"),
        ("[ns]\nmu = \"many\"\n", "mu"),
        ("[init]\nepisodes = 0\n", "init.episodes"),
        ("[ns]\nk = 100000\n", "ns.k"),
        ("[env]\nname = \"mars_rover\"\n", "mars_rover"),
        ("[model]\nlr = -1.0\n", "lr"),
        ("[loop]\nreal_budget = 3\n", "loop.real_budget"),
        ("[eval]\nhorizons = [0]\n", "eval.horizons"),
        ("[eval]\ntest = \"no_such_archive.npz\"\n", "no_such_archive.npz"),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let cfg = dir.path().join(format!("bad{i}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let out = dir.path().join(format!("out{i}"));
        let o = mbns(&["run", s(&cfg), "--out", s(&out)]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(needle), "'{needle}' in: {err}");
        assert!(err.trim().lines().count() <= 3, "{err}");
        assert!(!out.exists(), "{text}: the output folder must not be created");
    }
    // A test set for another environment.
    let arm_test = Path::new(env!("CARGO_MANIFEST_DIR")).join("archives/redundant_arm/archive.npz");
    let cfg = dir.path().join("bic.toml");
    std::fs::write(
        &cfg,
        format!(
            "[env]\nname = \"ball_in_cup\"\n[eval]\ntest = {:?}\n",
            s(&arm_test)
        ),
    )
    .unwrap();
    let out = dir.path().join("out_bic");
    let o = mbns(&["run", s(&cfg), "--out", s(&out)]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("eval.test") && err.contains("ball_in_cup"), "{err}");
    assert!(!out.exists());

    let o = mbns(&["run", s(&dir.path().join("missing.toml"))]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.toml"));
}

#[test]
fn print_config_round_trips() {
    let o = mbns(&["run", "--print-config"]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    assert_eq!(
        mbns::experiment::RunConfig::from_toml(&text).unwrap(),
        mbns::experiment::RunConfig::default()
    );
}

#[test]
fn every_shipped_experiment_config_is_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            let text = std::fs::read_to_string(&p).unwrap();
            // Sweep files carry a [sweep] section on top of a run configuration.
            if text.contains("[sweep") {
                continue;
            }
            let cfg = mbns::experiment::RunConfig::from_file(&p).unwrap_or_else(|e| panic!("{e}"));
            cfg.check().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            n += 1;
        }
    }
    assert!(n >= 5, "quickstart, three study settings, one refinement example");
}

/// A model-free run of `method` on the arm: small NS settings, a budget, checkpoints every 5
/// iterations (so a kill usually lands between two, leaving log rows the resume must drop).
fn model_free(method: &str) -> String {
    format!(
        "seed = 5\n[ns]\nmu = 12\nlambda = 24\nk = 5\n[loop]\nmethod = \"{method}\"\niterations = 400\n\
         real_budget = 1200\nbatch = 16\ncheckpoint_every = 5\n"
    )
}

#[test]
fn model_free_methods_resume_after_sigkill_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let mut killed = 0;
    for method in ["real-ns", "random-policies", "random-actions"] {
        let cfg = dir.path().join(format!("{method}.toml"));
        std::fs::write(&cfg, model_free(method)).unwrap();
        let full = dir.path().join(format!("{method}-full"));
        let o = mbns(&["run", s(&cfg), "--out", s(&full), "--quiet"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(
            !full.join("model.mbns").exists(),
            "model-free runs write no model"
        );

        let cut = dir.path().join(format!("{method}-cut"));
        // Killed once a checkpoint past the first exists (they supersede each other).
        let ck = cut.join("checkpoints");
        let past_first = || {
            std::fs::read_dir(&ck).is_ok_and(|rd| {
                rd.filter_map(|e| e.ok()).any(|e| {
                    e.file_name()
                        .to_str()
                        .is_some_and(|n| n.starts_with("iter-") && n != "iter-0005")
                })
            })
        };
        killed += usize::from(kill_when(
            &["run", s(&cfg), "--out", s(&cut), "--quiet"],
            past_first,
        ));
        let o = mbns(&["run", "--resume", s(&cut), "--quiet"]);
        assert!(
            o.status.success(),
            "{method}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        for f in ["summary.json", "archive.npz", "evaluated.npz"] {
            let same = std::fs::read(full.join(f)).unwrap() == std::fs::read(cut.join(f)).unwrap();
            assert!(same, "{method}: {f} differs after resume");
        }
        let m = metrics_without_times(&full);
        assert_eq!(m, metrics_without_times(&cut), "{method}");

        // The same layout as the model method's, every real evaluation recorded in order.
        let ev = Npz::read(full.join("evaluated.npz")).unwrap();
        let (bs, bd) = ev.floats("bd").unwrap();
        let (_, it) = ev.ints("iteration").unwrap();
        let (ps, params) = ev.floats("params").unwrap();
        let last = m.last().unwrap();
        let n = last["real_evaluations"].as_u64().unwrap() as usize;
        assert_eq!((bs, ps), (vec![n, 2], vec![n, 560]), "{method}");
        assert!(it.windows(2).all(|w| w[0] <= w[1]) && it[0] == 0, "{method}");
        assert_eq!(
            params.iter().all(|x| x.is_nan()),
            method == "random-actions",
            "{method}"
        );
        assert!(bd.iter().all(|x| x.is_finite()));
        // Stopped by the budget, the last batch cut to fit.
        assert_eq!(n, 1200, "{method}");
        let cov: Vec<f64> = m.iter().map(|l| l["real_coverage"].as_f64().unwrap()).collect();
        assert!(
            cov.windows(2).all(|w| w[0] <= w[1]) && cov[cov.len() - 1] > 0.0,
            "{method}: {cov:?}"
        );
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(full.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["method"], method);
        assert_eq!(summary["real_coverage"], last["real_coverage"]);
    }
    // Each run takes a few seconds: the kill lands before the end at least once.
    assert!(killed >= 1, "no run was killed before it finished");
}
