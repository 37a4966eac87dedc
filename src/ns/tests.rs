//! Tests of the whole Novelty Search loop: configuration checks, determinism, outputs, per-member
//! novelty, and NS against random policies on the real arm.

use std::ops::ControlFlow;

use super::*;
use crate::env::{Env, Episode};
use crate::policy::{Controller, rollout};
use crate::rng::task_rng;
use rand::RngExt;

/// A 2-D point mass: obs = position, the action moves it by `0.05 a`, clipped to `[-1, 1]²`.
pub(crate) struct PointMass;

struct PmEp([f64; 2], usize);

impl Episode for PmEp {
    fn reset(&mut self, obs: &mut [f64]) {
        *self = PmEp([0.0; 2], 0);
        obs.copy_from_slice(&self.0);
    }
    fn step(&mut self, a: &[f64], obs: &mut [f64]) -> bool {
        for (x, a) in self.0.iter_mut().zip(a) {
            *x = (*x + 0.05 * a).clamp(-1.0, 1.0);
        }
        obs.copy_from_slice(&self.0);
        self.1 += 1;
        self.1 >= 20
    }
}

impl Env for PointMass {
    fn name(&self) -> &str {
        "point_mass"
    }
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn horizon(&self) -> usize {
        20
    }
    fn bd_bounds(&self) -> &[[f64; 2]] {
        &[[-1.0, 1.0], [-1.0, 1.0]]
    }
    fn descriptor(&self, final_obs: &[f64], bd: &mut [f64]) {
        bd.copy_from_slice(final_obs);
    }
    fn episode(&self) -> Box<dyn Episode + '_> {
        Box::new(PmEp([0.0; 2], 0))
    }
}

fn small() -> NsConfig {
    NsConfig {
        mu: 20,
        lambda: 40,
        generations: 10,
        ..NsConfig::default()
    }
}

fn quiet(env: &dyn Env, cfg: &NsConfig, seed: u64) -> NsResult {
    let mut ev = EnvEvaluator::new(env);
    run(env, &mut ev, cfg, seed, &mut |_| {}).unwrap()
}

fn err(cfg: &NsConfig) -> String {
    cfg.check(2).unwrap_err().to_string()
}

#[test]
fn bad_config_values_name_their_key() {
    let d = NsConfig::default();
    assert!(d.check(2).is_ok());
    let e = err(&NsConfig {
        k: 100_000,
        ..d.clone()
    });
    assert!(
        e.starts_with("ns.k:") && e.contains("100000") && e.contains("905"),
        "{e}"
    );
    assert!(err(&NsConfig { k: 0, ..d.clone() }).starts_with("ns.k:"));
    assert!(
        err(&NsConfig {
            lambda: 0,
            ..d.clone()
        })
        .starts_with("ns.lambda:")
    );
    assert!(err(&NsConfig { mu: 0, ..d.clone() }).starts_with("ns.mu:"));
    let e = err(&NsConfig {
        bounds: [5.0, -5.0],
        ..d.clone()
    });
    assert!(e.starts_with("ns.bounds:") && e.contains("[5, -5]"), "{e}");
    let e = err(&NsConfig {
        mutation: Mutation::Polynomial { eta: 0.0, indpb: 0.1 },
        ..d.clone()
    });
    assert!(e.starts_with("ns.mutation.eta:") && e.contains("eta = 0"), "{e}");
    let e = err(&NsConfig {
        mutation: Mutation::Polynomial {
            eta: 15.0,
            indpb: 1.5,
        },
        ..d.clone()
    });
    assert!(e.starts_with("ns.mutation.indpb:") && e.contains("1.5"), "{e}");
    let e = err(&NsConfig {
        mutation: Mutation::Gaussian {
            sigma: -1.0,
            indpb: 0.1,
        },
        ..d.clone()
    });
    assert!(e.starts_with("ns.mutation.sigma:"), "{e}");
    let e = err(&NsConfig {
        archive: AddStrategy::Random { lambda_add: 201 },
        ..d.clone()
    });
    assert!(
        e.starts_with("ns.archive.lambda_add:") && e.contains("201"),
        "{e}"
    );
    let thr = |lower_factor, raise_factor| NsConfig {
        archive: AddStrategy::Threshold {
            initial: 0.1,
            lower_after: 3,
            lower_factor,
            raise_above: 4,
            raise_factor,
        },
        ..d.clone()
    };
    assert!(err(&thr(1.5, 1.2)).starts_with("ns.archive.lower_factor:"));
    assert!(err(&thr(0.9, 0.5)).starts_with("ns.archive.raise_factor:"));
    // The threshold strategy can grow the archive by every candidate: a large k is fine then.
    assert!(
        NsConfig {
            k: 10_000,
            ..thr(0.9, 1.2)
        }
        .check(2)
        .is_ok()
    );
    assert!(
        NsConfig {
            coverage_cells: Some(0),
            ..d.clone()
        }
        .check(2)
        .unwrap_err()
        .to_string()
        .starts_with("ns.coverage_cells:")
    );
    assert_eq!(d.check(2).unwrap().cells(), 50);
    assert_eq!(d.check(3).unwrap().cells(), 20);
}

