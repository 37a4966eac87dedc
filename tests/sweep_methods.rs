//! `[sweep] methods` end to end: a tiny full-loop sweep with MB-NS and two baselines through
//! `mbns sweep` and `mbns report`; the efficiency tables are checked against each cell's own
//! `evaluated.npz`, recomputed here independently of the report's code.

use std::collections::BTreeMap;
use std::path::Path;

mod common;
use common::{mbns, ok, s};

use mbns::data::npz::Npz;

const SWEEP: &str = r#"
seed = 3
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
iterations = 2
transfer = "most-novel"
n_transfer = 4
[sweep]
envs = ["redundant_arm"]
inits = ["random-policies"]
episodes = [3]
repetitions = 3
full_loop = true
methods = [
  "model",
  { name = "random-policies", method = "random-policies", set = { "loop.real_budget" = 120, "loop.iterations" = 1000 } },
  { name = "real-ns-4-8", method = "real-ns", set = { "ns.mu" = 4, "ns.lambda" = 8, "loop.real_budget" = 60, "loop.iterations" = 1000 } },
]
[sweep.test]
n = 5
generations = 2
"#;

/// Descriptors of every real evaluation of a run, in order.
fn evaluated_bd(run: &Path) -> Vec<[f64; 2]> {
    let (shape, bd) = Npz::read(run.join("evaluated.npz"))
        .unwrap()
        .floats("bd")
        .unwrap();
    assert_eq!(shape[1], 2);
    bd.chunks_exact(2).map(|r| [r[0], r[1]]).collect()
}

/// Distinct cells of the 10 × 10 grid of `[0, 1]²` filled by each prefix: `count[n]` after `n`.
fn filled(bd: &[[f64; 2]]) -> Vec<usize> {
    let mut seen = std::collections::BTreeSet::new();
    let mut out = vec![0];
    for b in bd {
        if b.iter().all(|x| (0.0..=1.0).contains(x)) {
            let cell = |x: f64| ((x * 10.0) as usize).min(9);
            seen.insert((cell(b[0]), cell(b[1])));
        }
        out.push(seen.len());
    }
    out
}

/// numpy's default percentile of a sorted sample.
fn percentile(v: &[f64], p: f64) -> f64 {
    let h = p * (v.len() - 1) as f64;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

fn rows(csv: &str) -> Vec<BTreeMap<String, String>> {
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            head.iter()
                .zip(l.split(','))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
        .collect()
}

fn decodes(p: &Path) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
    let mut r = dec.read_info().unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert!(
        info.width >= 800 && info.height >= 500,
        "{}x{}",
        info.width,
        info.height
    );
    let colours: std::collections::BTreeSet<&[u8]> = buf[..info.buffer_size()]
        .chunks_exact(info.color_type.samples())
        .collect();
    assert!(colours.len() > 8, "{} colours", colours.len());
}

