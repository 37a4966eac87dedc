//! Coloured-noise actions: per action dimension, a Gaussian series over the episode whose power
//! spectrum follows `1 / f^beta` (0 white, 1 pink, 2 red/Brownian), scaled by `colored_scale`
//! and clipped to `[-1, 1]`.
//!
//! The series is drawn with the Timmer–König method exactly as the `colorednoise` Python package
//! (`powerlaw_psd_gaussian`) does: for the `rfft` frequencies `f_k = k / N`, amplitudes
//! `s_k = f_k^(-beta/2)` (flat below `fmin`, which is at least `1 / N`), real and imaginary parts
//! of each Fourier coefficient drawn `N(0, s_k²)`, the DC (and, for even `N`, Nyquist) coefficient
//! made real with its real part times `√2`, an inverse real FFT, and a division by the theoretical
//! standard deviation `2 √(Σ_{k≥1} w_k²) / N` (`w_k = s_k`, the last one halved for even `N`).
//! The series then has unit variance around its own mean in expectation; its mean is the DC term,
//! a random offset left in as the package does (a second moment of `1 + s_0² / (2 Σ w_k²)`, about
//! 1.07 for pink noise over 1024 steps). A golden test feeds the package and this port the same
//! normals (`tools/colored_noise_reference.py`).

use std::sync::Arc;

use rand_distr::{Distribution, StandardNormal};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use serde::{Deserialize, Serialize};

use super::{InitOptions, Initializer, in_range, open_loop};
use crate::env::Env;
use crate::policy::Trajectories;
use crate::rng::Rng;
use crate::{Error, Result};

/// Registry name.
pub const NAME: &str = "colored-noise";

/// `[init.options]` of coloured-noise actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// The spectrum exponent, power ∝ `1 / f^beta` (0 white, 1 pink, 2 red), in `[-2, 4]`.
    pub beta: f64,
    /// The unit-variance series is multiplied by this (> 0) before clipping.
    pub colored_scale: f64,
    /// Low-frequency cutoff in cycles per step, in `[0, 0.5]`; below it the spectrum is flat
    /// (0 means `1 / horizon`, as in the `colorednoise` package).
    pub colored_fmin: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            beta: 1.0,
            colored_scale: 1.0,
            colored_fmin: 0.0,
        }
    }
}

impl InitOptions for Options {
    fn check(&self) -> Result<()> {
        in_range("beta", self.beta, (-2.0..=4.0).contains(&self.beta), "[-2, 4]")?;
        let sc = self.colored_scale;
        in_range("colored_scale", sc, sc > 0.0, "(0, inf)")?;
        let fm = self.colored_fmin;
        in_range("colored_fmin", fm, (0.0..=0.5).contains(&fm), "[0, 0.5]")
    }
    fn build(&self) -> Box<dyn Initializer> {
        Box::new(ColoredNoise::new(self))
    }
}

/// Coloured-noise actions.
#[derive(Debug, Clone)]
pub struct ColoredNoise {
    beta: f64,
    scale: f64,
    fmin: f64,
}

impl ColoredNoise {
    /// From the `beta`, `colored_scale` and `colored_fmin` parameters.
    pub fn new(p: &Options) -> Self {
        ColoredNoise {
            beta: p.beta,
            scale: p.colored_scale,
            fmin: p.colored_fmin,
        }
    }
}

/// A planned generator of unit-variance `1/f^beta` series of one length.
pub struct PowerLaw {
    n: usize,
    /// Amplitude `s_k` of each rfft frequency `k = 0..=n/2`.
    amp: Vec<f64>,
    /// Theoretical standard deviation of the raw inverse transform.
    sigma: f64,
    ifft: Arc<dyn Fft<f64>>,
}

impl PowerLaw {
    /// Series of length `n` (≥ 2) with exponent `beta` and low-frequency cutoff `fmin`.
    pub fn new(n: usize, beta: f64, fmin: f64) -> Result<Self> {
        if n < 2 {
            return Err(Error::invalid(
                "colored-noise",
                format!("needs a horizon of at least 2 steps, not {n}"),
            ));
        }
        let nf = n / 2 + 1;
        let freq: Vec<f64> = (0..nf).map(|k| k as f64 * (1.0 / n as f64)).collect();
        let fmin = fmin.max(1.0 / n as f64);
        let mut amp = freq.clone();
        let ix = freq.iter().filter(|&&f| f < fmin).count();
        if ix > 0 && ix < nf {
            let floor = amp[ix];
            amp[..ix].fill(floor);
        }
        for s in &mut amp {
            *s = s.powf(-beta / 2.0);
        }
        let mut w = amp[1..].to_vec();
        if let Some(last) = w.last_mut() {
            *last *= (1 + n % 2) as f64 / 2.0;
        }
        let sigma = 2.0 * w.iter().map(|x| x * x).sum::<f64>().sqrt() / n as f64;
        let ifft = FftPlanner::new().plan_fft_inverse(n);
        Ok(PowerLaw { n, amp, sigma, ifft })
    }

