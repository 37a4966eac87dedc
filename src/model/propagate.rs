//! Using the model: batched one-step prediction of many states on every member, closed-loop
//! rollouts of controllers on the model (the hot loop of model-based Novelty Search), and
//! ensemble disagreement.
//!
//! States and actions are f64 in physical units; the network runs in f32 on normalised values.
//! Each member is one rayon task that runs all rows (in fixed chunks of [`CHUNK`] rows,
//! single-threaded matmuls) into its own buffer; the members' outputs are then combined in member
//! order. Neither the chunking nor the order depends on the thread count, so results are
//! identical for any number of threads, and a row's result does not depend on the other rows.
//!
//! Modes ([`Propagation`]), for each particle (row) and step:
//! - `mean`: the average over members of each member's predicted mean (the study's choice);
//! - `ts1`: the mean of one member drawn uniformly at random at every step;
//! - `tsinf`: the mean of one member fixed per particle (drawn uniformly when a rollout starts,
//!   or `i % members` until [`Propagator::assign_members`] is called);
//! - `sample`: a draw from the ensemble's mixture: a member drawn uniformly at every step, then
//!   `delta ~ N(mu, exp(log_std)^2)` of that member.
//!
//! All modes compute every member (the selection happens afterwards), so they cost the same.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::EnsembleModel;
use super::aligned::Aligned;
use super::network::{
    LayerLayout, MemberWork, Precision, forward_hidden, forward_member, head_cols_bf16, view, view_mut,
    zeroupper,
};
use super::simd;
use crate::policy::Controller;
use crate::rng::{Rng, task_rng};
use crate::{Error, Result};

/// Rows per matmul: the members run in parallel (one rayon task each), every member over all rows
/// in chunks of `CHUNK`, so the study's 200 particles are one 200-row matmul per layer and member
/// (faer, AVX-512: ~10% faster than 100 rows). Chunk boundaries depend on the row index only.
pub const CHUNK: usize = 256;

/// Rows per controller task.
const CTRL_ROWS: usize = 32;

/// How the next state is predicted from the members.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Propagation {
    #[default]
    Mean,
    Ts1,
    Tsinf,
    Sample,
}

impl Propagation {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mean => "mean",
            Self::Ts1 => "ts1",
            Self::Tsinf => "tsinf",
            Self::Sample => "sample",
        }
    }
}

impl std::fmt::Display for Propagation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Propagation {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "mean" => Ok(Self::Mean),
            "ts1" => Ok(Self::Ts1),
            "tsinf" => Ok(Self::Tsinf),
            "sample" => Ok(Self::Sample),
            _ => Err(Error::invalid(
                format!("propagation '{s}'"),
                "expected one of mean, ts1, tsinf, sample",
            )),
        }
    }
}

/// The step before each row of a batch, `(s_{t-1} (n × obs), a_{t-1} (n × act))`, for a model
/// with history; `None`: every row is at its episode's first step (the reset stands in).
pub type BatchPrev<'a> = Option<(&'a [f64], &'a [f64])>;

/// Row `r` of a [`BatchPrev`].
#[inline]
fn row_prev<'a>(prev: BatchPrev<'a>, r: usize, o: usize, a: usize) -> super::normalizer::Prev<'a> {
    prev.map(|(s, ac)| (&s[r * o..(r + 1) * o], &ac[r * a..(r + 1) * a]))
}

/// Rows per block of the feature-major path, for faer's f32 microkernel on this CPU. AVX-512's
/// covers 96 rows, so whole blocks of 96 rows as the matmuls' `m` run it unmasked (~10% faster
/// than rows as `n`, on a Sapphire Rapids Xeon). AVX2's covers 24, and there any multiple of 8
/// rows runs faster feature-major (200 rows: +9% on the arm, +5% on ball in cup, AMD EPYC Zen 1),
/// leaving no row-major remainder to the narrow edge kernels. Either way the bits are the same.
/// Batches of fewer than [`FM_MIN`] rows stay row-major.
fn blk() -> usize {
    if super::network::f32_isa() == "avx512" {
        96
    } else {
        8
    }
}

