//! Initializers: how the first model's data is gathered.
//!
//! An [`Initializer`] runs a budget of episodes on the real environment, each from a fresh reset,
//! and returns them as [`Trajectories`] (the `mbns rollout` layout). The methods of the study are
//! random actions, random policies and their hybrid RARPH; the study's code base also has
//! Brownian-motion, coloured-noise and Lévy-flight actions. Every action is clipped to `[-1, 1]`.
//!
//! Seeding: episode `i` draws everything it needs from its own `task_rng(seed, i)`, and episodes
//! run in parallel through the rollout helpers, so the result is the same for any number of
//! threads, and the same seed gives identical trajectories.
//!
//! Adding a method: one file implementing [`Initializer`], one line in [`REGISTRY`].

pub mod brownian;
pub mod colored_noise;
pub mod levy;
pub mod random_actions;
pub mod random_policies;
pub mod rarph;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::env::Env;
use crate::policy::{PARAM_BOUNDS, Trajectories, rollout_actions};
use crate::rng::{Rng, task_rng};
use crate::{Error, Result};

/// A way of gathering the first data set.
pub trait Initializer: Send + Sync {
    /// The registry name, e.g. `random-actions`.
    fn name(&self) -> &str;
    /// Runs `episodes` episodes on `env` from reset, seeded; returns the trajectories (rollout
    /// layout). Open-loop methods have no controller parameters (`n_params = 0`).
    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories>;
}

/// Parameters of every initializer (each method reads the ones it needs).
///
/// Every field has a default, so a config file names only what it changes; unknown keys are
/// rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitParams {
    /// Random actions: a new action every `repeat` steps, held for `repeat` steps (`R`, ≥ 1).
    pub repeat: usize,
    /// RARPH: the fraction of the budget run with random actions, in `[0, 1]`; the rest runs
    /// random policies. The count is rounded half up, so an odd budget at 0.5 gives the extra
    /// episode to random actions.
    pub rarph_fraction: f64,
    /// Random policies (and RARPH): every controller parameter is uniform in `[lo, hi]`.
    pub policy_bounds: [f64; 2],
    /// Coloured noise: the spectrum exponent, power ∝ `1 / f^beta` (0 white, 1 pink, 2 red),
    /// in `[-2, 4]`.
    pub beta: f64,
    /// Coloured noise: the unit-variance series is multiplied by this (> 0) before clipping.
    pub colored_scale: f64,
    /// Coloured noise: low-frequency cutoff in cycles per step, in `[0, 0.5]`; below it the
    /// spectrum is flat (0 means `1 / horizon`, as in the `colorednoise` package).
    pub colored_fmin: f64,
    /// Brownian actions: standard deviation (> 0) of the Gaussian increment of each step.
    pub brownian_sigma: f64,
    /// Lévy-flight actions: stability index of the steps, in `(0, 2)` (Mantegna's algorithm).
    pub levy_alpha: f64,
    /// Lévy-flight actions: scale (> 0) of the steps.
    pub levy_scale: f64,
}

impl Default for InitParams {
    fn default() -> Self {
        InitParams {
            repeat: 5,
            rarph_fraction: 0.5,
            policy_bounds: PARAM_BOUNDS,
            beta: 1.0,
            colored_scale: 1.0,
            colored_fmin: 0.0,
            brownian_sigma: 0.1,
            levy_alpha: 1.5,
            levy_scale: 0.05,
        }
    }
}

fn in_range(what: &str, v: f64, ok: bool, range: &str) -> Result<()> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(Error::invalid(
            format!("init.{what}"),
            format!("{v} is not in {range}"),
        ))
    }
}

