//! The bf16 packers of [`super::bf16`] in explicit AVX-512: 16 values per instruction, the
//! rounding of [`super::bf16::to_bf16`] in integer lanes (so every bit equals the portable
//! packers'), masked loads for the edges (masked-off lanes read as 0.0, which packs to the zero
//! padding), and 16 × 16 word transposes in registers for the transposing packers.
//!
//! Every function here needs AVX-512F/BW; [`available`] says whether the CPU has them.

use std::arch::x86_64::*;

/// u16 per A tile, words per B tile (as in `bf16`).
const TA: usize = 512;
const TB: usize = 256;

/// Whether this CPU runs these packers.
pub fn available() -> bool {
    std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx512bw")
}

/// Each lane of `v` rounded to bf16 (nearest, ties to even; NaNs quiet), in the high half of
/// its 32-bit lane, the low half zero.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn bf16_hi(v: __m512) -> __m512i {
    let bits = _mm512_castps_si512(v);
    let odd = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(1));
    let r = _mm512_add_epi32(bits, _mm512_add_epi32(_mm512_set1_epi32(0x7fff), odd));
    let q = _mm512_or_si512(bits, _mm512_set1_epi32(0x0040_0000));
    let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
    _mm512_and_si512(
        _mm512_mask_blend_epi32(nan, r, q),
        _mm512_set1_epi32(0xffff_0000u32 as i32),
    )
}

/// Pair words `(bf16(lo[j]), bf16(hi[j]))`, low half first.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn pairs(lo: __m512, hi: __m512) -> __m512i {
    _mm512_or_si512(bf16_hi(hi), _mm512_srli_epi32::<16>(bf16_hi(lo)))
}

/// 32 consecutive values (`v0` then `v1`) as 32 consecutive bf16.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn run32(v0: __m512, v1: __m512) -> __m512i {
    // u16 `2k + 1` of a lane pair holds the bf16; take those of v0 then v1.
    let idx = _mm512_set_epi16(
        63, 61, 59, 57, 55, 53, 51, 49, 47, 45, 43, 41, 39, 37, 35, 33, 31, 29, 27, 25, 23, 21, 19, 17, 15,
        13, 11, 9, 7, 5, 3, 1,
    );
    _mm512_permutex2var_epi16(bf16_hi(v0), idx, bf16_hi(v1))
}

/// Mask of the first `w` of 16 lanes.
#[inline(always)]
fn lanes(w: usize) -> __mmask16 {
    if w >= 16 {
        0xffff
    } else {
        ((1u32 << w) - 1) as __mmask16
    }
}

/// Up to 16 values of `src` from `at` (`w` of them; none when `w == 0`), the rest 0.0.
///
/// # Safety
/// `src[at..at + w]` in bounds.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn load(src: &[f32], at: usize, w: usize) -> __m512 {
    if w == 0 {
        return _mm512_setzero_ps();
    }
    debug_assert!(at + w <= src.len());
    // SAFETY: the masked lanes lie inside `src` (the caller's contract); the others are not read.
    unsafe { _mm512_maskz_loadu_ps(lanes(w), src.as_ptr().add(at)) }
}

/// `out[c]` lane `r` = `rows[r]` lane `c`: a 16 × 16 transpose of 32-bit words.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
fn transpose(r: [__m512i; 16]) -> [__m512i; 16] {
    let mut t = [_mm512_setzero_si512(); 16];
    for i in 0..8 {
        t[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
        t[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
    }
    let mut u = [_mm512_setzero_si512(); 16];
    for i in 0..4 {
        u[4 * i] = _mm512_unpacklo_epi64(t[4 * i], t[4 * i + 2]);
        u[4 * i + 1] = _mm512_unpackhi_epi64(t[4 * i], t[4 * i + 2]);
        u[4 * i + 2] = _mm512_unpacklo_epi64(t[4 * i + 1], t[4 * i + 3]);
        u[4 * i + 3] = _mm512_unpackhi_epi64(t[4 * i + 1], t[4 * i + 3]);
    }
    for i in 0..2 {
        for j in 0..4 {
            t[8 * i + j] = _mm512_shuffle_i32x4::<0x88>(u[8 * i + j], u[8 * i + j + 4]);
            t[8 * i + j + 4] = _mm512_shuffle_i32x4::<0xdd>(u[8 * i + j], u[8 * i + j + 4]);
        }
    }
    for j in 0..8 {
        u[j] = _mm512_shuffle_i32x4::<0x88>(t[j], t[j + 8]);
        u[j + 8] = _mm512_shuffle_i32x4::<0xdd>(t[j], t[j + 8]);
    }
    u
}

/// Stores 16 words at `dst[at..at + 16]`.
///
/// # Safety
/// In bounds.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn store(dst: &mut [u32], at: usize, v: __m512i) {
    debug_assert!(at + 16 <= dst.len());
    // SAFETY: the caller's contract.
    unsafe { _mm512_storeu_si512(dst.as_mut_ptr().add(at) as *mut __m512i, v) }
}

/// Pair words of rows `r` and `r + 1` of `src` at columns `c0..c0 + w` (rows at or past `rows`
/// read as zeros).
///
/// # Safety
/// The rows below `rows` hold `c0 + w` values from their start `row * ld`.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn pair_rows(src: &[f32], rows: usize, ld: usize, r: usize, c0: usize, w: usize) -> __m512i {
    let width = |row: usize| if row < rows { w } else { 0 };
    // SAFETY: the caller's contract.
    unsafe {
        pairs(
            load(src, r * ld + c0, width(r)),
            load(src, (r + 1) * ld + c0, width(r + 1)),
        )
    }
}

