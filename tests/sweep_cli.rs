//! `mbns sweep` and `mbns report` end to end: sharding, resume, plots, bad configs, full loop.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{mbns, mbns_threads, ok, s};

const GRID: &str = r#"
seed = 7
[model]
members = 2
hidden = [16, 16]
max_epochs = 4
[ns]
mu = 8
lambda = 16
generations = 2
k = 4
[sweep]
envs = ["redundant_arm"]
inits = ["random-actions", "rarph"]
episodes = [2, 3]
repetitions = 2
"model.hidden" = [[16, 16], [24, 24]]
[sweep.test]
n = 6
generations = 3
"#;

fn write_cfg(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn sweep_and_report(cfg: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["sweep", s(cfg), "--out", s(out), "--quiet"];
    args.extend_from_slice(extra);
    ok(&mbns(&args));
    ok(&mbns(&["report", s(out), "--quiet"]));
    std::fs::read_to_string(out.join("results.csv")).unwrap()
}

/// Decodes a PNG and checks its size and that it is not a single colour.
fn check_png(p: &Path) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
    let mut r = dec.read_info().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert!(
        info.width >= 400 && info.height >= 300,
        "{}: {}x{}",
        p.display(),
        info.width,
        info.height
    );
    let px = info.color_type.samples();
    let data = &buf[..info.buffer_size()];
    let first = &data[..px];
    let differing = data.chunks_exact(px).filter(|c| c != &first).count();
    let total = data.len() / px;
    assert!(
        differing > total / 100,
        "{}: only {differing} of {total} pixels differ from the background",
        p.display()
    );
    // Several colours: the series, not just black text on white.
    let colours: std::collections::BTreeSet<&[u8]> = data.chunks_exact(px).collect();
    assert!(colours.len() > 8, "{}: {} colours", p.display(), colours.len());
}

