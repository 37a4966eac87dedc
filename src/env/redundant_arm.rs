//! Planar redundant arm, with walls (`redundant_arm`) or without (`redundant_arm_no_walls`).
//!
//! An arm of `n` joints (20 in the study) of total length 1, based at `(0.5, 0.5)` in the unit
//! arena, driven by joint accelerations. This is an exact port of the study's environment as
//! specified in `shared/specs/environments.md`, quirks included:
//!
//! - reset angles are numpy's `linspace(4π/n, π/n, n)` (computed the way numpy computes it);
//! - one env step is two substeps of `dt = 0.01`; a substep proposes
//!   `next = clip(θ + ω dt + (a/2) dt², ±(π − π/6))` and accepts it only if it is legal;
//! - legality is checked in this order: speed (`|ΔEE|/2 + ω[n-1] > 1`, with the *signed* speed of
//!   the last joint), arena (`[0, 1)²`), walls (joint points strictly inside a wall, points only),
//!   self-collision (L1 distance `< 0.95 L` between joint points, scanned in x order; computed as
//!   an all-pairs sweep with provably the same verdict, see `self_collides`);
//! - an illegal substep leaves the arm where it is, skips the remaining substeps and ends the
//!   episode; the observation then written is the last legal state.
//!
//! One deliberate robustness choice beyond the spec: the arena test is written as
//! `!(0 <= c && c < 1)`, which is the spec's `c < 0 || c >= 1` for every finite coordinate and also
//! rejects NaN (a NaN action therefore ends the episode instead of poisoning the state).
//!
//! Stepping never allocates: every buffer lives in the [`ArmEpisode`]. Sines and cosines come from
//! a deterministic, vectorisable port of musl's kernels (within 1 ulp of libm, identical on every
//! platform), and on x86-64 CPUs with AVX2 the step runs an AVX2 build of the same code, which is
//! bit-identical (no fused multiply-adds). Throughput: `arm_steps_per_second` in the tests.

use std::f64::consts::{FRAC_PI_2, PI};

use super::{Env, Episode};

/// Length of one substep, in seconds.
pub const DT: f64 = 0.01;
/// Substeps per env step.
pub const SUBSTEPS: usize = 2;
/// Steps per episode.
pub const HORIZON: usize = 250;
/// Joint angles are clipped to `[-JOINT_LIMIT, JOINT_LIMIT]`.
pub const JOINT_LIMIT: f64 = PI - PI / 6.0;
/// The base of the arm.
pub const BASE: [f64; 2] = [0.5, 0.5];
/// Largest legal value of `|ΔEE| / 2 + ω[n-1]` over one substep.
pub const MAX_SPEED: f64 = 1.0;
/// The walls of `redundant_arm`, as `[x, y, width, height]`: a cross with a central opening.
pub const WALLS: [[f64; 4]; 4] = [
    [0.49, 0.0, 0.02, 0.2],
    [0.49, 0.8, 0.02, 0.2],
    [0.0, 0.49, 0.2, 0.02],
    [0.8, 0.49, 0.2, 0.02],
];

/// Why a candidate move was rejected, in the order the checks run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Violation {
    /// `|EE(next) - EE(θ)| / 2 + ω[n-1] > 1`.
    Speed,
    /// A joint point left `[0, 1)²`.
    Arena,
    /// A joint point is strictly inside a wall.
    Wall,
    /// Two joint points are closer than `0.95 L` in L1 distance.
    SelfCollision,
}

/// The redundant arm environment: immutable geometry shared by all episodes.
#[derive(Debug, Clone)]
pub struct RedundantArm {
    n: usize,
    walls: bool,
    seg: f64,
    radius: f64,
    /// Wall rectangles as `[x1, y1, x2, y2]`, with `x2 = x + width`, `y2 = y + height`.
    rects: Vec<[f64; 4]>,
    reset_theta: Vec<f64>,
    bounds: [[f64; 2]; 2],
}

/// numpy's `linspace(start, stop, num)` with the endpoint: `i * step + start`, last = `stop`.
fn numpy_linspace(start: f64, stop: f64, num: usize) -> Vec<f64> {
    if num == 1 {
        return vec![start];
    }
    let step = (stop - start) / (num - 1) as f64;
    let mut y: Vec<f64> = (0..num).map(|i| i as f64 * step + start).collect();
    if let Some(last) = y.last_mut() {
        *last = stop;
    }
    y
}

impl RedundantArm {
    /// An arm of `n_joints` joints, with the cross of walls when `walls` is true.
    ///
    /// # Panics
    /// If `n_joints` is 0 (the registry only builds 2..=1000).
    pub fn new(n_joints: usize, walls: bool) -> Self {
        assert!(n_joints >= 1, "the arm needs at least one joint");
        let n = n_joints;
        let seg = 1.0 / n as f64;
        let rects = if walls {
            WALLS.iter().map(|&[x, y, w, h]| [x, y, x + w, y + h]).collect()
        } else {
            Vec::new()
        };
        RedundantArm {
            n,
            walls,
            seg,
            radius: 0.95 * seg,
            rects,
            reset_theta: numpy_linspace(4.0 * PI / n as f64, PI / n as f64, n),
            bounds: [[0.0, 1.0]; 2],
        }
    }

    /// Number of joints.
    pub fn n_joints(&self) -> usize {
        self.n
    }

    /// Whether the walls are there.
    pub fn has_walls(&self) -> bool {
        self.walls
    }

    /// Length of one segment, `1 / n`.
    pub fn segment(&self) -> f64 {
        self.seg
    }

    /// The self-collision radius, `0.95 L`.
    pub fn collision_radius(&self) -> f64 {
        self.radius
    }

    /// The joint angles at reset.
    pub fn reset_angles(&self) -> &[f64] {
        &self.reset_theta
    }

    /// Joint points (`n + 1`, base first, end effector last) of the angles `theta`:
    /// `phi_i = π/2 + Σ_{j≤i} θ_j` (a running sum), `p_{i+1} = p_i + L (cos φ_i, sin φ_i)`.
    /// Allocates scratch; episodes use an allocation-free version of the same computation.
    pub fn forward_kinematics(&self, theta: &[f64], points: &mut [[f64; 2]]) {
        let (mut xs, mut ys) = (vec![0.0; self.n + 1], vec![0.0; self.n + 1]);
        self.fk(theta, &mut xs, &mut ys);
        for ((p, x), y) in points.iter_mut().zip(xs).zip(ys) {
            *p = [x, y];
        }
    }

