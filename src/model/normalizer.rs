//! What the network's inputs and outputs mean: the input is `(s, a)` z-scored per dimension, the
//! target is `s' - s` z-scored per dimension. Statistics are fitted on all the data (before the
//! holdout split, as the study does) and saved with the model.
//!
//! With history (`model.history`), the input is `(s_t, a_t, s_t - s_{t-1}, a_{t-1})` and the
//! target the change of the state's change, `(s_{t+1} - s_t) - (s_t - s_{t-1})`: a state that
//! holds positions but no speeds (the arm) is Markov in two observations, and a second-order
//! system's second difference is what its actions set. At an episode's first step the reset
//! observation stands in for the missing one (`s_{-1} = s_0`, `a_{-1} = 0`), in training, search
//! and prediction errors alike.
//!
//! With a linear part (`model.linear`), the target is measured from a least-squares linear map of
//! the normalised input, fitted in closed form on all the data: the network learns what the
//! linear map misses. A second-order system's second differences are linear in its actions, so
//! the map gets them exactly and extrapolates beyond the data as a network cannot.

use serde::{Deserialize, Serialize};

use crate::data::Transitions;
use crate::{Error, Result};

/// Per-dimension means and standard deviations of inputs `(s, a)` and targets `s' - s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizer {
    pub in_mean: Vec<f64>,
    pub in_std: Vec<f64>,
    pub out_mean: Vec<f64>,
    pub out_std: Vec<f64>,
    /// Inputs and targets with history (see the module documentation).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub history: bool,
    /// The linear part the target is measured from, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub linear: Option<Linear>,
}

/// A linear map from the normalised network input `x` to the (physical) target:
/// `y_j = sum_i x_i w[i][j] + w[in_dim][j]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Linear {
    /// `(in_dim + 1) × obs_dim`, row-major; the last row is the intercept.
    pub w: Vec<f64>,
}

/// With a linear part, the network's target is scaled by at least this share of the spread of
/// what the linear part was fitted to: where the map explains (nearly) everything, the
/// network learns a small residual instead of round-off blown up to unit variance (which it
/// cannot predict, and whose holdout loss would stay >= 0).
const LINEAR_STD_SHARE: f64 = 1e-3;

/// Ridge of the linear part's least squares, relative to the number of rows (each normalised
/// input column has unit variance, so this is 1e-6 of the diagonal): keeps constant columns and
/// collinear ones solvable without moving a well-posed fit.
const RIDGE: f64 = 1e-6;

impl Linear {
    /// Least squares of `y (n × o)` on `[x, 1]` (`x: n × w`, f32 as the network sees it).
    fn fit(x: &[f32], y: &[f64], n: usize, w: usize, o: usize) -> Option<Self> {
        use faer::linalg::solvers::Solve;
        let k = w + 1;
        let xm = faer::Mat::<f64>::from_fn(n, k, |r, i| if i < w { x[r * w + i] as f64 } else { 1.0 });
        let ym = faer::Mat::<f64>::from_fn(n, o, |r, j| y[r * o + j]);
        let mut g = faer::Mat::<f64>::zeros(k, k);
        let mut b = faer::Mat::<f64>::zeros(k, o);
        faer::linalg::matmul::matmul(
            g.as_mut(),
            faer::Accum::Replace,
            xm.transpose(),
            xm.as_ref(),
            1.0,
            faer::Par::Seq,
        );
        faer::linalg::matmul::matmul(
            b.as_mut(),
            faer::Accum::Replace,
            xm.transpose(),
            ym.as_ref(),
            1.0,
            faer::Par::Seq,
        );
        for i in 0..w {
            g[(i, i)] += RIDGE * n as f64;
        }
        let sol = g.llt(faer::Side::Lower).ok()?.solve(&b);
        let w: Vec<f64> = (0..k)
            .flat_map(|i| (0..o).map(move |j| (i, j)))
            .map(|(i, j)| sol[(i, j)])
            .collect();
        w.iter().all(|v| v.is_finite()).then_some(Self { w })
    }

    /// Adds the map of `x` to `dst (obs)`.
    #[inline]
    fn add(&self, x: &[f32], dst: &mut [f64]) {
        let o = dst.len();
        for (i, &xi) in x.iter().enumerate() {
            let xi = xi as f64;
            for (d, &w) in dst.iter_mut().zip(&self.w[i * o..(i + 1) * o]) {
                *d += xi * w;
            }
        }
        for (d, &w) in dst.iter_mut().zip(&self.w[x.len() * o..]) {
            *d += w;
        }
    }
}

