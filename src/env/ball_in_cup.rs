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
//! Validation: `tests/ball_in_cup_mujoco.rs` replays trajectories recorded with MuJoCo 4.0.1 by
//! `tools/record_bic_fixtures.py` (random controllers closed loop, random actions, and runs with
//! up to 6 simultaneous contacts): observations and states agree to ~1e-14, contact counts and
//! Newton iteration counts agree in every step.

use super::{Env, Episode};

// ---------------------------------------------------------------------------------------------
// Model constants (as MuJoCo compiles `ball_in_cup_3d.xml`)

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
// Small vector helpers, in MuJoCo's order of additions.

#[inline(always)]
fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `mju_dot` for n = 6: four interleaved partial sums, then the remaining two.
#[inline(always)]
fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let r = (a[0] * b[0] + a[2] * b[2]) + (a[1] * b[1] + a[3] * b[3]);
    r + (a[4] * b[4] + a[5] * b[5])
}

/// A Jacobian row `[w, -w]` times a 6-vector, in `mju_dot` order.
#[inline(always)]
fn jdot(w: &[f64; 3], x: &[f64; 6]) -> f64 {
    let r = (w[0] * x[0] + w[2] * x[2]) + (w[1] * x[1] - w[0] * x[3]);
    r + (-(w[1] * x[4]) - w[2] * x[5])
}

/// `mju_normalize3`: returns the norm; multiplies by its inverse.
#[inline(always)]
fn normalize3(v: &mut [f64; 3]) -> f64 {
    let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if norm < MINVAL {
        *v = [1.0, 0.0, 0.0];
    } else {
        let inv = 1.0 / norm;
        v[0] *= inv;
        v[1] *= inv;
        v[2] *= inv;
    }
    norm
}

/// Constraint impedance `d(r)` for solimp (0.9, 0.95, 0.001, 0.5, 2) and zero margin.
pub fn impedance(pos: f64) -> f64 {
    let x = (pos / IMP_WIDTH).abs();
    if x >= 1.0 {
        return IMP_MAX;
    }
    if x <= 0.0 {
        return IMP_MIN;
    }
    // p = 2, mid = 0.5: a = b = 1/mid^(p-1) = 2.
    let y = if x <= 0.5 {
        2.0 * (x * x)
    } else {
        1.0 - 2.0 * ((1.0 - x) * (1.0 - x))
    };
    IMP_MIN + y * (IMP_MAX - IMP_MIN)
}

/// `mju_makeFrame` with an undefined tangent: the contact frame rows `(n, t1, t2)` from a normal.
///
/// `t1` starts from `(0, 1, 0)` unless `|n_y| >= 0.5`, then from `(0, 0, 1)`; this choice fixes
/// the orientation of the friction pyramid and so the dynamics.
pub fn contact_frame(normal: [f64; 3]) -> [[f64; 3]; 3] {
    let mut n = normal;
    normalize3(&mut n);
    let mut t = if n[1] < 0.5 && n[1] > -0.5 {
        [0.0, 1.0, 0.0]
    } else {
        [0.0, 0.0, 1.0]
    };
    let s = dot3(&n, &t);
    for k in 0..3 {
        t[k] -= n[k] * s;
    }
    normalize3(&mut t);
    let t2 = [
        n[1] * t[2] - n[2] * t[1],
        n[2] * t[0] - n[0] * t[2],
        n[0] * t[1] - n[1] * t[0],
    ];
    [n, t, t2]
}

// ---------------------------------------------------------------------------------------------
// Constraint rows and MuJoCo's primal Newton solver

/// The constraint rows of one step and the solver's per-row scratch. Row `i` has Jacobian
/// `[w_i, -w_i]`, inverse regulariser `D_i` and reference acceleration `aref_i`.
///
/// `CAP` is the capacity. `Rows<1>` always holds exactly one row: the string limit alone, the
/// common case, for which the solver is compiled with every loop unrolled.
struct Rows<const CAP: usize> {
    n: usize,
    w: [[f64; 3]; CAP],
    d: [f64; CAP],
    aref: [f64; CAP],
    jar: [f64; CAP],
    jv: [f64; CAP],
    quad: [[f64; 3]; CAP],
    active: [bool; CAP],
}

impl<const CAP: usize> Rows<CAP> {
    fn new() -> Self {
        Rows {
            n: 0,
            w: [[0.0; 3]; CAP],
            d: [0.0; CAP],
            aref: [0.0; CAP],
            jar: [0.0; CAP],
            jv: [0.0; CAP],
            quad: [[0.0; 3]; CAP],
            active: [false; CAP],
        }
    }

    /// Number of rows, a compile-time 1 for `Rows<1>`.
    #[inline(always)]
    fn len(&self) -> usize {
        if CAP == 1 { 1 } else { self.n }
    }

    /// Appends a one-sided row with Jacobian `[w, -w]` at distance `pos` (negative: violated).
    /// `r` is the row's regulariser `R`, `imp` its impedance.
    #[inline(always)]
    fn push(&mut self, w: [f64; 3], pos: f64, imp: f64, r: f64, v: &[f64; 6]) {
        let i = self.n;
        self.w[i] = w;
        self.d[i] = 1.0 / r;
        let vel = jdot(&w, v);
        self.aref[i] = -REF_B * vel - REF_K * imp * pos;
        self.n = i + 1;
    }

    /// Constraint cost `sum 1/2 D jar^2` over rows with `jar < 0`, at `jar = J a - aref`.
    /// `jar` is kept in `self.jar`, or in `self.jv` (free until the line search) when `into_jv`:
    /// the solver starts from one of the two warmstart candidates.
    #[inline(always)]
    fn constraint_cost(&mut self, a: &[f64; 6], into_jv: bool) -> f64 {
        let mut s = 0.0;
        let n = self.len();
        let out = if into_jv { &mut self.jv } else { &mut self.jar };
        for (((o, w), aref), d) in out[..n].iter_mut().zip(&self.w).zip(&self.aref).zip(&self.d) {
            let jar = jdot(w, a) - aref;
            *o = jar;
            if jar < 0.0 {
                s += 0.5 * d * jar * jar;
            }
        }
        s
    }

