//! bf16 matmuls with f32 accumulation: `C = A @ B` with `A` row-major bf16 and `B` in the
//! pair-interleaved layout of AMX / `vdpbf16ps` (row `p` holds, per column `j`, the bf16 pair
//! `B[2p][j], B[2p+1][j]` as one 32-bit word), every dimension padded to a multiple of 32.
//!
//! Two paths: AMX tiles (`tdpbf16ps`, 2 × 2 tiles of 16 × 16 per block) where the CPU and OS
//! allow it, else a portable loop. Both see the same bf16 inputs; they differ only in the order
//! of the f32 additions (AMX adds each 32-long dot product of a tile step as one), so results are
//! deterministic per CPU and independent of the thread count.

use crate::model::simd::simd_fn;

/// Padding granularity of every dimension.
pub const PAD: usize = 32;

/// `n` rounded up to a multiple of [`PAD`].
#[inline]
pub fn pad(n: usize) -> usize {
    n.div_ceil(PAD) * PAD
}

/// `x` rounded to bf16 (nearest, ties to even), as `vcvtneps2bf16` does for finite values.
#[inline(always)]
pub fn to_bf16(x: f32) -> u16 {
    let b = x.to_bits();
    // Branch-free so that the packing loops vectorise; NaNs stay (quiet) NaNs.
    let r = (b.wrapping_add(0x7fff + ((b >> 16) & 1)) >> 16) as u16;
    let q = ((b >> 16) | 0x40) as u16;
    if x.is_nan() { q } else { r }
}

/// The f32 value of a bf16.
#[inline(always)]
pub fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

simd_fn! {
/// `dst (rp × cp)` = `src (rows × cols, row stride ld)` in bf16, zero-padded.
pub fn pack_rows(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u16], rp: usize, cp: usize) {
    assert!(rows <= rp && cols <= cp && dst.len() >= rp * cp);
    for r in 0..rp {
        let d = &mut dst[r * cp..(r + 1) * cp];
        if r < rows {
            for (o, &v) in d.iter_mut().zip(&src[r * ld..r * ld + cols]) {
                *o = to_bf16(v);
            }
            d[cols..].fill(0);
        } else {
            d.fill(0);
        }
    }
}
}

simd_fn! {
/// `dst (rp/2 × cp)` words: `dst[p][j] = (src[2p][j], src[2p+1][j])` of `src (rows × cols,
/// row stride ld)` in bf16, zero-padded: the `B` operand of `A @ src`.
pub fn pack_pairs(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u32], rp: usize, cp: usize) {
    assert!(rows <= rp && cols <= cp && rp.is_multiple_of(2) && dst.len() >= rp / 2 * cp);
    for p in 0..rp / 2 {
        let d = &mut dst[p * cp..(p + 1) * cp];
        let (r0, r1) = (2 * p, 2 * p + 1);
        if r1 < rows {
            let (s0, s1) = (&src[r0 * ld..r0 * ld + cols], &src[r1 * ld..r1 * ld + cols]);
            for ((o, &a), &b) in d.iter_mut().zip(s0).zip(s1) {
                *o = to_bf16(a) as u32 | (to_bf16(b) as u32) << 16;
            }
        } else if r0 < rows {
            for (o, &a) in d.iter_mut().zip(&src[r0 * ld..r0 * ld + cols]) {
                *o = to_bf16(a) as u32;
            }
        } else {
            d[..cols].fill(0);
        }
        d[cols..].fill(0);
    }
}
}

/// The bf16 halves of pair words, low half first (`u16` alignment divides `u32`'s).
pub fn as_u16(w: &[u32]) -> &[u16] {
    // SAFETY: any u32 is two valid u16; the alignment of u32 satisfies u16's, so the prefix and
    // suffix are empty.
    unsafe { w.align_to::<u16>().1 }
}

/// Mutable [`as_u16`].
pub fn as_u16_mut(w: &mut [u32]) -> &mut [u16] {
    // SAFETY: as in `as_u16`; every u16 pattern written back is a valid part of a u32.
    unsafe { w.align_to_mut::<u16>().1 }
}

