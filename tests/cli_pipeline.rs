//! `train`, `eval` and `ns` from the command line: a small pipeline, and bad input rejected with
//! a short error, exit code 2 and no output.

use std::path::Path;
use std::process::Command;

use mbns::data::npz::{Array, Npz, write_npz};

mod common;
use common::{mbns, ok, rejected, s};

const SMALL_MODEL: [&str; 6] = [
    "--opt",
    "hidden=[32,32]",
    "--opt",
    "members=2",
    "--opt",
    "max_epochs=5",
];

#[test]
fn gather_train_rollout_eval_ns_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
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
    let mut args = vec!["train", "--data", s(&data), "--out", s(&model), "-q"];
    args.extend(SMALL_MODEL);
    ok(&mbns(&args));
    let traj = d.join("t.npz");
    let params = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/arm_policies.npy");
    ok(&mbns(&[
        "rollout",
        "--env",
        "redundant_arm",
        "--params",
        s(&params),
        "--out",
        s(&traj),
        "-q",
    ]));
    let errs = d.join("e.npz");
    let o = mbns(&[
        "eval",
        "--model",
        s(&model),
        "--trajectories",
        s(&traj),
        "--json",
        "--out",
        s(&errs),
    ]);
    ok(&o);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["trajectories"], 16);
    let hs: Vec<&str> = v["horizons"]
        .as_array()
        .unwrap()
        .iter()
        .map(|h| h["horizon"].as_str().unwrap())
        .collect();
    assert_eq!(hs, ["1", "20", "full"]);
    for h in v["horizons"].as_array().unwrap() {
        assert!(h["mean"].as_f64().unwrap() >= 0.0 && h["std"].as_f64().unwrap() >= 0.0);
    }
    let e = Npz::read(&errs).unwrap();
    assert_eq!(e.floats("per_dim_1").unwrap().0, vec![22]);
    let (sl, along) = e.floats("along").unwrap();
    assert!(sl.len() == 1 && sl[0] <= 251 && along[0] == 0.0, "{sl:?}");
    // The study's layout: (N, H, obs) `examples`, NaN after the end.
    let t = Npz::read(&traj).unwrap();
    let (ss, states) = t.floats("states").unwrap();
    let mut ex = vec![];
    for i in 0..ss[0] {
        ex.extend_from_slice(&states[i * 251 * 22..(i * 251 + 250) * 22]);
    }
    let study = d.join("study.npz");
    write_npz(
        &study,
        &[
            ("examples", Array::f64(&[ss[0], 250, 22], ex)),
            (
                "params",
                Array::f64(&t.floats("params").unwrap().0, t.floats("params").unwrap().1),
            ),
        ],
    )
    .unwrap();
    ok(&mbns(&[
        "eval",
        "--model",
        s(&model),
        "--trajectories",
        s(&study),
    ]));

    let ns_out = d.join("ns");
    ok(&mbns(&[
        "ns",
        "--env",
        "redundant_arm",
        "--model",
        s(&model),
        "--generations",
        "3",
        "--opt",
        "mu=10",
        "--opt",
        "lambda=20",
        "--opt",
        "k=5",
        "--out",
        s(&ns_out),
        "-q",
    ]));
    // Same seed, 1 and 2 threads: the same archive, on the model.
    for (t, dir) in [("1", "ns1"), ("2", "ns2")] {
        let o = Command::new(env!("CARGO_BIN_EXE_mbns"))
            .args([
                "ns",
                "--env",
                "redundant_arm",
                "--model",
                s(&model),
                "--generations",
                "3",
                "--opt",
                "mu=10",
                "--opt",
                "lambda=20",
                "--opt",
                "k=5",
                "--seed",
                "5",
                "--out",
                s(&d.join(dir)),
                "-q",
            ])
            .env("RAYON_NUM_THREADS", t)
            .output()
            .unwrap();
        ok(&o);
    }
    for f in ["archive.npz", "population.npz", "evaluated.npz"] {
        let same =
            std::fs::read(d.join("ns1").join(f)).unwrap() == std::fs::read(d.join("ns2").join(f)).unwrap();
        assert!(same, "{f}: 1 vs 2 threads");
    }
    let a = Npz::read(ns_out.join("archive.npz")).unwrap();
    assert_eq!(a.floats("states").unwrap().0[1..], [251, 22]);
    assert!(
        std::fs::read_to_string(ns_out.join("log.csv"))
            .unwrap()
            .lines()
            .count()
            == 5
    );
    assert!(ns_out.join("config.toml").exists() && ns_out.join("population.npz").exists());
}