#[test]
fn config_reads_partial_toml_rejects_unknown_keys_and_round_trips() {
    let cfg: NsConfig = toml::from_str("mu = 10\n[archive]\nstrategy = \"novel\"\n").unwrap();
    assert_eq!(cfg.mu, 10);
    assert_eq!(cfg.lambda, 200);
    assert_eq!(cfg.archive, AddStrategy::Novel { lambda_add: 6 });
    let cfg: NsConfig = toml::from_str("[mutation]\nkind = \"gaussian\"\nsigma = 0.2\n").unwrap();
    assert_eq!(
        cfg.mutation,
        Mutation::Gaussian {
            sigma: 0.2,
            indpb: 0.1
        }
    );
    let cfg: NsConfig = toml::from_str("novelty_aggregation = \"min\"").unwrap();
    assert_eq!(cfg.novelty_aggregation, Aggregation::Min);
    let e = toml::from_str::<NsConfig>("mew = 10").unwrap_err().to_string();
    assert!(e.contains("mew"), "{e}");
    let e = toml::from_str::<NsConfig>("[archive]\nstrategy = \"random\"\nlambda = 3\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("lambda"), "{e}");
    let resolved = NsConfig::default().check(2).unwrap().resolved().clone();
    let text = toml::to_string(&resolved).unwrap();
    assert_eq!(toml::from_str::<NsConfig>(&text).unwrap(), resolved);
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Everything but the timings, as bit patterns (the trajectories are NaN-padded, and NaN != NaN).
fn fingerprint(r: &NsResult) -> Vec<(&'static str, Vec<u64>)> {
    let a = r.archive.trajectories();
    let p = &r.population.trajectories;
    let recs: Vec<f64> = r
        .records
        .iter()
        .flat_map(|x| {
            [
                x.generation as f64,
                x.archive_size as f64,
                x.coverage,
                x.coverage_evaluated,
                x.mean_novelty,
                x.max_novelty,
                x.evaluations as f64,
            ]
        })
        .collect();
    vec![
        ("archive params", bits(&a.params)),
        ("archive bd", bits(&a.bd)),
        ("archive states", bits(&a.states)),
        ("archive actions", bits(&a.actions)),
        ("archive lengths", a.lengths.iter().map(|&l| l as u64).collect()),
        ("archive novelty", bits(r.archive.novelty())),
        ("archive generation", r.archive.generation().to_vec()),
        ("population params", bits(&p.params)),
        ("population states", bits(&p.states)),
        ("population novelty", bits(&r.population.novelty)),
        ("population born", r.population.born.clone()),
        ("records", bits(&recs)),
        ("evaluated", bits(&r.evaluated_bd)),
    ]
}

fn same(a: &NsResult, b: &NsResult) -> bool {
    fingerprint(a).iter().zip(fingerprint(b)).all(|(x, y)| {
        let eq = x.1 == y.1;
        if !eq {
            eprintln!("{} differ", x.0);
        }
        eq
    })
}

#[test]
fn same_seed_same_run_with_one_or_two_threads() {
    let env = crate::env::make("redundant_arm").unwrap();
    let cfg = NsConfig {
        mu: 20,
        lambda: 40,
        generations: 5,
        ..NsConfig::default()
    };
    let go = |threads: usize, seed: u64| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| quiet(env.as_ref(), &cfg, seed))
    };
    let a = go(1, 4);
    let b = go(2, 4);
    assert!(same(&a, &b));
    assert_eq!(a.archive.len(), 6 * 6);
    assert!(!same(&a, &go(2, 5)));
}