#[test]
fn shards_resume_user_test_set_and_plots_agree() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cfg = write_cfg(t, "grid.toml", GRID);

    // Unsharded.
    let a = t.join("a");
    let csv_a = sweep_and_report(&cfg, &a, &[]);
    let lines: Vec<&str> = csv_a.lines().collect();
    assert_eq!(lines.len(), 1 + 16 * 3, "16 cells × 3 horizons:\n{csv_a}");
    assert!(lines[0].starts_with("index,cell,env,init,episodes,repetition,model.hidden,seed,"));
    assert!(csv_a.contains(",\"[16, 16]\","), "{}", lines[1]);
    for h in [",1,", ",20,", ",full,"] {
        assert!(csv_a.contains(h));
    }
    let md = std::fs::read_to_string(a.join("report.md")).unwrap();
    assert!(md.contains("## redundant_arm (model.hidden = [16, 16])"), "{md}");
    assert!(
        md.contains("| budget | horizon | random-actions | rarph |"),
        "{md}"
    );
    assert!(md.contains("(n=2)"), "{md}");
    assert!(md.contains("Median full-horizon error"), "{md}");
    let plots: Vec<PathBuf> = std::fs::read_dir(a.join("plots"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(plots.len(), 6, "{plots:?}");
    for p in &plots {
        check_png(p);
    }

    // One thread: the 16 cells share the global pool instead of running one per thread
    // (exec.rs, cell_workers); the same results.
    let a1 = t.join("a1");
    ok(&mbns_threads(&["sweep", s(&cfg), "--out", s(&a1), "--quiet"], 1));
    ok(&mbns(&["report", s(&a1), "--quiet", "--no-plots"]));
    assert_eq!(std::fs::read_to_string(a1.join("results.csv")).unwrap(), csv_a);

    // Three shards run concurrently into one folder.
    let b = t.join("b");
    let kids: Vec<_> = (0..3)
        .map(|i| {
            Command::new(env!("CARGO_BIN_EXE_mbns"))
                .args([
                    "sweep",
                    s(&cfg),
                    "--out",
                    s(&b),
                    "--quiet",
                    "--shard",
                    &format!("{i}/3"),
                ])
                .output()
        })
        .collect();
    for k in kids {
        ok(&k.unwrap());
    }
    ok(&mbns(&["report", s(&b), "--quiet", "--no-plots"]));
    assert_eq!(std::fs::read_to_string(b.join("results.csv")).unwrap(), csv_a);
    let test_a = std::fs::read(a.join("test/redundant_arm.npz")).unwrap();
    assert_eq!(std::fs::read(b.join("test/redundant_arm.npz")).unwrap(), test_a);

    // Interrupted: some results missing, one corrupt; the rerun redoes exactly those.
    let cells: Vec<PathBuf> = {
        let mut v: Vec<PathBuf> = std::fs::read_dir(b.join("cells"))
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        v.sort();
        v
    };
    assert_eq!(cells.len(), 16);
    for c in cells.iter().step_by(3) {
        std::fs::remove_file(c.join("result.json")).unwrap();
    }
    std::fs::write(cells[1].join("result.json"), "{\"index\": 1, \"trunc").unwrap();
    let kept = cells[2].join("result.json");
    let before = std::fs::metadata(&kept).unwrap().modified().unwrap();
    std::fs::remove_file(b.join("results.csv")).unwrap();
    let csv_b = sweep_and_report(&cfg, &b, &[]);
    assert_eq!(csv_b, csv_a);
    assert_eq!(
        std::fs::metadata(&kept).unwrap().modified().unwrap(),
        before,
        "finished cells are skipped"
    );

    // A budget added to the list: the finished cells are kept (same seeds), only new ones run.
    let grown = write_cfg(
        t,
        "grown.toml",
        &GRID.replace("episodes = [2, 3]", "episodes = [2, 3, 4]"),
    );
    let csv_g = sweep_and_report(&grown, &b, &[]);
    assert_eq!(csv_g.lines().count(), 1 + 24 * 3);
    assert_eq!(std::fs::metadata(&kept).unwrap().modified().unwrap(), before);
    let strip = |csv: &str, drop: &str| -> Vec<String> {
        csv.lines()
            .filter(|l| !l.contains(drop))
            .map(|l| l.split_once(',').unwrap().1.to_string())
            .collect()
    };
    assert_eq!(
        strip(&csv_g, "-e4-"),
        strip(&csv_a, "-e4-"),
        "old cells unchanged but their index"
    );
    // Back to the original grid: the extra cells are left out of the report.
    assert_eq!(sweep_and_report(&cfg, &b, &[]), csv_a);

    // A user's test file per environment instead of NS.
    let own = t.join("own.npz");
    std::fs::copy(a.join("test/redundant_arm.npz"), &own).unwrap();
    let cfg_own = write_cfg(
        t,
        "own.toml",
        &GRID.replace(
            "[sweep.test]\nn = 6\ngenerations = 3",
            "[sweep.test]\nredundant_arm = \"own.npz\"",
        ),
    );
    let c = t.join("c");
    assert_eq!(sweep_and_report(&cfg_own, &c, &[]), csv_a);
    assert!(!c.join("test/redundant_arm.npz").exists());
    // A file of another environment is refused before any cell runs.
    let bic = t.join("bic.npz");
    let o = mbns(&[
        "rollout",
        "--env",
        "ball_in_cup",
        "--params",
        "experiments/ball_in_cup_policies.npy",
        "--out",
        s(&bic),
    ]);
    ok(&o);
    std::fs::copy(&bic, &own).unwrap();
    let d = t.join("d");
    let o = mbns(&["sweep", s(&cfg_own), "--out", s(&d), "--quiet"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("needs 22-D states"),
        "{o:?}"
    );
    for made in ["sweep.json", "cells", "test"] {
        assert!(
            !d.join(made).exists(),
            "{made} made before the test file was checked"
        );
    }
}

#[test]
fn bad_sweep_configs_exit_2_and_create_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cases: [(&str, &str, &str); 8] = [
        ("repetitions = 2", "repetition = 2", "sweep.\"repetition\""),
        (
            "\"model.hidden\" = [[16, 16], [24, 24]]",
            "\"model.hiden\" = [[16]]",
            "model.hiden",
        ),
        (
            "\"model.hidden\" = [[16, 16], [24, 24]]",
            "\"model.hidden\" = [[0]]",
            "sweep.\"model.hidden\"[0]",
        ),
        (
            "inits = [\"random-actions\", \"rarph\"]",
            "inits = [\"random-acts\"]",
            "sweep.inits",
        ),
        ("episodes = [2, 3]", "episodes = [0, 3]", "sweep.episodes"),
        ("envs = [\"redundant_arm\"]", "envs = [\"arm\"]", "sweep.envs"),
        (
            "generations = 3\n",
            "generations = 3\nbogus = 1\n",
            "sweep.test.bogus",
        ),
        (
            "repetitions = 2",
            "repetitions = 2\n\"init.episodes\" = [3]",
            "init.episodes",
        ),
    ];
    for (i, (from, to, key)) in cases.iter().enumerate() {
        assert!(GRID.contains(from), "{from}");
        let cfg = write_cfg(t, &format!("bad{i}.toml"), &GRID.replace(from, to));
        let out = t.join(format!("out{i}"));
        let o = mbns(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "case {i}: {err}");
        assert!(err.contains(key), "case {i}: '{key}' not in: {err}");
        assert!(!out.exists(), "case {i}: created {}", out.display());
    }
    let no_sweep = write_cfg(t, "nosweep.toml", "seed = 1\n");
    let o = mbns(&["sweep", s(&no_sweep), "--out", s(&t.join("x")), "--quiet"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("[sweep]"));
    let cfg = write_cfg(t, "good.toml", GRID);
    for bad in ["3/3", "1", "a/2", "0/0"] {
        let o = mbns(&["sweep", s(&cfg), "--out", s(&t.join("y")), "--shard", bad]);
        assert_eq!(o.status.code(), Some(2), "--shard {bad}");
        assert!(String::from_utf8_lossy(&o.stderr).contains("--shard"));
        assert!(!t.join("y").exists());
    }
    let o = mbns(&["report", s(&t.join("missing"))]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn emit_slurm_writes_an_array_script() {
    let tmp = tempfile::tempdir().unwrap();
    let cfg = write_cfg(tmp.path(), "grid.toml", GRID);
    let out = tmp.path().join("s");
    ok(&mbns(&["sweep", s(&cfg), "--out", s(&out), "--emit-slurm", "4"]));
    let script = std::fs::read_to_string(out.join("sweep.sbatch")).unwrap();
    assert!(script.starts_with("#!/bin/bash"));
    assert!(script.contains("#SBATCH --array=0-3"), "{script}");
    assert!(
        script.contains("--shard \"${SLURM_ARRAY_TASK_ID}/4\""),
        "{script}"
    );
    assert!(script.contains("report"), "{script}");
    // The script names this binary by path: a job's PATH need not hold `mbns`.
    let bin = std::fs::canonicalize(env!("CARGO_BIN_EXE_mbns")).unwrap();
    assert!(script.contains(&format!("MBNS='{}'", bin.display())), "{script}");
    assert!(!out.join("cells").exists(), "emitting runs nothing");
    // Or the binary given.
    let o2 = tmp.path().join("s2");
    ok(&mbns(&[
        "sweep",
        s(&cfg),
        "--out",
        s(&o2),
        "--emit-slurm",
        "2",
        "--mbns-binary",
        s(&cfg),
    ]));
    let script = std::fs::read_to_string(o2.join("sweep.sbatch")).unwrap();
    let c = std::fs::canonicalize(&cfg).unwrap();
    assert!(script.contains(&format!("MBNS='{}'", c.display())), "{script}");
}

const FULL_LOOP: &str = r#"
seed = 2
[model]
members = 2
hidden = [16, 16]
max_epochs = 3
[ns]
mu = 8
lambda = 16
generations = 2
k = 4
[loop]
iterations = 1
transfer = "most-novel"
n_transfer = 4
[eval]
test = "../../archives/redundant_arm_no_walls/archive.npz"
[sweep]
envs = ["redundant_arm_no_walls"]
inits = ["random-actions", "random-policies"]
episodes = [2]
repetitions = 2
full_loop = true
[sweep.test]
n = 5
generations = 2
"#;

#[test]
fn full_loop_sweep_reports_coverage_and_archives() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let text = FULL_LOOP;
    // The base's fixed test set is relative to the sweep file.
    let sub = t.join("a/b");
    std::fs::create_dir_all(&sub).unwrap();
    let archives = Path::new(env!("CARGO_MANIFEST_DIR")).join("archives");
    std::os::unix::fs::symlink(&archives, t.join("archives")).unwrap();
    let cfg = write_cfg(&sub, "loop.toml", text);
    let out = t.join("l");
    let csv = sweep_and_report(&cfg, &out, &[]);
    assert_eq!(csv.lines().count(), 1 + 4 * 3);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Final real-archive coverage"), "{md}");
    assert!(
        md.contains("descriptor error of the transferred individuals"),
        "{md}"
    );
    assert!(md.contains("descriptor error on the fixed test set"), "{md}");
    for name in ["coverage", "archives", "descriptors", "actions", "error_along"] {
        check_png(&out.join(format!("plots/redundant_arm_no_walls_{name}.png")));
    }
    let r: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("cells/redundant_arm_no_walls-random-actions-e2-r0/result.json"))
            .unwrap(),
    )
    .unwrap();
    // A finished cell keeps its run's outputs, not its checkpoints (sweep.keep_checkpoints).
    for e in std::fs::read_dir(out.join("cells")).unwrap() {
        let run = e.unwrap().path().join("run");
        assert!(run.join("archive.npz").is_file() && run.join("metrics.jsonl").is_file());
        assert!(!run.join("checkpoints").exists(), "{}", run.display());
    }
    let l = &r["full_loop"];
    assert_eq!(l["real_evaluations"].as_array().unwrap().len(), 2, "{l}");
    assert!(!l["archive_bd"].as_array().unwrap().is_empty());
    for key in ["bd_error_median", "test_bd_error_median"] {
        let v = l[key].as_array().unwrap();
        assert_eq!(v.len(), 2, "{key}: {l}");
        assert!(
            v.iter().all(|x| x.as_f64().is_some_and(|x| x >= 0.0)),
            "{key}: {l}"
        );
    }
}

#[test]
fn keep_checkpoints_keeps_them() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let text = FULL_LOOP
        .replace(
            "test = \"../../archives/redundant_arm_no_walls/archive.npz\"\n",
            "",
        )
        .replace(
            "inits = [\"random-actions\", \"random-policies\"]",
            "inits = [\"random-actions\"]",
        )
        .replace("repetitions = 2", "repetitions = 1");
    let keep = text.replace("full_loop = true", "full_loop = true\nkeep_checkpoints = true");
    let out = t.join("k");
    sweep_and_report(&write_cfg(t, "keep.toml", &keep), &out, &[]);
    let run = out.join("cells/redundant_arm_no_walls-random-actions-e2-r0/run");
    assert!(
        run.join("checkpoints/evaluated.log").is_file(),
        "{}",
        run.display()
    );
    let bad = text.replace("full_loop = true", "full_loop = true\nkeep_checkpoints = 1");
    let o = Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(["sweep", "-q"])
        .arg(write_cfg(t, "bad.toml", &bad))
        .arg("--out")
        .arg(t.join("b"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("sweep.keep_checkpoints"), "{err}");
    assert!(!t.join("b").exists(), "a refused sweep creates nothing");
}

#[test]
fn killed_sweep_resumes_to_the_same_results() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    // Slower cells (more epochs), so the kill lands mid-sweep.
    let text = GRID
        .replace("max_epochs = 4", "max_epochs = 40")
        .replace("\"model.hidden\" = [[16, 16], [24, 24]]\n", "");
    let cfg = write_cfg(t, "kill.toml", &text);
    let whole = t.join("whole");
    let csv = sweep_and_report(&cfg, &whole, &[]);

    let out = t.join("killed");
    let mut child = Command::new(env!("CARGO_BIN_EXE_mbns"))
        .args(["sweep", s(&cfg), "--out", s(&out), "--quiet"])
        .spawn()
        .unwrap();
    let count = || {
        std::fs::read_dir(out.join("cells"))
            .map(|rd| {
                rd.flatten()
                    .filter(|e| e.path().join("result.json").exists())
                    .count()
            })
            .unwrap_or(0)
    };
    let t0 = std::time::Instant::now();
    while count() < 2 && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    child.wait().unwrap();
    let done = count();
    eprintln!("killed after {done} of 8 cells");
    assert!(done >= 2, "{done} cells finished before the kill");
    assert_eq!(
        sweep_and_report(&cfg, &out, &[]),
        csv,
        "killed after {done} of 8 cells"
    );
}

