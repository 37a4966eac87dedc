//! `mbns bench`: speed measurements, one JSON object per line with `--json`
//! (`{"name": ..., "value": ..., "unit": ...}`), medians over repeats.

use std::time::Instant;

use anyhow::Result;
use rand::RngExt;

use crate::model::Precision;
use crate::ns::{EnvEvaluator, GenerationRecord, NsConfig};
use crate::{env, policy, rng};

mod harness;
mod peak;

use peak::{PeakPath, measure};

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
    /// Number format of the model's matmuls (train, rollout): f32 or bf16.
    #[arg(long, default_value = "f32")]
    precision: Precision,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum What {
    /// Real-environment steps per second, one core: closed loop (random controllers) and open
    /// loop (fixed action sequences, no controller).
    Env,
    /// One gradient step of the default ensemble (batch 512 per member), both environments.
    Train,
    /// 200 controllers rolled out closed loop on the default ensemble's mean, 100 steps.
    Rollout,
    /// Novelty Search on the real arm, 100 generations × 200 offspring.
    Ns,
    /// The CPU's multiply-add limit per instruction path (f32 AVX2/AVX-512, bf16 AVX512-BF16 and
    /// AMX where present), on 1 thread and on every thread of the pool.
    Peak,
}

struct Line {
    name: String,
    value: f64,
    unit: &'static str,
    /// A named choice instead of a number (the kernel path), printed in `value`'s place.
    text: Option<String>,
}

impl Line {
    fn num(name: String, value: f64, unit: &'static str) -> Self {
        Self {
            name,
            value,
            unit,
            text: None,
        }
    }
}

fn emit(lines: &[Line], json: bool) {
    for l in lines {
        match (&l.text, json) {
            (Some(t), true) => println!(
                "{}",
                serde_json::json!({"name": l.name, "value": t, "unit": l.unit})
            ),
            (Some(t), false) => println!("{:<48} {:>14} {}", l.name, t, l.unit),
            (None, true) => println!(
                "{}",
                serde_json::json!({"name": l.name, "value": l.value, "unit": l.unit})
            ),
            (None, false) => {
                let prec = if l.unit == "fraction" { 3 } else { 1 };
                println!("{:<48} {:>14.prec$} {}", l.name, l.value, l.unit)
            }
        }
    }
}

/// The peak path that bounds `precision`'s kernels on this CPU, and its GFLOP/s on all pool
/// threads per wall and per CPU second (measured now, so that the fraction compares like with
/// like on a shared machine; the fastest of short repeats).
fn kernel_peak(precision: Precision) -> Option<(PeakPath, f64, Option<f64>)> {
    let order: &[PeakPath] = match precision {
        Precision::F32 => &[PeakPath::F32Avx512, PeakPath::F32Avx2],
        // The portable bf16 loops compute in f32.
        Precision::Bf16 => &[PeakPath::Bf16Amx, PeakPath::F32Avx512, PeakPath::F32Avx2],
    };
    let path = order.iter().copied().find(|p| p.available())?;
    // Short repeats, the fastest kept: the denominator must not catch a slow moment.
    measure(path, rayon::current_num_threads(), 0.03, 9).map(|p| (path, p.gflops_best, p.gflops_per_cpu_best))
}

/// The kernel path line and the peak it is measured against.
fn kernel_lines(precision: Precision) -> (Vec<Line>, Option<f64>, Option<f64>) {
    let mut out = vec![Line {
        name: "kernel".into(),
        value: 0.0,
        unit: "path",
        text: Some(precision.kernel_name()),
    }];
    let peak = kernel_peak(precision);
    let t = rayon::current_num_threads();
    if let Some((path, g, gc)) = peak {
        out.push(Line::num(
            format!("peak.{}.{t}t_gflops_best", path.name()),
            g,
            "GFLOP/s",
        ));
        if let Some(gc) = gc {
            out.push(Line::num(
                format!("peak.{}.{t}t_gflops_per_cpu_best", path.name()),
                gc,
                "GFLOP/s",
            ));
        }
    }
    (out, peak.map(|p| p.1), peak.and_then(|p| p.2))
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
        What::Train => bench_train(a.precision)?,
        What::Rollout => bench_rollout(a.precision)?,
        What::Ns => bench_ns(repeats)?,
        What::Peak => bench_peak(repeats),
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
        let rate = steps_per_s(repeats, |i| {
            let pr = &params[(i % n_ctrl) * p..(i % n_ctrl + 1) * p];
            policy::rollout::run_episode(
                e.as_ref(),
                |_, obs, act| ctrl.act(pr, obs, act),
                &mut states,
                &mut actions,
            )
        });
        out.push(Line::num(format!("{name}.env_steps_per_s"), rate, "steps/s"));
    }
    for name in ["ball_in_cup", "redundant_arm"] {
        out.push(Line::num(
            format!("{name}.env_steps_per_s_open_loop"),
            bench_open_loop(name, repeats)?,
            "steps/s",
        ));
    }
    Ok(out)
}