    /// Row states and forces at the current `jar`: returns the cup part `J^T f` (the ball part is
    /// its negative) and whether any row changed state.
    #[inline(always)]
    fn update_constraint(&mut self) -> ([f64; 3], bool) {
        let mut fc = [0.0; 3];
        let mut changed = false;
        for i in 0..self.len() {
            let jar = self.jar[i];
            let active = jar < 0.0;
            changed |= active != self.active[i];
            self.active[i] = active;
            if active {
                let f = -self.d[i] * jar;
                let w = &self.w[i];
                fc[0] += w[0] * f;
                fc[1] += w[1] * f;
                fc[2] += w[2] * f;
            }
        }
        (fc, changed)
    }

    /// Line-search cost and derivatives at step `alpha` (MuJoCo's `PrimalEval`), relative to 0.
    #[inline(always)]
    fn eval(&self, qg: &[f64; 2], alpha: f64, lsiter: &mut usize) -> Pnt {
        let mut cost = 0.0;
        let mut t = [0.0, qg[0], qg[1]];
        for i in 0..self.len() {
            let start = self.jar[i];
            let x = start + alpha * self.jv[i];
            let q = &self.quad[i];
            let cost0 = if start < 0.0 { q[0] } else { 0.0 };
            if x < 0.0 {
                t[0] += q[0] - cost0;
                t[1] += q[1];
                t[2] += q[2];
            } else {
                cost -= cost0;
            }
        }
        cost += alpha * alpha * t[2] + alpha * t[1] + t[0];
        let d0 = 2.0 * alpha * t[2] + t[1];
        let mut d1 = 2.0 * t[2];
        if d1 <= 0.0 {
            d1 = MINVAL;
        }
        *lsiter += 1;
        Pnt { alpha, cost, d0, d1 }
    }
}

/// A line-search point: step, cost relative to the start, first and second derivative.
#[derive(Clone, Copy)]
struct Pnt {
    alpha: f64,
    cost: f64,
    d0: f64,
    d1: f64,
}

impl Pnt {
    #[inline(always)]
    fn newton(&self) -> f64 {
        self.alpha - self.d0 / self.d1
    }
}

/// MuJoCo's `updateBracket`: moves bracket end `p` towards the candidates that keep the sign of
/// its slope with a smaller magnitude, and evaluates its next Newton point if it moved.
fn update_bracket<const CAP: usize>(
    rows: &Rows<CAP>,
    qg: &[f64; 2],
    lsiter: &mut usize,
    p: &mut Pnt,
    cand: &[Pnt; 3],
    pnext: &mut Pnt,
) -> bool {
    let mut flag = false;
    for c in cand {
        if (p.d0 < 0.0 && c.d0 < 0.0 && p.d0 < c.d0) || (p.d0 > 0.0 && c.d0 > 0.0 && p.d0 > c.d0) {
            *p = *c;
            flag = true;
        }
    }
    if flag {
        *pnext = rows.eval(qg, p.newton(), lsiter);
    }
    flag
}

/// Factor of the reduced Newton Hessian. With `H = diag(M) + [[S, -S], [-S, S]]` and
/// `S = sum D_i w_i w_i^T` over active rows, `H x = g` reduces to
/// `(I + c S) y = g_c/mc - g_b/mb` with `c = 1/mc + 1/mb` for `y = x_c - x_b`, a well-conditioned
/// SPD 3×3 system, then `x_c = (g_c - S y)/mc`, `x_b = (g_b + S y)/mb`.
enum Hessian {
    /// No active row: `H = M`.
    Mass,
    /// One active row (the common case: the taut string): Sherman–Morrison,
    /// `y = r - k (w.r) w` with `k = c D / (1 + c D |w|^2)`.
    Rank1 { w: [f64; 3], d: f64, k: f64 },
    /// Several: `S` (upper triangle s00, s01, s02, s11, s12, s22) and the LDL^T of `I + c S`
    /// (l10, l20, l21 and the inverted pivots).
    Full {
        s: [f64; 6],
        l: [f64; 3],
        dinv: [f64; 3],
    },
}

const HESS_C: f64 = INV_CUP_MASS + INV_BALL_MASS;

impl Hessian {
    fn new<const CAP: usize>(rows: &Rows<CAP>) -> Self {
        let mut count = 0;
        let mut last = 0;
        for i in 0..rows.len() {
            if rows.active[i] {
                count += 1;
                last = i;
            }
        }
        match count {
            0 => Hessian::Mass,
            1 => {
                let (w, d) = (rows.w[last], rows.d[last]);
                let cd = HESS_C * d;
                Hessian::Rank1 {
                    w,
                    d,
                    k: cd / (1.0 + cd * dot3(&w, &w)),
                }
            }
            _ => Self::full(rows),
        }
    }

    fn full<const CAP: usize>(rows: &Rows<CAP>) -> Self {
        let mut s = [0.0; 6];
        for i in 0..rows.len() {
            if rows.active[i] {
                let w = &rows.w[i];
                let d = rows.d[i];
                let dw = [d * w[0], d * w[1], d * w[2]];
                s[0] += dw[0] * w[0];
                s[1] += dw[0] * w[1];
                s[2] += dw[0] * w[2];
                s[3] += dw[1] * w[1];
                s[4] += dw[1] * w[2];
                s[5] += dw[2] * w[2];
            }
        }
        let a00 = 1.0 + HESS_C * s[0];
        let a01 = HESS_C * s[1];
        let a02 = HESS_C * s[2];
        let a11 = 1.0 + HESS_C * s[3];
        let a12 = HESS_C * s[4];
        let a22 = 1.0 + HESS_C * s[5];
        let d0 = a00;
        let l10 = a01 / d0;
        let l20 = a02 / d0;
        let d1 = a11 - l10 * a01;
        let l21 = (a12 - l20 * a01) / d1;
        let d2 = a22 - l20 * a02 - l21 * (a12 - l20 * a01);
        Hessian::Full {
            s,
            l: [l10, l20, l21],
            dinv: [1.0 / d0, 1.0 / d1, 1.0 / d2],
        }
    }