/// 32 consecutive bf16 of row `r` of `src` from column `c0` (`w` of them valid, the rest and
/// rows at or past `rows` zero).
///
/// # Safety
/// As [`pair_rows`], for `w` up to 32.
#[inline]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn run_row(src: &[f32], rows: usize, ld: usize, r: usize, c0: usize, w: usize) -> __m512i {
    let w = if r < rows { w } else { 0 };
    // SAFETY: the caller's contract.
    unsafe {
        run32(
            load(src, r * ld + c0, w.min(16)),
            load(src, r * ld + c0 + 16, w.saturating_sub(16)),
        )
    }
}

/// [`super::bf16::pack_a`]; `dst` as words (pairs of consecutive depths).
///
/// # Safety
/// AVX-512F/BW available; the slices checked by the caller.
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn pack_a(
    src: &[f32],
    rows: usize,
    cols: usize,
    ld: usize,
    dst: &mut [u32],
    rp: usize,
    cp: usize,
) {
    let kt = cp / 32;
    for r in 0..rp {
        for t in 0..kt {
            // SAFETY: the loads stay inside row `r`'s `cols` values, the store inside the tile.
            unsafe {
                let v = run_row(src, rows, ld, r, t * 32, cols.saturating_sub(t * 32).min(32));
                store(dst, (((r / 16) * kt + t) * TA + (r % 16) * 32) / 2, v);
            }
        }
    }
}

/// [`super::bf16::pack_b`].
///
/// # Safety
/// As [`pack_a`].
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn pack_b(
    src: &[f32],
    rows: usize,
    cols: usize,
    ld: usize,
    dst: &mut [u32],
    rp: usize,
    cp: usize,
) {
    let kt = rp / 32;
    for p in 0..rp / 2 {
        for t in 0..cp / 16 {
            let w = cols.saturating_sub(t * 16).min(16);
            // SAFETY: as in `pack_a`.
            unsafe {
                store(
                    dst,
                    (t * kt + p / 16) * TB + (p % 16) * 16,
                    pair_rows(src, rows, ld, 2 * p, t * 16, w),
                )
            };
        }
    }
}

/// [`super::bf16::pack_a_t`]; `dst` as words.
///
/// # Safety
/// As [`pack_a`].
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn pack_a_t(
    src: &[f32],
    rows: usize,
    cols: usize,
    ld: usize,
    dst: &mut [u32],
    rp: usize,
    cp: usize,
) {
    let kt = rp / 32;
    for it in 0..cp / 16 {
        let i0 = it * 16;
        let w = cols.saturating_sub(i0).min(16);
        for pt in 0..kt {
            let mut blk = [_mm512_setzero_si512(); 16];
            for (q, b) in blk.iter_mut().enumerate() {
                // SAFETY: as in `pack_a`.
                *b = unsafe { pair_rows(src, rows, ld, 2 * (pt * 16 + q), i0, w) };
            }
            for (ii, v) in transpose(blk).into_iter().enumerate() {
                // SAFETY: inside the tile.
                unsafe { store(dst, (it * kt + pt) * TB + ii * 16, v) };
            }
        }
    }
}

/// [`super::bf16::pack_b_t`].
///
/// # Safety
/// As [`pack_a`].
#[target_feature(enable = "avx512f,avx512bw")]
pub unsafe fn pack_b_t(
    src: &[f32],
    rows: usize,
    cols: usize,
    ld: usize,
    dst: &mut [u32],
    rp: usize,
    cp: usize,
) {
    let kt = cp / 32;
    for jt in 0..rp / 16 {
        for pt in 0..kt {
            let c0 = pt * 32;
            let w = cols.saturating_sub(c0).min(32);
            let mut blk = [_mm512_setzero_si512(); 16];
            for (jj, b) in blk.iter_mut().enumerate() {
                // SAFETY: as in `pack_a`.
                *b = unsafe { run_row(src, rows, ld, jt * 16 + jj, c0, w) };
            }
            for (q, v) in transpose(blk).into_iter().enumerate() {
                // SAFETY: inside the tile.
                unsafe { store(dst, (jt * kt + pt) * TB + q * 16, v) };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_is_a_transpose() {
        if !available() {
            return;
        }
        // SAFETY: AVX-512F/BW checked above.
        unsafe {
            let mut rows = [_mm512_setzero_si512(); 16];
            for (r, v) in rows.iter_mut().enumerate() {
                let x: [i32; 16] = std::array::from_fn(|c| (r * 16 + c) as i32);
                *v = _mm512_loadu_si512(x.as_ptr() as *const __m512i);
            }
            let out = transpose(rows);
            for (c, v) in out.iter().enumerate() {
                let mut x = [0i32; 16];
                _mm512_storeu_si512(x.as_mut_ptr() as *mut __m512i, *v);
                for (r, &g) in x.iter().enumerate() {
                    assert_eq!(g, (r * 16 + c) as i32, "out {c} lane {r}");
                }
            }
        }
    }
}
