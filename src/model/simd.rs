//! Elementwise kernels of the model (bias + ReLU, ReLU mask, column sums, the Gaussian loss,
//! Adam), compiled for AVX-512 and AVX2 and chosen at run time, with exp/log written out so that
//! they vectorise (libm's scalar calls do not, and pay an SSE/AVX transition after faer's
//! AVX-512 kernels).
//!
//! Results do not depend on the instruction set: Rust never contracts `a * b + c` into an FMA, so
//! every variant rounds the same way.

// The polynomial coefficients are Cephes' decimal constants, kept verbatim.
#![allow(clippy::excessive_precision)]

/// Defines `fn $name(..)` that runs its body compiled for the best of AVX-512 / AVX2+FMA / the
/// baseline, detected at run time (std caches the detection).
macro_rules! simd_fn {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident : $ty:ty),* $(,)?) $(-> $ret:ty)? $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            #[inline(always)]
            fn imp($($arg: $ty),*) $(-> $ret)? $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
                unsafe fn v4($($arg: $ty),*) $(-> $ret)? { imp($($arg),*) }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn v3($($arg: $ty),*) $(-> $ret)? { imp($($arg),*) }
                if std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512bw")
                {
                    // SAFETY: the features v4 is compiled for were detected just above.
                    return unsafe { v4($($arg),*) };
                }
                if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                    // SAFETY: as above, for v3.
                    return unsafe { v3($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}

pub(crate) use simd_fn;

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

/// `exp(x)` in f32 (Cephes `expf`, relative error ~1e-7), branch-free so that it vectorises.
/// Inputs are clamped to `[-87.3, 88.7]`.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.3, 88.7);
    // Round to nearest with the 1.5·2^23 trick (no libm floor on the baseline).
    let t = x * std::f32::consts::LOG2_E;
    let fx = (t + 12_582_912.0) - 12_582_912.0;
    let r = x - fx * 0.693_359_375 - fx * -2.121_944_4e-4;
    let z = r * r;
    let mut p = 1.987_569_1e-4f32;
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        5.000_000_1e-1,
    ] {
        p = p * r + c;
    }
    let y = p * z + r + 1.0;
    // 2^fx by building the exponent bits; fx is in [-126, 128], and 2^128 overflows only for
    // x > 88.7, excluded by the clamp (fx ≤ 128 with r < 0 then).
    let e = (fx as i32).clamp(-126, 127);
    let scale = f32::from_bits(((e + 127) as u32) << 23);
    let y = y * scale;
    // fx = 128 only when x ≈ 88.7: one more doubling.
    if fx as i32 > 127 { y * 2.0 } else { y }
}

/// `ln(x)` in f32 for finite `x > 0` (Cephes `logf`), branch-free.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 126;
    // Mantissa in [0.5, 1).
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f00_0000);
    let small = m < std::f32::consts::FRAC_1_SQRT_2;
    e -= small as i32;
    let x = if small { m + m - 1.0 } else { m - 1.0 };
    let z = x * x;
    let mut p = 7.037_683_6e-2f32;
    for c in [
        -1.151_461e-1,
        1.167_699_9e-1,
        -1.242_014_1e-1,
        1.424_932_3e-1,
        -1.666_805_8e-1,
        2.000_071_4e-1,
        -2.499_999_4e-1,
        3.333_333_1e-1,
    ] {
        p = p * x + c;
    }
    let fe = e as f32;
    let y = x * z * p + fe * -2.121_944_4e-4 - 0.5 * z;
    x + y + fe * 0.693_359_375
}

/// `(softplus(z), sigmoid(z))` with one exp: `softplus(z) = max(z, 0) + ln(1 + e^{-|z|})`.
#[inline(always)]
pub fn softplus_sigmoid(z: f32) -> (f32, f32) {
    let t = exp(-z.abs());
    let u = 1.0 + t;
    let sp = z.max(0.0) + ln(u);
    let sg = if z >= 0.0 { 1.0 / u } else { t / u };
    (sp, sg)
}

