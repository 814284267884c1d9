//! x86-64 SSE2 primitive of the host's conv path (`PMADDWD`): with
//! [`dsp`](super::dsp), the only unsafe code of the runtime.
//!
//! LLVM vectorizes a single int16 dot product into `PMADDWD` by itself, but
//! not a register-blocked one (several pixels × channels sharing loads), which
//! is where the speed is; hence the intrinsics. SSE2 is part of the x86-64
//! baseline, so there is no run-time detection and no other path to keep.

use core::arch::x86_64::{
    __m128i, _mm_add_epi32, _mm_cvtsi128_si32, _mm_loadu_si128, _mm_madd_epi16, _mm_setzero_si128,
    _mm_shuffle_epi32,
};

/// Exact `Σ x·w` of two pixels × four output channels over one 3×3 window:
/// `x[p][ky]` is pixel `p`'s window row `ky` (all three the same length `k`,
/// a multiple of 8), `w[j]` output channel `j`'s three rows back to back
/// (`3·k` values). Returns `[pixel][channel]`. The sums are exact as long as
/// they fit i32 (the conv's bound: module docs of `conv2d_s8`); lengths that
/// do not match give the sum over the common prefix.
pub(crate) fn window_2x4(x: [[&[i16]; 3]; 2], w: [&[i16]; 4]) -> [[i32; 4]; 2] {
    // SAFETY: `sse2` is enabled on every x86-64 target (the cfg of this
    // module's declaration), which is all `window_2x4_sse2` requires.
    unsafe { window_2x4_sse2(x, w) }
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
        let wr = w.map(|c| c.get(ky * k..(ky + 1) * k).unwrap_or(&[]));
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
