//! bf16 matmuls with f32 accumulation: `C = A @ B` with both operands packed, once per matmul
//! (or once per model, for fixed weights), into *tile panels*: every 16 × 64-byte AMX tile of an
//! operand is one contiguous KiB, tiles in the order the kernel reads them. A tile load then
//! touches 16 consecutive cache lines (row-strided operands put a whole panel of 256 rows into 2–4
//! L1 sets, so every load missed L1), and the hardware prefetcher sees one stream per operand.
//!
//! - `A (m × k)` bf16: tile `(i/16, c/32)` holds rows `i..i+16`, depths `c..c+32`, row-major; the
//!   tiles of one 16-row strip are consecutive ([`a_index`]).
//! - `B (k × n)` in the pair-interleaved layout of AMX / `vdpbf16ps`: pair row `p` holds, per
//!   column `j`, the bf16 pair `B[2p][j], B[2p+1][j]` as one 32-bit word; tile `(j/16, p/16)` holds
//!   16 pair rows × 16 columns, the tiles of one 16-column strip consecutive ([`b_index`]).
//!
//! Every dimension is padded to a multiple of 32. The product is stored straight into the
//! caller's (unpadded) `C`, with an optional bias + ReLU applied to each tile while it is in L1.
//!
//! Two paths: AMX tiles (`tdpbf16ps`, 2 × 2 tiles of 16 × 16 per block) where the CPU and OS
//! allow it, else the panels widened to f32 and multiplied by faer's f32 kernels. Both see the
//! same bf16 inputs; they differ only in the order of the f32 additions (AMX adds each 32-long
//! dot product of a tile step as one), so results are deterministic per CPU and independent of
//! the thread count.

use crate::model::simd::simd_fn;

/// Padding granularity of every dimension.
pub const PAD: usize = 32;

/// u16 per A tile (16 rows × 32 bf16).
const TA: usize = 512;
/// Words per B tile (16 pair rows × 16 columns).
const TB: usize = 256;

/// `n` rounded up to a multiple of [`PAD`].
#[inline]
pub fn pad(n: usize) -> usize {
    n.div_ceil(PAD) * PAD
}

/// Position of element `(i, c)` in the A panel of a `_ × kp` operand.
#[inline(always)]
pub fn a_index(kp: usize, i: usize, c: usize) -> usize {
    ((i / 16) * (kp / 32) + c / 32) * TA + (i % 16) * 32 + c % 32
}

