//! Training the ensemble on transitions: configuration, holdout split, bootstrap batches, Adam
//! with coupled L2 decay, early stopping on the member-averaged holdout loss.
//!
//! Members are independent given the data, so each one trains on its own rayon task (its own
//! RNG, workspace, gradient and Adam moments; single-threaded matmuls). The member-averaged
//! holdout loss is reduced in member order after each epoch, so the weights are bit-identical for
//! any number of threads.

use rand::RngExt;
use rand::seq::SliceRandom;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::EnsembleModel;
use super::network::{
    Arch, Ensemble, LayerLayout, LogStdBounds, MemberWork, Precision, backward_member, forward_member,
    gaussian_nll,
};
use super::normalizer::{Normalizer, check_transitions};
use super::simd;
use crate::data::Transitions;
use crate::rng::{Rng, derive_seed, rng, task_rng};
use crate::{Error, Result};

/// Training and architecture parameters, unchecked (as read from a config file). Every field has
/// the study's value as its default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Ensemble members.
    pub members: usize,
    /// Hidden layer widths (ReLU).
    pub hidden: Vec<usize>,
    /// Soft upper bound of the log-std head.
    pub log_std_max: f32,
    /// Soft lower bound of the log-std head.
    pub log_std_min: f32,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam `(beta1, beta2)`.
    pub betas: [f64; 2],
    /// Adam epsilon.
    pub eps: f64,
    /// Coupled L2 decay of each layer's weights and biases (one per layer: hidden + output).
    pub weight_decay: Vec<f64>,
    /// Rows per bootstrap batch, per member.
    pub batch_size: usize,
    /// Fraction held out: `n_train = max(floor((1 - f) N), N - max_holdout)`.
    pub holdout_fraction: f64,
    /// Upper bound of the holdout set size.
    pub max_holdout: usize,
    /// Epochs without improvement before stopping.
    pub patience: usize,
    /// Relative improvement of the holdout loss that counts as one.
    pub min_rel_improvement: f64,
    /// Cap on gradient steps (one step updates every member once).
    pub max_steps: usize,
    /// Optional cap on epochs (none in the study).
    pub max_epochs: Option<usize>,
    /// Return the weights of the epoch with the best holdout loss (as mbrl-lib does) rather than
    /// the last ones.
    pub restore_best: bool,
    /// A standard deviation below this is replaced by 1 in the normaliser.
    pub std_floor: f64,
    /// Retrain from a fresh initialisation, on the same data and holdout split, while the
    /// holdout loss of the returned weights is >= 0: the study's script never kept such a model.
    pub retrain_until_negative_holdout: bool,
    /// Most training attempts under that rule (the study had no cap). When none reaches a
    /// negative holdout loss, the attempt with the lowest one is kept.
    pub max_train_attempts: usize,
    /// Number format of the matmuls (`f32`, or `bf16` with f32 master weights and accumulation).
    #[serde(skip_serializing_if = "Precision::is_f32")]
    pub precision: Precision,
    /// Feed the network the step before too, and predict the change of the state's change
    /// ([`Normalizer`]'s history): off in the study.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub history: bool,
    /// Measure the network's target from a least-squares linear map of its input, fitted in
    /// closed form on all the data ([`Normalizer`]'s linear part): off in the study.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub linear: bool,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            members: 4,
            hidden: vec![500, 500],
            log_std_max: 1.0,
            log_std_min: -1.0,
            lr: 1e-3,
            betas: [0.9, 0.999],
            eps: 1e-8,
            weight_decay: vec![2.5e-5, 5e-5, 7.5e-5],
            batch_size: 512,
            holdout_fraction: 0.1,
            max_holdout: 8092,
            patience: 5,
            min_rel_improvement: 0.01,
            max_steps: 100_000,
            max_epochs: None,
            restore_best: true,
            std_floor: 1e-12,
            retrain_until_negative_holdout: true,
            max_train_attempts: 10,
            precision: Precision::F32,
            history: false,
            linear: false,
        }
    }
}

/// A [`TrainConfig`] that passed [`TrainConfig::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedTrainConfig(TrainConfig);

