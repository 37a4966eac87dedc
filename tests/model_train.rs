//! Training, determinism, the model file and propagation, on a small synthetic system.

use mbns::data::Transitions;
use mbns::model::{EnsembleModel, Propagation, Propagator, RolloutSpec, TrainConfig, rollout};
use mbns::policy::Controller;
use mbns::rng::{rng, task_rng};
use rand::RngExt;

const O: usize = 3;
const A: usize = 2;

/// A deterministic nonlinear system: s' = s + 0.1 tanh(M s + B a) + 0.02 sin(3 s).
fn system(s: &[f64], a: &[f64], next: &mut [f64]) {
    let m = [[-0.5, 0.8, 0.0], [0.3, -0.4, 0.6], [0.0, -0.7, -0.2]];
    let b = [[1.0, 0.0], [0.5, -1.0], [0.0, 0.8]];
    for i in 0..O {
        let z: f64 =
            (0..O).map(|j| m[i][j] * s[j]).sum::<f64>() + (0..A).map(|j| b[i][j] * a[j]).sum::<f64>();
        next[i] = s[i] + 0.1 * z.tanh() + 0.02 * (3.0 * s[i]).sin();
    }
}

/// Random-action episodes (a new uniform action every 5 steps) from random initial states.
fn random_action_data(episodes: usize, len: usize, seed: u64) -> Transitions {
    let mut t = Transitions::new(O, A);
    let mut r = rng(seed);
    for ep in 0..episodes {
        let mut s: Vec<f64> = (0..O).map(|_| r.random_range(-1.0..1.0)).collect();
        let mut a = vec![0.0; A];
        let mut nx = vec![0.0; O];
        for k in 0..len {
            if k % 5 == 0 {
                a.iter_mut().for_each(|x| *x = r.random_range(-1.0..1.0));
            }
            system(&s, &a, &mut nx);
            t.obs.extend_from_slice(&s);
            t.act.extend_from_slice(&a);
            t.next_obs.extend_from_slice(&nx);
            t.episode.push(ep as u64);
            s.copy_from_slice(&nx);
        }
        t.lengths.push(len as u64);
    }
    t
}

fn small_config() -> TrainConfig {
    TrainConfig {
        members: 3,
        hidden: vec![64, 64],
        batch_size: 128,
        max_epochs: Some(80),
        ..Default::default()
    }
}

fn train_small(data: &Transitions, seed: u64) -> EnsembleModel {
    let cfg = small_config().check().unwrap();
    mbns::model::train(data, "synthetic", &cfg, seed, None, &mut |_| {}).unwrap()
}

#[test]
fn learning_works_on_a_nonlinear_system() {
    let data = random_action_data(40, 50, 1);
    let cfg = small_config().check().unwrap();
    let mut hist = vec![];
    let model = mbns::model::train(&data, "synthetic", &cfg, 3, None, &mut |e| hist.push(*e)).unwrap();
    let s = &model.summary;
    assert_eq!((s.n_transitions, s.n_train, s.n_holdout), (2000, 1800, 200));
    assert_eq!(s.epochs, hist.len());
    assert_eq!(s.steps, hist.len() * 1800usize.div_ceil(128));
    let first = hist[0].holdout_loss;
    // The loss floor is about -2 per dimension (log-std bounded below by -1): -6 here.
    assert!(
        s.holdout_loss < first - 5.0 && s.holdout_loss < -4.5,
        "holdout loss {first} -> {}",
        s.holdout_loss
    );

    // One-step error on fresh transitions: mean |s_hat' - s'| below 20% of mean |s' - s| (the
    // error of predicting no change), and below a quarter of the error of predicting the mean
    // change of the training data.
    let test = random_action_data(10, 50, 99);
    let n = test.len();
    let mut p = Propagator::new(&model, n, Propagation::Mean);
    let mut pred = vec![0.0; n * O];
    p.step(&test.obs, &test.act, &mut pred, &mut rng(0));
    let err: f64 = pred
        .iter()
        .zip(&test.next_obs)
        .map(|(a, b)| (a - b).abs())
        .sum::<f64>()
        / (n * O) as f64;
    let delta: f64 = test
        .next_obs
        .iter()
        .zip(&test.obs)
        .map(|(a, b)| (a - b).abs())
        .sum::<f64>()
        / (n * O) as f64;
    eprintln!(
        "epochs {}, 1-step error {err:.5}, mean |delta| {delta:.5}",
        s.epochs
    );
    let base: f64 = (0..n * O)
        .map(|k| (test.obs[k] + model.norm.out_mean[k % O] - test.next_obs[k]).abs())
        .sum::<f64>()
        / (n * O) as f64;
    eprintln!("constant-delta baseline error {base:.5}");
    assert!(
        err < 0.2 * delta && err < 0.25 * base,
        "1-step error {err} vs mean |delta| {delta}, baseline {base}"
    );
}

