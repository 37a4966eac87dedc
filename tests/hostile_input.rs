//! Regression tests for issue 14 (hostile input and faults): each numbered defect gets a test
//! named after it. Every rejection must be exit code 2, one line, no panic, and leave no output.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use mbns::data::npz::{Array, Npz, write_npz};

mod common;
use common::{
    files_in, fixture, mbns, mbns_env, npy_bytes as npy, ok, raw_npz, rejected_one_line as rejected, s,
};

#[test]
fn defect01_absurd_numbers_are_errors_not_panics() {
    let f = fixture();
    let out = f.d.join("x.npz");
    rejected(
        &mbns(&[
            "eval",
            "--model",
            s(&f.model),
            "--trajectories",
            s(&f.traj),
            "--horizons",
            "18446744073709551615",
        ]),
        "--horizons",
    );
    for init in [
        "random-actions",
        "random-policies",
        "rarph",
        "brownian",
        "colored-noise",
        "levy",
    ] {
        for n in ["18446744073709551615", "4611686018427387904"] {
            rejected(
                &mbns(&[
                    "gather",
                    "--env",
                    "redundant_arm",
                    "--init",
                    init,
                    "--episodes",
                    n,
                    "--out",
                    s(&out),
                    "-q",
                ]),
                "episodes",
            );
        }
    }
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&f.data),
            "--out",
            s(&out),
            "--opt",
            "batch_size=18446744073709551615",
            "-q",
        ]),
        "batch_size",
    );
    // A header declaring (2**62, 252, 22) float64s over a few bytes.
    let big = f.d.join("big.npz");
    raw_npz(
        &big,
        &[
            ("params", npy("<f8", "(2, 3)", &[0u8; 48])),
            ("states", npy("<f8", "(4611686018427387904, 252, 22)", &[0u8; 64])),
        ],
    );
    rejected(
        &mbns(&["eval", "--model", s(&f.model), "--trajectories", s(&big)]),
        "states",
    );
    assert!(!out.exists());
}

#[test]
fn defect02_sizes_beyond_memory_are_refused_before_allocating() {
    let f = fixture();
    let out = f.d.join("x.npz");
    let limit = [("MBNS_MAX_MEMORY", "2G")];
    let o = mbns_env(
        &[
            "gather",
            "--env",
            "redundant_arm",
            "--init",
            "random-actions",
            "--episodes",
            "1000000",
            "--out",
            s(&out),
            "-q",
        ],
        &limit,
    );
    rejected(&o, "episodes");
    assert!(String::from_utf8_lossy(&o.stderr).contains("GB of memory"));
    let m = f.d.join("x.mbns");
    rejected(
        &mbns_env(
            &[
                "train",
                "--data",
                s(&f.data),
                "--out",
                s(&m),
                "--opt",
                "batch_size=100000000",
                "-q",
            ],
            &limit,
        ),
        "batch_size",
    );
    rejected(
        &mbns_env(
            &[
                "train",
                "--data",
                s(&f.data),
                "--out",
                s(&m),
                "--opt",
                "hidden=[65536,65536]",
                "-q",
            ],
            &limit,
        ),
        "hidden",
    );
    let ns_out = f.d.join("ns");
    let t = std::time::Instant::now();
    rejected(
        &mbns_env(
            &[
                "ns",
                "--env",
                "redundant_arm",
                "--generations",
                "99999999999",
                "--out",
                s(&ns_out),
                "-q",
            ],
            &limit,
        ),
        "ns.generations",
    );
    assert!(
        t.elapsed().as_secs() < 20,
        "refused up front, not after searching"
    );
    rejected(
        &mbns(&["eval", "--model", "/dev/zero", "--trajectories", s(&f.traj)]),
        "/dev/zero",
    );
    assert!(!out.exists() && !m.exists() && !ns_out.exists());
}

#[test]
fn defect03_overflowing_sizes_do_not_give_empty_output() {
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("p.npz");
    raw_npz(
        &params,
        &[("params", npy("<f8", "(4611686018427387904, 560)", &[0u8; 80]))],
    );
    let out = dir.path().join("r.npz");
    rejected(
        &mbns(&[
            "rollout",
            "--env",
            "redundant_arm",
            "--params",
            s(&params),
            "--out",
            s(&out),
        ]),
        "params",
    );
    rejected(
        &mbns(&[
            "gather",
            "--env",
            "redundant_arm",
            "--init",
            "random-policies",
            "--episodes",
            "4611686018427387904",
            "--out",
            s(&out),
            "-q",
        ]),
        "episodes",
    );
    assert!(!out.exists());
}