impl InitParams {
    /// Rejects out-of-range values, naming the offending key (`init.repeat`, ...).
    pub fn check(&self) -> Result<()> {
        if self.repeat == 0 {
            return Err(Error::invalid("init.repeat", "must be at least 1"));
        }
        let f = self.rarph_fraction;
        in_range("rarph_fraction", f, (0.0..=1.0).contains(&f), "[0, 1]")?;
        let [lo, hi] = self.policy_bounds;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(Error::invalid(
                "init.policy_bounds",
                format!("[{lo}, {hi}] must be finite with lo < hi"),
            ));
        }
        in_range("beta", self.beta, (-2.0..=4.0).contains(&self.beta), "[-2, 4]")?;
        in_range(
            "colored_scale",
            self.colored_scale,
            self.colored_scale > 0.0,
            "(0, inf)",
        )?;
        let fm = self.colored_fmin;
        in_range("colored_fmin", fm, (0.0..=0.5).contains(&fm), "[0, 0.5]")?;
        let s = self.brownian_sigma;
        in_range("brownian_sigma", s, s > 0.0, "(0, inf)")?;
        let a = self.levy_alpha;
        in_range("levy_alpha", a, a > 0.0 && a < 2.0, "(0, 2)")?;
        in_range("levy_scale", self.levy_scale, self.levy_scale > 0.0, "(0, inf)")?;
        Ok(())
    }
}

/// A registry entry: name, one-line description, constructor (parameters already checked).
pub struct InitEntry {
    /// The name `make` and config files use.
    pub name: &'static str,
    /// One line for `--help` and listings.
    pub about: &'static str,
    /// The constructor; `make` checks the parameters before calling it.
    pub make: fn(&InitParams) -> Box<dyn Initializer>,
}

/// Every initializer mbns knows, by name.
pub const REGISTRY: &[InitEntry] = &[
    InitEntry {
        name: random_actions::NAME,
        about: "uniform random actions, each held for `repeat` steps",
        make: |p| Box::new(random_actions::RandomActions::new(p)),
    },
    InitEntry {
        name: random_policies::NAME,
        about: "random controllers (parameters uniform in policy_bounds), closed loop",
        make: |p| Box::new(random_policies::RandomPolicies::new(p)),
    },
    InitEntry {
        name: rarph::NAME,
        about: "hybrid: rarph_fraction of the budget random actions, the rest random policies",
        make: |p| Box::new(rarph::Rarph::new(p)),
    },
    InitEntry {
        name: brownian::NAME,
        about: "Brownian-motion actions (Gaussian random walk, clipped)",
        make: |p| Box::new(brownian::Brownian::new(p)),
    },
    InitEntry {
        name: colored_noise::NAME,
        about: "coloured-noise actions, power spectrum 1/f^beta per action dimension",
        make: |p| Box::new(colored_noise::ColoredNoise::new(p)),
    },
    InitEntry {
        name: levy::NAME,
        about: "Lévy-flight actions (heavy-tailed random walk, Mantegna's algorithm)",
        make: |p| Box::new(levy::Levy::new(p)),
    },
];

/// The names of every registered initializer, comma separated.
pub fn known_names() -> String {
    REGISTRY.iter().map(|e| e.name).collect::<Vec<_>>().join(", ")
}

/// Builds the initializer registered as `name`, after checking `params`.
pub fn make(name: &str, params: &InitParams) -> Result<Box<dyn Initializer>> {
    params.check()?;
    REGISTRY
        .iter()
        .find(|e| e.name == name)
        .map(|e| (e.make)(params))
        .ok_or_else(|| Error::UnknownInit {
            name: name.to_string(),
            known: known_names(),
        })
}

/// Refuses a budget whose trajectories (and the transitions made of them) would not fit in
/// memory, or whose size overflows: `episodes` is a user number.
pub fn check_episodes(env: &dyn Env, episodes: usize) -> Result<()> {
    let (h, o, a) = (env.horizon() as u64, env.obs_dim() as u64, env.act_dim() as u64);
    let p = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params() as u64;
    // Per episode, f64s: states, actions and the generated action sequence, parameters and
    // descriptor, then the transitions (obs, act, next_obs, episode index).
    let per_episode = 2 * (h + 1) * o + 3 * h * a + p + env.bd_dim() as u64 + h;
    crate::limits::check_product("episodes", &[episodes as u64, per_episode, 8])?;
    Ok(())
}

