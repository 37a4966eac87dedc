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
//! Configuration is typed: [`InitMethod`] is the closed set of methods, each variant holding
//! its own options (`[init.options]` of a run, `--opt` of `mbns gather`), so an option of another
//! method is an error naming it rather than a value silently ignored.
//!
//! Adding a method: one file (its `NAME`, an `Options` type implementing [`InitOptions`], the
//! [`Initializer`]), one line in the [`registry!`] invocation below.

pub mod brownian;
pub mod colored_noise;
pub mod levy;
pub mod random_actions;
pub mod random_policies;
pub mod rarph;

use rayon::prelude::*;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::env::Env;
use crate::policy::{Trajectories, rollout_actions};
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

/// The options of one initializer: serde with every field defaulted and unknown keys refused.
pub trait InitOptions: Default + Clone + PartialEq + std::fmt::Debug + Serialize + DeserializeOwned {
    /// Rejects out-of-range values, naming the key (`init.repeat`, ...).
    fn check(&self) -> Result<()>;
    /// The initializer (the options already checked).
    fn build(&self) -> Box<dyn Initializer>;
}

pub(crate) fn in_range(what: &str, v: f64, ok: bool, range: &str) -> Result<()> {
    if v.is_finite() && ok {
        Ok(())
    } else {
        Err(Error::invalid(
            format!("init.{what}"),
            format!("{v} is not in {range}"),
        ))
    }
}

/// `repeat` (random actions, RARPH) is at least 1.
pub(crate) fn check_repeat(repeat: usize) -> Result<()> {
    if repeat == 0 {
        return Err(Error::invalid("init.repeat", "must be at least 1"));
    }
    Ok(())
}

/// `policy_bounds` (random policies, RARPH) are finite with `lo < hi`.
pub(crate) fn check_policy_bounds([lo, hi]: [f64; 2]) -> Result<()> {
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(Error::invalid(
            "init.policy_bounds",
            format!("[{lo}, {hi}] must be finite with lo < hi"),
        ));
    }
    Ok(())
}

/// A registry entry: name, one-line description, the method with its default options.
pub struct InitEntry {
    /// The name config files and `mbns gather --init` use.
    pub name: &'static str,
    /// One line for `--help` and listings.
    pub about: &'static str,
    /// The method with its default options.
    pub default: fn() -> InitMethod,
}

/// Options as a TOML table (every key, defaults included).
fn table_of<O: Serialize>(o: &O) -> toml::Table {
    match toml::Value::try_from(o) {
        Ok(toml::Value::Table(t)) => t,
        // Options are structs of numbers: always a table.
        _ => toml::Table::new(),
    }
}

/// `O` from the table `t` of `method`'s options; errors name the key (`init.<key>`): one that is
/// not an option of `method` (and whose it is), or the one whose value has the wrong type.
fn options_from<O: InitOptions>(method: &str, t: &toml::Table) -> Result<O> {
    let known = table_of(&O::default());
    if let Some(k) = t.keys().find(|k| !known.contains_key(*k)) {
        let own = known.keys().map(String::as_str).collect::<Vec<_>>().join(", ");
        let whose: Vec<&str> = REGISTRY
            .iter()
            .filter(|e| (e.default)().options_table().contains_key(k))
            .map(|e| e.name)
            .collect();
        let hint = if whose.is_empty() {
            String::new()
        } else {
            format!("; it is an option of {}", whose.join(", "))
        };
        return Err(Error::invalid(
            format!("init.{k}"),
            format!("not an option of {method} (its options: {own}){hint}"),
        ));
    }
    toml::Value::Table(t.clone()).try_into::<O>().map_err(|e| {
        // The message does not say which key: the first that fails on its own.
        let key = t
            .iter()
            .find(|(k, v)| {
                let one: toml::Table = [((*k).clone(), (*v).clone())].into_iter().collect();
                toml::Value::Table(one).try_into::<O>().is_err()
            })
            .map_or("options", |(k, _)| k.as_str());
        Error::invalid(format!("init.{key}"), e.message().trim())
    })
}