#[test]
fn the_loop_keeps_its_books() {
    let env = PointMass;
    let mut seen = vec![];
    let mut ev = EnvEvaluator::new(&env);
    let r = run(&env, &mut ev, &small(), 1, &mut |rec| seen.push(rec.generation)).unwrap();
    assert_eq!(seen, (0..=10).collect::<Vec<_>>());
    assert_eq!(r.records.len(), 11);
    assert_eq!(r.archive.len(), 66);
    assert_eq!(r.records[10].evaluations, 20 + 10 * 40);
    assert_eq!(ev.episodes(), 420);
    assert_eq!(r.evaluated_bd.len(), 420 * 2);
    assert_eq!(r.population.trajectories.n, 20);
    assert_eq!(r.population.novelty.len(), 20);
    // Archive rows are the trajectories of their genomes.
    let tr = rollout(&env, r.archive.params());
    assert_eq!(tr.bd, r.archive.bd());
    assert_eq!(&tr.states, &r.archive.trajectories().states);
    // Population novelty is sorted (survivors taken most novel first) and finite.
    assert!(r.population.novelty.windows(2).all(|w| w[0] >= w[1]));
    let last = &r.records[10];
    assert!(last.max_novelty >= last.mean_novelty && last.mean_novelty > 0.0);
    assert!(last.coverage > 0.0 && last.coverage <= last.coverage_evaluated);
    // Coverage matches the free function.
    assert_eq!(last.coverage, coverage(r.archive.bd(), env.bd_bounds(), 50));
    assert_eq!(
        last.coverage_evaluated,
        coverage(&r.evaluated_bd, env.bd_bounds(), 50)
    );
    // Genomes stay in bounds.
    assert!(r.archive.params().iter().all(|x| (-5.0..=5.0).contains(x)));
}

#[test]
fn an_observer_can_stop_the_run() {
    struct StopAt(usize);
    impl Observer for StopAt {
        fn observe(&mut self, v: &GenerationView<'_>) -> crate::Result<ControlFlow<()>> {
            assert_eq!(v.archive.len(), v.record.archive_size);
            Ok(if v.record.generation == self.0 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            })
        }
    }
    let env = PointMass;
    let mut ev = EnvEvaluator::new(&env);
    let r = run_observed(&env, &mut ev, &small(), 0, &mut StopAt(3)).unwrap();
    assert_eq!(r.records.len(), 4);
}

#[test]
fn coverage_cells() {
    let b = [[0.0, 1.0], [0.0, 1.0]];
    assert_eq!(coverage(&[], &b, 10), 0.0);
    // Corners, the upper bound included; outside and NaN ignored; duplicates count once.
    let pts = [0.0, 0.0, 1.0, 1.0, 0.05, 0.05, 0.5, 1.5, f64::NAN, 0.5];
    assert_eq!(coverage(&pts, &b, 10), 2.0 / 100.0);
    assert_eq!(coverage(&[0.0, 0.0, 0.11, 0.0], &b, 10), 2.0 / 100.0);
    let g = CoverageGrid::new(&b, 10);
    assert_eq!(g.cell(&[0.99, 0.0]), Some(90));
}