/// Position of pair word `(p, j)` in the B panel of a `kp × _` operand.
#[inline(always)]
pub fn b_index(kp: usize, p: usize, j: usize) -> usize {
    ((j / 16) * (kp / 32) + p / 16) * TB + (p % 16) * 16 + j % 16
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

/// The pair word of two values.
#[inline(always)]
fn pair(lo: f32, hi: f32) -> u32 {
    to_bf16(lo) as u32 | (to_bf16(hi) as u32) << 16
}

simd_fn! {
/// [`pack_a`] in plain loops.
pub fn pack_a_portable(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u16], rp: usize, cp: usize) {
    assert!(rows <= rp && cols <= cp && rp.is_multiple_of(16) && cp.is_multiple_of(32));
    assert!(dst.len() >= rp * cp && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
    let kt = cp / 32;
    for r in 0..rp {
        for t in 0..kt {
            let d = &mut dst[((r / 16) * kt + t) * TA + (r % 16) * 32..][..32];
            let c0 = t * 32;
            let w = if r < rows { cols.saturating_sub(c0).min(32) } else { 0 };
            if w > 0 {
                for (o, &v) in d[..w].iter_mut().zip(&src[r * ld + c0..r * ld + c0 + w]) {
                    *o = to_bf16(v);
                }
            }
            d[w..].fill(0);
        }
    }
}
}

simd_fn! {
/// [`pack_b`] in plain loops.
pub fn pack_b_portable(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u32], rp: usize, cp: usize) {
    assert!(rows <= rp && cols <= cp && rp.is_multiple_of(32) && cp.is_multiple_of(16));
    assert!(dst.len() >= rp / 2 * cp && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
    let kt = rp / 32;
    for p in 0..rp / 2 {
        let (r0, r1) = (2 * p, 2 * p + 1);
        for t in 0..cp / 16 {
            let d = &mut dst[(t * kt + p / 16) * TB + (p % 16) * 16..][..16];
            let j0 = t * 16;
            let w = cols.saturating_sub(j0).min(16);
            if w > 0 && r1 < rows {
                let (s0, s1) = (&src[r0 * ld + j0..][..w], &src[r1 * ld + j0..][..w]);
                for ((o, &a), &b) in d.iter_mut().zip(s0).zip(s1) {
                    *o = pair(a, b);
                }
                d[w..].fill(0);
            } else if w > 0 && r0 < rows {
                for (o, &a) in d.iter_mut().zip(&src[r0 * ld + j0..][..w]) {
                    *o = to_bf16(a) as u32;
                }
                d[w..].fill(0);
            } else {
                d.fill(0);
            }
        }
    }
}
}

/// `dst[c * 16 + r] = t[r * 16 + c]`.
#[inline(always)]
fn transpose16(t: &[u32; 256], dst: &mut [u32]) {
    let dst: &mut [u32; 256] = (&mut dst[..256]).try_into().expect("256 words");
    for r in 0..16 {
        for c in 0..16 {
            dst[c * 16 + r] = t[r * 16 + c];
        }
    }
}

simd_fn! {
/// [`pack_a_t`] in plain loops.
pub fn pack_a_t_portable(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u16], rp: usize, cp: usize) {
    assert!(rows <= rp && cols <= cp && rp.is_multiple_of(32) && cp.is_multiple_of(16));
    assert!(dst.len() >= rp * cp && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
    let dst = as_words_mut(dst);
    let kt = rp / 32;
    let mut t = [0u32; 256];
    // Word `(i, p)` of the panel is `(src[2p][i], src[2p+1][i])`: blocks of 16 `p` × 16 `i` built
    // row by row of `src`, then transposed into their tile.
    for it in 0..cp / 16 {
        let i0 = it * 16;
        let w = cols.saturating_sub(i0).min(16);
        for pt in 0..kt {
            for q in 0..16 {
                let (r0, r1) = (2 * (pt * 16 + q), 2 * (pt * 16 + q) + 1);
                let d = &mut t[q * 16..q * 16 + 16];
                if w > 0 && r1 < rows {
                    let (s0, s1) = (&src[r0 * ld + i0..][..w], &src[r1 * ld + i0..][..w]);
                    for ((o, &a), &b) in d.iter_mut().zip(s0).zip(s1) {
                        *o = pair(a, b);
                    }
                    d[w..].fill(0);
                } else if w > 0 && r0 < rows {
                    for (o, &a) in d.iter_mut().zip(&src[r0 * ld + i0..][..w]) {
                        *o = to_bf16(a) as u32;
                    }
                    d[w..].fill(0);
                } else {
                    d.fill(0);
                }
            }
            transpose16(&t, &mut dst[(it * kt + pt) * TB..]);
        }
    }
}
}

simd_fn! {
/// [`pack_b_t`] in plain loops.
pub fn pack_b_t_portable(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u32], rp: usize, cp: usize) {
    assert!(rows <= rp && cols <= cp && rp.is_multiple_of(16) && cp.is_multiple_of(32));
    assert!(dst.len() >= rp * cp / 2 && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
    let kt = cp / 32;
    let mut t = [0u32; 256];
    // Word `(p, j)` of the panel is `(src[j][2p], src[j][2p+1])`: blocks of 16 `j` × 16 `p`
    // built from 32 consecutive values of a row of `src`, then transposed into their tile.
    for jt in 0..rp / 16 {
        for pt in 0..kt {
            let c0 = pt * 32;
            let w = cols.saturating_sub(c0).min(32);
            for jj in 0..16 {
                let j = jt * 16 + jj;
                let d = &mut t[jj * 16..jj * 16 + 16];
                if w > 0 && j < rows {
                    let s = &src[j * ld + c0..][..w];
                    let full = w / 2;
                    for (o, v) in d[..full].iter_mut().zip(s.chunks_exact(2)) {
                        *o = pair(v[0], v[1]);
                    }
                    let mut e = full;
                    if w % 2 == 1 {
                        d[full] = to_bf16(s[w - 1]) as u32;
                        e += 1;
                    }
                    d[e..].fill(0);
                } else {
                    d.fill(0);
                }
            }
            transpose16(&t, &mut dst[(jt * kt + pt) * TB..]);
        }
    }
}
}

/// Whether the explicit AVX-512 packers run (the portable ones otherwise; see
/// `pack_avx512`). Tests force either to compare them.
#[cfg(target_arch = "x86_64")]
fn packers_avx512() -> bool {
    use std::sync::atomic::Ordering;
    match PACK_FORCED.load(Ordering::Relaxed) {
        1 => false,
        _ => super::pack_avx512::available(),
    }
}

/// 0: the best packers for this CPU; 1: the portable ones (see [`force_portable_packers`]).
static PACK_FORCED: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Makes the packers run their portable loops (`true`) or the best for this CPU (`false`).
#[doc(hidden)]
pub fn force_portable_packers(on: bool) {
    PACK_FORCED.store(u8::from(on), std::sync::atomic::Ordering::SeqCst);
}

/// A panel `(rp × cp)` of `src (rows × cols, row stride ld)` in bf16, zero-padded: the `A`
/// operand of `src @ B`.
pub fn pack_a(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u16], rp: usize, cp: usize) {
    #[cfg(target_arch = "x86_64")]
    if packers_avx512() && (dst.as_ptr() as usize).is_multiple_of(4) {
        assert!(rows <= rp && cols <= cp && rp.is_multiple_of(16) && cp.is_multiple_of(32));
        assert!(dst.len() >= rp * cp && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
        // SAFETY: AVX-512F/BW detected; the asserts are the packer's bounds.
        return unsafe { super::pack_avx512::pack_a(src, rows, cols, ld, as_words_mut(dst), rp, cp) };
    }
    pack_a_portable(src, rows, cols, ld, dst, rp, cp)
}

/// B panel `(rp × cp)` of `src (rows × cols, row stride ld)` in bf16 pairs, zero-padded: the
/// `B` operand of `A @ src`.
pub fn pack_b(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u32], rp: usize, cp: usize) {
    #[cfg(target_arch = "x86_64")]
    if packers_avx512() {
        assert!(rows <= rp && cols <= cp && rp.is_multiple_of(32) && cp.is_multiple_of(16));
        assert!(dst.len() >= rp / 2 * cp && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
        // SAFETY: as in `pack_a`.
        return unsafe { super::pack_avx512::pack_b(src, rows, cols, ld, dst, rp, cp) };
    }
    pack_b_portable(src, rows, cols, ld, dst, rp, cp)
}

/// A panel `(cp × rp)` of `srcᵀ` for `src (rows × cols, row stride ld)`, zero-padded: the `A`
/// operand of `srcᵀ @ B` (`m = cp`, `k = rp`).
pub fn pack_a_t(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u16], rp: usize, cp: usize) {
    #[cfg(target_arch = "x86_64")]
    if packers_avx512() {
        assert!(rows <= rp && cols <= cp && rp.is_multiple_of(32) && cp.is_multiple_of(16));
        assert!(dst.len() >= rp * cp && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
        // SAFETY: as in `pack_a`.
        return unsafe { super::pack_avx512::pack_a_t(src, rows, cols, ld, as_words_mut(dst), rp, cp) };
    }
    pack_a_t_portable(src, rows, cols, ld, dst, rp, cp)
}

/// B panel `(cp × rp)` of `srcᵀ` for `src (rows × cols, row stride ld)`, zero-padded: the `B`
/// operand of `A @ srcᵀ` (`k = cp`, `n = rp`).
pub fn pack_b_t(src: &[f32], rows: usize, cols: usize, ld: usize, dst: &mut [u32], rp: usize, cp: usize) {
    #[cfg(target_arch = "x86_64")]
    if packers_avx512() {
        assert!(rows <= rp && cols <= cp && rp.is_multiple_of(16) && cp.is_multiple_of(32));
        assert!(dst.len() >= rp * cp / 2 && (rows == 0 || src.len() >= (rows - 1) * ld + cols));
        // SAFETY: as in `pack_a`.
        return unsafe { super::pack_avx512::pack_b_t(src, rows, cols, ld, dst, rp, cp) };
    }
    pack_b_t_portable(src, rows, cols, ld, dst, rp, cp)
}

/// Storage of a packed operand, its first word 64-byte aligned so that every 64-byte row of an
/// AMX tile is one cache line (from a plain `Vec<u32>`, each row straddled two lines and the
/// kernel ran at less than half speed).
pub type Panel = crate::model::aligned::Aligned<u32>;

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

/// Pairs of an A panel's bf16 as words (pairs of consecutive depths of one row).
fn as_words_mut(h: &mut [u16]) -> &mut [u32] {
    // SAFETY: every bit pattern is a valid u32. Panels are built from `Vec<u32>` storage (see
    // `network::Bf16Work`), so the slice is 4-aligned; the assert below checks it.
    let (pre, mid, _) = unsafe { h.align_to_mut::<u32>() };
    assert!(pre.is_empty(), "A panel not 4-byte aligned");
    mid
}

/// Which implementation [`gemm`] runs on this CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bf16Path {
    /// AMX-BF16 tiles.
    Amx,
    /// The bf16 operands widened to f32 and multiplied on faer (exact products, summed in
    /// `k` order).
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
    /// The best path this CPU and OS allow, unless [`force_path`] chose one or the environment
    /// variable `MBNS_BF16=portable` asks for the portable path (to measure or check it on a
    /// CPU with AMX).
    pub fn detect() -> Self {
        match FORCED.load(std::sync::atomic::Ordering::SeqCst) {
            1 => return Self::Portable,
            2 => return Self::Amx,
            _ => {}
        }
        if std::env::var_os("MBNS_BF16").is_some_and(|v| v == "portable") {
            return Self::Portable;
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

    /// The path [`Bf16Path::name`] names, if `name` is one (a recorded kernel field may also
    /// name an f32 path, or be empty in files written before it existed).
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Amx, Self::Portable].into_iter().find(|p| p.name() == name)
    }
}