#[test]
fn defect04_npz_crc_is_checked() {
    let f = fixture();
    for (file, args) in [
        (&f.data, vec!["train", "--data", "FILE", "--out", "OUT", "-q"]),
        (
            &f.traj,
            vec!["eval", "--model", s(&f.model), "--trajectories", "FILE"],
        ),
    ] {
        let bad = f.d.join("flipped.npz");
        let mut bytes = std::fs::read(file).unwrap();
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0x10;
        std::fs::write(&bad, &bytes).unwrap();
        let out = f.d.join("out.mbns");
        let args: Vec<&str> = args
            .iter()
            .map(|&a| match a {
                "FILE" => s(&bad),
                "OUT" => s(&out),
                a => a,
            })
            .collect();
        rejected(&mbns(&args), "CRC-32");
        assert!(!out.exists());
    }
    // The library reader too, with the array named.
    let mut bytes = std::fs::read(&f.data).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    let e = Npz::from_bytes(Path::new("d.npz"), &bytes)
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad CRC-32") && e.contains("d.npz"), "{e}");
}

#[test]
fn defect05_train_refuses_data_it_cannot_normalise() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d.npz");
    let n = 50;
    let obs: Vec<f64> = (0..n * 22).map(|i| (i % 7) as f64 * 0.1).collect();
    let act: Vec<f64> = (0..n * 20)
        .map(|i| if i % 2 == 0 { 1e200 } else { -1e200 })
        .collect();
    write_npz(
        &data,
        &[
            ("obs", Array::f64(&[n, 22], obs.clone())),
            ("act", Array::f64(&[n, 20], act)),
            ("next_obs", Array::f64(&[n, 22], obs)),
            ("env", Array::string("redundant_arm")),
        ],
    )
    .unwrap();
    let m = dir.path().join("m.mbns");
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&data),
            "--out",
            s(&m),
            "--opt",
            "hidden=[8]",
            "--opt",
            "weight_decay=[0,0]",
            "-q",
        ]),
        "act column",
    );
    assert!(!m.exists());
}

#[cfg(unix)]
#[test]
fn defect06_out_never_replaces_a_device_or_fifo() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    for target in [Path::new("/dev/null"), fifo.as_path()] {
        rejected(
            &mbns(&[
                "gather",
                "--env",
                "redundant_arm",
                "--init",
                "random-actions",
                "--episodes",
                "2",
                "--out",
                s(target),
                "-q",
            ]),
            "not a regular file",
        );
    }
    use std::os::unix::fs::FileTypeExt;
    assert!(
        std::fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device()
    );
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
    assert_eq!(files_in(dir.path()), vec!["fifo".to_string()]);
}

#[test]
fn defect12_messages_are_one_line_with_dtypes_as_given() {
    let dir = tempfile::tempdir().unwrap();
    let m = dir.path().join("m.mbns");
    // A malformed npy header.
    let bad = dir.path().join("bad.npz");
    let mut img = npy("<f8", "(2, 22)", &[0u8; 352]);
    img[20] = b'?';
    raw_npz(&bad, &[("obs", img)]);
    rejected(&mbns(&["train", "--data", s(&bad), "--out", s(&m), "-q"]), "obs");
    // int8 and bool arrays are named as such.
    for (descr, name) in [("|i1", "int8"), ("|b1", "bool")] {
        let f = dir.path().join(format!("{name}.npz"));
        raw_npz(
            &f,
            &[
                ("obs", npy(descr, "(2, 22)", &[1u8; 44])),
                ("act", npy(descr, "(2, 20)", &[1u8; 40])),
                ("next_obs", npy(descr, "(2, 22)", &[1u8; 44])),
            ],
        );
        rejected(
            &mbns(&[
                "train",
                "--data",
                s(&f),
                "--env",
                "redundant_arm",
                "--out",
                s(&m),
                "-q",
            ]),
            &format!("dtype {name}"),
        );
    }
    // max_epochs = 0 names max_epochs.
    let f = dir.path().join("d.npz");
    ok(&mbns(&[
        "gather",
        "--env",
        "redundant_arm",
        "--init",
        "random-actions",
        "--episodes",
        "2",
        "--out",
        s(&f),
        "-q",
    ]));
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&f),
            "--out",
            s(&m),
            "--opt",
            "max_epochs=0",
            "-q",
        ]),
        "max_epochs",
    );
    // Argument-parser errors: one line and a --help hint.
    rejected(&mbns(&["gather", "--env", "redundant_arm"]), "--help");
    rejected(&mbns(&["gather", "--bogus"]), "--bogus");
    // An OS error is printed once.
    let o = mbns(&["train", "--data", s(dir.path()), "--out", s(&m), "-q"]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.matches("directory").count() == 1, "{err}");
    assert!(!m.exists());
}