simd_fn! {
/// `dst (cols × rows) = srcᵀ` of `src (rows × cols)`, in 16 × 16 blocks.
fn transpose_u32(src: &[u32], rows: usize, cols: usize, dst: &mut [u32]) {
    assert!(src.len() >= rows * cols && dst.len() >= rows * cols);
    for r0 in (0..rows).step_by(16) {
        let rb = (rows - r0).min(16);
        for c0 in (0..cols).step_by(16) {
            for c in c0..(c0 + 16).min(cols) {
                let d = &mut dst[c * rows + r0..c * rows + r0 + rb];
                for (k, o) in d.iter_mut().enumerate() {
                    *o = src[(r0 + k) * cols + c];
                }
            }
        }
    }
}
}

/// `dst (cp × rp bf16, as rp/2 words a row)` = `srcᵀ` of `src (rows × cols, row stride ld)`,
/// zero-padded: the `A` operand of `srcᵀ @ B` (through [`pack_pairs`] and a word transpose;
/// `tmp` is scratch).
#[allow(clippy::too_many_arguments)]
pub fn pack_rows_t(
    src: &[f32],
    rows: usize,
    cols: usize,
    ld: usize,
    dst: &mut [u32],
    rp: usize,
    cp: usize,
    tmp: &mut Vec<u32>,
) {
    if tmp.len() < rp / 2 * cp {
        tmp.resize(rp / 2 * cp, 0);
    }
    pack_pairs(src, rows, cols, ld, tmp, rp, cp);
    transpose_u32(tmp, rp / 2, cp, dst);
}

/// `dst (cp/2 × rp)` words: `dst[p][i] = (src[i][2p], src[i][2p+1])` of `src (rows × cols, row
/// stride ld)` in bf16, zero-padded: the `B` operand of `A @ srcᵀ` (through [`pack_rows`] and a
/// word transpose; `tmp` is scratch).
#[allow(clippy::too_many_arguments)]
pub fn pack_pairs_t(
    src: &[f32],
    rows: usize,
    cols: usize,
    ld: usize,
    dst: &mut [u32],
    rp: usize,
    cp: usize,
    tmp: &mut Vec<u32>,
) {
    assert!(cp.is_multiple_of(2));
    if tmp.len() < rp * cp / 2 {
        tmp.resize(rp * cp / 2, 0);
    }
    pack_rows(src, rows, cols, ld, as_u16_mut(tmp), rp, cp);
    transpose_u32(tmp, rp, cp / 2, dst);
}

/// Which implementation [`gemm`] runs on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bf16Path {
    /// AMX-BF16 tiles.
    Amx,
    /// Plain loops (f32 products of bf16 values, summed in `k` order).
    Portable,
}

/// 0: detect; 1: portable; 2: AMX (see [`force_path`]).
static FORCED: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Makes [`Bf16Path::detect`] return `path` (or detect again with `None`) for work created
/// afterwards: lets tests run every path through the whole training and propagation code.
#[doc(hidden)]
pub fn force_path(path: Option<Bf16Path>) {
    let v = match path {
        None => 0,
        Some(Bf16Path::Portable) => 1,
        Some(Bf16Path::Amx) => 2,
    };
    FORCED.store(v, std::sync::atomic::Ordering::SeqCst);
}

impl Bf16Path {
    /// The best path this CPU and OS allow (unless [`force_path`] chose one).
    pub fn detect() -> Self {
        match FORCED.load(std::sync::atomic::Ordering::SeqCst) {
            1 => return Self::Portable,
            2 => return Self::Amx,
            _ => {}
        }
        if super::amx::available() {
            Self::Amx
        } else {
            Self::Portable
        }
    }

