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

use super::kernels::bf16::{self, Bf16Path, Panel};
use super::simd;

/// Number format of the ensemble's matmuls.
///
/// `Bf16` rounds the matmul operands (weights, activations, gradients) to bfloat16 and
/// accumulates in f32; the parameters (master weights), Adam's moments, the loss and every
/// elementwise step stay f32. Its results depend on the CPU's bf16 path (AMX tiles, or portable
/// loops), not on the thread count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    #[default]
    F32,
    Bf16,
}

impl Precision {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::Bf16 => "bf16",
        }
    }

    /// Whether this is the default (f32): model files leave the key out then.
    pub fn is_f32(&self) -> bool {
        *self == Self::F32
    }

    /// The matmul path this precision runs on this CPU, for bench output.
    pub fn kernel_name(self) -> String {
        match self {
            Self::F32 => format!("faer_f32_{}", f32_isa()),
            Self::Bf16 => Bf16Path::detect().name().to_string(),
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<Self> {
        match s {
            "f32" => Ok(Self::F32),
            "bf16" => Ok(Self::Bf16),
            _ => Err(crate::Error::invalid(
                format!("precision '{s}'"),
                "expected f32 or bf16",
            )),
        }
    }
}

/// The widest f32 instruction set faer's run-time dispatch finds on this CPU.
pub(crate) fn f32_isa() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if has!("avx512f") {
            return "avx512";
        }
        if has!("avx2") && has!("fma") {
            return "avx2";
        }
    }
    "baseline"
}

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

pub(crate) use super::simd::zeroupper;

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
    /// Number format of the matmuls (f32 unless set after [`MemberWork::new`]).
    pub precision: Precision,
    /// Padded bf16 operands and products of the bf16 path (grown on first use).
    pub bf: Bf16Work,
}

/// Scratch of the bf16 path: the packed operands of one matmul at a time (see
/// `kernels::bf16` for their tile-panel layout).
#[derive(Debug, Clone)]
pub struct Bf16Work {
    path: Bf16Path,
    /// A panel (bf16, held as pairs in words).
    a: Panel,
    /// B panel.
    b: Panel,
    /// Each hidden layer's output as the A panel of the next layer, written by the forward
    /// product's store (its padding columns stay zero from allocation).
    acts: Vec<Panel>,
    /// If set, the weights are taken to stay fixed for this work's lifetime (propagation): each
    /// layer's packed weights are kept in `wv` after their first use.
    pub fixed_weights: bool,
    wv: Vec<Panel>,
    /// With fixed weights on the portable path: each layer's packed weights widened back to
    /// f32 once (re-widening them for every product was 8 % of a bf16 rollout).
    wide: Vec<Vec<f32>>,
}

impl Default for Bf16Work {
    fn default() -> Self {
        Self {
            path: Bf16Path::detect(),
            a: Panel::default(),
            b: Panel::default(),
            acts: vec![],
            fixed_weights: false,
            wv: vec![],
            wide: vec![],
        }
    }
}

impl Bf16Work {
    /// Runs on `path` instead of the detected one (tests of every path).
    pub fn with_path(path: Bf16Path) -> Self {
        Self {
            path,
            ..Self::default()
        }
    }
}