    /// `H^-1 g`.
    #[inline(always)]
    fn solve(&self, g: &[f64; 6]) -> [f64; 6] {
        let r = [
            g[0] * INV_CUP_MASS - g[3] * INV_BALL_MASS,
            g[1] * INV_CUP_MASS - g[4] * INV_BALL_MASS,
            g[2] * INV_CUP_MASS - g[5] * INV_BALL_MASS,
        ];
        let sy = match self {
            Hessian::Mass => return std::array::from_fn(|k| g[k] * INV_MASS[k]),
            Hessian::Rank1 { w, d, k } => {
                let kr = k * dot3(w, &r);
                let y = [r[0] - kr * w[0], r[1] - kr * w[1], r[2] - kr * w[2]];
                let dwy = d * dot3(w, &y);
                [dwy * w[0], dwy * w[1], dwy * w[2]]
            }
            Hessian::Full { s, l, dinv } => {
                let [l10, l20, l21] = *l;
                let z0 = r[0];
                let z1 = r[1] - l10 * z0;
                let z2 = r[2] - l20 * z0 - l21 * z1;
                let y2 = z2 * dinv[2];
                let y1 = z1 * dinv[1] - l21 * y2;
                let y0 = z0 * dinv[0] - l10 * y1 - l20 * y2;
                [
                    s[0] * y0 + s[1] * y1 + s[2] * y2,
                    s[1] * y0 + s[3] * y1 + s[4] * y2,
                    s[2] * y0 + s[4] * y1 + s[5] * y2,
                ]
            }
        };
        [
            (g[0] - sy[0]) * INV_CUP_MASS,
            (g[1] - sy[1]) * INV_CUP_MASS,
            (g[2] - sy[2]) * INV_CUP_MASS,
            (g[3] + sy[0]) * INV_BALL_MASS,
            (g[4] + sy[1]) * INV_BALL_MASS,
            (g[5] + sy[2]) * INV_BALL_MASS,
        ]
    }
}

/// `mju_norm` for n = 6.
#[inline(always)]
fn norm6(a: &[f64; 6]) -> f64 {
    dot6(a, a).sqrt()
}

#[inline(always)]
fn mul_m(a: &[f64; 6]) -> [f64; 6] {
    std::array::from_fn(|k| MASS[k] * a[k])
}

/// The solver's result: acceleration, cup part of `qfrc_constraint`, iterations.
struct Solution {
    qacc: [f64; 6],
    fc: [f64; 3],
    iterations: usize,
}

/// MuJoCo's warmstart choice followed by its primal Newton solver (`mj_solPrimal`), for the rows
/// in `rows` (at least one). `qs` is `qfrc_smooth`, `a0` is `qacc_smooth`, `ws` is
/// `qacc_warmstart`.
fn solve<const CAP: usize>(rows: &mut Rows<CAP>, qs: &[f64; 6], a0: &[f64; 6], ws: &[f64; 6]) -> Solution {
    let n = rows.len();

    // Warmstart: the better of qacc_warmstart and qacc_smooth by total cost.
    // jar at qacc_warmstart goes to rows.jar, at qacc_smooth to rows.jv (free until the search).
    let mut cost_ws = rows.constraint_cost(ws, false);
    let ma_ws = mul_m(ws);
    for k in 0..6 {
        cost_ws += 0.5 * (ma_ws[k] - qs[k]) * (ws[k] - a0[k]);
    }
    let cost_sm = rows.constraint_cost(a0, true);
    let mut a = *ws;
    let mut ma = ma_ws;
    if cost_ws > cost_sm {
        a = *a0;
        ma = mul_m(&a);
        rows.jar[..n].copy_from_slice(&rows.jv[..n]);
    }

    // Initial state at a.
    rows.active[..n].fill(false);
    let (mut fc, _) = rows.update_constraint();
    // grad = M a - qfrc_smooth - qfrc_constraint, where qfrc_constraint = [fc, -fc].
    let grad_of = |ma: &[f64; 6], fc: &[f64; 3]| -> [f64; 6] {
        [
            ma[0] - qs[0] - fc[0],
            ma[1] - qs[1] - fc[1],
            ma[2] - qs[2] - fc[2],
            ma[3] - qs[3] - -fc[0],
            ma[4] - qs[4] - -fc[1],
            ma[5] - qs[5] - -fc[2],
        ]
    };
    let mut grad = grad_of(&ma, &fc);

    // Convergence certificate with the M-preconditioned gradient.
    let mgrad: [f64; 6] = std::array::from_fn(|k| grad[k] * INV_MASS[k]);
    let flg_gradient = SCALE * norm6(&grad) < TOLERANCE;
    let gap = f64::max(0.0, 0.5 * SCALE * dot6(&grad, &mgrad));
    if gap < TOLERANCE && flg_gradient {
        return Solution {
            qacc: a,
            fc,
            iterations: 0,
        };
    }
    let mut hess = Hessian::new(rows);
    let mut mgrad = hess.solve(&grad);
    if flg_gradient && f64::max(0.0, 0.5 * SCALE * dot6(&grad, &mgrad)) < TOLERANCE {
        return Solution {
            qacc: a,
            fc,
            iterations: 0,
        };
    }
    let mut search: [f64; 6] = std::array::from_fn(|k| -mgrad[k]);

    let mut iter = 0;
    while iter < MAX_ITERATIONS {
        let Some((alpha, ls_improvement, mv)) = line_search(rows, qs, &ma, &search) else {
            break;
        };
        for k in 0..6 {
            a[k] += search[k] * alpha;
            ma[k] += mv[k] * alpha;
        }
        for i in 0..n {
            rows.jar[i] += rows.jv[i] * alpha;
        }
        let (f, changed) = rows.update_constraint();
        fc = f;
        if changed {
            hess = Hessian::new(rows);
        }
        grad = grad_of(&ma, &fc);
        mgrad = hess.solve(&grad);

        let improvement = SCALE * ls_improvement;
        let gradient = SCALE * norm6(&grad);
        let decrement = f64::max(0.0, 0.5 * SCALE * dot6(&grad, &mgrad));
        iter += 1;
        if (improvement > 0.0 && improvement < TOLERANCE) || gradient < TOLERANCE || decrement < TOLERANCE {
            break;
        }
        search = std::array::from_fn(|k| -mgrad[k]);
    }
    Solution {
        qacc: a,
        fc,
        iterations: iter,
    }
}

