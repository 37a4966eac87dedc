//! A standalone model-based NS loop for finding what makes it pay in real evaluations: bootstrap,
//! train, NS on the model, transfer, real rollouts, retrain, with each lever behind an option, and
//! the efficiency ratio against the real-system baselines of `examples/baselines.rs`.
//!
//! ```text
//! cargo run --release --example efficiency -- env=redundant_arm seed=0 history=1 rule=greedy \
//!     baselines=experiments/results/efficiency/baselines_redundant_arm.jsonl
//! ```
//! Options (`key=value`, defaults in [`Opts::default`]): `env seed cells budget init episodes
//! n_transfer history hidden members epochs mu lambda gens rule k_sel max_spread min_nov warm
//! termination projection baselines`.
//!
//! `history=1` feeds the model the previous observation too, as the last step's change: the
//! network's input is `(s_t, a_t, s_t - s_{t-1})` (the reset observation stands in for `s_{-1}`),
//! carried here as extra action columns so the library's trainer and propagator run unchanged.
//! (The change rather than `s_{t-1}` itself: the normaliser then scales the speed to unit
//! variance, instead of the network having to subtract two nearly equal inputs.)

use mbns::env::{End, Env};
use mbns::eval::coverage::{CoverageCurve, efficiency_ratio};
use mbns::model::{EnsembleModel, Propagation, Propagator, TrainConfig, train};
use mbns::ns::imagine::{ImagineConfig, imagine};
use mbns::ns::transfer_select::{greedy_novel, member_spread};
use mbns::ns::{Evaluation, Evaluator, NsConfig};
use mbns::policy::{Controller, Trajectories, rollout};
use mbns::rng::{derive_seed, rng};

#[derive(Debug, Clone)]
struct Opts {
    env: String,
    seed: u64,
    cells: usize,
    budget: usize,
    init: String,
    episodes: usize,
    n_transfer: usize,
    history: bool,
    hidden: Vec<usize>,
    members: usize,
    epochs: usize,
    mu: usize,
    lambda: usize,
    gens: usize,
    rule: String,
    k_sel: usize,
    max_spread: f64,
    min_nov: f64,
    warm: bool,
    termination: bool,
    projection: bool,
    baselines: Option<String>,
    diag: bool,
    drop_end: bool,
    /// `ns`: NS on the model from uniform genomes (the study's); `real`: [`imagine`], a search on
    /// the model started from the real evaluations, novelty against them (DA-QD's imagination).
    search: String,
    /// Additions to the imagined archive per generation (`search=real`).
    add: usize,
}

impl Default for Opts {
    fn default() -> Self {
        Self {
            env: "redundant_arm".into(),
            seed: 0,
            cells: 10,
            budget: 200,
            init: "random-actions".into(),
            episodes: 10,
            n_transfer: 30,
            history: false,
            hidden: vec![200, 200],
            members: 4,
            epochs: 40,
            mu: 50,
            lambda: 100,
            gens: 30,
            rule: "most-novel".into(),
            k_sel: 1,
            max_spread: f64::INFINITY,
            min_nov: 0.0,
            warm: false,
            termination: true,
            projection: true,
            baselines: None,
            diag: false,
            drop_end: false,
            search: "ns".into(),
            add: 10,
        }
    }
}

