//! The batched prediction errors (every start state streamed through one batch, the full
//! horizon alongside the n-step rollouts) against rolling every horizon out on its own: the same
//! bits, for f32 and bf16 models, with and without history, on 1 and 2 threads.

use mbns::data::{TestTrajectories, Transitions};
use mbns::eval::{ClosedLoop, ModelClosedLoop, PredictionErrors, prediction_errors};
use mbns::model::{EnsembleModel, Precision, Propagation, TrainConfig};
use mbns::policy::Controller;
use mbns::rng::rng;
use rand::RngExt;

const O: usize = 3;
const A: usize = 2;

/// Random-action episodes of s' = s + 0.1 tanh(M s + B a).
fn data(episodes: usize, len: usize, seed: u64) -> Transitions {
    let m = [[-0.5, 0.8, 0.0], [0.3, -0.4, 0.6], [0.0, -0.7, -0.2]];
    let b = [[1.0, 0.0], [0.5, -1.0], [0.0, 0.8]];
    let mut t = Transitions::new(O, A);
    let mut r = rng(seed);
    for ep in 0..episodes {
        let mut s: Vec<f64> = (0..O).map(|_| r.random_range(-1.0..1.0)).collect();
        let mut a = vec![0.0; A];
        for k in 0..len {
            if k % 5 == 0 {
                a.iter_mut().for_each(|x| *x = r.random_range(-1.0..1.0));
            }
            let nx: Vec<f64> = (0..O)
                .map(|i| {
                    let z: f64 = (0..O).map(|j| m[i][j] * s[j]).sum::<f64>()
                        + (0..A).map(|j| b[i][j] * a[j]).sum::<f64>();
                    s[i] + 0.1 * z.tanh()
                })
                .collect();
            t.obs.extend_from_slice(&s);
            t.act.extend_from_slice(&a);
            t.next_obs.extend_from_slice(&nx);
            t.episode.push(ep as u64);
            s = nx;
        }
        t.lengths.push(len as u64);
    }
    t
}

fn model(precision: Precision) -> EnsembleModel {
    model_with(precision, false)
}

fn model_with(precision: Precision, history: bool) -> EnsembleModel {
    let cfg = TrainConfig {
        history,
        members: 3,
        hidden: vec![64, 64],
        batch_size: 128,
        max_epochs: Some(4),
        precision,
        ..Default::default()
    }
    .check()
    .unwrap();
    mbns::model::train(&data(8, 50, 2), "synthetic", &cfg, 5, None, &mut |_| {}).unwrap()
}

/// Trajectories of uneven lengths (0 included), states anywhere in [-1, 1].
fn test_set(lens: &[usize]) -> TestTrajectories {
    let p = Controller::new(O, A).n_params();
    let slots = lens.iter().max().unwrap() + 1;
    let mut r = rng(11);
    TestTrajectories {
        n: lens.len(),
        n_params: p,
        slots,
        obs_dim: O,
        params: (0..lens.len() * p).map(|_| r.random_range(-3.0..3.0)).collect(),
        states: (0..lens.len() * slots * O)
            .map(|_| r.random_range(-1.0..1.0))
            .collect(),
        steps: lens.to_vec(),
    }
}

/// The model without its row stepper: every horizon rolled out on its own.
struct PerHorizon<'a>(&'a ModelClosedLoop<'a>);

impl ClosedLoop for PerHorizon<'_> {
    fn obs_dim(&self) -> usize {
        self.0.obs_dim()
    }
    fn act_dim(&self) -> usize {
        self.0.act_dim()
    }
    fn rollout(
        &self,
        params: &[f64],
        init: &[f64],
        prev: mbns::model::BatchPrev,
        steps: usize,
        traj: &mut [f64],
    ) {
        self.0.rollout(params, init, prev, steps, traj)
    }
    fn uses_history(&self) -> bool {
        self.0.uses_history()
    }
}

fn on_threads(threads: usize, f: impl FnOnce() -> PredictionErrors + Send) -> PredictionErrors {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn batched_errors_are_the_per_horizon_bits() {
    // 40 trajectories: a few hundred rows per batch, so that rows move between the kernels'
    // feature-major blocks and their row-major remainder as the batch drains.
    let lens: Vec<usize> = (0..40).map(|i| [60, 23, 0, 1, 20, 47, 59, 5][i % 8]).collect();
    let test = test_set(&lens);
    for (precision, history) in [
        (Precision::F32, false),
        (Precision::Bf16, false),
        (Precision::F32, true),
        (Precision::Bf16, true),
    ] {
        let m = model_with(precision, history);
        assert_eq!(m.norm.history, history);
        let cl = ModelClosedLoop::new(&m, Propagation::Mean, 3);
        for ns in [vec![1, 20], vec![5, 1, 5, 60]] {
            let want = on_threads(2, || prediction_errors(&PerHorizon(&cl), &test, &ns).unwrap());
            assert!(want.horizons.iter().all(|h| h.stats.mean.is_finite()));
            for threads in [1, 2] {
                let got = on_threads(threads, || prediction_errors(&cl, &test, &ns).unwrap());
                assert_eq!(
                    got, want,
                    "{precision:?} history {history} {ns:?} on {threads} threads"
                );
            }
        }
    }
}

#[test]
fn stochastic_propagation_keeps_the_per_horizon_path() {
    let m = model(Precision::F32);
    let test = test_set(&[30, 12, 25]);
    let cl = ModelClosedLoop::new(&m, Propagation::Sample, 9);
    let a = prediction_errors(&cl, &test, &[1, 20]).unwrap();
    let b = prediction_errors(&PerHorizon(&cl), &test, &[1, 20]).unwrap();
    assert_eq!(a, b);
}
