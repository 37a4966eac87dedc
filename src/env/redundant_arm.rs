//! Planar redundant arm, with or without walls. (stub: being written)

use super::{Env, Episode};

/// The redundant arm environment.
pub struct RedundantArm {
    n: usize,
    walls: bool,
    bounds: [[f64; 2]; 2],
}

impl RedundantArm {
    pub fn new(n: usize, walls: bool) -> Self {
        RedundantArm {
            n,
            walls,
            bounds: [[0.0, 1.0]; 2],
        }
    }
}

struct Ep {
    n: usize,
    t: usize,
}

impl Episode for Ep {
    fn reset(&mut self, obs: &mut [f64]) {
        self.t = 0;
        obs.fill(0.5);
        let _ = self.n;
    }
    fn step(&mut self, _action: &[f64], obs: &mut [f64]) -> bool {
        self.t += 1;
        obs.fill(0.5);
        self.t >= 250
    }
}

impl Env for RedundantArm {
    fn name(&self) -> &str {
        if self.walls {
            "redundant_arm"
        } else {
            "redundant_arm_no_walls"
        }
    }
    fn obs_dim(&self) -> usize {
        self.n + 2
    }
    fn act_dim(&self) -> usize {
        self.n
    }
    fn horizon(&self) -> usize {
        250
    }
    fn bd_bounds(&self) -> &[[f64; 2]] {
        &self.bounds
    }
    fn descriptor(&self, final_obs: &[f64], bd: &mut [f64]) {
        bd.copy_from_slice(&final_obs[self.n..self.n + 2]);
    }
    fn episode(&self) -> Box<dyn Episode + '_> {
        Box::new(Ep { n: self.n, t: 0 })
    }
}
