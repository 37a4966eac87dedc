//! `mbns plot` from the command line: on a quickstart run (with fewer generations and epochs, for
//! speed), on `mbns ns` folders of every environment (real and on a model) and on the example
//! archives, every PNG decodes, is at least 600 × 400 and is not blank; bad input is one line,
//! exit code 2, and nothing written.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;
use common::{mbns, ok, s};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `experiments/quickstart.toml` with a smaller model, search and budget; its test set made
/// absolute.
fn quick_config(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(root().join("experiments/quickstart.toml")).unwrap();
    let test = root().join("archives/redundant_arm/archive.npz");
    let text = text
        .replace("hidden = [200, 200]", "hidden = [32, 32]")
        .replace("max_epochs = 60", "max_epochs = 8")
        .replace("generations = 25", "generations = 4")
        .replace("mu = 50", "mu = 20")
        .replace("lambda = 100", "lambda = 40")
        .replace("n_transfer = 30", "n_transfer = 10")
        .replace("real_budget = 100", "real_budget = 40")
        .replace(
            "\"../archives/redundant_arm/archive.npz\"",
            &format!("{:?}", s(&test)),
        );
    assert!(
        text.contains("generations = 4") && text.contains(s(&test)),
        "{text}"
    );
    let p = dir.join("quick.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn ns(env: &str, out: &Path, extra: &[&str]) {
    let mut args = vec![
        "ns",
        "--env",
        env,
        "--generations",
        "3",
        "--opt",
        "mu=10",
        "--opt",
        "lambda=20",
        "--opt",
        "k=5",
        "--out",
        s(out),
        "-q",
    ];
    args.extend_from_slice(extra);
    ok(&mbns(&args));
}

/// Decodes `path`, checks its size and that it is not blank; returns (width, height).
fn check_png(path: &Path) -> (u32, u32) {
    let dec = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    let (w, h) = (info.width, info.height);
    assert!(w >= 600 && h >= 400, "{}: {w} × {h}", path.display());
    let ch = info.color_type.samples();
    let px = &buf[..info.buffer_size()];
    let mut colours = HashSet::new();
    let mut inked = 0usize;
    for p in px.chunks_exact(ch) {
        colours.insert(p[..3.min(ch)].to_vec());
        if p[..3.min(ch)].iter().any(|&c| c < 200) {
            inked += 1;
        }
    }
    let n = (w * h) as usize;
    assert!(
        colours.len() >= 8,
        "{}: {} colours",
        path.display(),
        colours.len()
    );
    assert!(
        inked * 100 >= n,
        "{}: {inked} of {n} pixels drawn",
        path.display()
    );
    (w, h)
}

/// Plots `dir` into `out` and checks every PNG; returns their file names.
fn plot_ok(dir: &Path, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut args = vec!["plot", s(dir), "--out", s(out)];
    args.extend_from_slice(extra);
    let o = mbns(&args);
    ok(&o);
    let mut names: Vec<String> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    for n in &names {
        assert!(n.ends_with(".png") && !n.starts_with('.'), "{n}");
        check_png(&out.join(n));
    }
    // Every file written is reported.
    let listed = String::from_utf8_lossy(&o.stderr);
    assert_eq!(listed.lines().count(), names.len(), "{listed}");
    names
}

/// `transfers.npz` and `training.jsonl` agree with `metrics.jsonl`: one row per transferred
/// individual, whose predicted-vs-real distances have the recorded median per iteration; one
/// line per training, as many epochs as recorded.
fn recordings_match_the_metrics(run: &Path) {
    let metrics: Vec<serde_json::Value> = std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let f = mbns::data::npz::Npz::read(run.join("transfers.npz")).unwrap();
    let (_, it) = f.ints("iteration").unwrap();
    let (sp, pred) = f.floats("predicted_bd").unwrap();
    let (_, real) = f.floats("bd").unwrap();
    let (_, dis) = f.floats("disagreement").unwrap();
    let d = sp[1];
    assert_eq!(
        it.len(),
        metrics
            .iter()
            .map(|m| m["transferred"].as_u64().unwrap() as usize)
            .sum::<usize>()
    );
    for m in &metrics {
        let k = m["iteration"].as_i64().unwrap();
        let mut e: Vec<f64> = (0..it.len())
            .filter(|&i| it[i] == k)
            .map(|i| {
                (0..d)
                    .map(|j| (pred[i * d + j] - real[i * d + j]).powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect();
        e.sort_by(f64::total_cmp);
        let med = if e.len() % 2 == 1 {
            e[e.len() / 2]
        } else {
            0.5 * (e[e.len() / 2 - 1] + e[e.len() / 2])
        };
        let want = m["bd_error_median"].as_f64().unwrap();
        assert!((med - want).abs() < 1e-12, "iteration {k}: {med} vs {want}");
        let mean: f64 = (0..it.len()).filter(|&i| it[i] == k).map(|i| dis[i]).sum::<f64>() / e.len() as f64;
        assert!(mean > 0.0 && mean.is_finite());
    }
    let training: Vec<serde_json::Value> = std::fs::read_to_string(run.join("training.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let trained: Vec<&serde_json::Value> = metrics
        .iter()
        .filter(|m| m["train_epochs"].as_u64().unwrap() > 0)
        .collect();
    assert_eq!(training.len(), trained.len());
    for (t, m) in training.iter().zip(trained) {
        assert_eq!(t["iteration"], m["iteration"]);
        assert_eq!(
            t["holdout_loss"].as_array().unwrap().len() as u64,
            m["train_epochs"].as_u64().unwrap()
        );
    }
}

fn rejected(o: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains(needle), "'{needle}' in: {err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
}

#[test]
fn plots_of_runs_ns_folders_and_archives_and_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();

    // The quickstart, smaller.
    let cfg = quick_config(t);
    let run = t.join("run");
    ok(&mbns(&["run", s(&cfg), "--out", s(&run), "-q"]));
    recordings_match_the_metrics(&run);
    let names = plot_ok(&run, &t.join("p_run"), &[]);
    assert_eq!(
        names,
        [
            "behaviour.png",
            "coverage.png",
            "descriptor_map.png",
            "imagination_gap.png",
            "learning.png"
        ]
    );
    // The default folder is DIR/plots.
    ok(&mbns(&["plot", s(&run), "-q"]));
    assert_eq!(std::fs::read_dir(run.join("plots")).unwrap().count(), 5);

    // NS folders of every environment, real, and one on the run's model.
    for env in ["redundant_arm", "redundant_arm_no_walls", "ball_in_cup"] {
        let d = t.join(format!("ns_{env}"));
        ns(env, &d, &[]);
        let names = plot_ok(&d, &t.join(format!("p_{env}")), &[]);
        assert_eq!(names, ["behaviour.png", "coverage.png", "descriptor_map.png"]);
    }
    let model = run.join("model.mbns");
    let nm = t.join("ns_model");
    ns("redundant_arm", &nm, &["--model", s(&model)]);
    plot_ok(&nm, &t.join("p_model"), &[]);

    // The example archives.
    for a in ["redundant_arm", "redundant_arm_no_walls", "ball_in_cup"] {
        plot_ok(
            &root().join("archives").join(a),
            &t.join(format!("p_archive_{a}")),
            &[],
        );
    }

    // Compared with NS on the real arm and on the model.
    let ns_arm = t.join("ns_redundant_arm");
    plot_ok(&run, &t.join("p_cmp"), &["--compare", s(&ns_arm), s(&nm)]);

    // Bad input: one line, exit 2, nothing written.
    let empty = t.join("empty");
    std::fs::create_dir(&empty).unwrap();
    std::fs::write(empty.join("notes.txt"), "hello").unwrap();
    let out = t.join("never");
    rejected(&mbns(&["plot", s(&empty), "--out", s(&out)]), "not a run folder");
    rejected(
        &mbns(&["plot", s(&t.join("missing")), "--out", s(&out)]),
        "no such folder",
    );
    rejected(
        &mbns(&["plot", s(&run), "--out", s(&out), "--compare", s(&t.join("nope"))]),
        "nope",
    );
    rejected(
        &mbns(&[
            "plot",
            s(&run),
            "--out",
            s(&out),
            "--compare",
            s(&t.join("ns_ball_in_cup")),
        ]),
        "ball_in_cup",
    );
    assert!(!out.exists());
    // Without --out: no plots folder appears in the compared-against run either.
    let fresh = t.join("ns_ball_in_cup");
    rejected(
        &mbns(&["plot", s(&fresh), "--compare", s(&ns_arm)]),
        "redundant_arm",
    );
    assert!(!fresh.join("plots").exists());
}