fn parse() -> anyhow::Result<Opts> {
    let mut o = Opts::default();
    for a in std::env::args().skip(1) {
        let (k, v) = a
            .split_once('=')
            .ok_or_else(|| anyhow::anyhow!("'{a}': need key=value"))?;
        let b = |v: &str| v == "1" || v == "true";
        match k {
            "env" => o.env = v.into(),
            "seed" => o.seed = v.parse()?,
            "cells" => o.cells = v.parse()?,
            "budget" => o.budget = v.parse()?,
            "init" => o.init = v.into(),
            "episodes" => o.episodes = v.parse()?,
            "n_transfer" => o.n_transfer = v.parse()?,
            "history" => o.history = b(v),
            "hidden" => o.hidden = v.split(',').map(|x| x.parse()).collect::<Result<_, _>>()?,
            "members" => o.members = v.parse()?,
            "epochs" => o.epochs = v.parse()?,
            "mu" => o.mu = v.parse()?,
            "lambda" => o.lambda = v.parse()?,
            "gens" => o.gens = v.parse()?,
            "rule" => o.rule = v.into(),
            "k_sel" => o.k_sel = v.parse()?,
            "max_spread" => o.max_spread = v.parse()?,
            "min_nov" => o.min_nov = v.parse()?,
            "warm" => o.warm = b(v),
            "termination" => o.termination = b(v),
            "projection" => o.projection = b(v),
            "baselines" => o.baselines = Some(v.into()),
            "diag" => o.diag = b(v),
            "drop_end" => o.drop_end = b(v),
            "search" => o.search = v.into(),
            "add" => o.add = v.parse()?,
            _ => anyhow::bail!("unknown option '{k}'"),
        }
    }
    Ok(o)
}

/// Appends the transitions of `tr` to `data`; with `history` the "action" is
/// `(a_t, s_t - s_{t-1})` (zero change at `t = 0`, where the reset observation stands in).
fn add_transitions(data: &mut mbns::data::Transitions, tr: &Trajectories, history: bool, drop_end: bool) {
    let (o, a) = (tr.obs_dim, tr.act_dim);
    for i in 0..tr.n {
        let ep = data.lengths.len() as u64;
        let (s, ac, len) = (tr.states_of(i), tr.actions_of(i), tr.lengths[i]);
        // An episode that ended early ends on a refused move: its last transition shows the
        // termination rule (the state kept), not the dynamics, which the model should learn.
        let keep = if drop_end && len < tr.horizon {
            len - 1
        } else {
            len
        };
        for t in 0..keep {
            data.obs.extend_from_slice(&s[t * o..(t + 1) * o]);
            data.act.extend_from_slice(&ac[t * a..(t + 1) * a]);
            if history {
                let p = t.saturating_sub(1);
                for j in 0..o {
                    data.act.push(s[t * o + j] - s[p * o + j]);
                }
            }
            data.next_obs.extend_from_slice(&s[(t + 1) * o..(t + 2) * o]);
            data.episode.push(ep);
        }
        data.lengths.push(keep as u64);
    }
}

/// Closed-loop rollouts on the model (history-aware), with the environment's termination and
/// projection applied to the predictions as `ModelEvaluator` does.
struct HistEval<'a> {
    model: &'a EnsembleModel,
    env: &'a dyn Env,
    history: bool,
    termination: bool,
    projection: bool,
}

