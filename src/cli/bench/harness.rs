//! The harnesses of `mbns bench train|rollout`: the default ensemble on synthetic data. They
//! live with the command, out of the library's API, since they reach into training internals.
//!
//! FLOP convention: `2·m·n·k` per matmul. A training step is, per member and row, the forward
//! pass (`Σ_l fan_in·fan_out` multiply-adds), the weight gradients (as many) and the input
//! gradients of every layer but the first (skipped: nothing needs it), all times `2 · members ·
//! batch`. Elementwise work (bias, ReLU, loss, Adam) is not counted.

use std::time::Instant;

use rand::RngExt;
use serde::Serialize;

use crate::model::EnsembleModel;
use crate::model::network::{Arch, Ensemble};
use crate::model::normalizer::Normalizer;
use crate::model::propagate::{Propagation, RolloutSpec, rollout};
use crate::model::train::{Rows, Stepper, TrainConfig, TrainSummary};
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
    /// On-CPU time of all threads per step (mean; includes rayon's idle spinning), if known.
    pub cpu_ms_per_step: Option<f64>,
    /// `flops_per_step / (cpu time per step / threads)`: the rate the work would reach with the
    /// cores to itself.
    pub gflops_cpu: Option<f64>,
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
    /// On-CPU seconds of all threads per rollout (mean), if known.
    pub cpu_s: Option<f64>,
    /// `policies · horizon / (cpu_s / threads)`.
    pub policy_steps_per_cpu_s: Option<f64>,
}

/// FLOPs of one training step (see the module docs for the convention).
pub fn train_step_flops(arch: &Arch, batch: usize) -> f64 {
    let dims = arch.layer_dims();
    let fwd: usize = dims.iter().map(|(i, o)| i * o).sum();
    let first = dims[0].0 * dims[0].1;
    2.0 * (arch.members * batch) as f64 * (3 * fwd - first) as f64
}

#[cfg(target_os = "linux")]
fn cpu_clock_ns(clock: i32) -> Option<u64> {
    #[repr(C)]
    struct Timespec {
        sec: i64,
        nsec: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clk: i32, ts: *mut Timespec) -> i32;
    }
    let mut ts = Timespec { sec: 0, nsec: 0 };
    // SAFETY: clock_gettime writes one timespec (two i64 on 64-bit Linux) into `ts`.
    let rc = unsafe { clock_gettime(clock, &mut ts) };
    (rc == 0).then(|| ts.sec as u64 * 1_000_000_000 + ts.nsec as u64)
}

#[cfg(not(target_os = "linux"))]
fn cpu_clock_ns(_clock: i32) -> Option<u64> {
    None
}

/// Nanoseconds every thread of this process has spent on a CPU (`CLOCK_PROCESS_CPUTIME_ID`), to
/// tell the work done from the time lost to other processes on a shared machine.
pub fn process_cpu_ns() -> Option<u64> {
    if cfg!(target_pointer_width = "64") {
        cpu_clock_ns(2)
    } else {
        None
    }
}

/// On-CPU nanoseconds of the calling thread (`CLOCK_THREAD_CPUTIME_ID`).
pub fn thread_cpu_ns() -> Option<u64> {
    if cfg!(target_pointer_width = "64") {
        cpu_clock_ns(3)
    } else {
        None
    }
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
            history: false,
            linear: None,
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
            attempts: 1,
            kept_attempt: 0,
            attempt_seed: 7,
            attempt_holdout_losses: vec![],
            kernel: cfg.precision.kernel_name(),
        },
    }
}

/// One training step of an ensemble on 6000 random rows, repeatable (for criterion).
pub struct TrainHarness {
    arch: Arch,
    batch: usize,
    stepper: Stepper,
    params: Vec<f32>,
    rows: Rows,
    done: usize,
}

impl TrainHarness {
    /// The `cfg` ensemble for the given dimensions, with random data.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &TrainConfig) -> Self {
        let arch = cfg.arch(obs_dim, act_dim);
        let mut rngs: Vec<_> = (0..arch.members as u64).map(|m| task_rng(1, m)).collect();
        let net = Ensemble::init(arch.clone(), &mut rngs);
        let mut rng = task_rng(2, 0);
        let n = 6000;
        let rows = Rows {
            x: (0..n * arch.in_dim)
                .map(|_| rng.random_range(-2.0f32..2.0))
                .collect(),
            y: (0..n * obs_dim).map(|_| rng.random_range(-2.0f32..2.0)).collect(),
            n,
        };
        Self {
            stepper: Stepper::new(&arch, cfg, 3),
            arch,
            batch: cfg.batch_size,
            params: net.params,
            rows,
            done: 0,
        }
    }

    /// One step: bootstrap batch, forward, backward and Adam of every member.
    pub fn step(&mut self) {
        self.stepper.run(&mut self.params, &self.rows, None, self.done, 1);
        self.done += 1;
    }

    /// FLOPs of one step (module convention).
    pub fn flops(&self) -> f64 {
        train_step_flops(&self.arch, self.batch)
    }
}

