//! 3D ball in cup: a native port of what MuJoCo computes for the study's model.
//!
//! The model (`tools/ball_in_cup_3d.xml`): a cup on three slide joints, pulled by three motors
//! against springs, and a ball on three slide joints tied to the cup by a string (a spatial tendon
//! with an upper length limit). The ball collides with the 20 capsules of the cup.
//!
//! One physics step reproduces MuJoCo's `mj_step` for this model (formula sheet:
//! `shared/specs/mujoco-ball-in-cup.md`): kinematics, passive and actuator forces, the tendon-limit
//! row, sphere–capsule contacts with pyramidal friction cones (condim 3), impedance and
//! regularisation, MuJoCo's primal Newton solver (warmstart, convergence certificate, exact line
//! search with all its phases, stopping rules), and Euler integration implicit in joint damping.
//! The arithmetic follows MuJoCo's order of operations wherever that is cheap, so trajectories
//! match MuJoCo to round-off until contacts amplify the differences.
//!
//! The structure of the model is exploited: the mass matrix is diagonal, every constraint
//! Jacobian row is `[w, -w]` for a 3-vector `w` (cup minus ball), so the 6×6 Newton Hessian
//! reduces to a 3×3 solve (rank one for the taut string alone, the common case), and nothing is
//! allocated per step.
//!
//! The observation is the study's (environments.md): its positions are read from MuJoCo's
//! `site_xpos` right after `mj_step`, which holds the kinematics computed at the start of that
//! step, so after an environment step (two `mj_step`s) the observed positions are those after the
//! first substep and the velocities those after the second. The reset observation is current.
//! The port keeps the qpos from before the last substep (a copy, no extra kinematics pass).
//! Termination and the descriptor read this observation. [`REVISION`] 2 marks this convention
//! (revision 1 observed the current positions).
//!
//! Validation: `tests/ball_in_cup_mujoco.rs` replays trajectories recorded with MuJoCo 4.0.1 by
//! `tools/record_bic_fixtures.py`, read the study's way (random controllers closed loop, random
//! actions, and runs with up to 6 simultaneous contacts): observations agree to ~1e-14 before
//! the first contact and to 1e-9 over whole trajectories, contact counts and Newton iteration
//! counts agree in every step.
//!
//! Files: this one holds the model constants and the environment; `physics.rs` the state and one
//! `mj_step` (kinematics, collisions, rows, Euler); `solver.rs` MuJoCo's primal Newton solver.

mod physics;
mod solver;
#[cfg(test)]
mod tests;

pub use physics::{Physics, contact_frame, impedance};

use super::{Env, Episode};

// ---------------------------------------------------------------------------------------------
// Model constants (as MuJoCo compiles `ball_in_cup_3d.xml`)

/// Revision of the environment's behaviour ([`Env::revision`]): 2 since the observation reads
/// the positions before the last substep, as the study did.
pub const REVISION: u32 = 2;
/// Physics time step (s).
pub const TIMESTEP: f64 = 0.002;
/// Physics steps per environment step.
pub const FRAME_SKIP: usize = 2;
/// Environment steps of an episode.
pub const HORIZON: usize = 300;
/// Half size of the catch box around the target (`0.05 - 0.008`, the study's quirk: it subtracted
/// a capsule's radius where the ball's was meant).
pub const CATCH_HALF_SIZE: f64 = 0.042;

const GRAVITY: f64 = 9.81;
/// Cup mass, set explicitly (the study's MuJoCo computed 0.25 from the capsules).
const CUP_MASS: f64 = 0.25;
/// Ball mass: density 1000 times the volume of a sphere of radius 0.025.
const BALL_MASS: f64 = 0.065_449_846_949_787_37;
const INV_CUP_MASS: f64 = 1.0 / CUP_MASS;
const INV_BALL_MASS: f64 = 1.0 / BALL_MASS;
/// Diagonal of the mass matrix, in dof order.
const MASS: [f64; 6] = [CUP_MASS, CUP_MASS, CUP_MASS, BALL_MASS, BALL_MASS, BALL_MASS];
/// `1 / M_ii`: MuJoCo solves with `M` by multiplying with the inverted diagonal.
const INV_MASS: [f64; 6] = [
    INV_CUP_MASS,
    INV_CUP_MASS,
    INV_CUP_MASS,
    INV_BALL_MASS,
    INV_BALL_MASS,
    INV_BALL_MASS,
];
const CUP_STIFFNESS: f64 = 20.0;
const CUP_DAMPING: f64 = 3.0;
const GEAR: f64 = 5.0;
/// `-qfrc_bias` on the z dofs (gravity).
const CUP_WEIGHT: f64 = CUP_MASS * GRAVITY;
const BALL_WEIGHT: f64 = BALL_MASS * GRAVITY;
/// Inverted diagonal of `M + h*diag(damping)`, used by the implicit-damping Euler update.
const INV_QH: [f64; 6] = [
    1.0 / (CUP_MASS + TIMESTEP * CUP_DAMPING),
    1.0 / (CUP_MASS + TIMESTEP * CUP_DAMPING),
    1.0 / (CUP_MASS + TIMESTEP * CUP_DAMPING),
    INV_BALL_MASS,
    INV_BALL_MASS,
    INV_BALL_MASS,
];