/// The step before a row: its observation `s_{t-1}` and action `a_{t-1}`. `None` where there is
/// none (an episode's first step), which stands for `(s_t, 0)`.
pub type Prev<'a> = Option<(&'a [f64], &'a [f64])>;

/// Mean and sample standard deviation (N − 1, like `torch.std`) of column `j` of a row-major
/// matrix produced by `get(row, j)`; a std below `floor` becomes 1.
fn column_stats(n: usize, dim: usize, floor: f64, get: impl Fn(usize, usize) -> f64) -> (Vec<f64>, Vec<f64>) {
    let mut mean = vec![0.0; dim];
    let mut std = vec![0.0; dim];
    for j in 0..dim {
        let m = (0..n).map(|i| get(i, j)).sum::<f64>() / n as f64;
        let ss = (0..n).map(|i| (get(i, j) - m).powi(2)).sum::<f64>();
        let s = if n > 1 { (ss / (n - 1) as f64).sqrt() } else { 0.0 };
        mean[j] = m;
        std[j] = if s < floor { 1.0 } else { s };
    }
    (mean, std)
}

impl Normalizer {
    /// Fits the statistics on every transition of `data` (which must be finite and non-empty),
    /// with history or without, with a linear part or without.
    pub fn fit(data: &Transitions, std_floor: f64, history: bool, linear: bool) -> Self {
        let (o, a, n) = (data.obs_dim, data.act_dim, data.len());
        let prev = if history { data.previous_rows() } else { vec![] };
        // s_{t-1}[j] of row i (s_t where an episode starts), a_{t-1}[j] (0 there).
        let ps = |i: usize, j: usize| prev[i].map_or(data.obs[i * o + j], |p| data.obs[p * o + j]);
        let pa = |i: usize, j: usize| prev[i].map_or(0.0, |p| data.act[p * a + j]);
        let width = if history { 2 * (o + a) } else { o + a };
        let (in_mean, in_std) = column_stats(n, width, std_floor, |i, j| {
            if j < o {
                data.obs[i * o + j]
            } else if j < o + a {
                data.act[i * a + j - o]
            } else if j < 2 * o + a {
                data.obs[i * o + j - o - a] - ps(i, j - o - a)
            } else {
                pa(i, j - 2 * o - a)
            }
        });
        // The target before the linear part: s' - s, less the last change with history.
        let y: Vec<f64> = (0..n * o)
            .map(|k| {
                let (i, j) = (k / o, k % o);
                let d = data.next_obs[k] - data.obs[k];
                if history { d - (data.obs[k] - ps(i, j)) } else { d }
            })
            .collect();
        let mut norm = Self {
            in_mean,
            in_std,
            out_mean: vec![0.0; o],
            out_std: vec![1.0; o],
            history,
            linear: None,
        };
        let (_, raw_std) = column_stats(n, o, std_floor, |i, j| y[i * o + j]);
        let mut resid = y;
        if linear {
            let mut x = vec![0.0f32; n * width];
            let mut pre = vec![0.0; o];
            for i in 0..n {
                let p = prev
                    .get(i)
                    .copied()
                    .flatten()
                    .map(|p| (&data.obs[p * o..(p + 1) * o], &data.act[p * a..(p + 1) * a]));
                norm.input(
                    &data.obs[i * o..(i + 1) * o],
                    &data.act[i * a..(i + 1) * a],
                    p,
                    &mut x[i * width..(i + 1) * width],
                );
            }
            norm.linear = Linear::fit(&x, &resid, n, width, o);
            if let Some(l) = &norm.linear {
                for i in 0..n {
                    pre.fill(0.0);
                    l.add(&x[i * width..(i + 1) * width], &mut pre);
                    for (r, p) in resid[i * o..(i + 1) * o].iter_mut().zip(&pre) {
                        *r -= p;
                    }
                }
            }
        }
        let (out_mean, mut out_std) = column_stats(n, o, std_floor, |i, j| resid[i * o + j]);
        if norm.linear.is_some() {
            for (s, r) in out_std.iter_mut().zip(&raw_std) {
                *s = s.max(LINEAR_STD_SHARE * r);
            }
        }
        norm.out_mean = out_mean;
        norm.out_std = out_std;
        norm
    }