/// Rows a batch needs for the feature-major path (and its transposed weights): smaller ones,
/// as when early-terminating rollouts drain a population, measured faster row-major.
const FM_MIN: usize = 96;

/// One member's buffers: a forward workspace for one chunk and its output on every row.
struct MemberSlot {
    mw: MemberWork,
    /// Feature-major (column-major `rows × features`) input, hidden activations and output of
    /// up to `CHUNK` rows, 64-byte aligned: with AVX-512's 96-row blocks every column then starts
    /// on a cache line, so the microkernel's vector loads and stores each touch one line.
    cx: Aligned<f32>,
    cacts: Vec<Aligned<f32>>,
    cout: Aligned<f32>,
    /// `cap × obs` (mean mode: the mean head without its bias) or `cap × out_dim` (other modes).
    out: Vec<f32>,
}

/// Buffers for predicting up to `cap` rows. Allocated once.
pub(crate) struct ChunkWork {
    cap: usize,
    x: Vec<f32>,
    /// `cap × obs`: what each row's prediction is measured from ([`Normalizer::base_into`]).
    base: Vec<f64>,
    /// Every member's parameters with each weight matrix transposed (`fan_out × fan_in`
    /// row-major, i.e. column-major `W`), for the feature-major path.
    wt: Vec<Vec<f32>>,
    slots: Vec<MemberSlot>,
    /// Sum over members of the output biases of the mean head.
    bias_sum: Vec<f32>,
}

impl ChunkWork {
    pub(crate) fn new(model: &EnsembleModel, cap: usize) -> Self {
        let arch = &model.net.arch;
        let o = model.obs_dim;
        let l = model.net.layout.last().copied().expect("at least one layer");
        let mut bias_sum = vec![0.0f32; o];
        for m in 0..arch.members {
            let b = &model.net.member(m)[l.b..l.b + o];
            for (s, &v) in bias_sum.iter_mut().zip(b) {
                *s += v;
            }
        }
        // Only batches of at least FM_MIN rows take the feature-major path.
        let wt = (0..if cap >= FM_MIN && model.config.precision == Precision::F32 {
            arch.members
        } else {
            0
        })
            .map(|m| {
                let mut t = model.net.member(m).to_vec();
                for l in &model.net.layout {
                    let src = &model.net.member(m)[l.w..l.b];
                    let dst = &mut t[l.w..l.b];
                    for i in 0..l.fan_in {
                        for j in 0..l.fan_out {
                            dst[j * l.fan_in + i] = src[i * l.fan_out + j];
                        }
                    }
                }
                t
            })
            .collect();
        let rows = cap.min(CHUNK);
        Self {
            cap,
            x: vec![0.0; cap * arch.in_dim],
            base: vec![0.0; cap * model.obs_dim],
            wt,
            slots: (0..arch.members)
                .map(|_| MemberSlot {
                    mw: MemberWork::bf16_fixed(arch, rows, model.config.precision),
                    cx: Aligned::zeroed(rows * arch.in_dim),
                    cacts: arch.hidden.iter().map(|&h| Aligned::zeroed(rows * h)).collect(),
                    cout: Aligned::zeroed(rows * arch.out_dim),
                    out: vec![0.0; cap * arch.out_dim],
                })
                .collect(),
            bias_sum,
        }
    }

    fn load_inputs(&mut self, model: &EnsembleModel, obs: &[f64], act: &[f64], prev: BatchPrev, n: usize) {
        let (o, a, w) = (model.obs_dim, model.act_dim, model.net.arch.in_dim);
        for r in 0..n {
            let (s, p, x) = (
                &obs[r * o..(r + 1) * o],
                row_prev(prev, r, o, a),
                &mut self.x[r * w..(r + 1) * w],
            );
            model.norm.input(s, &act[r * a..(r + 1) * a], p, x);
            model.norm.base_into(s, p, x, &mut self.base[r * o..(r + 1) * o]);
        }
    }