/// bf16 `dst (n × cols) = epilogue(a (n × fan_in) @ W[:, ..cols])` for layer `l`, the
/// member's layer `idx` (the key of the fixed-weights cache; `cols` must be the same on every
/// call with that key). The A operand is `a` packed now, or hidden layer `from`'s panel (written
/// by the preceding product on the same rows); `to` names the hidden layer whose panel this
/// product writes.
#[allow(clippy::too_many_arguments)]
fn matmul_bf16(
    bf: &mut Bf16Work,
    p: &[f32],
    l: &LayerLayout,
    idx: usize,
    a: &[f32],
    n: usize,
    cols: usize,
    dst: &mut [f32],
    epi: bf16::Epilogue,
    from: Option<usize>,
    to: Option<usize>,
) {
    let (mp, kp, np) = (bf16::pad(n), bf16::pad(l.fan_in), bf16::pad(cols));
    let Bf16Work {
        path,
        a: pa,
        b: pb,
        acts,
        fixed_weights,
        wv,
        wide,
    } = bf;
    let need = from.into_iter().chain(to).max().map_or(0, |i| i + 1);
    if acts.len() < need {
        acts.resize_with(need, Panel::default);
    }
    let at = to.unwrap_or(acts.len());
    let (lo, hi) = acts.split_at_mut(at);
    let a_panel: &[u16] = match from {
        Some(f) => {
            debug_assert!(to.is_none_or(|t| f < t));
            &bf16::as_u16(&lo[f][..])[..mp * kp]
        }
        None => {
            pa.grow(mp * kp / 2);
            let pa = bf16::as_u16_mut(&mut pa[..]);
            bf16::pack_a(a, n, l.fan_in, l.fan_in, pa, mp, kp);
            pa
        }
    };
    let out_panel = match to {
        Some(_) => {
            hi[0].grow(mp * np / 2);
            Some(bf16::as_u16_mut(&mut hi[0][..]))
        }
        None => None,
    };
    let w = &p[l.w..l.b];
    let shape = bf16::Shape {
        m: mp,
        n: np,
        k: kp,
        rows: n,
        cols,
        ldc: cols,
    };
    let b: &[u32] = if *fixed_weights {
        if wv.len() <= idx {
            wv.resize_with(idx + 1, Panel::default);
        }
        if wv[idx].is_empty() {
            wv[idx] = Panel::zeroed(kp / 2 * np);
            bf16::pack_b(w, l.fan_in, cols, l.fan_out, &mut wv[idx][..], kp, np);
        }
        if *path == Bf16Path::Portable {
            if wide.len() <= idx {
                wide.resize_with(idx + 1, Vec::new);
            }
            if wide[idx].is_empty() {
                wide[idx] = bf16::widen_b_panel(&wv[idx][..], &shape);
            }
            bf16::gemm_into_widened(a_panel, &wide[idx], dst, shape, epi, out_panel);
            return;
        }
        &wv[idx][..]
    } else {
        pb.grow(kp / 2 * np);
        bf16::pack_b(w, l.fan_in, cols, l.fan_out, &mut pb[..], kp, np);
        &pb[..]
    };
    bf16::gemm_into(*path, a_panel, b, dst, shape, epi, out_panel);
}

/// The bf16 version of [`linear`] (bias and ReLU applied as each tile is stored) for layer `idx`
/// of the member; hidden layers write their panel for the next layer, every layer but the
/// first reads the previous one's.
#[allow(clippy::too_many_arguments)]
fn linear_bf16(
    bf: &mut Bf16Work,
    p: &[f32],
    l: &LayerLayout,
    idx: usize,
    a: &[f32],
    n: usize,
    dst: &mut [f32],
    relu: bool,
) {
    let epi = bf16::Epilogue {
        bias: Some(&p[l.b..l.end()]),
        relu,
    };
    let from = idx.checked_sub(1);
    // Only hidden layers have ReLU; the output layer has no next layer to feed.
    let to = relu.then_some(idx);
    matmul_bf16(bf, p, l, idx, a, n, l.fan_out, dst, epi, from, to);
}

/// After [`forward_hidden`] in bf16: the first `cols` outputs of the last layer without bias,
/// into `dst (n × cols)`.
pub(crate) fn head_cols_bf16(
    layout: &[LayerLayout],
    p: &[f32],
    x: &[f32],
    n: usize,
    w: &mut MemberWork,
    cols: usize,
    dst: &mut [f32],
) {
    let last = layout.len() - 1;
    let a = if last == 0 { x } else { &w.acts[last - 1] };
    // Its own cache key: the packed weights hold only `cols` columns.
    let epi = bf16::Epilogue::default();
    let from = last.checked_sub(1);
    matmul_bf16(
        &mut w.bf,
        p,
        &layout[last],
        layout.len(),
        a,
        n,
        cols,
        dst,
        epi,
        from,
        None,
    );
}