/// Declares [`InitMethod`] and [`REGISTRY`]: one line per method, `Variant: module, "about"`,
/// the module defining `NAME`, `Options` and the initializer.
macro_rules! registry {
    ($($variant:ident: $module:ident, $about:literal;)+) => {
        /// `init.method`: the closed set of initializers, each with its own options.
        #[derive(Debug, Clone, PartialEq)]
        pub enum InitMethod {
            $(#[doc = $about] $variant($module::Options),)+
        }

        /// Every initializer mbns knows, in listing order.
        pub const REGISTRY: &[InitEntry] = &[
            $(InitEntry {
                name: $module::NAME,
                about: $about,
                default: || InitMethod::$variant(Default::default()),
            },)+
        ];

        impl InitMethod {
            /// The registry name.
            pub fn name(&self) -> &'static str {
                match self {
                    $(Self::$variant(_) => $module::NAME,)+
                }
            }

            /// Rejects out-of-range options, naming the key (`init.beta`, ...).
            pub fn check(&self) -> Result<()> {
                match self {
                    $(Self::$variant(o) => o.check(),)+
                }
            }

            /// The initializer, after [`InitMethod::check`].
            pub fn build(&self) -> Result<Box<dyn Initializer>> {
                self.check()?;
                Ok(match self {
                    $(Self::$variant(o) => o.build(),)+
                })
            }

            /// The method's options as a TOML table, every key written out.
            pub fn options_table(&self) -> toml::Table {
                match self {
                    $(Self::$variant(o) => table_of(o),)+
                }
            }

            /// The method registered as `name` with the options in `options` (missing keys at
            /// their defaults). Errors name the key; values are range-checked by
            /// [`InitMethod::check`], not here.
            pub fn from_parts(name: &str, options: &toml::Table) -> Result<Self> {
                match name {
                    $($module::NAME => Ok(Self::$variant(options_from(name, options)?)),)+
                    _ => Err(Error::UnknownInit {
                        name: name.to_string(),
                        known: known_names(),
                    }),
                }
            }
        }
    };
}

registry! {
    RandomActions: random_actions, "uniform random actions, each held for `repeat` steps";
    RandomPolicies: random_policies, "random controllers (parameters uniform in policy_bounds), closed loop";
    Rarph: rarph, "hybrid: rarph_fraction of the budget random actions, the rest random policies";
    Brownian: brownian, "Brownian-motion actions (Gaussian random walk, clipped)";
    ColoredNoise: colored_noise, "coloured-noise actions, power spectrum 1/f^beta per action dimension";
    Levy: levy, "Lévy-flight actions (heavy-tailed random walk, Mantegna's algorithm)";
}

impl Default for InitMethod {
    /// Random actions with their default options (the study's initializer).
    fn default() -> Self {
        InitMethod::RandomActions(Default::default())
    }
}

/// The names of every registered initializer, comma separated.
pub fn known_names() -> String {
    REGISTRY.iter().map(|e| e.name).collect::<Vec<_>>().join(", ")
}