    /// Name in bench output.
    pub fn name(self) -> &'static str {
        match self {
            Self::Amx => "bf16_amx",
            Self::Portable => "bf16_portable",
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn check(a: &[u16], lda: usize, b: &[u32], ldb: usize, c: &[f32], ldc: usize, m: usize, n: usize, k: usize) {
    assert!(
        m.is_multiple_of(PAD) && n.is_multiple_of(PAD) && k.is_multiple_of(PAD),
        "unpadded {m}×{n}×{k}"
    );
    assert!(lda >= k && ldb >= n && ldc >= n);
    assert!(m == 0 || a.len() >= (m - 1) * lda + k);
    assert!(k == 0 || b.len() >= (k / 2 - 1) * ldb + n);
    assert!(m == 0 || c.len() >= (m - 1) * ldc + n);
}

/// `c (m × n, row stride ldc) = a (m × k bf16, row stride lda) @ b (k/2 × n pair words, row
/// stride ldb)` on `path`, accumulated in f32; `m`, `n`, `k` multiples of [`PAD`].
///
/// # Panics
/// On unpadded dimensions or slices too short for them, or `Amx` on a CPU without it.
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    path: Bf16Path,
    a: &[u16],
    lda: usize,
    b: &[u32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    m: usize,
    n: usize,
    k: usize,
) {
    check(a, lda, b, ldb, c, ldc, m, n, k);
    if m == 0 || n == 0 {
        return;
    }
    match path {
        Bf16Path::Amx => {
            assert!(super::amx::available(), "AMX requested on a CPU without it");
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AMX is available; `check` verified every tile access lies inside the slices
            // (rows < m, columns < n, depth < k, with the given strides).
            unsafe {
                gemm_amx(a.as_ptr(), lda, b.as_ptr(), ldb, c.as_mut_ptr(), ldc, m, n, k)
            }
        }
        Bf16Path::Portable => gemm_portable(a, lda, b, ldb, c, ldc, m, n, k),
    }
}

#[allow(clippy::too_many_arguments)]
fn gemm_portable(
    a: &[u16],
    lda: usize,
    b: &[u32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    m: usize,
    n: usize,
    k: usize,
) {
    for i in 0..m {
        let ci = &mut c[i * ldc..i * ldc + n];
        ci.fill(0.0);
        let ai = &a[i * lda..i * lda + k];
        for p in 0..k / 2 {
            let (x0, x1) = (from_bf16(ai[2 * p]), from_bf16(ai[2 * p + 1]));
            for (o, &w) in ci.iter_mut().zip(&b[p * ldb..p * ldb + n]) {
                *o += x0 * from_bf16(w as u16) + x1 * from_bf16((w >> 16) as u16);
            }
        }
    }
}

/// The AMX kernel: 32 × 32 blocks of `c` (tiles 0-3), two 16-row tiles of `a` (4, 5) and two
/// 16-column tiles of `b` (6, 7) per 32-deep step.
///
/// # Safety
/// AMX available; dimensions and slices as checked by `check`.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_amx(
    a: *const u16,
    lda: usize,
    b: *const u32,
    ldb: usize,
    c: *mut f32,
    ldc: usize,
    m: usize,
    n: usize,
    k: usize,
) {
    use std::arch::asm;
    let cfg = super::amx::TileConfig::full();
    let (sa, sb, sc) = (lda * 2, ldb * 4, ldc * 4);
    // SAFETY: see the function's contract; every pointer below stays inside its slice.
    unsafe {
        cfg.load();
        for i in (0..m).step_by(32) {
            for j in (0..n).step_by(32) {
                let c0 = c.add(i * ldc + j);
                asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    "2:",
                    "tileloadd tmm4, [{a0} + {sa}*1]",
                    "tileloadd tmm6, [{b0} + {sb}*1]",
                    "tdpbf16ps tmm0, tmm4, tmm6",
                    "tileloadd tmm7, [{b1} + {sb}*1]",
                    "tdpbf16ps tmm1, tmm4, tmm7",
                    "tileloadd tmm5, [{a1} + {sa}*1]",
                    "tdpbf16ps tmm2, tmm5, tmm6",
                    "tdpbf16ps tmm3, tmm5, tmm7",
                    "add {a0}, 64",
                    "add {a1}, 64",
                    "add {b0}, {bstep}",
                    "add {b1}, {bstep}",
                    "dec {kc}",
                    "jnz 2b",
                    "tilestored [{c0} + {sc}*1], tmm0",
                    "tilestored [{c1} + {sc}*1], tmm1",
                    "tilestored [{c2} + {sc}*1], tmm2",
                    "tilestored [{c3} + {sc}*1], tmm3",
                    a0 = inout(reg) a.add(i * lda) => _,
                    a1 = inout(reg) a.add((i + 16) * lda) => _,
                    b0 = inout(reg) b.add(j) => _,
                    b1 = inout(reg) b.add(j + 16) => _,
                    kc = inout(reg) k / 32 => _,
                    sa = in(reg) sa,
                    sb = in(reg) sb,
                    sc = in(reg) sc,
                    bstep = in(reg) 16 * sb,
                    c0 = in(reg) c0,
                    c1 = in(reg) c0.add(16),
                    c2 = in(reg) c0.add(16 * ldc),
                    c3 = in(reg) c0.add(16 * ldc + 16),
                    options(nostack),
                );
            }
        }
        super::amx::release();
    }
}

/// Reference: `c = a @ b` of the same bf16 inputs summed in f64, then rounded to f32.
#[allow(clippy::too_many_arguments)]
pub fn gemm_reference(
    a: &[u16],
    lda: usize,
    b: &[u32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    m: usize,
    n: usize,
    k: usize,
) {
    check(a, lda, b, ldb, c, ldc, m, n, k);
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f64;
            for p in 0..k / 2 {
                let w = b[p * ldb + j];
                s += from_bf16(a[i * lda + 2 * p]) as f64 * from_bf16(w as u16) as f64
                    + from_bf16(a[i * lda + 2 * p + 1]) as f64 * from_bf16((w >> 16) as u16) as f64;
            }
            c[i * ldc + j] = s as f32;
        }
    }
}

