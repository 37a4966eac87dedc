//! The shared test trajectories of a sweep's prediction-error measurements, per environment.

use std::path::Path;

use super::exec::SweepProgress;
use super::grid::fnv1a;
use super::spec::Sweep;
use crate::data::npz::{Array, Npz, write_npz};
use crate::data::{TestTrajectories, trajectory_arrays};
use crate::experiment::config::{RunConfig, own_init_options, set_dotted};
use crate::ns::EnvEvaluator;
use crate::policy::{Trajectories, rollout};
use crate::rng::derive_seed;
use crate::{Error, Result};

/// Picks `n` of the `bd` rows (`m × d`) spread over descriptor space: farthest-point sampling
/// in coordinates scaled to the bounds, from row 0, ties to the lower index. Sorted indices.
pub fn farthest_points(bd: &[f64], d: usize, bounds: &[[f64; 2]], n: usize) -> Vec<usize> {
    let m = bd.len() / d.max(1);
    if m == 0 || n == 0 {
        return vec![];
    }
    let scaled: Vec<f64> = bd
        .chunks_exact(d)
        .flat_map(|r| {
            r.iter().zip(bounds).map(|(x, [lo, hi])| {
                let v = (x - lo) / (hi - lo);
                if v.is_finite() { v } else { 0.0 }
            })
        })
        .collect();
    let dist = |a: usize, b: usize| -> f64 {
        (0..d)
            .map(|k| (scaled[a * d + k] - scaled[b * d + k]).powi(2))
            .sum()
    };
    let mut chosen = vec![0usize];
    let mut near: Vec<f64> = (0..m).map(|i| dist(i, 0)).collect();
    while chosen.len() < n.min(m) {
        let mut best = usize::MAX;
        for i in 0..m {
            if near[i] > 0.0 && (best == usize::MAX || near[i] > near[best]) {
                best = i;
            }
        }
        if best == usize::MAX {
            break; // every remaining row duplicates a chosen one
        }
        chosen.push(best);
        for (i, v) in near.iter_mut().enumerate() {
            *v = v.min(dist(i, best));
        }
    }
    chosen.sort_unstable();
    chosen
}

/// The NS configuration the test trajectories of `env_name` come from (the base's `[ns]` with
/// `sweep.test.generations`), checked.
fn test_ns(sw: &Sweep, env: &dyn crate::env::Env) -> Result<crate::ns::NsConfig> {
    let mut t = sw.base.clone();
    set_dotted(&mut t, "env.name", toml::Value::String(env.name().into()))
        .map_err(|m| Error::invalid("env", m))?;
    let cfg: RunConfig = toml::Value::Table(own_init_options(t))
        .try_into()
        .map_err(|e: toml::de::Error| Error::invalid("base configuration", e.message()))?;
    let mut ns = cfg.ns.clone();
    ns.generations = sw.test.generations;
    ns.check(env.bd_dim())?;
    Ok(ns)
}

/// What the shared test set of `env_name` is made from, recorded in its file (`spec`) so that a
/// shard or a rerun with another `[sweep.test]` or `[ns]` cannot use it unnoticed.
pub fn test_spec(sw: &Sweep, env_name: &str) -> Result<String> {
    let env = crate::env::make(env_name)?;
    let ns = test_ns(sw, env.as_ref())?;
    let ns_text = toml::to_string(&ns).map_err(|e| Error::invalid("ns", e.to_string()))?;
    Ok(format!(
        "n={};generations={};seed={};ns crc32 {:08x}",
        sw.test.n,
        sw.test.generations,
        sw.test.seed,
        crc32fast::hash(ns_text.as_bytes())
    ))
}