impl std::ops::Deref for CheckedTrainConfig {
    type Target = TrainConfig;
    fn deref(&self) -> &TrainConfig {
        &self.0
    }
}

impl TrainConfig {
    /// Validates every value; the error names the key.
    pub fn check(&self) -> Result<CheckedTrainConfig> {
        let bad = |key: &str, msg: &str| Err(Error::invalid(format!("model config '{key}'"), msg));
        if self.members == 0 || self.members > 1024 {
            return bad("members", "must be in 1..=1024");
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 65536) {
            return bad("hidden", "needs at least one layer, each width in 1..=65536");
        }
        if !(self.log_std_max.is_finite()
            && self.log_std_min.is_finite()
            && self.log_std_min < self.log_std_max)
        {
            return bad(
                "log_std_min",
                "the bounds must be finite with log_std_min < log_std_max",
            );
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive");
        }
        if !self.betas.iter().all(|b| (0.0..1.0).contains(b)) {
            return bad("betas", "each must be in [0, 1)");
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad("eps", "must be positive");
        }
        if self.weight_decay.len() != self.hidden.len() + 1 {
            return bad(
                "weight_decay",
                "needs one value per layer (hidden layers + output)",
            );
        }
        if !self.weight_decay.iter().all(|w| w.is_finite() && *w >= 0.0) {
            return bad("weight_decay", "values must be finite and >= 0");
        }
        if self.batch_size == 0 {
            return bad("batch_size", "must be positive");
        }
        if !(self.holdout_fraction > 0.0 && self.holdout_fraction < 1.0) {
            return bad("holdout_fraction", "must be in (0, 1)");
        }
        if self.max_holdout == 0 {
            return bad("max_holdout", "must be positive");
        }
        if self.patience == 0 {
            return bad("patience", "must be positive");
        }
        if !(self.min_rel_improvement.is_finite() && self.min_rel_improvement >= 0.0) {
            return bad("min_rel_improvement", "must be finite and >= 0");
        }
        if self.max_steps == 0 {
            return bad("max_steps", "must be positive");
        }
        if self.max_epochs == Some(0) {
            return bad("max_epochs", "must be positive");
        }
        if !(self.std_floor.is_finite() && self.std_floor >= 0.0) {
            return bad("std_floor", "must be finite and >= 0");
        }
        if !(1..=1000).contains(&self.max_train_attempts) {
            return bad("max_train_attempts", "must be in 1..=1000");
        }
        Ok(CheckedTrainConfig(self.clone()))
    }

    /// Refuses a configuration whose training buffers for `n_rows` transitions would not fit in
    /// memory, naming the key that dominates (`batch_size` or `hidden`).
    pub fn check_memory(&self, obs_dim: usize, act_dim: usize, n_rows: usize) -> Result<()> {
        let arch = self.arch(obs_dim, act_dim);
        // u128: products of user numbers cannot overflow it (each factor is below 2^64).
        let len: u128 = arch
            .layer_dims()
            .iter()
            .map(|&(i, o)| (i as u128 + 1) * o as u128)
            .sum();
        let members = self.members as u128;
        let maxh = self.hidden.iter().copied().max().unwrap_or(0) as u128;
        let per_row = (arch.in_dim + obs_dim + 2 * arch.out_dim) as u128
            + self.hidden.iter().map(|&h| h as u128).sum::<u128>()
            + 2 * maxh;
        // f32s: per member weights, gradient and Adam moments, plus the best weights kept;
        // per member batch buffers; the normalised rows.
        let weights = 4 * members * 5 * len;
        let batch = 4 * members * self.batch_size as u128 * per_row;
        let rows = 4 * n_rows as u128 * (arch.in_dim + obs_dim) as u128;
        let total = u64::try_from(weights + batch + rows).unwrap_or(u64::MAX);
        let key = if batch > weights { "batch_size" } else { "hidden" };
        crate::limits::check(&format!("model config '{key}'"), total)
    }

