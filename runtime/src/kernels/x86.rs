//! x86-64 primitives of the host (SSE2 or AVX2): with [`dsp`](super::dsp),
//! the only unsafe code of the runtime.
//!
//! - [`window_2x4`]: the conv's dot path (`PMADDWD`, two pixels × four
//!   channels), for shapes the broadcast path does not take;
//! - [`conv3x3`]: one conv output row by broadcasting, blocks of pixels ×
//!   channels summed in registers (AVX2), with [`Finish8`], the AVX2
//!   epilogue, applied there;
//! - [`pool`]: BU pooling's 32-channel sums (AVX2);
//! - [`on_avx2`]: plain integer kernels compiled a second time for AVX2.
//!
//! LLVM vectorizes a single int16 dot product into `PMADDWD` by itself, but
//! not a register-blocked one (several pixels × channels sharing loads), which
//! is where the speed is; hence the intrinsics. SSE2 is part of the x86-64
//! baseline; AVX2 (twice the lanes) is detected once at run time with
//! `CPUID`/`XGETBV`, as `std`'s `is_x86_feature_detected!` would (this crate
//! is `no_std`). Every path gives the same exact integer sums.

use super::conv2d_s8::ConvOut;
use crate::fixed::Requant;
use core::arch::x86_64::{
    __cpuid, __cpuid_count, __m128i, __m256i, _mm256_add_epi32, _mm256_add_epi64, _mm256_and_si256,
    _mm256_blend_epi32, _mm256_blendv_epi8, _mm256_castsi256_si128, _mm256_extracti128_si256,
    _mm256_loadu_si256, _mm256_madd_epi16, _mm256_max_epi32, _mm256_min_epi32, _mm256_mul_epi32,
    _mm256_set1_epi32, _mm256_setzero_si256, _mm256_srai_epi32, _mm256_srav_epi32,
    _mm256_srli_epi64, _mm256_storeu_si256, _mm256_xor_si256, _mm_add_epi32, _mm_cvtsi128_si32,
    _mm_loadu_si128, _mm_madd_epi16, _mm_setzero_si128, _mm_shuffle_epi32, _xgetbv,
};
use core::marker::PhantomData;
use core::sync::atomic::{AtomicU8, Ordering};

pub(crate) mod conv3x3;
pub(crate) mod pool;

/// Run-time AVX2 support: 0 not yet probed, 1 no, 2 yes.
static AVX2: AtomicU8 = AtomicU8::new(0);

/// Does this CPU, and the OS, run AVX2? (CPUID.7.EBX[5] for the instructions;
/// CPUID.1.ECX[27] OSXSAVE and [28] AVX, then XCR0 bits 1–2 for the OS saving
/// the YMM registers.)
fn avx2() -> bool {
    match AVX2.load(Ordering::Relaxed) {
        1 => false,
        2 => true,
        _ => {
            let l1 = __cpuid(1);
            let (osxsave, avx) = (l1.ecx & (1 << 27) != 0, l1.ecx & (1 << 28) != 0);
            // SAFETY: OSXSAVE set means the OS enabled XGETBV (CPUID.1.ECX[27]).
            let ymm_saved = osxsave && unsafe { xcr0() } & 0b110 == 0b110;
            let yes = avx && ymm_saved && __cpuid_count(7, 0).ebx & (1 << 5) != 0;
            AVX2.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
            yes
        }
    }
}

/// [`avx2`] for the tests of the paths that use it.
#[cfg(test)]
pub(crate) fn avx2_runs() -> bool {
    avx2()
}

/// Run `f` compiled for AVX2 where the CPU and OS run it (`None`, `f` not
/// run, elsewhere): the host's multiversioning of plain integer kernels
/// (`kernels::on_avx2`). `f` is inlined into an AVX2 function, so LLVM
/// vectorizes its loops with 256-bit integer instructions; integer code means
/// the same thing at any width, so the results are the baseline build's bits.
#[inline(always)]
pub(crate) fn on_avx2<R>(f: impl FnOnce() -> R) -> Option<R> {
    if !avx2() {
        return None;
    }
    // SAFETY: the CPU and the OS run AVX2 (probed just above).
    Some(unsafe { run_avx2(f) })
}

/// # Safety
/// Only where AVX2 runs.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn run_avx2<R>(f: impl FnOnce() -> R) -> R {
    f()
}

/// XCR0, the OS's mask of saved register states.
///
/// # Safety
/// Only where CPUID.1.ECX[27] (OSXSAVE) is set.
#[target_feature(enable = "xsave")]
unsafe fn xcr0() -> u64 {
    // SAFETY: XGETBV of register 0 is enabled (the caller's contract).
    unsafe { _xgetbv(0) }
}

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