    /// Input width of the network: `obs + act`, twice that with history.
    pub fn in_dim(&self) -> usize {
        self.in_mean.len()
    }

    /// Refuses statistics that overflowed (values like ±1e200 square to infinity): the error
    /// names the column, so training fails instead of writing a model nothing can load.
    pub fn check_finite(&self) -> Result<()> {
        let o = self.out_mean.len();
        let a = self.in_mean.len() / (1 + usize::from(self.history)) - o;
        let col = |j: usize| {
            if j < o {
                format!("obs column {j}")
            } else if j < o + a {
                format!("act column {}", j - o)
            } else if j < 2 * o + a {
                format!("obs change column {}", j - o - a)
            } else {
                format!("previous act column {}", j - 2 * o - a)
            }
        };
        for (j, (m, s)) in self.in_mean.iter().zip(&self.in_std).enumerate() {
            if !(m.is_finite() && s.is_finite()) {
                return Err(Error::invalid(
                    "transitions",
                    format!("{}: mean {m}, std {s}: values too large to normalise", col(j)),
                ));
            }
        }
        for (j, (m, s)) in self.out_mean.iter().zip(&self.out_std).enumerate() {
            if !(m.is_finite() && s.is_finite()) {
                return Err(Error::invalid(
                    "transitions",
                    format!("next_obs - obs column {j}: mean {m}, std {s}: values too large to normalise"),
                ));
            }
        }
        Ok(())
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.out_mean.len()
    }