    /// Length of the series.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Always false: a series has at least 2 values.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Draws one series into `out` (length `n`, or strided: `out[t * stride]`), using `buf` as
    /// FFT workspace.
    pub fn draw(&self, rng: &mut Rng, buf: &mut Workspace, out: &mut [f64], stride: usize) {
        self.draw_with(|| StandardNormal.sample(rng), buf, out, stride);
    }

    /// [`Self::draw`] from any source of standard normals, consumed in the package's order: the
    /// real parts of all `n/2 + 1` coefficients, then all the imaginary parts (the DC and Nyquist
    /// ones are drawn and then zeroed, as there).
    pub fn draw_with(
        &self,
        mut normal: impl FnMut() -> f64,
        buf: &mut Workspace,
        out: &mut [f64],
        stride: usize,
    ) {
        let (n, nf) = (self.n, self.amp.len());
        let spec = &mut buf.spec;
        for (c, s) in spec[..nf].iter_mut().zip(&self.amp) {
            *c = Complex::new(s * normal(), 0.0);
        }
        for (c, s) in spec[..nf].iter_mut().zip(&self.amp) {
            c.im = s * normal();
        }
        if n % 2 == 0 {
            spec[nf - 1] = Complex::new(spec[nf - 1].re * 2f64.sqrt(), 0.0);
        }
        spec[0] = Complex::new(spec[0].re * 2f64.sqrt(), 0.0);
        // Hermitian completion: the inverse complex FFT of it is numpy's irfft (times n).
        for k in 1..nf {
            if n - k >= nf {
                spec[n - k] = spec[k].conj();
            }
        }
        self.ifft.process_with_scratch(spec, &mut buf.scratch);
        let norm = 1.0 / (n as f64 * self.sigma);
        for (t, c) in spec.iter().enumerate() {
            out[t * stride] = c.re * norm;
        }
    }

    /// Workspace for [`PowerLaw::draw`].
    pub fn workspace(&self) -> Workspace {
        Workspace {
            spec: vec![Complex::new(0.0, 0.0); self.n],
            scratch: vec![Complex::new(0.0, 0.0); self.ifft.get_inplace_scratch_len()],
        }
    }
}