    /// Every member on the `n` rows of `x`, one rayon task per member: the mean head without
    /// bias into `out (n × obs)` if `mean_only`, else the full output into `out (n × out_dim)`.
    fn members(&mut self, model: &EnsembleModel, n: usize, mean_only: bool) {
        let layout = &model.net.layout;
        let last = *layout.last().expect("at least one layer");
        let (o, in_dim, out) = (model.obs_dim, model.net.arch.in_dim, last.fan_out);
        let (x, wt) = (&self.x, &self.wt);
        // bf16 runs row-major only (its kernels pad rows to 32, not to faer's blocks).
        let bf16 = model.config.precision == Precision::Bf16;
        let blk = blk();
        self.slots.par_iter_mut().enumerate().for_each(|(m, slot)| {
            let p = model.net.member(m);
            for c0 in (0..n).step_by(CHUNK) {
                let len = (n - c0).min(CHUNK);
                // Whole blocks feature-major, the rest row-major; both orientations give the
                // same bits (faer sums over k in the same order), so a row's result does not
                // depend on which path it took.
                let kb = if bf16 || len < FM_MIN { 0 } else { len / blk * blk };
                if kb > 0 {
                    let cols = if mean_only { o } else { out };
                    let xc = &x[c0 * in_dim..(c0 + kb) * in_dim];
                    forward_cm(layout, p, &wt[m], xc, kb, slot, cols);
                    let dst = &mut slot.out[c0 * cols..(c0 + kb) * cols];
                    for (r, row) in dst.chunks_exact_mut(cols).enumerate() {
                        for (j, v) in row.iter_mut().enumerate() {
                            *v = slot.cout[j * kb + r];
                        }
                    }
                    if !mean_only {
                        simd::bias_act(dst, &p[last.b..last.end()], false);
                    }
                }
                if len == kb {
                    continue;
                }
                let (r0, k) = (c0 + kb, len - kb);
                let xc = &x[r0 * in_dim..(r0 + k) * in_dim];
                if mean_only && bf16 {
                    forward_hidden(layout, p, xc, k, &mut slot.mw);
                    head_cols_bf16(layout, p, xc, k, &mut slot.mw, o, &mut slot.out[r0 * o..]);
                } else if mean_only {
                    forward_hidden(layout, p, xc, k, &mut slot.mw);
                    let h: &[f32] = if layout.len() > 1 {
                        &slot.mw.acts[layout.len() - 2]
                    } else {
                        xc
                    };
                    let w = view(&p[last.w..last.b], last.fan_in, last.fan_out).subcols(0, o);
                    matmul(
                        view_mut(&mut slot.out[r0 * o..], k, o),
                        Accum::Replace,
                        view(h, k, last.fan_in),
                        w,
                        1.0f32,
                        Par::Seq,
                    );
                    zeroupper();
                } else {
                    forward_member(layout, p, xc, k, &mut slot.mw);
                    slot.out[r0 * out..(r0 + k) * out].copy_from_slice(&slot.mw.out[..k * out]);
                }
            }
        });
    }
}