#[test]
fn defect13_outputs_are_checked_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("taken");
    std::fs::write(&file, b"keep me").unwrap();
    let t = std::time::Instant::now();
    rejected(
        &mbns(&[
            "ns",
            "--env",
            "redundant_arm",
            "--generations",
            "100000",
            "--out",
            s(&file),
            "-q",
        ]),
        "not a folder",
    );
    assert!(t.elapsed().as_secs() < 20, "refused before searching");
    assert_eq!(std::fs::read(&file).unwrap(), b"keep me");
    // A file output in a folder that does not exist is refused before gathering.
    let missing = dir.path().join("no/such/d.npz");
    rejected(
        &mbns(&[
            "gather",
            "--env",
            "redundant_arm",
            "--init",
            "random-actions",
            "--episodes",
            "2",
            "--out",
            s(&missing),
            "-q",
        ]),
        "does not exist",
    );
}

#[test]
fn defect07_the_wrong_option_is_the_one_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ns");
    rejected(
        &mbns(&[
            "ns",
            "--env",
            "redundant_arm",
            "--opt",
            "mu=10",
            "--opt",
            "lambda=20",
            "--opt",
            "lambdaa=20",
            "--out",
            s(&out),
            "-q",
        ]),
        "ns.lambdaa",
    );
    let d = dir.path().join("d.npz");
    rejected(
        &mbns(&[
            "gather",
            "--env",
            "redundant_arm",
            "--init",
            "rarph",
            "--episodes",
            "2",
            "--opt",
            "repeat=2",
            "--opt",
            "rarph_fraction=0.5",
            "--opt",
            "betaa=1",
            "--out",
            s(&d),
            "-q",
        ]),
        "init.betaa",
    );
    ok(&mbns(&[
        "gather",
        "--env",
        "redundant_arm",
        "--init",
        "rarph",
        "--episodes",
        "4",
        "--out",
        s(&d),
        "-q",
    ]));
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&d),
            "--out",
            s(&dir.path().join("m")),
            "--opt",
            "members=2",
            "--opt",
            "lr=0.01",
            "--opt",
            "hiden=[8]",
            "-q",
        ]),
        "model.hiden",
    );
    assert!(!out.exists());
}

#[test]
fn defect08_a_sub_table_field_can_be_set_alone() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ns");
    ok(&mbns(&[
        "ns",
        "--env",
        "redundant_arm",
        "--generations",
        "1",
        "--opt",
        "mu=10",
        "--opt",
        "lambda=10",
        "--opt",
        "k=3",
        "--opt",
        "mutation.eta=20",
        "--opt",
        "archive.lambda_add=2",
        "--out",
        s(&out),
        "-q",
    ]));
    let cfg = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(
        cfg.contains("eta = 20.0") && cfg.contains("lambda_add = 2"),
        "{cfg}"
    );
    use mbns::experiment::config::RunConfig;
    let c = RunConfig::from_toml("[ns.mutation]\neta = 20\n\n[ns.archive]\nlambda_add = 3\n").unwrap();
    assert_eq!(
        c.ns.mutation,
        mbns::ns::Mutation::Polynomial {
            eta: 20.0,
            indpb: 0.1
        }
    );
    assert_eq!(c.ns.archive, mbns::ns::AddStrategy::Random { lambda_add: 3 });
    let c = RunConfig::from_toml("[ns.mutation]\nkind = \"gaussian\"\nsigma = 0.2\n").unwrap();
    assert_eq!(
        c.ns.mutation,
        mbns::ns::Mutation::Gaussian {
            sigma: 0.2,
            indpb: 0.1
        }
    );
    // A field of the other kind is an error that says so.
    let e = RunConfig::from_toml("[ns.mutation]\nsigma = 0.2\n").unwrap_err();
    assert!(e.contains("sigma") && e.contains("gaussian"), "{e}");
}

