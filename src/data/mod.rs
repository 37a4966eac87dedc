//! Transitions and file I/O (npy/npz, checked on read).

pub mod npz;

use crate::policy::Trajectories;

/// Which episodes lose their last transition when trajectories become training data: an episode
/// that ended before the horizon may end on a step that shows the environment's termination rule
/// rather than its dynamics (the search applies that rule itself, `loop.model_termination`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum EndDrop {
    /// Keep every transition (the study's).
    #[default]
    Keep,
    /// Drop it where the move was refused outright (next observation = observation: the arm
    /// stayed where it was); a catch or an arm move refused at its second substep stays.
    Refused,
    /// Drop it for every episode that ended before the horizon (also the arm's half-done moves,
    /// which a model of the arm's second differences cannot fit, and catches).
    Early,
}

/// Every executed transition `(s_t, a_t, s_{t+1})` of a set of episodes, row-major f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Transitions {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `(N, obs_dim)`
    pub obs: Vec<f64>,
    /// `(N, act_dim)`
    pub act: Vec<f64>,
    /// `(N, obs_dim)`
    pub next_obs: Vec<f64>,
    /// `(N,)`: the episode each transition comes from.
    pub episode: Vec<u64>,
    /// Steps taken in each episode.
    pub lengths: Vec<u64>,
}

impl Transitions {
    /// No transitions, for the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            obs: vec![],
            act: vec![],
            next_obs: vec![],
            episode: vec![],
            lengths: vec![],
        }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// True when there are no transitions.
    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// Appends every transition of every trajectory in `tr`, including the one into the terminal
    /// state; episodes are numbered after those already held.
    pub fn extend_from(&mut self, tr: &Trajectories) {
        self.extend_with(tr, EndDrop::Keep);
    }

    /// For each transition, the row just before it in the same episode (whose `next_obs` is this
    /// row's `obs`), or `None` where an episode starts (or the rows are not consecutive steps).
    pub fn previous_rows(&self) -> Vec<Option<usize>> {
        let o = self.obs_dim;
        (0..self.len())
            .map(|r| {
                (r > 0
                    && self.episode[r - 1] == self.episode[r]
                    && self.next_obs[(r - 1) * o..r * o] == self.obs[r * o..(r + 1) * o])
                    .then(|| r - 1)
            })
            .collect()
    }

    /// [`Transitions::extend_from`], leaving out the last transition of some episodes that ended
    /// before the horizon (see [`EndDrop`]). An episode left empty is skipped.
    pub fn extend_with(&mut self, tr: &Trajectories, drop: EndDrop) {
        assert_eq!((tr.obs_dim, tr.act_dim), (self.obs_dim, self.act_dim));
        let (o, a) = (self.obs_dim, self.act_dim);
        for i in 0..tr.n {
            let ep = self.lengths.len() as u64;
            let mut len = tr.lengths[i];
            let s = tr.states_of(i);
            let ac = tr.actions_of(i);
            let early = len > 0 && len < tr.horizon;
            let dropped = match drop {
                EndDrop::Keep => false,
                EndDrop::Refused => early && s[(len - 1) * o..len * o] == s[len * o..(len + 1) * o],
                EndDrop::Early => early,
            };
            if dropped {
                len -= 1;
                if len == 0 {
                    continue;
                }
            }
            for t in 0..len {
                self.obs.extend_from_slice(&s[t * o..(t + 1) * o]);
                self.act.extend_from_slice(&ac[t * a..(t + 1) * a]);
                self.next_obs.extend_from_slice(&s[(t + 1) * o..(t + 2) * o]);
                self.episode.push(ep);
            }
            self.lengths.push(len as u64);
        }
    }
}

/// The arrays of a set of trajectories in the layout `mbns rollout` writes:
/// `states (N, H+1, obs)`, `actions (N, H, act)`, `lengths (N,)`, `params (N, P)`, `bd (N, bd)`.
pub fn trajectory_arrays(tr: &Trajectories) -> Vec<(&'static str, npz::Array)> {
    use npz::Array;
    vec![
        (
            "states",
            Array::f64(&[tr.n, tr.horizon + 1, tr.obs_dim], tr.states.clone()),
        ),
        (
            "actions",
            Array::f64(&[tr.n, tr.horizon, tr.act_dim], tr.actions.clone()),
        ),
        (
            "lengths",
            Array::i64(&[tr.n], tr.lengths.iter().map(|&l| l as i64).collect()),
        ),
        ("params", Array::f64(&[tr.n, tr.n_params], tr.params.clone())),
        ("bd", Array::f64(&[tr.n, tr.bd_dim], tr.bd.clone())),
    ]
}