simd_fn! {
    /// `dst[r, :] += b` for every row, then ReLU if `relu`.
    pub fn bias_act(dst: &mut [f32], b: &[f32], relu: bool) {
        let w = b.len();
        for row in dst.chunks_exact_mut(w) {
            if relu {
                for (x, &bb) in row.iter_mut().zip(b) {
                    *x = (*x + bb).max(0.0);
                }
            } else {
                for (x, &bb) in row.iter_mut().zip(b) {
                    *x += bb;
                }
            }
        }
    }
}

simd_fn! {
    /// ReLU(`dst + b`) on a column-major `dst (rows × b.len())`: column `j` gets `b[j]`.
    pub fn bias_act_cols(dst: &mut [f32], b: &[f32], rows: usize) {
        for (col, &bb) in dst.chunks_exact_mut(rows).zip(b) {
            for x in col.iter_mut() {
                *x = (*x + bb).max(0.0);
            }
        }
    }
}

simd_fn! {
    /// `d = 0` wherever `a <= 0` (the ReLU derivative, from post-activation values) on
    /// `d (rows × out.len())`, and `out` = the column sums of the masked `d`
    /// (in row order): one pass instead of two.
    pub fn relu_mask_colsum(d: &mut [f32], a: &[f32], out: &mut [f32]) {
        out.fill(0.0);
        let w = out.len();
        for (dr, ar) in d.chunks_exact_mut(w).zip(a.chunks_exact(w)) {
            for ((d, &a), s) in dr.iter_mut().zip(ar).zip(out.iter_mut()) {
                let v = if a > 0.0 { *d } else { 0.0 };
                *d = v;
                *s += v;
            }
        }
    }
}

simd_fn! {
    /// `out = column sums of g (rows of out.len())`, summed in row order.
    pub fn colsum(g: &[f32], out: &mut [f32]) {
        out.fill(0.0);
        for row in g.chunks_exact(out.len()) {
            for (s, &v) in out.iter_mut().zip(row) {
                *s += v;
            }
        }
    }
}

simd_fn! {
    /// One Adam step with coupled decay on a tensor: `g' = g + wd p`, PyTorch's update.
    pub fn adam(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: [f32; 6]) {
        let [wd, b1, b2, step, inv_bc2s, eps] = k;
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = g + wd * *p;
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            let denom = v.sqrt() * inv_bc2s + eps;
            *p -= step * (*m / denom);
        }
    }
}

/// Elements per block of [`gaussian_nll`]: the per-block scratch lives on the stack.
const NLL_BLOCK: usize = 1024;

/// Loss terms and gradients of `m` flat elements (one vector loop over the block).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn nll_block(
    mu: &[f32],
    raw: &[f32],
    y: &[f32],
    bounds: [f32; 2],
    scale: f32,
    terms: &mut [f32],
    g_mu: &mut [f32],
    g_ls: &mut [f32],
) {
    let [max, min] = bounds;
    let it = mu
        .iter()
        .zip(raw)
        .zip(y)
        .zip(terms.iter_mut())
        .zip(g_mu.iter_mut())
        .zip(g_ls.iter_mut());
    for (((((&mu, &raw), &y), t), gm), gl) in it {
        let (sp1, sg1) = softplus_sigmoid(max - raw);
        let ls1 = max - sp1;
        let (sp2, sg2) = softplus_sigmoid(ls1 - min);
        let ls = min + sp2;
        let inv_var = exp(-2.0 * ls);
        let e = mu - y;
        let e2v = e * e * inv_var;
        *t = e2v + 2.0 * ls;
        *gm = scale * 2.0 * e * inv_var;
        *gl = scale * (2.0 - 2.0 * e2v) * (sg1 * sg2);
    }
}

