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
    #[arg(long, default_value_t = 5)]
    repeats: usize,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum What {
    /// Real-environment steps per second (closed-loop random controllers, one core).
    Env,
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
    let repeats = a.repeats.max(1);
    let lines = match a.what {
        What::Env => bench_env(repeats)?,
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