/// Makes the test trajectories of `env`: NS on the real environment, then `n` archive members
/// spread over descriptor space, re-run on the real environment (rollout layout).
pub fn make_test_trajectories(sw: &Sweep, env_name: &str) -> Result<Trajectories> {
    let env = crate::env::make(env_name)?;
    let env = env.as_ref();
    let ns = test_ns(sw, env)?;
    let seed = derive_seed(sw.test.seed, fnv1a(&format!("test:{env_name}")));
    let res = crate::ns::run(env, &mut EnvEvaluator::new(env), &ns, seed, &mut |_| {})?;
    let archive = res.archive.trajectories();
    let rows = farthest_points(&archive.bd, env.bd_dim(), env.bd_bounds(), sw.test.n);
    let p = archive.n_params;
    let params: Vec<f64> = rows
        .iter()
        .flat_map(|&r| archive.params[r * p..(r + 1) * p].iter().copied())
        .collect();
    Ok(rollout(env, &params))
}

/// The user's test file of `env_name` (`sweep.test.<env>`), read and checked against the
/// environment; `None` when the sweep makes its own.
pub fn user_test_set(sw: &Sweep, env_name: &str) -> Result<Option<TestTrajectories>> {
    let Some(p) = sw.test.files.get(env_name) else {
        return Ok(None);
    };
    let t = TestTrajectories::read(p)?;
    let env = crate::env::make(env_name)?;
    let np = crate::policy::Controller::new(env.obs_dim(), env.act_dim()).n_params();
    if t.obs_dim != env.obs_dim() || t.n_params != np || t.n == 0 {
        return Err(Error::bad_file(
            p,
            format!(
                "{} trajectories of {}-D states with {} parameters; {env_name} needs {}-D states and {np}",
                t.n,
                t.obs_dim,
                t.n_params,
                env.obs_dim()
            ),
        ));
    }
    Ok(Some(t))
}

/// The test trajectories of `env` for the sweep in `dir`: the user's file, else
/// `DIR/test/<env>.npz`. That file is made once, by whichever shard comes first (written beside
/// and linked into place, never replaced); the others, and reruns, check that it was made from
/// the same specification ([`test_spec`]) and use it.
pub fn test_set(
    sw: &Sweep,
    dir: &Path,
    env_name: &str,
    progress: &dyn SweepProgress,
) -> Result<TestTrajectories> {
    if let Some(t) = user_test_set(sw, env_name)? {
        return Ok(t);
    }
    let path = dir.join("test").join(format!("{env_name}.npz"));
    let spec = test_spec(sw, env_name)?;
    if !path.is_file() {
        progress.message(&format!(
            "test trajectories for {env_name}: NS on the real environment, {} generations",
            sw.test.generations
        ));
        let tr = make_test_trajectories(sw, env_name)?;
        let mut arrays = trajectory_arrays(&tr);
        arrays.push(("env", Array::string(env_name)));
        arrays.push(("spec", Array::string(&spec)));
        let tmp = dir
            .join("test")
            .join(format!(".{env_name}.npz.{}.part", std::process::id()));
        write_npz(&tmp, &arrays)?;
        let linked = std::fs::hard_link(&tmp, &path);
        let _ = std::fs::remove_file(&tmp);
        match linked {
            Ok(()) => {}
            // Another shard came first: its file is checked below like any existing one.
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(Error::io(&path, e)),
        }
    }
    let f = Npz::read(&path)?;
    if f.has("spec") {
        let have = f.string("spec")?;
        if have != spec {
            return Err(Error::bad_file(
                &path,
                format!(
                    "made for another test specification ({have}; this sweep: {spec}); \
                     remove it and the folder's cells to remake them"
                ),
            ));
        }
    }
    TestTrajectories::read(&path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn farthest_points_spread_and_are_deterministic() {
        // A dense cluster near 0 and three far corners: the corners are picked first.
        let mut bd = vec![];
        for i in 0..20 {
            bd.extend([0.01 * i as f64, 0.0]);
        }
        bd.extend([1.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
        let b = [[0.0, 1.0], [0.0, 1.0]];
        let p = farthest_points(&bd, 2, &b, 4);
        assert_eq!(p, vec![0, 20, 21, 22]);
        assert_eq!(farthest_points(&bd, 2, &b, 100).len(), 23);
        assert_eq!(
            farthest_points(&[0.5, 0.5, 0.5, 0.5], 2, &b, 5),
            vec![0],
            "duplicates once"
        );
    }
}