/// Each model cell records the matmul path its model was trained on, and `report` warns (in
/// report.md and on stderr, `--quiet` or not) when the cells ran on more than one bf16 path,
/// whose sums differ; f32 paths give the same bits and draw no warning.
#[test]
fn cells_record_their_kernel_and_report_warns_on_mixed_bf16_paths() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let text = GRID
        .replace("repetitions = 2", "repetitions = 1")
        .replace("\"model.hidden\" = [[16, 16], [24, 24]]\n", "");
    let cfg = write_cfg(t, "grid.toml", &text);
    let out = t.join("k");
    sweep_and_report(&cfg, &out, &[]);
    let mut results: Vec<PathBuf> = std::fs::read_dir(out.join("cells"))
        .unwrap()
        .map(|e| e.unwrap().path().join("result.json"))
        .collect();
    results.sort();
    assert_eq!(results.len(), 4);
    for r in &results {
        let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(r).unwrap()).unwrap();
        let k = j["kernel"]
            .as_str()
            .unwrap_or_else(|| panic!("{}: no kernel", r.display()));
        assert!(k.starts_with("faer_f32_"), "{}: {k}", r.display());
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(!md.contains("Warning"), "{md}");

    // Two cells as if they had run on other machines: one with AMX, one without.
    for (r, k) in results.iter().zip(["bf16_amx", "bf16_portable", "bf16_portable"]) {
        let mut j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(r).unwrap()).unwrap();
        j["kernel"] = serde_json::Value::from(k);
        std::fs::write(r, serde_json::to_string_pretty(&j).unwrap()).unwrap();
    }
    let o = mbns(&["report", s(&out), "--quiet", "--no-plots"]);
    ok(&o);
    let err = String::from_utf8_lossy(&o.stderr);
    let want = "different bf16 kernel paths (bf16_amx: 1 cell, bf16_portable: 2 cells)";
    assert!(err.starts_with("warning: ") && err.contains(want), "{err}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains(&format!("> **Warning:** the cells were trained on {want}")),
        "{md}"
    );
    // The tables are unchanged by the note.
    assert!(
        md.contains("| budget | horizon | random-actions | rarph |"),
        "{md}"
    );
}

