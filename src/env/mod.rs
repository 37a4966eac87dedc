//! Environments: the "real systems" of the study.
//!
//! An [`Env`] is immutable and shared (`Send + Sync`); each rollout gets its own [`Episode`], which
//! holds the mutable physical state. Observations and actions are f64 slices written into buffers
//! owned by the caller, so stepping never allocates.
//!
//! Adding an environment: one file implementing [`Env`], one line in [`REGISTRY`].

pub mod ball_in_cup;
pub mod layout;
pub mod redundant_arm;

pub use layout::Layout;

use crate::{Error, Result};

/// A real environment: dimensions, horizon, behaviour descriptor, and a factory for episodes.
pub trait Env: Send + Sync {
    /// The registry name, e.g. `redundant_arm`.
    fn name(&self) -> &str;
    /// Length of an observation.
    fn obs_dim(&self) -> usize;
    /// Length of an action. Actions are in `[-1, 1]^act_dim` (clipped on entry).
    fn act_dim(&self) -> usize;
    /// Maximum number of steps of an episode.
    fn horizon(&self) -> usize;
    /// Bounds `[lo, hi]` of each behaviour-descriptor dimension.
    fn bd_bounds(&self) -> &[[f64; 2]];
    /// Length of the behaviour descriptor.
    fn bd_dim(&self) -> usize {
        self.bd_bounds().len()
    }
    /// Behaviour descriptor of a trajectory, from its final observation.
    ///
    /// Also applied to predicted final states when the search runs on a learned model.
    fn descriptor(&self, final_obs: &[f64], bd: &mut [f64]);
    /// Revision of the environment's behaviour: bumped whenever the same actions give other
    /// observations (a fixed bug, a changed convention), so that data, models and checkpoints made
    /// on an older revision can be told apart and refused. Default 1.
    fn revision(&self) -> u32 {
        1
    }
    /// A fresh episode; call [`Episode::reset`] before stepping it.
    fn episode(&self) -> Box<dyn Episode + '_>;
    /// Whether the move from observation `prev` to `next` would end an episode of the real system,
    /// as far as observations can tell. Lets a rollout on a learned model stop where the real
    /// system would. Default: never.
    fn predicted_end(&self, prev: &[f64], next: &[f64]) -> Option<End> {
        let _ = (prev, next);
        None
    }
    /// Makes a model-predicted observation consistent with what the system's observation is known
    /// to satisfy, in place: a learned model predicts every entry independently, even those that
    /// are functions of the others (the arm's end effector is the forward kinematics of its joint
    /// angles). Applied after every model step when asked for. Default: nothing.
    fn project_predicted(&self, obs: &mut [f64]) {
        let _ = obs;
    }
    /// The fixed geometry around the descriptor space, for plots. Default: the layout known for
    /// this registry name, if any.
    fn layout(&self) -> Option<Layout> {
        layout::by_name(self.name())
    }
    /// The body's points in observation `obs`, for drawing it (the arm's joint points, base
    /// first). Default: none.
    fn body_points(&self, obs: &[f64]) -> Vec<[f64; 2]> {
        let _ = obs;
        Vec::new()
    }
}

/// How an episode ends on a step (see [`Env::predicted_end`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The new state is reached and recorded, then the episode ends (a catch).
    Reached,
    /// The move is refused: the state stays the previous one, recorded again (an illegal move).
    Refused,
}

/// The mutable state of one run of an environment.
pub trait Episode: Send {
    /// Reset to the initial state and write the initial observation.
    fn reset(&mut self, obs: &mut [f64]);
    /// Apply `action` for one environment step, write the next observation, return `true` when
    /// the episode is over (termination or horizon). The observation written on the final step is
    /// the last state reached and is part of the trajectory.
    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> bool;
}

/// A registry entry: name, one-line description, constructor.
pub struct EnvEntry {
    pub name: &'static str,
    pub about: &'static str,
    pub make: fn() -> Box<dyn Env>,
}

