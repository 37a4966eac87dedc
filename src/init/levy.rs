//! Lévy-flight actions: per action dimension a random walk from 0 with heavy-tailed steps,
//! `a_t = clip(a_{t-1} + scale · S_t, -1, 1)`, where `S_t` is an `alpha`-stable-like step drawn with
//! Mantegna's algorithm: `S = u / |v|^(1/alpha)`, `u ~ N(0, sigma_u²)`, `v ~ N(0, 1)`,
//! `sigma_u = [Γ(1+α) sin(πα/2) / (Γ((1+α)/2) α 2^((α-1)/2))]^(1/α)`. Mostly small moves with
//! occasional long jumps; the tail of `|S|` decays like `x^-alpha`.

use std::f64::consts::PI;

use rand_distr::{Distribution, StandardNormal};

use super::brownian::walk;
use serde::{Deserialize, Serialize};

use super::{InitOptions, Initializer, in_range, open_loop};
use crate::Result;
use crate::env::Env;
use crate::policy::Trajectories;
use crate::rng::Rng;

/// Registry name.
pub const NAME: &str = "levy";

/// `[init.options]` of Lévy-flight actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Stability index of the steps, in `(0, 2)` (Mantegna's algorithm).
    pub levy_alpha: f64,
    /// Scale (> 0) of the steps.
    pub levy_scale: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            levy_alpha: 1.5,
            levy_scale: 0.05,
        }
    }
}

impl InitOptions for Options {
    fn check(&self) -> Result<()> {
        let a = self.levy_alpha;
        in_range("levy_alpha", a, a > 0.0 && a < 2.0, "(0, 2)")?;
        in_range("levy_scale", self.levy_scale, self.levy_scale > 0.0, "(0, inf)")
    }
    fn build(&self) -> Box<dyn Initializer> {
        Box::new(Levy::new(self))
    }
}

/// Lévy-flight actions.
#[derive(Debug, Clone)]
pub struct Levy {
    alpha: f64,
    scale: f64,
}

impl Levy {
    /// From the `levy_alpha` and `levy_scale` parameters.
    pub fn new(p: &Options) -> Self {
        Levy {
            alpha: p.levy_alpha,
            scale: p.levy_scale,
        }
    }
}

/// The gamma function (Lanczos approximation, g = 7, 9 terms; relative error ~1e-15).
pub fn gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return PI / ((PI * x).sin() * gamma(1.0 - x));
    }
    let x = x - 1.0;
    let t = x + G + 0.5;
    let mut a = C[0];
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    (2.0 * PI).sqrt() * t.powf(x + 0.5) * (-t).exp() * a
}

/// Mantegna's `sigma_u` for stability index `alpha`.
pub fn mantegna_sigma(alpha: f64) -> f64 {
    let num = gamma(1.0 + alpha) * (PI * alpha / 2.0).sin();
    let den = gamma((1.0 + alpha) / 2.0) * alpha * 2f64.powf((alpha - 1.0) / 2.0);
    (num / den).powf(1.0 / alpha)
}

/// One Mantegna step for stability index `alpha` (`sigma_u` precomputed).
pub fn mantegna_step(rng: &mut Rng, alpha: f64, sigma_u: f64) -> f64 {
    let u: f64 = StandardNormal.sample(rng);
    let v: f64 = StandardNormal.sample(rng);
    sigma_u * u / v.abs().powf(1.0 / alpha)
}

/// One episode of Lévy-flight actions.
pub fn sequence(rng: &mut Rng, alpha: f64, scale: f64, act_dim: usize, out: &mut [f64]) {
    let sigma_u = mantegna_sigma(alpha);
    walk(act_dim, out, || scale * mantegna_step(rng, alpha, sigma_u));
}

impl Initializer for Levy {
    fn name(&self) -> &str {
        NAME
    }

    fn gather(&self, env: &dyn Env, episodes: usize, seed: u64) -> Result<Trajectories> {
        super::check_episodes(env, episodes)?;
        let (al, sc, a) = (self.alpha, self.scale, env.act_dim());
        Ok(open_loop(env, episodes, seed, |rng, seq| {
            sequence(rng, al, sc, a, seq)
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_known_values() {
        let cases = [
            (1.0, 1.0),
            (5.0, 24.0),
            (0.5, PI.sqrt()),
            (2.5, 0.75 * PI.sqrt()),
            (1.25, 0.906_402_477_055_477),
            (0.3, 2.991_568_987_687_591),
        ];
        for (x, want) in cases {
            assert!(
                (gamma(x) / want - 1.0).abs() < 1e-13,
                "gamma({x}) = {} vs {want}",
                gamma(x)
            );
        }
    }

    #[test]
    fn mantegna_sigma_by_hand() {
        // α = 1.5: [Γ(2.5) sin(3π/4) / (Γ(1.25) · 1.5 · 2^0.25)]^(2/3).
        let want = ((0.75 * PI.sqrt()) * (0.75 * PI).sin() / (0.906_402_477_055_477 * 1.5 * 2f64.powf(0.25)))
            .powf(1.0 / 1.5);
        assert!((mantegna_sigma(1.5) - want).abs() < 1e-13);
        assert!((want - 0.696_574_5).abs() < 1e-6);
        // α = 1: sigma_u = [Γ(2) · 1 / (Γ(1) · 1 · 1)] = 1 (Cauchy-like steps).
        assert!((mantegna_sigma(1.0) - 1.0).abs() < 1e-13);
    }

    #[test]
    fn steps_are_heavy_tailed() {
        let mut rng = crate::rng::task_rng(2, 0);
        let alpha = 1.5;
        let s = mantegna_sigma(alpha);
        let mut xs: Vec<f64> = (0..200_000)
            .map(|_| mantegna_step(&mut rng, alpha, s).abs())
            .collect();
        xs.sort_by(f64::total_cmp);
        let median = xs[xs.len() / 2];
        let tail = |k: f64| xs.iter().filter(|&&x| x > k * median).count() as f64 / xs.len() as f64;
        // A power-law tail x^-1.5: ten times further out is ~10^-1.5 ≈ 0.03 as likely (a Gaussian
        // would give ~1e-20).
        let ratio = tail(20.0) / tail(2.0);
        assert!(ratio > 0.015 && ratio < 0.06, "{ratio}");
    }

    #[test]
    fn walk_stays_in_the_box_and_jumps() {
        let mut rng = crate::rng::task_rng(3, 0);
        let (rows, a) = (250, 20);
        let mut out = vec![0.0; rows * a];
        sequence(&mut rng, 1.5, 0.05, a, &mut out);
        assert!(out.iter().all(|x| (-1.0..=1.0).contains(x)));
        let incs: Vec<f64> = (a..rows * a).map(|k| (out[k] - out[k - a]).abs()).collect();
        let small = incs.iter().filter(|&&d| d < 0.05).count();
        let big = incs.iter().filter(|&&d| d > 0.5).count();
        assert!(small > incs.len() / 2, "mostly small moves");
        assert!(big > 0, "some long jumps");
    }
}