    /// The network shape for the given dimensions.
    pub fn arch(&self, obs_dim: usize, act_dim: usize) -> Arch {
        Arch {
            members: self.members,
            in_dim: (obs_dim + act_dim) * if self.history { 2 } else { 1 },
            hidden: self.hidden.clone(),
            out_dim: 2 * obs_dim,
        }
    }

    /// The log-std bounds.
    pub fn bounds(&self) -> LogStdBounds {
        LogStdBounds {
            max: self.log_std_max,
            min: self.log_std_min,
        }
    }

    /// Training rows out of `n` transitions (the rest is the holdout set).
    pub fn n_train(&self, n: usize) -> usize {
        let a = ((1.0 - self.holdout_fraction) * n as f64).floor() as usize;
        a.max(n.saturating_sub(self.max_holdout))
    }
}

/// What one epoch did, for progress reporting.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpochStats {
    /// 1-based epoch number.
    pub epoch: usize,
    /// Gradient steps so far.
    pub steps: usize,
    /// Mean over the epoch's batches of the member-averaged loss.
    pub train_loss: f64,
    /// Member-averaged loss on the holdout set after the epoch.
    pub holdout_loss: f64,
    /// Best holdout loss so far (including this epoch).
    pub best_holdout_loss: f64,
}

/// How a training ended; saved in the model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainSummary {
    pub seed: u64,
    pub n_transitions: usize,
    pub n_train: usize,
    pub n_holdout: usize,
    pub epochs: usize,
    pub steps: usize,
    /// Epoch whose weights were returned (0: the initial weights).
    pub best_epoch: usize,
    /// Train loss of the last epoch.
    pub train_loss: f64,
    /// Member-averaged holdout loss of the returned weights.
    pub holdout_loss: f64,
    /// Holdout loss of each member for the returned weights.
    pub member_holdout_loss: Vec<f64>,
    /// Training attempts made (more than one when retrained for a holdout loss >= 0; see
    /// [`TrainConfig::retrain_until_negative_holdout`]).
    #[serde(default = "one")]
    pub attempts: usize,
    /// 0-based attempt whose weights were returned.
    #[serde(default)]
    pub kept_attempt: usize,
    /// The seed of that attempt ([`attempt_seed`]).
    #[serde(default)]
    pub attempt_seed: u64,
    /// Holdout loss of each attempt's weights, in order (`holdout_loss` is the kept one's).
    #[serde(default)]
    pub attempt_holdout_losses: Vec<f64>,
    /// The matmul path the training ran on ([`Precision::kernel_name`], e.g. `faer_f32_avx2`,
    /// `bf16_amx`); empty in files written before it was recorded. The f32 paths give the same
    /// bits; the bf16 paths sum in different orders, so their weights differ.
    #[serde(default)]
    pub kernel: String,
}

fn one() -> usize {
    1
}

/// Seed of training attempt `k` of a training seeded with `seed`: the seed itself for the first
/// attempt (so a model that needs no retraining is the one a single training gives), then one
/// derived from `(seed, k)` on a stream of its own.
pub fn attempt_seed(seed: u64, k: usize) -> u64 {
    if k == 0 {
        seed
    } else {
        derive_seed(derive_seed(seed, 3), k as u64)
    }
}

/// Normalised f32 rows: inputs `(n × in_dim)`, targets `(n × obs_dim)`.
pub(crate) struct Rows {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub n: usize,
}

/// Everything a member owns while training.
struct MemberState {
    rng: Rng,
    work: MemberWork,
    grad: Vec<f32>,
    m: Vec<f32>,
    v: Vec<f32>,
    xb: Vec<f32>,
    yb: Vec<f32>,
}

/// Adam hyper-parameters in the form the update uses.
#[derive(Clone, Copy)]
struct AdamConsts {
    lr: f64,
    b1: f32,
    b2: f32,
    eps: f32,
}