#[test]
fn outputs_are_written_and_read_back() {
    use crate::data::npz::Npz;
    let env = PointMass;
    let r = quiet(&env, &small(), 2);
    let dir = tempfile::tempdir().unwrap();
    write_outputs(dir.path(), &r).unwrap();
    let a = Npz::read(dir.path().join("archive.npz")).unwrap();
    let (shape, bd) = a.floats("bd").unwrap();
    assert_eq!(shape, vec![66, 2]);
    assert_eq!(bd, r.archive.bd());
    assert_eq!(a.floats("states").unwrap().0, vec![66, 21, 2]);
    assert_eq!(a.floats("actions").unwrap().0, vec![66, 20, 2]);
    assert_eq!(
        a.floats("params").unwrap().0,
        vec![66, Controller::new(2, 2).n_params()]
    );
    assert_eq!(a.ints("generation").unwrap().1[65], 10);
    assert_eq!(a.ints("lengths").unwrap().1, vec![20; 66]);
    let p = Npz::read(dir.path().join("population.npz")).unwrap();
    assert_eq!(p.floats("novelty").unwrap().1, r.population.novelty);
    let e = Npz::read(dir.path().join("evaluated.npz")).unwrap();
    assert_eq!(e.floats("bd").unwrap().0, vec![420, 2]);
    let log = std::fs::read_to_string(dir.path().join("log.csv")).unwrap();
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines[0], GenerationRecord::CSV_HEADER);
    assert_eq!(lines.len(), 12);
    assert!(lines[11].starts_with("10,66,"));
    let cfg = std::fs::read_to_string(dir.path().join("config.toml")).unwrap();
    let back: NsConfig = toml::from_str(&cfg).unwrap();
    assert_eq!(back, r.config);
    assert_eq!(back.coverage_cells, Some(50));
}

/// A fake ensemble evaluator: member `j`'s descriptor is the real one shifted by `0.01 j`.
struct Members<'a>(EnvEvaluator<'a>, bool);

impl Evaluator for Members<'_> {
    fn evaluate(&mut self, params: &[f64]) -> crate::Result<Evaluation> {
        let mut ev = self.0.evaluate(params)?;
        if self.1 {
            let bd = &ev.trajectories.bd;
            let data = (0..3)
                .flat_map(|j| bd.iter().map(move |x| x + 0.01 * j as f64))
                .collect();
            ev.members = Some(MemberDescriptors { members: 3, data });
        }
        Ok(ev)
    }
    fn name(&self) -> &str {
        "fake-ensemble"
    }
}

#[test]
fn per_member_novelty_aggregation() {
    let env = PointMass;
    for agg in [
        Aggregation::MeanPrediction,
        Aggregation::Sum,
        Aggregation::Min,
        Aggregation::Mean,
    ] {
        let cfg = NsConfig {
            novelty_aggregation: agg,
            ..small()
        };
        let mut ev = Members(EnvEvaluator::new(&env), true);
        let r = run(&env, &mut ev, &cfg, 3, &mut |_| {}).unwrap();
        let (m, data) = r.population.members.as_ref().unwrap();
        assert_eq!((*m, data.len()), (3, 3 * 20 * 2));
        // Each member block is the population's descriptors, shifted.
        assert!((data[40] - r.population.trajectories.bd[0] - 0.01).abs() < 1e-12);
        assert_eq!(r.archive.len(), 66);
    }
    // Aggregating members that the evaluator does not give is an error naming the key.
    let cfg = NsConfig {
        novelty_aggregation: Aggregation::Sum,
        ..small()
    };
    let mut ev = Members(EnvEvaluator::new(&env), false);
    let e = run(&env, &mut ev, &cfg, 3, &mut |_| {}).unwrap_err().to_string();
    assert!(
        e.starts_with("ns.novelty_aggregation:") && e.contains("fake-ensemble"),
        "{e}"
    );
}

/// `n` random-policy descriptors on `env` (parameters uniform in `[-5, 5]`).
fn random_policy_bds(env: &dyn Env, n: usize, seed: u64) -> Vec<f64> {
    let p = Controller::new(env.obs_dim(), env.act_dim()).n_params();
    let params: Vec<f64> = (0..n)
        .flat_map(|i| {
            let mut r = task_rng(seed ^ 0xABCD, i as u64);
            (0..p)
                .map(move |_| r.random_range(-5.0..=5.0))
                .collect::<Vec<_>>()
        })
        .collect();
    rollout(env, &params).bd
}

