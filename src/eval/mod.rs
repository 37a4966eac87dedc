//! The study's prediction errors: how well a dynamics model predicts real trajectories of
//! controllers, when the controller runs closed loop on the model's own predictions.
//!
//! For a test trajectory `s_0..s_T` of controller `pi`:
//! - n-step error (n = 1, 20): from every real `s_t` with `t + n <= T`, run `pi` on the model for
//!   `n` steps; the per-dimension absolute error `|s_hat_{t+n} - s_{t+n}|`, pooled over dimensions,
//!   start times and trajectories.
//! - full-horizon error: one rollout from `s_0` for `T` steps; the Euclidean norm of
//!   `s_hat_T - s_T`, one value per trajectory.
//!
//! All start states of all trajectories, and the full-horizon rollouts with them, stream through
//! the model as one batch (see [`prediction_errors`]).

pub mod coverage;

use rayon::prelude::*;

use crate::data::TestTrajectories;
use crate::policy::Controller;
use crate::{Error, Result};

/// A dynamics model that rolls controllers out closed loop on its own predictions.
pub trait ClosedLoop {
    fn obs_dim(&self) -> usize;
    fn act_dim(&self) -> usize;
    /// Rolls out row `b` of `params` (`B × P`) from row `b` of `init` (`B × obs`) for `steps`
    /// steps, writing every state, the initial one first, into `traj` (`B × (steps+1) × obs`).
    /// `prev`: the real step before each start state (`s_{t-1}`, `a_{t-1}`), for a model that
    /// reads it ([`ClosedLoop::uses_history`]); `None`: every start is an episode's first state.
    fn rollout(
        &self,
        params: &[f64],
        init: &[f64],
        prev: crate::model::BatchPrev,
        steps: usize,
        traj: &mut [f64],
    );
    /// Whether the model reads the step before the current one (then the errors pass `prev`).
    fn uses_history(&self) -> bool {
        false
    }
    /// A one-step predictor for up to `cap` rows, if this model's rollouts are deterministic and
    /// a row's prediction depends on that row alone: then rollouts of different start states and
    /// lengths can share one batch (see [`prediction_errors`]). `None` (the default): every
    /// horizon is rolled out on its own through [`ClosedLoop::rollout`].
    fn row_stepper(&self, _cap: usize) -> Option<Box<dyn RowStepper + '_>> {
        None
    }
}

/// One model step of a batch of independent rows.
pub trait RowStepper: Send {
    /// Next states `next (n × obs)` of `obs (n × obs)` under `act (n × act)`, `n <= cap`;
    /// `prev`: each row's step before (`n × obs`, `n × act`), given when the model
    /// [uses history](ClosedLoop::uses_history).
    fn step(&mut self, obs: &[f64], act: &[f64], prev: crate::model::BatchPrev, next: &mut [f64]);
}

/// The ensemble's `mean` propagation with a workspace allocated once.
struct MeanStepper<'m> {
    prop: crate::model::Propagator<'m>,
    rng: crate::rng::Rng,
}

impl RowStepper for MeanStepper<'_> {
    fn step(&mut self, obs: &[f64], act: &[f64], prev: crate::model::BatchPrev, next: &mut [f64]) {
        self.prop.step_after(obs, act, prev, next, &mut self.rng);
    }
}

/// The ensemble as a [`ClosedLoop`] model, propagating with `mode`.
pub struct ModelClosedLoop<'m> {
    model: &'m crate::model::EnsembleModel,
    mode: crate::model::Propagation,
    seed: u64,
}

impl<'m> ModelClosedLoop<'m> {
    /// Rollouts on `model`; `seed` feeds the stochastic propagation modes.
    pub fn new(model: &'m crate::model::EnsembleModel, mode: crate::model::Propagation, seed: u64) -> Self {
        Self { model, mode, seed }
    }
}