/// Feature-major forward pass of one member on `k` rows of `x (k × in_dim, row-major)`, `k` a
/// multiple of [`blk`]: the hidden layers into `slot.cacts`, then the first `cols` outputs of the
/// last layer, without bias, into `slot.cout (k × cols, column-major)`.
fn forward_cm(
    layout: &[LayerLayout],
    p: &[f32],
    wt: &[f32],
    x: &[f32],
    k: usize,
    slot: &mut MemberSlot,
    cols: usize,
) {
    let in_dim = layout[0].fan_in;
    for (r, row) in x.chunks_exact(in_dim).enumerate() {
        for (f, &v) in row.iter().enumerate() {
            slot.cx[f * k + r] = v;
        }
    }
    let last = layout.len() - 1;
    let MemberSlot { cx, cacts, cout, .. } = slot;
    for (i, l) in layout.iter().enumerate() {
        let (prev, cur) = cacts.split_at_mut(i);
        let a: &[f32] = if i == 0 { cx } else { &prev[i - 1] };
        let w = MatRef::from_column_major_slice(&wt[l.w..l.b], l.fan_in, l.fan_out);
        let (dst, w): (&mut [f32], _) = if i == last {
            (&mut cout[..k * cols], w.subcols(0, cols))
        } else {
            (&mut cur[0][..k * l.fan_out], w)
        };
        let n_out = w.ncols();
        matmul(
            MatMut::from_column_major_slice_mut(dst, k, n_out),
            Accum::Replace,
            MatRef::from_column_major_slice(&a[..k * l.fan_in], k, l.fan_in),
            w,
            1.0f32,
            Par::Seq,
        );
        zeroupper();
        if i < last {
            simd::bias_act_cols(dst, &p[l.b..l.end()], k);
        }
    }
}

impl ChunkWork {
    /// Next states of `n` rows. `picks[i]` is the member of row `i` (ts1, tsinf, sample) and
    /// `noise` holds `n × obs` standard normals (sample).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn predict(
        &mut self,
        model: &EnsembleModel,
        mode: Propagation,
        obs: &[f64],
        act: &[f64],
        prev: BatchPrev,
        next: &mut [f64],
        picks: &[u32],
        noise: &[f64],
    ) {
        let o = model.obs_dim;
        let n = obs.len() / o;
        assert!(n <= self.cap);
        self.load_inputs(model, obs, act, prev, n);
        let members = model.members();
        match mode {
            Propagation::Mean => {
                self.members(model, n, true);
                let inv = 1.0 / members as f32;
                for r in 0..n {
                    for j in 0..o {
                        // Members summed in order, then the summed bias.
                        let mut acc = self.slots[0].out[r * o + j];
                        for slot in &self.slots[1..] {
                            acc += slot.out[r * o + j];
                        }
                        let mu = (acc + self.bias_sum[j]) * inv;
                        next[r * o + j] = obs[r * o + j] + self.base[r * o + j] + model.norm.delta(j, mu);
                    }
                }
            }
            Propagation::Ts1 | Propagation::Tsinf | Propagation::Sample => {
                self.members(model, n, false);
                let out = model.net.arch.out_dim;
                for r in 0..n {
                    let m = picks[r] as usize;
                    let row = &self.slots[m].out[r * out..][..out];
                    for j in 0..o {
                        let mut d = self.base[r * o + j] + model.norm.delta(j, row[j]);
                        if mode == Propagation::Sample {
                            let sd = model.bounds.apply(row[o + j]).exp() as f64 * model.norm.out_std[j];
                            d += sd * noise[r * o + j];
                        }
                        next[r * o + j] = obs[r * o + j] + d;
                    }
                }
            }
        }
    }

    /// Disagreement of `n` rows into `dst (n)`; see [`Propagator::disagreement`].
    pub(crate) fn disagreement(
        &mut self,
        model: &EnsembleModel,
        obs: &[f64],
        act: &[f64],
        prev: BatchPrev,
        dst: &mut [f64],
    ) {
        let o = model.obs_dim;
        let n = obs.len() / o;
        assert!(n <= self.cap);
        let members = model.members();
        self.load_inputs(model, obs, act, prev, n);
        self.members(model, n, false);
        let out = model.net.arch.out_dim;
        for (r, d) in dst[..n].iter_mut().enumerate() {
            if members < 2 {
                *d = 0.0;
                continue;
            }
            let mut total = 0.0f64;
            for j in 0..o {
                let mu = |m: usize| self.slots[m].out[r * out + j] as f64;
                let mean = (0..members).map(mu).sum::<f64>() / members as f64;
                total += (0..members).map(|m| (mu(m) - mean).powi(2)).sum::<f64>();
            }
            // mean over pairs p<q of ||mu_p - mu_q||^2 / obs = 2/(M-1) sum_m ||mu_m - mean||^2 / obs
            *d = 2.0 * total / ((members - 1) * o) as f64;
        }
    }
}

