//! Cells of the study's grid (`experiments/paper.toml`), run alone, against the committed f32
//! results (`experiments/results/paper/results.csv`): the committed tables are the code's.
//!
//! A cell's seed comes from its coordinates, so restricting the grid's lists with `--set` keeps
//! it the grid's own cell. The f32 kernels give the same bits on every CPU (faer's AVX2 and
//! AVX-512 paths sum in the same order), so these pass on any x86-64 machine: the committed
//! results came from an AVX-512 Xeon, and an AVX2-only EPYC reproduces them.

use std::collections::BTreeMap;
use std::path::Path;

mod common;
use common::{mbns, ok, s};

/// Rows of a `results.csv` by `(cell, horizon)`, without the `index` column (a cell's index
/// depends on which cells the grid holds).
fn rows(csv: &str) -> BTreeMap<(String, String), String> {
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (cell, horizon) = (col("cell"), col("horizon"));
    assert_eq!(header[0], "index");
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let key = (f[cell].to_string(), f[horizon].to_string());
            (key, f[1..].join(","))
        })
        .collect()
}

/// Runs the one cell `env`-`init`-e`episodes`-r0 of the study's grid and compares its rows.
fn cell_matches_the_committed_results(env: &str, init: &str, episodes: usize) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("sweep");
    let (envs, inits, eps) = (
        format!("sweep.envs=[\"{env}\"]"),
        format!("sweep.inits=[\"{init}\"]"),
        format!("sweep.episodes=[{episodes}]"),
    );
    let paper = root.join("experiments/paper.toml");
    ok(&mbns(&[
        "sweep",
        s(&paper),
        "--out",
        s(&out),
        "--quiet",
        "--set",
        &envs,
        "--set",
        &inits,
        "--set",
        &eps,
        "--set",
        "sweep.repetitions=1",
    ]));
    ok(&mbns(&["report", s(&out), "--quiet", "--no-plots"]));
    let got = rows(&std::fs::read_to_string(out.join("results.csv")).unwrap());
    let want = rows(&std::fs::read_to_string(root.join("experiments/results/paper/results.csv")).unwrap());
    let id = format!("{env}-{init}-e{episodes}-r0");
    assert_eq!(got.len(), 3, "one cell, three horizons: {got:?}");
    for (key, row) in &got {
        assert_eq!(key.0, id);
        let committed = want
            .get(key)
            .unwrap_or_else(|| panic!("{key:?} is not in the committed results"));
        assert_eq!(
            row, committed,
            "{key:?}: this build's row, then the committed one"
        );
    }
}

/// The cheapest cell of the grid (235 transitions, 33 epochs): about 15 s on 2 cores.
#[test]
fn an_arm_cell_reproduces_the_committed_results() {
    cell_matches_the_committed_results("redundant_arm", "random-policies", 5);
}

/// A ball-in-cup cell (1 500 transitions, 48 epochs; environment revision 2): about 25 s on 2
/// cores.
#[test]
fn a_ball_in_cup_cell_reproduces_the_committed_results() {
    cell_matches_the_committed_results("ball_in_cup", "random-policies", 5);
}