impl ClosedLoop for ModelClosedLoop<'_> {
    fn obs_dim(&self) -> usize {
        self.model.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.model.act_dim
    }
    fn rollout(
        &self,
        params: &[f64],
        init: &[f64],
        prev: crate::model::BatchPrev,
        steps: usize,
        traj: &mut [f64],
    ) {
        let ctrl = Controller::new(self.model.obs_dim, self.model.act_dim);
        let mut fin = vec![0.0; init.len()];
        let spec = crate::model::RolloutSpec::new(&ctrl, params, init, steps)
            .with_mode(self.mode, self.seed)
            .with_prev(prev);
        crate::model::rollout(self.model, &spec, &mut fin, Some(traj));
    }
    fn uses_history(&self) -> bool {
        self.model.norm.history
    }
    /// `mean` only: it draws nothing, and each row's prediction is the same whatever rows share
    /// its batch (propagate.rs: chunking and the kernels' orientation do not change a row's
    /// bits), so the batched path gives the bits [`crate::model::rollout`] gives. With history,
    /// each row carries its own step before, as the per-horizon path passes it.
    fn row_stepper(&self, cap: usize) -> Option<Box<dyn RowStepper + '_>> {
        (self.mode == crate::model::Propagation::Mean).then(|| {
            Box::new(MeanStepper {
                prop: crate::model::Propagator::new(self.model, cap, self.mode),
                rng: crate::rng::rng(self.seed),
            }) as Box<dyn RowStepper + '_>
        })
    }
}

/// Mean, standard deviation (population), median and count of a sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stats {
    pub mean: f64,
    pub std: f64,
    pub median: f64,
    pub count: usize,
}

impl Stats {
    /// Statistics of `xs` (NaN if empty). Summed in order, so the result is reproducible.
    pub fn of(xs: &[f64]) -> Self {
        let n = xs.len();
        if n == 0 {
            return Self {
                mean: f64::NAN,
                std: f64::NAN,
                median: f64::NAN,
                count: 0,
            };
        }
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        let mut v = xs.to_vec();
        v.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        Self {
            mean,
            std: var.sqrt(),
            median,
            count: n,
        }
    }
}

/// Errors at one horizon.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HorizonError {
    /// `"1"`, `"20"` or `"full"`.
    pub horizon: String,
    /// Over every pooled value (absolute per-dimension errors for n-step, norms for full).
    pub stats: Stats,
    /// Mean absolute error per state dimension.
    pub per_dim: Vec<f64>,
}

/// Everything `mbns eval` reports.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionErrors {
    pub horizons: Vec<HorizonError>,
    pub trajectories: usize,
    /// Mean over trajectories of `|s_hat_t - s_t|` (Euclidean) along the full-horizon rollout, for
    /// `t = 0..=T_max`; NaN where no trajectory is that long.
    pub along: Vec<f64>,
    /// Per-trajectory full-horizon errors.
    pub full_per_trajectory: Vec<f64>,
}

impl PredictionErrors {
    /// The `--json` form: `{"horizons": [{"horizon", "mean", "std", "median"}...], "trajectories": N}`.
    pub fn to_json(&self) -> serde_json::Value {
        let hs: Vec<_> = self
            .horizons
            .iter()
            .map(|h| {
                serde_json::json!({
                    "horizon": h.horizon, "mean": h.stats.mean, "std": h.stats.std,
                    "median": h.stats.median, "count": h.stats.count,
                })
            })
            .collect();
        serde_json::json!({"horizons": hs, "trajectories": self.trajectories})
    }
}

/// Largest batch of rollouts sent through the model at once (bounds memory, not results).
const MAX_BATCH: usize = 8192;

/// Rows per controller task of the batched path (as in [`crate::model::rollout`]).
const CTRL_ROWS: usize = 32;

