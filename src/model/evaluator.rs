//! The model as an environment (as mbrl-lib's `ModelEnv`): [`ModelEvaluator`] answers the same
//! [`Evaluator`] calls as the real system, on the learned model. The whole batch advances together through the
//! ensemble (one matmul per layer per step for all offspring × members), controllers batched too.
//!
//! Rollouts run the full horizon from the environment's reset state; the descriptor is the
//! environment's descriptor of the predicted final state. A diverged prediction (non-finite or out
//! of the descriptor bounds) is clamped into the bounds so the novelty stays defined.

use rayon::prelude::*;

use super::{Ensemble, EnsembleModel, Propagation, RolloutSpec, rollout};
use crate::env::Env;
use crate::policy::{Controller, Evaluation, Evaluator, MemberDescriptors, Trajectories};
use crate::rng::derive_seed;
use crate::{Error, Result};

/// Evaluates controllers on an [`EnsembleModel`] instead of the real environment.
pub struct ModelEvaluator<'a> {
    model: &'a EnsembleModel,
    env: &'a dyn Env,
    mode: Propagation,
    /// Single-member models, built only when per-member descriptors are asked for.
    members: Vec<EnsembleModel>,
    /// Stop each predicted rollout where the real system would (see [`Env::predicted_end`]).
    termination: bool,
    /// Repair every predicted observation (see [`Env::project_predicted`]).
    projection: bool,
    seed: u64,
    calls: u64,
    model_steps: u64,
    name: String,
}

impl<'a> ModelEvaluator<'a> {
    /// An evaluator on `model`, trained for `env` (checked). With `per_member`, each member is
    /// also rolled out alone for its own descriptors ([`Evaluation::members`]), for a novelty
    /// that aggregates over members.
    pub fn new(
        model: &'a EnsembleModel,
        env: &'a dyn Env,
        mode: Propagation,
        per_member: bool,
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
        let members = if !per_member {
            vec![]
        } else {
            (0..model.members()).map(|m| single_member(model, m)).collect()
        };
        Ok(Self {
            model,
            env,
            mode,
            members,
            termination: false,
            projection: false,
            seed,
            calls: 0,
            model_steps: 0,
            name: format!("model:{}", env.name()),
        })
    }

    /// Ends predicted rollouts where the environment's own termination rules, applied to the
    /// predicted observations, would end a real episode (off by default: the model runs the full
    /// horizon).
    pub fn with_termination(mut self, on: bool) -> Self {
        self.termination = on;
        self
    }