/// Rest height of the cup body and of the ball.
const CUP_Z0: f64 = 0.6;
const BALL_Z0: f64 = 0.2;
/// Offsets in the cup frame of the string's cup site and of the target site.
const CUP_SITE_Z: f64 = -0.108;
const TARGET_Z: f64 = -0.05;
const STRING_LENGTH: f64 = 0.3;
const BALL_RADIUS: f64 = 0.025;
const CAPSULE_RADIUS: f64 = 0.008;

/// `body_invweight0` (translation) of the cup and the ball, and `tendon_invweight0`, as compiled.
const CUP_INVWEIGHT: f64 = 4.0;
const BALL_INVWEIGHT: f64 = 15.278_874_536_821_95;
const TENDON_INVWEIGHT: f64 = 19.278_874_536_821_952;
/// `diagApprox` of a pyramid edge: `tran + mu^2 tran`, with `tran` summed ball (geom1) first.
const PYRAMID_DIAG: f64 = {
    let tran = (0.0 + BALL_INVWEIGHT) + CUP_INVWEIGHT;
    tran + 1.0 * 1.0 * tran
};

/// Solver options (MuJoCo defaults).
const TOLERANCE: f64 = 1e-8;
const LS_TOLERANCE: f64 = 0.01;
const MAX_ITERATIONS: usize = 100;
const LS_ITERATIONS: usize = 50;
const MINVAL: f64 = 1e-15;
/// Island scale `1 / trace(M)`, summed in dof order as MuJoCo does.
const SCALE: f64 = 1.0 / (((((CUP_MASS + CUP_MASS) + CUP_MASS) + BALL_MASS) + BALL_MASS) + BALL_MASS);

/// solref (0.02, 1) and solimp (0.9, 0.95, 0.001, 0.5, 2), shared by contacts and the limit.
const TIMECONST: f64 = 0.02;
const DAMPRATIO: f64 = 1.0;
const IMP_MIN: f64 = 0.9;
const IMP_MAX: f64 = 0.95;
const IMP_WIDTH: f64 = 0.001;
/// Reference stiffness and damping: "standard" solref, both use `dmax`, not `d(r)`.
const REF_K: f64 = 1.0 / (IMP_MAX * IMP_MAX * TIMECONST * TIMECONST * DAMPRATIO * DAMPRATIO);
const REF_B: f64 = 2.0 / (IMP_MAX * TIMECONST);

/// Most contacts that can exist at once (one per capsule), rows per pyramidal condim-3 contact,
/// and the most constraint rows (contacts plus the string limit).
const MAX_CONTACTS: usize = 20;
const MAX_ROWS: usize = 4 * MAX_CONTACTS + 1;

/// A capsule of the cup, in the cup body frame: centre, unit axis, half length.
struct Capsule {
    c: [f64; 3],
    e: [f64; 3],
    half: f64,
}