/// Runs `episodes` open-loop episodes on `env`: `generate(rng, actions)` writes the whole action
/// sequence of an episode (`horizon × act_dim`, row-major) from that episode's own generator
/// `task_rng(seed, i)`. Sequences are clipped to `[-1, 1]` and generated in parallel; the
/// episodes then run in parallel.
pub(crate) fn open_loop(
    env: &dyn Env,
    episodes: usize,
    seed: u64,
    generate: impl Fn(&mut Rng, &mut [f64]) + Sync,
) -> Trajectories {
    let len = env.horizon() * env.act_dim();
    let mut seqs = vec![0.0; episodes * len];
    if len > 0 {
        seqs.par_chunks_mut(len).enumerate().for_each(|(i, seq)| {
            generate(&mut task_rng(seed, i as u64), seq);
            clip(seq);
        });
    }
    rollout_actions(env, &seqs, episodes)
}

/// Clips every value to `[-1, 1]`.
pub(crate) fn clip(xs: &mut [f64]) {
    for x in xs {
        *x = x.clamp(-1.0, 1.0);
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    use crate::env::Env;
    use crate::policy::Trajectories;

    /// Recorded actions of every episode, up to its length.
    pub fn executed_actions(tr: &Trajectories) -> impl Iterator<Item = &[f64]> + '_ {
        (0..tr.n).flat_map(move |i| tr.actions_of(i)[..tr.lengths[i] * tr.act_dim].chunks_exact(tr.act_dim))
    }

    /// Every shape invariant of the rollout layout, and actions within `[-1, 1]`.
    pub fn check_layout(env: &dyn Env, tr: &Trajectories, n: usize) {
        assert_eq!(tr.n, n);
        assert_eq!(tr.lengths.len(), n);
        assert_eq!(tr.states.len(), n * (env.horizon() + 1) * env.obs_dim());
        for i in 0..n {
            let l = tr.lengths[i];
            assert!(l >= 1 && l <= env.horizon());
            let s = tr.states_of(i);
            assert!(s[..(l + 1) * tr.obs_dim].iter().all(|x| x.is_finite()));
            assert!(s[(l + 1) * tr.obs_dim..].iter().all(|x| x.is_nan()));
            let a = tr.actions_of(i);
            assert!(a[..l * tr.act_dim].iter().all(|x| (-1.0..=1.0).contains(x)));
            assert!(a[l * tr.act_dim..].iter().all(|x| x.is_nan()));
            assert!(tr.bd_of(i).iter().all(|x| x.is_finite()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env;

    fn gather_with_threads(name: &str, threads: usize) -> Trajectories {
        let env = env::make("redundant_arm").unwrap();
        let init = make(name, &InitParams::default()).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| init.gather(env.as_ref(), 7, 42).unwrap())
    }

    #[test]
    fn every_method_is_deterministic_for_any_thread_count() {
        for entry in REGISTRY {
            let one = gather_with_threads(entry.name, 1);
            let two = gather_with_threads(entry.name, 2);
            // NaN padding makes `==` false, so compare bit patterns.
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one.states), bits(&two.states), "{}", entry.name);
            assert_eq!(bits(&one.actions), bits(&two.actions), "{}", entry.name);
            assert_eq!(bits(&one.params), bits(&two.params), "{}", entry.name);
            assert_eq!(one.lengths, two.lengths, "{}", entry.name);
            let other = {
                let env = env::make("redundant_arm").unwrap();
                make(entry.name, &InitParams::default())
                    .unwrap()
                    .gather(env.as_ref(), 7, 43)
                    .unwrap()
            };
            assert_ne!(
                bits(&one.actions),
                bits(&other.actions),
                "{}: the seed matters",
                entry.name
            );
        }
    }

    #[test]
    fn every_method_fills_the_layout_on_both_envs() {
        for env_name in ["redundant_arm", "redundant_arm_no_walls", "redundant_arm:5"] {
            let env = env::make(env_name).unwrap();
            for entry in REGISTRY {
                let init = make(entry.name, &InitParams::default()).unwrap();
                assert_eq!(init.name(), entry.name);
                let tr = init.gather(env.as_ref(), 6, 1).unwrap();
                test_util::check_layout(env.as_ref(), &tr, 6);
                let empty = init.gather(env.as_ref(), 0, 1).unwrap();
                assert_eq!((empty.n, empty.states.len()), (0, 0));
            }
        }
    }

    #[test]
    fn unknown_name_is_an_error() {
        let err = make("nope", &InitParams::default()).err().unwrap();
        assert!(matches!(err, Error::UnknownInit { .. }));
        let msg = err.to_string();
        assert!(
            msg.contains("nope") && msg.contains("random-actions") && msg.contains("levy"),
            "{msg}"
        );
    }

    #[test]
    fn bad_parameters_are_rejected_by_name() {
        let d = InitParams::default;
        let bad: Vec<(&str, InitParams)> = vec![
            ("init.repeat", InitParams { repeat: 0, ..d() }),
            (
                "init.rarph_fraction",
                InitParams {
                    rarph_fraction: 1.5,
                    ..d()
                },
            ),
            (
                "init.rarph_fraction",
                InitParams {
                    rarph_fraction: f64::NAN,
                    ..d()
                },
            ),
            (
                "init.policy_bounds",
                InitParams {
                    policy_bounds: [5.0, -5.0],
                    ..d()
                },
            ),
            (
                "init.policy_bounds",
                InitParams {
                    policy_bounds: [0.0, f64::INFINITY],
                    ..d()
                },
            ),
            ("init.beta", InitParams { beta: 9.0, ..d() }),
            (
                "init.colored_scale",
                InitParams {
                    colored_scale: 0.0,
                    ..d()
                },
            ),
            (
                "init.colored_fmin",
                InitParams {
                    colored_fmin: 0.7,
                    ..d()
                },
            ),
            (
                "init.brownian_sigma",
                InitParams {
                    brownian_sigma: -0.1,
                    ..d()
                },
            ),
            (
                "init.levy_alpha",
                InitParams {
                    levy_alpha: 2.0,
                    ..d()
                },
            ),
            (
                "init.levy_alpha",
                InitParams {
                    levy_alpha: 0.0,
                    ..d()
                },
            ),
            (
                "init.levy_scale",
                InitParams {
                    levy_scale: f64::INFINITY,
                    ..d()
                },
            ),
        ];
        for (what, p) in bad {
            let err = p
                .check()
                .err()
                .unwrap_or_else(|| panic!("{what} accepted: {p:?}"));
            match &err {
                Error::Invalid { what: w, .. } => assert_eq!(w, what, "{err}"),
                other => panic!("{other}"),
            }
            assert!(make("random-actions", &p).is_err(), "make checks the parameters");
        }
        assert!(d().check().is_ok());
    }

    #[test]
    fn params_deserialize_with_defaults_and_reject_unknown_keys() {
        let p: InitParams = toml::from_str("repeat = 3\nbeta = 2.0").unwrap();
        assert_eq!(
            p,
            InitParams {
                repeat: 3,
                beta: 2.0,
                ..InitParams::default()
            }
        );
        assert!(toml::from_str::<InitParams>("repaet = 3").is_err());
        let back: InitParams = serde_json::from_str(&serde_json::to_string(&p).unwrap()).unwrap();
        assert_eq!(back, p);
        let empty: InitParams = toml::from_str("").unwrap();
        assert_eq!(empty, InitParams::default());
    }
}