/// MuJoCo's exact line search along `s` (`PrimalSearch`). Returns `None` when it gives a zero
/// step, else the step, the improvement (minus the cost change) and `M s`. Fills `rows.jv`.
fn line_search<const CAP: usize>(
    rows: &mut Rows<CAP>,
    qs: &[f64; 6],
    ma: &[f64; 6],
    s: &[f64; 6],
) -> Option<(f64, f64, [f64; 6])> {
    let snorm = norm6(s);
    if snorm < MINVAL {
        return None;
    }
    let gtol = TOLERANCE * LS_TOLERANCE * snorm / SCALE;
    let mv = mul_m(s);

    // Quadratic pieces (PrimalPrepare); the Gauss constant term is not needed (shifted costs).
    let qg = [dot6(s, ma) - dot6(qs, s), 0.5 * dot6(s, &mv)];
    for i in 0..rows.len() {
        let jv = jdot(&rows.w[i], s);
        rows.jv[i] = jv;
        let d = rows.d[i];
        let jar = rows.jar[i];
        let dj0 = d * jar;
        rows.quad[i] = [0.5 * (jar * dj0), jv * dj0, 0.5 * (jv * d * jv)];
    }

    let rows = &*rows;
    let lsiter = &mut 0usize;
    let done = |p: &Pnt| Some((p.alpha, -p.cost, mv)).filter(|r| r.0 != 0.0);

    let p0 = rows.eval(&qg, 0.0, lsiter);
    let mut p1 = rows.eval(&qg, p0.newton(), lsiter);
    if p1.d0.abs() < gtol && (p1.alpha == 0.0 || p1.cost < 0.0) {
        return done(&p1);
    }

    // One-sided phase: Newton steps while the slope keeps its sign.
    let dir = if p1.d0 < 0.0 { 1.0 } else { -1.0 };
    let mut p2 = p0;
    while p1.d0 * dir <= -gtol && *lsiter < LS_ITERATIONS {
        p2 = p1;
        p1 = rows.eval(&qg, p1.newton(), lsiter);
        if p1.d0.abs() < gtol && p1.cost < 0.0 {
            return done(&p1);
        }
    }
    if *lsiter >= LS_ITERATIONS {
        return done(&p1);
    }

    // Bracketed phase.
    let mut p2next = p1;
    let mut p1next = rows.eval(&qg, p1.newton(), lsiter);
    while *lsiter < LS_ITERATIONS {
        let pmid = rows.eval(&qg, 0.5 * (p1.alpha + p2.alpha), lsiter);
        let cand = [p1next, p2next, pmid];
        let mut best: Option<&Pnt> = None;
        for c in &cand {
            if c.d0.abs() < gtol && best.is_none_or(|b| c.cost < b.cost) {
                best = Some(c);
            }
        }
        if let Some(b) = best {
            return done(b);
        }
        let b1 = update_bracket(rows, &qg, lsiter, &mut p1, &cand, &mut p1next);
        let b2 = update_bracket(rows, &qg, lsiter, &mut p2, &cand, &mut p2next);
        if !b1 && !b2 {
            return done(&pmid);
        }
    }
    if p1.cost <= p2.cost && p1.cost < 0.0 {
        done(&p1)
    } else if p2.cost <= p1.cost && p2.cost < 0.0 {
        done(&p2)
    } else {
        None
    }
}

// ---------------------------------------------------------------------------------------------
// The simulator

/// The MuJoCo state of the model and one `mj_step`.
///
/// `q`, `v` are qpos and qvel in the order `cup_x, cup_y, cup_z, ball_x, ball_y, ball_z`, each
/// measured from the body's rest position. `qacc_warmstart` is part of the state, as in MuJoCo:
/// the Newton solver's starting point depends on it.
pub struct Physics {
    q: [f64; 6],
    v: [f64; 6],
    qacc_warmstart: [f64; 6],
    ncon: usize,
    iterations: usize,
    rows: Rows<MAX_ROWS>,
    /// The string limit alone (no contact), solved by the specialised one-row instance.
    one: Rows<1>,
}

impl Default for Physics {
    fn default() -> Self {
        Self::new()
    }
}

impl Physics {
    /// The model at its reset state: everything zero.
    pub fn new() -> Self {
        Physics {
            q: [0.0; 6],
            v: [0.0; 6],
            qacc_warmstart: [0.0; 6],
            ncon: 0,
            iterations: 0,
            rows: Rows::new(),
            one: Rows::new(),
        }
    }

    /// Back to the reset state (`mj_resetData`).
    pub fn reset(&mut self) {
        self.set_state([0.0; 6], [0.0; 6], [0.0; 6]);
    }