/// The study's prediction errors of `model` on `test`, at horizons `ns` (e.g. `[1, 20]`) and full.
///
/// With a [`ClosedLoop::row_stepper`], every start state is one rollout as long as the longest
/// horizon it serves (from `s_0`: the full horizon, which also gives its n-step predictions), and
/// all of them stream through one batch: a finished row takes the next start in its place, so
/// the full-horizon rollouts run alongside the n-step ones instead of as a thin batch of their
/// own. The errors are the same bits as rolling every horizon out separately.
pub fn prediction_errors(
    model: &dyn ClosedLoop,
    test: &TestTrajectories,
    ns: &[usize],
) -> Result<PredictionErrors> {
    let (o, a) = (model.obs_dim(), model.act_dim());
    if test.n == 0 {
        return Err(Error::invalid("trajectories", "no trajectories to evaluate on"));
    }
    if test.obs_dim != o {
        return Err(Error::invalid(
            "trajectories",
            format!(
                "states have {} dimensions but the model predicts {o}",
                test.obs_dim
            ),
        ));
    }
    let ctrl = Controller::new(o, a);
    if test.n_params != ctrl.n_params() {
        return Err(Error::invalid(
            "trajectories",
            format!(
                "params have {} columns but the controller has {}",
                test.n_params,
                ctrl.n_params()
            ),
        ));
    }
    let t_max = test.steps.iter().copied().max().unwrap_or(0);
    // A 0-step horizon has nothing to step (its prediction is the start state): the per-horizon
    // path handles it.
    let batched = if ns.contains(&0) {
        None
    } else {
        let jobs = Jobs::new(test, ns);
        model.row_stepper(jobs.cap()).map(|st| (jobs, st))
    };
    let (preds, traj) = match batched {
        Some((jobs, mut st)) => {
            let history = model.uses_history();
            stream(&ctrl, st.as_mut(), history, test, ns, &jobs, t_max)
        }
        None => per_horizon(model, test, ns, t_max),
    };
    let mut horizons: Vec<HorizonError> = ns
        .iter()
        .zip(&preds)
        .map(|(&n, p)| nstep_error(test, n, p))
        .collect();
    let (full, along, full_per_trajectory) = full_error(test, t_max, &traj);
    horizons.push(full);
    Ok(PredictionErrors {
        horizons,
        trajectories: test.n,
        along,
        full_per_trajectory,
    })
}

/// Every `(trajectory, start time)` with `t + n <= T`, in order.
fn starts(test: &TestTrajectories, n: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
    (0..test.n).flat_map(move |i| {
        // Checked: a horizon near usize::MAX must select nothing, not wrap around.
        (0..=test.steps[i])
            .filter(move |&t| t.checked_add(n).is_some_and(|end| end <= test.steps[i]))
            .map(move |t| (i, t))
    })
}

/// Rolls every horizon out on its own: the n-step predictions (`starts × obs` per horizon, in
/// the order of [`starts`]) and the full-horizon trajectories (`n × (t_max + 1) × obs`).
fn per_horizon(
    model: &dyn ClosedLoop,
    test: &TestTrajectories,
    ns: &[usize],
    t_max: usize,
) -> (Vec<Vec<f64>>, Vec<f64>) {
    let (o, a) = (test.obs_dim, model.act_dim());
    let ctrl = Controller::new(o, a);
    let mut preds = vec![];
    for &n in ns {
        let starts: Vec<(usize, usize)> = starts(test, n).collect();
        let mut pred = Vec::with_capacity(starts.len() * o);
        let history = model.uses_history();
        for chunk in starts.chunks(MAX_BATCH) {
            let mut start = Vec::with_capacity(chunk.len() * o);
            let mut params = Vec::with_capacity(chunk.len() * test.n_params);
            let (mut ps, mut pa) = (vec![], vec![]);
            let (mut act, mut s_prev) = (vec![0.0; a], vec![0.0; o]);
            for &(i, t) in chunk {
                let st = test.states_of(i);
                start.extend_from_slice(&st[t * o..(t + 1) * o]);
                params.extend_from_slice(test.params_of(i));
                if history {
                    real_prev(&ctrl, test, i, t, &mut s_prev, &mut act);
                    ps.extend_from_slice(&s_prev);
                    pa.extend_from_slice(&act);
                }
            }
            let prev = history.then_some((&ps[..], &pa[..]));
            let mut traj = vec![0.0; chunk.len() * (n + 1) * o];
            model.rollout(&params, &start, prev, n, &mut traj);
            for b in 0..chunk.len() {
                pred.extend_from_slice(&traj[(b * (n + 1) + n) * o..(b * (n + 1) + n + 1) * o]);
            }
        }
        preds.push(pred);
    }
    // Full horizon: every trajectory from its reset state for the longest length.
    let mut start = Vec::with_capacity(test.n * o);
    for i in 0..test.n {
        start.extend_from_slice(&test.states_of(i)[..o]);
    }
    let mut traj = vec![0.0; test.n * (t_max + 1) * o];
    model.rollout(&test.params, &start, None, t_max, &mut traj);
    (preds, traj)
}