/// Every bf16 path this CPU runs (the portable one always).
pub fn paths() -> Vec<Bf16Path> {
    let mut v = vec![Bf16Path::Portable];
    if super::amx::available() {
        v.push(Bf16Path::Amx);
    }
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn rounding_is_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        assert_eq!(from_bf16(to_bf16(1.0 + 1.0 / 256.0)), 1.0);
        assert_eq!(from_bf16(to_bf16(1.0 + 3.0 / 256.0)), 1.0 + 4.0 / 256.0);
        assert_eq!(from_bf16(to_bf16(-2.5)), -2.5);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
    }

    /// Each path this CPU has against the f64 reference, on padded operands built by every packer.
    #[test]
    fn every_path_matches_the_reference() {
        let mut rng = crate::rng::rng(5);
        let (rows, inner, cols) = (45, 70, 37);
        let x: Vec<f32> = (0..rows * inner)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let w: Vec<f32> = (0..inner * cols)
            .map(|_| rng.random_range(-1.0f32..1.0))
            .collect();
        let (mp, kp, np) = (pad(rows), pad(inner), pad(cols));
        // x @ w, with x packed by rows and w by pairs.
        let mut a = vec![0u16; mp * kp];
        pack_rows(&x, rows, inner, inner, &mut a, mp, kp);
        let mut b = vec![0u32; kp / 2 * np];
        pack_pairs(&w, inner, cols, cols, &mut b, kp, np);
        // The same product as (xᵀ)ᵀ @ (wᵀ)ᵀ through the transposing packers.
        let xt: Vec<f32> = (0..inner * rows)
            .map(|i| x[(i % rows) * inner + i / rows])
            .collect();
        let wt: Vec<f32> = (0..cols * inner)
            .map(|i| w[(i % inner) * cols + i / inner])
            .collect();
        let mut tmp = vec![];
        let mut a_t = vec![0u32; mp * kp / 2];
        pack_rows_t(&xt, inner, rows, rows, &mut a_t, kp, mp, &mut tmp);
        let mut b_t = vec![0u32; kp / 2 * np];
        pack_pairs_t(&wt, cols, inner, inner, &mut b_t, np, kp, &mut tmp);
        assert_eq!(a, as_u16(&a_t));
        assert_eq!(b, b_t);
        let mut want = vec![0.0f32; mp * np];
        gemm_reference(&a, kp, &b, np, &mut want, np, mp, np, kp);
        // Exact products in f64 of the unrounded inputs differ from `want` by the bf16 rounding.
        let exact = (0..cols).map(|j| {
            (0..inner)
                .map(|p| x[p] as f64 * w[p * cols + j] as f64)
                .sum::<f64>()
        });
        for (j, e) in exact.enumerate() {
            assert!((e - want[j] as f64).abs() < 0.05, "{j}: {e} vs {}", want[j]);
        }
        for path in paths() {
            let mut got = vec![f32::NAN; mp * np];
            gemm(path, &a, kp, &b, np, &mut got, np, mp, np, kp);
            for (i, (g, r)) in got.iter().zip(&want).enumerate() {
                assert!(
                    (g - r).abs() <= 1e-5 * (1.0 + r.abs()),
                    "{path:?} [{i}]: {g} vs {r}"
                );
            }
            // Padding rows and columns come out zero.
            assert!(got[rows * np..].iter().all(|&v| v == 0.0));
        }
    }
}