/// Batched one-step prediction for up to `batch` rows, with a workspace allocated once.
pub struct Propagator<'m> {
    model: &'m EnsembleModel,
    mode: Propagation,
    batch: usize,
    work: ChunkWork,
    picks: Vec<u32>,
    noise: Vec<f64>,
    assign: Vec<u32>,
}

impl<'m> Propagator<'m> {
    /// A propagator for at most `batch` rows per call.
    pub fn new(model: &'m EnsembleModel, batch: usize, mode: Propagation) -> Self {
        let members = model.members() as u32;
        Self {
            model,
            mode,
            batch,
            work: ChunkWork::new(model, batch),
            picks: vec![0; batch],
            noise: vec![0.0; batch * model.obs_dim],
            assign: (0..batch as u32).map(|i| i % members).collect(),
        }
    }

    /// The mode in use.
    pub fn mode(&self) -> Propagation {
        self.mode
    }

    /// Draws a fresh member per particle for `tsinf` (call at the start of each rollout).
    pub fn assign_members(&mut self, rng: &mut Rng) {
        let m = self.model.members() as u32;
        for a in &mut self.assign {
            *a = rng.random_range(0..m);
        }
    }

    /// Sets the member of each particle for `tsinf` (`members.len() <= batch`, values < members).
    ///
    /// # Panics
    /// If a value is out of range or there are more than `batch` values.
    #[track_caller]
    pub fn set_assignment(&mut self, members: &[u32]) {
        assert!(members.len() <= self.batch);
        assert!(members.iter().all(|&m| (m as usize) < self.model.members()));
        self.assign[..members.len()].copy_from_slice(members);
    }

    /// Members in use per particle for `tsinf`.
    pub fn assignment(&self) -> &[u32] {
        &self.assign
    }

    /// Predicts `next (n × obs)` from `obs (n × obs)` and `act (n × act)`, `n <= batch`. `rng` is
    /// used by `ts1` and `sample` only, on the calling thread.
    ///
    /// # Panics
    /// If the slices do not hold the same `n <= batch` rows.
    #[track_caller]
    pub fn step(&mut self, obs: &[f64], act: &[f64], next: &mut [f64], rng: &mut Rng) {
        self.step_after(obs, act, None, next, rng);
    }

    /// [`Propagator::step`] for rows whose previous step is `prev` (used by a model with
    /// history; `None`: every row at its episode's first step).
    ///
    /// # Panics
    /// If the slices do not hold the same `n <= batch` rows.
    #[track_caller]
    pub fn step_after(&mut self, obs: &[f64], act: &[f64], prev: BatchPrev, next: &mut [f64], rng: &mut Rng) {
        let (o, a) = (self.model.obs_dim, self.model.act_dim);
        let n = obs.len() / o;
        assert!(n <= self.batch && obs.len() == n * o && act.len() == n * a && next.len() == n * o);
        assert!(prev.is_none_or(|(s, ac)| s.len() == n * o && ac.len() == n * a));
        let members = self.model.members() as u32;
        match self.mode {
            Propagation::Mean => {}
            Propagation::Tsinf => self.picks[..n].copy_from_slice(&self.assign[..n]),
            Propagation::Ts1 | Propagation::Sample => {
                for p in &mut self.picks[..n] {
                    *p = rng.random_range(0..members);
                }
                if self.mode == Propagation::Sample {
                    for z in &mut self.noise[..n * o] {
                        *z = StandardNormal.sample(rng);
                    }
                }
            }
        }
        self.work.predict(
            self.model,
            self.mode,
            obs,
            act,
            prev,
            next,
            &self.picks[..n],
            &self.noise[..if self.mode == Propagation::Sample {
                n * o
            } else {
                0
            }],
        );
    }

