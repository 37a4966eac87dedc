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
    Arch, Ensemble, LayerLayout, LogStdBounds, MemberWork, backward_member, forward_member, gaussian_nll,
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
            in_dim: obs_dim + act_dim,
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
                    work: MemberWork::new(arch, bs),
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

/// Normalised rows of `data` in the order of `idx`.
fn gather_rows(data: &Transitions, norm: &Normalizer, idx: &[usize]) -> Rows {
    let (o, a) = (data.obs_dim, data.act_dim);
    let mut x = vec![0.0f32; idx.len() * (o + a)];
    let mut y = vec![0.0f32; idx.len() * o];
    for (r, &i) in idx.iter().enumerate() {
        let (s, ac, sn) = (
            &data.obs[i * o..(i + 1) * o],
            &data.act[i * a..(i + 1) * a],
            &data.next_obs[i * o..(i + 1) * o],
        );
        norm.input(s, ac, &mut x[r * (o + a)..(r + 1) * (o + a)]);
        norm.target(s, sn, &mut y[r * o..(r + 1) * o]);
    }
    Rows { x, y, n: idx.len() }
}

/// Trains an ensemble on `data` for environment `env`.
///
/// `init`, if given, warm-starts from that model's weights (same architecture required); the
/// normaliser is always refitted on `data`. `progress` is called after every epoch.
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
    let norm = Normalizer::fit(data, cfg.std_floor);
    norm.check_finite()?;

    let mut net = match init {
        Some(m) => {
            if m.net.arch != arch {
                return Err(Error::invalid(
                    "warm start",
                    format!(
                        "the initial model's architecture {:?} differs from {:?}",
                        m.net.arch, arch
                    ),
                ));
            }
            m.net.clone()
        }
        None => {
            let mut rngs: Vec<Rng> = (0..arch.members as u64)
                .map(|m| task_rng(derive_seed(seed, 0), m))
                .collect();
            Ensemble::init(arch.clone(), &mut rngs)
        }
    };

    let mut perm: Vec<usize> = (0..n_all).collect();
    perm.shuffle(&mut rng(derive_seed(seed, 2)));
    let train_rows = gather_rows(data, &norm, &perm[..n_train]);
    let hold_rows = gather_rows(data, &norm, &perm[n_train..]);

    let mut stepper = Stepper::new(&arch, cfg, seed);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;

    let mut member_best = stepper.loss(&net.params, &hold_rows);
    let mut best = mean(&member_best);
    let mut best_params = cfg.restore_best.then(|| net.params.clone());
    let (mut best_epoch, mut since, mut steps, mut epoch) = (0, 0, 0usize, 0usize);
    let mut train_loss = f64::NAN;
    let batches = n_train.div_ceil(cfg.batch_size);
    while steps < cfg.max_steps && cfg.max_epochs.is_none_or(|e| epoch < e) {
        let n_steps = batches.min(cfg.max_steps - steps);
        let per_member = stepper.run(&mut net.params, &train_rows, Some(&hold_rows), steps, n_steps);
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
            let last = stepper.loss(&net.params, &hold_rows);
            (mean(&last), last)
        }
    };
    Ok(EnsembleModel {
        env: env.to_string(),
        obs_dim: o,
        act_dim: a,
        net,
        norm,
        bounds,
        config: cfg.0.clone(),
        summary: TrainSummary {
            seed,
            n_transitions: n_all,
            n_train,
            n_holdout: n_all - n_train,
            epochs: epoch,
            steps,
            best_epoch: if cfg.restore_best { best_epoch } else { epoch },
            train_loss,
            holdout_loss,
            member_holdout_loss,
        },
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
}