#[test]
fn defect12_keys_and_env_names_are_reported_as_given() {
    use mbns::experiment::config::RunConfig;
    let c = RunConfig::from_toml("[init]\nmethod = \"colored-noise\"\n[init.options]\nbeta = inf\n").unwrap();
    let e = c.check().unwrap_err().to_string();
    assert!(e.starts_with("init.options.beta:"), "{e}");
    // An option of another initializer is named too, with whose it is.
    let e = RunConfig::from_toml("[init.options]\nbeta = 2.0\n").unwrap_err();
    assert!(
        e.contains("init.options.beta: not an option of random-actions") && e.contains("colored-noise"),
        "{e}"
    );
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("d.npz");
    ok(&mbns(&[
        "gather",
        "--env",
        "redundant_arm",
        "--init",
        "random-actions",
        "--episodes",
        "2",
        "--out",
        s(&d),
        "-q",
    ]));
    rejected(
        &mbns(&[
            "train",
            "--data",
            s(&d),
            "--env",
            "redundant_arm:5",
            "--out",
            s(&dir.path().join("m")),
            "-q",
        ]),
        "redundant_arm:5",
    );
}

const SMALL_RUN: &str = r#"
seed = 3
[env]
name = "redundant_arm"
[init]
method = "rarph"
episodes = 5
[model]
members = 2
hidden = [16]
weight_decay = [0.0, 0.0]
max_epochs = 5
[ns]
mu = 10
lambda = 20
generations = 2
k = 5
[loop]
iterations = 2
transfer = "most-novel"
n_transfer = 4
real_budget = 20
"#;

#[test]
fn defect10_leftovers_are_removed_and_a_failed_fresh_run_leaves_no_folder() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL_RUN).unwrap();
    let out = dir.path().join("out");
    ok(&mbns(&["run", s(&cfg), "--out", s(&out), "-q"]));
    // What a kill would leave behind.
    std::fs::create_dir_all(out.join("checkpoints/.partial-9")).unwrap();
    std::fs::write(out.join("checkpoints/.partial-9/data.npz"), b"half").unwrap();
    std::fs::write(out.join(".mbns-x1.tmp"), b"half").unwrap();
    ok(&mbns(&["run", "--resume", s(&out), "-q"]));
    assert!(!out.join("checkpoints/.partial-9").exists());
    assert!(!out.join(".mbns-x1.tmp").exists());
    // A diverging training in a fresh run: nothing is left.
    let bad = dir.path().join("diverge.toml");
    std::fs::write(
        &bad,
        SMALL_RUN.replace("max_epochs = 5", "max_epochs = 5\nlr = 1e30"),
    )
    .unwrap();
    let out2 = dir.path().join("out2");
    let o = mbns(&["run", s(&bad), "--out", s(&out2), "-q"]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        !out2.exists(),
        "{:?}",
        std::fs::read_dir(&out2).map(|r| r.count())
    );
}

#[test]
fn defect11_a_second_writer_is_refused_naming_the_holder() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL_RUN).unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    // This test holds the folder's lock, as a running `mbns run` would.
    let mut lock = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(out.join(".lock"))
        .unwrap();
    lock.try_lock().unwrap();
    writeln!(lock, "4242").unwrap();
    rejected(&mbns(&["run", s(&cfg), "--out", s(&out), "-q"]), "pid 4242");
    assert_eq!(files_in(&out), vec![".lock".to_string()]);
    drop(lock);
    ok(&mbns(&["run", s(&cfg), "--out", s(&out), "-q"]));
}

fn checkpoints(out: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(out.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("iter-"))
        .collect();
    v.sort();
    v
}

#[test]
fn defect09_resume_refuses_edited_config_and_falls_back_from_a_damaged_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("small.toml");
    std::fs::write(&cfg, SMALL_RUN).unwrap();
    let out = dir.path().join("out");
    ok(&mbns(&["run", s(&cfg), "--out", s(&out), "-q"]));
    let archive = std::fs::read(out.join("archive.npz")).unwrap();
    let ck = checkpoints(&out);
    assert!(ck.len() >= 2, "the previous checkpoint is kept: {ck:?}");
    let latest = ck.last().unwrap().clone();

    // An edited configuration is refused, naming the key.
    let conf = out.join("config.toml");
    let text = std::fs::read_to_string(&conf).unwrap();
    std::fs::write(&conf, text.replace("mu = 10", "mu = 11")).unwrap();
    rejected(&mbns(&["run", "--resume", s(&out), "-q"]), "ns.mu");
    std::fs::write(&conf, &text).unwrap();

    // An edited state.json: the checkpoint is damaged, the previous one is used, saying so,
    // and the run ends as the uninterrupted one did.
    let state = latest.join("state.json");
    let st = std::fs::read_to_string(&state).unwrap();
    // `done = N` becomes `done = 9N`.
    let edited = st.replacen("\"done\": ", "\"done\": 9", 1);
    assert_ne!(edited, st);
    std::fs::write(&state, edited).unwrap();
    let o = mbns(&["run", "--resume", s(&out), "-q"]);
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("state.json") && err.contains("previous checkpoint"),
        "{err}"
    );
    assert_eq!(std::fs::read(out.join("archive.npz")).unwrap(), archive);

    // A flipped byte in every checkpoint's data: refused, naming the file.
    for c in checkpoints(&out) {
        let p = c.join("data.npz");
        let mut b = std::fs::read(&p).unwrap();
        let mid = b.len() / 2;
        b[mid] ^= 4;
        std::fs::write(&p, b).unwrap();
    }
    rejected(&mbns(&["run", "--resume", s(&out), "-q"]), "data.npz");
}