/// One Adam update (PyTorch's formula, coupled decay `g += wd p`) of a member's parameters at
/// step `t` (1-based).
#[allow(clippy::too_many_arguments)]
fn adam_member(
    layout: &[LayerLayout],
    wd: &[f32],
    c: AdamConsts,
    t: u64,
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
) {
    let bc1 = 1.0 - (c.b1 as f64).powf(t as f64);
    let bc2 = 1.0 - (c.b2 as f64).powf(t as f64);
    let step = (c.lr / bc1) as f32;
    let inv_bc2s = (1.0 / bc2.sqrt()) as f32;
    for (l, &wd) in layout.iter().zip(wd) {
        let r = l.w..l.end();
        let k = [wd, c.b1, c.b2, step, inv_bc2s, c.eps];
        simd::adam(&mut p[r.clone()], &g[r.clone()], &mut m[r.clone()], &mut v[r], k);
    }
}

/// Mean loss of one member over `rows` (evaluated in chunks of the workspace capacity).
pub(crate) fn member_loss(
    layout: &[LayerLayout],
    bounds: LogStdBounds,
    p: &[f32],
    rows: &Rows,
    work: &mut MemberWork,
    in_dim: usize,
    obs_dim: usize,
) -> f64 {
    let mut total = 0.0;
    let mut start = 0;
    while start < rows.n {
        let n = work.cap.min(rows.n - start);
        let x = &rows.x[start * in_dim..(start + n) * in_dim];
        forward_member(layout, p, x, n, work);
        total += gaussian_nll(
            bounds,
            &work.out,
            &rows.y[start * obs_dim..],
            n,
            obs_dim,
            0.0,
            None,
        );
        start += n;
    }
    total / rows.n as f64
}

/// One gradient step of one member on a bootstrap batch; returns the batch's mean loss.
#[allow(clippy::too_many_arguments)]
fn member_step(
    layout: &[LayerLayout],
    bounds: LogStdBounds,
    wd: &[f32],
    adam: AdamConsts,
    t: u64,
    members: usize,
    p: &mut [f32],
    s: &mut MemberState,
    train: &Rows,
    in_dim: usize,
    obs_dim: usize,
) -> f64 {
    let b = s.work.cap;
    for r in 0..b {
        let i = s.rng.random_range(0..train.n);
        s.xb[r * in_dim..(r + 1) * in_dim].copy_from_slice(&train.x[i * in_dim..(i + 1) * in_dim]);
        s.yb[r * obs_dim..(r + 1) * obs_dim].copy_from_slice(&train.y[i * obs_dim..(i + 1) * obs_dim]);
    }
    forward_member(layout, p, &s.xb, b, &mut s.work);
    // The loss is averaged over the batch and then over members.
    let scale = 1.0 / (b * members) as f32;
    let loss = gaussian_nll(
        bounds,
        &s.work.out,
        &s.yb,
        b,
        obs_dim,
        scale,
        Some(&mut s.work.g_out),
    ) / b as f64;
    backward_member(layout, p, &s.xb, b, &mut s.work, &mut s.grad, None);
    adam_member(layout, wd, adam, t, p, &s.grad, &mut s.m, &mut s.v);
    loss
}

/// Per-member training state and constants: runs gradient steps of every member in parallel.
pub(crate) struct Stepper {
    layout: Vec<LayerLayout>,
    bounds: LogStdBounds,
    wd: Vec<f32>,
    adam: AdamConsts,
    members: usize,
    in_dim: usize,
    obs_dim: usize,
    len: usize,
    states: Vec<MemberState>,
}

impl Stepper {
    /// States for `arch` with batches of `cfg.batch_size`; member `m` draws its batches from
    /// `task_rng(derive_seed(seed, 1), m)`.
    pub(crate) fn new(arch: &Arch, cfg: &TrainConfig, seed: u64) -> Self {
        let (bs, len, in_dim, obs_dim) = (cfg.batch_size, arch.member_len(), arch.in_dim, arch.out_dim / 2);
        Self {
            layout: arch.layout(),
            bounds: cfg.bounds(),
            wd: cfg.weight_decay.iter().map(|&w| w as f32).collect(),
            adam: AdamConsts {
                lr: cfg.lr,
                b1: cfg.betas[0] as f32,
                b2: cfg.betas[1] as f32,
                eps: cfg.eps as f32,
            },
            members: arch.members,
            in_dim,
            obs_dim,
            len,
            states: (0..arch.members as u64)
                .map(|m| MemberState {
                    rng: task_rng(derive_seed(seed, 1), m),
                    work: MemberWork {
                        precision: cfg.precision,
                        ..MemberWork::new(arch, bs)
                    },
                    grad: vec![0.0; len],
                    m: vec![0.0; len],
                    v: vec![0.0; len],
                    xb: vec![0.0; bs * in_dim],
                    yb: vec![0.0; bs * obs_dim],
                })
                .collect(),
        }
    }