#[test]
fn ns_covers_more_than_as_many_random_policies_on_the_arm() {
    let env = crate::env::make("redundant_arm").unwrap();
    let env = env.as_ref();
    let cfg = NsConfig {
        mu: 50,
        lambda: 100,
        generations: 20,
        ..NsConfig::default()
    };
    let mut margins = vec![];
    for seed in 0..3 {
        let r = quiet(env, &cfg, seed);
        let n = r.evaluated_bd.len() / 2;
        assert_eq!(n, 50 + 20 * 100);
        let ns = coverage(&r.evaluated_bd, env.bd_bounds(), 50);
        let rnd = coverage(&random_policy_bds(env, n, seed), env.bd_bounds(), 50);
        // The archive against as many random policies as it holds.
        let na = r.archive.len();
        let ns_a = coverage(r.archive.bd(), env.bd_bounds(), 50);
        let rnd_a = coverage(&random_policy_bds(env, na, seed + 100), env.bd_bounds(), 50);
        eprintln!(
            "seed {seed}: all {n}: NS {ns:.3} vs random {rnd:.3}; archive {na}: NS {ns_a:.3} vs {rnd_a:.3}"
        );
        margins.push(ns - rnd);
        assert!(ns > rnd * 1.2, "seed {seed}: NS {ns} vs random {rnd}");
    }
}

/// The study's full run on the arm (100 generations × 200 offspring), timed; run with
/// `cargo test --release bench_full_ns -- --ignored --nocapture`.
#[test]
#[ignore]
fn bench_full_ns_on_the_arm() {
    let env = crate::env::make("redundant_arm").unwrap();
    let cfg = NsConfig {
        generations: 100,
        lambda: 200,
        ..NsConfig::default()
    };
    let t = std::time::Instant::now();
    let recs = run(
        env.as_ref(),
        &mut EnvEvaluator::new(env.as_ref()),
        &cfg,
        0,
        &mut |_| {},
    )
    .unwrap()
    .records;
    let secs = t.elapsed().as_secs_f64();
    let eval: f64 = recs.iter().map(|r| r.eval_seconds).sum();
    let nov: f64 = recs.iter().map(|r| r.novelty_seconds).sum();
    let in_loop: f64 = recs.iter().map(|r| r.seconds).sum();
    let last = recs.last().unwrap();
    eprintln!(
        "NS 100 × 200 on the arm: {secs:.3} s total, {eval:.3} s evaluating, {nov:.4} s novelty, \
         {:.4} s other in-loop; archive {} covers {:.3}, all {} evaluated cover {:.3}",
        in_loop - eval - nov,
        last.archive_size,
        last.coverage,
        last.evaluations,
        last.coverage_evaluated
    );
}

#[test]
fn warmup_reproduces_the_study_quirk() {
    let env = PointMass;
    let cfg = NsConfig {
        warmup: true,
        ..small()
    };
    let r = quiet(&env, &cfg, 5);
    // Archive 6, 12 after generations 0 and 1 (< k = 15): novelty 0, the parents are kept.
    for g in 0..3 {
        assert_eq!(r.records[g].max_novelty, 0.0, "generation {g}");
    }
    assert!(r.records[3].max_novelty > 0.0);
}

/// Coverage of the full study run over seeds, with and without the warm-up quirk; run with
/// `cargo test --release study_coverage -- --ignored --nocapture`.
#[test]
#[ignore]
fn study_coverage_on_the_arm() {
    let env = crate::env::make("redundant_arm").unwrap();
    for warmup in [false, true] {
        for seed in 0..3 {
            let cfg = NsConfig {
                warmup,
                ..NsConfig::default()
            };
            let r = quiet(env.as_ref(), &cfg, seed);
            let last = r.records.last().unwrap();
            let n = r.evaluated_bd.len() / 2;
            let rnd = coverage(&random_policy_bds(env.as_ref(), n, seed), env.bd_bounds(), 50);
            let rnd_a = coverage(
                &random_policy_bds(env.as_ref(), r.archive.len(), seed + 7),
                env.bd_bounds(),
                50,
            );
            eprintln!(
                "warmup {warmup} seed {seed}: all {n} cover {:.3} (random {rnd:.3}); archive {} covers {:.3} \
                 (random {rnd_a:.3})",
                last.coverage_evaluated, last.archive_size, last.coverage
            );
        }
    }
}