    /// Checks the shapes against `(obs_dim, act_dim)` and that every value is finite, std > 0.
    pub fn validate(&self, obs_dim: usize, act_dim: usize) -> std::result::Result<(), String> {
        let width = (obs_dim + act_dim) * if self.history { 2 } else { 1 };
        if self.in_mean.len() != width
            || self.in_std.len() != width
            || self.out_mean.len() != obs_dim
            || self.out_std.len() != obs_dim
        {
            return Err("normaliser dimensions do not match obs_dim/act_dim".into());
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let positive = |v: &[f64]| v.iter().all(|&x| x > 0.0);
        let ok = finite(&self.in_mean)
            && finite(&self.out_mean)
            && finite(&self.in_std)
            && finite(&self.out_std)
            && positive(&self.in_std)
            && positive(&self.out_std);
        if !ok {
            return Err("normaliser statistics must be finite with positive standard deviations".into());
        }
        Ok(())
    }

    /// Writes the normalised input of `(obs, act)` into `dst` ([`Normalizer::in_dim`]); with
    /// history, `prev` is the step before (`None`: the reset stands in).
    #[inline]
    pub fn input(&self, obs: &[f64], act: &[f64], prev: Prev, dst: &mut [f32]) {
        let (o, a) = (obs.len(), act.len());
        let z = |j: usize, x: f64| ((x - self.in_mean[j]) / self.in_std[j]) as f32;
        for (j, &x) in obs.iter().enumerate() {
            dst[j] = z(j, x);
        }
        for (j, &x) in act.iter().enumerate() {
            dst[o + j] = z(o + j, x);
        }
        if self.history {
            for j in 0..o {
                let d = prev.map_or(0.0, |(ps, _)| obs[j] - ps[j]);
                dst[o + a + j] = z(o + a + j, d);
            }
            for j in 0..a {
                let x = prev.map_or(0.0, |(_, pa)| pa[j]);
                dst[2 * o + a + j] = z(2 * o + a + j, x);
            }
        }
    }

    /// Writes the normalised target of `(obs, next_obs)` into `dst (obs_dim)`, measured from
    /// `base` ([`Normalizer::base_into`] of the row).
    #[inline]
    pub fn target(&self, obs: &[f64], next: &[f64], base: &[f64], dst: &mut [f32]) {
        for j in 0..dst.len() {
            let y = next[j] - obs[j] - base[j];
            dst[j] = ((y - self.out_mean[j]) / self.out_std[j]) as f32;
        }
    }

    /// What the target is measured from, per dimension, into `dst (obs)`: 0; with history the
    /// last change `s_t - s_{t-1}` (0 at the reset); plus the linear part of `x` (the row's
    /// normalised input) if there is one.
    #[inline]
    pub fn base_into(&self, obs: &[f64], prev: Prev, x: &[f32], dst: &mut [f64]) {
        match prev {
            Some((ps, _)) if self.history => {
                for ((d, &s), &p) in dst.iter_mut().zip(obs).zip(ps) {
                    *d = s - p;
                }
            }
            _ => dst.fill(0.0),
        }
        if let Some(l) = &self.linear {
            l.add(x, dst);
        }
    }

    /// The state difference in physical units of a normalised predicted mean, for dimension `j`,
    /// before [`Normalizer::base`] is added.
    #[inline]
    pub fn delta(&self, j: usize, mu: f32) -> f64 {
        mu as f64 * self.out_std[j] + self.out_mean[j]
    }
}

/// Checks that every number in `data` is finite and the shapes agree; the error names the first
/// offending array, row and column.
pub fn check_transitions(data: &Transitions) -> Result<()> {
    let (o, a, n) = (data.obs_dim, data.act_dim, data.len());
    let what = "transitions";
    if o == 0 || a == 0 {
        return Err(Error::invalid(what, "obs_dim and act_dim must be positive"));
    }
    if data.obs.len() != n * o || data.next_obs.len() != n * o || data.act.len() != n * a {
        return Err(Error::invalid(
            what,
            format!(
                "array lengths (obs {}, act {}, next_obs {}) do not match {n} transitions of obs_dim {o}, act_dim {a}",
                data.obs.len(),
                data.act.len(),
                data.next_obs.len()
            ),
        ));
    }
    for (name, arr, d) in [
        ("obs", &data.obs, o),
        ("act", &data.act, a),
        ("next_obs", &data.next_obs, o),
    ] {
        if let Some(k) = arr.iter().position(|x| !x.is_finite()) {
            return Err(Error::invalid(
                what,
                format!(
                    "{name}[{}, {}] is {} (every value must be finite)",
                    k / d,
                    k % d,
                    arr[k]
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> Transitions {
        let mut t = Transitions::new(2, 1);
        for i in 0..5 {
            let x = i as f64;
            t.obs.extend([x, 3.0]);
            t.act.push(-x);
            t.next_obs.extend([2.0 * x, 3.0]);
            t.episode.push(0);
        }
        t
    }

    #[test]
    fn z_scores_with_sample_std_and_floor() {
        let n = Normalizer::fit(&data(), 1e-12, false, false);
        assert_eq!(n.in_mean, vec![2.0, 3.0, -2.0]);
        let s = (10.0f64 / 4.0).sqrt();
        assert!((n.in_std[0] - s).abs() < 1e-12);
        assert_eq!(n.in_std[1], 1.0); // constant column
        assert_eq!(n.out_mean, vec![2.0, 0.0]);
        assert_eq!(n.out_std[1], 1.0);
        let mut x = [0.0f32; 3];
        n.input(&[4.0, 3.0], &[0.0], None, &mut x);
        assert!((x[0] as f64 - 2.0 / s).abs() < 1e-6 && x[1] == 0.0);
        assert!((n.delta(0, 0.5) - (0.5 * s + 2.0)).abs() < 1e-12);
    }

    /// Two episodes of a 1-D position `x_t = t^2` (episode 0) and `3t` (episode 1), act `t`.
    fn two_episodes() -> Transitions {
        let mut t = Transitions::new(1, 1);
        for (ep, f) in [(0u64, (|k: f64| k * k) as fn(f64) -> f64), (1, |k| 3.0 * k)] {
            for k in 0..4 {
                let k = k as f64;
                t.obs.push(f(k));
                t.act.push(k);
                t.next_obs.push(f(k + 1.0));
                t.episode.push(ep);
            }
            t.lengths.push(4);
        }
        t
    }

    #[test]
    fn history_inputs_are_the_last_change_and_action_and_the_target_the_second_difference() {
        let d = two_episodes();
        assert_eq!(
            d.previous_rows(),
            vec![None, Some(0), Some(1), Some(2), None, Some(4), Some(5), Some(6)]
        );
        let n = Normalizer::fit(&d, 1e-12, true, false);
        assert_eq!(n.in_dim(), 4);
        // Targets (x_{t+1} - x_t) - (x_t - x_{t-1}), the reset standing in at t = 0:
        // episode 0: 1, 2, 2, 2; episode 1: 3, 0, 0, 0.
        assert!((n.out_mean[0] - 10.0 / 8.0).abs() < 1e-12, "{:?}", n.out_mean);
        // Inputs: change x_t - x_{t-1}: 0, 1, 3, 5, 0, 3, 3, 3; previous action 0, 0, 1, 2, 0, 0, 1, 2.
        assert!((n.in_mean[2] - 18.0 / 8.0).abs() < 1e-12);
        assert!((n.in_mean[3] - 6.0 / 8.0).abs() < 1e-12);
        let mut x = [0.0f32; 4];
        n.input(&[4.0], &[2.0], Some((&[1.0], &[1.0])), &mut x);
        let z = |j: usize, v: f64| ((v - n.in_mean[j]) / n.in_std[j]) as f32;
        assert_eq!(x, [z(0, 4.0), z(1, 2.0), z(2, 3.0), z(3, 1.0)]);
        // No step before: the reset stands in (no change, no action).
        n.input(&[4.0], &[2.0], None, &mut x);
        assert_eq!(x[2..], [z(2, 0.0), z(3, 0.0)]);
        let (mut y, mut base) = ([0.0f32], [0.0]);
        n.base_into(&[4.0], Some((&[1.0], &[1.0])), &x, &mut base);
        assert_eq!(base[0], 3.0);
        n.target(&[4.0], &[9.0], &base, &mut y);
        assert_eq!(y[0], ((2.0 - n.out_mean[0]) / n.out_std[0]) as f32);
        n.base_into(&[4.0], None, &x, &mut base);
        assert_eq!(base[0], 0.0);
        // Without history nothing of that: the plain model's statistics are unchanged.
        let plain = Normalizer::fit(&d, 1e-12, false, false);
        assert_eq!(plain.in_dim(), 2);
        plain.base_into(&[4.0], Some((&[1.0], &[1.0])), &x[..2], &mut base);
        assert_eq!(base[0], 0.0);
        assert!(n.validate(1, 1).is_ok() && plain.validate(1, 1).is_ok());
        assert!(Normalizer { history: false, ..n }.validate(1, 1).is_err());
    }

    #[test]
    fn the_linear_part_fits_a_linear_system_exactly_and_the_rest_is_left_to_the_network() {
        // s' - s = 0.3 s0 - 0.2 a + 0.05, s1' - s1 = 2 a (exactly linear).
        let mut d = Transitions::new(2, 1);
        for k in 0..50 {
            let (s0, s1, a) = (
                (k as f64 * 0.37).sin(),
                (k as f64 * 0.11).cos(),
                (k as f64 * 0.73).sin(),
            );
            d.obs.extend([s0, s1]);
            d.act.push(a);
            d.next_obs.extend([s0 + 0.3 * s0 - 0.2 * a + 0.05, s1 + 2.0 * a]);
            d.episode.push(k as u64);
        }
        let n = Normalizer::fit(&d, 1e-12, false, true);
        let l = n.linear.as_ref().expect("a linear part");
        assert_eq!(l.w.len(), (3 + 1) * 2);
        // Residuals are round-off: the target's scale is the floor, a thousandth of the spread
        // the linear part was fitted to.
        let raw = Normalizer::fit(&d, 1e-12, false, false);
        for (s, r) in n.out_std.iter().zip(&raw.out_std) {
            assert!((s / r - 1e-3).abs() < 1e-9, "{s} vs {r}");
        }
        let (mut x, mut base) = ([0.0f32; 3], [0.0; 2]);
        n.input(&[0.5, -0.5], &[0.25], None, &mut x);
        n.base_into(&[0.5, -0.5], None, &x, &mut base);
        assert!((base[0] - (0.15 - 0.05 + 0.05)).abs() < 1e-5, "{base:?}");
        assert!((base[1] - 0.5).abs() < 1e-5, "{base:?}");
        // The model file's header carries it (serde), and without it nothing changes.
        let back: Normalizer = serde_json::from_str(&serde_json::to_string(&n).unwrap()).unwrap();
        assert_eq!(back, n);
        let plain = Normalizer::fit(&d, 1e-12, false, false);
        assert!(plain.linear.is_none() && !serde_json::to_string(&plain).unwrap().contains("linear"));
    }

    #[test]
    fn nan_is_named() {
        let mut t = data();
        t.next_obs[7] = f64::NAN;
        let e = check_transitions(&t).unwrap_err().to_string();
        assert!(e.contains("next_obs[3, 1]") && e.contains("NaN"), "{e}");
    }
}
