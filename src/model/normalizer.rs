//! What the network's inputs and outputs mean: the input is `(s, a)` z-scored per dimension, the
//! target is `s' - s` z-scored per dimension. Statistics are fitted on all the data (before the
//! holdout split, as the study does) and saved with the model.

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
}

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
    /// Fits the statistics on every transition of `data` (which must be finite and non-empty).
    pub fn fit(data: &Transitions, std_floor: f64) -> Self {
        let (o, a, n) = (data.obs_dim, data.act_dim, data.len());
        let (in_mean, in_std) = column_stats(n, o + a, std_floor, |i, j| {
            if j < o {
                data.obs[i * o + j]
            } else {
                data.act[i * a + j - o]
            }
        });
        let (out_mean, out_std) = column_stats(n, o, std_floor, |i, j| {
            data.next_obs[i * o + j] - data.obs[i * o + j]
        });
        Self {
            in_mean,
            in_std,
            out_mean,
            out_std,
        }
    }

    /// Refuses statistics that overflowed (values like ±1e200 square to infinity): the error
    /// names the column, so training fails instead of writing a model nothing can load.
    pub fn check_finite(&self) -> Result<()> {
        let o = self.out_mean.len();
        let col = |j: usize| {
            if j < o {
                format!("obs column {j}")
            } else {
                format!("act column {}", j - o)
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
        if self.in_mean.len() != obs_dim + act_dim
            || self.in_std.len() != obs_dim + act_dim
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

    /// Writes the normalised input of `(obs, act)` into `dst (obs_dim + act_dim)`.
    #[inline]
    pub fn input(&self, obs: &[f64], act: &[f64], dst: &mut [f32]) {
        let o = obs.len();
        for (j, (d, &x)) in dst.iter_mut().zip(obs.iter().chain(act)).enumerate() {
            *d = ((x - self.in_mean[j]) / self.in_std[j]) as f32;
            debug_assert!(j < o + act.len());
        }
    }

    /// Writes the normalised target of `(obs, next_obs)` into `dst (obs_dim)`.
    #[inline]
    pub fn target(&self, obs: &[f64], next: &[f64], dst: &mut [f32]) {
        for j in 0..dst.len() {
            dst[j] = ((next[j] - obs[j] - self.out_mean[j]) / self.out_std[j]) as f32;
        }
    }

    /// The state difference in physical units of a normalised predicted mean, for dimension `j`.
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
        let n = Normalizer::fit(&data(), 1e-12);
        assert_eq!(n.in_mean, vec![2.0, 3.0, -2.0]);
        let s = (10.0f64 / 4.0).sqrt();
        assert!((n.in_std[0] - s).abs() < 1e-12);
        assert_eq!(n.in_std[1], 1.0); // constant column
        assert_eq!(n.out_mean, vec![2.0, 0.0]);
        assert_eq!(n.out_std[1], 1.0);
        let mut x = [0.0f32; 3];
        n.input(&[4.0, 3.0], &[0.0], &mut x);
        assert!((x[0] as f64 - 2.0 / s).abs() < 1e-6 && x[1] == 0.0);
        assert!((n.delta(0, 0.5) - (0.5 * s + 2.0)).abs() < 1e-12);
    }

    #[test]
    fn nan_is_named() {
        let mut t = data();
        t.next_obs[7] = f64::NAN;
        let e = check_transitions(&t).unwrap_err().to_string();
        assert!(e.contains("next_obs[3, 1]") && e.contains("NaN"), "{e}");
    }
}