/// The arrays of a set of transitions, as `mbns gather` writes them.
pub fn transition_arrays(d: &Transitions) -> Vec<(&'static str, npz::Array)> {
    use npz::Array;
    let n = d.len();
    vec![
        ("obs", Array::f64(&[n, d.obs_dim], d.obs.clone())),
        ("act", Array::f64(&[n, d.act_dim], d.act.clone())),
        ("next_obs", Array::f64(&[n, d.obs_dim], d.next_obs.clone())),
        (
            "episode",
            Array::i64(&[n], d.episode.iter().map(|&e| e as i64).collect()),
        ),
        (
            "lengths",
            Array::i64(&[d.lengths.len()], d.lengths.iter().map(|&e| e as i64).collect()),
        ),
    ]
}

/// Reads transitions (`obs`, `act`, `next_obs`, optionally `episode` and `lengths`) from an npz,
/// checking shapes and that every value is finite.
pub fn read_transitions(path: impl AsRef<std::path::Path>) -> crate::Result<Transitions> {
    let path = path.as_ref();
    let f = npz::Npz::read(path)?;
    let bad = |msg: String| crate::Error::bad_file(path, msg);
    let (so, obs) = f.floats_nd("obs", 2)?;
    let (sa, act) = f.floats_nd("act", 2)?;
    let (sn, next_obs) = f.floats_nd("next_obs", 2)?;
    let n = so[0];
    if so[1] == 0 || sa[1] == 0 {
        return Err(bad(format!("obs {so:?} and act {sa:?} need at least one column")));
    }
    if sa[0] != n || sn != so {
        return Err(bad(format!(
            "obs {so:?}, act {sa:?} and next_obs {sn:?} do not match"
        )));
    }
    for (name, v, w) in [
        ("obs", &obs, so[1]),
        ("act", &act, sa[1]),
        ("next_obs", &next_obs, sn[1]),
    ] {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!(
                "'{name}' row {} column {} is {} (must be finite)",
                i / w,
                i % w,
                v[i]
            )));
        }
    }
    let episode: Vec<u64> = if f.has("episode") {
        let (_, e) = f.ints("episode")?;
        if e.len() != n || e.iter().any(|&x| x < 0) {
            return Err(bad(
                "'episode' must hold one non-negative index per transition".into()
            ));
        }
        e.into_iter().map(|x| x as u64).collect()
    } else {
        vec![0; n]
    };
    let lengths: Vec<u64> = if f.has("lengths") {
        let (_, l) = f.ints("lengths")?;
        l.into_iter().map(|x| x.max(0) as u64).collect()
    } else {
        vec![n as u64]
    };
    Ok(Transitions {
        obs_dim: so[1],
        act_dim: sa[1],
        obs,
        act,
        next_obs,
        episode,
        lengths,
    })
}

/// Reads test trajectories: `params` plus either `states` (rollout layout, `(N, H+1, obs)`) or
/// `examples` (the reference study's layout, `(N, H, obs)`), both NaN after the end.
///
/// Returns `(params (N×P), states (N × T × obs) NaN-padded, T, obs_dim, lengths)` where
/// `lengths[i]` is the number of valid states of trajectory `i` minus one (steps).
pub struct TestTrajectories {
    pub n: usize,
    pub n_params: usize,
    /// Number of state slots per trajectory.
    pub slots: usize,
    pub obs_dim: usize,
    pub params: Vec<f64>,
    pub states: Vec<f64>,
    /// Steps in each trajectory (valid states minus one).
    pub steps: Vec<usize>,
}

impl TestTrajectories {
    /// States of trajectory `i`, `slots × obs_dim`.
    pub fn states_of(&self, i: usize) -> &[f64] {
        let s = self.slots * self.obs_dim;
        &self.states[i * s..(i + 1) * s]
    }
    /// Parameters of trajectory `i`.
    pub fn params_of(&self, i: usize) -> &[f64] {
        &self.params[i * self.n_params..(i + 1) * self.n_params]
    }

    /// Test trajectories from rollouts (their `states`, `params` and `lengths`).
    pub fn from_trajectories(tr: &Trajectories) -> Self {
        Self {
            n: tr.n,
            n_params: tr.n_params,
            slots: tr.horizon + 1,
            obs_dim: tr.obs_dim,
            params: tr.params.clone(),
            states: tr.states.clone(),
            steps: tr.lengths.clone(),
        }
    }