#[test]
fn methods_sweep_reports_coverage_and_ratios_of_its_cells() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cfg = t.join("m.toml");
    std::fs::write(&cfg, SWEEP).unwrap();
    let out = t.join("out");
    ok(&mbns(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]));
    ok(&mbns(&["report", s(&out), "--quiet"]));

    // The real evaluations of every cell, from its run folder.
    let cells = |method: &str| -> Vec<(String, Vec<usize>)> {
        (0..3)
            .map(|r| {
                let id = match method {
                    "model" => format!("redundant_arm-random-policies-e3-r{r}"),
                    m => format!("redundant_arm-{m}-r{r}"),
                };
                let run = out.join("cells").join(&id).join("run");
                let f = filled(&evaluated_bd(&run));
                // The engine's own real_coverage after the last iteration agrees.
                let metrics = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
                let last: serde_json::Value = serde_json::from_str(metrics.lines().last().unwrap()).unwrap();
                let rc = last["real_coverage"].as_f64().unwrap();
                assert!((rc - *f.last().unwrap() as f64 / 100.0).abs() < 1e-12, "{id}");
                (id, f)
            })
            .collect()
    };
    let model = cells("model");
    let random = cells("random-policies");
    let real_ns = cells("real-ns-4-8");
    for (_, f) in &random {
        assert_eq!(f.len() - 1, 120, "random policies stop at their budget");
    }
    for (_, f) in &real_ns {
        assert_eq!(f.len() - 1, 60);
    }

    // efficiency.csv against the cells.
    let eff = rows(&std::fs::read_to_string(out.join("efficiency.csv")).unwrap());
    assert_eq!(eff.len(), 3 * 5, "3 groups × 5 budgets");
    for row in &eff {
        let budget: usize = row["real_evaluations"].parse().unwrap();
        let group = match row["method"].as_str() {
            "model" => &model,
            "random-policies" => &random,
            "real-ns-4-8" => &real_ns,
            m => panic!("method {m}"),
        };
        let mut vals: Vec<f64> = group
            .iter()
            .filter(|(_, f)| f.len() > budget)
            .map(|(_, f)| f[budget] as f64 / 100.0)
            .collect();
        vals.sort_by(f64::total_cmp);
        assert_eq!(row["n"], vals.len().to_string(), "{row:?}");
        assert_eq!(row["short"], (3 - vals.len()).to_string(), "{row:?}");
        if vals.is_empty() {
            assert_eq!(row["median"], "", "no value below a cell's length: {row:?}");
        } else {
            for (k, p) in [("q1", 0.25), ("median", 0.5), ("q3", 0.75)] {
                let got: f64 = row[k].parse().unwrap();
                assert!(
                    (got - percentile(&vals, p)).abs() < 1e-12,
                    "{k}: {row:?} vs {vals:?}"
                );
            }
        }
    }
    // The baselines were measured at 50 (and random policies at 100); MB-NS spent fewer.
    assert!(
        eff.iter()
            .any(|r| r["method"] == "random-policies" && r["real_evaluations"] == "100" && r["n"] == "3")
    );

    // ratios.csv: each MB-NS cell against the baselines of its repetition.
    let ratios = rows(&std::fs::read_to_string(out.join("ratios.csv")).unwrap());
    assert_eq!(ratios.len(), 3);
    for (r, row) in ratios.iter().enumerate() {
        let (id, f) = &model[r];
        assert_eq!(&row["cell"], id);
        assert_eq!(row["repetition"], r.to_string());
        let b = f.len() - 1;
        let c = *f.last().unwrap();
        assert_eq!(row["real_evaluations"], b.to_string());
        assert_eq!(row["final_cells"], c.to_string());
        let reach = |g: &Vec<usize>| g.iter().position(|&x| x >= c).unwrap_or(g.len());
        let (n_rand, n_ns) = (reach(&random[r].1), reach(&real_ns[r].1));
        let n = n_rand.min(n_ns);
        assert_eq!(row["baseline_evaluations"], n.to_string(), "{row:?}");
        let never = n_rand == random[r].1.len() && n_ns == real_ns[r].1.len();
        assert_eq!(row["lower_bound"], never.to_string());
        let ratio: f64 = row["ratio"].parse().unwrap();
        assert!((ratio - n as f64 / b as f64).abs() < 1e-12, "{row:?}");
        assert_eq!(
            row["baselines"],
            format!("{};{}", random[r].0, real_ns[r].0),
            "paired with repetition {r}"
        );
        let best = if n_rand <= n_ns {
            &random[r].0
        } else {
            &real_ns[r].0
        };
        assert_eq!(&row["baseline"], best);
    }

    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("# Efficiency: real coverage against real evaluations"),
        "{md}"
    );
    assert!(md.contains("| real-ns-4-8 | — | — |"), "{md}");
    assert!(md.contains("(3 short)"), "{md}");
    assert!(md.contains("Efficiency ratio `N_s / B_s`"), "{md}");
    decodes(&out.join("plots/redundant_arm_coverage_vs_real.png"));

    // results.csv: prediction errors of the model cells only, with the method column.
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert!(
        csv.starts_with("index,cell,method,env,init,episodes,repetition,seed,"),
        "{csv}"
    );
    assert_eq!(csv.lines().count(), 1 + 3 * 3);
    assert!(!csv.contains("real-ns"), "{csv}");

    // Two shards into one folder give the same tables.
    let sh = t.join("sharded");
    for i in 0..2 {
        ok(&mbns(&[
            "sweep",
            s(&cfg),
            "--out",
            s(&sh),
            "--quiet",
            "--shard",
            &format!("{i}/2"),
        ]));
    }
    ok(&mbns(&["report", s(&sh), "--quiet", "--no-plots"]));
    for f in ["results.csv", "efficiency.csv", "ratios.csv"] {
        assert_eq!(
            std::fs::read(sh.join(f)).unwrap(),
            std::fs::read(out.join(f)).unwrap(),
            "{f}"
        );
    }
}

