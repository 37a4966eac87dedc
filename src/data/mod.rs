//! Transitions and file I/O (npy/npz through npyz).

pub mod npz;

use crate::policy::Trajectories;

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
        assert_eq!((tr.obs_dim, tr.act_dim), (self.obs_dim, self.act_dim));
        let (o, a) = (self.obs_dim, self.act_dim);
        for i in 0..tr.n {
            let ep = self.lengths.len() as u64;
            let len = tr.lengths[i];
            let s = tr.states_of(i);
            let ac = tr.actions_of(i);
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
