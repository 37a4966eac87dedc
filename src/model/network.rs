//! The ensemble network alone: `M` independent ReLU MLPs with Gaussian heads, all weights in one
//! flat f32 vector. Knows nothing about what its inputs and outputs mean (see `normalizer`).
//!
//! Layout: member-major, each member `W0 (in×h0), b0, W1 (h0×h1), b1, …` row-major, applied as
//! `x @ W + b`, so one member's parameters (and gradients, Adam moments) are one contiguous slice
//! that a thread can own. Activations are row-major `(rows × features)`.
//!
//! Kernels write into caller buffers and take no allocation; matmuls run on faer with `Par::Seq`
//! because parallelism is over members (training) or particle chunks (propagation).

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::simd;

/// Shape of an ensemble.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arch {
    pub members: usize,
    pub in_dim: usize,
    pub hidden: Vec<usize>,
    /// `2 * obs_dim`: the mean then the raw log-std of the (normalised) state difference.
    pub out_dim: usize,
}

/// Where one layer's tensors sit inside a member's parameter slice.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerLayout {
    pub fan_in: usize,
    pub fan_out: usize,
    /// Offset of `W (fan_in × fan_out)`.
    pub w: usize,
    /// Offset of `b (fan_out)`.
    pub b: usize,
}

impl LayerLayout {
    /// End of this layer's tensors (offset of the next layer).
    pub fn end(&self) -> usize {
        self.b + self.fan_out
    }
}

impl Arch {
    /// `(fan_in, fan_out)` of every layer, input layer first.
    pub fn layer_dims(&self) -> Vec<(usize, usize)> {
        let mut dims = Vec::with_capacity(self.hidden.len() + 1);
        let mut prev = self.in_dim;
        for &h in self.hidden.iter().chain(std::iter::once(&self.out_dim)) {
            dims.push((prev, h));
            prev = h;
        }
        dims
    }

    /// The offsets of every layer inside a member's slice.
    pub fn layout(&self) -> Vec<LayerLayout> {
        let mut off = 0;
        self.layer_dims()
            .into_iter()
            .map(|(fan_in, fan_out)| {
                let l = LayerLayout {
                    fan_in,
                    fan_out,
                    w: off,
                    b: off + fan_in * fan_out,
                };
                off = l.end();
                l
            })
            .collect()
    }

    /// Parameters of one member.
    pub fn member_len(&self) -> usize {
        self.layout().last().map_or(0, |l| l.end())
    }

    /// Parameters of the whole ensemble.
    pub fn n_params(&self) -> usize {
        self.members * self.member_len()
    }

    /// Widest layer output, for scratch buffers.
    pub fn max_width(&self) -> usize {
        self.hidden
            .iter()
            .copied()
            .chain([self.in_dim, self.out_dim])
            .max()
            .unwrap_or(0)
    }

    /// Multiply-adds of one forward pass of one member on one row.
    pub fn macs_per_row(&self) -> usize {
        self.layer_dims().iter().map(|(i, o)| i * o).sum()
    }
}

/// The network: an [`Arch`] and its flat parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Ensemble {
    pub arch: Arch,
    pub layout: Vec<LayerLayout>,
    /// `members × member_len`, member-major.
    pub params: Vec<f32>,
}

impl Ensemble {
    /// Initial weights `fmod(N(0,1), 2) / (2 sqrt(fan_in))`, biases 0; member `m` draws from
    /// `rngs[m]` so that members do not depend on each other.
    pub fn init(arch: Arch, rngs: &mut [crate::rng::Rng]) -> Self {
        assert_eq!(rngs.len(), arch.members);
        let layout = arch.layout();
        let len = arch.member_len();
        let mut params = vec![0.0f32; arch.members * len];
        for (p, rng) in params.chunks_exact_mut(len).zip(rngs.iter_mut()) {
            for l in &layout {
                let scale = 1.0 / (2.0 * (l.fan_in as f64).sqrt());
                for w in &mut p[l.w..l.b] {
                    let z: f64 = StandardNormal.sample(rng);
                    // fmod keeps the sign, like torch.fmod.
                    *w = ((z % 2.0) * scale) as f32;
                }
            }
        }
        Self { arch, layout, params }
    }

    /// Wraps existing parameters, checking their count.
    pub fn from_params(arch: Arch, params: Vec<f32>) -> Option<Self> {
        (params.len() == arch.n_params()).then(|| Self {
            layout: arch.layout(),
            arch,
            params,
        })
    }

    /// Member `m`'s parameters.
    pub fn member(&self, m: usize) -> &[f32] {
        let len = self.arch.member_len();
        &self.params[m * len..(m + 1) * len]
    }
}

/// Clears the upper halves of the vector registers after a faer matmul: its AVX-512 kernels
/// return with them dirty, which makes every later SSE instruction (libm, scalar code) pay a
/// state-transition penalty.
#[inline(always)]
pub(crate) fn zeroupper() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the instruction exists on every CPU with AVX, checked just above.
        unsafe { std::arch::x86_64::_mm256_zeroupper() }
    }
}