impl HistEval<'_> {
    /// Final-state descriptors of every row of `params`; `member`: that member alone (else the
    /// members' mean).
    fn descriptors(&self, params: &[f64], member: Option<u32>) -> Vec<f64> {
        self.rollout(params, member).0
    }

    /// Descriptors and the step each predicted episode ended on.
    fn rollout(&self, params: &[f64], member: Option<u32>) -> (Vec<f64>, Vec<usize>) {
        let env = self.env;
        let (o, a, h, d) = (env.obs_dim(), env.act_dim(), env.horizon(), env.bd_dim());
        let ctrl = Controller::new(o, a);
        let n = params.len() / ctrl.n_params();
        let mode = if member.is_some() {
            Propagation::Tsinf
        } else {
            Propagation::Mean
        };
        let mut prop = Propagator::new(self.model, n, mode);
        if let Some(m) = member {
            prop.set_assignment(&vec![m; n]);
        }
        let mut reset = vec![0.0; o];
        env.episode().reset(&mut reset);
        let mut s: Vec<f64> = reset.iter().copied().cycle().take(n * o).collect();
        let mut prev = s.clone();
        let mut nx = vec![0.0; n * o];
        let mut act = vec![0.0; n * a];
        let ax = self.model.act_dim;
        let mut actx = vec![0.0; n * ax];
        let mut done = vec![false; n];
        let mut len = vec![h; n];
        let mut g = rng(0);
        for t in 0..h {
            ctrl.act_batch(params, &s, &mut act);
            for i in 0..n {
                let row = &mut actx[i * ax..(i + 1) * ax];
                for (x, y) in row[..a].iter_mut().zip(&act[i * a..(i + 1) * a]) {
                    *x = y.clamp(-1.0, 1.0);
                }
                if self.history {
                    for (j, x) in row[a..].iter_mut().enumerate() {
                        *x = s[i * o + j] - prev[i * o + j];
                    }
                }
            }
            prop.step(&s, &actx, &mut nx, &mut g);
            for i in 0..n {
                let (cur, next) = (&s[i * o..(i + 1) * o], &mut nx[i * o..(i + 1) * o]);
                if done[i] {
                    next.copy_from_slice(cur);
                    continue;
                }
                if self.projection {
                    env.project_predicted(next);
                }
                if self.termination {
                    match env.predicted_end(cur, next) {
                        Some(End::Refused) => {
                            next.copy_from_slice(cur);
                            done[i] = true;
                            len[i] = t + 1;
                        }
                        Some(End::Reached) => {
                            done[i] = true;
                            len[i] = t + 1;
                        }
                        None => {}
                    }
                }
            }
            std::mem::swap(&mut prev, &mut s);
            std::mem::swap(&mut s, &mut nx);
        }
        let mut bd = vec![0.0; n * d];
        for i in 0..n {
            let b = &mut bd[i * d..(i + 1) * d];
            env.descriptor(&s[i * o..(i + 1) * o], b);
            for (x, [lo, hi]) in b.iter_mut().zip(env.bd_bounds()) {
                *x = if x.is_finite() { x.clamp(*lo, *hi) } else { *lo };
            }
        }
        (bd, len)
    }
}

/// Model accuracy on fresh random policies: descriptor error, and how well episode ends match.
fn diag(env: &dyn Env, ev: &HistEval, seed: u64) -> anyhow::Result<()> {
    let init = mbns::init::make("random-policies")?;
    let real = init.gather(env, 200, derive_seed(seed, 99))?;
    let (bd, len) = ev.rollout(&real.params, None);
    let d = env.bd_dim();
    let h = env.horizon();
    let (mut e_full, mut n_full, mut e_early, mut n_early) = (0.0, 0, 0.0, 0);
    let mut dl = 0.0;
    for i in 0..real.n {
        let e: f64 = bd[i * d..(i + 1) * d]
            .iter()
            .zip(real.bd_of(i))
            .map(|(x, y)| (x - y) * (x - y))
            .sum::<f64>()
            .sqrt();
        if real.lengths[i] == h {
            e_full += e;
            n_full += 1;
        } else {
            e_early += e;
            n_early += 1;
        }
        dl += (real.lengths[i] as f64 - len[i] as f64).abs();
    }
    let mean_len = |l: &[usize]| l.iter().sum::<usize>() as f64 / l.len() as f64;
    eprintln!(
        "diag: bd err full-horizon {:.3} (n {n_full}) ended-early {:.3} (n {n_early}); mean length real {:.1} model {:.1}; mean |dlen| {:.1}",
        e_full / n_full.max(1) as f64,
        e_early / n_early.max(1) as f64,
        mean_len(&real.lengths),
        mean_len(&len),
        dl / real.n as f64
    );
    Ok(())
}

impl Evaluator for HistEval<'_> {
    fn evaluate(&mut self, params: &[f64]) -> mbns::Result<Evaluation> {
        let p = Controller::new(self.env.obs_dim(), self.env.act_dim()).n_params();
        let n = params.len() / p;
        let mut tr = Trajectories::empty(self.env, n, p);
        tr.params.copy_from_slice(params);
        tr.bd = self.descriptors(params, None);
        tr.lengths.fill(self.env.horizon());
        Ok(Evaluation {
            trajectories: tr,
            members: None,
        })
    }
    fn name(&self) -> &str {
        "model-history"
    }
}