    /// Applies the environment's [`Env::project_predicted`] to every predicted observation, so
    /// that entries the system ties together (the arm's end effector and its joint angles) stay
    /// consistent along the rollout (off by default: the model's raw predictions).
    pub fn with_projection(mut self, on: bool) -> Self {
        self.projection = on;
        self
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

/// Cuts every predicted trajectory at the first step the real system would end on, in the
/// rollout layout (NaN after the last state), and updates its final state.
fn truncate(env: &dyn Env, tr: &mut Trajectories, fin: &mut [f64]) {
    use crate::env::End;
    let (h, o, a) = (tr.horizon, tr.obs_dim, tr.act_dim);
    tr.states
        .par_chunks_mut((h + 1) * o)
        .zip(tr.actions.par_chunks_mut(h * a))
        .zip(tr.lengths.par_iter_mut())
        .zip(fin.par_chunks_mut(o))
        .for_each(|(((st, ac), len), f)| {
            for t in 1..=h {
                let (prev, next) = st[(t - 1) * o..(t + 1) * o].split_at_mut(o);
                match env.predicted_end(prev, next) {
                    None => continue,
                    Some(End::Refused) => next.copy_from_slice(prev),
                    Some(End::Reached) => {}
                }
                *len = t;
                f.copy_from_slice(&st[t * o..(t + 1) * o]);
                st[(t + 1) * o..].fill(f64::NAN);
                ac[t * a..].fill(f64::NAN);
                break;
            }
        });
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
        let project = |o: &mut [f64]| env.project_predicted(o);
        let project: Option<crate::model::Projection> = if self.projection { Some(&project) } else { None };
        let spec = RolloutSpec::new(&ctrl, params, &init, h)
            .with_mode(self.mode, seed)
            .with_projection(project);
        rollout(self.model, &spec, &mut fin, Some(&mut tr.states));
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
        if self.termination {
            truncate(env, &mut tr, &mut fin);
        }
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
                rollout(mm, &spec.with_mode(Propagation::Mean, seed), &mut f, None);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predicted_rollouts_stop_where_the_real_arm_would() {
        let env = crate::env::make("redundant_arm").unwrap();
        let (h, o) = (env.horizon(), env.obs_dim());
        // A real trajectory's states, then a jump that folds every joint: the arm leaves the arena.
        let ctrl = Controller::new(o, env.act_dim());
        let params = vec![0.0; ctrl.n_params()];
        let real = crate::policy::rollout(env.as_ref(), &params);
        let mut tr = Trajectories::empty(env.as_ref(), 1, ctrl.n_params());
        tr.states[..(h + 1) * o].copy_from_slice(&real.states_of(0)[..(h + 1) * o]);
        let legal = real.lengths[0];
        assert!(legal >= 5, "{legal}");
        // Fill NaN slots with the last real state (a model would keep predicting).
        let last = real.final_state(0).to_vec();
        for t in legal + 1..=h {
            tr.states[t * o..(t + 1) * o].copy_from_slice(&last);
        }
        tr.actions.fill(0.0);
        tr.lengths.fill(h);
        let bad = 3;
        for x in &mut tr.states[bad * o..bad * o + o - 2] {
            *x = 0.9; // theta = 0.9 pi everywhere: the arm curls far outside [0, 1)^2
        }
        let mut fin = tr.states[h * o..].to_vec();
        truncate(env.as_ref(), &mut tr, &mut fin);
        assert_eq!(tr.lengths[0], bad);
        // Refused: the state stays the previous one, recorded again, NaN after.
        assert_eq!(
            &tr.states[bad * o..(bad + 1) * o],
            &tr.states[(bad - 1) * o..bad * o]
        );
        assert_eq!(fin, &tr.states[bad * o..(bad + 1) * o]);
        assert!(tr.states[(bad + 1) * o..].iter().all(|x| x.is_nan()));
        assert!(tr.actions[bad * env.act_dim()..].iter().all(|x| x.is_nan()));
    }

    #[test]
    fn projected_rollouts_keep_the_end_effector_on_the_angles() {
        let env = crate::env::make("redundant_arm").unwrap();
        let init = crate::init::make("random-actions").unwrap();
        let tr = init.gather(env.as_ref(), 4, 1).unwrap();
        let mut data = crate::data::Transitions::new(env.obs_dim(), env.act_dim());
        data.extend_from(&tr);
        let cfg = crate::model::TrainConfig {
            members: 2,
            hidden: vec![16, 16],
            max_epochs: Some(3),
            ..Default::default()
        };
        let model =
            crate::model::train(&data, env.name(), &cfg.check().unwrap(), 0, None, &mut |_| {}).unwrap();
        let p = Controller::new(env.obs_dim(), env.act_dim()).n_params();
        let params: Vec<f64> = (0..3 * p)
            .map(|i| ((i * 7919) % 1000) as f64 / 100.0 - 5.0)
            .collect();
        let n = env.obs_dim() - 2;
        let mut gap = [0.0f64; 2];
        for (k, on) in [false, true].into_iter().enumerate() {
            let mut ev = ModelEvaluator::new(&model, env.as_ref(), Propagation::Mean, false, 0)
                .unwrap()
                .with_projection(on);
            let r = ev.evaluate(&params).unwrap().trajectories;
            for st in r.states.chunks_exact(n + 2).skip(1) {
                let mut q = st.to_vec();
                env.project_predicted(&mut q);
                gap[k] = gap[k].max((q[n] - st[n]).abs().max((q[n + 1] - st[n + 1]).abs()));
            }
        }
        assert!(
            gap[0] > 1e-6,
            "raw predictions drift off the kinematics: {}",
            gap[0]
        );
        assert!(gap[1] < 1e-15, "projected: {}", gap[1]);
    }

    #[test]
    fn real_legal_moves_are_not_flagged_and_a_catch_is() {
        let env = crate::env::make("redundant_arm_no_walls").unwrap();
        let o = env.obs_dim();
        let init = crate::init::make("random-actions").unwrap();
        let tr = init.gather(env.as_ref(), 10, 4).unwrap();
        let (mut moves, mut flagged) = (0, 0);
        for i in 0..tr.n {
            let s = tr.states_of(i);
            // The last move of an episode may be a refused one (recorded unchanged).
            for t in 1..tr.lengths[i] {
                moves += 1;
                let (p, n) = (&s[(t - 1) * o..t * o], &s[t * o..(t + 1) * o]);
                flagged += usize::from(env.predicted_end(p, n).is_some());
            }
        }
        // The speed check uses an estimated joint speed, so a rare legal move may be flagged.
        assert!(flagged * 100 <= moves, "{flagged} of {moves} legal moves flagged");
        let bic = crate::env::make("ball_in_cup").unwrap();
        let caught = [0.01, -0.02, 0.03, 0.0, 0.0, 0.0];
        assert_eq!(
            bic.predicted_end(&caught, &caught),
            Some(crate::env::End::Reached)
        );
        assert_eq!(bic.predicted_end(&caught, &[0.0, 0.0, 0.35, 0.0, 0.0, 0.0]), None);
    }
}