    /// Ensemble disagreement of each row into `dst (n)`: the mean, over unordered pairs of
    /// distinct members `p < q`, of `||mu_p - mu_q||^2 / obs_dim`, with `mu` the members'
    /// predicted means of the *normalised* state difference (so every state dimension weighs the
    /// same). Zero for a single member.
    /// `prev` as in [`Propagator::step_after`].
    #[track_caller]
    pub fn disagreement(&mut self, obs: &[f64], act: &[f64], prev: BatchPrev, dst: &mut [f64]) {
        let (o, a) = (self.model.obs_dim, self.model.act_dim);
        let n = obs.len() / o;
        assert!(n <= self.batch && obs.len() == n * o && act.len() == n * a && dst.len() == n);
        assert!(prev.is_none_or(|(s, ac)| s.len() == n * o && ac.len() == n * a));
        self.work.disagreement(self.model, obs, act, prev, dst);
    }
}

/// A predicted observation's repair, applied in place after every model step (see
/// [`crate::env::Env::project_predicted`]).
pub type Projection<'a> = &'a (dyn Fn(&mut [f64]) + Sync);

/// What a batch of closed-loop rollouts on the model runs: `N` controllers, row `i` of
/// `params (N × n_params)` from row `i` of `init (N × obs)`, for `horizon` steps.
#[derive(Clone, Copy)]
pub struct RolloutSpec<'a> {
    /// The controllers' shape (must match the model's dimensions).
    pub ctrl: &'a Controller,
    /// `N × n_params` controller parameters.
    pub params: &'a [f64],
    /// `N × obs` start states.
    pub init: &'a [f64],
    /// Steps per rollout.
    pub horizon: usize,
    /// How the next state is drawn from the members.
    pub mode: Propagation,
    /// Seed of the stochastic modes; particle `i` uses `task_rng(seed, i)`.
    pub seed: u64,
    /// Applied to every row's predicted observation after each step, before the controllers
    /// see it (`None`: the model's raw predictions).
    pub project: Option<Projection<'a>>,
    /// The step before each start state, for a model with history (`None`: every rollout starts
    /// at its episode's first step).
    pub prev: BatchPrev<'a>,
}

impl<'a> RolloutSpec<'a> {
    /// Rollouts in `mean` mode, seed 0, without projection.
    pub fn new(ctrl: &'a Controller, params: &'a [f64], init: &'a [f64], horizon: usize) -> Self {
        Self {
            ctrl,
            params,
            init,
            horizon,
            mode: Propagation::Mean,
            seed: 0,
            project: None,
            prev: None,
        }
    }

    /// The same rollouts started after the steps `prev` (see [`RolloutSpec::prev`]).
    pub fn with_prev(self, prev: BatchPrev<'a>) -> Self {
        Self { prev, ..self }
    }

    /// The same rollouts in propagation `mode` with `seed`.
    pub fn with_mode(self, mode: Propagation, seed: u64) -> Self {
        Self { mode, seed, ..self }
    }

    /// The same rollouts with `project` applied after every step.
    pub fn with_projection(self, project: Option<Projection<'a>>) -> Self {
        Self { project, ..self }
    }
}