    /// `n_steps` gradient steps of every member (Adam steps `done + 1 ..= done + n_steps`), then
    /// each member's holdout loss if `hold` is given (NaN otherwise). Returns per member
    /// `(mean batch loss, holdout loss)`.
    pub(crate) fn run(
        &mut self,
        params: &mut [f32],
        train: &Rows,
        hold: Option<&Rows>,
        done: usize,
        n_steps: usize,
    ) -> Vec<(f64, f64)> {
        let Stepper {
            layout,
            bounds,
            wd,
            adam,
            members,
            in_dim,
            obs_dim: o,
            len,
            states,
        } = self;
        let (layout, wd, bounds, adam, members, in_dim, o) =
            (&*layout, &*wd, *bounds, *adam, *members, *in_dim, *o);
        params
            .par_chunks_exact_mut(*len)
            .zip(states.par_iter_mut())
            .map(|(p, s)| {
                let mut sum = 0.0;
                for k in 0..n_steps {
                    let t = (done + k + 1) as u64;
                    sum += member_step(layout, bounds, wd, adam, t, members, p, s, train, in_dim, o);
                }
                let h = hold.map_or(f64::NAN, |h| {
                    member_loss(layout, bounds, p, h, &mut s.work, in_dim, o)
                });
                (sum / n_steps.max(1) as f64, h)
            })
            .collect()
    }

    /// Each member's mean loss on `rows`.
    pub(crate) fn loss(&mut self, params: &[f32], rows: &Rows) -> Vec<f64> {
        let (layout, bounds, in_dim, o) = (&self.layout, self.bounds, self.in_dim, self.obs_dim);
        params
            .par_chunks_exact(self.len)
            .zip(self.states.par_iter_mut())
            .map(|(p, s)| member_loss(layout, bounds, p, rows, &mut s.work, in_dim, o))
            .collect()
    }
}

/// Normalised rows of `data` in the order of `idx`; `prev` is [`Transitions::previous_rows`]
/// (used with history only).
fn gather_rows(data: &Transitions, norm: &Normalizer, prev: &[Option<usize>], idx: &[usize]) -> Rows {
    let (o, a, w) = (data.obs_dim, data.act_dim, norm.in_dim());
    let mut x = vec![0.0f32; idx.len() * w];
    let mut y = vec![0.0f32; idx.len() * o];
    let mut base = vec![0.0; o];
    for (r, &i) in idx.iter().enumerate() {
        let (s, ac, sn) = (
            &data.obs[i * o..(i + 1) * o],
            &data.act[i * a..(i + 1) * a],
            &data.next_obs[i * o..(i + 1) * o],
        );
        let p = prev
            .get(i)
            .copied()
            .flatten()
            .map(|p| (&data.obs[p * o..(p + 1) * o], &data.act[p * a..(p + 1) * a]));
        let xr = &mut x[r * w..(r + 1) * w];
        norm.input(s, ac, p, xr);
        norm.base_into(s, p, xr, &mut base);
        norm.target(s, sn, &base, &mut y[r * o..(r + 1) * o]);
    }
    Rows { x, y, n: idx.len() }
}