/// An environment stepped open loop, as the MuJoCo peer (`../shared/peers/mujoco_bic_bench.py`)
/// steps ball in cup: 64 episodes of fixed action sequences, uniform in [-1, 1] per joint and held
/// for 5 env steps, from the reset state; no controller (for the arm: the physics' own limit,
/// apart from the controller's sigmoids and tanh). The median of `repeats` env-steps-per-second
/// figures, one core.
fn bench_open_loop(name: &str, repeats: usize) -> Result<f64> {
    let e = env::make(name)?;
    let (h, o, ad) = (e.horizon(), e.obs_dim(), e.act_dim());
    let n_seq = 64;
    let mut r = rng::rng(0);
    let mut seqs = vec![0.0; n_seq * h * ad];
    for t0 in (0..n_seq * h).step_by(5) {
        let a: Vec<f64> = (0..ad).map(|_| r.random_range(-1.0..1.0)).collect();
        for t in t0..(t0 + 5).min(n_seq * h) {
            seqs[t * ad..(t + 1) * ad].copy_from_slice(&a);
        }
    }
    let mut states = vec![0.0; (h + 1) * o];
    let mut actions = vec![0.0; h * ad];
    Ok(steps_per_s(repeats, |i| {
        let seq = &seqs[(i % n_seq) * h * ad..(i % n_seq + 1) * h * ad];
        policy::rollout::run_episode(
            e.as_ref(),
            |t, _, act| act.copy_from_slice(&seq[t * ad..(t + 1) * ad]),
            &mut states,
            &mut actions,
        )
    }))
}

/// Median over `repeats` of env steps per second, each repeat running `episode(i)` (which
/// returns the steps taken) for i = 0, 1, … until at least 200,000 steps and 0.3 s.
fn steps_per_s(repeats: usize, mut episode: impl FnMut(usize) -> usize) -> f64 {
    let mut rates = vec![];
    for _ in 0..repeats {
        let t0 = Instant::now();
        let (mut steps, mut i) = (0usize, 0);
        while steps < 200_000 || t0.elapsed().as_secs_f64() < 0.3 {
            steps += episode(i);
            i += 1;
        }
        rates.push(steps as f64 / t0.elapsed().as_secs_f64());
    }
    median(&rates)
}

fn dims(name: &str) -> Result<(usize, usize)> {
    let e = env::make(name)?;
    Ok((e.obs_dim(), e.act_dim()))
}

/// Median training-step time and GFLOP/s of the default ensemble for each environment's dims.
fn bench_train(precision: Precision) -> Result<Vec<Line>> {
    let (mut out, peak, peak_cpu) = kernel_lines(precision);
    let cfg = crate::model::TrainConfig {
        precision,
        ..Default::default()
    };
    for name in ["redundant_arm", "ball_in_cup"] {
        let (o, a) = dims(name)?;
        let b = harness::train_step(o, a, &cfg, 40);
        out.push(Line::num(format!("{name}.train_step_ms"), b.median_ms, "ms"));
        out.push(Line::num(format!("{name}.train_gflops"), b.gflops, "GFLOP/s"));
        if let Some(pk) = peak {
            out.push(Line::num(
                format!("{name}.train_peak_fraction"),
                b.gflops / pk,
                "fraction",
            ));
        }
        if let Some(g) = b.gflops_cpu {
            out.push(Line::num(format!("{name}.train_gflops_per_cpu"), g, "GFLOP/s"));
            if let Some(pk) = peak_cpu {
                out.push(Line::num(
                    format!("{name}.train_per_cpu_peak_fraction"),
                    g / pk,
                    "fraction",
                ));
            }
        }
    }
    Ok(out)
}