/// bf16 `gw (fan_in × fan_out) = aᵀ g` for `a (n × fan_in)`, `g (n × fan_out)`.
fn weight_grad_bf16(bf: &mut Bf16Work, l: &LayerLayout, a: &[f32], g: &[f32], n: usize, gw: &mut [f32]) {
    let (mp, kp, np) = (bf16::pad(n), bf16::pad(l.fan_in), bf16::pad(l.fan_out));
    bf.a.grow(kp * mp / 2);
    bf16::pack_a_t(a, n, l.fan_in, l.fan_in, bf16::as_u16_mut(&mut bf.a[..]), mp, kp);
    bf.b.grow(mp / 2 * np);
    bf16::pack_b(g, n, l.fan_out, l.fan_out, &mut bf.b[..], mp, np);
    let shape = bf16::Shape {
        m: kp,
        n: np,
        k: mp,
        rows: l.fan_in,
        cols: l.fan_out,
        ldc: l.fan_out,
    };
    bf16::gemm(
        bf.path,
        bf16::as_u16(&bf.a[..]),
        &bf.b[..],
        gw,
        shape,
        bf16::Epilogue::default(),
    );
}

/// bf16 `da (n × fan_in) = g Wᵀ` for `g (n × fan_out)`.
fn input_grad_bf16(bf: &mut Bf16Work, p: &[f32], l: &LayerLayout, g: &[f32], n: usize, da: &mut [f32]) {
    let (mp, kp, np) = (bf16::pad(n), bf16::pad(l.fan_in), bf16::pad(l.fan_out));
    bf.a.grow(mp * np / 2);
    bf16::pack_a(
        g,
        n,
        l.fan_out,
        l.fan_out,
        bf16::as_u16_mut(&mut bf.a[..]),
        mp,
        np,
    );
    bf.b.grow(np / 2 * kp);
    bf16::pack_b_t(
        &p[l.w..l.b],
        l.fan_in,
        l.fan_out,
        l.fan_out,
        &mut bf.b[..],
        kp,
        np,
    );
    let shape = bf16::Shape {
        m: mp,
        n: kp,
        k: np,
        rows: n,
        cols: l.fan_in,
        ldc: l.fan_in,
    };
    bf16::gemm(
        bf.path,
        bf16::as_u16(&bf.a[..]),
        &bf.b[..],
        da,
        shape,
        bf16::Epilogue::default(),
    );
}

/// One layer forward in `precision`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn layer_forward(
    precision: Precision,
    bf: &mut Bf16Work,
    p: &[f32],
    l: &LayerLayout,
    idx: usize,
    a: &[f32],
    n: usize,
    dst: &mut [f32],
    relu: bool,
) {
    match precision {
        Precision::F32 => linear(p, l, a, n, dst, relu),
        Precision::Bf16 => linear_bf16(bf, p, l, idx, a, n, dst, relu),
    }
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
            precision: Precision::F32,
            bf: Bf16Work::default(),
        }
    }
}

impl MemberWork {
    /// Buffers for propagation in `precision`: in bf16 the weights are packed once, on first use,
    /// and must not change afterwards.
    pub(crate) fn bf16_fixed(arch: &Arch, cap: usize, precision: Precision) -> Self {
        let mut w = Self::new(arch, cap);
        w.precision = precision;
        w.bf.fixed_weights = true;
        w
    }
}