/// What happens to each stored element of the product: `c = relu?(c + bias[j])`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Epilogue<'a> {
    pub bias: Option<&'a [f32]>,
    pub relu: bool,
}

/// The padded product `m × n × k` (multiples of [`PAD`]) stored into the `rows × cols` corner of
/// `c` (row stride `ldc`).
#[derive(Debug, Clone, Copy)]
pub struct Shape {
    pub m: usize,
    pub n: usize,
    pub k: usize,
    pub rows: usize,
    pub cols: usize,
    pub ldc: usize,
}

fn check(a: &[u16], b: &[u32], c: &[f32], s: &Shape, e: &Epilogue, panel: Option<&[u16]>) {
    check_but_b(a, c, s, e, panel);
    assert!(b.len() >= s.k / 2 * s.n);
}

/// [`check`] of everything but the B panel (`panel`: the stored values' bf16 copy, if any).
fn check_but_b(a: &[u16], c: &[f32], s: &Shape, e: &Epilogue, panel: Option<&[u16]>) {
    let Shape {
        m,
        n,
        k,
        rows,
        cols,
        ldc,
    } = *s;
    assert!(
        m.is_multiple_of(PAD) && n.is_multiple_of(PAD) && k.is_multiple_of(PAD),
        "unpadded {m}×{n}×{k}"
    );
    assert!(rows <= m && cols <= n && cols <= ldc);
    assert!(a.len() >= m * k);
    assert!(rows == 0 || c.len() >= (rows - 1) * ldc + cols);
    assert!(e.bias.is_none_or(|b| b.len() >= cols));
    assert!(panel.is_none_or(|p| p.len() >= pad(rows) * n));
}

/// `c[..rows, ..cols] = epilogue(a @ b)` on `path`, accumulated in f32, for `a` an A panel
/// `(m × k)` and `b` a B panel `(k × n)` (see the module doc); the rest of `c` is left alone.
///
/// # Panics
/// On unpadded dimensions or slices too short for them, or `Amx` on a CPU without it.
pub fn gemm(path: Bf16Path, a: &[u16], b: &[u32], c: &mut [f32], s: Shape, e: Epilogue) {
    gemm_into(path, a, b, c, s, e, None);
}

/// [`gemm`] that also writes the stored values, in bf16, into the `rows × cols` corner of
/// `panel`, an A panel `(_ × n)`: the next layer's operand without a packing pass. Its padding
/// columns are not written (they must already be zero); its padding rows are not written either
/// (they only reach padding rows of the next product).
///
/// # Panics
/// As [`gemm`], or if `panel` is shorter than `pad(rows) × n`.
pub fn gemm_into(
    path: Bf16Path,
    a: &[u16],
    b: &[u32],
    c: &mut [f32],
    s: Shape,
    e: Epilogue,
    panel: Option<&mut [u16]>,
) {
    check(a, b, c, &s, &e, panel.as_deref());
    if s.rows == 0 || s.cols == 0 {
        return;
    }
    match path {
        Bf16Path::Amx => {
            assert!(super::amx::available(), "AMX requested on a CPU without it");
            let panel = panel.map_or(std::ptr::null_mut(), |p| p.as_mut_ptr());
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AMX is available (so is AVX-512F/BW, which every AMX CPU has); `check`
            // verified that every tile read lies inside the panels and every store inside `c`,
            // and the assert above that the panel holds every stored row.
            unsafe {
                gemm_amx(a.as_ptr(), b.as_ptr(), c.as_mut_ptr(), &s, e, panel)
            }
        }
        Bf16Path::Portable => gemm_portable(a, b, c, &s, e, panel),
    }
}