    /// Calls `f` with the joint points of the angles in observation `obs` (`theta = obs * pi`),
    /// without allocating for up to 64 joints.
    fn with_obs_points<R>(&self, obs: &[f64], f: impl FnOnce(&[f64], &[f64]) -> R) -> R {
        let n = self.n;
        let mut theta = [0.0; 64];
        let mut xs = [0.0; 65];
        let mut ys = [0.0; 65];
        let (mut tv, mut xv, mut yv);
        let (theta, xs, ys): (&mut [f64], &mut [f64], &mut [f64]) = if n <= 64 {
            (&mut theta[..n], &mut xs[..n + 1], &mut ys[..n + 1])
        } else {
            tv = vec![0.0; n];
            xv = vec![0.0; n + 1];
            yv = vec![0.0; n + 1];
            (&mut tv[..], &mut xv[..], &mut yv[..])
        };
        for (t, o) in theta.iter_mut().zip(&obs[..n]) {
            *t = o * std::f64::consts::PI;
        }
        self.fk(theta, xs, ys);
        f(xs, ys)
    }

    /// [`Self::forward_kinematics`] into separate x and y arrays, without allocating.
    #[inline(always)]
    fn fk(&self, theta: &[f64], xs: &mut [f64], ys: &mut [f64]) {
        debug_assert_eq!(theta.len(), self.n);
        debug_assert!(xs.len() == self.n + 1 && ys.len() == self.n + 1);
        const CHUNK: usize = 32;
        let (mut x, mut y) = (BASE[0], BASE[1]);
        (xs[0], ys[0]) = (x, y);
        let mut sum = 0.0;
        let (mut phi, mut sin, mut cos) = ([0.0; CHUNK], [0.0; CHUNK], [0.0; CHUNK]);
        for ((th, cx), cy) in theta
            .chunks(CHUNK)
            .zip(xs[1..].chunks_mut(CHUNK))
            .zip(ys[1..].chunks_mut(CHUNK))
        {
            let k = th.len();
            for (t, f) in th.iter().zip(&mut phi) {
                sum += t;
                *f = FRAC_PI_2 + sum;
            }
            sin_cos_all(&phi[..k], &mut sin[..k], &mut cos[..k]);
            for (((px, py), s), c) in cx.iter_mut().zip(cy.iter_mut()).zip(&sin).zip(&cos) {
                x += self.seg * c;
                y += self.seg * s;
                (*px, *py) = (x, y);
            }
        }
    }

    /// A fresh episode as its concrete type (state can be read and set); call
    /// [`Episode::reset`] or [`ArmEpisode::set_state`] before stepping.
    pub fn arm_episode(&self) -> ArmEpisode<'_> {
        let n = self.n;
        ArmEpisode {
            env: self,
            theta: vec![0.0; n],
            omega: vec![0.0; n],
            next: vec![0.0; n],
            acc: vec![0.0; n],
            xs: vec![0.0; n + 1],
            ys: vec![0.0; n + 1],
            next_xs: vec![0.0; n + 1],
            next_ys: vec![0.0; n + 1],
            ts: 0,
            violation: None,
        }
    }

    /// The first check that the candidate joint points `(nx, ny)` fail, moving from the end
    /// effector `ee` with last-joint speed `omega_last`.
    #[inline(always)]
    fn check(&self, ee: [f64; 2], nx: &[f64], ny: &[f64], omega_last: f64) -> Option<Violation> {
        let n = self.n;
        let dx = nx[n] - ee[0];
        let dy = ny[n] - ee[1];
        if (dx * dx + dy * dy).sqrt() / 2.0 + omega_last > MAX_SPEED {
            return Some(Violation::Speed);
        }
        // Arena, then walls: both scans are branch-free over all points (same verdict as the
        // spec's early-exit loops, which only differ in when they stop).
        let mut out = false;
        for (&x, &y) in nx.iter().zip(ny) {
            out |= !((0.0..1.0).contains(&x) & (0.0..1.0).contains(&y));
        }
        if out {
            return Some(Violation::Arena);
        }
        let mut inside = false;
        for &[x1, y1, x2, y2] in &self.rects {
            for (&x, &y) in nx.iter().zip(ny) {
                inside |= (x1 < x) & (x < x2) & (y1 < y) & (y < y2);
            }
        }
        if inside {
            return Some(Violation::Wall);
        }
        if self_collides(nx, ny, self.radius) {
            return Some(Violation::SelfCollision);
        }
        None
    }
}

/// The spec's self-collision test: sort the points by x; for each `i` and each later `j`, stop at
/// the first `|x_i - x_j| > r`; collide when `|x_i - x_j| + |y_i - y_j| < r`.
///
/// Computed here as "some pair has `|x_i - x_j| + |y_i - y_j| < r`" over all pairs, which gives
/// exactly the same verdict, ties and rounding included: a pair the scan skips has
/// `fl(|x_i - x_j|) > r`, and then `fl(|x_i - x_j| + |y_i - y_j|) >= fl(|x_i - x_j|) > r` (rounding is
/// monotone), so it could not have collided; every other pair is tested with the same symmetric
/// expression. The sort and the early break only prune pairs that cannot collide. Without them the
/// test is a branch-free sweep over the points' x and y arrays, which is faster for 21 points than
/// sorting. (The test module checks it against a literal sorted scan on tie-heavy point sets.)
#[inline(always)]
fn self_collides(xs: &[f64], ys: &[f64], r: f64) -> bool {
    let mut hit = false;
    for i in 0..xs.len() {
        let (xi, yi) = (xs[i], ys[i]);
        for (xj, yj) in xs[i + 1..].iter().zip(&ys[i + 1..]) {
            hit |= (xi - xj).abs() + (yi - yj).abs() < r;
        }
    }
    hit
}

/// `sin` and `cos` of every angle: musl/fdlibm's kernels after a three-step Cody–Waite
/// reduction, written branch-free so the loop vectorises (libm's `sincos` dominated the step).
///
/// Pure IEEE arithmetic without fused multiply-adds, so results are the same on every platform;
/// the error is below 1 ulp (the test module compares it with libm). Angles of magnitude above
/// 1e6, where the reduction would lose exactness, go to libm.
#[inline(always)]
fn sin_cos_all(x: &[f64], sin: &mut [f64], cos: &mut [f64]) {
    if x.iter().any(|v| v.abs() > 1e6) {
        for ((v, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
            (*s, *c) = v.sin_cos();
        }
        return;
    }
    for ((v, s), c) in x.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        (*s, *c) = sin_cos(*v);
    }
}

