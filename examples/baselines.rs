//! Real-system baselines for the efficiency ratio: coverage against real evaluations of Novelty
//! Search run on the real environment (several population sizes) and of random policies.
//!
//! ```text
//! cargo run --release --example baselines -- ENV CELLS EVALS SEEDS OUT.json [METHOD...]
//! ```
//! `SEEDS` is a comma list (`0,1,2,3,4`); a method is `random-policies` or
//! `ns:MU:LAMBDA[:K[:ADD]]` (`ADD`: `random` (the study's, 6 per generation) or `novel`).
//! Writes one JSON line per (method, seed) with its [`CoverageCurve`] and prints the coverage at
//! 50, 100, 200, 500, 1,000, 2,000, 5,000 and 10,000 evaluations.

use mbns::eval::coverage::CoverageCurve;
use mbns::init::make as make_init;
use mbns::ns::{AddStrategy, EnvEvaluator, NsConfig, run};
use std::io::Write;

fn method_bds(env: &dyn mbns::env::Env, method: &str, evals: usize, seed: u64) -> anyhow::Result<Vec<f64>> {
    if method == "random-policies" {
        let init = make_init("random-policies")?;
        return Ok(init.gather(env, evals, seed)?.bd);
    }
    let parts: Vec<&str> = method.split(':').collect();
    anyhow::ensure!(parts.len() >= 3 && parts[0] == "ns", "bad method '{method}'");
    let mu: usize = parts[1].parse()?;
    let lambda: usize = parts[2].parse()?;
    let mut cfg = NsConfig {
        mu,
        lambda,
        generations: (evals.saturating_sub(mu)).div_ceil(lambda),
        ..NsConfig::default()
    };
    if let Some(k) = parts.get(3) {
        cfg.k = k.parse()?;
    }
    if let Some(a) = parts.get(4) {
        let lambda_add = 6.min(lambda);
        cfg.archive = match *a {
            "random" => AddStrategy::Random { lambda_add },
            "novel" => AddStrategy::Novel { lambda_add },
            _ => anyhow::bail!("bad add strategy '{a}'"),
        };
    } else if lambda < 6 {
        cfg.archive = AddStrategy::Random { lambda_add: lambda };
    }
    let mut ev = EnvEvaluator::new(env);
    let res = run(env, &mut ev, &cfg, seed, &mut |_| {})?;
    Ok(res.evaluated_bd)
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(a.len() >= 6, "usage: ENV CELLS EVALS SEEDS OUT.json METHOD...");
    let env = mbns::env::make(&a[0])?;
    let cells: usize = a[1].parse()?;
    let evals: usize = a[2].parse()?;
    let seeds: Vec<u64> = a[3].split(',').map(|s| s.parse()).collect::<Result<_, _>>()?;
    let mut out = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&a[4])?;
    let marks = [50, 100, 200, 500, 1000, 2000, 5000, 10_000];
    println!(
        "method,seed,{}",
        marks.iter().map(|m| m.to_string()).collect::<Vec<_>>().join(",")
    );
    for method in &a[5..] {
        for &seed in &seeds {
            let t = std::time::Instant::now();
            let bds = method_bds(env.as_ref(), method, evals, seed)?;
            let curve = CoverageCurve::new(&bds, env.bd_bounds(), cells);
            let line = serde_json::json!({
                "env": env.name(), "cells": cells, "method": method, "seed": seed, "curve": curve,
            });
            writeln!(out, "{line}")?;
            println!(
                "{method},{seed},{}  ({:.1}s)",
                marks
                    .iter()
                    .map(|&m| format!("{:.2}", curve.at(m)))
                    .collect::<Vec<_>>()
                    .join(","),
                t.elapsed().as_secs_f64()
            );
        }
    }
    Ok(())
}