/// Row-major view `(rows × cols)` of a slice with row stride `cols`.
#[inline]
pub(crate) fn view(s: &[f32], rows: usize, cols: usize) -> MatRef<'_, f32> {
    MatRef::from_row_major_slice(&s[..rows * cols], rows, cols)
}

/// Mutable row-major view.
#[inline]
pub(crate) fn view_mut(s: &mut [f32], rows: usize, cols: usize) -> MatMut<'_, f32> {
    MatMut::from_row_major_slice_mut(&mut s[..rows * cols], rows, cols)
}

/// `dst (n × fan_out) = a (n × fan_in) @ W + b`, then ReLU if `relu`.
#[inline]
pub(crate) fn linear(p: &[f32], l: &LayerLayout, a: &[f32], n: usize, dst: &mut [f32], relu: bool) {
    let w = view(&p[l.w..l.b], l.fan_in, l.fan_out);
    matmul(
        view_mut(dst, n, l.fan_out),
        Accum::Replace,
        view(a, n, l.fan_in),
        w,
        1.0f32,
        Par::Seq,
    );
    zeroupper();
    simd::bias_act(&mut dst[..n * l.fan_out], &p[l.b..l.end()], relu);
}

/// Soft bounds on the log-std head: `ls = max - softplus(max - raw)`, then
/// `ls = min + softplus(ls - min)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogStdBounds {
    pub max: f32,
    pub min: f32,
}

impl LogStdBounds {
    /// The bounded log-std of a raw output.
    #[inline]
    pub fn apply(&self, raw: f32) -> f32 {
        let ls = self.max - simd::softplus_sigmoid(self.max - raw).0;
        self.min + simd::softplus_sigmoid(ls - self.min).0
    }

    /// The bounded log-std and its derivative with respect to `raw`.
    #[inline]
    pub fn apply_grad(&self, raw: f32) -> (f32, f32) {
        let (sp1, sg1) = simd::softplus_sigmoid(self.max - raw);
        let ls1 = self.max - sp1;
        let (sp2, sg2) = simd::softplus_sigmoid(ls1 - self.min);
        (self.min + sp2, sg1 * sg2)
    }
}

/// The Gaussian NLL of the study (without constants) for `n` rows of output `out (n × 2d)` and
/// target `y (n × d)`: returns `sum_rows sum_dims (mu - y)^2 exp(-2 ls) + 2 ls` (f64 sum, row
/// order), and if `g_out` is given writes `scale ·` its gradient with respect to `out`.
pub fn gaussian_nll(
    bounds: LogStdBounds,
    out: &[f32],
    y: &[f32],
    n: usize,
    d: usize,
    scale: f32,
    g_out: Option<&mut [f32]>,
) -> f64 {
    let g: &mut [f32] = match g_out {
        Some(g) => &mut g[..n * 2 * d],
        None => &mut [],
    };
    simd::gaussian_nll(
        &out[..n * 2 * d],
        &y[..n * d],
        d,
        [bounds.max, bounds.min],
        scale,
        g,
    )
}

/// Per-member buffers for a forward/backward pass on up to `cap` rows. Allocated once.
#[derive(Debug, Clone)]
pub struct MemberWork {
    pub cap: usize,
    /// Post-ReLU activations of each hidden layer, `cap × h_l`.
    pub acts: Vec<Vec<f32>>,
    /// Network output, `cap × out_dim`.
    pub out: Vec<f32>,
    /// Gradient of the loss with respect to `out`.
    pub g_out: Vec<f32>,
    /// Ping-pong buffers for back-propagated activation gradients, `cap × max_hidden`.
    pub g_a: Vec<f32>,
    pub g_b: Vec<f32>,
}

impl MemberWork {
    /// Buffers for `arch` and at most `cap` rows.
    pub fn new(arch: &Arch, cap: usize) -> Self {
        let maxh = arch.hidden.iter().copied().max().unwrap_or(0);
        Self {
            cap,
            acts: arch.hidden.iter().map(|&h| vec![0.0; cap * h]).collect(),
            out: vec![0.0; cap * arch.out_dim],
            g_out: vec![0.0; cap * arch.out_dim],
            g_a: vec![0.0; cap * maxh],
            g_b: vec![0.0; cap * maxh],
        }
    }
}

/// Hidden layers of one member (`p`) on `n` rows of `x (n × in_dim)`, into `w.acts`.
///
/// # Panics
/// If `n > w.cap` (a shape bug).
pub fn forward_hidden(layout: &[LayerLayout], p: &[f32], x: &[f32], n: usize, w: &mut MemberWork) {
    assert!(n <= w.cap);
    for (i, l) in layout[..layout.len() - 1].iter().enumerate() {
        if i == 0 {
            linear(p, l, x, n, &mut w.acts[0], true);
        } else {
            let (prev, cur) = w.acts.split_at_mut(i);
            linear(p, l, &prev[i - 1], n, &mut cur[0], true);
        }
    }
}