    /// Sets qpos, qvel and qacc_warmstart.
    pub fn set_state(&mut self, q: [f64; 6], v: [f64; 6], qacc_warmstart: [f64; 6]) {
        self.q = q;
        self.v = v;
        self.qacc_warmstart = qacc_warmstart;
        self.ncon = 0;
        self.iterations = 0;
    }

    /// qpos.
    pub fn qpos(&self) -> [f64; 6] {
        self.q
    }

    /// qvel.
    pub fn qvel(&self) -> [f64; 6] {
        self.v
    }

    /// The solver acceleration of the last step, kept to warmstart the next one.
    pub fn qacc_warmstart(&self) -> [f64; 6] {
        self.qacc_warmstart
    }

    /// Number of contacts in the last step (`d.ncon`).
    pub fn ncon(&self) -> usize {
        self.ncon
    }

    /// Number of constraint rows in the last step (`d.nefc`).
    pub fn nefc(&self) -> usize {
        self.rows.n
    }

    /// Newton iterations of the last step (0 when there were no rows).
    pub fn solver_iterations(&self) -> usize {
        self.iterations
    }

    /// The observation: target minus ball position, then cup minus ball velocity.
    pub fn observe(&self, obs: &mut [f64]) {
        let (q, v) = (&self.q, &self.v);
        obs[0] = q[0] - q[3];
        obs[1] = q[1] - q[4];
        obs[2] = ((CUP_Z0 + q[2]) + TARGET_Z) - (BALL_Z0 + q[5]);
        obs[3] = v[0] - v[3];
        obs[4] = v[1] - v[4];
        obs[5] = v[2] - v[5];
    }