/// `run` and `sweep` say when bf16 will run widened to f32 (no AMX, or `MBNS_BF16=portable`),
/// and stay silent about it in f32 and with `--quiet`.
#[test]
fn bf16_without_amx_is_noted() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cfg = write_cfg(
        t,
        "run.toml",
        "seed = 3\n[init]\nmethod = \"random-actions\"\nepisodes = 3\n[model]\nmembers = 2\n\
         hidden = [8, 8]\nmax_epochs = 2\n[ns]\nmu = 8\nlambda = 16\ngenerations = 2\nk = 4\n\
         [loop]\niterations = 1\nn_transfer = 4\n",
    );
    let note = "runs on bf16_portable here (no AMX)";
    let run = |name: &str, extra: &[&str]| {
        let out = t.join(name);
        let mut args = vec!["run", s(&cfg), "--out", s(&out)];
        args.extend_from_slice(extra);
        let o = common::mbns_env(&args, &[("MBNS_BF16", "portable")]);
        ok(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = run("bf16", &["--set", "model.precision=bf16"]);
    assert!(err.contains(note), "{err}");
    let err = run("f32", &[]);
    assert!(!err.contains(note), "{err}");
    let err = run("bf16q", &["--set", "model.precision=bf16", "--quiet"]);
    assert!(!err.contains(note), "{err}");
    // `sweep` too, with bf16 in one cell of a swept key only, and not without it.
    let grid = GRID
        .replace("repetitions = 2", "repetitions = 1")
        .replace(
            "inits = [\"random-actions\", \"rarph\"]",
            "inits = [\"random-actions\"]",
        )
        .replace("episodes = [2, 3]", "episodes = [2]");
    let sweep = |name: &str, swept: &str| {
        let text = grid.replace("\"model.hidden\" = [[16, 16], [24, 24]]", swept);
        let cfg = write_cfg(t, &format!("{name}.toml"), &text);
        let o = common::mbns_env(
            &["sweep", s(&cfg), "--out", s(&t.join(name))],
            &[("MBNS_BF16", "portable")],
        );
        ok(&o);
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let err = sweep("swept", "\"model.precision\" = [\"f32\", \"bf16\"]");
    assert!(err.contains(note), "{err}");
    let err = sweep("f32only", "\"model.precision\" = [\"f32\"]");
    assert!(!err.contains(note), "{err}");
}
