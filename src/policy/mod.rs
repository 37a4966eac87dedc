//! The controller every experiment evolves, and running it on an environment.
//!
//! A fully connected network: raw observation → 10 sigmoid → 10 sigmoid → `act_dim` tanh.
//! Parameters are one flat vector: `W0 (obs×10)`, `W1 (10×10)`, `W2 (10×act)`, all row-major and
//! applied as `x @ W`, then `b0 (10)`, `b1 (10)`, `b2 (act)`.

pub mod evaluator;
pub mod rollout;

pub use evaluator::{EnvEvaluator, Evaluation, Evaluator, MemberDescriptors};
pub use rollout::{Trajectories, rollout, rollout_actions};

/// Width of both hidden layers.
pub const HIDDEN: usize = 10;

/// Bounds of every controller parameter for random policies and Novelty Search.
pub const PARAM_BOUNDS: [f64; 2] = [-5.0, 5.0];

/// The controller's shape. Holds no weights: parameters are passed as flat slices so that a
/// population is one contiguous `(N, P)` matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Controller {
    pub obs_dim: usize,
    pub act_dim: usize,
}

#[inline]
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

impl Controller {
    /// A controller for the given dimensions.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim }
    }

    /// Number of parameters: 213 for ball in cup, 560 for the 20-joint arm.
    pub fn n_params(&self) -> usize {
        let (o, a, h) = (self.obs_dim, self.act_dim, HIDDEN);
        o * h + h * h + h * a + h + h + a
    }

    /// The action for one observation.
    ///
    /// # Panics
    /// If a slice has the wrong length (an internal shape bug, never user input).
    #[track_caller]
    pub fn act(&self, params: &[f64], obs: &[f64], action: &mut [f64]) {
        let (o, a, h) = (self.obs_dim, self.act_dim, HIDDEN);
        assert_eq!(params.len(), self.n_params());
        assert_eq!(obs.len(), o);
        assert_eq!(action.len(), a);
        let (w0, rest) = params.split_at(o * h);
        let (w1, rest) = rest.split_at(h * h);
        let (w2, rest) = rest.split_at(h * a);
        let (b0, rest) = rest.split_at(h);
        let (b1, b2) = rest.split_at(h);

        // x @ W accumulated in the order numpy's matmul would for a row vector: for each output,
        // `0 + x_0 w_0j + x_1 w_1j + ...` over the inputs in order. The loops run over inputs
        // outside and outputs inside, which performs exactly those additions in that order for
        // every output (so the result is bit-identical) with independent accumulators that the
        // compiler vectorises.
        let mut h1 = [0.0f64; HIDDEN];
        let mut h2 = [0.0f64; HIDDEN];
        for (x, row) in obs.iter().zip(w0.chunks_exact(h)) {
            for (s, w) in h1.iter_mut().zip(row) {
                *s += x * w;
            }
        }
        for (s, b) in h1.iter_mut().zip(b0) {
            *s = sigmoid(*s + b);
        }
        for (x, row) in h1.iter().zip(w1.chunks_exact(h)) {
            for (s, w) in h2.iter_mut().zip(row) {
                *s += x * w;
            }
        }
        for (s, b) in h2.iter_mut().zip(b1) {
            *s = sigmoid(*s + b);
        }
        action.fill(0.0);
        for (x, row) in h2.iter().zip(w2.chunks_exact(a)) {
            for (s, w) in action.iter_mut().zip(row) {
                *s += x * w;
            }
        }
        for (s, b) in action.iter_mut().zip(b2) {
            *s = (*s + b).tanh();
        }
    }

    /// Actions for many controllers at once: row `i` of `params` (`N × P`) acts on row `i` of
    /// `obs` (`N × obs_dim`) and writes row `i` of `actions` (`N × act_dim`).
    #[track_caller]
    pub fn act_batch(&self, params: &[f64], obs: &[f64], actions: &mut [f64]) {
        let (p, o, a) = (self.n_params(), self.obs_dim, self.act_dim);
        let n = params.len() / p;
        assert_eq!(params.len(), n * p);
        assert_eq!(obs.len(), n * o);
        assert_eq!(actions.len(), n * a);
        for ((pr, or), ar) in params
            .chunks_exact(p)
            .zip(obs.chunks_exact(o))
            .zip(actions.chunks_exact_mut(a))
        {
            self.act(pr, or, ar);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_counts_match_the_study() {
        assert_eq!(Controller::new(6, 3).n_params(), 213);
        assert_eq!(Controller::new(22, 20).n_params(), 560);
    }

    #[test]
    fn forward_by_hand() {
        // obs_dim 1, act_dim 1: W0 = [1]*10, W1 = 0, W2 = [0.1]*10, b0 = 0, b1 = 0, b2 = 0.5.
        let c = Controller::new(1, 1);
        let mut p = vec![0.0; c.n_params()];
        p[..10].fill(1.0);
        p[110..120].fill(0.1);
        p[140] = 0.5;
        let mut a = [0.0];
        c.act(&p, &[2.0], &mut a);
        // h1 = sigmoid(2) (unused since W1 = 0), h2 = sigmoid(0) = 0.5, out = tanh(10*0.1*0.5 + 0.5).
        let want = (10.0f64 * 0.1 * 0.5 + 0.5).tanh();
        assert!((a[0] - want).abs() < 1e-15, "{} vs {want}", a[0]);
    }

    #[test]
    fn layout_is_row_major_x_at_w() {
        // A weight from input 1 to hidden unit 3 sits at W0[1*10 + 3].
        let c = Controller::new(2, 1);
        let mut p = vec![0.0; c.n_params()];
        p[13] = 100.0; // W0[1][3]
        let w1_off = 20;
        p[w1_off + 3 * 10] = 100.0; // W1[3][0]
        let w2_off = w1_off + 100;
        p[w2_off] = 1.0; // W2[0][0]
        let b1_off = w2_off + 10 + 10;
        p[b1_off..b1_off + 10].fill(-50.0);
        let mut a = [0.0];
        c.act(&p, &[0.0, 1.0], &mut a);
        // h1[3] = sigmoid(100) = 1, h2[0] = sigmoid(100*1 - 50) ≈ 1, out = tanh(1).
        assert!((a[0] - 1.0f64.tanh()).abs() < 1e-12);
        c.act(&p, &[1.0, 0.0], &mut a);
        // h1[3] = 0.5, h2[0] = sigmoid(0) = 0.5, out = tanh(0.5).
        assert!((a[0] - 0.5f64.tanh()).abs() < 1e-12);
    }

    /// The straightforward per-output loops the controller must match bit for bit.
    fn act_by_output(c: &Controller, params: &[f64], obs: &[f64], action: &mut [f64]) {
        let (o, a, h) = (c.obs_dim, c.act_dim, HIDDEN);
        let (w0, rest) = params.split_at(o * h);
        let (w1, rest) = rest.split_at(h * h);
        let (w2, rest) = rest.split_at(h * a);
        let (b0, rest) = rest.split_at(h);
        let (b1, b2) = rest.split_at(h);
        let layer = |x: &[f64], w: &[f64], b: &[f64], out: &mut [f64], f: fn(f64) -> f64| {
            let m = out.len();
            for (j, y) in out.iter_mut().enumerate() {
                let mut s = 0.0;
                for (i, xi) in x.iter().enumerate() {
                    s += xi * w[i * m + j];
                }
                *y = f(s + b[j]);
            }
        };
        let (mut h1, mut h2) = ([0.0; HIDDEN], [0.0; HIDDEN]);
        layer(obs, w0, b0, &mut h1, sigmoid);
        layer(&h1, w1, b1, &mut h2, sigmoid);
        layer(&h2, w2, b2, action, f64::tanh);
    }

    #[test]
    fn bit_identical_to_per_output_sums() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_pcg::Pcg64::seed_from_u64(5);
        for (o, a) in [(22, 20), (6, 3), (1, 1)] {
            let c = Controller::new(o, a);
            for _ in 0..200 {
                let p: Vec<f64> = (0..c.n_params()).map(|_| rng.random_range(-5.0..5.0)).collect();
                let x: Vec<f64> = (0..o).map(|_| rng.random_range(-2.0..2.0)).collect();
                let (mut got, mut want) = (vec![f64::NAN; a], vec![0.0; a]);
                c.act(&p, &x, &mut got);
                act_by_output(&c, &p, &x, &mut want);
                assert_eq!(
                    got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    want.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                );
            }
        }
    }

    #[test]
    fn batch_equals_single() {
        let c = Controller::new(6, 3);
        let p: Vec<f64> = (0..2 * 213)
            .map(|i| ((i * 37 % 101) as f64 / 10.0) - 5.0)
            .collect();
        let o: Vec<f64> = (0..12).map(|i| i as f64 * 0.1 - 0.4).collect();
        let mut ab = vec![0.0; 6];
        c.act_batch(&p, &o, &mut ab);
        for i in 0..2 {
            let mut a = [0.0; 3];
            c.act(&p[i * 213..(i + 1) * 213], &o[i * 6..(i + 1) * 6], &mut a);
            assert_eq!(&a[..], &ab[i * 3..(i + 1) * 3]);
        }
    }
}