/// Trains an ensemble on `data` for environment `env`.
///
/// `init`, if given, warm-starts from that model's weights (same architecture required); the
/// normaliser is always refitted on `data`. `progress` is called after every epoch (of every
/// attempt).
///
/// With `retrain_until_negative_holdout` (the default, the study's rule), a training whose
/// holdout loss is >= 0 is redone from a fresh initialisation seeded by [`attempt_seed`], on the
/// same split, up to `max_train_attempts` times; the summary records every attempt.
///
/// Errors: non-finite data (naming the array, row and column), too few transitions for a
/// holdout set, an `init` of another shape, or a loss that becomes NaN/inf (naming the epoch).
pub fn train(
    data: &Transitions,
    env: &str,
    cfg: &CheckedTrainConfig,
    seed: u64,
    init: Option<&EnsembleModel>,
    progress: &mut dyn FnMut(&EpochStats),
) -> Result<EnsembleModel> {
    check_transitions(data)?;
    let (o, a, n_all) = (data.obs_dim, data.act_dim, data.len());
    let n_train = cfg.n_train(n_all);
    if n_all < 2 || n_train == 0 || n_train >= n_all {
        return Err(Error::invalid(
            "transitions",
            format!("{n_all} transitions are too few to hold out a validation set (need at least 2)"),
        ));
    }
    cfg.check_memory(o, a, n_all)?;
    let arch = cfg.arch(o, a);
    let bounds = cfg.bounds();
    let norm = Normalizer::fit(data, cfg.std_floor, cfg.history, cfg.linear);
    norm.check_finite()?;
    let prev = if cfg.history { data.previous_rows() } else { vec![] };

    let mut perm: Vec<usize> = (0..n_all).collect();
    perm.shuffle(&mut rng(derive_seed(seed, 2)));
    let train_rows = gather_rows(data, &norm, &prev, &perm[..n_train]);
    let hold_rows = gather_rows(data, &norm, &prev, &perm[n_train..]);
    if let Some(m) = init
        && m.net.arch != arch
    {
        return Err(Error::invalid(
            "warm start",
            format!(
                "the initial model's architecture {:?} differs from {:?}",
                m.net.arch, arch
            ),
        ));
    }

    // The study's rule: fresh initialisations until the holdout loss is negative (capped); the
    // split above is the same for every attempt.
    let max_attempts = if cfg.retrain_until_negative_holdout {
        cfg.max_train_attempts
    } else {
        1
    };
    let mut kept: Option<(usize, Attempt)> = None;
    let mut losses = Vec::new();
    for k in 0..max_attempts {
        let s = attempt_seed(seed, k);
        let net = match init {
            Some(m) if k == 0 => m.net.clone(),
            _ => {
                let mut rngs: Vec<Rng> = (0..arch.members as u64)
                    .map(|m| task_rng(derive_seed(s, 0), m))
                    .collect();
                Ensemble::init(arch.clone(), &mut rngs)
            }
        };
        let at = train_attempt(net, &arch, cfg, s, &train_rows, &hold_rows, progress)?;
        losses.push(at.holdout_loss);
        let done = at.holdout_loss < 0.0;
        // Keeps the lowest holdout loss (the first on ties; NaN never replaces a number).
        if kept
            .as_ref()
            .is_none_or(|(_, b)| at.holdout_loss < b.holdout_loss)
        {
            kept = Some((k, at));
        }
        if done {
            break;
        }
    }
    let (k, at) = kept.expect("at least one attempt");
    Ok(EnsembleModel {
        env: env.to_string(),
        obs_dim: o,
        act_dim: a,
        net: at.net,
        norm,
        bounds,
        config: cfg.0.clone(),
        summary: TrainSummary {
            seed,
            n_transitions: n_all,
            n_train,
            n_holdout: n_all - n_train,
            epochs: at.epochs,
            steps: at.steps,
            best_epoch: at.best_epoch,
            train_loss: at.train_loss,
            holdout_loss: at.holdout_loss,
            member_holdout_loss: at.member_holdout_loss,
            attempts: losses.len(),
            kept_attempt: k,
            attempt_seed: attempt_seed(seed, k),
            attempt_holdout_losses: losses,
            kernel: cfg.precision.kernel_name(),
        },
    })
}

/// What one training attempt returned.
struct Attempt {
    net: Ensemble,
    epochs: usize,
    steps: usize,
    best_epoch: usize,
    train_loss: f64,
    holdout_loss: f64,
    member_holdout_loss: Vec<f64>,
}