/// Hidden layers of one member (`p`) on `n` rows of `x (n × in_dim)`, into `w.acts`.
///
/// # Panics
/// If `n > w.cap` (a shape bug).
pub fn forward_hidden(layout: &[LayerLayout], p: &[f32], x: &[f32], n: usize, w: &mut MemberWork) {
    assert!(n <= w.cap);
    let MemberWork {
        acts, precision, bf, ..
    } = w;
    for (i, l) in layout[..layout.len() - 1].iter().enumerate() {
        if i == 0 {
            layer_forward(*precision, bf, p, l, i, x, n, &mut acts[0], true);
        } else {
            let (prev, cur) = acts.split_at_mut(i);
            layer_forward(*precision, bf, p, l, i, &prev[i - 1], n, &mut cur[0], true);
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
    let MemberWork {
        acts,
        out,
        precision,
        bf,
        ..
    } = w;
    let a = if last == 0 { x } else { &acts[last - 1] };
    layer_forward(*precision, bf, p, &layout[last], last, a, n, out, false);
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
        precision,
        bf,
        ..
    } = w;
    let use_bf16 = *precision == Precision::Bf16;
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
        if use_bf16 {
            weight_grad_bf16(bf, l, a, g, n, gw);
        } else {
            matmul(
                view_mut(gw, l.fan_in, l.fan_out),
                Accum::Replace,
                view(a, n, l.fan_in).transpose(),
                view(g, n, l.fan_out),
                1.0f32,
                Par::Seq,
            );
            zeroupper();
        }
        // db = column sums of g, in row order.
        // The output layer's db here; a hidden layer's was summed when its mask was applied.
        if i == last {
            simd::colsum(&g[..n * l.fan_out], gb);
        }
        let wt = view(&p[l.w..l.b], l.fan_in, l.fan_out).transpose();
        if i > 0 {
            // da = g Wᵀ, then through the ReLU: dz = da where a > 0.
            if use_bf16 {
                input_grad_bf16(bf, p, l, g, n, nxt);
            } else {
                matmul(
                    view_mut(nxt, n, l.fan_in),
                    Accum::Replace,
                    view(g, n, l.fan_out),
                    wt,
                    1.0f32,
                    Par::Seq,
                );
                zeroupper();
            }
            let lb = &layout[i - 1];
            let db_below = &mut grad[lb.b..lb.end()];
            simd::relu_mask_colsum(&mut nxt[..n * l.fan_in], &a[..n * l.fan_in], db_below);
        } else if let Some(gx) = g_x.as_deref_mut() {
            if use_bf16 {
                input_grad_bf16(bf, p, l, g, n, gx);
                continue;
            }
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

    /// Weights packed (and, on the portable path, widened) once for a propagation give the bits
    /// of packing them for every product: whole forward passes and the mean head's columns, on
    /// every bf16 path this CPU has, over calls with different row counts.
    #[test]
    fn fixed_bf16_weights_give_the_bits_of_packing_every_time() {
        use rand::RngExt;
        let arch = Arch {
            members: 1,
            in_dim: 42,
            hidden: vec![100, 70],
            out_dim: 44,
        };
        let e = Ensemble::init(arch.clone(), &mut [crate::rng::task_rng(5, 0)]);
        let cap = 75;
        let mut r = crate::rng::rng(6);
        let x: Vec<f32> = (0..cap * arch.in_dim)
            .map(|_| r.random_range(-2.0f32..2.0))
            .collect();
        for path in bf16::paths() {
            let work = |fixed: bool| {
                let mut w = MemberWork::new(&arch, cap);
                w.precision = Precision::Bf16;
                w.bf = Bf16Work::with_path(path);
                w.bf.fixed_weights = fixed;
                w
            };
            let (mut once, mut every) = (work(true), work(false));
            for n in [75, 5, 33, 75] {
                forward_member(&e.layout, &e.params, &x, n, &mut once);
                forward_member(&e.layout, &e.params, &x, n, &mut every);
                let o = n * arch.out_dim;
                assert_eq!(once.out[..o], every.out[..o], "{path:?} forward, {n} rows");
                let (mut h1, mut h2) = (vec![0.0; n * 22], vec![0.0; n * 22]);
                forward_hidden(&e.layout, &e.params, &x, n, &mut once);
                head_cols_bf16(&e.layout, &e.params, &x, n, &mut once, 22, &mut h1);
                forward_hidden(&e.layout, &e.params, &x, n, &mut every);
                head_cols_bf16(&e.layout, &e.params, &x, n, &mut every, 22, &mut h2);
                assert_eq!(h1, h2, "{path:?} mean head, {n} rows");
                assert!(h1.iter().all(|v| v.is_finite()));
            }
        }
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
