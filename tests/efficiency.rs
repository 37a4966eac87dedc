//! The efficiency levers on a real model: the imagined search from real controllers and the
//! greedy transfer against real evaluations, bit-identical on 1 and 2 threads, and the coverage
//! curve of the real evaluations they lead to.

use mbns::eval::coverage::CoverageCurve;
use mbns::init::make;
use mbns::model::ModelEvaluator;
use mbns::model::{Propagation, TrainConfig, train};
use mbns::ns::Mutation;
use mbns::ns::imagine::{ImagineConfig, imagine};
use mbns::ns::transfer_select::greedy_novel;
use mbns::policy::rollout;

/// One iteration of the loop: 8 random policies, a small model, an imagined search from them,
/// 6 greedy transfers; returns the imagined descriptors, the chosen rows and the real curve.
fn iteration() -> (Vec<f64>, Vec<usize>, CoverageCurve) {
    let env = mbns::env::make("redundant_arm").unwrap();
    let env = env.as_ref();
    let boot = make("random-policies").unwrap().gather(env, 8, 11).unwrap();
    let mut data = mbns::data::Transitions::new(env.obs_dim(), env.act_dim());
    data.extend_from(&boot);
    let cfg = TrainConfig {
        members: 2,
        hidden: vec![32, 32],
        max_epochs: Some(5),
        ..TrainConfig::default()
    }
    .check()
    .unwrap();
    let model = train(&data, env.name(), &cfg, 3, None, &mut |_| {}).unwrap();
    let mut ev = ModelEvaluator::new(&model, env, Propagation::Mean, false, 5)
        .unwrap()
        .with_termination(true)
        .with_projection(true);
    let icfg = ImagineConfig {
        mu: 6,
        lambda: 12,
        generations: 3,
        add: 4,
        k: 3,
        mutation: Mutation::default(),
        anchor: false,
    };
    let p = boot.n_params;
    let im = imagine(&mut ev, p, 2, &boot.params, &boot.bd, &icfg, 9).unwrap();
    let sel = greedy_novel(&boot.bd, &im.bd, 2, 1, 6, &vec![true; im.bd.len() / 2], 0.0);
    let chosen: Vec<f64> = sel
        .rows
        .iter()
        .flat_map(|&r| im.params[r * p..(r + 1) * p].to_vec())
        .collect();
    let real = rollout(env, &chosen);
    let mut all = boot.bd.clone();
    all.extend_from_slice(&real.bd);
    (im.bd, sel.rows, CoverageCurve::new(&all, env.bd_bounds(), 10))
}

#[test]
fn imagined_search_and_greedy_transfer_are_thread_count_independent() {
    let run = |threads| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(iteration)
    };
    let (bd1, rows1, c1) = run(1);
    let (bd2, rows2, c2) = run(2);
    assert_eq!(
        bd1.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        bd2.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    assert_eq!(rows1, rows2);
    assert_eq!(c1, c2);
    assert_eq!(rows1.len(), 6);
    assert_eq!(bd1.len(), 3 * 4 * 2);
    assert_eq!(c1.evaluations, 14);
    assert!(c1.cells_at(14) >= c1.cells_at(8));
}