/// The conv epilogue (`conv2d_s8::finish`: saturating bias add, LeakyReLU,
/// requantization, zero point, saturation to `T`) of eight output channels at
/// once, in AVX2. Made only where AVX2 runs and every multiplier has
/// `k = 31 − shift ≥ 32` (scales below 1/2: every conv of a quantized model),
/// where the rule `((x·m + 2^(k−1)) >> 32) >> (k − 32)` is exactly
/// `(hi32(x·m + lo) + r) >> (k − 32)` with `lo = 2^31` for `k = 32` (else 0)
/// and `r = 2^(k−33)` for `k ≥ 33` (else 0): the rounding term's part above
/// bit 32 passes the floor unchanged. So the bits are `finish`'s (tested).
///
/// `T` is the output type (`i8`, or `i16` for the BU logits): its bounds are
/// the final saturation, and the type ties an epilogue to the stores of that
/// width.
#[derive(Clone, Copy)]
pub(crate) struct Finish8<T> {
    bias: [i32; 8],
    rq: Rq8,
    slope: Option<Rq8>,
    zp: i32,
    out: PhantomData<T>,
}

/// One requantization rule per lane, in the form above.
#[derive(Clone, Copy)]
struct Rq8 {
    mult: [i32; 8],
    /// `lo` of lanes 0, 2, 4, 6, then of lanes 1, 3, 5, 7: the order the
    /// products come in, so each is one vector load (gathering them at run
    /// time stalls on store forwarding, which cost more than the arithmetic).
    lo: [[i64; 4]; 2],
    r: [i32; 8],
    sh: [i32; 8],
}

impl Rq8 {
    fn new(rq: [Requant; 8]) -> Option<Rq8> {
        let mut q = Rq8 {
            mult: [0; 8],
            lo: [[0; 4]; 2],
            r: [0; 8],
            sh: [0; 8],
        };
        for (i, rq) in rq.iter().enumerate() {
            let k = 31 - rq.shift as i32;
            if !(32..=62).contains(&k) {
                return None;
            }
            q.mult[i] = rq.mult;
            q.lo[i % 2][i / 2] = if k == 32 { 1 << 31 } else { 0 };
            q.r[i] = if k >= 33 { 1 << (k - 33) } else { 0 };
            q.sh[i] = k - 32;
        }
        Some(q)
    }
}

impl<T: ConvOut> Finish8<T> {
    /// `None` where this CPU has no AVX2, or a multiplier or the zero point
    /// is outside the form above (the caller then runs `finish`).
    pub(crate) fn new(
        bias: [i32; 8],
        rq: [Requant; 8],
        slope: Option<Requant>,
        zp: i32,
    ) -> Option<Finish8<T>> {
        if !avx2() || !(T::MIN..=T::MAX).contains(&zp) {
            return None;
        }
        let slope = match slope {
            Some(s) => Some(Rq8::new([s; 8])?),
            None => None,
        };
        Some(Finish8 {
            bias,
            rq: Rq8::new(rq)?,
            slope,
            zp,
            out: PhantomData,
        })
    }

    /// The eight outputs of eight accumulators.
    pub(crate) fn run(&self, sums: &[i32; 8]) -> [T; 8] {
        // SAFETY: a `Finish8` exists only where AVX2 runs (`new` probes it).
        let y = unsafe { finish8_avx2(self, sums) };
        y.map(T::narrow)
    }
}

#[target_feature(enable = "avx2")]
#[inline]
fn load8_i32(v: &[i32; 8]) -> __m256i {
    // SAFETY: 8 i32 = 32 readable bytes; `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
}

#[target_feature(enable = "avx2")]
#[inline]
fn load4_i64(v: &[i64; 4]) -> __m256i {
    // SAFETY: 4 i64 = 32 readable bytes; `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_si256(v.as_ptr().cast()) }
}

/// The rule of [`Rq8`] on eight lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn requant8(x: __m256i, q: &Rq8) -> __m256i {
    let m = load8_i32(&q.mult);
    let [le, lo] = &q.lo;
    // Products of the even lanes, then of the odd lanes (moved down), as i64.
    let pe = _mm256_add_epi64(_mm256_mul_epi32(x, m), load4_i64(le));
    let po = _mm256_add_epi64(
        _mm256_mul_epi32(_mm256_srli_epi64::<32>(x), _mm256_srli_epi64::<32>(m)),
        load4_i64(lo),
    );
    // High halves back in lane order: even ones moved down, odd ones in place.
    let hi = _mm256_blend_epi32::<0b1010_1010>(_mm256_srli_epi64::<32>(pe), po);
    _mm256_srav_epi32(_mm256_add_epi32(hi, load8_i32(&q.r)), load8_i32(&q.sh))
}