/// The default `methods` keeps a sweep as it was: `methods = ["model"]` written out gives the same
/// `sweep.json` and `results.csv` bytes as leaving it out, and adding a baseline entry after it
/// keeps every model cell's row (index, id, seed, values) with only the `method` column added.
#[test]
fn default_methods_keep_the_sweep_byte_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let small =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/sweep_small.toml"))
            .unwrap();
    let run = |name: &str, text: &str| {
        let cfg = t.join(format!("{name}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let out = t.join(name);
        ok(&mbns(&["sweep", s(&cfg), "--out", s(&out), "--quiet"]));
        ok(&mbns(&["report", s(&out), "--quiet", "--no-plots"]));
        out
    };
    let plain = run("plain", &small);
    let explicit = run(
        "explicit",
        &small.replace("repetitions = 2\n", "repetitions = 2\nmethods = [\"model\"]\n"),
    );
    for f in ["sweep.json", "results.csv", "report.md"] {
        assert_eq!(
            std::fs::read(plain.join(f)).unwrap(),
            std::fs::read(explicit.join(f)).unwrap(),
            "{f}"
        );
    }
    let with = run(
        "with",
        &small.replace(
            "repetitions = 2\n",
            "repetitions = 2\nmethods = [\"model\", { name = \"rp\", method = \"random-policies\", set = { \"loop.real_budget\" = 30, \"loop.iterations\" = 100 } }]\n",
        ),
    );
    let a = std::fs::read_to_string(plain.join("results.csv")).unwrap();
    let b = std::fs::read_to_string(with.join("results.csv")).unwrap();
    let dropped: Vec<String> = b
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(2);
            f.join(",")
        })
        .collect();
    assert_eq!(dropped, a.lines().collect::<Vec<_>>());
    assert!(b.lines().skip(1).all(|l| l.split(',').nth(2) == Some("model")));
    assert!(
        with.join("cells/redundant_arm_no_walls-rp-r1/run/evaluated.npz")
            .exists()
    );
    assert!(with.join("efficiency.csv").exists() && !with.join("ratios.csv").exists());
}

/// Adding repetitions (or a value to a list) shifts the indices of later cells; they keep their
/// results all the same (matched by id, seed and identity), and the report of the grown grid
/// equals that of a fresh run.
#[test]
fn growing_the_grid_keeps_finished_cells() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let cfg = Path::new(env!("CARGO_MANIFEST_DIR")).join("experiments/sweep_small.toml");
    let grown = t.join("grown");
    ok(&mbns(&[
        "sweep",
        s(&cfg),
        "--out",
        s(&grown),
        "--quiet",
        "--set",
        "sweep.repetitions=1",
    ]));
    let stamp = |id: &str| {
        std::fs::metadata(grown.join("cells").join(id).join("result.json"))
            .unwrap()
            .modified()
            .unwrap()
    };
    let ids: Vec<String> = std::fs::read_dir(grown.join("cells"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(ids.len(), 12);
    let before: Vec<_> = ids.iter().map(|i| stamp(i)).collect();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let o = mbns(&["sweep", s(&cfg), "--out", s(&grown)]);
    ok(&o);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("12 ran, 12 already finished"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let after: Vec<_> = ids.iter().map(|i| stamp(i)).collect();
    assert_eq!(before, after, "finished cells kept");
    ok(&mbns(&["report", s(&grown), "--quiet", "--no-plots"]));
    let fresh = t.join("fresh");
    ok(&mbns(&["sweep", s(&cfg), "--out", s(&fresh), "--quiet"]));
    ok(&mbns(&["report", s(&fresh), "--quiet", "--no-plots"]));
    assert_eq!(
        std::fs::read(grown.join("results.csv")).unwrap(),
        std::fs::read(fresh.join("results.csv")).unwrap()
    );
}