thread_local! {
    /// The widened operands of [`gemm_portable`], per thread.
    static WIDE: std::cell::RefCell<(Vec<f32>, Vec<f32>)> = const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// The portable path: both panels widened to f32 (exact: a bf16 is an f32 with a shorter
/// mantissa), then one f32 matmul on faer, whose products of two bf16 values are exact, so each
/// output is the bf16 operands' dot product summed in `k` order with f32 roundings, at the f32
/// kernels' speed (its former plain loops ran 8× slower than f32 on this project's CPUs: a CPU
/// without AMX asking for bf16 no longer pays for it).
fn gemm_portable(a: &[u16], b: &[u32], c: &mut [f32], s: &Shape, e: Epilogue, panel: Option<&mut [u16]>) {
    WIDE.with_borrow_mut(|(fa, fb)| {
        fb.resize(s.k * s.cols, 0.0);
        widen_b(b, s.k, s.cols, fb);
        portable_product(fa, a, fb, c, s);
    });
    finish_portable(c, s, e, panel);
}

/// The B panel `b (k × n)` of `s` as the row-major `k × cols` f32 matrix the portable path
/// multiplies: for weights that stay fixed over many products (propagation), widened once.
pub fn widen_b_panel(b: &[u32], s: &Shape) -> Vec<f32> {
    assert!(b.len() >= s.k / 2 * s.n && s.cols <= s.n);
    let mut fb = vec![0.0; s.k * s.cols];
    widen_b(b, s.k, s.cols, &mut fb);
    fb
}

/// [`gemm_into`] on the portable path with B as [`widen_b_panel`] returns it: the same bits,
/// without widening B on every call.
///
/// # Panics
/// As [`gemm_into`], or if `fb` is not `k × cols`.
pub fn gemm_into_widened(
    a: &[u16],
    fb: &[f32],
    c: &mut [f32],
    s: Shape,
    e: Epilogue,
    panel: Option<&mut [u16]>,
) {
    check_but_b(a, c, &s, &e, panel.as_deref());
    assert_eq!(fb.len(), s.k * s.cols, "widened B of {}×{}", s.k, s.cols);
    if s.rows == 0 || s.cols == 0 {
        return;
    }
    WIDE.with_borrow_mut(|(fa, _)| portable_product(fa, a, fb, c, &s));
    finish_portable(c, &s, e, panel);
}

/// `c = widen(a) @ fb` for the portable path (no epilogue), `fa` the scratch for widened A;
/// leaves the upper vector state clean for the epilogue.
fn portable_product(fa: &mut Vec<f32>, a: &[u16], fb: &[f32], c: &mut [f32], s: &Shape) {
    let (rows, cols, k) = (s.rows, s.cols, s.k);
    fa.resize(rows * k, 0.0);
    widen_a(a, rows, k, fa);
    // Cᵀ as a column-major view: faer 0.24.4's `from_row_major_slice_with_stride_mut`
    // builds a column-major view with the row stride as its column stride (wrong results,
    // writes past the slice; faer-rs pull request #267, open), so the row-major C is made
    // by transposing.
    let ct = faer::MatMut::from_column_major_slice_with_stride_mut(
        &mut c[..(rows - 1) * s.ldc + cols],
        cols,
        rows,
        s.ldc,
    );
    faer::linalg::matmul::matmul(
        ct.transpose_mut(),
        faer::Accum::Replace,
        faer::MatRef::from_row_major_slice(&fa[..rows * k], rows, k),
        faer::MatRef::from_row_major_slice(&fb[..k * cols], k, cols),
        1.0f32,
        faer::Par::Seq,
    );
    crate::model::simd::zeroupper();
}

simd_fn! {
/// Rows `..rows` of an A panel `(_ × k)` as a row-major `rows × k` f32 matrix.
fn widen_a(a: &[u16], rows: usize, k: usize, dst: &mut [f32]) {
    for i in 0..rows {
        let d = &mut dst[i * k..(i + 1) * k];
        for (t, dt) in d.chunks_exact_mut(32).enumerate() {
            let src = &a[a_index(k, i, t * 32)..][..32];
            for (x, &h) in dt.iter_mut().zip(src) {
                *x = from_bf16(h);
            }
        }
    }
}
}

simd_fn! {
/// Columns `..cols` of a B panel `(k × _)` as a row-major `k × cols` f32 matrix.
fn widen_b(b: &[u32], k: usize, cols: usize, dst: &mut [f32]) {
    for p in 0..k / 2 {
        let (lo, hi) = dst[2 * p * cols..(2 * p + 2) * cols].split_at_mut(cols);
        for j0 in (0..cols).step_by(16) {
            let w = (cols - j0).min(16);
            let src = &b[b_index(k, p, j0)..][..w];
            for ((l, h), &v) in lo[j0..j0 + w].iter_mut().zip(&mut hi[j0..j0 + w]).zip(src) {
                *l = from_bf16(v as u16);
                *h = from_bf16((v >> 16) as u16);
            }
        }
    }
}
}

simd_fn! {
/// The epilogue of the portable path on the stored rows, and their bf16 copy into `panel`.
fn finish_portable(c: &mut [f32], s: &Shape, e: Epilogue, panel: Option<&mut [u16]>) {
    let mut panel = panel;
    for i in 0..s.rows {
        let row = &mut c[i * s.ldc..i * s.ldc + s.cols];
        epilogue(row, e, 0);
        if let Some(p) = panel.as_deref_mut() {
            // 32 depths of a row are contiguous in a panel tile.
            for c0 in (0..s.cols).step_by(32) {
                let w = (s.cols - c0).min(32);
                let dst = &mut p[a_index(s.n, i, c0)..][..w];
                for (d, &v) in dst.iter_mut().zip(&row[c0..c0 + w]) {
                    *d = to_bf16(v);
                }
            }
        }
    }
}
}

/// `row = relu?(row + bias[j0..])`: the same operations as `simd::bias_act`.
#[inline(always)]
fn epilogue(row: &mut [f32], e: Epilogue, j0: usize) {
    match (e.bias, e.relu) {
        (Some(b), true) => {
            for (x, &bb) in row.iter_mut().zip(&b[j0..]) {
                *x = (*x + bb).max(0.0);
            }
        }
        (Some(b), false) => {
            for (x, &bb) in row.iter_mut().zip(&b[j0..]) {
                *x += bb;
            }
        }
        (None, true) => {
            for x in row.iter_mut() {
                *x = x.max(0.0);
            }
        }
        (None, false) => {}
    }
}

/// Stores tile `$t` to `$p` (row stride `$s` bytes).
#[cfg(target_arch = "x86_64")]
macro_rules! tile_store {
    ($t:literal, $p:expr, $s:expr) => {
        std::arch::asm!(
            concat!("tilestored [{p} + {s}*1], tmm", $t),
            p = in(reg) $p,
            s = in(reg) $s,
            options(nostack),
        )
    };
}

/// Depth of one k chunk of [`gemm_amx`], in 32-deep steps: a chunk of a 32-column strip of `b`
/// is 16 KiB, which stays in L1 while the 32-row strips of `a` stream past it (with the whole
/// 512-deep strip, 32 KiB of `b` plus the streaming `a` overflow the 48 KiB L1).
const KC: usize = 8;

#[cfg(target_arch = "x86_64")]
#[repr(C, align(64))]
#[derive(Clone, Copy)]
struct Tile([f32; 256]);

#[cfg(target_arch = "x86_64")]
thread_local! {
    /// Accumulator tiles parked between k chunks (4 per 32-row block), per thread.
    static PARKED: std::cell::RefCell<Vec<Tile>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// One k chunk of a 32 × 32 block: `tmm0-3 (+)= a0/a1 @ b0/b1` over `steps` 32-deep steps.
#[cfg(target_arch = "x86_64")]
macro_rules! amx_steps {
    ($a0:expr, $a1:expr, $b0:expr, $b1:expr, $steps:expr) => {
        std::arch::asm!(
            "2:",
            "tileloadd tmm4, [{a0} + {s64}*1]",
            "tileloadd tmm6, [{b0} + {s64}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tileloadd tmm7, [{b1} + {s64}*1]",
            "tdpbf16ps tmm1, tmm4, tmm7",
            "tileloadd tmm5, [{a1} + {s64}*1]",
            "tdpbf16ps tmm2, tmm5, tmm6",
            "tdpbf16ps tmm3, tmm5, tmm7",
            "add {a0}, 1024",
            "add {a1}, 1024",
            "add {b0}, 1024",
            "add {b1}, 1024",
            "dec {kc}",
            "jnz 2b",
            a0 = inout(reg) $a0 => _,
            a1 = inout(reg) $a1 => _,
            b0 = inout(reg) $b0 => _,
            b1 = inout(reg) $b1 => _,
            kc = inout(reg) $steps => _,
            s64 = in(reg) 64usize,
            options(nostack, readonly),
        )
    };
}

/// Moves accumulator tile `$t` to or from `$p` (64-byte rows).
#[cfg(target_arch = "x86_64")]
macro_rules! tile_park {
    (store $t:literal, $p:expr) => {
        std::arch::asm!(concat!("tilestored [{p} + {s}*1], tmm", $t), p = in(reg) $p, s = in(reg) 64usize, options(nostack))
    };
    (load $t:literal, $p:expr) => {
        std::arch::asm!(concat!("tileloadd tmm", $t, ", [{p} + {s}*1]"), p = in(reg) $p, s = in(reg) 64usize, options(nostack, readonly))
    };
}

/// The AMX kernel: 32 × 32 blocks of `c` (tiles 0-3), two 16-row tiles of `a` (4, 5) and two
/// 16-column tiles of `b` (6, 7) per 32-deep step. Column blocks outermost, then chunks of
/// [`KC`] steps of depth, then row blocks, so a chunk of a column strip of `b` is read from L1 by
/// every row block after the first; when the depth has more than one chunk, the accumulators
/// are parked in a per-thread buffer between chunks (exact: f32 in, f32 out, so the sums are
/// those of one pass). Tiles wholly inside `c` are stored in place, the others through a
/// scratch tile; tiles wholly outside are dropped.
///
/// # Safety
/// AMX and AVX-512F available; panels and `c` as checked by `check`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
unsafe fn gemm_amx(a: *const u16, b: *const u32, c: *mut f32, s: &Shape, e: Epilogue, panel: *mut u16) {
    PARKED.with_borrow_mut(|parked| {
        let kt = s.k / 32;
        let blocks = s.rows.div_ceil(32);
        if kt > KC && parked.len() < 4 * blocks {
            parked.resize(4 * blocks, Tile([0.0; 256]));
        }
        // SAFETY: the function's contract; the parked buffer holds 4 tiles per row block.
        unsafe { gemm_amx_blocked(a, b, c, s, e, panel, parked.as_mut_ptr()) }
    })
}

/// [`gemm_amx`] with its parking buffer (`4 × ceil(rows / 32)` tiles when `k > 32 KC`).
///
/// # Safety
/// As [`gemm_amx`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
unsafe fn gemm_amx_blocked(
    a: *const u16,
    b: *const u32,
    c: *mut f32,
    s: &Shape,
    e: Epilogue,
    panel: *mut u16,
    parked: *mut Tile,
) {
    let mut scratch = Tile([0.0; 256]);
    let plain = e.bias.is_none() && !e.relu && panel.is_null();
    let cfg = super::amx::TileConfig::full();
    let kt = s.k / 32;
    let sc = s.ldc * 4;
    // SAFETY: see the function's contract; every pointer below stays inside its slice.
    unsafe {
        cfg.load();
        for j in (0..s.n).step_by(32) {
            if j >= s.cols {
                break;
            }
            let bj = b.add((j / 16) * kt * TB);
            for k0 in (0..kt).step_by(KC) {
                let steps = KC.min(kt - k0);
                let (first, last) = (k0 == 0, k0 + steps == kt);
                let b0 = bj.add(k0 * TB);
                let b1 = b0.add(kt * TB);
                for i in (0..s.m).step_by(32) {
                    if i >= s.rows {
                        break;
                    }
                    let a0 = a.add((i / 16) * kt * TA + k0 * TA);
                    let a1 = a0.add(kt * TA);
                    let park = parked.add(4 * (i / 32));
                    if first {
                        std::arch::asm!(
                            "tilezero tmm0",
                            "tilezero tmm1",
                            "tilezero tmm2",
                            "tilezero tmm3",
                            options(nostack, nomem)
                        );
                    } else {
                        tile_park!(load "0", park);
                        tile_park!(load "1", park.add(1));
                        tile_park!(load "2", park.add(2));
                        tile_park!(load "3", park.add(3));
                    }
                    amx_steps!(a0, a1, b0, b1, steps);
                    if !last {
                        tile_park!(store "0", park);
                        tile_park!(store "1", park.add(1));
                        tile_park!(store "2", park.add(2));
                        tile_park!(store "3", park.add(3));
                        continue;
                    }
                    // The accumulators stay in tmm0-3 between the asm blocks: nothing else here
                    // touches tile registers.
                    for (t, (di, dj)) in [(0usize, 0usize), (0, 16), (16, 0), (16, 16)]
                        .into_iter()
                        .enumerate()
                    {
                        let (r0, c0) = (i + di, j + dj);
                        if r0 >= s.rows || c0 >= s.cols {
                            continue;
                        }
                        let (h, w) = ((s.rows - r0).min(16), (s.cols - c0).min(16));
                        let direct = h == 16 && w == 16;
                        let (p, stride) = if direct {
                            (c.add(r0 * s.ldc + c0), sc)
                        } else {
                            (scratch.0.as_mut_ptr(), 64)
                        };
                        match t {
                            0 => tile_store!("0", p, stride),
                            1 => tile_store!("1", p, stride),
                            2 => tile_store!("2", p, stride),
                            _ => tile_store!("3", p, stride),
                        }
                        if direct && plain {
                            continue;
                        }
                        finish_rows(p, stride / 4, r0, c0, h, w, c, s, e, panel);
                    }
                }
            }
        }
        super::amx::release();
    }
}

/// The epilogue of one stored tile of [`gemm_amx_blocked`] (`h × w` at `(r0, c0)` of `c`, read
/// from `src` with row stride `ld` floats): `c = relu?(src + bias)`, in 16-wide vectors as
/// `simd::bias_act` (up to the sign of a zero), masked to the tile's width, and its bf16 copy
/// into `panel` when not null.
///
/// # Safety
/// AVX-512F/BW available; the tile lies inside `c` (and `panel`, when not null) and `src` holds
/// `h` rows of 16.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx512bw,avx2,fma")]
#[allow(clippy::too_many_arguments)]
#[inline]
unsafe fn finish_rows(
    src: *const f32,
    ld: usize,
    r0: usize,
    c0: usize,
    h: usize,
    w: usize,
    c: *mut f32,
    s: &Shape,
    e: Epilogue,
    panel: *mut u16,
) {
    use std::arch::x86_64::*;
    let mask: __mmask16 = if w == 16 { 0xffff } else { (1u16 << w) - 1 };
    let zero = _mm512_setzero_ps();
    let bias = match e.bias {
        // SAFETY: `check` verified the bias covers every stored column.
        Some(b) => unsafe { _mm512_maskz_loadu_ps(mask, b.as_ptr().add(c0)) },
        None => zero,
    };
    for r in 0..h {
        // SAFETY: the tile's rows and masked columns lie inside `c`, `src` and `panel`.
        unsafe {
            let dst = c.add((r0 + r) * s.ldc + c0);
            let mut v = _mm512_maskz_loadu_ps(mask, src.add(r * ld));
            if e.bias.is_some() {
                v = _mm512_add_ps(v, bias);
            }
            if e.relu {
                v = _mm512_max_ps(v, zero);
            }
            _mm512_mask_storeu_ps(dst, mask, v);
            if !panel.is_null() {
                // `to_bf16` in 16 lanes.
                let bits = _mm512_castps_si512(v);
                let hi = _mm512_srli_epi32::<16>(bits);
                let odd = _mm512_and_si512(hi, _mm512_set1_epi32(1));
                let rnd = _mm512_add_epi32(_mm512_set1_epi32(0x7fff), odd);
                let r16 = _mm512_srli_epi32::<16>(_mm512_add_epi32(bits, rnd));
                let q16 = _mm512_or_si512(hi, _mm512_set1_epi32(0x40));
                let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
                let h = _mm512_cvtepi32_epi16(_mm512_mask_blend_epi32(nan, r16, q16));
                let at = panel.add(a_index(s.n, r0 + r, c0));
                _mm256_mask_storeu_epi16(at as *mut i16, mask, h);
            }
        }
    }
}

/// Reference: `c (m × n, dense) = a @ b` of the same bf16 panels summed in f64, then rounded to
/// f32.
pub fn gemm_reference(a: &[u16], b: &[u32], c: &mut [f32], m: usize, n: usize, k: usize) {
    assert!(a.len() >= m * k && b.len() >= k / 2 * n && c.len() >= m * n);
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f64;
            for p in 0..k / 2 {
                let w = b[b_index(k, p, j)];
                s += from_bf16(a[a_index(k, i, 2 * p)]) as f64 * from_bf16(w as u16) as f64
                    + from_bf16(a[a_index(k, i, 2 * p + 1)]) as f64 * from_bf16((w >> 16) as u16) as f64;
            }
            c[i * n + j] = s as f32;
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
    fn path_names_read_back() {
        for p in [Bf16Path::Amx, Bf16Path::Portable] {
            assert_eq!(Bf16Path::from_name(p.name()), Some(p));
        }
        for other in ["", "faer_f32_avx2", "bf16_", "bf16_AMX"] {
            assert_eq!(Bf16Path::from_name(other), None, "{other:?}");
        }
    }

    #[test]
    fn rounding_is_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3f80);
        assert_eq!(from_bf16(to_bf16(1.0 + 1.0 / 256.0)), 1.0);
        assert_eq!(from_bf16(to_bf16(1.0 + 3.0 / 256.0)), 1.0 + 4.0 / 256.0);
        assert_eq!(from_bf16(to_bf16(-2.5)), -2.5);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
    }

    fn random(rng: &mut crate::rng::Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect()
    }

    /// Every packer puts each element where the panel index says, and zeros elsewhere.
    /// The packers this CPU runs equal the portable loops bit for bit, on edges, NaNs,
    /// infinities, subnormals and ties included.
    #[test]
    fn packers_match_the_portable_loops() {
        let mut rng = crate::rng::rng(9);
        let special = [
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            -0.0,
            1e-40,
            -3e-39,
            f32::from_bits(0x3f80_8000),
        ];
        for (rows, cols) in [(1, 1), (16, 32), (45, 70), (33, 17), (64, 500), (512, 44)] {
            let ld = cols + 3;
            let mut src = random(&mut rng, rows * ld);
            for (i, v) in special.iter().enumerate() {
                let n = src.len();
                src[(i * 37) % n] = *v;
            }
            let (rp, cp) = (pad(rows), pad(cols));
            let run = |portable: bool| {
                force_portable_packers(portable);
                let mut a = vec![7u32; rp * cp / 2];
                pack_a(&src, rows, cols, ld, as_u16_mut(&mut a), rp, cp);
                let mut b = vec![7u32; rp / 2 * cp];
                pack_b(&src, rows, cols, ld, &mut b, rp, cp);
                let mut at = vec![7u32; rp * cp / 2];
                pack_a_t(&src, rows, cols, ld, as_u16_mut(&mut at), rp, cp);
                let mut bt = vec![7u32; rp * cp / 2];
                pack_b_t(&src, rows, cols, ld, &mut bt, rp, cp);
                force_portable_packers(false);
                (a, b, at, bt)
            };
            let (want, got) = (run(true), run(false));
            assert_eq!(want.0, got.0, "pack_a {rows}x{cols}");
            assert_eq!(want.1, got.1, "pack_b {rows}x{cols}");
            assert_eq!(want.2, got.2, "pack_a_t {rows}x{cols}");
            assert_eq!(want.3, got.3, "pack_b_t {rows}x{cols}");
        }
    }

    #[test]
    fn packers_follow_the_panel_layout() {
        let mut rng = crate::rng::rng(3);
        let (rows, cols, ld) = (45, 37, 40);
        let src = random(&mut rng, rows * ld);
        let (rp, cp) = (pad(rows), pad(cols));
        let v = |r: usize, c: usize| {
            if r < rows && c < cols {
                to_bf16(src[r * ld + c])
            } else {
                0
            }
        };
        let words = |n: usize| vec![u32::MAX; n];
        let mut a = words(rp * cp / 2);
        pack_a(&src, rows, cols, ld, as_u16_mut(&mut a), rp, cp);
        let mut at = words(rp * cp / 2);
        pack_a_t(&src, rows, cols, ld, as_u16_mut(&mut at), rp, cp);
        let mut b = words(rp * cp / 2);
        pack_b(&src, rows, cols, ld, &mut b, rp, cp);
        let mut bt = words(rp * cp / 2);
        pack_b_t(&src, rows, cols, ld, &mut bt, rp, cp);
        let (a, at) = (as_u16(&a), as_u16(&at));
        for r in 0..rp {
            for c in 0..cp {
                assert_eq!(a[a_index(cp, r, c)], v(r, c), "pack_a {r} {c}");
                assert_eq!(at[a_index(rp, c, r)], v(r, c), "pack_a_t {r} {c}");
                let (wb, wbt) = (b[b_index(rp, r / 2, c)], bt[b_index(cp, c / 2, r)]);
                assert_eq!((wb >> (16 * (r % 2))) as u16, v(r, c), "pack_b {r} {c}");
                assert_eq!((wbt >> (16 * (c % 2))) as u16, v(r, c), "pack_b_t {r} {c}");
            }
        }
    }

    /// Each path this CPU has against the f64 reference, on operands built by every packer,
    /// stored into an unpadded corner of a wider `c`, with each epilogue.
    #[test]
    fn every_path_matches_the_reference() {
        let mut rng = crate::rng::rng(5);
        // The second shape runs the AMX kernel over 3 k chunks, the last one partial, and 3
        // row blocks.
        for (rows, inner, cols) in [(45, 70, 37), (70, 600, 37)] {
            let x = random(&mut rng, rows * inner);
            let w = random(&mut rng, inner * cols);
            let bias = random(&mut rng, cols);
            let (mp, kp, np) = (pad(rows), pad(inner), pad(cols));
            // x @ w, with x packed as A and w as B.
            let mut a = vec![0u32; mp * kp / 2];
            pack_a(&x, rows, inner, inner, as_u16_mut(&mut a), mp, kp);
            let mut b = vec![0u32; kp / 2 * np];
            pack_b(&w, inner, cols, cols, &mut b, kp, np);
            // The same product as (xᵀ)ᵀ @ (wᵀ)ᵀ through the transposing packers.
            let xt: Vec<f32> = (0..inner * rows)
                .map(|i| x[(i % rows) * inner + i / rows])
                .collect();
            let wt: Vec<f32> = (0..cols * inner)
                .map(|i| w[(i % inner) * cols + i / inner])
                .collect();
            let mut a_t = vec![0u32; mp * kp / 2];
            pack_a_t(&xt, inner, rows, rows, as_u16_mut(&mut a_t), kp, mp);
            let mut b_t = vec![0u32; kp / 2 * np];
            pack_b_t(&wt, cols, inner, inner, &mut b_t, np, kp);
            assert_eq!(a, a_t);
            assert_eq!(b, b_t);
            let a = as_u16(&a);
            let mut want = vec![0.0f32; mp * np];
            gemm_reference(a, &b, &mut want, mp, np, kp);
            // Exact products in f64 of the unrounded inputs differ from `want` by the bf16 rounding.
            for j in 0..cols {
                let e: f64 = (0..inner).map(|p| x[p] as f64 * w[p * cols + j] as f64).sum();
                assert!((e - want[j] as f64).abs() < 0.05, "{j}: {e} vs {}", want[j]);
            }
            let ldc = cols + 3;
            let shape = Shape {
                m: mp,
                n: np,
                k: kp,
                rows,
                cols,
                ldc,
            };
            for path in paths() {
                for (bias, relu) in [(None, false), (Some(&bias[..]), true), (Some(&bias[..]), false)] {
                    let mut got = vec![f32::NAN; rows * ldc];
                    let mut panel = vec![0u16; mp * np];
                    gemm_into(
                        path,
                        a,
                        &b,
                        &mut got,
                        shape,
                        Epilogue { bias, relu },
                        Some(&mut panel),
                    );
                    for i in 0..mp {
                        for j in 0..np {
                            let want = if i < rows && j < cols {
                                to_bf16(got[i * ldc + j])
                            } else {
                                0
                            };
                            assert_eq!(panel[a_index(np, i, j)], want, "{path:?} panel {i} {j}");
                        }
                    }
                    for i in 0..rows {
                        for j in 0..ldc {
                            let g = got[i * ldc + j];
                            if j >= cols {
                                assert!(g.is_nan(), "{path:?} wrote outside c at {i} {j}");
                                continue;
                            }
                            let mut r = want[i * np + j] + bias.map_or(0.0, |b| b[j]);
                            if relu {
                                r = r.max(0.0);
                            }
                            assert!(
                                (g - r).abs() <= 1e-5 * (kp as f32 / 96.0).max(1.0) * (1.0 + r.abs()),
                                "{path:?} [{i} {j}]: {g} vs {r}"
                            );
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod speed {
    use super::*;

    fn thread_cpu_s() -> f64 {
        #[repr(C)]
        struct Ts {
            s: i64,
            ns: i64,
        }
        unsafe extern "C" {
            fn clock_gettime(c: i32, t: *mut Ts) -> i32;
        }
        let mut t = Ts { s: 0, ns: 0 };
        // SAFETY: valid out pointer; 3 = CLOCK_THREAD_CPUTIME_ID.
        unsafe { clock_gettime(3, &mut t) };
        t.s as f64 + t.ns as f64 * 1e-9
    }

    /// `cargo test --release --lib kernels::bf16::speed -- --ignored --nocapture`: each bf16
    /// path this CPU runs, and the f32 path (faer, called as `model::network` calls it), on the
    /// shapes of a training step (`n = 512`, both environments' input and output widths) and of
    /// a rollout (`n = 200`). Compare with the single-thread peak of `mbns bench peak`.
    #[test]
    #[ignore]
    fn gemm_gflops() {
        use crate::model::network::{view, view_mut};
        use faer::{Accum, Par, linalg::matmul::matmul};
        // (rows, cols, inner, bias + ReLU, A transposed as in a weight gradient)
        for (rows, cols, inner, bias, at) in [
            (512, 500, 500, true, false),
            (512, 500, 500, false, false),
            (500, 500, 512, false, true),
            (512, 500, 42, true, false),
            (512, 500, 44, false, false),
            (512, 44, 500, false, false),
            (500, 44, 512, false, true),
            (42, 500, 512, false, true),
            (512, 500, 9, true, false),
            (512, 12, 500, false, false),
            (500, 12, 512, false, true),
            (9, 500, 512, false, true),
            (512, 500, 12, false, false),
            (200, 500, 500, true, false),
            (200, 500, 42, true, false),
            (200, 22, 500, false, false),
        ] {
            let (mp, kp, np) = (pad(rows), pad(inner), pad(cols));
            let mut ap = Panel::zeroed(mp * kp / 2);
            ap.fill(0x3f803f80);
            let a = as_u16(&ap);
            let mut bp = Panel::zeroed(kp / 2 * np);
            bp.fill(0x3f803f80);
            let b = &bp[..];
            let bv = vec![0.5f32; cols];
            let mut c = vec![0.0f32; rows * cols];
            let s = Shape {
                m: mp,
                n: np,
                k: kp,
                rows,
                cols,
                ldc: cols,
            };
            let e = Epilogue {
                bias: bias.then_some(&bv[..]),
                relu: bias,
            };
            let (fa, fb) = (vec![1.0f32; rows * inner], vec![0.5f32; inner * cols]);
            let f32_gemm = |c: &mut [f32]| {
                let a = if at {
                    view(&fa, inner, rows).transpose()
                } else {
                    view(&fa, rows, inner)
                };
                matmul(
                    view_mut(c, rows, cols),
                    Accum::Replace,
                    a,
                    view(&fb, inner, cols),
                    1.0f32,
                    Par::Seq,
                );
                crate::model::simd::zeroupper();
                if bias {
                    crate::model::simd::bias_act(c, &bv, true);
                }
            };
            for path in paths().into_iter().map(Some).chain([None]) {
                // The fastest of 20 rounds: the machines are shared, and a slow round only
                // says something else ran.
                let (rounds, reps) = if path == Some(Bf16Path::Portable) {
                    (3, 4)
                } else {
                    (20, 20)
                };
                let mut dt = f64::INFINITY;
                for _ in 0..rounds {
                    let t = thread_cpu_s();
                    for _ in 0..reps {
                        match path {
                            Some(p) => gemm(p, a, b, &mut c, s, e),
                            None => f32_gemm(&mut c),
                        }
                    }
                    dt = dt.min((thread_cpu_s() - t) / reps as f64);
                }
                let path = path.map_or("f32", Bf16Path::name);
                let fl = 2.0 * (rows * cols * inner) as f64;
                println!(
                    "{path} {rows}x{cols}x{inner} bias={bias} at={at}: {:.1} us, {:.1} GFLOP/s (unpadded)",
                    dt * 1e6,
                    fl / dt / 1e9
                );
            }
        }
    }
}
