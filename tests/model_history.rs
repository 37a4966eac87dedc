//! `model.history`: a model fed the step before predicts a system whose observation holds
//! positions but no speeds, and its rollouts carry that step along consistently.

use mbns::data::Transitions;
use mbns::model::{EnsembleModel, Propagation, Propagator, RolloutSpec, TrainConfig, rollout};
use mbns::policy::Controller;
use mbns::rng::rng;
use rand::RngExt;

const O: usize = 2;
const A: usize = 2;
const DT: f64 = 0.1;

/// A double integrator seen through its positions only: `x'' = a`, `obs = x`.
fn episodes(n: usize, len: usize, seed: u64) -> Transitions {
    let mut t = Transitions::new(O, A);
    let mut r = rng(seed);
    for ep in 0..n {
        let (mut x, mut v) = ([0.0; O], [0.0; O]);
        let mut a = [0.0; A];
        for k in 0..len {
            if k % 4 == 0 {
                a.iter_mut().for_each(|u| *u = r.random_range(-1.0..1.0));
            }
            t.obs.extend_from_slice(&x);
            t.act.extend_from_slice(&a);
            for j in 0..O {
                x[j] += v[j] * DT + 0.5 * a[j] * DT * DT;
                v[j] += a[j] * DT;
            }
            t.next_obs.extend_from_slice(&x);
            t.episode.push(ep as u64);
        }
        t.lengths.push(len as u64);
    }
    t
}

fn train(data: &Transitions, history: bool) -> EnsembleModel {
    train_with(data, history, false)
}

fn train_with(data: &Transitions, history: bool, linear: bool) -> EnsembleModel {
    let cfg = TrainConfig {
        linear,
        members: 2,
        hidden: vec![32, 32],
        batch_size: 128,
        max_epochs: Some(60),
        history,
        ..Default::default()
    }
    .check()
    .unwrap();
    mbns::model::train(data, "double-integrator", &cfg, 3, None, &mut |_| {}).unwrap()
}

/// Mean one-step error `|s_hat' - s'|` on `test`, each row given its real step before.
fn one_step_error(model: &EnsembleModel, test: &Transitions) -> f64 {
    let n = test.len();
    let prev = test.previous_rows();
    let mut ps = Vec::with_capacity(n * O);
    let mut pa = Vec::with_capacity(n * A);
    for (r, p) in prev.iter().enumerate() {
        let (i, act) = p.map_or((r, 0.0), |p| (p, 1.0));
        ps.extend_from_slice(&test.obs[i * O..(i + 1) * O]);
        pa.extend(test.act[i * A..(i + 1) * A].iter().map(|x| x * act));
    }
    let mut p = Propagator::new(model, n, Propagation::Mean);
    let mut nx = vec![0.0; n * O];
    p.step_after(&test.obs, &test.act, Some((&ps, &pa)), &mut nx, &mut rng(0));
    nx.iter()
        .zip(&test.next_obs)
        .map(|(a, b)| (a - b).abs())
        .sum::<f64>()
        / (n * O) as f64
}

#[test]
fn history_predicts_what_positions_alone_cannot() {
    let data = episodes(40, 40, 1);
    let test = episodes(10, 40, 2);
    let plain = train(&data, false);
    let hist = train(&data, true);
    assert!(!plain.norm.history && hist.norm.history);
    assert_eq!(hist.net.arch.in_dim, 2 * (O + A));
    let (ep, eh) = (one_step_error(&plain, &test), one_step_error(&hist, &test));
    // The plain model cannot know the speed; the history model can (second difference = a dt²).
    assert!(eh < 0.2 * ep, "one-step error: history {eh:.2e}, plain {ep:.2e}");

    // A linear part gets the second difference (a dt², linear in the action) exactly; the
    // network is left with round-off.
    let lin = train_with(&data, true, true);
    assert!(lin.norm.linear.is_some());
    let el = one_step_error(&lin, &test);
    assert!(
        el < 0.05 * eh,
        "one-step error: linear part {el:.2e}, history {eh:.2e}"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("l.mbns");
    lin.save(&path).unwrap();
    let back = EnsembleModel::load(&path).unwrap();
    assert_eq!(back.norm.linear, lin.norm.linear);
    assert_eq!(one_step_error(&back, &test).to_bits(), el.to_bits());

    // The model file keeps the history, and a loaded model predicts the same bits.
    let path = dir.path().join("h.mbns");
    hist.save(&path).unwrap();
    let back = EnsembleModel::load(&path).unwrap();
    assert!(back.config.history && back.norm.history);
    assert_eq!(one_step_error(&back, &test).to_bits(), eh.to_bits());
}

#[test]
fn rollouts_carry_the_step_before_as_the_propagator_does() {
    let data = episodes(20, 30, 4);
    let model = train(&data, true);
    let ctrl = Controller::new(O, A);
    let np = ctrl.n_params();
    let n = 5;
    let mut r = rng(9);
    let params: Vec<f64> = (0..n * np).map(|_| r.random_range(-2.0..2.0)).collect();
    let init: Vec<f64> = (0..n * O).map(|_| r.random_range(-0.2..0.2)).collect();
    let ps: Vec<f64> = init.iter().map(|x| x - 0.01).collect();
    let pa: Vec<f64> = (0..n * A).map(|_| r.random_range(-1.0..1.0)).collect();
    let steps = 12;
    for prev in [None, Some((&ps[..], &pa[..]))] {
        let spec = RolloutSpec::new(&ctrl, &params, &init, steps).with_prev(prev);
        let mut fin = vec![0.0; n * O];
        let mut traj = vec![0.0; n * (steps + 1) * O];
        rollout(&model, &spec, &mut fin, Some(&mut traj));

        // The same by hand: the step before is the start's (or the reset's stand-in), then each
        // state and clipped action just taken.
        let mut p = Propagator::new(&model, n, Propagation::Mean);
        let (mut s, mut nx) = (init.clone(), vec![0.0; n * O]);
        let (mut bs, mut ba) = match prev {
            Some((a, b)) => (a.to_vec(), b.to_vec()),
            None => (init.clone(), vec![0.0; n * A]),
        };
        let mut act = vec![0.0; n * A];
        for t in 0..steps {
            ctrl.act_batch(&params, &s, &mut act);
            act.iter_mut().for_each(|x| *x = x.clamp(-1.0, 1.0));
            p.step_after(&s, &act, Some((&bs, &ba)), &mut nx, &mut rng(0));
            bs.copy_from_slice(&s);
            ba.copy_from_slice(&act);
            std::mem::swap(&mut s, &mut nx);
            for i in 0..n {
                let off = (i * (steps + 1) + t + 1) * O;
                assert_eq!(traj[off..off + O], s[i * O..(i + 1) * O], "row {i} step {t}");
            }
        }
        assert_eq!(fin, s);
    }
    // At an episode's first step, no step before and the reset standing in are the same.
    let mut p = Propagator::new(&model, n, Propagation::Mean);
    let act: Vec<f64> = (0..n * A).map(|i| (i as f64 * 0.37).sin()).collect();
    let (mut a, mut b) = (vec![0.0; n * O], vec![0.0; n * O]);
    p.step(&init, &act, &mut a, &mut rng(0));
    p.step_after(&init, &act, Some((&init, &vec![0.0; n * A])), &mut b, &mut rng(0));
    assert_eq!(a, b);
}