#[test]
fn bit_identical_with_one_and_two_threads() {
    let data = random_action_data(8, 50, 2);
    let cfg = TrainConfig {
        max_epochs: Some(3),
        ..small_config()
    }
    .check()
    .unwrap();
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let m = mbns::model::train(&data, "synthetic", &cfg, 5, None, &mut |_| {}).unwrap();
            let ctrl = Controller::new(O, A);
            let mut r = rng(8);
            let np = 120;
            let params: Vec<f64> = (0..np * ctrl.n_params())
                .map(|_| r.random_range(-5.0..5.0))
                .collect();
            let init: Vec<f64> = (0..np * O).map(|_| r.random_range(-1.0..1.0)).collect();
            let mut fin = vec![0.0; np * O];
            rollout(
                &m,
                &RolloutSpec::new(&ctrl, &params, &init, 20).with_mode(Propagation::Sample, 4),
                &mut fin,
                None,
            );
            (m, fin)
        })
    };
    let (m1, f1) = run(1);
    let (m2, f2) = run(2);
    assert!(m1.net.params == m2.net.params, "weights differ");
    assert_eq!(m1.summary, m2.summary);
    assert_eq!(f1, f2);
    // And a different seed gives a different model.
    let m3 = mbns::model::train(&data, "synthetic", &cfg, 6, None, &mut |_| {}).unwrap();
    assert!(m1.net.params != m3.net.params);
}