    /// One `mj_step` with control `ctrl` (clamped to `[-1, 1]`).
    pub fn step(&mut self, ctrl: &[f64; 3]) {
        let (q, v) = (self.q, self.v);

        // qfrc_smooth = (qfrc_passive - qfrc_bias) + qfrc_actuator, per dof as MuJoCo sums it.
        let mut qs = [0.0; 6];
        for k in 0..3 {
            let u = ctrl[k].clamp(-1.0, 1.0);
            let passive = -q[k] * CUP_STIFFNESS + -v[k] * CUP_DAMPING;
            let bias = if k == 2 { CUP_WEIGHT } else { 0.0 };
            qs[k] = (passive - bias) + GEAR * u;
        }
        qs[5] = -BALL_WEIGHT;
        let a0: [f64; 6] = std::array::from_fn(|k| qs[k] * INV_MASS[k]);

        // Positions (slide joints add directly).
        let p_cup = [q[0], q[1], CUP_Z0 + q[2]];
        let p_ball = [q[3], q[4], BALL_Z0 + q[5]];

        let rows = &mut self.rows;
        rows.n = 0;

        // String: tendon from the ball site to the cup site, upper limit at 0.3.
        let mut dif = [
            p_cup[0] - p_ball[0],
            p_cup[1] - p_ball[1],
            (p_cup[2] + CUP_SITE_Z) - p_ball[2],
        ];
        let len = normalize3(&mut dif);
        let lim = STRING_LENGTH - len;
        if lim < 0.0 {
            let imp = impedance(lim);
            let r = f64::max(MINVAL, (1.0 - imp) * TENDON_INVWEIGHT / imp);
            rows.push([-dif[0], -dif[1], -dif[2]], lim, imp, r, &v);
        }

        // Contacts: ball sphere (geom1) against each capsule (geom2).
        let mut ncon = 0;
        let rel = [
            p_ball[0] - p_cup[0],
            p_ball[1] - p_cup[1],
            p_ball[2] - (p_cup[2] + CUP_BOUND_CENTRE_Z),
        ];
        if dot3(&rel, &rel) < CUP_BOUND_RADIUS * CUP_BOUND_RADIUS {
            const MIN_DIST: f64 = 0.0 + BALL_RADIUS + CAPSULE_RADIUS;
            for cap in &CAPSULES {
                let pos2 = [p_cup[0] + cap.c[0], p_cup[1] + cap.c[1], p_cup[2] + cap.c[2]];
                let vec = [p_ball[0] - pos2[0], p_ball[1] - pos2[1], p_ball[2] - pos2[2]];
                let x = dot3(&cap.e, &vec).clamp(-cap.half, cap.half);
                let seg = [
                    cap.e[0] * x + pos2[0],
                    cap.e[1] * x + pos2[1],
                    cap.e[2] * x + pos2[2],
                ];
                let d = [p_ball[0] - seg[0], p_ball[1] - seg[1], p_ball[2] - seg[2]];
                let r2 = dot3(&d, &d);
                if r2 > MIN_DIST * MIN_DIST {
                    continue;
                }
                let dist = r2.sqrt() - BALL_RADIUS - CAPSULE_RADIUS;
                if dist >= 0.0 {
                    continue;
                }
                let mut normal = [seg[0] - p_ball[0], seg[1] - p_ball[1], seg[2] - p_ball[2]];
                normalize3(&mut normal);
                let [n, t1, t2] = contact_frame(normal);
                let imp = impedance(dist);
                let r0 = f64::max(MINVAL, (1.0 - imp) * PYRAMID_DIAG / imp);
                let rpy = 2.0 * r0;
                for (t, sign) in [(&t1, 1.0), (&t1, -1.0), (&t2, 1.0), (&t2, -1.0)] {
                    let w = [n[0] + t[0] * sign, n[1] + t[1] * sign, n[2] + t[2] * sign];
                    rows.push(w, dist, imp, rpy, &v);
                }
                ncon += 1;
            }
        }
        self.ncon = ncon;

        // Constraint solve.
        let sol = match rows.n {
            0 => None,
            1 => {
                let one = &mut self.one;
                one.n = 1;
                one.w[0] = rows.w[0];
                one.d[0] = rows.d[0];
                one.aref[0] = rows.aref[0];
                Some(solve(one, &qs, &a0, &self.qacc_warmstart))
            }
            _ => Some(solve(rows, &qs, &a0, &self.qacc_warmstart)),
        };
        let (qacc, fc) = match sol {
            None => {
                self.iterations = 0;
                (a0, [0.0; 3])
            }
            Some(sol) => {
                self.iterations = sol.iterations;
                (sol.qacc, sol.fc)
            }
        };

        // Euler, implicit in damping: (M + h B) qacc_E = qfrc_smooth + qfrc_constraint.
        let qfrc_c = [fc[0], fc[1], fc[2], -fc[0], -fc[1], -fc[2]];
        for k in 0..6 {
            let acc = (qs[k] + qfrc_c[k]) * INV_QH[k];
            self.v[k] += acc * TIMESTEP;
            self.q[k] += self.v[k] * TIMESTEP;
        }
        self.qacc_warmstart = qacc;
    }
}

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_observation() {
        let env = BallInCup::new();
        let mut ep = env.episode();
        let mut obs = [f64::NAN; 6];
        ep.reset(&mut obs);
        // 0.35 up to MuJoCo's rounding of (0.6 - 0.05) - 0.2, which the port reproduces.
        assert_eq!(obs, [0.0, 0.0, (0.6 - 0.05) - 0.2, 0.0, 0.0, 0.0]);
        assert!((obs[2] - 0.35).abs() < 1e-15);
        assert_eq!(
            (env.obs_dim(), env.act_dim(), env.horizon(), env.bd_dim()),
            (6, 3, 300, 3)
        );
    }

    #[test]
    fn compiled_constants() {
        // MuJoCo's qfrc_bias at reset and its inverse weights, as printed by the compiled model.
        assert_eq!(CUP_WEIGHT, 2.4525);
        assert_eq!(BALL_WEIGHT, 0.6420629985774141);
        assert!((BALL_MASS - 1000.0 * 4.0 / 3.0 * std::f64::consts::PI * 0.025f64.powi(3)).abs() < 1e-17);
        assert!((BALL_INVWEIGHT - 1.0 / BALL_MASS).abs() < 1e-13);
        assert!((TENDON_INVWEIGHT - (INV_CUP_MASS + INV_BALL_MASS)).abs() < 1e-13);
        assert_eq!(PYRAMID_DIAG, 2.0 * (BALL_INVWEIGHT + CUP_INVWEIGHT));
        assert!((SCALE - 1.0 / (3.0 * CUP_MASS + 3.0 * BALL_MASS)).abs() < 1e-15);
    }

    /// The centres, axes and half lengths compiled by MuJoCo agree with the XML's end points.
    #[test]
    fn capsules_match_fromto() {
        #[rustfmt::skip]
        let fromto: [[f64; 6]; 20] = [
            [-0.05, 0.0, 0.0, -0.05, 0.0, -0.075], [-0.05, 0.0, -0.075, -0.025, 0.0, -0.1],
            [-0.025, 0.0, -0.1, 0.025, 0.0, -0.1], [0.025, 0.0, -0.1, 0.05, 0.0, -0.075],
            [0.05, 0.0, -0.075, 0.05, 0.0, 0.0],
            [0.0, -0.05, 0.0, 0.0, -0.05, -0.075], [0.0, -0.05, -0.075, 0.0, -0.025, -0.1],
            [0.0, -0.025, -0.1, 0.0, 0.025, -0.1], [0.0, 0.025, -0.1, 0.0, 0.05, -0.075],
            [0.0, 0.05, -0.075, 0.0, 0.05, 0.0],
            [0.0177, 0.0177, -0.1, -0.0177, -0.0177, -0.1], [0.0354, 0.0354, -0.075, 0.0177, 0.0177, -0.1],
            [0.0354, 0.0354, 0.0, 0.0354, 0.0354, -0.075], [-0.0354, -0.0354, -0.075, -0.0177, -0.0177, -0.1],
            [-0.0354, -0.0354, 0.0, -0.0354, -0.0354, -0.075],
            [-0.0177, 0.0177, -0.1, 0.0177, -0.0177, -0.1], [-0.0354, 0.0354, -0.075, -0.0177, 0.0177, -0.1],
            [-0.0354, 0.0354, 0.0, -0.0354, 0.0354, -0.075], [0.0354, -0.0354, -0.075, 0.0177, -0.0177, -0.1],
            [0.0354, -0.0354, 0.0, 0.0354, -0.0354, -0.075],
        ];
        for (cap, ft) in CAPSULES.iter().zip(&fromto) {
            let d = [ft[3] - ft[0], ft[4] - ft[1], ft[5] - ft[2]];
            let len = dot3(&d, &d).sqrt();
            assert!((cap.half - len / 2.0).abs() < 1e-15);
            let along = dot3(&cap.e, &d) / len;
            assert!((along.abs() - 1.0).abs() < 1e-15, "axis parallel to the segment");
            for k in 0..3 {
                assert!((cap.c[k] - (ft[k] + ft[k + 3]) / 2.0).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn impedance_function() {
        assert_eq!(impedance(0.0), 0.9);
        assert_eq!(impedance(-0.001), 0.95);
        assert_eq!(impedance(-0.5), 0.95);
        let cases = [(0.25, 0.90625), (0.5, 0.925), (0.75, 0.94375), (0.1, 0.901)];
        for (x, want) in cases {
            for sign in [-1.0, 1.0] {
                let d = impedance(sign * x * IMP_WIDTH);
                assert!((d - want).abs() < 1e-14, "d({x}) = {d}, want {want}");
            }
        }
        // Monotone on the penetration side.
        let mut prev = 0.9;
        for i in 1..=100 {
            let d = impedance(-(i as f64) * 1e-5);
            assert!(d >= prev);
            prev = d;
        }
    }

    #[test]
    fn tangent_frame_rule() {
        // |n_y| < 0.5: t1 comes from (0, 1, 0).
        let [n, t1, t2] = contact_frame([0.0, 0.0, 2.0]);
        assert_eq!(n, [0.0, 0.0, 1.0]);
        assert_eq!(t1, [0.0, 1.0, 0.0]);
        assert_eq!(t2, [-1.0, 0.0, 0.0]);
        // |n_y| >= 0.5 (boundary included): t1 comes from (0, 0, 1).
        let [_, t1, t2] = contact_frame([0.0, 1.0, 0.0]);
        assert_eq!(t1, [0.0, 0.0, 1.0]);
        assert_eq!(t2, [1.0, 0.0, 0.0]);
        let [n, t1, _] = contact_frame([0.0, 0.5, 0.75f64.sqrt()]);
        assert!((n[1] - 0.5).abs() < 1e-15 && n[1] >= 0.5 - 1e-16);
        let from_z = [0.0, -n[1] * n[2], 1.0 - n[2] * n[2]];
        let len = dot3(&from_z, &from_z).sqrt();
        if n[1] >= 0.5 {
            for k in 0..3 {
                assert!((t1[k] - from_z[k] / len).abs() < 1e-15);
            }
        }
        // Orthonormal and right handed for assorted normals.
        let mut rng = crate::rng::rng(3);
        for _ in 0..1000 {
            use rand::RngExt;
            let v = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ];
            if dot3(&v, &v) < 1e-6 {
                continue;
            }
            let [n, t1, t2] = contact_frame(v);
            for (a, b, want) in [
                (&n, &n, 1.0),
                (&t1, &t1, 1.0),
                (&t2, &t2, 1.0),
                (&n, &t1, 0.0),
                (&n, &t2, 0.0),
            ] {
                assert!((dot3(a, b) - want).abs() < 1e-14);
            }
            let base = if n[1].abs() < 0.5 {
                [0.0, 1.0, 0.0]
            } else {
                [0.0, 0.0, 1.0]
            };
            assert!(dot3(&t1, &base) > 0.0, "t1 leans towards its base vector");
            let c = [
                n[1] * t1[2] - n[2] * t1[1],
                n[2] * t1[0] - n[0] * t1[2],
                n[0] * t1[1] - n[1] * t1[0],
            ];
            assert_eq!(c, t2);
        }
    }

    /// Without rows, the update is semi-implicit Euler; it has a closed form for the ball.
    #[test]
    fn free_fall_is_semi_implicit_euler() {
        let mut ph = Physics::new();
        let (h, g) = (TIMESTEP, GRAVITY);
        let (mut cq, mut cv) = ([0.0f64; 3], [0.0f64; 3]);
        let u = [0.3, -0.7, 0.5];
        let mut n = 0;
        loop {
            ph.step(&u);
            n += 1;
            if ph.nefc() > 0 {
                break;
            }
            assert_eq!(ph.ncon(), 0);
            let nf = n as f64;
            let (q, v) = (ph.qpos(), ph.qvel());
            // Ball: v_n = -g h n, z_n = -g h^2 n (n + 1) / 2.
            assert!((v[5] + g * h * nf).abs() < 1e-12, "step {n}");
            assert!(
                (q[5] + g * h * h * nf * (nf + 1.0) / 2.0).abs() < 1e-12,
                "step {n}"
            );
            assert_eq!([q[3], q[4], v[3], v[4]], [0.0; 4]);
            // Continuous free fall to O(h): z(t) = -g t^2 / 2.
            let t = nf * h;
            assert!((q[5] + g * t * t / 2.0).abs() <= g * h * t / 2.0 + 1e-12);
            // Cup: spring, damper implicit, motors, gravity on z.
            for k in 0..3 {
                let f = -CUP_STIFFNESS * cq[k] + GEAR * u[k] - if k == 2 { CUP_MASS * g } else { 0.0 };
                cv[k] += h * (f - CUP_DAMPING * cv[k]) / (CUP_MASS + h * CUP_DAMPING);
                cq[k] += h * cv[k];
                assert!(
                    (q[k] - cq[k]).abs() < 1e-12 && (v[k] - cv[k]).abs() < 1e-12,
                    "cup dof {k}, step {n}"
                );
            }
            assert_eq!(ph.qacc_warmstart()[5], -BALL_WEIGHT * INV_BALL_MASS);
        }
        // The string becomes taut when the length reaches 0.3: it starts at 0.292.
        let q = ph.qpos();
        let prev_len = {
            let v = ph.qvel();
            let (pc, pb) = (q[2] - h * v[2], q[5] - h * v[5]);
            let d = [
                (q[0] - h * v[0]) - (q[3] - h * v[3]),
                (q[1] - h * v[1]) - (q[4] - h * v[4]),
                (CUP_Z0 + pc + CUP_SITE_Z) - (BALL_Z0 + pb),
            ];
            dot3(&d, &d).sqrt()
        };
        assert!(
            prev_len > STRING_LENGTH,
            "the limit row appears once the length exceeds 0.3"
        );
        assert!(n > 5 && n < 100, "taut after {n} steps");
    }

    /// Places the ball at `rel` (cup frame) with the cup at rest at the origin, no velocity.
    fn with_ball_at(rel: [f64; 3]) -> Physics {
        let mut ph = Physics::new();
        ph.set_state(
            [0.0, 0.0, 0.0, rel[0], rel[1], CUP_Z0 + rel[2] - BALL_Z0],
            [0.0; 6],
            [0.0; 6],
        );
        ph
    }

    #[test]
    fn ball_resting_in_the_cup() {
        // Bottom: four capsules cross under the cup's axis at z = -0.1. Start 0.5 mm deep.
        let depth = 0.0005;
        let mut ph = with_ball_at([0.0, 0.0, -0.1 + BALL_RADIUS + CAPSULE_RADIUS - depth]);
        ph.step(&[0.0; 3]);
        assert_eq!(ph.ncon(), 4, "the four bottom capsules");
        assert_eq!(ph.nefc(), 16, "4 pyramid rows each, string slack");
        assert!(ph.solver_iterations() > 0);
        // The contacts push the ball up: it accelerates upwards relative to the cup.
        let v = ph.qvel();
        assert!(v[5] - v[2] > 0.0, "ball pushed up relative to the cup: {v:?}");
        // Held by the motors against gravity, the ball settles on the bottom and stays centred.
        let mut obs = [0.0; 6];
        let hold = CUP_WEIGHT / GEAR;
        for _ in 0..2000 {
            ph.step(&[0.0, 0.0, hold]);
            ph.observe(&mut obs);
            let pen = (BALL_RADIUS + CAPSULE_RADIUS) - ((TARGET_Z - obs[2]) - -0.1);
            assert!(pen < 0.003, "penetration {pen}");
        }
        assert!(obs[0].abs() < 1e-9 && obs[1].abs() < 1e-9, "centred: {obs:?}");
        assert!(obs[3..].iter().all(|x| x.abs() < 1e-3), "at rest: {obs:?}");
        // Resting depth: the solref spring balances the ball's weight (a fraction of a mm).
        let pen = (BALL_RADIUS + CAPSULE_RADIUS) - ((TARGET_Z - obs[2]) - -0.1);
        assert!(pen > 0.0 && pen < 0.001, "resting penetration {pen}");
        assert!(caught(&obs), "a ball resting in the cup is caught");
    }

    #[test]
    fn ball_bounces_off_the_outer_wall() {
        // Outside the +x wall (capsule 4 at x = 0.05), moving towards it at 1 m/s.
        let mut ph = with_ball_at([0.05 + BALL_RADIUS + CAPSULE_RADIUS + 0.001, 0.0, -0.0375]);
        let mut v = [0.0; 6];
        v[3] = -1.0;
        ph.set_state(ph.qpos(), v, [0.0; 6]);
        let mut touched = false;
        for _ in 0..200 {
            ph.step(&[0.0; 3]);
            if ph.ncon() > 0 {
                touched = true;
            } else if touched {
                break;
            }
        }
        assert!(touched && ph.ncon() == 0, "hit and left the wall");
        let v = ph.qvel();
        let rel = v[3] - v[0];
        assert!(rel > 0.0, "ball moves away from the wall after the impact: {v:?}");
        // Soft contact: no more rebound speed than impact speed.
        assert!(rel < 1.0, "{rel}");
    }

    /// At the solution, the Newton decrement (or the gradient) is below the tolerance, and the
    /// cost is no higher than at qacc_smooth.
    #[test]
    fn solver_converges_on_contact_steps() {
        let mut ph = with_ball_at([0.01, -0.005, -0.1 + BALL_RADIUS + CAPSULE_RADIUS - 0.0008]);
        let mut v = [0.0; 6];
        v[3] = 0.3;
        v[5] = -0.5;
        ph.set_state(ph.qpos(), v, [0.0; 6]);
        let mut contact_steps = 0;
        for step in 0..300 {
            ph.step(&[0.2, -0.1, 0.4]);
            if ph.ncon() > 0 {
                contact_steps += 1;
                assert!(ph.solver_iterations() < MAX_ITERATIONS, "step {step}");
            }
        }
        assert!(contact_steps > 10);
        assert!(ph.qpos().iter().chain(ph.qvel().iter()).all(|x| x.is_finite()));
    }

    /// Random states in and around the cup (some deep inside a capsule): every step stays finite,
    /// the solver stops before its iteration cap, and each contact has its 4 pyramid rows.
    #[test]
    fn random_states_near_the_cup() {
        use rand::RngExt;
        let mut rng = crate::rng::rng(11);
        let mut max_con = 0;
        for _ in 0..300 {
            let rel = [
                rng.random_range(-0.09..0.09),
                rng.random_range(-0.09..0.09),
                rng.random_range(-0.14..0.03),
            ];
            let mut ph = with_ball_at(rel);
            let mut v = [0.0; 6];
            for x in v.iter_mut() {
                *x = rng.random_range(-1.0..1.0);
            }
            ph.set_state(ph.qpos(), v, [0.0; 6]);
            let u = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ];
            for _ in 0..50 {
                ph.step(&u);
                max_con = max_con.max(ph.ncon());
                assert!(ph.qpos().iter().chain(&ph.qvel()).all(|x| x.is_finite()));
                assert!(ph.solver_iterations() < MAX_ITERATIONS);
                assert_eq!(ph.nefc(), 4 * ph.ncon() + usize::from(ph.nefc() % 4 == 1));
            }
        }
        assert!(max_con >= 3, "some states touch several capsules ({max_con})");
    }

    #[test]
    fn episode_ends_at_horizon_or_catch() {
        let env = BallInCup::new();
        let mut ep = env.episode();
        let mut obs = [0.0; 6];
        ep.reset(&mut obs);
        let mut steps = 0;
        while !ep.step(&[0.0, 0.0, 0.0], &mut obs) {
            steps += 1;
        }
        assert_eq!(steps + 1, HORIZON, "hanging still, never caught");
        assert!(!caught(&obs));
        let mut bd = [0.0; 3];
        env.descriptor(&obs, &mut bd);
        assert_eq!(bd, [obs[0], obs[1], obs[2]]);
        // An episode whose ball sits in the target box ends after one step.
        let mut ep = BallInCupEpisode::new();
        ep.reset(&mut obs);
        ep.physics = with_ball_at([0.0, 0.0, -0.06]);
        assert!(ep.step(&[0.0; 3], &mut obs));
        assert!(caught(&obs));
        assert!(!caught(&[0.0, 0.042, 0.0]) && caught(&[0.0, 0.0419, -0.0419]));
    }
}