simd_fn! {
    /// The study's Gaussian NLL (no constants) of rows `out = [mu (d), raw log-std (d)]` against
    /// `y (d)`: returns the sum over rows (f64, row order; each row summed in f32 in dimension
    /// order) of `sum_j (mu - y)^2 e^{-2 ls} + 2 ls`, with `ls` the soft-bounded log-std; if `g` is
    /// non-empty writes `scale ·` the gradient with respect to `out` there.
    ///
    /// Rows are gathered into flat blocks first: a loop over one row's `d` (22 for the arm) would
    /// be too short to vectorise.
    pub fn gaussian_nll(out: &[f32], y: &[f32], d: usize, bounds: [f32; 2], scale: f32, g: &mut [f32]) -> f64 {
        let grad = !g.is_empty();
        let n = y.len() / d;
        let mut total = 0.0f64;
        let mut mu = [0.0f32; NLL_BLOCK];
        let mut raw = [0.0f32; NLL_BLOCK];
        let mut terms = [0.0f32; NLL_BLOCK];
        let mut g_mu = [0.0f32; NLL_BLOCK];
        let mut g_ls = [0.0f32; NLL_BLOCK];
        if d > NLL_BLOCK {
            // Very wide outputs: one row at a time, in blocks of dimensions.
            for r in 0..n {
                let (o, yr) = (&out[r * 2 * d..(r + 1) * 2 * d], &y[r * d..(r + 1) * d]);
                let mut row = 0.0f32;
                for j0 in (0..d).step_by(NLL_BLOCK) {
                    let w = (d - j0).min(NLL_BLOCK);
                    let (t, gm, gl) = (&mut terms[..w], &mut g_mu[..w], &mut g_ls[..w]);
                    nll_block(&o[j0..j0 + w], &o[d + j0..d + j0 + w], &yr[j0..j0 + w], bounds, scale, t, gm, gl);
                    for &t in t.iter() {
                        row += t;
                    }
                    if grad {
                        let gr = &mut g[r * 2 * d..(r + 1) * 2 * d];
                        gr[j0..j0 + w].copy_from_slice(gm);
                        gr[d + j0..d + j0 + w].copy_from_slice(gl);
                    }
                }
                total += row as f64;
            }
            return total;
        }
        let rows_blk = NLL_BLOCK / d;
        let mut r0 = 0;
        while r0 < n {
            let rb = rows_blk.min(n - r0);
            let m = rb * d;
            for r in 0..rb {
                let o = &out[(r0 + r) * 2 * d..(r0 + r + 1) * 2 * d];
                mu[r * d..(r + 1) * d].copy_from_slice(&o[..d]);
                raw[r * d..(r + 1) * d].copy_from_slice(&o[d..]);
            }
            let (t, gm, gl) = (&mut terms[..m], &mut g_mu[..m], &mut g_ls[..m]);
            nll_block(&mu[..m], &raw[..m], &y[r0 * d..r0 * d + m], bounds, scale, t, gm, gl);
            for r in 0..rb {
                let mut row = 0.0f32;
                for &v in &t[r * d..(r + 1) * d] {
                    row += v;
                }
                total += row as f64;
            }
            if grad {
                for r in 0..rb {
                    let gr = &mut g[(r0 + r) * 2 * d..(r0 + r + 1) * 2 * d];
                    gr[..d].copy_from_slice(&gm[r * d..(r + 1) * d]);
                    gr[d..].copy_from_slice(&gl[r * d..(r + 1) * d]);
                }
            }
            r0 += rb;
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_ln_are_accurate() {
        let mut worst = (0.0f64, 0.0f64);
        for i in 0..200_001 {
            let x = -80.0 + 160.0 * i as f64 / 200_000.0;
            let got = exp(x as f32) as f64;
            let want = (x as f32 as f64).exp();
            worst.0 = worst.0.max(((got - want) / want).abs());
            let u = 1e-30f64 * (1e60f64).powf(i as f64 / 200_000.0);
            let got = ln(u as f32) as f64;
            let want = (u as f32 as f64).ln();
            worst.1 = worst.1.max((got - want).abs() / want.abs().max(1.0));
        }
        assert!(worst.0 < 3e-7 && worst.1 < 3e-7, "{worst:?}");
        assert_eq!(exp(-200.0), exp(-87.3));
        assert!(exp(100.0).is_finite());
        assert_eq!(ln(1.0), 0.0);
    }

    #[test]
    fn softplus_and_sigmoid() {
        for &z in &[-30.0f32, -3.0, -0.5, 0.0, 0.5, 3.0, 30.0] {
            let (sp, sg) = softplus_sigmoid(z);
            let zf = z as f64;
            let want_sp = zf.max(0.0) + (-zf.abs()).exp().ln_1p();
            assert!((sp as f64 - want_sp).abs() < 1e-6 * want_sp.max(1.0), "{z}");
            assert!((sg as f64 - 1.0 / (1.0 + (-zf).exp())).abs() < 1e-6, "{z}");
        }
    }
}