/// One `(sin x, cos x)` for `|x| <= 1e6` (see [`sin_cos_all`]).
#[inline(always)]
fn sin_cos(x: f64) -> (f64, f64) {
    const TOINT: f64 = 1.5 / f64::EPSILON;
    const INVPIO2: f64 = f64::from_bits(0x3FE4_5F30_6DC9_C883);
    const PIO2_1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
    const PIO2_2: f64 = f64::from_bits(0x3DD0_B461_1A60_0000);
    const PIO2_3: f64 = f64::from_bits(0x3BA3_198A_2E00_0000);
    const PIO2_3T: f64 = f64::from_bits(0x397B_839A_2520_49C1);
    const S1: f64 = f64::from_bits(0xBFC5_5555_5555_5549);
    const S2: f64 = f64::from_bits(0x3F81_1111_1110_F8A6);
    const S3: f64 = f64::from_bits(0xBF2A_01A0_19C1_61D5);
    const S4: f64 = f64::from_bits(0x3EC7_1DE3_57B1_FE7D);
    const S5: f64 = f64::from_bits(0xBE5A_E5E6_8A2B_9CEB);
    const S6: f64 = f64::from_bits(0x3DE5_D93A_5ACF_D57C);
    const C1: f64 = f64::from_bits(0x3FA5_5555_5555_554C);
    const C2: f64 = f64::from_bits(0xBF56_C16C_16C1_5177);
    const C3: f64 = f64::from_bits(0x3EFA_01A0_19CB_1590);
    const C4: f64 = f64::from_bits(0xBE92_7E4F_809C_52AD);
    const C5: f64 = f64::from_bits(0x3E21_EE9E_BDB4_B1C4);
    const C6: f64 = f64::from_bits(0xBDA8_FAE9_BE88_38D4);

    // x = q π/2 + (y0 + y1), |y0 + y1| <= π/4; q mod 4 read off the rounding sum's low bits.
    let big = x * INVPIO2 + TOINT;
    let q = big.to_bits() & 3;
    let f = big - TOINT;
    // π/2 = PIO2_1 + PIO2_2 + PIO2_3 + PIO2_3T, the first three short enough that their products
    // with |f| < 2^20 are exact. musl's medium-range rounds, all taken, with the rounding error d2
    // of round 2 carried into round 3 (musl drops it because it only runs round 3 when round 2
    // was exact).
    let t = x - f * PIO2_1;
    let a = f * PIO2_2;
    let r = t - a;
    let d2 = (t - r) - a;
    let b = f * PIO2_3;
    let r3 = r - b;
    let d3 = (r - r3) - b;
    let w = f * PIO2_3T - (d3 + d2);
    let y0 = r3 - w;
    let y1 = (r3 - y0) - w;

    // Kernels on [-π/4, π/4] (musl's __sin with iy = 1 and __cos).
    let z = y0 * y0;
    let zz = z * z;
    let rs = S2 + z * (S3 + z * S4) + z * zz * (S5 + z * S6);
    let v = z * y0;
    let ks = y0 - ((z * (0.5 * y1 - v * rs) - y1) - v * S1);
    let rc = z * (C1 + z * (C2 + z * C3)) + zz * zz * (C4 + z * (C5 + z * C6));
    let hz = 0.5 * z;
    let one_minus = 1.0 - hz;
    let kc = one_minus + (((1.0 - one_minus) - hz) + (z * rc - y0 * y1));

    let (s, c) = if q & 1 == 0 { (ks, kc) } else { (kc, ks) };
    let s = if q & 2 == 0 { s } else { -s };
    let c = if (q + 1) & 2 == 0 { c } else { -c };
    (s, c)
}

/// One run of the arm: its state and preallocated scratch buffers.
#[derive(Debug, Clone)]
pub struct ArmEpisode<'a> {
    env: &'a RedundantArm,
    theta: Vec<f64>,
    omega: Vec<f64>,
    next: Vec<f64>,
    acc: Vec<f64>,
    /// Joint points of `theta`, x and y.
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// Joint points of the candidate `next`.
    next_xs: Vec<f64>,
    next_ys: Vec<f64>,
    ts: usize,
    violation: Option<Violation>,
}

impl ArmEpisode<'_> {
    /// Joint angles.
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }

    /// Joint speeds.
    pub fn omega(&self) -> &[f64] {
        &self.omega
    }

    /// Steps taken since reset.
    pub fn ts(&self) -> usize {
        self.ts
    }

    /// Joint points of the current state (base first, end effector last).
    pub fn points(&self) -> Vec<[f64; 2]> {
        self.xs.iter().zip(&self.ys).map(|(&x, &y)| [x, y]).collect()
    }

    /// The end effector of the current state.
    pub fn end_effector(&self) -> [f64; 2] {
        let n = self.env.n;
        [self.xs[n], self.ys[n]]
    }

    /// The check that ended the episode, if an illegal move did.
    pub fn violation(&self) -> Option<Violation> {
        self.violation
    }

    /// Sets the state directly (angles, speeds, step counter) and writes its observation.
    ///
    /// # Panics
    /// If a slice has the wrong length.
    pub fn set_state(&mut self, theta: &[f64], omega: &[f64], ts: usize, obs: &mut [f64]) {
        self.theta.copy_from_slice(theta);
        self.omega.copy_from_slice(omega);
        self.ts = ts;
        self.violation = None;
        self.env.fk(&self.theta, &mut self.xs, &mut self.ys);
        self.observe(obs);
    }

    /// [`Episode::step`] compiled for the baseline target.
    pub(crate) fn step_portable(&mut self, action: &[f64], obs: &mut [f64]) -> bool {
        self.step_impl(action, obs)
    }

    /// [`Episode::step`] compiled with AVX2, which widens the vectorised loops (sines, checks).
    /// Only IEEE add, sub, mul, div, sqrt and comparisons are involved, never a fused
    /// multiply-add, so the results are bit-identical to [`Self::step_portable`] (tested).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2(&mut self, action: &[f64], obs: &mut [f64]) -> bool {
        self.step_impl(action, obs)
    }

    /// The step itself, inlined into both [`Self::step_portable`] and the AVX2 build.
    #[inline(always)]
    fn step_impl(&mut self, action: &[f64], obs: &mut [f64]) -> bool {
        let env = self.env;
        let n = env.n;
        assert_eq!(action.len(), n, "action length");
        const DT2: f64 = DT * DT;
        for (c, a) in self.acc.iter_mut().zip(action) {
            *c = (a.clamp(-1.0, 1.0) / 2.0) * DT2;
        }
        let mut illegal = false;
        for _ in 0..SUBSTEPS {
            for (((nx, t), w), c) in self
                .next
                .iter_mut()
                .zip(&self.theta)
                .zip(&self.omega)
                .zip(&self.acc)
            {
                *nx = (t + w * DT + c).clamp(-JOINT_LIMIT, JOINT_LIMIT);
            }
            env.fk(&self.next, &mut self.next_xs, &mut self.next_ys);
            let v = env.check(
                self.end_effector(),
                &self.next_xs,
                &self.next_ys,
                self.omega[n - 1],
            );
            if v.is_some() {
                self.violation = v;
                illegal = true;
                break;
            }
            for ((w, t), nx) in self.omega.iter_mut().zip(&self.theta).zip(&self.next) {
                *w = (nx - t) / DT;
            }
            std::mem::swap(&mut self.theta, &mut self.next);
            std::mem::swap(&mut self.xs, &mut self.next_xs);
            std::mem::swap(&mut self.ys, &mut self.next_ys);
        }
        self.ts += 1;
        self.observe(obs);
        illegal || self.ts >= HORIZON
    }

    #[inline(always)]
    fn observe(&self, obs: &mut [f64]) {
        let n = self.env.n;
        debug_assert_eq!(obs.len(), n + 2);
        for (o, t) in obs.iter_mut().zip(&self.theta) {
            *o = t / PI;
        }
        obs[n] = self.xs[n];
        obs[n + 1] = self.ys[n];
    }
}