/// Forward pass of one member (`p`) on `n` rows of `x (n × in_dim)`, into `w.acts` and `w.out`.
///
/// # Panics
/// If `n > w.cap` (a shape bug).
pub fn forward_member(layout: &[LayerLayout], p: &[f32], x: &[f32], n: usize, w: &mut MemberWork) {
    forward_hidden(layout, p, x, n, w);
    let last = layout.len() - 1;
    let a = if last == 0 { x } else { &w.acts[last - 1] };
    linear(p, &layout[last], a, n, &mut w.out, false);
}

/// Backward pass of one member from `w.g_out`, after [`forward_member`] on the same `x`, `n`.
/// Writes the full parameter gradient into `grad` (overwrites). If `g_x` is given, also writes the
/// gradient with respect to the input `x` (`n × in_dim`), which training skips.
pub fn backward_member(
    layout: &[LayerLayout],
    p: &[f32],
    x: &[f32],
    n: usize,
    w: &mut MemberWork,
    grad: &mut [f32],
    mut g_x: Option<&mut [f32]>,
) {
    assert!(n <= w.cap);
    let MemberWork {
        acts,
        g_out,
        g_a,
        g_b,
        ..
    } = w;
    let last = layout.len() - 1;
    for (i, l) in layout.iter().enumerate().rev() {
        // `g` holds dL/dz of layer i; dL/dz of layer i-1 goes to `nxt`. Hidden-layer gradients
        // alternate between g_a and g_b.
        let (g, nxt): (&[f32], &mut [f32]) = if i == last {
            (g_out, g_a)
        } else if (last - 1 - i).is_multiple_of(2) {
            (g_a, g_b)
        } else {
            (g_b, g_a)
        };
        let a: &[f32] = if i == 0 { x } else { &acts[i - 1] };
        // dW = aᵀ g
        let (gw, gb) = grad[l.w..l.end()].split_at_mut(l.fan_in * l.fan_out);
        matmul(
            view_mut(gw, l.fan_in, l.fan_out),
            Accum::Replace,
            view(a, n, l.fan_in).transpose(),
            view(g, n, l.fan_out),
            1.0f32,
            Par::Seq,
        );
        zeroupper();
        // db = column sums of g, in row order.
        simd::colsum(&g[..n * l.fan_out], gb);
        let wt = view(&p[l.w..l.b], l.fan_in, l.fan_out).transpose();
        if i > 0 {
            // da = g Wᵀ, then through the ReLU: dz = da where a > 0.
            matmul(
                view_mut(nxt, n, l.fan_in),
                Accum::Replace,
                view(g, n, l.fan_out),
                wt,
                1.0f32,
                Par::Seq,
            );
            zeroupper();
            simd::relu_mask(&mut nxt[..n * l.fan_in], &a[..n * l.fan_in]);
        } else if let Some(gx) = g_x.as_deref_mut() {
            matmul(
                view_mut(gx, n, l.fan_in),
                Accum::Replace,
                view(g, n, l.fan_out),
                wt,
                1.0f32,
                Par::Seq,
            );
            zeroupper();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_contiguous() {
        let a = Arch {
            members: 3,
            in_dim: 5,
            hidden: vec![7, 4],
            out_dim: 6,
        };
        let l = a.layout();
        assert_eq!(l[0].w, 0);
        assert_eq!(l[0].b, 35);
        assert_eq!(l[1].w, 42);
        assert_eq!(l[2].w, 42 + 28 + 4);
        assert_eq!(a.member_len(), 42 + 32 + 24 + 6);
        assert_eq!(a.n_params(), 3 * a.member_len());
        assert_eq!(a.macs_per_row(), 35 + 28 + 24);
    }

    #[test]
    fn init_is_a_truncated_normal_with_zero_biases() {
        let a = Arch {
            members: 2,
            in_dim: 100,
            hidden: vec![50],
            out_dim: 4,
        };
        let mut rngs: Vec<_> = (0..2).map(|m| crate::rng::task_rng(1, m)).collect();
        let e = Ensemble::init(a, &mut rngs);
        let l = e.layout[0];
        let p = e.member(0);
        let bound = 2.0 / (2.0 * 10.0);
        assert!(p[l.w..l.b].iter().all(|w| w.abs() < bound));
        assert!(p[l.b..l.end()].iter().all(|&b| b == 0.0));
        // std of fmod(N, 2) ≈ 0.88; scaled by 1/20.
        let n = (l.b - l.w) as f64;
        let var = p[l.w..l.b].iter().map(|&w| (w as f64).powi(2)).sum::<f64>() / n;
        assert!((var.sqrt() - 0.88 / 20.0).abs() < 0.004, "{}", var.sqrt());
        assert_ne!(e.member(0), e.member(1));
    }
}