/// The rollouts of the batched path: one per start state that some horizon needs.
struct Jobs {
    /// `(trajectory, start time, steps)`, longest first.
    list: Vec<(usize, usize, usize)>,
    /// Row-steps of all of them.
    work: usize,
}

impl Jobs {
    fn new(test: &TestTrajectories, ns: &[usize]) -> Self {
        let mut list = Vec::new();
        for i in 0..test.n {
            let len = test.steps[i];
            for t in 0..len {
                // From s_0 the full horizon (at least every n-step horizon that fits); elsewhere
                // the longest horizon that fits.
                let h = if t == 0 {
                    len
                } else {
                    ns.iter()
                        .copied()
                        .filter(|&n| t.checked_add(n).is_some_and(|end| end <= len))
                        .max()
                        .unwrap_or(0)
                };
                if h > 0 {
                    list.push((i, t, h));
                }
            }
        }
        // Longest first, so that no long rollout is left running alone at the end.
        list.sort_by_key(|&(i, t, h)| (std::cmp::Reverse(h), i, t));
        let work = list.iter().map(|j| j.2).sum();
        Self { list, work }
    }

    /// Rows per batch: enough for the work to take about as many steps as the longest rollout
    /// (more would leave it running alone), whole rollout chunks, at most [`MAX_BATCH`].
    fn cap(&self) -> usize {
        let longest = self.list.first().map_or(1, |j| j.2);
        let rows = self.work.div_ceil(longest).max(1);
        rows.next_multiple_of(crate::model::propagate::CHUNK)
            .min(MAX_BATCH)
            .min(self.list.len().max(1))
    }
}

/// The real step before start `t` of trajectory `i`, into `ps (obs)` and `pa (act)`: `s_{t-1}`
/// and the controller's clipped action there; at `t = 0` the reset stands in (`s_0`, no action),
/// as in training and in [`crate::model::rollout`].
fn real_prev(ctrl: &Controller, test: &TestTrajectories, i: usize, t: usize, ps: &mut [f64], pa: &mut [f64]) {
    let (o, st) = (test.obs_dim, test.states_of(i));
    let p = t.saturating_sub(1);
    ps.copy_from_slice(&st[p * o..(p + 1) * o]);
    if t == 0 {
        pa.fill(0.0);
    } else {
        ctrl.act(test.params_of(i), &st[p * o..(p + 1) * o], pa);
        pa.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
    }
}

