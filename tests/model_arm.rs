//! Learning works on the real arm: 20 random-action episodes, the study's default ensemble.

use mbns::data::Transitions;
use mbns::model::{Propagation, Propagator, TrainConfig, train};

fn gather(episodes: usize, seed: u64) -> Transitions {
    let env = mbns::env::make("redundant_arm").unwrap();
    let init = mbns::init::make("random-actions").unwrap();
    let tr = init.gather(env.as_ref(), episodes, seed).unwrap();
    let mut d = Transitions::new(env.obs_dim(), env.act_dim());
    d.extend_from(&tr);
    d
}

#[test]
fn the_default_ensemble_learns_the_arm_from_20_random_action_episodes() {
    let data = gather(20, 0);
    let cfg = TrainConfig::default().check().unwrap();
    let mut holdout = vec![];
    let model = train(&data, "redundant_arm", &cfg, 0, None, &mut |e| {
        holdout.push(e.holdout_loss)
    })
    .unwrap();
    assert!(holdout.len() >= 5, "{holdout:?}");
    let best = holdout.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(best < holdout[0] - 1.0, "the holdout loss falls: {holdout:?}");

    // 1-step error on independent episodes (another seed), against the size of a step.
    let test = gather(10, 1);
    let n = test.len();
    let mut prop = Propagator::new(&model, n, Propagation::Mean);
    let mut pred = vec![0.0; n * test.obs_dim];
    prop.step(&test.obs, &test.act, &mut pred, &mut mbns::rng::rng(0));
    let err: f64 = pred
        .iter()
        .zip(&test.next_obs)
        .map(|(p, r)| (p - r).abs())
        .sum::<f64>()
        / pred.len() as f64;
    let step: f64 = test
        .obs
        .iter()
        .zip(&test.next_obs)
        .map(|(s, r)| (s - r).abs())
        .sum::<f64>()
        / pred.len() as f64;
    eprintln!("arm: {n} held-out transitions, 1-step error {err:.2e}, mean |s' - s| {step:.2e}");
    // Measured (seed 0): 1-step mean absolute error 4.7e-4 per dimension (angles / pi and the
    // end effector in [0, 1]), against 5.6e-4 for predicting no change. The margin is small by
    // nature: the observation holds no joint speeds, so a step's delta is only partly predictable
    // from (s, a), as in the study.
    assert!(err < 1e-3, "1-step error {err}");
    assert!(
        err < 0.95 * step,
        "1-step error {err} vs {step} for predicting no change"
    );
}