    /// Reads test trajectories from `path`.
    pub fn read(path: impl AsRef<std::path::Path>) -> crate::Result<Self> {
        let path = path.as_ref();
        let f = npz::Npz::read(path)?;
        let bad = |msg: String| crate::Error::bad_file(path, msg);
        let (sp, params) = f.floats_nd("params", 2)?;
        let name = if f.has("states") {
            "states"
        } else if f.has("examples") {
            "examples"
        } else {
            return Err(bad(
                "needs an array 'states' (rollout layout) or 'examples' (study layout)".into(),
            ));
        };
        let (ss, states) = f.floats_nd(name, 3)?;
        if ss[0] != sp[0] {
            return Err(bad(format!(
                "'params' has {} rows but '{name}' has {}",
                sp[0], ss[0]
            )));
        }
        if let Some(i) = params.iter().position(|x| !x.is_finite()) {
            return Err(bad(format!("'params' row {} is not finite", i / sp[1])));
        }
        let (n, slots, o) = (ss[0], ss[1], ss[2]);
        // As `mbns rollout` refuses an empty parameter file, no test set is a test set of none.
        if n == 0 || slots == 0 || o == 0 {
            return Err(bad(format!(
                "'{name}' has shape {ss:?}: no trajectories to evaluate on"
            )));
        }
        let mut steps = Vec::with_capacity(n);
        for i in 0..n {
            let s = &states[i * slots * o..(i + 1) * slots * o];
            let valid = s
                .chunks_exact(o)
                .take_while(|r| r.iter().all(|x| x.is_finite()))
                .count();
            if valid == 0 {
                return Err(bad(format!("trajectory {i} has no finite first state")));
            }
            steps.push(valid - 1);
        }
        Ok(Self {
            n,
            n_params: sp[1],
            slots,
            obs_dim: o,
            params,
            states,
            steps,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_ends_are_dropped_and_nothing_else() {
        let arm = crate::env::make("redundant_arm").unwrap();
        let init = crate::init::make("random-policies").unwrap();
        let tr = init.gather(arm.as_ref(), 40, 4).unwrap();
        let (h, o, a) = (tr.horizon, tr.obs_dim, tr.act_dim);
        let w = (h + 1) * o;
        let stayed = |i: usize| {
            let l = tr.lengths[i];
            l < h
                && tr.states[i * w + (l - 1) * o..i * w + l * o]
                    == tr.states[i * w + l * o..i * w + (l + 1) * o]
        };
        let refused = (0..tr.n).filter(|&i| stayed(i)).count();
        let moved_early = (0..tr.n).filter(|&i| tr.lengths[i] < h && !stayed(i)).count();
        assert!(
            refused > 0 && moved_early > 0,
            "{refused} refused, {moved_early} half-moved"
        );
        let mut all = Transitions::new(o, a);
        all.extend_from(&tr);
        let mut every = Transitions::new(o, a);
        every.extend_with(&tr, EndDrop::Early);
        assert_eq!(
            all.len() - every.len(),
            refused + moved_early,
            "one transition per early end"
        );
        for (i, &l) in every.lengths.iter().enumerate() {
            assert_eq!(l as usize, tr.lengths[i] - usize::from(tr.lengths[i] < h));
        }
        // Consecutive steps of one episode chain; each episode starts afresh.
        let prev = every.previous_rows();
        let mut at = 0;
        for &l in &every.lengths {
            assert_eq!(prev[at], None);
            for t in 1..l as usize {
                assert_eq!(prev[at + t], Some(at + t - 1));
            }
            at += l as usize;
        }
        let mut kept = Transitions::new(o, a);
        kept.extend_with(&tr, EndDrop::Refused);
        assert_eq!(all.len() - kept.len(), refused, "one transition per refused end");
        let mut at = 0;
        for (i, &l) in kept.lengths.iter().enumerate() {
            let l = l as usize;
            assert_eq!(l, tr.lengths[i] - usize::from(stayed(i)));
            assert_eq!(kept.obs[at * o..(at + l) * o], tr.states_of(i)[..l * o]);
            assert_eq!(
                kept.next_obs[at * o..(at + l) * o],
                tr.states_of(i)[o..(l + 1) * o]
            );
            at += l;
        }
    }
}
