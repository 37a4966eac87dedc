//! The MuJoCo state of the model and one `mj_step`: kinematics, passive and actuator forces,
//! the string limit, sphere–capsule contacts, the constraint solve and the implicit-damping Euler
//! update.

use super::solver::{Rows, solve};
use super::*;

// ---------------------------------------------------------------------------------------------
// Small vector helpers, in MuJoCo's order of additions.

#[inline(always)]
pub(super) fn dot3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `mju_dot` for n = 6: four interleaved partial sums, then the remaining two.
#[inline(always)]
pub(super) fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let r = (a[0] * b[0] + a[2] * b[2]) + (a[1] * b[1] + a[3] * b[3]);
    r + (a[4] * b[4] + a[5] * b[5])
}

/// A Jacobian row `[w, -w]` times a 6-vector, in `mju_dot` order.
#[inline(always)]
pub(super) fn jdot(w: &[f64; 3], x: &[f64; 6]) -> f64 {
    let r = (w[0] * x[0] + w[2] * x[2]) + (w[1] * x[1] - w[0] * x[3]);
    r + (-(w[1] * x[4]) - w[2] * x[5])
}

/// `mju_normalize3`: returns the norm; multiplies by its inverse.
#[inline(always)]
pub(super) fn normalize3(v: &mut [f64; 3]) -> f64 {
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

/// The MuJoCo state of the model and one `mj_step`.
///
/// `q`, `v` are qpos and qvel in the order `cup_x, cup_y, cup_z, ball_x, ball_y, ball_z`, each
/// measured from the body's rest position. `qacc_warmstart` is part of the state, as in MuJoCo:
/// the Newton solver's starting point depends on it.
///
/// `xq` is the qpos at which the kinematics were last computed: MuJoCo's `xpos`/`site_xpos`,
/// which `mj_step` computes at its start, before integrating. Right after a step it is the qpos
/// from before that step, and that is what the study's observation read (see [`Physics::observe`]).
pub struct Physics {
    q: [f64; 6],
    v: [f64; 6],
    xq: [f64; 6],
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
            xq: [0.0; 6],
            qacc_warmstart: [0.0; 6],
            ncon: 0,
            iterations: 0,
            rows: Rows::new(),
            one: Rows::new(),
        }
    }

    /// Back to the reset state (`mj_resetData` then `mj_forward`: the kinematics are current).
    pub fn reset(&mut self) {
        self.set_state([0.0; 6], [0.0; 6], [0.0; 6]);
    }

    /// Sets qpos, qvel and qacc_warmstart, with the kinematics at `q` (as after `mj_forward`).
    pub fn set_state(&mut self, q: [f64; 6], v: [f64; 6], qacc_warmstart: [f64; 6]) {
        self.q = q;
        self.xq = q;
        self.v = v;
        self.qacc_warmstart = qacc_warmstart;
        self.ncon = 0;
        self.iterations = 0;
    }

    /// qpos.
    pub fn qpos(&self) -> [f64; 6] {
        self.q
    }

    /// The qpos at which the kinematics were last computed (before the last step; see
    /// [`Physics::observe`]).
    pub fn kinematics_qpos(&self) -> [f64; 6] {
        self.xq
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

    /// The observation as the study read it from MuJoCo right after `mj_step`: target minus ball
    /// position from the kinematics (`site_xpos`, computed at the start of the last step, so the
    /// positions before it), then cup minus ball velocity (current). After `reset`/`set_state`
    /// both are current.
    pub fn observe(&self, obs: &mut [f64]) {
        let (q, v) = (&self.xq, &self.v);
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
        self.xq = q;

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
