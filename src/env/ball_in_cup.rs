//! 3D ball in cup: a native port of what MuJoCo computes for the study's model.
//! (stub: being written)

use super::{Env, Episode};

/// The ball-in-cup environment.
pub struct BallInCup;

impl BallInCup {
    pub fn new() -> Self {
        BallInCup
    }
}

impl Default for BallInCup {
    fn default() -> Self {
        Self::new()
    }
}

struct Ep {
    t: usize,
}

impl Episode for Ep {
    fn reset(&mut self, obs: &mut [f64]) {
        self.t = 0;
        obs.copy_from_slice(&[0.0, 0.0, 0.35, 0.0, 0.0, 0.0]);
    }
    fn step(&mut self, _action: &[f64], obs: &mut [f64]) -> bool {
        self.t += 1;
        obs.copy_from_slice(&[0.0, 0.0, 0.35, 0.0, 0.0, 0.0]);
        self.t >= 300
    }
}

impl Env for BallInCup {
    fn name(&self) -> &str {
        "ball_in_cup"
    }
    fn obs_dim(&self) -> usize {
        6
    }
    fn act_dim(&self) -> usize {
        3
    }
    fn horizon(&self) -> usize {
        300
    }
    fn bd_bounds(&self) -> &[[f64; 2]] {
        &[[-0.4, 0.4]; 3]
    }
    fn descriptor(&self, final_obs: &[f64], bd: &mut [f64]) {
        bd.copy_from_slice(&final_obs[..3]);
    }
    fn episode(&self) -> Box<dyn Episode + '_> {
        Box::new(Ep { t: 0 })
    }
}