#[test]
fn train_rejects_bad_data_and_writes_no_model() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("out").join("m.mbns");
    std::fs::create_dir(d.join("out")).unwrap();
    let mk = |name: &str, n: usize, poison: Option<f64>| {
        let p = d.join(name);
        let mut obs: Vec<f64> = (0..n * 6).map(|i| i as f64 * 1e-3).collect();
        if let Some(x) = poison {
            obs[7] = x;
        }
        let next: Vec<f64> = obs.iter().map(|x| x + 1e-3).collect();
        write_npz(
            &p,
            &[
                ("obs", Array::f64(&[n, 6], obs)),
                ("act", Array::f64(&[n, 3], vec![0.1; n * 3])),
                ("next_obs", Array::f64(&[n, 6], next)),
                ("env", Array::string("ball_in_cup")),
            ],
        )
        .unwrap();
        p
    };
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&mk("nan.npz", 50, Some(f64::NAN))),
            "--out",
            s(&out),
        ]),
        "NaN",
    );
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&mk("inf.npz", 50, Some(f64::INFINITY))),
            "--out",
            s(&out),
        ]),
        "inf",
    );
    rejected(
        &mbns(&["train", "--data", s(&mk("one.npz", 1, None)), "--out", s(&out)]),
        "too few",
    );
    // A loss that turns NaN stops with an error naming the epoch.
    let good = mk("good.npz", 200, None);
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&good),
            "--out",
            s(&out),
            "--opt",
            "lr=1e30",
            "-q",
        ]),
        "epoch",
    );
    rejected(
        &mbns(&["train", "--data", s(&good), "--out", s(&out), "--opt", "bogus=1"]),
        "bogus",
    );
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&good),
            "--out",
            s(&out),
            "--env",
            "redundant_arm",
        ]),
        "redundant_arm",
    );
    assert_eq!(
        std::fs::read_dir(d.join("out")).unwrap().count(),
        0,
        "no model written"
    );
}

#[test]
fn eval_and_ns_reject_mismatched_models_and_bad_values() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let data = d.join("d.npz");
    ok(&mbns(&[
        "gather",
        "--env",
        "redundant_arm",
        "--init",
        "random-actions",
        "--episodes",
        "4",
        "--out",
        s(&data),
        "-q",
    ]));
    let model = d.join("m.mbns");
    let mut args = vec!["train", "--data", s(&data), "--out", s(&model), "-q"];
    args.extend(SMALL_MODEL);
    ok(&mbns(&args));
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // Same dimensions, another environment.
    let other = root.join("archives/redundant_arm_no_walls/archive.npz");
    rejected(
        &mbns(&["eval", "--model", s(&model), "--trajectories", s(&other)]),
        "redundant_arm_no_walls",
    );
    // Wrong width.
    let narrow = d.join("narrow.npz");
    write_npz(
        &narrow,
        &[
            ("states", Array::f64(&[2, 11, 6], vec![0.5; 2 * 11 * 6])),
            ("params", Array::f64(&[2, 560], vec![0.0; 2 * 560])),
        ],
    )
    .unwrap();
    rejected(
        &mbns(&["eval", "--model", s(&model), "--trajectories", s(&narrow)]),
        "6 dimensions",
    );

    let out = d.join("ns");
    let ns = |extra: &[&str]| {
        let mut a = vec![
            "ns",
            "--env",
            "redundant_arm",
            "--generations",
            "2",
            "--out",
            s(&out),
        ];
        a.extend_from_slice(extra);
        mbns(&a)
    };
    rejected(&ns(&["--opt", "k=100000"]), "ns.k");
    rejected(&ns(&["--opt", "lambda=0"]), "ns.lambda");
    rejected(&ns(&["--opt", "bounds=[5.0,-5.0]"]), "ns.bounds");
    rejected(
        &mbns(&[
            "ns",
            "--env",
            "redundant_arm_no_walls",
            "--model",
            s(&model),
            "--out",
            s(&out),
        ]),
        "redundant_arm",
    );
    rejected(
        &mbns(&[
            "ns",
            "--env",
            "ball_in_cup",
            "--model",
            s(&model),
            "--out",
            s(&out),
        ]),
        "ball_in_cup",
    );
    assert!(!out.exists());
}