/// The 20 capsules, as MuJoCo compiles their `fromto` (centre = `geom_pos`, axis = third column
/// of `geom_xmat`, half length = `geom_size[1]`). Taken from the compiled model rather than
/// recomputed so that the collision test sees MuJoCo's bits; `capsules_match_fromto` checks them
/// against the end points.
#[rustfmt::skip]
const CAPSULES: [Capsule; 20] = [
    Capsule { c: [-0.05, 0.0, -0.0375], e: [0.0, 0.0, 1.0], half: 0.0375 },
    Capsule { c: [-0.037500000000000006, 0.0, -0.0875], e: [-0.7071067811865475, -0.0, 0.7071067811865475], half: 0.01767766952966369 },
    Capsule { c: [0.0, 0.0, -0.1], e: [-1.0, -0.0, 2.220446049250313e-16], half: 0.025 },
    Capsule { c: [0.037500000000000006, 0.0, -0.0875], e: [-0.7071067811865474, -0.0, -0.7071067811865478], half: 0.01767766952966369 },
    Capsule { c: [0.05, 0.0, -0.0375], e: [0.0, -1.2246467991473532e-16, -1.0], half: 0.0375 },
    Capsule { c: [0.0, -0.05, -0.0375], e: [0.0, 0.0, 1.0], half: 0.0375 },
    Capsule { c: [0.0, -0.037500000000000006, -0.0875], e: [0.0, -0.7071067811865475, 0.7071067811865475], half: 0.01767766952966369 },
    Capsule { c: [0.0, 0.0, -0.1], e: [0.0, -1.0, 2.220446049250313e-16], half: 0.025 },
    Capsule { c: [0.0, 0.037500000000000006, -0.0875], e: [0.0, -0.7071067811865474, -0.7071067811865478], half: 0.01767766952966369 },
    Capsule { c: [0.0, 0.05, -0.0375], e: [0.0, -1.2246467991473532e-16, -1.0], half: 0.0375 },
    Capsule { c: [0.0, 0.0, -0.1], e: [0.7071067811865475, 0.7071067811865475, 3.3306690738754696e-16], half: 0.025031580054003785 },
    Capsule { c: [0.02655, 0.02655, -0.0875], e: [0.5003155015390133, 0.5003155015390133, 0.7066603129082113], half: 0.01768883828859318 },
    Capsule { c: [0.0354, 0.0354, -0.0375], e: [0.0, 0.0, 1.0], half: 0.0375 },
    Capsule { c: [-0.02655, -0.02655, -0.0875], e: [-0.5003155015390133, -0.5003155015390133, 0.7066603129082113], half: 0.01768883828859318 },
    Capsule { c: [-0.0354, -0.0354, -0.0375], e: [0.0, 0.0, 1.0], half: 0.0375 },
    Capsule { c: [0.0, 0.0, -0.1], e: [-0.7071067811865475, 0.7071067811865475, 3.3306690738754696e-16], half: 0.025031580054003785 },
    Capsule { c: [-0.02655, 0.02655, -0.0875], e: [-0.5003155015390133, 0.5003155015390133, 0.7066603129082113], half: 0.01768883828859318 },
    Capsule { c: [-0.0354, 0.0354, -0.0375], e: [0.0, 0.0, 1.0], half: 0.0375 },
    Capsule { c: [0.02655, -0.02655, -0.0875], e: [0.5003155015390133, -0.5003155015390133, 0.7066603129082113], half: 0.01768883828859318 },
    Capsule { c: [0.0354, -0.0354, -0.0375], e: [0.0, 0.0, 1.0], half: 0.0375 },
];

/// Broadphase: every capsule lies within 0.0708 of the cup-frame point `(0, 0, -0.05)`, so a ball
/// centre farther than `0.0708 + 0.008 + 0.025` (rounded up with a wide margin) touches none.
const CUP_BOUND_CENTRE_Z: f64 = -0.05;
const CUP_BOUND_RADIUS: f64 = 0.106;

// ---------------------------------------------------------------------------------------------
// The environment

/// The ball-in-cup environment (`ball_in_cup`): obs 6, act 3, horizon 300, descriptor = the final
/// relative ball position, bounds `[-0.4, 0.4]^3`.
pub struct BallInCup;

impl BallInCup {
    /// The environment (stateless; episodes hold the physics).
    pub fn new() -> Self {
        BallInCup
    }
}

impl Default for BallInCup {
    fn default() -> Self {
        Self::new()
    }
}

/// One episode: the physics plus the step counter.
pub struct BallInCupEpisode {
    physics: Physics,
    t: usize,
}

impl BallInCupEpisode {
    /// A fresh episode at the reset state.
    pub fn new() -> Self {
        BallInCupEpisode {
            physics: Physics::new(),
            t: 0,
        }
    }

    /// The physics, for inspection.
    pub fn physics(&self) -> &Physics {
        &self.physics
    }
}

impl Default for BallInCupEpisode {
    fn default() -> Self {
        Self::new()
    }
}

/// True when every axis of the relative ball position is inside the catch box.
pub fn caught(obs: &[f64]) -> bool {
    obs[..3].iter().all(|x| x.abs() < CATCH_HALF_SIZE)
}

impl Episode for BallInCupEpisode {
    fn reset(&mut self, obs: &mut [f64]) {
        self.physics.reset();
        self.t = 0;
        self.physics.observe(obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> bool {
        let u = [
            action[0].clamp(-1.0, 1.0),
            action[1].clamp(-1.0, 1.0),
            action[2].clamp(-1.0, 1.0),
        ];
        for _ in 0..FRAME_SKIP {
            self.physics.step(&u);
        }
        self.t += 1;
        self.physics.observe(obs);
        caught(obs) || self.t >= HORIZON
    }
}

impl Env for BallInCup {
    /// The catch test on the predicted observation (exact: it only reads the observation).
    fn predicted_end(&self, _prev: &[f64], next: &[f64]) -> Option<super::End> {
        caught(next).then_some(super::End::Reached)
    }
    fn name(&self) -> &str {
        "ball_in_cup"
    }
    fn revision(&self) -> u32 {
        REVISION
    }
    fn obs_dim(&self) -> usize {
        6
    }
    fn act_dim(&self) -> usize {
        3
    }
    fn horizon(&self) -> usize {
        HORIZON
    }
    fn bd_bounds(&self) -> &[[f64; 2]] {
        &[[-0.4, 0.4]; 3]
    }
    fn descriptor(&self, final_obs: &[f64], bd: &mut [f64]) {
        bd.copy_from_slice(&final_obs[..3]);
    }
    fn episode(&self) -> Box<dyn Episode + '_> {
        Box::new(BallInCupEpisode::new())
    }
}
