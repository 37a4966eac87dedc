//! Evaluation on the learned model: the whole offspring batch advances together through the
//! ensemble (one matmul per layer per step for all offspring × members), controllers batched too.
//!
//! Rollouts run the full horizon from the environment's reset state; the descriptor is the
//! environment's descriptor of the predicted final state. A diverged prediction (non-finite or out
//! of the descriptor bounds) is clamped into the bounds so the novelty stays defined.

use rayon::prelude::*;

use super::evaluator::{Evaluation, Evaluator, MemberDescriptors};
use super::novelty::Aggregation;
use crate::env::Env;
use crate::model::{Ensemble, EnsembleModel, Propagation, rollout};
use crate::policy::{Controller, Trajectories};
use crate::rng::derive_seed;
use crate::{Error, Result};

/// Evaluates controllers on an [`EnsembleModel`] instead of the real environment.
pub struct ModelEvaluator<'a> {
    model: &'a EnsembleModel,
    env: &'a dyn Env,
    mode: Propagation,
    /// Single-member models, built only when per-member descriptors are asked for.
    members: Vec<EnsembleModel>,
    seed: u64,
    calls: u64,
    model_steps: u64,
    name: String,
}

impl<'a> ModelEvaluator<'a> {
    /// An evaluator on `model`, trained for `env` (checked). With an aggregation other than
    /// `mean-prediction`, each member is also rolled out alone for its own descriptors.
    pub fn new(
        model: &'a EnsembleModel,
        env: &'a dyn Env,
        mode: Propagation,
        aggregation: Aggregation,
        seed: u64,
    ) -> Result<Self> {
        if model.env != env.name() || model.obs_dim != env.obs_dim() || model.act_dim != env.act_dim() {
            return Err(Error::invalid(
                "model",
                format!(
                    "trained for '{}' ({} obs, {} act), not for '{}' ({} obs, {} act)",
                    model.env,
                    model.obs_dim,
                    model.act_dim,
                    env.name(),
                    env.obs_dim(),
                    env.act_dim()
                ),
            ));
        }
        let members = if aggregation == Aggregation::MeanPrediction {
            vec![]
        } else {
            (0..model.members()).map(|m| single_member(model, m)).collect()
        };
        Ok(Self {
            model,
            env,
            mode,
            members,
            seed,
            calls: 0,
            model_steps: 0,
            name: format!("model:{}", env.name()),
        })
    }

    /// Model steps taken so far (rollouts × horizon, members not counted).
    pub fn model_steps(&self) -> u64 {
        self.model_steps
    }
}

/// Member `m` of `model` as a one-member model (its mean is that member's prediction).
fn single_member(model: &EnsembleModel, m: usize) -> EnsembleModel {
    let mut arch = model.net.arch.clone();
    arch.members = 1;
    let net = Ensemble::from_params(arch, model.net.member(m).to_vec()).expect("one member's parameters");
    EnsembleModel { net, ..model.clone() }
}

fn clamp_bd(bd: &mut [f64], bounds: &[[f64; 2]]) {
    for (x, [lo, hi]) in bd.iter_mut().zip(bounds) {
        *x = if x.is_finite() { x.clamp(*lo, *hi) } else { *lo };
    }
}

impl Evaluator for ModelEvaluator<'_> {
    fn evaluate(&mut self, params: &[f64]) -> Result<Evaluation> {
        let env = self.env;
        let ctrl = Controller::new(env.obs_dim(), env.act_dim());
        let p = ctrl.n_params();
        if !params.len().is_multiple_of(p) {
            return Err(Error::invalid(
                "evaluator params",
                format!("not a multiple of {p}"),
            ));
        }
        let n = params.len() / p;
        let (h, o, a, d) = (env.horizon(), env.obs_dim(), env.act_dim(), env.bd_dim());
        let mut reset = vec![0.0; o];
        env.episode().reset(&mut reset);
        let init: Vec<f64> = reset.iter().copied().cycle().take(n * o).collect();
        let seed = derive_seed(self.seed, self.calls);
        self.calls += 1;

        let mut tr = Trajectories::empty(env, n, p);
        tr.params.copy_from_slice(params);
        let mut fin = vec![0.0; n * o];
        rollout(
            self.model,
            &ctrl,
            params,
            &init,
            h,
            self.mode,
            seed,
            &mut fin,
            Some(&mut tr.states),
        );
        self.model_steps += (n * h) as u64;
        // The actions the controllers took along the predicted states (clipped, as applied).
        tr.actions
            .par_chunks_mut(h * a)
            .zip(tr.states.par_chunks((h + 1) * o))
            .zip(params.par_chunks(p))
            .for_each(|((ac, st), pr)| {
                for t in 0..h {
                    let act = &mut ac[t * a..(t + 1) * a];
                    ctrl.act(pr, &st[t * o..(t + 1) * o], act);
                    act.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
                }
            });
        tr.lengths.fill(h);
        for i in 0..n {
            let bd = &mut tr.bd[i * d..(i + 1) * d];
            env.descriptor(&fin[i * o..(i + 1) * o], bd);
            clamp_bd(bd, env.bd_bounds());
        }

        let members = if self.members.is_empty() {
            None
        } else {
            let m = self.members.len();
            let mut data = vec![0.0; m * n * d];
            for (k, mm) in self.members.iter().enumerate() {
                let mut f = vec![0.0; n * o];
                rollout(mm, &ctrl, params, &init, h, Propagation::Mean, seed, &mut f, None);
                for i in 0..n {
                    let bd = &mut data[(k * n + i) * d..(k * n + i + 1) * d];
                    env.descriptor(&f[i * o..(i + 1) * o], bd);
                    clamp_bd(bd, env.bd_bounds());
                }
            }
            Some(MemberDescriptors { members: m, data })
        };
        Ok(Evaluation {
            trajectories: tr,
            members,
        })
    }

    fn name(&self) -> &str {
        &self.name
    }
}