/// The initializer registered as `name` with its default options.
pub fn make(name: &str) -> Result<Box<dyn Initializer>> {
    InitMethod::from_parts(name, &toml::Table::new())?.build()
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
        let init = make(name).unwrap();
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
                make(entry.name).unwrap().gather(env.as_ref(), 7, 43).unwrap()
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
                let init = make(entry.name).unwrap();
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
        let err = make("nope").err().unwrap();
        assert!(matches!(err, Error::UnknownInit { .. }));
        let msg = err.to_string();
        assert!(
            msg.contains("nope") && msg.contains("random-actions") && msg.contains("levy"),
            "{msg}"
        );
    }

    #[test]
    fn bad_options_are_rejected_by_name() {
        use InitMethod as M;
        let bad: Vec<(&str, InitMethod)> = vec![
            (
                "init.repeat",
                M::RandomActions(random_actions::Options { repeat: 0 }),
            ),
            (
                "init.repeat",
                M::Rarph(rarph::Options {
                    repeat: 0,
                    ..Default::default()
                }),
            ),
            (
                "init.rarph_fraction",
                M::Rarph(rarph::Options {
                    rarph_fraction: 1.5,
                    ..Default::default()
                }),
            ),
            (
                "init.rarph_fraction",
                M::Rarph(rarph::Options {
                    rarph_fraction: f64::NAN,
                    ..Default::default()
                }),
            ),
            (
                "init.policy_bounds",
                M::RandomPolicies(random_policies::Options {
                    policy_bounds: [5.0, -5.0],
                }),
            ),
            (
                "init.policy_bounds",
                M::Rarph(rarph::Options {
                    policy_bounds: [0.0, f64::INFINITY],
                    ..Default::default()
                }),
            ),
            (
                "init.beta",
                M::ColoredNoise(colored_noise::Options {
                    beta: 9.0,
                    ..Default::default()
                }),
            ),
            (
                "init.colored_scale",
                M::ColoredNoise(colored_noise::Options {
                    colored_scale: 0.0,
                    ..Default::default()
                }),
            ),
            (
                "init.colored_fmin",
                M::ColoredNoise(colored_noise::Options {
                    colored_fmin: 0.7,
                    ..Default::default()
                }),
            ),
            (
                "init.brownian_sigma",
                M::Brownian(brownian::Options { brownian_sigma: -0.1 }),
            ),
            (
                "init.levy_alpha",
                M::Levy(levy::Options {
                    levy_alpha: 2.0,
                    ..Default::default()
                }),
            ),
            (
                "init.levy_alpha",
                M::Levy(levy::Options {
                    levy_alpha: 0.0,
                    ..Default::default()
                }),
            ),
            (
                "init.levy_scale",
                M::Levy(levy::Options {
                    levy_scale: f64::INFINITY,
                    ..Default::default()
                }),
            ),
        ];
        for (what, m) in bad {
            let err = m
                .check()
                .err()
                .unwrap_or_else(|| panic!("{what} accepted: {m:?}"));
            match &err {
                Error::Invalid { what: w, .. } => assert_eq!(w, what, "{err}"),
                other => panic!("{other}"),
            }
            assert!(m.build().is_err(), "build checks the options");
        }
        for e in REGISTRY {
            assert!((e.default)().check().is_ok(), "{}", e.name);
            assert_eq!((e.default)().name(), e.name);
        }
    }

    #[test]
    fn options_are_the_methods_own_with_defaults_and_named_errors() {
        let t = |s: &str| -> toml::Table { toml::from_str(s).unwrap() };
        let m = InitMethod::from_parts("colored-noise", &t("beta = 2.0")).unwrap();
        assert_eq!(
            m,
            InitMethod::ColoredNoise(colored_noise::Options {
                beta: 2.0,
                ..Default::default()
            })
        );
        assert_eq!(
            InitMethod::from_parts("random-actions", &t("")).unwrap(),
            InitMethod::default()
        );
        // Every method's table reads back to itself.
        for e in REGISTRY {
            let d = (e.default)();
            assert_eq!(InitMethod::from_parts(e.name, &d.options_table()).unwrap(), d);
        }
        let named = |name: &str, text: &str| match InitMethod::from_parts(name, &t(text)) {
            Err(Error::Invalid { what, msg }) => format!("{what}: {msg}"),
            other => panic!("{other:?}"),
        };
        // Another method's option: named, with whose it is.
        let e = named("random-actions", "repeat = 2\nbeta = 2.0");
        assert!(e.starts_with("init.beta: not an option of random-actions"), "{e}");
        assert!(
            e.contains("(its options: repeat)") && e.contains("colored-noise"),
            "{e}"
        );
        // A typo: named, no owner.
        let e = named("rarph", "repeat = 2\nrepaet = 3");
        assert!(
            e.starts_with("init.repaet:") && !e.contains("option of random"),
            "{e}"
        );
        // A wrong type: the key whose value it is.
        let e = named("rarph", "rarph_fraction = 0.5\nrepeat = \"x\"");
        assert!(e.starts_with("init.repeat:"), "{e}");
        assert!(matches!(
            InitMethod::from_parts("nope", &t("")),
            Err(Error::UnknownInit { .. })
        ));
    }
}
