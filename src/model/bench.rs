//! Benchmark entry points for `mbns bench train|rollout`: the default ensemble on synthetic data.
//!
//! FLOP convention: `2·m·n·k` per matmul. A training step is, per member and row, the forward
//! pass (`Σ_l fan_in·fan_out` multiply-adds), the weight gradients (as many) and the input
//! gradients of every layer but the first (skipped: nothing needs it), all times `2 · members ·
//! batch`. Elementwise work (bias, ReLU, loss, Adam) is not counted.

use std::time::Instant;

use rand::RngExt;
use serde::Serialize;

use super::EnsembleModel;
use super::network::{Arch, Ensemble};
use super::normalizer::Normalizer;
use super::propagate::{Propagation, rollout};
use super::train::{Rows, Stepper, TrainConfig, TrainSummary};
use crate::policy::{Controller, PARAM_BOUNDS};
use crate::rng::task_rng;

/// Timing of one training step (forward + backward + Adam of every member).
#[derive(Debug, Clone, Serialize)]
pub struct TrainBench {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub members: usize,
    pub hidden: Vec<usize>,
    pub batch: usize,
    pub threads: usize,
    pub steps: usize,
    pub median_ms: f64,
    pub min_ms: f64,
    pub flops_per_step: f64,
    /// At the median time.
    pub gflops: f64,
}

/// Timing of closed-loop rollouts of controllers on the ensemble mean.
#[derive(Debug, Clone, Serialize)]
pub struct RolloutBench {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub policies: usize,
    pub horizon: usize,
    pub threads: usize,
    pub reps: usize,
    pub median_s: f64,
    /// `policies · horizon / median_s`.
    pub policy_steps_per_s: f64,
    pub model_gflops: f64,
}

/// FLOPs of one training step (see the module docs for the convention).
pub fn train_step_flops(arch: &Arch, batch: usize) -> f64 {
    let dims = arch.layer_dims();
    let fwd: usize = dims.iter().map(|(i, o)| i * o).sum();
    let first = dims[0].0 * dims[0].1;
    2.0 * (arch.members * batch) as f64 * (3 * fwd - first) as f64
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A model of the default architecture with random weights and a unit normaliser.
pub fn random_model(obs_dim: usize, act_dim: usize, cfg: &TrainConfig) -> EnsembleModel {
    let arch = cfg.arch(obs_dim, act_dim);
    let mut rngs: Vec<_> = (0..arch.members as u64).map(|m| task_rng(7, m)).collect();
    let net = Ensemble::init(arch, &mut rngs);
    let d = obs_dim + act_dim;
    EnsembleModel {
        env: "bench".into(),
        obs_dim,
        act_dim,
        net,
        norm: Normalizer {
            in_mean: vec![0.0; d],
            in_std: vec![1.0; d],
            out_mean: vec![0.0; obs_dim],
            out_std: vec![0.01; obs_dim],
        },
        bounds: cfg.bounds(),
        config: cfg.clone(),
        summary: TrainSummary {
            seed: 7,
            n_transitions: 0,
            n_train: 0,
            n_holdout: 0,
            epochs: 0,
            steps: 0,
            best_epoch: 0,
            train_loss: 0.0,
            holdout_loss: 0.0,
            member_holdout_loss: vec![],
        },
    }
}

/// Times `steps` training steps (after 5 warm-up steps) of the `cfg` ensemble on 6000 random
/// rows, on the current rayon pool.
pub fn train_step(obs_dim: usize, act_dim: usize, cfg: &TrainConfig, steps: usize) -> TrainBench {
    let arch = cfg.arch(obs_dim, act_dim);
    let mut rngs: Vec<_> = (0..arch.members as u64).map(|m| task_rng(1, m)).collect();
    let mut net = Ensemble::init(arch.clone(), &mut rngs);
    let mut rng = task_rng(2, 0);
    let n = 6000;
    let rows = Rows {
        x: (0..n * arch.in_dim)
            .map(|_| rng.random_range(-2.0f32..2.0))
            .collect(),
        y: (0..n * obs_dim).map(|_| rng.random_range(-2.0f32..2.0)).collect(),
        n,
    };
    let mut st = Stepper::new(&arch, cfg, 3);
    st.run(&mut net.params, &rows, None, 0, 5);
    let mut times: Vec<f64> = (0..steps.max(1))
        .map(|k| {
            let t = Instant::now();
            st.run(&mut net.params, &rows, None, 5 + k, 1);
            t.elapsed().as_secs_f64()
        })
        .collect();
    let flops = train_step_flops(&arch, cfg.batch_size);
    let med = median(&mut times);
    TrainBench {
        obs_dim,
        act_dim,
        members: arch.members,
        hidden: arch.hidden.clone(),
        batch: cfg.batch_size,
        threads: rayon::current_num_threads(),
        steps: times.len(),
        median_ms: med * 1e3,
        min_ms: times[0] * 1e3,
        flops_per_step: flops,
        gflops: flops / med / 1e9,
    }
}

/// Median milliseconds of one training step of the default ensemble (60 timed steps).
pub fn train_step_ms(obs_dim: usize, act_dim: usize) -> f64 {
    train_step(obs_dim, act_dim, &TrainConfig::default(), 60).median_ms
}

/// Times `reps` closed-loop rollouts (after one warm-up) of `policies` random controllers
/// (parameters uniform in the controller bounds) for `horizon` steps on the `cfg` ensemble's mean.
pub fn rollout_bench(
    obs_dim: usize,
    act_dim: usize,
    cfg: &TrainConfig,
    policies: usize,
    horizon: usize,
    reps: usize,
) -> RolloutBench {
    let model = random_model(obs_dim, act_dim, cfg);
    let ctrl = Controller::new(obs_dim, act_dim);
    let mut rng = task_rng(4, 0);
    let params: Vec<f64> = (0..policies * ctrl.n_params())
        .map(|_| rng.random_range(PARAM_BOUNDS[0]..PARAM_BOUNDS[1]))
        .collect();
    let init = vec![0.0; policies * obs_dim];
    let mut fin = vec![0.0; policies * obs_dim];
    let mut run = || {
        let t = Instant::now();
        rollout(
            &model,
            &ctrl,
            &params,
            &init,
            horizon,
            Propagation::Mean,
            5,
            &mut fin,
            None,
        );
        t.elapsed().as_secs_f64()
    };
    run();
    let mut times: Vec<f64> = (0..reps.max(1)).map(|_| run()).collect();
    let med = median(&mut times);
    let arch = &model.net.arch;
    let macs = arch.macs_per_row() - arch.hidden.last().copied().unwrap_or(0) * obs_dim;
    let flops = 2.0 * (macs * arch.members * policies * horizon) as f64;
    RolloutBench {
        obs_dim,
        act_dim,
        policies,
        horizon,
        threads: rayon::current_num_threads(),
        reps: times.len(),
        median_s: med,
        policy_steps_per_s: (policies * horizon) as f64 / med,
        model_gflops: flops / med / 1e9,
    }
}

/// Median policy-steps per second of 200 controllers × 100 steps on the default ensemble mean.
pub fn rollout_policy_steps_per_s(obs_dim: usize, act_dim: usize) -> f64 {
    rollout_bench(obs_dim, act_dim, &TrainConfig::default(), 200, 100, 10).policy_steps_per_s
}
