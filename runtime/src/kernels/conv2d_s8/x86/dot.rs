//! The dot path's inner loop of the host conv (`super`): two pixels × four
//! output channels of a 3×3 window as int16 dot products, `PMADDWD` on SSE2
//! (the x86-64 baseline) or on AVX2 where it runs (probed once,
//! `kernels::simd`). LLVM vectorizes a single int16 dot product into
//! `PMADDWD` by itself, but not a register-blocked one (several pixels ×
//! channels sharing loads), which is where the speed is; hence the
//! intrinsics. Every width gives the same exact integer sums.

use crate::kernels::simd::avx2;
use core::arch::x86_64::{
    __m128i, __m256i, _mm256_add_epi32, _mm256_castsi256_si128, _mm256_extracti128_si256,
    _mm256_loadu_si256, _mm256_madd_epi16, _mm256_setzero_si256, _mm_add_epi32, _mm_cvtsi128_si32,
    _mm_loadu_si128, _mm_madd_epi16, _mm_setzero_si128, _mm_shuffle_epi32,
};

/// Exact `Σ x·w` of two pixels × four output channels over one 3×3 window:
/// `x[p][ky]` is pixel `p`'s window row `ky` (all three the same length `k`,
/// a multiple of 8; of 16 for the AVX2 loop), `w[j]` output channel `j`'s three rows back to back
/// (`3·k` values). Returns `[pixel][channel]`. The sums are exact as long as
/// they fit i32 (the conv's bound: module docs of `conv2d_s8`); lengths that
/// do not match give the sum over the common prefix.
pub(crate) fn window_2x4(x: [[&[i16]; 3]; 2], w: [&[i16]; 4]) -> [[i32; 4]; 2] {
    if x[0][0].len().is_multiple_of(16) && avx2() {
        // SAFETY: the CPU and the OS run AVX2 (probed just above).
        unsafe { window_2x4_avx2(x, w) }
    } else {
        // SAFETY: `sse2` is enabled on every x86-64 target (the cfg of this
        // module's declaration), which is all `window_2x4_sse2` requires.
        unsafe { window_2x4_sse2(x, w) }
    }
}

/// Unaligned load of eight int16 (zeros if `v` is shorter).
#[target_feature(enable = "sse2")]
#[inline]
fn load8(v: &[i16]) -> __m128i {
    if v.len() < 8 {
        return _mm_setzero_si128();
    }
    // SAFETY: `v` holds at least 8 int16 = 16 readable bytes (checked just
    // above); `loadu` has no alignment requirement.
    unsafe { _mm_loadu_si128(v.as_ptr().cast()) }
}

#[target_feature(enable = "sse2")]
#[inline]
fn hsum(v: __m128i) -> i32 {
    let a = _mm_add_epi32(v, _mm_shuffle_epi32::<0b01_00_11_10>(v));
    let b = _mm_add_epi32(a, _mm_shuffle_epi32::<0b10_11_00_01>(a));
    _mm_cvtsi128_si32(b)
}

#[target_feature(enable = "sse2")]
fn window_2x4_sse2(x: [[&[i16]; 3]; 2], w: [&[i16]; 4]) -> [[i32; 4]; 2] {
    let z = _mm_setzero_si128();
    let mut a = [[z; 4]; 2];
    let k = x[0][0].len();
    for (ky, (x0, x1)) in x[0].iter().zip(&x[1]).enumerate() {
        // Plain slicing, not `array::map`: a call out of a `target_feature`
        // function is not inlined, and costs a VZEROUPPER and spills here.
        let r = ky * k..(ky + 1) * k;
        let wr = [
            w[0].get(r.clone()).unwrap_or(&[]),
            w[1].get(r.clone()).unwrap_or(&[]),
            w[2].get(r.clone()).unwrap_or(&[]),
            w[3].get(r).unwrap_or(&[]),
        ];
        let rows = x0
            .chunks_exact(8)
            .zip(x1.chunks_exact(8))
            .zip(wr[0].chunks_exact(8).zip(wr[1].chunks_exact(8)))
            .zip(wr[2].chunks_exact(8).zip(wr[3].chunks_exact(8)));
        for (((p0, p1), (c0, c1)), (c2, c3)) in rows {
            let (p0, p1) = (load8(p0), load8(p1));
            for (j, c) in [c0, c1, c2, c3].into_iter().enumerate() {
                let c = load8(c);
                a[0][j] = _mm_add_epi32(a[0][j], _mm_madd_epi16(p0, c));
                a[1][j] = _mm_add_epi32(a[1][j], _mm_madd_epi16(p1, c));
            }
        }
    }
    let mut out = [[0i32; 4]; 2];
    for (o, a) in out.iter_mut().zip(&a) {
        for (o, &v) in o.iter_mut().zip(a) {
            *o = hsum(v);
        }
    }
    out
}