/// FFT buffers of one [`PowerLaw`].
pub struct Workspace {
    spec: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl Initializer for ColoredNoise {
    fn name(&self) -> &str {
        NAME
    }

    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories> {
        super::check_episodes(env, episodes)?;
        let (h, a, scale) = (env.horizon(), env.act_dim(), self.scale);
        let noise = PowerLaw::new(h, self.beta, self.fmin)?;
        Ok(open_loop(env, episodes, seed, |rng, seq| {
            let mut ws = noise.workspace();
            for d in 0..a {
                noise.draw(rng, &mut ws, &mut seq[d..], a);
            }
            for x in seq.iter_mut() {
                *x *= scale;
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env;
    use crate::init::test_util::check_layout;

    /// Least-squares slope of log power against log frequency, from the periodogram averaged
    /// over `m` series of length `n`; and the mean variance of a series around its own mean.
    fn spectrum_slope(beta: f64, n: usize, m: usize) -> (f64, f64) {
        let noise = PowerLaw::new(n, beta, 0.0).unwrap();
        let mut ws = noise.workspace();
        let mut rng = crate::rng::task_rng(17, beta.to_bits());
        let fwd = FftPlanner::new().plan_fft_forward(n);
        let mut power = vec![0.0; n / 2 + 1];
        let mut within = 0.0;
        let mut x = vec![0.0; n];
        for _ in 0..m {
            noise.draw(&mut rng, &mut ws, &mut x, 1);
            let mean = x.iter().sum::<f64>() / n as f64;
            within += x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64;
            let mut c: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(v, 0.0)).collect();
            fwd.process(&mut c);
            for (p, z) in power.iter_mut().zip(&c) {
                *p += z.norm_sqr();
            }
        }
        // Fit over 1 ≤ k < n/2 (DC and Nyquist are special).
        let pts: Vec<(f64, f64)> = (1..n / 2)
            .map(|k| ((k as f64 / n as f64).ln(), power[k].ln()))
            .collect();
        let q = pts.len() as f64;
        let (mx, my) = (
            pts.iter().map(|p| p.0).sum::<f64>() / q,
            pts.iter().map(|p| p.1).sum::<f64>() / q,
        );
        let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        (sxy / sxx, within / m as f64)
    }

    #[test]
    fn spectrum_slope_is_minus_beta() {
        for beta in [0.0, 0.5, 1.0, 2.0] {
            let (slope, _) = spectrum_slope(beta, 1024, 64);
            assert!((slope + beta).abs() < 0.05, "beta {beta}: slope {slope}");
        }
        // Unit variance around each series' own mean, in expectation, for every beta: the
        // normalisation covers the non-DC coefficients, and the series mean is exactly the DC term
        // (an extra random offset the package leaves in). The lowest frequencies carry much of the
        // variance with 2 degrees of freedom per series, hence many series (for red noise the
        // estimate's standard deviation is still about 0.03).
        for beta in [0.0, 1.0, 2.0] {
            let (_, var) = spectrum_slope(beta, 1024, 512);
            assert!((var - 1.0).abs() < 0.1, "beta {beta}: variance {var}");
        }
    }

    /// Golden values from the `colorednoise` package itself, fed the same fixed "normals"
    /// (`tools/colored_noise_reference.py`); numpy's pocketfft and rustfft agree to rounding.
    #[test]
    fn matches_the_colorednoise_package() {
        /// Length, beta, fmin, indices, values.
        type Case = (usize, f64, f64, &'static [usize], &'static [f64]);
        let cases: [Case; 4] = [
            (
                8,
                1.0,
                0.0,
                &[0, 1, 2, 3, 4, 5, 6, 7],
                &[
                    0.45697230004631895,
                    0.835707438106753,
                    -1.0212005035757066,
                    -0.6014081648172195,
                    -0.30570514076182276,
                    -0.30745248050511526,
                    0.48433153297520776,
                    1.274972215208716,
                ],
            ),
            (
                7,
                2.0,
                0.2,
                &[0, 1, 2, 3, 4, 5, 6],
                &[
                    0.5931961309358939,
                    0.47069458927235314,
                    -1.0737053501628189,
                    -0.18706335850615302,
                    -0.3604112787413263,
                    0.14830090113861236,
                    1.0379494651344652,
                ],
            ),
            (
                250,
                1.0,
                0.0,
                &[0, 1, 2, 100, 124, 125, 249],
                &[
                    0.3548230316888044,
                    0.42131360381838673,
                    0.3811475620100205,
                    -0.3109040511798653,
                    -0.2028809889952002,
                    -0.21220567611941207,
                    0.3876525592969653,
                ],
            ),
            (
                251,
                0.5,
                0.05,
                &[0, 1, 2, 100, 124, 125, 250],
                &[
                    0.024921243315550727,
                    0.15084937484790376,
                    0.034360825438014234,
                    -0.01998966675147898,
                    -0.0031657985062443165,
                    -0.07684140291880603,
                    0.12780411597944422,
                ],
            ),
        ];
        for (n, beta, fmin, idx, want) in cases {
            let noise = PowerLaw::new(n, beta, fmin).unwrap();
            let nf = n / 2 + 1;
            let mut k = 0usize;
            let normals = || {
                let z = if k < nf {
                    (1.3 * k as f64 + 0.2).sin()
                } else {
                    (0.7 * (k - nf) as f64 + 0.1).cos()
                };
                k += 1;
                z
            };
            let mut x = vec![f64::NAN; n];
            noise.draw_with(normals, &mut noise.workspace(), &mut x, 1);
            for (&i, &w) in idx.iter().zip(want) {
                assert!(
                    (x[i] - w).abs() < 1e-13,
                    "n {n} beta {beta} [{i}]: {} vs {w}",
                    x[i]
                );
            }
        }
    }

    #[test]
    fn odd_lengths_and_the_fmin_cutoff() {
        for n in [2, 3, 250, 251] {
            let noise = PowerLaw::new(n, 1.0, 0.0).unwrap();
            let mut ws = noise.workspace();
            let mut x = vec![f64::NAN; n];
            noise.draw(&mut crate::rng::task_rng(0, n as u64), &mut ws, &mut x, 1);
            assert!(x.iter().all(|v| v.is_finite()), "n = {n}");
        }
        // Below fmin the amplitude is flat at the cutoff's value.
        let noise = PowerLaw::new(100, 2.0, 0.1).unwrap();
        assert!(noise.amp[..10].iter().all(|&a| a == noise.amp[10]));
        assert!(noise.amp[11] < noise.amp[10]);
        // Without a cutoff, DC takes the amplitude of f = 1/n.
        let noise = PowerLaw::new(100, 2.0, 0.0).unwrap();
        assert_eq!(noise.amp[0], noise.amp[1]);
        assert!((noise.amp[1] - 100.0).abs() < 1e-9, "(1/100)^(-1) = 100");
        assert!(PowerLaw::new(1, 1.0, 0.0).is_err());
    }

    #[test]
    fn actions_correlate_more_as_beta_grows() {
        let env = env::make("redundant_arm_no_walls").unwrap();
        let lag1 = |beta: f64| {
            let p = Options {
                beta,
                colored_scale: 0.2,
                ..Options::default()
            };
            let tr = ColoredNoise::new(&p).gather(env.as_ref(), 4, 8).unwrap();
            check_layout(env.as_ref(), &tr, 4);
            let a = tr.act_dim;
            let (mut num, mut den) = (0.0, 0.0);
            for i in 0..tr.n {
                let acts = tr.actions_of(i);
                for t in 1..tr.lengths[i] {
                    for d in 0..a {
                        num += acts[t * a + d] * acts[(t - 1) * a + d];
                        den += acts[t * a + d].powi(2);
                    }
                }
            }
            num / den
        };
        let (white, pink, red) = (lag1(0.0), lag1(1.0), lag1(2.0));
        assert!(white.abs() < 0.1, "{white}");
        assert!(pink > 0.3 && red > 0.9 && red > pink, "{pink} {red}");
    }
}
