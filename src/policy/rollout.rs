//! Running controllers (or any action source) on an environment, recording the trajectory.

use rayon::prelude::*;

use super::Controller;
use crate::env::Env;

/// A batch of `n` trajectories in the layout `mbns rollout` writes.
///
/// `states` is `(n, horizon + 1, obs_dim)`: the reset state first, NaN after the last state
/// reached. `actions` is `(n, horizon, act_dim)`, NaN-padded. `lengths[i]` is the number of steps
/// taken. `params` is `(n, n_params)` (empty for open-loop sources), `bd` is `(n, bd_dim)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectories {
    pub n: usize,
    pub horizon: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub n_params: usize,
    pub bd_dim: usize,
    pub states: Vec<f64>,
    pub actions: Vec<f64>,
    pub lengths: Vec<usize>,
    pub params: Vec<f64>,
    pub bd: Vec<f64>,
}

impl Trajectories {
    /// `n` NaN-filled trajectories shaped for `env`.
    pub fn empty(env: &dyn Env, n: usize, n_params: usize) -> Self {
        let (h, o, a) = (env.horizon(), env.obs_dim(), env.act_dim());
        Self {
            n,
            horizon: h,
            obs_dim: o,
            act_dim: a,
            n_params,
            bd_dim: env.bd_dim(),
            states: vec![f64::NAN; n * (h + 1) * o],
            actions: vec![f64::NAN; n * h * a],
            lengths: vec![0; n],
            params: vec![0.0; n * n_params],
            bd: vec![f64::NAN; n * env.bd_dim()],
        }
    }

    /// States of trajectory `i`, `(horizon + 1) × obs_dim`, NaN-padded.
    pub fn states_of(&self, i: usize) -> &[f64] {
        let s = (self.horizon + 1) * self.obs_dim;
        &self.states[i * s..(i + 1) * s]
    }

    /// Actions of trajectory `i`, `horizon × act_dim`, NaN-padded.
    pub fn actions_of(&self, i: usize) -> &[f64] {
        let s = self.horizon * self.act_dim;
        &self.actions[i * s..(i + 1) * s]
    }

    /// Parameters of trajectory `i` (empty when open loop).
    pub fn params_of(&self, i: usize) -> &[f64] {
        &self.params[i * self.n_params..(i + 1) * self.n_params]
    }

    /// Descriptor of trajectory `i`.
    pub fn bd_of(&self, i: usize) -> &[f64] {
        &self.bd[i * self.bd_dim..(i + 1) * self.bd_dim]
    }

    /// The final state reached by trajectory `i`.
    pub fn final_state(&self, i: usize) -> &[f64] {
        let l = self.lengths[i];
        &self.states_of(i)[l * self.obs_dim..(l + 1) * self.obs_dim]
    }
}

/// Runs one episode of `env` from reset, asking `policy(t, obs, action)` for each action, and
/// records it into `states` (`(H+1) × obs_dim`) and `actions` (`H × act_dim`), which the caller
/// has NaN-filled. Actions are clipped to `[-1, 1]` before they are recorded and applied.
/// Returns the number of steps taken.
pub fn run_episode(
    env: &dyn Env,
    mut policy: impl FnMut(usize, &[f64], &mut [f64]),
    states: &mut [f64],
    actions: &mut [f64],
) -> usize {
    let (o, a, h) = (env.obs_dim(), env.act_dim(), env.horizon());
    debug_assert_eq!(states.len(), (h + 1) * o);
    debug_assert_eq!(actions.len(), h * a);
    let mut ep = env.episode();
    ep.reset(&mut states[..o]);
    for t in 0..h {
        let (past, future) = states.split_at_mut((t + 1) * o);
        let obs = &past[t * o..];
        let act = &mut actions[t * a..(t + 1) * a];
        policy(t, obs, act);
        for x in act.iter_mut() {
            *x = x.clamp(-1.0, 1.0);
        }
        let done = ep.step(act, &mut future[..o]);
        if done {
            return t + 1;
        }
    }
    h
}

/// Rolls out every row of `params` (`n × n_params`) closed loop on `env`, in parallel.
///
/// Each row is independent and written to its own slice, so the result is bit-identical for any
/// number of threads.
pub fn rollout(env: &dyn Env, params: &[f64]) -> Trajectories {
    let ctrl = Controller::new(env.obs_dim(), env.act_dim());
    let p = ctrl.n_params();
    let n = params.len() / p;
    assert_eq!(params.len(), n * p, "params must be n × {p}");
    let mut tr = Trajectories::empty(env, n, p);
    tr.params.copy_from_slice(params);
    fill(env, &mut tr, |i, t, obs, act| {
        let _ = t;
        ctrl.act(&params[i * p..(i + 1) * p], obs, act)
    });
    tr
}

/// Rolls out `n` open-loop action sequences (`n × horizon × act_dim`) on `env`, in parallel.
pub fn rollout_actions(env: &dyn Env, action_seqs: &[f64], n: usize) -> Trajectories {
    let (h, a) = (env.horizon(), env.act_dim());
    assert_eq!(action_seqs.len(), n * h * a);
    let mut tr = Trajectories::empty(env, n, 0);
    fill(env, &mut tr, |i, t, _obs, act| {
        let off = (i * h + t) * a;
        act.copy_from_slice(&action_seqs[off..off + a]);
    });
    tr
}

/// Runs trajectory `i` of `tr` with `policy(i, t, obs, action)`, all rows in parallel, and fills
/// states, actions, lengths and descriptors.
pub fn fill(env: &dyn Env, tr: &mut Trajectories, policy: impl Fn(usize, usize, &[f64], &mut [f64]) + Sync) {
    let (h, o, a, b) = (tr.horizon, tr.obs_dim, tr.act_dim, tr.bd_dim);
    tr.states
        .par_chunks_mut((h + 1) * o)
        .zip(tr.actions.par_chunks_mut(h * a))
        .zip(tr.lengths.par_iter_mut())
        .zip(tr.bd.par_chunks_mut(b))
        .enumerate()
        .for_each(|(i, (((st, ac), len), bd))| {
            *len = run_episode(env, |t, obs, act| policy(i, t, obs, act), st, ac);
            env.descriptor(&st[*len * o..(*len + 1) * o], bd);
        });
}