/// The batched path: every job of `jobs` streamed through `cap` rows of `st`; returns what
/// [`per_horizon`] returns, the same bits when the rows are independent. With `history`, each
/// row carries its step before: the real one at its start, then its own last step.
#[allow(clippy::too_many_arguments)]
fn stream(
    ctrl: &Controller,
    st: &mut dyn RowStepper,
    history: bool,
    test: &TestTrajectories,
    ns: &[usize],
    jobs: &Jobs,
    t_max: usize,
) -> (Vec<Vec<f64>>, Vec<f64>) {
    let (o, a, np) = (ctrl.obs_dim, ctrl.act_dim, ctrl.n_params());
    let tl = (t_max + 1) * o;
    // Where start (i, t) of horizon h goes: offset[h][i] + t (the order of `starts`).
    let offsets: Vec<Vec<usize>> = ns
        .iter()
        .map(|&n| {
            let mut acc = 0;
            (0..test.n)
                .map(|i| {
                    let here = acc;
                    acc += (test.steps[i] + 1).saturating_sub(n);
                    here
                })
                .collect()
        })
        .collect();
    let mut preds: Vec<Vec<f64>> = ns
        .iter()
        .map(|&n| vec![0.0; starts(test, n).count() * o])
        .collect();
    let mut traj = vec![0.0; test.n * tl];
    for i in 0..test.n {
        traj[i * tl..i * tl + o].copy_from_slice(&test.states_of(i)[..o]);
    }
    let cap = jobs.cap();
    let mut obs = vec![0.0; cap * o];
    let mut next = vec![0.0; cap * o];
    let mut act = vec![0.0; cap * a];
    let mut params = vec![0.0; cap * np];
    let (hs, ha) = if history { (cap * o, cap * a) } else { (0, 0) };
    let (mut ps, mut pa) = (vec![0.0; hs], vec![0.0; ha]);
    // Per row: (job, steps done).
    let mut rows: Vec<(usize, usize)> = Vec::with_capacity(cap);
    let mut queued = 0;
    let load = |r: usize, j: usize, obs: &mut [f64], params: &mut [f64], ps: &mut [f64], pa: &mut [f64]| {
        let (i, t, _) = jobs.list[j];
        obs[r * o..(r + 1) * o].copy_from_slice(&test.states_of(i)[t * o..(t + 1) * o]);
        params[r * np..(r + 1) * np].copy_from_slice(test.params_of(i));
        if history {
            real_prev(
                ctrl,
                test,
                i,
                t,
                &mut ps[r * o..(r + 1) * o],
                &mut pa[r * a..(r + 1) * a],
            );
        }
    };
    while queued < jobs.list.len().min(cap) {
        load(queued, queued, &mut obs, &mut params, &mut ps, &mut pa);
        rows.push((queued, 0));
        queued += 1;
    }
    let body = || {
        while !rows.is_empty() {
            let n = rows.len();
            act[..n * a]
                .par_chunks_mut(CTRL_ROWS * a)
                .zip(obs[..n * o].par_chunks(CTRL_ROWS * o))
                .zip(params[..n * np].par_chunks(CTRL_ROWS * np))
                .for_each(|((ac, s), pr)| {
                    ctrl.act_batch(pr, s, ac);
                    for x in ac {
                        *x = x.clamp(-1.0, 1.0);
                    }
                });
            let prev = history.then(|| (&ps[..n * o], &pa[..n * a]));
            st.step(&obs[..n * o], &act[..n * a], prev, &mut next[..n * o]);
            if history {
                // Each row's step just taken is its step before the next one.
                ps[..n * o].copy_from_slice(&obs[..n * o]);
                pa[..n * a].copy_from_slice(&act[..n * a]);
            }
            std::mem::swap(&mut obs, &mut next);
            // Record, then refill finished rows from the queue; rows left empty are compacted.
            let mut live = 0;
            for r in 0..n {
                let (j, k) = rows[r];
                let (i, t, h) = jobs.list[j];
                let k = k + 1;
                let s = &obs[r * o..(r + 1) * o];
                for (hi, &nh) in ns.iter().enumerate() {
                    if nh == k {
                        let at = (offsets[hi][i] + t) * o;
                        preds[hi][at..at + o].copy_from_slice(s);
                    }
                }
                if t == 0 {
                    traj[i * tl + k * o..i * tl + (k + 1) * o].copy_from_slice(s);
                }
                let keep = if k < h {
                    Some((j, k))
                } else if queued < jobs.list.len() {
                    load(r, queued, &mut obs, &mut params, &mut ps, &mut pa);
                    queued += 1;
                    Some((queued - 1, 0))
                } else {
                    None
                };
                if let Some(state) = keep {
                    if live != r {
                        obs.copy_within(r * o..(r + 1) * o, live * o);
                        params.copy_within(r * np..(r + 1) * np, live * np);
                        if history {
                            ps.copy_within(r * o..(r + 1) * o, live * o);
                            pa.copy_within(r * a..(r + 1) * a, live * a);
                        }
                    }
                    rows[live] = state;
                    live += 1;
                }
            }
            rows.truncate(live);
        }
    };
    // On a pool thread, so that the per-step fork-joins are cheap.
    rayon::join(body, || ());
    (preds, traj)
}