impl Episode for ArmEpisode<'_> {
    fn reset(&mut self, obs: &mut [f64]) {
        self.theta.copy_from_slice(&self.env.reset_theta);
        self.omega.fill(0.0);
        self.ts = 0;
        self.violation = None;
        self.env.fk(&self.theta, &mut self.xs, &mut self.ys);
        self.observe(obs);
    }

    fn step(&mut self, action: &[f64], obs: &mut [f64]) -> bool {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { self.step_avx2(action, obs) };
        }
        self.step_portable(action, obs)
    }
}

impl Env for RedundantArm {
    /// The legality checks on the predicted joint angles (`theta = obs * pi`): arena, walls and
    /// self-collision exactly; the speed check with the last joint's speed estimated from the two
    /// observations (the observation holds no speeds).
    fn predicted_end(&self, prev: &[f64], next: &[f64]) -> Option<super::End> {
        let n = self.n;
        if next.iter().any(|x| !x.is_finite()) {
            return Some(super::End::Refused);
        }
        let omega_last = (next[n - 1] - prev[n - 1]) * std::f64::consts::PI / (2.0 * DT);
        self.with_obs_points(next, |xs, ys| {
            self.check([prev[n], prev[n + 1]], xs, ys, omega_last)
                .map(|_| super::End::Refused)
        })
    }
    /// The end effector becomes the forward kinematics of the predicted joint angles.
    fn project_predicted(&self, obs: &mut [f64]) {
        let n = self.n;
        let (x, y) = self.with_obs_points(obs, |xs, ys| (xs[n], ys[n]));
        (obs[n], obs[n + 1]) = (x, y);
    }
    fn layout(&self) -> Option<super::Layout> {
        Some(super::Layout::Arm(super::layout::ArmLayout {
            joints: self.n,
            base: BASE,
            reach: self.seg * self.n as f64,
            arena: [[0.0, 1.0], [0.0, 1.0]],
            walls: self.rects.clone(),
        }))
    }
    /// The joint points of `theta = obs * pi`.
    fn body_points(&self, obs: &[f64]) -> Vec<[f64; 2]> {
        self.with_obs_points(obs, |xs, ys| xs.iter().zip(ys).map(|(&x, &y)| [x, y]).collect())
    }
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
        HORIZON
    }
    fn bd_bounds(&self) -> &[[f64; 2]] {
        &self.bounds
    }
    fn descriptor(&self, final_obs: &[f64], bd: &mut [f64]) {
        bd.copy_from_slice(&final_obs[self.n..self.n + 2]);
    }
    fn episode(&self) -> Box<dyn Episode + '_> {
        Box::new(self.arm_episode())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::Env;
    use rand::{RngExt, SeedableRng};

    const N: usize = 20;

    /// Golden constants printed by `python3 tools/arm_reference.py` (a plain numpy reading of the
    /// spec, independent of this file). numpy's and Rust's libm may differ in the last ulp.
    const RESET_OBS: [f64; 22] = [
        0.2,
        0.19210526315789475,
        0.18421052631578946,
        0.1763157894736842,
        0.16842105263157892,
        0.16052631578947368,
        0.15263157894736842,
        0.14473684210526316,
        0.1368421052631579,
        0.12894736842105262,
        0.12105263157894736,
        0.11315789473684211,
        0.10526315789473684,
        0.09736842105263158,
        0.08947368421052632,
        0.08157894736842106,
        0.07368421052631578,
        0.06578947368421052,
        0.05789473684210525,
        0.05,
        0.3064724108333821,
        0.6917421355612724,
    ];
    /// After one step from reset with `a_i = 1.5 sin(1.7 i + 0.3)` (clipped to [-1, 1]).
    const STEP_OBS: [f64; 22] = [
        0.20002116507575315,
        0.19215300964082233,
        0.18417257959740507,
        0.17626804299075666,
        0.1684687991145065,
        0.1605682073976203,
        0.15258383246444088,
        0.1447111858228005,
        0.13688985174608545,
        0.12895508570793246,
        0.1210048850960198,
        0.11316862890129072,
        0.1053109043776644,
        0.09733994822417621,
        0.08942593772759876,
        0.081623268162149,
        0.07373195700924334,
        0.06574172720128295,
        0.0578594038960155,
        0.05004774648292756,
        0.3064498655937623,
        0.6917214750171374,
    ];
    const STEP_OMEGA: [f64; 20] = [
        0.004432803099918559,
        0.009999999999998899,
        -0.0079475421136177,
        -0.009999999999998899,
        0.009999999999998899,
        0.008773757893365541,
        -0.009999999999998899,
        -0.005373439233546939,
        0.009999999999998899,
        0.0016163047844908185,
        -0.009999999999998899,
        0.0022481581449462773,
        0.009999999999998899,
        -0.005963335246816914,
        -0.009999999999998899,
        0.00928252533179963,
        0.009999999999998899,
        -0.009999999999998899,
        -0.0074001149243496656,
        0.009999999999998899,
    ];

    fn close(got: &[f64], want: &[f64], tol: f64) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= tol, "[{i}] {g} vs {w} (diff {:e})", g - w);
        }
    }

    /// The naive reading uses libm's sin and cos, the arm its own (within 1 ulp): angles must
    /// agree exactly (they never go through a sine), end-effector coordinates to rounding.
    fn same_obs(got: &[f64], want: &[f64]) {
        let n = got.len() - 2;
        assert_eq!(&got[..n], &want[..n], "angles");
        close(&got[n..], &want[n..], 1e-14);
    }

    /// A deliberately naive reading of the spec: allocating, a stable sort, one function per rule.
    mod naive {
        use std::f64::consts::PI;

        pub struct State {
            pub theta: Vec<f64>,
            pub omega: Vec<f64>,
            pub ts: usize,
        }

        pub fn points(theta: &[f64]) -> Vec<(f64, f64)> {
            let l = 1.0 / theta.len() as f64;
            let mut p = vec![(0.5, 0.5)];
            let mut cum = 0.0;
            for t in theta {
                cum += t;
                let phi = PI / 2.0 + cum;
                let last = *p.last().unwrap();
                p.push((last.0 + l * phi.cos(), last.1 + l * phi.sin()));
            }
            p
        }

        pub fn legal(s: &State, next: &[f64], walls: bool) -> bool {
            let n = next.len();
            let r = 0.95 * (1.0 / n as f64);
            let (cur, new) = (points(&s.theta), points(next));
            let (a, b) = (cur[n], new[n]);
            let dist = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
            if dist / 2.0 + s.omega[n - 1] > 1.0 {
                return false;
            }
            if new
                .iter()
                .any(|p| p.0 < 0.0 || p.0 >= 1.0 || p.1 < 0.0 || p.1 >= 1.0)
            {
                return false;
            }
            if walls {
                for w in super::WALLS {
                    for p in &new {
                        if w[0] < p.0 && p.0 < w[0] + w[2] && w[1] < p.1 && p.1 < w[1] + w[3] {
                            return false;
                        }
                    }
                }
            }
            !collides(new, r)
        }

        pub fn collides(mut pts: Vec<(f64, f64)>, r: f64) -> bool {
            pts.sort_by(|p, q| p.0.partial_cmp(&q.0).unwrap());
            for i in 0..pts.len() {
                for j in i + 1..pts.len() {
                    let dx = (pts[i].0 - pts[j].0).abs();
                    if dx > r {
                        break;
                    }
                    if dx + (pts[i].1 - pts[j].1).abs() < r {
                        return true;
                    }
                }
            }
            false
        }

        /// One env step; returns (observation, done).
        pub fn step(s: &mut State, action: &[f64], walls: bool) -> (Vec<f64>, bool) {
            let n = s.theta.len();
            let lim = PI - PI / 6.0;
            let mut illegal = false;
            for _ in 0..2 {
                let next: Vec<f64> = (0..n)
                    .map(|i| {
                        let a = action[i].clamp(-1.0, 1.0);
                        (s.theta[i] + s.omega[i] * 0.01 + (a / 2.0) * (0.01 * 0.01)).clamp(-lim, lim)
                    })
                    .collect();
                if !legal(s, &next, walls) {
                    illegal = true;
                    break;
                }
                s.omega = (0..n).map(|i| (next[i] - s.theta[i]) / 0.01).collect();
                s.theta = next;
            }
            s.ts += 1;
            (observe(s), illegal || s.ts >= 250)
        }

        pub fn observe(s: &State) -> Vec<f64> {
            let ee = *points(&s.theta).last().unwrap();
            let mut o: Vec<f64> = s.theta.iter().map(|t| t / PI).collect();
            o.extend([ee.0, ee.1]);
            o
        }
    }

    /// Sets `(theta, omega)` on a fresh episode, steps once with `action`, returns
    /// (done, obs after, obs of the state that was set, episode).
    fn step_from<'a>(
        env: &'a RedundantArm,
        theta: &[f64],
        omega: &[f64],
        action: &[f64],
    ) -> (bool, Vec<f64>, Vec<f64>, ArmEpisode<'a>) {
        let mut ep = env.arm_episode();
        let mut before = vec![0.0; env.obs_dim()];
        ep.set_state(theta, omega, 0, &mut before);
        let mut after = vec![f64::NAN; env.obs_dim()];
        let done = ep.step(action, &mut after);
        (done, after, before, ep)
    }

    /// `theta = [d, c, c, ..., c]`, `omega = [w/20; 19] ++ [0]`: the family the illegal cases were
    /// found in (tools/arm_reference.py; each case fails exactly one check, by a margin > 1e-3).
    fn family(d: f64, c: f64, w: f64) -> (Vec<f64>, Vec<f64>) {
        let mut theta = vec![c; N];
        theta[0] = d;
        let mut omega = vec![w / 20.0; N];
        omega[N - 1] = 0.0;
        (theta, omega)
    }

    /// Distance in ulps between two finite doubles of the same sign (or both near 0).
    fn ulps(a: f64, b: f64) -> u64 {
        let key = |v: f64| {
            let i = v.to_bits() as i64;
            if i < 0 { i64::MIN - i } else { i }
        };
        key(a).abs_diff(key(b))
    }

    #[test]
    fn sin_cos_is_within_one_ulp_of_libm() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut xs: Vec<f64> = (0..2_000_000).map(|_| rng.random_range(-60.0..60.0)).collect();
        xs.extend((0..200_000).map(|_| rng.random_range(-1e6..1e6)));
        xs.extend((0..100_000).map(|_| rng.random_range(-1e-3..1e-3)));
        // Near and at multiples of π/2, where the reduction cancels, and other edge values.
        for k in -40..=40 {
            let m = k as f64 * FRAC_PI_2;
            let mut v = m;
            for _ in 0..20 {
                xs.extend([v, -v]);
                v = f64::from_bits(v.to_bits() + 1);
            }
            xs.extend([FRAC_PI_2 + k as f64 * 1e-300, m + 1e-9, m - 1e-12]);
        }
        xs.extend([
            0.0,
            -0.0,
            1e-310,
            -1e-310,
            f64::MIN_POSITIVE,
            1e6,
            -1e6,
            PI,
            FRAC_PI_2,
            std::f64::consts::FRAC_PI_4,
        ]);
        let mut equal = 0;
        for &x in &xs {
            let (s, c) = sin_cos(x);
            let (ws, wc) = x.sin_cos();
            // Values within 1e-300 of zero compare by absolute error.
            let us = if ws.abs() < 1e-290 {
                ((s - ws).abs() > 1e-300) as u64
            } else {
                ulps(s, ws)
            };
            let uc = if wc.abs() < 1e-290 {
                ((c - wc).abs() > 1e-300) as u64
            } else {
                ulps(c, wc)
            };
            equal += (us == 0 && uc == 0) as usize;
            assert!(
                us <= 1 && uc <= 1,
                "x = {x:e}: sin {s:e} vs {ws:e} ({us}), cos {c:e} vs {wc:e} ({uc})"
            );
        }
        assert!(equal as f64 > 0.9 * xs.len() as f64, "{equal} of {}", xs.len());
        // NaN and infinities give NaN, as libm.
        for v in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (mut s, mut c) = ([0.0], [0.0]);
            sin_cos_all(&[v], &mut s, &mut c);
            assert!(s[0].is_nan() && c[0].is_nan());
        }
        // Beyond 1e6 the angles go to libm.
        let (mut s, mut c) = ([0.0; 2], [0.0; 2]);
        sin_cos_all(&[1e7, 1.0], &mut s, &mut c);
        assert_eq!((s, c), ([1e7f64.sin(), 1f64.sin()], [1e7f64.cos(), 1f64.cos()]));
    }

    #[test]
    fn reset_observation() {
        let env = RedundantArm::new(N, true);
        let mut obs = vec![f64::NAN; 22];
        env.episode().reset(&mut obs);
        close(&obs, &RESET_OBS, 1e-15);
        // numpy linspace: i * step + start with step = (stop - start)/(n - 1), last = stop.
        let (start, stop) = (4.0 * PI / 20.0, PI / 20.0);
        for (i, t) in env.reset_angles().iter().enumerate() {
            let want = if i == N - 1 {
                stop
            } else {
                i as f64 * ((stop - start) / 19.0) + start
            };
            assert_eq!(*t, want, "theta[{i}]");
        }
        let s = naive::State {
            theta: env.reset_angles().to_vec(),
            omega: vec![0.0; N],
            ts: 0,
        };
        same_obs(&obs, &naive::observe(&s));
        assert_eq!(env.name(), "redundant_arm");
        assert_eq!(RedundantArm::new(N, false).name(), "redundant_arm_no_walls");
        assert_eq!((env.obs_dim(), env.act_dim(), env.horizon()), (22, 20, 250));
    }

    #[test]
    fn one_legal_step() {
        let env = RedundantArm::new(N, true);
        let action: Vec<f64> = (0..N).map(|i| (1.7 * i as f64 + 0.3).sin() * 1.5).collect();
        assert!(action.iter().any(|a| a.abs() > 1.0), "exercises the action clip");
        let mut ep = env.arm_episode();
        let mut obs = vec![0.0; 22];
        ep.reset(&mut obs);
        let done = ep.step(&action, &mut obs);
        assert!(!done);
        assert_eq!(ep.violation(), None);
        assert_eq!(ep.ts(), 1);
        close(&obs, &STEP_OBS, 1e-15);
        close(ep.omega(), &STEP_OMEGA, 1e-13);
        let mut s = naive::State {
            theta: env.reset_angles().to_vec(),
            omega: vec![0.0; N],
            ts: 0,
        };
        let (want, want_done) = naive::step(&mut s, &action, true);
        assert_eq!(done, want_done);
        same_obs(&obs, &want);
        assert_eq!(ep.omega(), &s.omega[..]);
    }

    #[test]
    fn speed_violation_on_the_second_substep_keeps_the_first() {
        // From reset, ω[n-1] = 0.998 and a[n-1] = 1: substep 1 is legal (0.998 + |ΔEE|/2 < 1) and
        // raises ω[n-1] to 0.998 + 0.5·0.01 = 1.003, so substep 2 breaks the speed limit.
        let env = RedundantArm::new(N, true);
        let mut omega = vec![0.0; N];
        omega[N - 1] = 0.998;
        let mut action = vec![0.0; N];
        action[N - 1] = 1.0;
        let (done, obs, _, ep) = step_from(&env, env.reset_angles(), &omega, &action);
        assert!(done);
        assert_eq!(ep.violation(), Some(Violation::Speed));
        assert_eq!(ep.ts(), 1);
        // The recorded state is the one after substep 1: only the last joint moved,
        // by 0.998·0.01 + 0.5·1e-4.
        let mut want = RESET_OBS;
        want[19] = 0.053192648158423415;
        want[20] = 0.30647492583479774;
        want[21] = 0.6912406439697888;
        close(&obs, &want, 1e-15);
        let moved = env.reset_angles()[N - 1] + 0.998 * 0.01 + 0.5 * 1e-4;
        assert_eq!(ep.theta()[N - 1], moved);
        assert!((ep.omega()[N - 1] - 1.003).abs() < 1e-12);
    }

    #[test]
    fn speed_violation_on_the_first_substep_keeps_the_state() {
        let env = RedundantArm::new(N, true);
        let mut omega = vec![0.0; N];
        omega[N - 1] = 1.0; // 1 + |ΔEE|/2 > 1 as soon as the last joint moves
        let (done, obs, before, ep) = step_from(&env, env.reset_angles(), &omega, &[0.0; N]);
        assert!(done);
        assert_eq!(ep.violation(), Some(Violation::Speed));
        assert_eq!(obs, before);
        close(&obs, &RESET_OBS, 1e-15);
        assert_eq!(ep.omega(), &omega[..], "the speeds are not touched either");
    }

    #[test]
    fn the_last_joint_speed_is_signed() {
        // ω[n-1] = -1: |ΔEE|/2 - 1 < 1 is legal; an |ω| reading would reject it.
        let env = RedundantArm::new(N, true);
        let mut omega = vec![0.0; N];
        omega[N - 1] = -1.0;
        let (done, _, _, ep) = step_from(&env, env.reset_angles(), &omega, &[0.0; N]);
        assert!(!done);
        assert_eq!(ep.violation(), None);
        assert_eq!(ep.ts(), 1);
    }

    #[test]
    fn arena_violation() {
        // A gently curled arm whose tip is 6e-4 inside the arena, swung outwards.
        let env = RedundantArm::new(N, true);
        let (theta, omega) = family(0.0, 0.2, -5.0);
        let (done, obs, before, ep) = step_from(&env, &theta, &omega, &[0.0; N]);
        assert!(done);
        assert_eq!(ep.violation(), Some(Violation::Arena));
        assert_eq!(obs, before, "the last legal state is recorded");
        assert_eq!(ep.theta(), &theta[..]);
        assert_eq!(ep.ts(), 1);
        // And the naive reading agrees.
        let mut s = naive::State {
            theta: theta.clone(),
            omega: omega.clone(),
            ts: 0,
        };
        let (want, want_done) = naive::step(&mut s, &[0.0; N], true);
        assert!(want_done);
        same_obs(&obs, &want);
    }

    #[test]
    fn wall_violation_and_no_walls_accepts_it() {
        let (theta, omega) = family(-3.1, 0.24, -5.0);
        let env = RedundantArm::new(N, true);
        let (done, obs, before, ep) = step_from(&env, &theta, &omega, &[0.0; N]);
        assert!(done);
        assert_eq!(ep.violation(), Some(Violation::Wall));
        assert_eq!(obs, before);
        assert_eq!(ep.ts(), 1);
        // A joint point of the rejected candidate is strictly inside a wall.
        let next: Vec<f64> = theta.iter().zip(&omega).map(|(t, w)| t + w * DT).collect();
        let mut pts = vec![[0.0; 2]; N + 1];
        env.forward_kinematics(&next, &mut pts);
        assert!(pts.iter().any(|p| {
            WALLS
                .iter()
                .any(|w| w[0] < p[0] && p[0] < w[0] + w[2] && w[1] < p[1] && p[1] < w[1] + w[3])
        }));

        let open = RedundantArm::new(N, false);
        let (done, obs, before, ep) = step_from(&open, &theta, &omega, &[0.0; N]);
        assert!(!done, "no walls: the same move is legal");
        assert_eq!(ep.violation(), None);
        assert_ne!(obs, before);
    }

    #[test]
    fn self_collision_violation() {
        // A curl whose tip is 5e-3 (L1) outside the collision radius of the arm, curled further.
        let env = RedundantArm::new(N, true);
        let (theta, omega) = family(-1.4, 0.3, 3.0);
        let (done, obs, before, ep) = step_from(&env, &theta, &omega, &[0.0; N]);
        assert!(done);
        assert_eq!(ep.violation(), Some(Violation::SelfCollision));
        assert_eq!(obs, before);
        assert_eq!(ep.ts(), 1);
        let open = RedundantArm::new(N, false);
        let (_, _, _, ep) = step_from(&open, &theta, &omega, &[0.0; N]);
        assert_eq!(ep.violation(), Some(Violation::SelfCollision));
    }

    #[test]
    fn horizon_ends_at_250() {
        let env = RedundantArm::new(N, true);
        let mut ep = env.episode();
        let mut obs = vec![0.0; 22];
        ep.reset(&mut obs);
        for t in 1..=250 {
            let done = ep.step(&[0.0; N], &mut obs);
            assert_eq!(done, t == 250, "step {t}");
        }
        // Zero action from rest: the arm never moves.
        close(&obs, &RESET_OBS, 1e-15);
    }

    #[test]
    fn scan_matches_a_stable_sort_with_ties() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let r = 0.95 / 20.0;
        let (mut hits, mut misses) = (0, 0);
        for _ in 0..20_000 {
            // Coarse grids make many exact ties in x (and in L1 distance).
            let pts: Vec<[f64; 2]> = (0..21)
                .map(|_| {
                    [
                        rng.random_range(0..30) as f64 / 40.0,
                        rng.random_range(0..30) as f64 / 40.0,
                    ]
                })
                .collect();
            let (xs, ys): (Vec<f64>, Vec<f64>) = pts.iter().map(|p| (p[0], p[1])).unzip();
            let got = self_collides(&xs, &ys, r);
            let want = naive::collides(pts.iter().map(|p| (p[0], p[1])).collect(), r);
            assert_eq!(got, want, "{pts:?}");
            if got { hits += 1 } else { misses += 1 }
        }
        assert!(hits > 1000 && misses > 1000, "{hits} / {misses}");
    }

    #[test]
    fn random_episodes_match_the_naive_reading() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(3);
        let mut reasons = std::collections::HashSet::new();
        for (k, walls) in [(0, true), (1, false), (2, true), (3, true)] {
            let env = RedundantArm::new(N, walls);
            for e in 0..40 {
                let mut ep = env.arm_episode();
                let mut obs = vec![0.0; 22];
                ep.reset(&mut obs);
                let mut s = naive::State {
                    theta: env.reset_angles().to_vec(),
                    omega: vec![0.0; N],
                    ts: 0,
                };
                let scale = [1.5, 1.0, 40.0, 400.0][k];
                let mut a = vec![0.0; N];
                for t in 0.. {
                    if t % 5 == 0 {
                        a.iter_mut()
                            .for_each(|x| *x = scale * rng.random_range(-1.0..1.0));
                    }
                    let done = ep.step(&a, &mut obs);
                    let (want, want_done) = naive::step(&mut s, &a, walls);
                    assert_eq!(done, want_done, "walls {walls} ep {e} step {t}");
                    same_obs(&obs, &want);
                    assert_eq!(ep.ts(), s.ts);
                    if done {
                        reasons.insert(ep.violation());
                        break;
                    }
                }
            }
        }
        // Holding one action from rest for many steps drives joints far: every ending shows up.
        assert!(reasons.contains(&None), "{reasons:?}");
        assert!(reasons.len() >= 3, "{reasons:?}");
    }

    #[test]
    fn dispatched_step_is_bit_identical_to_the_portable_build() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(21);
        for walls in [true, false] {
            let env = RedundantArm::new(N, walls);
            for _ in 0..30 {
                let (mut fast, mut slow) = (env.arm_episode(), env.arm_episode());
                let (mut of, mut os) = ([0.0; 22], [0.0; 22]);
                fast.reset(&mut of);
                slow.reset(&mut os);
                let scale = rng.random_range(0.5..100.0);
                loop {
                    let a: Vec<f64> = (0..N).map(|_| scale * rng.random_range(-1.0..1.0)).collect();
                    let (df, ds) = (fast.step(&a, &mut of), slow.step_portable(&a, &mut os));
                    assert_eq!(df, ds);
                    assert_eq!(of.map(f64::to_bits), os.map(f64::to_bits));
                    assert_eq!(fast.omega(), slow.omega());
                    if df {
                        assert_eq!(fast.violation(), slow.violation());
                        break;
                    }
                }
            }
        }
    }

    #[test]
    fn nan_actions_end_the_episode_without_poisoning_the_state() {
        let env = RedundantArm::new(N, true);
        let mut ep = env.arm_episode();
        let mut obs = vec![0.0; 22];
        ep.reset(&mut obs);
        let mut a = vec![0.0; N];
        a[3] = f64::NAN;
        assert!(ep.step(&a, &mut obs));
        assert_eq!(ep.violation(), Some(Violation::Arena));
        close(&obs, &RESET_OBS, 1e-15);
    }

    #[test]
    fn registry_builds_other_sizes() {
        let env = crate::env::make("redundant_arm:7").unwrap();
        assert_eq!((env.obs_dim(), env.act_dim()), (9, 7));
        let mut obs = vec![0.0; 9];
        let mut ep = env.episode();
        ep.reset(&mut obs);
        assert!((obs[0] - 4.0 / 7.0).abs() < 1e-15 && obs[6] == (PI / 7.0) / PI);
        // With 7 joints the reset spiral turns 2.5π over a shorter arm: it is already folded onto
        // itself, so the first move is a self-collision (the spec's geometry, not a bug here).
        let done = ep.step(&[0.1; 7], &mut obs);
        let arm = RedundantArm::new(7, true);
        let mut s = naive::State {
            theta: arm.reset_angles().to_vec(),
            omega: vec![0.0; 7],
            ts: 0,
        };
        let (want, want_done) = naive::step(&mut s, &[0.1; 7], true);
        assert_eq!(done, want_done);
        same_obs(&obs, &want);
        let mut ep = arm.arm_episode();
        ep.reset(&mut [0.0; 9]);
        assert!(ep.step(&[0.1; 7], &mut [0.0; 9]));
        assert_eq!(ep.violation(), Some(Violation::SelfCollision));
    }

    #[test]
    fn projection_recomputes_the_end_effector_from_the_angles() {
        let arm = RedundantArm::new(N, true);
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut obs = vec![0.0; N + 2];
        let mut ep = arm.arm_episode();
        ep.reset(&mut obs);
        // A real observation is already consistent.
        let mut p = obs.clone();
        arm.project_predicted(&mut p);
        close(&p, &obs, 1e-15);
        // A prediction with drifted angles and an unrelated end effector.
        for x in &mut p[..N] {
            *x += rng.random_range(-0.05..0.05);
        }
        (p[N], p[N + 1]) = (0.1, 0.9);
        let theta: Vec<f64> = p[..N].iter().map(|o| o * PI).collect();
        let mut points = vec![[0.0; 2]; N + 1];
        arm.forward_kinematics(&theta, &mut points);
        let before = p[..N].to_vec();
        arm.project_predicted(&mut p);
        assert_eq!(p[..N], before[..], "the angles are kept");
        assert_eq!([p[N], p[N + 1]], points[N]);
    }
}