/// Closed-loop policy-steps per second on the default ensemble's mean.
fn bench_rollout(precision: Precision) -> Result<Vec<Line>> {
    let (mut out, peak, peak_cpu) = kernel_lines(precision);
    let cfg = crate::model::TrainConfig {
        precision,
        ..Default::default()
    };
    for name in ["redundant_arm", "ball_in_cup"] {
        let (o, a) = dims(name)?;
        let b = harness::rollout_bench(o, a, &cfg, 200, 100, 10);
        out.push(Line::num(
            format!("{name}.model_rollout_policy_steps_per_s"),
            b.policy_steps_per_s,
            "policy-steps/s",
        ));
        out.push(Line::num(
            format!("{name}.model_rollout_gflops"),
            b.model_gflops,
            "GFLOP/s",
        ));
        if let Some(pk) = peak {
            out.push(Line::num(
                format!("{name}.model_rollout_peak_fraction"),
                b.model_gflops / pk,
                "fraction",
            ));
        }
        if let Some(c) = b.cpu_s {
            let g = b.model_gflops * b.median_s / (c / b.threads as f64);
            out.push(Line::num(
                format!("{name}.model_rollout_gflops_per_cpu"),
                g,
                "GFLOP/s",
            ));
            if let Some(pk) = peak_cpu {
                out.push(Line::num(
                    format!("{name}.model_rollout_per_cpu_peak_fraction"),
                    g / pk,
                    "fraction",
                ));
            }
        }
    }
    Ok(out)
}

/// Novelty Search on the real `env` with `generations` generations of `lambda` offspring (every
/// other parameter at its default): wall-clock seconds and the per-generation records.
fn ns_real(
    env: &dyn env::Env,
    generations: usize,
    lambda: usize,
    seed: u64,
) -> crate::Result<(f64, Vec<GenerationRecord>)> {
    let cfg = NsConfig {
        generations,
        lambda,
        ..NsConfig::default()
    };
    let mut ev = EnvEvaluator::new(env);
    let t = Instant::now();
    let res = crate::ns::run(env, &mut ev, &cfg, seed, &mut |_| {})?;
    Ok((t.elapsed().as_secs_f64(), res.records))
}

/// Wall-clock seconds of NS on the real arm (100 generations × 200 offspring) and its split.
fn bench_ns(repeats: usize) -> Result<Vec<Line>> {
    let e = env::make("redundant_arm")?;
    let mut secs = vec![];
    let mut eval = vec![];
    let mut nov = vec![];
    for r in 0..repeats.min(3) {
        let (s, recs) = ns_real(e.as_ref(), 100, 200, r as u64)?;
        secs.push(s);
        eval.push(recs.iter().map(|g| g.eval_seconds).sum::<f64>());
        nov.push(recs.iter().map(|g| g.novelty_seconds).sum::<f64>());
    }
    Ok(vec![
        Line::num("redundant_arm.ns_100x200_s".into(), median(&secs), "s"),
        Line::num("redundant_arm.ns_100x200_eval_s".into(), median(&eval), "s"),
        Line::num("redundant_arm.ns_100x200_novelty_s".into(), median(&nov), "s"),
    ])
}

/// Peak GFLOP/s of every instruction path the CPU has, on 1 thread and on all pool threads.
fn bench_peak(repeats: usize) -> Vec<Line> {
    let all = rayon::current_num_threads();
    let mut threads = vec![1];
    if all > 1 {
        threads.push(all);
    }
    let mut out = vec![];
    for path in PeakPath::ALL {
        for &t in &threads {
            if let Some(p) = measure(path, t, 0.1, repeats) {
                out.push(Line::num(
                    format!("peak.{}.{}t_gflops", p.path, t),
                    p.gflops,
                    "GFLOP/s",
                ));
                if let Some(g) = p.gflops_per_cpu {
                    out.push(Line::num(
                        format!("peak.{}.{t}t_gflops_per_cpu", p.path),
                        g,
                        "GFLOP/s",
                    ));
                }
                out.push(Line::num(
                    format!("peak.{}.{t}t_gflops_best", p.path),
                    p.gflops_best,
                    "GFLOP/s",
                ));
            }
        }
    }
    out
}