/// The n-step error from the predictions of every start (in the order of [`starts`]).
fn nstep_error(test: &TestTrajectories, n: usize, pred: &[f64]) -> HorizonError {
    let o = test.obs_dim;
    let mut abs = Vec::with_capacity(pred.len());
    let mut per_dim = vec![0.0; o];
    let mut count = 0usize;
    for ((i, t), p) in starts(test, n).zip(pred.chunks_exact(o)) {
        let real = &test.states_of(i)[(t + n) * o..(t + n + 1) * o];
        for d in 0..o {
            let e = (p[d] - real[d]).abs();
            abs.push(e);
            per_dim[d] += e;
        }
        count += 1;
    }
    let count = count.max(1) as f64;
    per_dim.iter_mut().for_each(|x| *x /= count);
    HorizonError {
        horizon: n.to_string(),
        stats: Stats::of(&abs),
        per_dim,
    }
}

/// The full-horizon error, the mean error along the rollouts and each trajectory's final error,
/// from the full-horizon rollouts `traj (n × (t_max + 1) × obs)`.
fn full_error(test: &TestTrajectories, t_max: usize, traj: &[f64]) -> (HorizonError, Vec<f64>, Vec<f64>) {
    let o = test.obs_dim;
    let mut full = vec![f64::NAN; test.n];
    let mut full_dim = vec![0.0; o];
    let mut along_sum = vec![0.0; t_max + 1];
    let mut along_cnt = vec![0usize; t_max + 1];
    along_cnt[0] = test.n;
    for b in 0..test.n {
        for k in 1..=test.steps[b] {
            let s = &traj[(b * (t_max + 1) + k) * o..(b * (t_max + 1) + k + 1) * o];
            let real = &test.states_of(b)[k * o..(k + 1) * o];
            let norm = s
                .iter()
                .zip(real)
                .map(|(p, r)| (p - r) * (p - r))
                .sum::<f64>()
                .sqrt();
            along_sum[k] += norm;
            along_cnt[k] += 1;
            if k == test.steps[b] {
                full[b] = norm;
                for d in 0..o {
                    full_dim[d] += (s[d] - real[d]).abs();
                }
            }
        }
    }
    for (i, f) in full.iter_mut().enumerate() {
        if test.steps[i] == 0 {
            *f = 0.0;
        }
    }
    full_dim.iter_mut().for_each(|x| *x /= test.n.max(1) as f64);
    let along = along_sum
        .iter()
        .zip(&along_cnt)
        .map(|(s, &c)| if c > 0 { s / c as f64 } else { f64::NAN })
        .collect();
    let h = HorizonError {
        horizon: "full".into(),
        stats: Stats::of(&full),
        per_dim: full_dim,
    };
    (h, along, full)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `s' = s + c*a[0]` in every dimension (a simple deterministic system), optionally biased.
    struct Drift {
        o: usize,
        a: usize,
        bias: f64,
    }
    impl Drift {
        fn step(&self, obs: &[f64], act: &[f64], next: &mut [f64]) {
            for i in 0..obs.len() / self.o {
                for d in 0..self.o {
                    next[i * self.o + d] = obs[i * self.o + d] + 0.1 * act[i * self.a] + self.bias;
                }
            }
        }
    }

    impl ClosedLoop for Drift {
        fn obs_dim(&self) -> usize {
            self.o
        }
        fn act_dim(&self) -> usize {
            self.a
        }
        fn rollout(
            &self,
            params: &[f64],
            init: &[f64],
            _prev: crate::model::BatchPrev,
            steps: usize,
            traj: &mut [f64],
        ) {
            let ctrl = Controller::new(self.o, self.a);
            let p = ctrl.n_params();
            for (b, s0) in init.chunks_exact(self.o).enumerate() {
                let t = &mut traj[b * (steps + 1) * self.o..(b + 1) * (steps + 1) * self.o];
                t[..self.o].copy_from_slice(s0);
                let mut act = vec![0.0; self.a];
                for k in 0..steps {
                    let (past, fut) = t.split_at_mut((k + 1) * self.o);
                    let s = &past[k * self.o..];
                    ctrl.act(&params[b * p..(b + 1) * p], s, &mut act);
                    self.step(s, &act, &mut fut[..self.o]);
                }
            }
        }
    }

    fn test_set(model: &Drift, lens: &[usize]) -> TestTrajectories {
        let ctrl = Controller::new(model.o, model.a);
        let p = ctrl.n_params();
        let slots = 31;
        let n = lens.len();
        let params: Vec<f64> = (0..n * p)
            .map(|i| ((i * 7919) % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let mut states = vec![f64::NAN; n * slots * model.o];
        let truth = Drift { bias: 0.0, ..*model };
        for (i, &len) in lens.iter().enumerate() {
            let mut s = vec![0.5; model.o];
            let base = i * slots * model.o;
            states[base..base + model.o].copy_from_slice(&s);
            for t in 0..len {
                let mut act = vec![0.0; model.a];
                ctrl.act(&params[i * p..(i + 1) * p], &s, &mut act);
                let mut nx = vec![0.0; model.o];
                truth.step(&s, &act, &mut nx);
                s = nx;
                states[base + (t + 1) * model.o..base + (t + 2) * model.o].copy_from_slice(&s);
            }
        }
        TestTrajectories {
            n,
            n_params: p,
            slots,
            obs_dim: model.o,
            params,
            states,
            steps: lens.to_vec(),
        }
    }

    #[test]
    fn a_perfect_model_has_zero_error() {
        let m = Drift {
            o: 3,
            a: 2,
            bias: 0.0,
        };
        let t = test_set(&m, &[30, 25, 7]);
        let e = prediction_errors(&m, &t, &[1, 20]).unwrap();
        assert_eq!(e.horizons.len(), 3);
        for h in &e.horizons {
            assert_eq!(h.stats.mean, 0.0, "{}", h.horizon);
        }
        // 1-step: (30 + 25 + 7) starts × 3 dims; 20-step: (11 + 6 + 0) starts × 3 dims.
        assert_eq!(e.horizons[0].stats.count, 62 * 3);
        assert_eq!(e.horizons[1].stats.count, 17 * 3);
        assert_eq!(e.horizons[2].stats.count, 3);
    }

    #[test]
    fn a_biased_model_has_the_expected_errors() {
        // The model adds a constant bias b to the true next state. From a real state the
        // controller sees the true state, so the 1-step error is exactly b in every dimension.
        let b = 1e-3;
        let m = Drift { o: 2, a: 1, bias: b };
        let t = test_set(&m, &[30]);
        let e = prediction_errors(&m, &t, &[1]).unwrap();
        // One step from a real state: the error is exactly the bias (to round-off).
        assert!(
            (e.horizons[0].stats.mean - b).abs() < 1e-12,
            "{:?}",
            e.horizons[0]
        );
        assert!(e.horizons[0].stats.std < 1e-12);
        // Along the full rollout the error grows from 0.
        assert_eq!(e.along[0], 0.0);
        assert!(e.along[30] > e.along[1]);
    }

    /// Predicts `s + (s - s_prev)` (constant speed) and checks the step before it is given: the
    /// real previous state with the controller's clipped action there, or the reset's stand-in.
    struct ConstantSpeed {
        o: usize,
        a: usize,
    }
    impl ClosedLoop for ConstantSpeed {
        fn obs_dim(&self) -> usize {
            self.o
        }
        fn act_dim(&self) -> usize {
            self.a
        }
        fn uses_history(&self) -> bool {
            true
        }
        fn rollout(
            &self,
            params: &[f64],
            init: &[f64],
            prev: crate::model::BatchPrev,
            steps: usize,
            traj: &mut [f64],
        ) {
            let (o, a) = (self.o, self.a);
            let ctrl = Controller::new(o, a);
            let p = ctrl.n_params();
            let n = init.len() / o;
            let (ps, pa) = prev.unwrap_or((init, &[]));
            for b in 0..n {
                let (s0, p0) = (&init[b * o..(b + 1) * o], &ps[b * o..(b + 1) * o]);
                if !pa.is_empty() {
                    let mut want = vec![0.0; a];
                    if s0 != p0 {
                        ctrl.act(&params[b * p..(b + 1) * p], p0, &mut want);
                        want.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
                    }
                    assert_eq!(&pa[b * a..(b + 1) * a], &want[..], "row {b}");
                }
                let t = &mut traj[b * (steps + 1) * o..(b + 1) * (steps + 1) * o];
                t[..o].copy_from_slice(s0);
                let mut last = p0.to_vec();
                for k in 0..steps {
                    for d in 0..o {
                        let (cur, before) = (t[k * o + d], last[d]);
                        t[(k + 1) * o + d] = 2.0 * cur - before;
                        last[d] = cur;
                    }
                }
            }
        }
    }

    #[test]
    fn n_step_errors_give_a_history_model_the_real_step_before() {
        let (o, a) = (2, 1);
        let m = ConstantSpeed { o, a };
        let ctrl = Controller::new(o, a);
        let p = ctrl.n_params();
        let (slots, len, c) = (31, 30, 0.01);
        let params: Vec<f64> = (0..2 * p)
            .map(|i| ((i * 7919) % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let mut states = vec![f64::NAN; 2 * slots * o];
        for i in 0..2 {
            for t in 0..=len {
                for d in 0..o {
                    states[(i * slots + t) * o + d] = 0.5 + c * t as f64;
                }
            }
        }
        let test = TestTrajectories {
            n: 2,
            n_params: p,
            slots,
            obs_dim: o,
            params,
            states,
            steps: vec![len, len],
        };
        let e = prediction_errors(&m, &test, &[1, 20]).unwrap();
        // Only the starts at t = 0 (no speed yet known) miss, by c per dimension.
        let one = &e.horizons[0].stats;
        assert!((one.mean - c / len as f64).abs() < 1e-12, "{one:?}");
        let twenty = &e.horizons[1].stats;
        assert!((twenty.mean - 20.0 * c / 11.0).abs() < 1e-12, "{twenty:?}");
    }

    #[test]
    fn stats_by_hand() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 10.0]);
        assert_eq!(s.mean, 4.0);
        assert_eq!(s.median, 2.5);
        assert!((s.std - (12.5f64).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn wrong_width_is_an_error() {
        let m = Drift {
            o: 3,
            a: 2,
            bias: 0.0,
        };
        let t = test_set(&m, &[5]);
        let other = Drift {
            o: 4,
            a: 2,
            bias: 0.0,
        };
        assert!(prediction_errors(&other, &t, &[1]).is_err());
    }
}