/// One training from `net` with batches drawn from `seed`: epochs until the patience or a cap
/// runs out, then the best (or last) weights.
fn train_attempt(
    mut net: Ensemble,
    arch: &Arch,
    cfg: &CheckedTrainConfig,
    seed: u64,
    train_rows: &Rows,
    hold_rows: &Rows,
    progress: &mut dyn FnMut(&EpochStats),
) -> Result<Attempt> {
    let n_train = train_rows.n;
    let mut stepper = Stepper::new(arch, cfg, seed);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;

    let mut member_best = stepper.loss(&net.params, hold_rows);
    let mut best = mean(&member_best);
    let mut best_params = cfg.restore_best.then(|| net.params.clone());
    let (mut best_epoch, mut since, mut steps, mut epoch) = (0, 0, 0usize, 0usize);
    let mut train_loss = f64::NAN;
    let batches = n_train.div_ceil(cfg.batch_size);
    while steps < cfg.max_steps && cfg.max_epochs.is_none_or(|e| epoch < e) {
        let n_steps = batches.min(cfg.max_steps - steps);
        let per_member = stepper.run(&mut net.params, train_rows, Some(hold_rows), steps, n_steps);
        steps += n_steps;
        epoch += 1;
        train_loss = mean(&per_member.iter().map(|x| x.0).collect::<Vec<_>>());
        let hold: Vec<f64> = per_member.iter().map(|x| x.1).collect();
        let h = mean(&hold);
        if !(train_loss.is_finite() && h.is_finite()) {
            return Err(Error::Diverged {
                epoch,
                msg: format!("train loss {train_loss}, holdout loss {h}"),
            });
        }
        // A non-finite starting loss (a degenerate warm start) is beaten by any finite one.
        if !best.is_finite() || best - h > cfg.min_rel_improvement * best.abs() {
            best = h;
            member_best = hold;
            best_epoch = epoch;
            since = 0;
            if let Some(bp) = best_params.as_mut() {
                bp.copy_from_slice(&net.params);
            }
        } else {
            since += 1;
        }
        progress(&EpochStats {
            epoch,
            steps,
            train_loss,
            holdout_loss: h,
            best_holdout_loss: best,
        });
        if since >= cfg.patience {
            break;
        }
    }
    let (holdout_loss, member_holdout_loss) = match best_params {
        Some(bp) => {
            net.params = bp;
            (best, member_best)
        }
        None => {
            let last = stepper.loss(&net.params, hold_rows);
            (mean(&last), last)
        }
    };
    Ok(Attempt {
        net,
        epochs: epoch,
        steps,
        best_epoch: if cfg.restore_best { best_epoch } else { epoch },
        train_loss,
        holdout_loss,
        member_holdout_loss,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_study_and_pass_check() {
        let c = TrainConfig::default();
        c.check().unwrap();
        assert_eq!(c.n_train(1000), 900);
        assert_eq!(c.n_train(100_000), 100_000 - 8092);
        assert_eq!(c.n_train(2), 1);
    }

    #[test]
    fn check_names_the_key() {
        let c = TrainConfig {
            weight_decay: vec![0.0],
            ..Default::default()
        };
        assert!(c.check().unwrap_err().to_string().contains("weight_decay"));
        let e = toml::from_str::<TrainConfig>("membres = 3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("membres"), "{e}");
        let c: TrainConfig = toml::from_str("members = 3\nhidden = [8]\nweight_decay = [0.0, 0.0]").unwrap();
        assert_eq!((c.members, c.batch_size), (3, 512));
        c.check().unwrap();
    }

    /// `n` transitions with 2-dim observations and 1-dim actions; the next observation is
    /// `obs + 0.1 act` plus `noise` times an independent uniform draw.
    fn synthetic(n: usize, noise: f64, seed: u64) -> Transitions {
        let mut r = rng(seed);
        let mut t = Transitions::new(2, 1);
        for i in 0..n {
            let (s, a): ([f64; 2], f64) = (
                [r.random_range(-1.0..1.0), r.random_range(-1.0..1.0)],
                r.random_range(-1.0..1.0),
            );
            t.obs.extend_from_slice(&s);
            t.act.push(a);
            for x in s {
                t.next_obs.push(x + 0.1 * a + noise * r.random_range(-1.0..1.0));
            }
            t.episode.push(i as u64);
            t.lengths.push(1);
        }
        t
    }

    fn tiny(attempts: usize, retrain: bool, epochs: usize) -> CheckedTrainConfig {
        TrainConfig {
            members: 2,
            hidden: vec![16],
            weight_decay: vec![0.0, 0.0],
            batch_size: 32,
            max_epochs: Some(epochs),
            retrain_until_negative_holdout: retrain,
            max_train_attempts: attempts,
            ..Default::default()
        }
        .check()
        .unwrap()
    }

    /// Unlearnable targets (independent noise, huge next to `0.1 act`): the holdout NLL (no
    /// constants, about 1 per dimension at best) is never negative, so every attempt is made and
    /// the lowest holdout loss is kept.
    #[test]
    fn retrains_while_the_holdout_loss_is_not_negative() {
        let data = synthetic(400, 10.0, 5);
        let m = train(&data, "noise", &tiny(3, true, 3), 9, None, &mut |_| {}).unwrap();
        let s = &m.summary;
        assert_eq!((s.attempts, s.attempt_holdout_losses.len()), (3, 3));
        assert!(s.attempt_holdout_losses.iter().all(|&h| h >= 0.0), "{s:?}");
        let min = s
            .attempt_holdout_losses
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        assert_eq!(s.holdout_loss, min);
        assert_eq!(s.attempt_holdout_losses[s.kept_attempt], min);
        assert_eq!(s.attempt_seed, attempt_seed(9, s.kept_attempt));
        let l = &s.attempt_holdout_losses;
        assert!(l[0] != l[1] && l[1] != l[2], "fresh initialisations: {l:?}");
        // The first attempt is the training the rule switched off gives, bit for bit.
        let single = train(&data, "noise", &tiny(3, false, 3), 9, None, &mut |_| {}).unwrap();
        assert_eq!((single.summary.attempts, single.summary.kept_attempt), (1, 0));
        assert_eq!(single.summary.attempt_holdout_losses, vec![l[0]]);
        assert_eq!(single.summary.attempt_seed, 9);
        if s.kept_attempt == 0 {
            assert_eq!(single.net.params, m.net.params);
        }
        // And the model file carries the attempts.
        let back = crate::model::io::from_bytes(&crate::model::io::to_bytes(&m)).unwrap();
        assert_eq!(back.summary, m.summary);
    }

    /// A learnable system reaches a negative holdout loss at once: one attempt.
    #[test]
    fn stops_at_the_first_negative_holdout_loss() {
        let data = synthetic(600, 0.0, 6);
        let m = train(&data, "linear", &tiny(5, true, 40), 3, None, &mut |_| {}).unwrap();
        let s = &m.summary;
        assert!(s.holdout_loss < 0.0, "{s:?}");
        assert_eq!(s.attempts, s.kept_attempt + 1);
        assert_eq!(
            s.kernel,
            Precision::F32.kernel_name(),
            "the matmul path is recorded"
        );
        assert_eq!(s.attempt_holdout_losses.last(), Some(&s.holdout_loss));
        assert!(
            s.attempt_holdout_losses[..s.kept_attempt]
                .iter()
                .all(|&h| h >= 0.0)
        );
    }

    #[test]
    fn retrain_keys() {
        let c: TrainConfig =
            toml::from_str("retrain_until_negative_holdout = false\nmax_train_attempts = 4").unwrap();
        assert_eq!(
            (c.retrain_until_negative_holdout, c.max_train_attempts),
            (false, 4)
        );
        let d = TrainConfig::default();
        assert_eq!(
            (d.retrain_until_negative_holdout, d.max_train_attempts),
            (true, 10)
        );
        let bad = TrainConfig {
            max_train_attempts: 0,
            ..Default::default()
        };
        assert!(
            bad.check()
                .unwrap_err()
                .to_string()
                .contains("max_train_attempts")
        );
        assert_ne!(attempt_seed(1, 1), attempt_seed(1, 2));
        assert_ne!(attempt_seed(1, 1), attempt_seed(2, 1));
        assert_eq!(attempt_seed(42, 0), 42);
    }
}