#[target_feature(enable = "avx2")]
fn finish8_avx2<T: ConvOut>(f: &Finish8<T>, sums: &[i32; 8]) -> [i32; 8] {
    let y = finish8_v(f, load8_i32(sums));
    let mut out = [0i32; 8];
    // SAFETY: `out` is 32 writable bytes; `storeu` has no alignment requirement.
    unsafe { _mm256_storeu_si256(out.as_mut_ptr().cast(), y) };
    out
}

/// [`Finish8`] on sums in a register: outputs in `[T::MIN, T::MAX]` as i32 lanes.
#[target_feature(enable = "avx2")]
#[inline]
fn finish8_v<T: ConvOut>(f: &Finish8<T>, a: __m256i) -> __m256i {
    let b = load8_i32(&f.bias);
    // Saturating add: overflow iff both operands differ in sign from the sum.
    let s = _mm256_add_epi32(a, b);
    let ovf = _mm256_srai_epi32::<31>(_mm256_and_si256(
        _mm256_xor_si256(a, s),
        _mm256_xor_si256(b, s),
    ));
    let sat = _mm256_xor_si256(_mm256_srai_epi32::<31>(a), _mm256_set1_epi32(i32::MAX));
    let mut acc = _mm256_blendv_epi8(s, sat, ovf);
    if let Some(slope) = &f.slope {
        let neg = _mm256_srai_epi32::<31>(acc);
        acc = _mm256_blendv_epi8(acc, requant8(acc, slope), neg);
    }
    let y = requant8(acc, &f.rq);
    // Clamping to ±8·2^bits first (±1024 for int8) keeps the saturating
    // `y + zp` exact for |zp| ≤ 2^bits without a saturating add: past the
    // pre-clamp both ends saturate either way.
    let pre = 8 * (T::MAX + 1);
    let y = _mm256_min_epi32(
        _mm256_max_epi32(y, _mm256_set1_epi32(-pre)),
        _mm256_set1_epi32(pre),
    );
    let y = _mm256_add_epi32(y, _mm256_set1_epi32(f.zp));
    _mm256_min_epi32(
        _mm256_max_epi32(y, _mm256_set1_epi32(T::MIN)),
        _mm256_set1_epi32(T::MAX),
    )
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

    /// The AVX2 epilogue against `finish`, on random and extreme sums,
    /// biases (both saturation ends), multipliers with k = 32 and k ≥ 33,
    /// zero points at both ends, LeakyReLU on and off.
    #[test]
    fn avx2_epilogue_equals_finish() {
        use crate::kernels::conv2d_s8::finish;
        const LEAKY: Requant = crate::fixed::LEAKY_SLOPE;
        if !avx2() {
            std::println!("no AVX2 on this CPU: the epilogue is not used here");
            return;
        }
        let mut rng = SmallRng::seed_from_u64(9);
        let mut made = 0;
        for case in 0..3000 {
            let rq = [0; 8].map(|_| {
                let e = match case % 4 {
                    0 => -1.0..-0.3,
                    _ => -9.0..-0.31,
                };
                Requant::from_f64(10f64.powf(rng.gen_range(e))).unwrap()
            });
            let bias = [0; 8].map(|_| match rng.gen_range(0..5) {
                0 => i32::MAX - rng.gen_range(0..1 << 25),
                1 => i32::MIN + rng.gen_range(0..1 << 25),
                _ => rng.gen_range(-2_000_000..2_000_000),
            });
            let sums = [0; 8].map(|_| rng.gen_range(-(1 << 24)..1 << 24));
            let slope = (case % 2 == 0).then_some(LEAKY);
            let zp = match case % 5 {
                0 => -128,
                1 => 127,
                _ => rng.gen_range(-128..=127),
            };
            // The int16 epilogue (the BU logits) on the same sums, its zero
            // point at both int16 ends too.
            let zp16 = match case % 7 {
                0 => -32768,
                1 => 32767,
                2 => 0,
                _ => zp * 200,
            };
            let (Some(f), Some(f16)) = (
                Finish8::<i8>::new(bias, rq, slope, zp),
                Finish8::<i16>::new(bias, rq, slope, zp16),
            ) else {
                continue;
            };
            made += 1;
            let slope = slope.map(Requant::prepare);
            let want: [i8; 8] =
                core::array::from_fn(|i| finish(sums[i], bias[i], slope, rq[i].prepare(), zp));
            let want16: [i16; 8] =
                core::array::from_fn(|i| finish(sums[i], bias[i], slope, rq[i].prepare(), zp16));
            assert_eq!(
                f.run(&sums),
                want,
                "case {case}: {rq:?} {bias:?} {sums:?} {zp}"
            );
            assert_eq!(
                f16.run(&sums),
                want16,
                "int16, case {case}: {rq:?} {bias:?} {sums:?} {zp16}"
            );
        }
        assert!(made > 2000, "only {made} cases had the AVX2 form");
    }
}
