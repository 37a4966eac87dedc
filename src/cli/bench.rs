//! `mbns bench`: speed measurements, one JSON object per line with `--json`
//! (`{"name": ..., "value": ..., "unit": ...}`), medians over repeats.

use std::time::Instant;

use anyhow::Result;
use rand::RngExt;

use crate::{env, policy, rng};

#[derive(clap::Args, Debug)]
pub struct BenchArgs {
    /// What to measure.
    #[arg(value_enum)]
    what: What,
    /// One JSON object per line instead of a table.
    #[arg(long)]
    json: bool,
    /// Repeats; the median is reported.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u16).range(1..))]
    repeats: u16,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum What {
    /// Real-environment steps per second (closed-loop random controllers, one core).
    Env,
    /// One gradient step of the default ensemble (batch 512 per member), both environments.
    Train,
    /// 200 controllers rolled out closed loop on the default ensemble's mean, 100 steps.
    Rollout,
    /// Novelty Search on the real arm, 100 generations × 200 offspring.
    Ns,
}

struct Line {
    name: String,
    value: f64,
    unit: &'static str,
}

fn emit(lines: &[Line], json: bool) {
    for l in lines {
        if json {
            println!(
                "{}",
                serde_json::json!({"name": l.name, "value": l.value, "unit": l.unit})
            );
        } else {
            println!("{:<48} {:>14.1} {}", l.name, l.value, l.unit);
        }
    }
}

/// Median of a sample (sorted copy; NaN-free input).
pub fn median(xs: &[f64]) -> f64 {
    let mut v = xs.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

pub fn run(a: BenchArgs) -> Result<()> {
    let repeats = usize::from(a.repeats);
    let lines = match a.what {
        What::Env => bench_env(repeats)?,
        What::Train => bench_train()?,
        What::Rollout => bench_rollout()?,
        What::Ns => bench_ns(repeats)?,
    };
    emit(&lines, a.json);
    Ok(())
}

/// Env steps per second on one core: random controllers (parameters uniform in [-5, 5]) run closed
/// loop one after another on the calling thread, controller evaluation included.
fn bench_env(repeats: usize) -> Result<Vec<Line>> {
    let mut out = vec![];
    for name in ["ball_in_cup", "redundant_arm"] {
        let e = env::make(name)?;
        let ctrl = policy::Controller::new(e.obs_dim(), e.act_dim());
        let p = ctrl.n_params();
        let n_ctrl = 64;
        let mut r = rng::rng(0);
        let params: Vec<f64> = (0..n_ctrl * p).map(|_| r.random_range(-5.0..5.0)).collect();
        let (h, o, ad) = (e.horizon(), e.obs_dim(), e.act_dim());
        let mut states = vec![0.0; (h + 1) * o];
        let mut actions = vec![0.0; h * ad];
        let mut rates = vec![];
        for _ in 0..repeats {
            let t0 = Instant::now();
            let mut steps = 0usize;
            let mut i = 0;
            while steps < 200_000 || t0.elapsed().as_secs_f64() < 0.3 {
                let pr = &params[(i % n_ctrl) * p..(i % n_ctrl + 1) * p];
                steps += policy::rollout::run_episode(
                    e.as_ref(),
                    |_, obs, act| ctrl.act(pr, obs, act),
                    &mut states,
                    &mut actions,
                );
                i += 1;
            }
            rates.push(steps as f64 / t0.elapsed().as_secs_f64());
        }
        out.push(Line {
            name: format!("{name}.env_steps_per_s"),
            value: median(&rates),
            unit: "steps/s",
        });
    }
    Ok(out)
}

fn dims(name: &str) -> Result<(usize, usize)> {
    let e = env::make(name)?;
    Ok((e.obs_dim(), e.act_dim()))
}

/// Median training-step time and GFLOP/s of the default ensemble for each environment's dims.
fn bench_train() -> Result<Vec<Line>> {
    let mut out = vec![];
    for name in ["redundant_arm", "ball_in_cup"] {
        let (o, a) = dims(name)?;
        let b = crate::model::bench::train_step(o, a, &crate::model::TrainConfig::default(), 40);
        out.push(Line {
            name: format!("{name}.train_step_ms"),
            value: b.median_ms,
            unit: "ms",
        });
        out.push(Line {
            name: format!("{name}.train_gflops"),
            value: b.gflops,
            unit: "GFLOP/s",
        });
        if let Some(g) = b.gflops_cpu {
            out.push(Line {
                name: format!("{name}.train_gflops_per_cpu"),
                value: g,
                unit: "GFLOP/s",
            });
        }
    }
    Ok(out)
}

/// Closed-loop policy-steps per second on the default ensemble's mean.
fn bench_rollout() -> Result<Vec<Line>> {
    let mut out = vec![];
    for name in ["redundant_arm", "ball_in_cup"] {
        let (o, a) = dims(name)?;
        let b = crate::model::bench::rollout_bench(o, a, &crate::model::TrainConfig::default(), 200, 100, 10);
        out.push(Line {
            name: format!("{name}.model_rollout_policy_steps_per_s"),
            value: b.policy_steps_per_s,
            unit: "policy-steps/s",
        });
        out.push(Line {
            name: format!("{name}.model_rollout_gflops"),
            value: b.model_gflops,
            unit: "GFLOP/s",
        });
    }
    Ok(out)
}

/// Wall-clock seconds of NS on the real arm (100 generations × 200 offspring) and its split.
fn bench_ns(repeats: usize) -> Result<Vec<Line>> {
    let e = env::make("redundant_arm")?;
    let mut secs = vec![];
    let mut eval = vec![];
    let mut nov = vec![];
    for r in 0..repeats.min(3) {
        let (s, recs) = crate::ns::bench_ns_real(e.as_ref(), 100, 200, r as u64)?;
        secs.push(s);
        eval.push(recs.iter().map(|g| g.eval_seconds).sum::<f64>());
        nov.push(recs.iter().map(|g| g.novelty_seconds).sum::<f64>());
    }
    Ok(vec![
        Line {
            name: "redundant_arm.ns_100x200_s".into(),
            value: median(&secs),
            unit: "s",
        },
        Line {
            name: "redundant_arm.ns_100x200_eval_s".into(),
            value: median(&eval),
            unit: "s",
        },
        Line {
            name: "redundant_arm.ns_100x200_novelty_s".into(),
            value: median(&nov),
            unit: "s",
        },
    ])
}