/// Closed-loop rollouts of the controllers of `spec` on the model; actions are clipped to
/// `[-1, 1]` as the real environments do. Writes the final states into `final_obs (N × obs)` and,
/// if given, every state into `traj (N × (horizon + 1) × obs)`.
///
/// Particle `i` draws its randomness (its `tsinf` member, `ts1` members, `sample` noise) from
/// `task_rng(seed, i)` alone, so its rollout does not depend on the other rows. Each step runs
/// the controllers in parallel over rows, then the members in parallel (two fork-joins per
/// step, on a pool thread): every member's matmuls cover all rows, which is faster than
/// splitting the rows.
///
/// # Panics
/// If the slices' lengths disagree with `N`, the controller and the model.
#[track_caller]
pub fn rollout(model: &EnsembleModel, spec: &RolloutSpec, final_obs: &mut [f64], traj: Option<&mut [f64]>) {
    let RolloutSpec {
        ctrl,
        params,
        init,
        horizon,
        mode,
        seed,
        project,
        prev: start_prev,
    } = *spec;
    let (o, a, np) = (model.obs_dim, model.act_dim, ctrl.n_params());
    assert_eq!((ctrl.obs_dim, ctrl.act_dim), (o, a));
    let n = init.len() / o;
    assert!(init.len() == n * o && params.len() == n * np && final_obs.len() == n * o);
    let tl = (horizon + 1) * o;
    let mut traj = traj;
    if let Some(t) = traj.as_deref() {
        assert_eq!(t.len(), n * tl);
    }
    let members = model.members() as u32;
    let sample = mode == Propagation::Sample;
    let mut rngs: Vec<Rng> = (0..n).map(|i| task_rng(seed, i as u64)).collect();
    let mut picks: Vec<u32> = rngs.iter_mut().map(|g| g.random_range(0..members)).collect();
    let mut noise = vec![0.0; if sample { n * o } else { 0 }];
    let mut w = ChunkWork::new(model, n);
    let mut s = init.to_vec();
    let mut nx = vec![0.0; n * o];
    let mut act = vec![0.0; n * a];
    let history = model.norm.history;
    if let Some((ps, pa)) = start_prev {
        assert!(ps.len() == n * o && pa.len() == n * a);
    }
    // The step before the current one (with history only): the start's, or the reset's stand-in.
    let (mut ps, mut pa) = match (history, start_prev) {
        (false, _) => (vec![], vec![]),
        (true, Some((ps, pa))) => (ps.to_vec(), pa.to_vec()),
        (true, None) => (s.clone(), vec![0.0; n * a]),
    };
    if let Some(t) = traj.as_deref_mut() {
        for r in 0..n {
            t[r * tl..r * tl + o].copy_from_slice(&s[r * o..(r + 1) * o]);
        }
    }
    // The loop runs on a pool thread, so that its per-step fork-joins are cheap.
    let body = || {
        for step in 0..horizon {
            act.par_chunks_mut(CTRL_ROWS * a)
                .zip(s.par_chunks(CTRL_ROWS * o))
                .zip(params.par_chunks(CTRL_ROWS * np))
                .for_each(|((ac, st), pr)| {
                    ctrl.act_batch(pr, st, ac);
                    for x in ac {
                        *x = x.clamp(-1.0, 1.0);
                    }
                });
            if matches!(mode, Propagation::Ts1 | Propagation::Sample) {
                for (r, g) in rngs.iter_mut().enumerate() {
                    picks[r] = g.random_range(0..members);
                    if sample {
                        for z in &mut noise[r * o..(r + 1) * o] {
                            *z = StandardNormal.sample(g);
                        }
                    }
                }
            }
            let prev = history.then_some((&ps[..], &pa[..]));
            w.predict(model, mode, &s, &act, prev, &mut nx, &picks, &noise);
            if history {
                ps.copy_from_slice(&s);
                pa.copy_from_slice(&act);
            }
            std::mem::swap(&mut s, &mut nx);
            if let Some(p) = project {
                s.par_chunks_mut(o).with_min_len(64).for_each(p);
            }
            if let Some(t) = traj.as_deref_mut() {
                for r in 0..n {
                    let off = r * tl + (step + 1) * o;
                    t[off..off + o].copy_from_slice(&s[r * o..(r + 1) * o]);
                }
            }
        }
        final_obs.copy_from_slice(&s);
    };
    rayon::join(body, || ());
}