#[test]
fn save_load_round_trip_and_corruption() {
    let data = random_action_data(4, 50, 3);
    let cfg = TrainConfig {
        max_epochs: Some(2),
        ..small_config()
    }
    .check()
    .unwrap();
    let model = mbns::model::train(&data, "synthetic", &cfg, 1, None, &mut |_| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mbns");
    model.save(&path).unwrap();
    let back = EnsembleModel::load(&path).unwrap();
    assert!(back.net.params == model.net.params, "weights differ");
    assert_eq!(back.norm, model.norm);
    assert_eq!(back.summary, model.summary);
    assert_eq!(back.config, model.config);
    assert!(back == model);
    let mut p1 = Propagator::new(&model, 10, Propagation::Mean);
    let mut p2 = Propagator::new(&back, 10, Propagation::Mean);
    let (mut a, mut b) = (vec![0.0; 10 * O], vec![0.0; 10 * O]);
    p1.step(&data.obs[..10 * O], &data.act[..10 * A], &mut a, &mut rng(0));
    p2.step(&data.obs[..10 * O], &data.act[..10 * A], &mut b, &mut rng(0));
    assert_eq!(a, b);

    let bytes = std::fs::read(&path).unwrap();
    if let Ok(dst) = std::env::var("MBNS_KEEP_MODEL") {
        std::fs::copy(&path, dst).unwrap();
    }
    let bad = dir.path().join("bad.mbns");
    let expect_err = |content: &[u8], needle: &str| {
        std::fs::write(&bad, content).unwrap();
        let e = EnsembleModel::load(&bad).unwrap_err().to_string();
        assert!(e.contains("bad.mbns") && e.contains(needle), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
    };
    let mut flipped = bytes.clone();
    *flipped.last_mut().unwrap() ^= 0x40;
    expect_err(&flipped, "checksum");
    expect_err(&bytes[..bytes.len() - 3], "truncated");
    expect_err(&bytes[..30], "truncated");
    let mut version = bytes.clone();
    version[8] = 9;
    expect_err(&version, "version 9");
    expect_err(b"hello world, not a model at all", "magic");
    let mut header = bytes.clone();
    let pos = header.windows(7).position(|w| w == b"obs_dim").unwrap();
    header[pos] = b'x';
    expect_err(&header, "bad header");
    assert!(
        EnsembleModel::load(dir.path().join("missing.mbns"))
            .unwrap_err()
            .to_string()
            .contains("missing.mbns")
    );
}

#[test]
fn bad_data_and_divergence_are_errors() {
    let cfg = small_config().check().unwrap();
    let mut data = random_action_data(2, 50, 4);
    data.act[7] = f64::NAN;
    let e = mbns::model::train(&data, "s", &cfg, 0, None, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("act[3, 1]") && e.contains("NaN"), "{e}");
    data.act[7] = f64::INFINITY;
    assert!(mbns::model::train(&data, "s", &cfg, 0, None, &mut |_| {}).is_err());

    let one = random_action_data(1, 1, 4);
    let e = mbns::model::train(&one, "s", &cfg, 0, None, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("too few"), "{e}");

    let wild = TrainConfig {
        lr: 1e30,
        ..small_config()
    }
    .check()
    .unwrap();
    let data = random_action_data(2, 50, 4);
    match mbns::model::train(&data, "s", &wild, 0, None, &mut |_| {}) {
        Err(mbns::Error::Diverged { epoch, .. }) => assert!(epoch >= 1),
        other => panic!("expected divergence, got {:?}", other.map(|m| m.summary)),
    }
}

#[test]
fn warm_start_continues_from_the_given_weights() {
    let data = random_action_data(4, 50, 5);
    let cfg = TrainConfig {
        max_epochs: Some(2),
        ..small_config()
    }
    .check()
    .unwrap();
    let m1 = mbns::model::train(&data, "s", &cfg, 1, None, &mut |_| {}).unwrap();
    // Same seed, so the same holdout split: the warm start begins at m1's holdout loss.
    let m2 = mbns::model::train(&data, "s", &cfg, 1, Some(&m1), &mut |_| {}).unwrap();
    assert!(m2.summary.holdout_loss <= m1.summary.holdout_loss);
    let other = TrainConfig {
        hidden: vec![8],
        weight_decay: vec![0.0, 0.0],
        ..small_config()
    }
    .check()
    .unwrap();
    assert!(mbns::model::train(&data, "s", &other, 1, Some(&m1), &mut |_| {}).is_err());
}

#[test]
fn propagation_modes() {
    let data = random_action_data(6, 50, 6);
    let model = train_small(&data, 9);
    let members = model.members();
    let n = 70; // more than one chunk
    let obs = &data.obs[..n * O];
    let act = &data.act[..n * A];
    let mut r = rng(1);

    // Each member's own prediction, via tsinf with every particle on member m.
    let per_member: Vec<Vec<f64>> = (0..members)
        .map(|m| {
            let mut p = Propagator::new(&model, n, Propagation::Tsinf);
            p.set_assignment(&vec![m as u32; n]);
            let mut out = vec![0.0; n * O];
            p.step(obs, act, &mut out, &mut r);
            out
        })
        .collect();
    assert_ne!(per_member[0], per_member[1]);

    // mean = average of the members' means.
    let mut p = Propagator::new(&model, n, Propagation::Mean);
    let mut mean = vec![0.0; n * O];
    p.step(obs, act, &mut mean, &mut r);
    for k in 0..n * O {
        let avg = per_member.iter().map(|v| v[k]).sum::<f64>() / members as f64;
        assert!(
            (mean[k] - avg).abs() < 1e-5 * (1.0 + avg.abs()),
            "{k}: {} vs {avg}",
            mean[k]
        );
    }

    // ts1: each particle's next state is exactly one member's, and not always the same member.
    let mut p = Propagator::new(&model, n, Propagation::Ts1);
    let mut out = vec![0.0; n * O];
    p.step(obs, act, &mut out, &mut r);
    let mut used = vec![false; members];
    for i in 0..n {
        let m = (0..members)
            .find(|&m| per_member[m][i * O..(i + 1) * O] == out[i * O..(i + 1) * O])
            .expect("ts1 row equals one member's prediction");
        used[m] = true;
    }
    assert!(used.iter().filter(|&&u| u).count() > 1);

    // tsinf: default assignment i % members; fixed across steps.
    let mut p = Propagator::new(&model, n, Propagation::Tsinf);
    p.step(obs, act, &mut out, &mut r);
    for i in 0..n {
        assert_eq!(
            out[i * O..(i + 1) * O],
            per_member[i % members][i * O..(i + 1) * O]
        );
    }
    p.assign_members(&mut task_rng(3, 0));
    let assigned = p.assignment().to_vec();
    p.step(obs, act, &mut out, &mut r);
    for i in 0..n {
        assert_eq!(
            out[i * O..(i + 1) * O],
            per_member[assigned[i] as usize][i * O..(i + 1) * O]
        );
    }

    // sample: differs from every member's mean, by about the predicted std.
    let mut p = Propagator::new(&model, n, Propagation::Sample);
    p.step(obs, act, &mut out, &mut r);
    let min_dev = (0..n * O)
        .map(|k| {
            (0..members)
                .map(|m| (out[k] - per_member[m][k]).abs())
                .fold(f64::INFINITY, f64::min)
        })
        .fold(f64::INFINITY, f64::min);
    assert!(min_dev > 0.0);

    // disagreement = mean over pairs of the normalised squared mean difference.
    let mut p = Propagator::new(&model, n, Propagation::Mean);
    let mut dis = vec![0.0; n];
    p.disagreement(obs, act, None, &mut dis);
    for i in 0..n {
        let mut s = 0.0;
        let mut pairs = 0;
        for a in 0..members {
            for b in a + 1..members {
                s += (0..O)
                    .map(|j| {
                        ((per_member[a][i * O + j] - per_member[b][i * O + j]) / model.norm.out_std[j])
                            .powi(2)
                    })
                    .sum::<f64>()
                    / O as f64;
                pairs += 1;
            }
        }
        let want = s / pairs as f64;
        assert!(
            (dis[i] - want).abs() < 1e-4 * want + 1e-9,
            "{i}: {} vs {want}",
            dis[i]
        );
    }
}

#[test]
fn rollout_matches_stepping_by_hand() {
    let data = random_action_data(6, 50, 7);
    let model = train_small(&data, 10);
    let ctrl = Controller::new(O, A);
    let n = 60;
    let h = 15;
    let mut r = rng(2);
    let params: Vec<f64> = (0..n * ctrl.n_params())
        .map(|_| r.random_range(-5.0..5.0))
        .collect();
    let init: Vec<f64> = (0..n * O).map(|_| r.random_range(-1.0..1.0)).collect();
    let mut fin = vec![0.0; n * O];
    let mut traj = vec![0.0; n * (h + 1) * O];
    rollout(
        &model,
        &RolloutSpec::new(&ctrl, &params, &init, h).with_mode(Propagation::Mean, 0),
        &mut fin,
        Some(&mut traj),
    );

    let mut p = Propagator::new(&model, n, Propagation::Mean);
    let mut s = init.clone();
    let mut a = vec![0.0; n * A];
    let mut nx = vec![0.0; n * O];
    for t in 0..h {
        ctrl.act_batch(&params, &s, &mut a);
        p.step(&s, &a, &mut nx, &mut r);
        std::mem::swap(&mut s, &mut nx);
        for i in 0..n {
            let off = i * (h + 1) * O + (t + 1) * O;
            assert_eq!(traj[off..off + O], s[i * O..(i + 1) * O], "step {t} row {i}");
        }
    }
    assert_eq!(fin, s);
    for i in 0..n {
        assert_eq!(
            traj[i * (h + 1) * O..i * (h + 1) * O + O],
            init[i * O..(i + 1) * O]
        );
    }

    // tsinf: a particle follows one member throughout.
    let mut fin_t = vec![0.0; O];
    rollout(
        &model,
        &RolloutSpec::new(&ctrl, &params[..ctrl.n_params()], &init[..O], h).with_mode(Propagation::Tsinf, 3),
        &mut fin_t,
        None,
    );
    let fixed: Vec<Vec<f64>> = (0..model.members())
        .map(|m| {
            let mut p = Propagator::new(&model, 1, Propagation::Tsinf);
            p.set_assignment(&[m as u32]);
            let mut s = init[..O].to_vec();
            let (mut a, mut nx) = (vec![0.0; A], vec![0.0; O]);
            for _ in 0..h {
                ctrl.act_batch(&params[..ctrl.n_params()], &s, &mut a);
                p.step(&s, &a, &mut nx, &mut r);
                std::mem::swap(&mut s, &mut nx);
            }
            s
        })
        .collect();
    assert!(fixed.contains(&fin_t));
}

#[test]
fn step_cap_early_stopping_and_last_weights() {
    let data = random_action_data(40, 50, 8);
    // 1800 training rows, 15 batches of 128 per epoch: a cap of 20 steps ends inside epoch 2.
    let cfg = TrainConfig {
        max_steps: 20,
        max_epochs: None,
        restore_best: false,
        // One training's stopping rules: no retraining for a holdout loss >= 0.
        retrain_until_negative_holdout: false,
        ..small_config()
    }
    .check()
    .unwrap();
    let mut epochs = vec![];
    let m = mbns::model::train(&data, "s", &cfg, 1, None, &mut |e| epochs.push(*e)).unwrap();
    assert_eq!((m.summary.steps, m.summary.epochs), (20, 2));
    assert_eq!(epochs.iter().map(|e| e.steps).collect::<Vec<_>>(), vec![15, 20]);
    assert_eq!(m.summary.best_epoch, 2);
    assert!((m.summary.holdout_loss - epochs[1].holdout_loss).abs() < 1e-12);

    // Patience: with an impossible improvement threshold training stops after `patience` epochs.
    let cfg = TrainConfig {
        min_rel_improvement: 1e9,
        patience: 3,
        max_epochs: None,
        retrain_until_negative_holdout: false,
        ..small_config()
    }
    .check()
    .unwrap();
    let m = mbns::model::train(&data, "s", &cfg, 1, None, &mut |_| {}).unwrap();
    assert_eq!((m.summary.epochs, m.summary.best_epoch), (3, 0));
}

#[test]
fn config_and_mode_parsing() {
    let c: TrainConfig = toml::from_str("hidden = [32]\nweight_decay = [0.0, 1e-4]\nmax_epochs = 7").unwrap();
    let back: TrainConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
    c.check().unwrap();
    assert!(
        TrainConfig {
            members: 0,
            ..c.clone()
        }
        .check()
        .unwrap_err()
        .to_string()
        .contains("members")
    );
    assert!(
        TrainConfig {
            holdout_fraction: 1.0,
            ..c.clone()
        }
        .check()
        .is_err()
    );
    assert!(
        TrainConfig {
            log_std_min: 2.0,
            ..c
        }
        .check()
        .is_err()
    );
    assert_eq!("tsinf".parse::<Propagation>().unwrap(), Propagation::Tsinf);
    for m in [
        Propagation::Mean,
        Propagation::Ts1,
        Propagation::Tsinf,
        Propagation::Sample,
    ] {
        assert_eq!(m.to_string().parse::<Propagation>().unwrap(), m);
        assert_eq!(serde_json::to_string(&m).unwrap(), format!("\"{m}\""));
    }
    assert_eq!("mean".parse::<Propagation>().unwrap(), Propagation::default());
    assert!(
        "ts2"
            .parse::<Propagation>()
            .unwrap_err()
            .to_string()
            .contains("ts2")
    );
    let m: Propagation = serde_json::from_str("\"sample\"").unwrap();
    assert_eq!(m, Propagation::Sample);
}

#[test]
fn a_particle_rollout_depends_only_on_its_index_and_seed() {
    let data = random_action_data(6, 50, 11);
    let model = train_small(&data, 12);
    let ctrl = Controller::new(O, A);
    let (n, h) = (150, 10);
    let mut r = rng(3);
    let params: Vec<f64> = (0..n * ctrl.n_params())
        .map(|_| r.random_range(-5.0..5.0))
        .collect();
    let init: Vec<f64> = (0..n * O).map(|_| r.random_range(-1.0..1.0)).collect();
    for mode in [Propagation::Sample, Propagation::Ts1, Propagation::Tsinf] {
        let mut full = vec![0.0; n * O];
        rollout(
            &model,
            &RolloutSpec::new(&ctrl, &params, &init, h).with_mode(mode, 21),
            &mut full,
            None,
        );
        // 130 crosses a block boundary (8 or 96 rows, by the CPU's f32 kernel); 5 rows take
        // the row-major path alone and the feature-major path in the full batch, and with
        // 96-row blocks so do 40.
        for k in [130, 40, 5] {
            let mut part = vec![0.0; k * O];
            rollout(
                &model,
                &RolloutSpec::new(&ctrl, &params[..k * ctrl.n_params()], &init[..k * O], h)
                    .with_mode(mode, 21),
                &mut part,
                None,
            );
            assert!(part == full[..k * O], "{mode:?} {k}");
        }
        let mut other = vec![0.0; n * O];
        rollout(
            &model,
            &RolloutSpec::new(&ctrl, &params, &init, h).with_mode(mode, 22),
            &mut other,
            None,
        );
        assert!(other != full, "{mode:?}: the seed matters");
    }
    let mut full = vec![0.0; n * O];
    rollout(
        &model,
        &RolloutSpec::new(&ctrl, &params, &init, h).with_mode(Propagation::Mean, 0),
        &mut full,
        None,
    );
    for k in [40, 5] {
        let mut part = vec![0.0; k * O];
        rollout(
            &model,
            &RolloutSpec::new(&ctrl, &params[..k * ctrl.n_params()], &init[..k * O], h)
                .with_mode(Propagation::Mean, 0),
            &mut part,
            None,
        );
        assert!(part == full[..k * O], "mean {k}");
    }
}