/// Times `steps` training steps (after 5 warm-up steps) of the `cfg` ensemble on 6000 random
/// rows, on the current rayon pool.
pub fn train_step(obs_dim: usize, act_dim: usize, cfg: &TrainConfig, steps: usize) -> TrainBench {
    let mut h = TrainHarness::new(obs_dim, act_dim, cfg);
    for _ in 0..5 {
        h.step();
    }
    let cpu0 = process_cpu_ns();
    let mut times: Vec<f64> = (0..steps.max(1))
        .map(|_| {
            let t = Instant::now();
            h.step();
            t.elapsed().as_secs_f64()
        })
        .collect();
    let cpu = cpu0
        .zip(process_cpu_ns())
        .map(|(a, b)| (b - a) as f64 * 1e-6 / times.len() as f64);
    let flops = h.flops();
    let med = median(&mut times);
    let threads = rayon::current_num_threads();
    TrainBench {
        obs_dim,
        act_dim,
        members: h.arch.members,
        hidden: h.arch.hidden.clone(),
        batch: cfg.batch_size,
        threads,
        steps: times.len(),
        median_ms: med * 1e3,
        min_ms: times[0] * 1e3,
        flops_per_step: flops,
        gflops: flops / med / 1e9,
        cpu_ms_per_step: cpu,
        gflops_cpu: cpu.map(|c| flops / (c * 1e-3 / threads as f64) / 1e9),
    }
}

/// Closed-loop rollouts of random controllers on a random model's mean, repeatable.
pub struct RolloutHarness {
    model: EnsembleModel,
    ctrl: Controller,
    params: Vec<f64>,
    init: Vec<f64>,
    fin: Vec<f64>,
    horizon: usize,
}

impl RolloutHarness {
    /// `policies` controllers with parameters uniform in the controller bounds, from the zero state.
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &TrainConfig, policies: usize, horizon: usize) -> Self {
        let ctrl = Controller::new(obs_dim, act_dim);
        let mut rng = task_rng(4, 0);
        let params: Vec<f64> = (0..policies * ctrl.n_params())
            .map(|_| rng.random_range(PARAM_BOUNDS[0]..PARAM_BOUNDS[1]))
            .collect();
        Self {
            model: random_model(obs_dim, act_dim, cfg),
            ctrl,
            params,
            init: vec![0.0; policies * obs_dim],
            fin: vec![0.0; policies * obs_dim],
            horizon,
        }
    }

    /// One rollout of every controller; returns the final states.
    pub fn run(&mut self) -> &[f64] {
        let spec = RolloutSpec::new(&self.ctrl, &self.params, &self.init, self.horizon)
            .with_mode(Propagation::Mean, 5);
        rollout(&self.model, &spec, &mut self.fin, None);
        &self.fin
    }

    /// Policy-steps of one run.
    pub fn policy_steps(&self) -> usize {
        self.init.len() / self.model.obs_dim * self.horizon
    }

    /// Model FLOPs of one run: every member's forward pass without the log-std head.
    pub fn flops(&self) -> f64 {
        let arch = &self.model.net.arch;
        let macs = arch.macs_per_row() - arch.hidden.last().copied().unwrap_or(0) * self.model.obs_dim;
        2.0 * (macs * arch.members * self.policy_steps()) as f64
    }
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
    let mut h = RolloutHarness::new(obs_dim, act_dim, cfg, policies, horizon);
    let mut run = || {
        let t = Instant::now();
        h.run();
        t.elapsed().as_secs_f64()
    };
    run();
    let cpu0 = process_cpu_ns();
    let mut times: Vec<f64> = (0..reps.max(1)).map(|_| run()).collect();
    let cpu = cpu0
        .zip(process_cpu_ns())
        .map(|(a, b)| (b - a) as f64 * 1e-9 / times.len() as f64);
    let med = median(&mut times);
    let threads = rayon::current_num_threads();
    let steps = h.policy_steps() as f64;
    RolloutBench {
        obs_dim,
        act_dim,
        policies,
        horizon,
        threads,
        reps: times.len(),
        median_s: med,
        policy_steps_per_s: steps / med,
        model_gflops: h.flops() / med / 1e9,
        cpu_s: cpu,
        policy_steps_per_cpu_s: cpu.map(|c| steps / (c / threads as f64)),
    }
}