fn main() -> anyhow::Result<()> {
    let o = parse()?;
    let t_start = std::time::Instant::now();
    let env = mbns::env::make(&o.env)?;
    let env = env.as_ref();
    let (obs, act, d) = (env.obs_dim(), env.act_dim(), env.bd_dim());
    let init = mbns::init::make(&o.init)?;
    let boot = init.gather(env, o.episodes, derive_seed(o.seed, 1))?;
    let ax = if o.history { act + obs } else { act };
    let mut data = mbns::data::Transitions::new(obs, ax);
    add_transitions(&mut data, &boot, o.history, o.drop_end);
    let mut real_bd = boot.bd.clone();
    let env_p = Controller::new(obs, act).n_params();
    // Real controllers and their descriptors (open-loop bootstrap episodes have none).
    let (mut real_p, mut real_bd_p) = if boot.n_params == env_p {
        (boot.params.clone(), boot.bd.clone())
    } else {
        (vec![], vec![])
    };
    let mut n_real = o.episodes;
    let mut wd = vec![2.5e-5, 5e-5, 7.5e-5];
    wd.resize(o.hidden.len() + 1, 7.5e-5);
    let tcfg = TrainConfig {
        members: o.members,
        hidden: o.hidden.clone(),
        weight_decay: wd,
        max_epochs: Some(o.epochs),
        ..TrainConfig::default()
    }
    .check()?;
    let mut model: Option<EnsembleModel> = None;
    let mut it = 0u64;
    let (mut t_train, mut t_search) = (0.0, 0.0);
    while n_real < o.budget {
        let t0 = std::time::Instant::now();
        let warm = if o.warm { model.as_ref() } else { None };
        let m = train(
            &data,
            env.name(),
            &tcfg,
            derive_seed(derive_seed(o.seed, 2), it),
            warm,
            &mut |_| {},
        )?;
        t_train += t0.elapsed().as_secs_f64();
        let t1 = std::time::Instant::now();
        let mut ev = HistEval {
            model: &m,
            env,
            history: o.history,
            termination: o.termination,
            projection: o.projection,
        };
        if o.diag {
            diag(env, &ev, o.seed)?;
        }
        let ns = NsConfig {
            mu: o.mu,
            lambda: o.lambda,
            generations: o.gens,
            ..NsConfig::default()
        };
        let (cand_p, cand_bd, ns_nov) = if o.search == "real" {
            let icfg = ImagineConfig {
                mu: o.mu,
                lambda: o.lambda,
                generations: o.gens,
                add: o.add,
                ..ImagineConfig::default()
            };
            let im = imagine(
                &mut ev,
                env_p,
                d,
                &real_p,
                &real_bd_p,
                &icfg,
                derive_seed(derive_seed(o.seed, 3), it),
            )?;
            (im.params, im.bd, None)
        } else {
            let res = mbns::ns::run(
                env,
                &mut ev,
                &ns,
                derive_seed(derive_seed(o.seed, 3), it),
                &mut |_| {},
            )?;
            // Candidates: the model archive and the final population.
            let arch = res.archive.trajectories();
            let pop = &res.population.trajectories;
            let mut cp = arch.params.clone();
            cp.extend_from_slice(&pop.params);
            let mut cb = arch.bd.clone();
            cb.extend_from_slice(&pop.bd);
            (cp, cb, Some(res.archive.novelty()[..arch.n].to_vec()))
        };
        let p = env_p;
        let nc = cand_bd.len() / d;
        let n = o.n_transfer.min(o.budget - n_real);
        let rows: Vec<usize> = match o.rule.as_str() {
            "most-novel" => {
                let nov = ns_nov
                    .as_deref()
                    .ok_or_else(|| anyhow::anyhow!("rule=most-novel needs search=ns"))?;
                let mut r: Vec<usize> = (0..nov.len()).collect();
                r.sort_by(|&a, &b| nov[b].total_cmp(&nov[a]).then(a.cmp(&b)));
                r.truncate(n);
                r
            }
            "greedy" => {
                let eligible = if o.max_spread.is_finite() && m.members() > 1 {
                    let mut mem = Vec::with_capacity(m.members() * nc * d);
                    for j in 0..m.members() as u32 {
                        mem.extend(ev.descriptors(&cand_p, Some(j)));
                    }
                    member_spread(&mem, m.members(), nc, d)
                        .iter()
                        .map(|&s| s <= o.max_spread)
                        .collect()
                } else {
                    vec![true; nc]
                };
                greedy_novel(&real_bd, &cand_bd, d, o.k_sel, n, &eligible, o.min_nov).rows
            }
            r => anyhow::bail!("unknown rule '{r}'"),
        };
        t_search += t1.elapsed().as_secs_f64();
        if rows.is_empty() {
            eprintln!("iteration {it}: nothing to transfer");
            break;
        }
        let mut chosen = Vec::with_capacity(rows.len() * p);
        let mut pred = Vec::with_capacity(rows.len() * d);
        for &r in &rows {
            chosen.extend_from_slice(&cand_p[r * p..(r + 1) * p]);
            pred.extend_from_slice(&cand_bd[r * d..(r + 1) * d]);
        }
        let real = rollout(env, &chosen);
        let err: f64 = pred
            .chunks_exact(d)
            .zip(real.bd.chunks_exact(d))
            .map(|(a, b)| {
                a.iter()
                    .zip(b)
                    .map(|(x, y)| (x - y) * (x - y))
                    .sum::<f64>()
                    .sqrt()
            })
            .sum::<f64>()
            / real.n as f64;
        add_transitions(&mut data, &real, o.history, o.drop_end);
        real_bd.extend_from_slice(&real.bd);
        real_p.extend_from_slice(&real.params);
        real_bd_p.extend_from_slice(&real.bd);
        n_real += real.n;
        let c = CoverageCurve::new(&real_bd, env.bd_bounds(), o.cells);
        eprintln!(
            "iter {it}: real {n_real} coverage {:.2} transferred {} bd_err {err:.3} epochs {}",
            c.final_coverage(),
            real.n,
            m.summary.epochs
        );
        model = Some(m);
        it += 1;
    }
    let curve = CoverageCurve::new(&real_bd, env.bd_bounds(), o.cells);
    let cells = curve.fills.len();
    let mut out = serde_json::json!({
        "env": o.env, "seed": o.seed, "budget": n_real, "coverage": curve.final_coverage(),
        "seconds": t_start.elapsed().as_secs_f64(), "train_s": t_train, "search_s": t_search,
        "opts": format!("{o:?}"),
    });
    if let Some(path) = &o.baselines {
        let mut curves = vec![];
        for line in std::fs::read_to_string(path)?.lines() {
            let v: serde_json::Value = serde_json::from_str(line)?;
            if v["env"] == o.env.as_str() && v["cells"] == o.cells && v["seed"] == o.seed {
                curves.push((
                    v["method"].as_str().unwrap_or("?").to_string(),
                    serde_json::from_value::<CoverageCurve>(v["curve"].clone())?,
                ));
            }
        }
        let refs: Vec<&CoverageCurve> = curves.iter().map(|(_, c)| c).collect();
        let r = efficiency_ratio(cells, n_real, &refs);
        let per: Vec<String> = curves
            .iter()
            .map(|(m, c)| {
                format!(
                    "{m}:{}",
                    c.first_reaching_cells(cells)
                        .map_or(format!(">{}", c.evaluations), |n| n.to_string())
                )
            })
            .collect();
        out["ratio"] = serde_json::json!(r.ratio);
        out["lower_bound"] = serde_json::json!(r.lower_bound);
        out["baseline_evaluations"] = serde_json::json!(r.baseline_evaluations);
        out["per_baseline"] = serde_json::json!(per.join(" "));
    }
    println!("{out}");
    Ok(())
}
