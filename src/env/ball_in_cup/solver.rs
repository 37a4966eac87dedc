//! MuJoCo's primal Newton solver for this model's constraint rows (`mj_solPrimal`): warmstart
//! choice, reduced Hessian, exact line search with all its phases, stopping rules.

use super::physics::{dot3, dot6, jdot};
use super::*;

// ---------------------------------------------------------------------------------------------
// Constraint rows and MuJoCo's primal Newton solver

/// The constraint rows of one step and the solver's per-row scratch. Row `i` has Jacobian
/// `[w_i, -w_i]`, inverse regulariser `D_i` and reference acceleration `aref_i`.
///
/// `CAP` is the capacity. `Rows<1>` always holds exactly one row: the string limit alone, the
/// common case, for which the solver is compiled with every loop unrolled.
pub(super) struct Rows<const CAP: usize> {
    pub(super) n: usize,
    pub(super) w: [[f64; 3]; CAP],
    pub(super) d: [f64; CAP],
    pub(super) aref: [f64; CAP],
    jar: [f64; CAP],
    jv: [f64; CAP],
    quad: [[f64; 3]; CAP],
    active: [bool; CAP],
}

impl<const CAP: usize> Rows<CAP> {
    pub(super) fn new() -> Self {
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
    pub(super) fn push(&mut self, w: [f64; 3], pos: f64, imp: f64, r: f64, v: &[f64; 6]) {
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
pub(super) struct Solution {
    pub(super) qacc: [f64; 6],
    pub(super) fc: [f64; 3],
    pub(super) iterations: usize,
}

/// MuJoCo's warmstart choice followed by its primal Newton solver (`mj_solPrimal`), for the rows
/// in `rows` (at least one). `qs` is `qfrc_smooth`, `a0` is `qacc_smooth`, `ws` is
/// `qacc_warmstart`.
pub(super) fn solve<const CAP: usize>(
    rows: &mut Rows<CAP>,
    qs: &[f64; 6],
    a0: &[f64; 6],
    ws: &[f64; 6],
) -> Solution {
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