/// Every environment mbns knows, by name.
pub const REGISTRY: &[EnvEntry] = &[
    EnvEntry {
        name: "ball_in_cup",
        about: "3D ball in cup (native port of the study's MuJoCo model)",
        make: || Box::new(ball_in_cup::BallInCup::new()),
    },
    EnvEntry {
        name: "redundant_arm",
        about: "planar 20-joint arm in a walled arena (cross of walls)",
        make: || Box::new(redundant_arm::RedundantArm::new(20, true)),
    },
    EnvEntry {
        name: "redundant_arm_no_walls",
        about: "planar 20-joint arm, no walls",
        make: || Box::new(redundant_arm::RedundantArm::new(20, false)),
    },
];

/// The names of every registered environment, comma separated.
pub fn known_names() -> String {
    REGISTRY.iter().map(|e| e.name).collect::<Vec<_>>().join(", ")
}

/// Builds the environment registered as `name`.
///
/// `redundant_arm:N` and `redundant_arm_no_walls:N` build an arm of `N` joints.
pub fn make(name: &str) -> Result<Box<dyn Env>> {
    if let Some((base, n)) = name.split_once(':') {
        let walls = match base {
            "redundant_arm" => true,
            "redundant_arm_no_walls" => false,
            _ => return Err(unknown(name)),
        };
        let joints: usize = n
            .parse()
            .ok()
            .filter(|&j| (2..=1000).contains(&j))
            .ok_or_else(|| {
                Error::invalid(
                    format!("environment '{name}'"),
                    "the number of joints must be an integer in 2..=1000",
                )
            })?;
        return Ok(Box::new(redundant_arm::RedundantArm::new(joints, walls)));
    }
    REGISTRY
        .iter()
        .find(|e| e.name == name)
        .map(|e| (e.make)())
        .ok_or_else(|| unknown(name))
}

fn unknown(name: &str) -> Error {
    Error::UnknownEnv {
        name: name.to_string(),
        known: known_names(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Conformance checks every registered environment must pass.
    #[test]
    fn conformance() {
        for entry in REGISTRY {
            let env = (entry.make)();
            assert_eq!(env.name(), entry.name);
            assert!(env.obs_dim() > 0 && env.act_dim() > 0 && env.horizon() > 0);
            assert!(env.revision() >= 1);
            for b in env.bd_bounds() {
                assert!(b[0] < b[1]);
            }
            let mut obs = vec![f64::NAN; env.obs_dim()];
            let mut obs2 = vec![f64::NAN; env.obs_dim()];
            let mut ep = env.episode();
            ep.reset(&mut obs);
            let mut ep2 = env.episode();
            ep2.reset(&mut obs2);
            assert_eq!(obs, obs2, "{}: reset is deterministic", entry.name);
            let act = vec![0.3; env.act_dim()];
            let mut steps = 0;
            loop {
                steps += 1;
                let d1 = ep.step(&act, &mut obs);
                let d2 = ep2.step(&act, &mut obs2);
                assert_eq!(d1, d2);
                assert_eq!(obs, obs2, "{}: stepping is deterministic", entry.name);
                assert!(
                    obs.iter().all(|x| x.is_finite()),
                    "{}: finite observations",
                    entry.name
                );
                if d1 {
                    break;
                }
                assert!(steps < env.horizon(), "{}: done at the horizon", entry.name);
            }
            assert!(steps <= env.horizon());
            let mut bd = vec![0.0; env.bd_dim()];
            env.descriptor(&obs, &mut bd);
            assert!(bd.iter().all(|x| x.is_finite()));
        }
    }

    #[test]
    fn unknown_env_is_an_error() {
        let err = make("nope").err().unwrap().to_string();
        assert!(err.contains("nope") && err.contains("ball_in_cup"), "{err}");
        assert!(make("redundant_arm:x").is_err());
        assert_eq!(make("redundant_arm:7").unwrap().act_dim(), 7);
    }

    fn _assert_send_sync(e: &dyn Env) -> &(dyn Send + Sync) {
        e
    }
}