/// Unaligned load of sixteen int16 (zeros if `v` is shorter).
#[target_feature(enable = "avx2")]
#[inline]
fn load16(v: &[i16]) -> __m256i {
    if v.len() < 16 {
        return _mm256_setzero_si256();
    }
    // SAFETY: `v` holds at least 16 int16 = 32 readable bytes (checked just
    // above); `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
}

#[target_feature(enable = "avx2")]
#[inline]
fn hsum256(v: __m256i) -> i32 {
    hsum(_mm_add_epi32(
        _mm256_castsi256_si128(v),
        _mm256_extracti128_si256::<1>(v),
    ))
}

/// [`window_2x4_sse2`] on 16 lanes.
#[target_feature(enable = "avx2")]
fn window_2x4_avx2(x: [[&[i16]; 3]; 2], w: [&[i16]; 4]) -> [[i32; 4]; 2] {
    let z = _mm256_setzero_si256();
    let mut a = [[z; 4]; 2];
    let k = x[0][0].len();
    for (ky, (x0, x1)) in x[0].iter().zip(&x[1]).enumerate() {
        // Plain slicing, not `array::map`: a call out of a `target_feature`
        // function is not inlined, and costs a VZEROUPPER and spills here.
        let r = ky * k..(ky + 1) * k;
        let wr = [
            w[0].get(r.clone()).unwrap_or(&[]),
            w[1].get(r.clone()).unwrap_or(&[]),
            w[2].get(r.clone()).unwrap_or(&[]),
            w[3].get(r).unwrap_or(&[]),
        ];
        let rows = x0
            .chunks_exact(16)
            .zip(x1.chunks_exact(16))
            .zip(wr[0].chunks_exact(16).zip(wr[1].chunks_exact(16)))
            .zip(wr[2].chunks_exact(16).zip(wr[3].chunks_exact(16)));
        for (((p0, p1), (c0, c1)), (c2, c3)) in rows {
            let (p0, p1) = (load16(p0), load16(p1));
            for (j, c) in [c0, c1, c2, c3].into_iter().enumerate() {
                let c = load16(c);
                a[0][j] = _mm256_add_epi32(a[0][j], _mm256_madd_epi16(p0, c));
                a[1][j] = _mm256_add_epi32(a[1][j], _mm256_madd_epi16(p1, c));
            }
        }
    }
    let mut out = [[0i32; 4]; 2];
    for (o, a) in out.iter_mut().zip(&a) {
        for (o, &v) in o.iter_mut().zip(a) {
            *o = hsum256(v);
        }
    }
    out
}
#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// Both widths against the plain sum, on window rows of every length the
    /// conv uses and extreme values (|x| ≤ 255, |w| ≤ 128, as widened).
    #[test]
    fn sse2_and_avx2_windows_equal_the_plain_sums() {
        let mut rng = SmallRng::seed_from_u64(5);
        let mut avx2_checked = 0;
        for case in 0..200 {
            let k = 16 * rng.gen_range(1..=6);
            let val = |rng: &mut SmallRng, m: i16| match case % 3 {
                0 => {
                    if rng.gen() {
                        m
                    } else {
                        -m
                    }
                }
                _ => rng.gen_range(-m..=m),
            };
            let xs: Vec<Vec<i16>> = (0..6)
                .map(|_| (0..k).map(|_| val(&mut rng, 255)).collect())
                .collect();
            let ws: Vec<Vec<i16>> = (0..4)
                .map(|_| (0..3 * k).map(|_| val(&mut rng, 128)).collect())
                .collect();
            let x = [0, 1].map(|p| [0, 1, 2].map(|ky| &xs[3 * p + ky][..]));
            let w = [0, 1, 2, 3].map(|j| &ws[j][..]);
            let want = [0, 1].map(|p| {
                [0, 1, 2, 3].map(|j| {
                    (0..3)
                        .map(|ky| {
                            x[p][ky]
                                .iter()
                                .zip(&w[j][ky * k..])
                                .map(|(&a, &b)| a as i32 * b as i32)
                                .sum::<i32>()
                        })
                        .sum::<i32>()
                })
            });
            // SAFETY (test): SSE2 is baseline on x86-64.
            assert_eq!(unsafe { window_2x4_sse2(x, w) }, want, "sse2, case {case}");
            if avx2() {
                // SAFETY (test): probed just above.
                assert_eq!(unsafe { window_2x4_avx2(x, w) }, want, "avx2, case {case}");
                avx2_checked += 1;
            }
            assert_eq!(window_2x4(x, w), want, "dispatch, case {case}");
        }
        std::println!("AVX2 path checked on {avx2_checked} of 200 cases (0: this CPU has no AVX2)");
    }
}