#[cfg(test)]
mod speed {
    use super::*;
    use crate::policy::{Controller, PARAM_BOUNDS, rollout::run_episode};
    use rand::{RngExt, SeedableRng};

    /// CPU time of this thread (Linux: `/proc/thread-self/schedstat`, nanoseconds on CPU), so that
    /// the number does not depend on how busy the machine is.
    fn thread_cpu_seconds() -> Option<f64> {
        let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
        Some(s.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
    }

    /// Throughput on one core, closed loop with random controllers (controller eval included):
    /// `cargo test --release --lib arm_steps_per_second -- --ignored --nocapture`.
    #[test]
    #[ignore = "benchmark"]
    fn arm_steps_per_second() {
        for walls in [true, false] {
            let env = RedundantArm::new(20, walls);
            let ctrl = Controller::new(env.obs_dim(), env.act_dim());
            let mut rng = rand_pcg::Pcg64::seed_from_u64(1);
            let episodes = 20_000;
            let params: Vec<f64> = (0..episodes * ctrl.n_params())
                .map(|_| rng.random_range(PARAM_BOUNDS[0]..PARAM_BOUNDS[1]))
                .collect();
            let mut states = vec![f64::NAN; 251 * 22];
            let mut actions = vec![f64::NAN; 250 * 20];
            let (start, cpu0) = (std::time::Instant::now(), thread_cpu_seconds());
            let mut steps = 0;
            for p in params.chunks_exact(ctrl.n_params()) {
                steps += run_episode(&env, |_, o, a| ctrl.act(p, o, a), &mut states, &mut actions);
            }
            let secs = start.elapsed().as_secs_f64();
            let cpu = cpu0.map(|c| thread_cpu_seconds().unwrap_or(f64::NAN) - c);
            println!(
                "{}: {steps} steps in {secs:.3} s wall = {:.0} steps/s; {:.0} steps per CPU second \
                 (mean episode {:.1} steps)",
                env.name(),
                steps as f64 / secs,
                cpu.map_or(f64::NAN, |c| steps as f64 / c),
                steps as f64 / episodes as f64
            );
            // Same without the controller: held random actions, every episode to the end, with
            // the dispatched step and with the baseline build of it (same actions), to tell which
            // build fits this CPU.
            let mut ep = env.arm_episode();
            type Step = fn(&mut ArmEpisode, &[f64], &mut [f64]) -> bool;
            let builds: [(&str, Step); 2] = [
                ("dispatched", |e, a, o| e.step(a, o)),
                ("baseline build", |e, a, o| e.step_portable(a, o)),
            ];
            for (name, step) in builds {
                let mut rng = rand_pcg::Pcg64::seed_from_u64(2);
                let mut obs = [0.0; 22];
                let (mut steps, cpu0) = (0usize, thread_cpu_seconds().unwrap_or(f64::NAN));
                for _ in 0..2000 {
                    ep.reset(&mut obs);
                    let a: Vec<f64> = (0..20).map(|_| rng.random_range(-0.05..0.05)).collect();
                    loop {
                        steps += 1;
                        if step(&mut ep, &a, &mut obs) {
                            break;
                        }
                    }
                }
                let cpu = thread_cpu_seconds().unwrap_or(f64::NAN) - cpu0;
                println!(
                    "  env only, held random actions, {name}: {:.0} steps per CPU second",
                    steps as f64 / cpu
                );
            }
        }
    }
}
