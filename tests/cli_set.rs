//! `--set key=value` on `mbns run` and `mbns sweep`: the value reaches the resolved
//! `config.toml`, `sweep.*` keys on sweeps, refused with `--resume`, and every bad `--set` is an
//! exit-2 error naming the key before anything is created.

use std::path::Path;

mod common;
use common::{mbns, ok, rejected, s};

/// A model-based run of a few seconds.
const RUN: &str = r#"
seed = 3
[init]
method = "random-actions"
episodes = 3
[model]
members = 2
hidden = [8, 8]
max_epochs = 2
[ns]
mu = 8
lambda = 16
generations = 2
k = 4
[loop]
iterations = 1
transfer = "most-novel"
n_transfer = 4
"#;

/// A full-loop sweep of 2 × 2 cells, each a run like [`RUN`].
const SWEEP: &str = r#"
seed = 4
[model]
members = 2
hidden = [8, 8]
max_epochs = 2
[ns]
mu = 8
lambda = 16
generations = 2
k = 4
[sweep]
envs = ["redundant_arm"]
inits = ["random-actions", "random-policies"]
episodes = [2]
repetitions = 2
full_loop = true
[sweep.test]
n = 4
generations = 2
"#;

/// The folder's `config.toml` as a JSON value (a sweep cell's seed may exceed TOML's i64 range,
/// which `toml::Table` refuses while the configuration's `u64` reads it).
fn resolved(dir: &Path) -> serde_json::Value {
    toml::from_str(&std::fs::read_to_string(dir.join("config.toml")).unwrap()).unwrap()
}

/// `t[a][b]...` by a dotted key.
fn at<'a>(t: &'a serde_json::Value, key: &str) -> &'a serde_json::Value {
    key.split('.').fold(t, |v, p| &v[p])
}

#[test]
fn run_set_values_land_in_the_resolved_config_and_resume_refuses_them() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("run.toml");
    std::fs::write(&cfg, RUN).unwrap();
    let out = tmp.path().join("out");
    let o = mbns(&[
        "run",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--set",
        "seed=9",
        "--set",
        "model.hidden=[12, 12]",
        "--set",
        "init.method=rarph", // a bare word is a string
        "--set",
        "ns.mutation.eta=15", // one field of a sub-table, the rest at default
        "--set",
        "loop.n_transfer=3",
        "--set",
        "loop.n_transfer=5", // the last one wins
    ]);
    ok(&o);
    let t = resolved(&out);
    assert_eq!(at(&t, "seed").as_i64(), Some(9));
    assert_eq!(at(&t, "model.hidden"), &serde_json::json!([12, 12]));
    assert_eq!(at(&t, "init.method").as_str(), Some("rarph"));
    assert_eq!(at(&t, "ns.mutation.eta").as_f64(), Some(15.0));
    assert_eq!(at(&t, "ns.mutation.kind").as_str(), Some("polynomial"));
    assert_eq!(at(&t, "loop.n_transfer").as_i64(), Some(5));
    // Keys not set keep the file's values.
    assert_eq!(at(&t, "model.max_epochs").as_i64(), Some(2));
    assert_eq!(at(&t, "init.episodes").as_i64(), Some(3));
    // And the run used them.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["seed"], 9);
    assert_eq!(summary["init"], "rarph");

    // --resume keeps the configuration the run started with: --set is refused, nothing changes.
    let before = std::fs::read(out.join("config.toml")).unwrap();
    let o = mbns(&["run", "--resume", s(&out), "--set", "seed=1"]);
    rejected(&o, "--set with --resume");
    assert_eq!(std::fs::read(out.join("config.toml")).unwrap(), before);
}

#[test]
fn run_bad_sets_name_the_key_and_create_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("run.toml");
    std::fs::write(&cfg, RUN).unwrap();
    let cases = [
        // Unknown keys, at the top, in a section and in a sub-table.
        ("bogus=1", "bogus"),
        ("loop.bogus_key=1", "loop.bogus_key"),
        ("ns.mutation.etaa=20", "ns.mutation.etaa"),
        // Bad values: a wrong type, a value the check refuses, an unknown name.
        ("ns.mu=many", "ns.mu"),
        ("model.hidden=[8, \"x\"]", "model.hidden"),
        ("init.episodes=0", "init.episodes"),
        ("loop.method=sideways", "loop.method"),
        ("env.name=mars_rover", "mars_rover"),
        // Malformed: no `=`, no key, an empty part, a key through a value, not TOML.
        ("seed", "--set 'seed'"),
        ("=3", "--set '=3'"),
        ("model..hidden=[8]", "model..hidden"),
        ("seed.x=1", "seed.x"),
        ("model.hidden=[8,", "model.hidden"),
    ];
    for (i, (set, needle)) in cases.iter().enumerate() {
        let out = tmp.path().join(format!("out{i}"));
        let o = mbns(&["run", s(&cfg), "--out", s(&out), "--set", set]);
        rejected(&o, needle);
        assert!(!out.exists(), "--set {set}: nothing may be created");
    }
}

#[test]
fn sweep_set_reaches_the_cells_and_sweep_keys_replace_the_lists() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("sweep.toml");
    std::fs::write(&cfg, SWEEP).unwrap();
    let out = tmp.path().join("out");
    ok(&mbns(&[
        "sweep",
        s(&cfg),
        "--out",
        s(&out),
        "--quiet",
        "--set",
        "sweep.repetitions=1",
        "--set",
        "sweep.inits=[\"rarph\"]",
        "--set",
        "model.hidden=[10, 10]",
        "--set",
        "init.options.rarph_fraction=0.25",
    ]));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    assert_eq!(meta["cells"], 1, "{meta}");
    assert_eq!(meta["repetitions"], 1);
    assert_eq!(meta["inits"], serde_json::json!(["rarph"]));
    let ids: Vec<String> = std::fs::read_dir(out.join("cells"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(ids.len(), 1, "{ids:?}");
    let t = resolved(&out.join("cells").join(&ids[0]).join("run"));
    assert_eq!(at(&t, "model.hidden"), &serde_json::json!([10, 10]));
    assert_eq!(at(&t, "init.method").as_str(), Some("rarph"));
    assert_eq!(at(&t, "init.options.rarph_fraction").as_f64(), Some(0.25));
    assert_eq!(at(&t, "model.max_epochs").as_i64(), Some(2));
}

#[test]
fn sweep_bad_sets_name_the_key_and_create_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = tmp.path().join("sweep.toml");
    std::fs::write(&cfg, SWEEP).unwrap();
    let cases = [
        ("sweep.bogus=1", "bogus"),
        ("sweep.repetitions=many", "sweep.repetitions"),
        ("sweep.episodes=[0]", "sweep.episodes"),
        ("model.bogus_key=1", "bogus_key"),
        ("ns.mu=many", "mu"),
        // An option of none of the sweep's initializers (random-actions, random-policies).
        ("init.options.beta=2.0", "init.options.beta"),
        ("seed", "--set 'seed'"),
        ("sweep..envs=[]", "sweep..envs"),
    ];
    for (i, (set, needle)) in cases.iter().enumerate() {
        let out = tmp.path().join(format!("out{i}"));
        let o = mbns(&["sweep", s(&cfg), "--out", s(&out), "--set", set]);
        rejected(&o, needle);
        assert!(!out.exists(), "--set {set}: nothing may be created");
    }
}