const SWEEP: &str = r#"
seed = 7
[model]
members = 2
hidden = [8]
weight_decay = [0.0, 0.0]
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
repetitions = 1
[sweep.test]
n = 4
generations = 2
"#;

#[test]
fn defect09_a_changed_sweep_base_reruns_its_cells_and_report_checks_identity() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("g.toml");
    std::fs::write(&cfg, SWEEP).unwrap();
    let out = dir.path().join("sw");
    ok(&mbns(&["sweep", s(&cfg), "--out", s(&out), "-q"]));
    let o = mbns(&["sweep", s(&cfg), "--out", s(&out), "-q"]);
    ok(&o);
    std::fs::write(&cfg, SWEEP.replace("max_epochs = 3", "max_epochs = 4")).unwrap();
    let o = mbns(&["sweep", s(&cfg), "--out", s(&out)]);
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("2 ran, 0 already finished"), "{err}");
    // report: a result copied from another cell, and a truncated one, are named.
    let cells: Vec<PathBuf> = {
        let mut v: Vec<PathBuf> = std::fs::read_dir(out.join("cells"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        v.sort();
        v
    };
    let (a, b) = (cells[0].join("result.json"), cells[1].join("result.json"));
    let keep = std::fs::read(&b).unwrap();
    std::fs::copy(&a, &b).unwrap();
    rejected(&mbns(&["report", s(&out), "--no-plots", "-q"]), "result.json");
    std::fs::write(&b, &keep[..keep.len() / 2]).unwrap();
    rejected(&mbns(&["report", s(&out), "--no-plots", "-q"]), "truncated");
}

/// `mbns [before..] gather ... --episodes N --out OUT [after..]`.
fn gather_args(episodes: &str, out: &Path, before: &[&str], after: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = before.iter().map(|x| x.to_string()).collect();
    for x in [
        "gather",
        "--env",
        "redundant_arm",
        "--init",
        "random-actions",
        "-q",
    ] {
        a.push(x.into());
    }
    a.extend([
        "--episodes".into(),
        episodes.into(),
        "--out".into(),
        s(out).into(),
    ]);
    a.extend(after.iter().map(|x| x.to_string()));
    a
}

fn strs(a: &[String]) -> Vec<&str> {
    a.iter().map(String::as_str).collect()
}

#[test]
fn max_memory_flag_sets_the_limit_and_wins_over_the_environment() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.npz");
    // The flag alone, before or after the subcommand: 1 000 000 episodes do not fit in 2 GB.
    for (before, after) in [
        (&["--max-memory", "2G"][..], &[][..]),
        (&[], &["--max-memory", "2GB"]),
    ] {
        let o = mbns(&strs(&gather_args("1000000", &out, before, after)));
        rejected(&o, "episodes");
        assert!(String::from_utf8_lossy(&o.stderr).contains("GB of memory"));
        assert!(!out.exists());
    }
    // The flag wins over MBNS_MAX_MEMORY, both ways.
    let tiny = [("MBNS_MAX_MEMORY", "1K")];
    rejected(
        &mbns_env(&strs(&gather_args("4", &out, &[], &[])), &tiny),
        "episodes",
    );
    assert!(!out.exists());
    let flag = ["--max-memory", "1GiB"];
    ok(&mbns_env(&strs(&gather_args("4", &out, &flag, &[])), &tiny));
    assert!(out.exists());
    std::fs::remove_file(&out).unwrap();
    let huge = [("MBNS_MAX_MEMORY", "1T")];
    let flag = ["--max-memory", "2G"];
    rejected(
        &mbns_env(&strs(&gather_args("1000000", &out, &flag, &[])), &huge),
        "episodes",
    );
    // A bad size is named, before anything is made.
    for bad in ["lots", "8Q", "0"] {
        let flag = ["--max-memory", bad];
        rejected(&mbns(&strs(&gather_args("4", &out, &flag, &[]))), "--max-memory");
        assert!(!out.exists());
    }
}
