//! The x86-64 host's path of BU pooling ([`bu_pool_s16`](super::bu_pool_s16)):
//! its sums for 32 channels in AVX2: two map
//! positions per `VPMADDWD` (the pair of map weights broadcast, against the
//! two positions' features interleaved and widened to int16).

use crate::kernels::simd::avx2;
use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_castsi256_si128, _mm256_cvtepi8_epi16,
    _mm256_extracti128_si256, _mm256_loadu_si256, _mm256_madd_epi16, _mm256_set1_epi32,
    _mm256_setzero_si256, _mm256_storeu_si256, _mm256_unpackhi_epi8, _mm256_unpacklo_epi8,
};

/// `acc[k] = Σ_p map[p]·feat[32·p + k]` over the positions both slices hold
/// (`p < min(map.len(), feat.len() / 32)`), wrapping in i32 as the portable
/// loop does: that is the exact sum mod 2^32, so any order gives its bits
/// (each pair's `m0·f0 + m1·f1` is at most 2^23 in magnitude, exact in a
/// lane). `None` where AVX2 does not run.
pub(crate) fn pool32(map: &[i16], feat: &[i8]) -> Option<[i32; 32]> {
    if !avx2() {
        return None;
    }
    // SAFETY: the CPU and the OS run AVX2 (probed just above).
    Some(unsafe { pool32_avx2(map, feat) })
}

#[target_feature(enable = "avx2")]
fn pool32_avx2(map: &[i16], feat: &[i8]) -> [i32; 32] {
    let n = map.len().min(feat.len() / 32);
    let (map, feat) = (
        map.get(..n).unwrap_or(&[]),
        feat.get(..32 * n).unwrap_or(&[]),
    );
    let (mpairs, fpairs) = (map.chunks_exact(2), feat.chunks_exact(64));
    let (mrest, frest) = (mpairs.remainder(), fpairs.remainder());
    // Channels 0–7, 16–23, 8–15, 24–31 (the byte unpacks work per 128-bit half).
    let mut acc = [_mm256_setzero_si256(); 4];
    for (m, f) in mpairs.zip(fpairs) {
        let &[m0, m1] = m else { continue };
        let mm = (m0 as u16 as u32 | (m1 as u16 as u32) << 16) as i32;
        // SAFETY: `f` is 64 readable bytes (`chunks_exact(64)`); `loadu` has
        // no alignment requirement.
        let (f0, f1) = unsafe {
            (
                _mm256_loadu_si256(f.as_ptr().cast()),
                _mm256_loadu_si256(f.as_ptr().add(32).cast()),
            )
        };
        step(&mut acc, mm, f0, f1);
    }
    // An odd last position: its weight pairs with 0 (and its own features).
    if let (&[m0], Some(f)) = (mrest, frest.get(..32)) {
        // SAFETY: `f` is 32 readable bytes; `loadu` has no alignment requirement.
        let f0 = unsafe { _mm256_loadu_si256(f.as_ptr().cast()) };
        step(&mut acc, m0 as u16 as i32, f0, f0);
    }
    let mut out = [0i32; 32];
    for (o, a) in out
        .chunks_exact_mut(8)
        .zip([acc[0], acc[2], acc[1], acc[3]])
    {
        // SAFETY: `o` is 8 writable i32; `storeu` has no alignment requirement.
        unsafe { _mm256_storeu_si256(o.as_mut_ptr().cast(), a) };
    }
    out
}

/// Two positions: `mm` their two map weights (low half the first), `f0`,
/// `f1` their 32 feature bytes.
#[target_feature(enable = "avx2")]
#[inline]
fn step(acc: &mut [__m256i; 4], mm: i32, f0: __m256i, f1: __m256i) {
    // Byte pairs (f0[k], f1[k]), widened to int16 pairs.
    let (lo, hi) = (_mm256_unpacklo_epi8(f0, f1), _mm256_unpackhi_epi8(f0, f1));
    let w = [
        _mm256_cvtepi8_epi16(_mm256_castsi256_si128(lo)),
        _mm256_cvtepi8_epi16(_mm256_extracti128_si256::<1>(lo)),
        _mm256_cvtepi8_epi16(_mm256_castsi256_si128(hi)),
        _mm256_cvtepi8_epi16(_mm256_extracti128_si256::<1>(hi)),
    ];
    let mm = _mm256_set1_epi32(mm);
    for (a, w) in acc.iter_mut().zip(w) {
        *a = _mm256_add_epi32(*a, _mm256_madd_epi16(w, mm));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// Against the plain wrapping sum: random and extreme map entries
    /// (negative too) and features (−128, 127), odd and even lengths, feature
    /// maps shorter and longer than the map.
    #[test]
    fn pool32_equals_the_plain_wrapping_sum() {
        if !avx2() {
            std::println!("no AVX2 on this CPU: pool32 is not used here");
            return;
        }
        let mut rng = SmallRng::seed_from_u64(10);
        for case in 0..300 {
            let n = rng.gen_range(0..1100);
            let map: Vec<i16> = (0..n)
                .map(|_| match case % 3 {
                    0 => [i16::MIN, i16::MAX, 0][rng.gen_range(0..3)],
                    _ => rng.gen(),
                })
                .collect();
            let rows = match case % 7 {
                0 => n / 2,
                1 => n + 3,
                _ => n,
            };
            let feat: Vec<i8> = (0..32 * rows + case % 5)
                .map(|_| match case % 4 {
                    0 => [-128, 127][rng.gen_range(0..2)],
                    _ => rng.gen(),
                })
                .collect();
            let mut want = [0i32; 32];
            for (p, &m) in map.iter().enumerate().take(rows) {
                for (k, a) in want.iter_mut().enumerate() {
                    *a = a.wrapping_add(m as i32 * feat[32 * p + k] as i32);
                }
            }
            assert_eq!(pool32(&map, &feat), Some(want), "case {case}, n {n}");
        }
    }
}
