//! The conv epilogue of eight channels in AVX2 ([`Finish8`]) on the rule's
//! `k ≥ 32` forms (`fixed::fast`'s module docs): the host conv's
//! (`kernels::conv2d_s8::x86`) bias, LeakyReLU, requantization, zero point and
//! saturation on sums in a register, bit for bit `conv2d_s8::finish` (tested
//! below). Intrinsics behind the run-time AVX2 probe (`kernels::simd`), each
//! unsafe block with its safety argument.

use crate::fixed::{ConvOut, Requant};
use crate::kernels::simd::avx2;
use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_add_epi64, _mm256_and_si256, _mm256_blend_epi32,
    _mm256_blendv_epi8, _mm256_loadu_si256, _mm256_max_epi32, _mm256_min_epi32, _mm256_mul_epi32,
    _mm256_set1_epi32, _mm256_srai_epi32, _mm256_srav_epi32, _mm256_srli_epi64,
    _mm256_storeu_si256, _mm256_xor_si256,
};
use core::marker::PhantomData;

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
pub(crate) fn finish8_v<T: ConvOut>(f: &Finish8<T>, a: __m256i) -> __m256i {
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
