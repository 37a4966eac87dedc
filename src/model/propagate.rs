//! Using the model: batched one-step prediction of many states on every member, closed-loop
//! rollouts of controllers on the model (the hot loop of model-based Novelty Search), and
//! ensemble disagreement.
//!
//! States and actions are f64 in physical units; the network runs in f32 on normalised values.
//! Rows are processed in fixed-size chunks, each with its own workspace, one rayon task per
//! chunk and single-threaded matmuls; chunking does not depend on the thread count, so results
//! are identical for any number of threads.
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
use faer::{Accum, Par};
use rand::RngExt;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::EnsembleModel;
use super::network::{MemberWork, forward_hidden, forward_member, view, view_mut, zeroupper};
use crate::policy::Controller;
use crate::rng::{Rng, task_rng};
use crate::{Error, Result};

/// Rows per chunk: 100 rows run the 500×500 layer ~10% faster than 50 (faer, AVX-512), and 200
/// controllers (the study's offspring batch) split evenly over 2 cores.
pub const CHUNK: usize = 100;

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

/// Buffers for predicting up to `cap` rows. Allocated once per chunk.
pub(crate) struct ChunkWork {
    cap: usize,
    x: Vec<f32>,
    mw: MemberWork,
    /// `cap × obs`: sum over members of the normalised means (mean mode).
    acc: Vec<f32>,
    /// `members × cap × out_dim`: every member's full output (other modes).
    out_all: Vec<f32>,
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
        Self {
            cap,
            x: vec![0.0; cap * arch.in_dim],
            mw: MemberWork::new(arch, cap),
            acc: vec![0.0; cap * o],
            out_all: vec![0.0; arch.members * cap * arch.out_dim],
            bias_sum,
        }
    }

    fn load_inputs(&mut self, model: &EnsembleModel, obs: &[f64], act: &[f64], n: usize) {
        let (o, a) = (model.obs_dim, model.act_dim);
        for r in 0..n {
            model.norm.input(
                &obs[r * o..(r + 1) * o],
                &act[r * a..(r + 1) * a],
                &mut self.x[r * (o + a)..(r + 1) * (o + a)],
            );
        }
    }

    /// Every member's full output into `out_all`.
    fn all_members(&mut self, model: &EnsembleModel, n: usize) {
        let out = model.net.arch.out_dim;
        for m in 0..model.members() {
            forward_member(&model.net.layout, model.net.member(m), &self.x, n, &mut self.mw);
            let dst = &mut self.out_all[m * self.cap * out..][..n * out];
            dst.copy_from_slice(&self.mw.out[..n * out]);
        }
    }

    /// Next states of `n` rows. `picks[i]` is the member of row `i` (ts1, tsinf, sample) and
    /// `noise` holds `n × obs` standard normals (sample).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn predict(
        &mut self,
        model: &EnsembleModel,
        mode: Propagation,
        obs: &[f64],
        act: &[f64],
        next: &mut [f64],
        picks: &[u32],
        noise: &[f64],
    ) {
        let o = model.obs_dim;
        let n = obs.len() / o;
        assert!(n <= self.cap);
        self.load_inputs(model, obs, act, n);
        let layout = &model.net.layout;
        let last = *layout.last().expect("at least one layer");
        let members = model.members();
        match mode {
            Propagation::Mean => {
                // Only the mean head of the last layer: sum of members' H_m W_m[:, :obs].
                for m in 0..members {
                    let p = model.net.member(m);
                    forward_hidden(layout, p, &self.x, n, &mut self.mw);
                    let h: &[f32] = if layout.len() > 1 {
                        &self.mw.acts[layout.len() - 2]
                    } else {
                        &self.x
                    };
                    let w = view(&p[last.w..last.b], last.fan_in, last.fan_out).subcols(0, o);
                    matmul(
                        view_mut(&mut self.acc, n, o),
                        if m == 0 { Accum::Replace } else { Accum::Add },
                        view(h, n, last.fan_in),
                        w,
                        1.0f32,
                        Par::Seq,
                    );
                    zeroupper();
                }
                let inv = 1.0 / members as f32;
                for r in 0..n {
                    for j in 0..o {
                        let mu = (self.acc[r * o + j] + self.bias_sum[j]) * inv;
                        next[r * o + j] = obs[r * o + j] + model.norm.delta(j, mu);
                    }
                }
            }
            Propagation::Ts1 | Propagation::Tsinf | Propagation::Sample => {
                self.all_members(model, n);
                let out = last.fan_out;
                for r in 0..n {
                    let m = picks[r] as usize;
                    let row = &self.out_all[(m * self.cap + r) * out..][..out];
                    for j in 0..o {
                        let mut d = model.norm.delta(j, row[j]);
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
    pub(crate) fn disagreement(&mut self, model: &EnsembleModel, obs: &[f64], act: &[f64], dst: &mut [f64]) {
        let o = model.obs_dim;
        let n = obs.len() / o;
        let members = model.members();
        self.load_inputs(model, obs, act, n);
        self.all_members(model, n);
        let out = model.net.arch.out_dim;
        for (r, d) in dst[..n].iter_mut().enumerate() {
            if members < 2 {
                *d = 0.0;
                continue;
            }
            let mut total = 0.0f64;
            for j in 0..o {
                let mu = |m: usize| self.out_all[(m * self.cap + r) * out + j] as f64;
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
    chunks: Vec<ChunkWork>,
    picks: Vec<u32>,
    noise: Vec<f64>,
    assign: Vec<u32>,
}

impl<'m> Propagator<'m> {
    /// A propagator for at most `batch` rows per call.
    pub fn new(model: &'m EnsembleModel, batch: usize, mode: Propagation) -> Self {
        let n_chunks = batch.div_ceil(CHUNK);
        let members = model.members() as u32;
        Self {
            model,
            mode,
            batch,
            chunks: (0..n_chunks).map(|_| ChunkWork::new(model, CHUNK)).collect(),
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
        let (o, a) = (self.model.obs_dim, self.model.act_dim);
        let n = obs.len() / o;
        assert!(n <= self.batch && obs.len() == n * o && act.len() == n * a && next.len() == n * o);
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
        let (model, mode) = (self.model, self.mode);
        self.chunks
            .par_iter_mut()
            .zip(obs.par_chunks(CHUNK * o))
            .zip(act.par_chunks(CHUNK * a))
            .zip(next.par_chunks_mut(CHUNK * o))
            .zip(self.picks.par_chunks(CHUNK))
            .zip(self.noise.par_chunks(CHUNK * o))
            .for_each(|(((((w, s), ac), nx), pk), nz)| w.predict(model, mode, s, ac, nx, pk, nz));
    }

    /// Ensemble disagreement of each row into `dst (n)`: the mean, over unordered pairs of
    /// distinct members `p < q`, of `||mu_p - mu_q||^2 / obs_dim`, with `mu` the members'
    /// predicted means of the *normalised* state difference (so every state dimension weighs the
    /// same). Zero for a single member.
    #[track_caller]
    pub fn disagreement(&mut self, obs: &[f64], act: &[f64], dst: &mut [f64]) {
        let (o, a) = (self.model.obs_dim, self.model.act_dim);
        let n = obs.len() / o;
        assert!(n <= self.batch && obs.len() == n * o && act.len() == n * a && dst.len() == n);
        let model = self.model;
        self.chunks
            .par_iter_mut()
            .zip(obs.par_chunks(CHUNK * o))
            .zip(act.par_chunks(CHUNK * a))
            .zip(dst.par_chunks_mut(CHUNK))
            .for_each(|(((w, s), ac), d)| w.disagreement(model, s, ac, d));
    }
}

/// Closed-loop rollouts of `N` controllers on the model: row `i` of `params (N × n_params)` runs
/// from row `i` of `init (N × obs)` for `horizon` steps; actions are clipped to `[-1, 1]` as the
/// real environments do. Writes the final states into `final_obs (N × obs)` and, if given, every
/// state into `traj (N × (horizon + 1) × obs)`.
///
/// Chunk `c` of [`CHUNK`] rows draws its randomness from `task_rng(seed, c)`; each chunk runs
/// its whole rollout on one task (controller and model), so nothing synchronises per step.
///
/// # Panics
/// If the slices' lengths disagree with `N`, the controller and the model.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn rollout(
    model: &EnsembleModel,
    ctrl: &Controller,
    params: &[f64],
    init: &[f64],
    horizon: usize,
    mode: Propagation,
    seed: u64,
    final_obs: &mut [f64],
    traj: Option<&mut [f64]>,
) {
    let (o, a, np) = (model.obs_dim, model.act_dim, ctrl.n_params());
    assert_eq!((ctrl.obs_dim, ctrl.act_dim), (o, a));
    let n = init.len() / o;
    assert!(init.len() == n * o && params.len() == n * np && final_obs.len() == n * o);
    let tl = (horizon + 1) * o;
    let mut trajs: Vec<Option<&mut [f64]>> = match traj {
        Some(t) => {
            assert_eq!(t.len(), n * tl);
            t.chunks_mut(CHUNK * tl).map(Some).collect()
        }
        None => (0..n.div_ceil(CHUNK)).map(|_| None).collect(),
    };
    let members = model.members() as u32;
    trajs
        .par_iter_mut()
        .zip(final_obs.par_chunks_mut(CHUNK * o))
        .zip(init.par_chunks(CHUNK * o))
        .zip(params.par_chunks(CHUNK * np))
        .enumerate()
        .for_each(|(c, (((tr, fin), s0), pr))| {
            let rows = s0.len() / o;
            let mut rng = task_rng(seed, c as u64);
            let mut w = ChunkWork::new(model, rows);
            let mut s = s0.to_vec();
            let mut nx = vec![0.0; rows * o];
            let mut act = vec![0.0; rows * a];
            let mut picks: Vec<u32> = (0..rows).map(|_| rng.random_range(0..members)).collect();
            let mut noise = vec![0.0; if mode == Propagation::Sample { rows * o } else { 0 }];
            if let Some(t) = tr.as_deref_mut() {
                for r in 0..rows {
                    t[r * tl..r * tl + o].copy_from_slice(&s[r * o..(r + 1) * o]);
                }
            }
            for step in 0..horizon {
                ctrl.act_batch(pr, &s, &mut act);
                for x in &mut act {
                    *x = x.clamp(-1.0, 1.0);
                }
                if matches!(mode, Propagation::Ts1 | Propagation::Sample) {
                    for p in &mut picks {
                        *p = rng.random_range(0..members);
                    }
                }
                for z in &mut noise {
                    *z = StandardNormal.sample(&mut rng);
                }
                w.predict(model, mode, &s, &act, &mut nx, &picks, &noise);
                std::mem::swap(&mut s, &mut nx);
                if let Some(t) = tr.as_deref_mut() {
                    for r in 0..rows {
                        let off = r * tl + (step + 1) * o;
                        t[off..off + o].copy_from_slice(&s[r * o..(r + 1) * o]);
                    }
                }
            }
            fin.copy_from_slice(&s);
        });
}
