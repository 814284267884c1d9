//! The requantization rule ([`Requant::apply`]) in exact fast forms, for the
//! kernels' epilogues: the same bits, fewer instructions. Nothing here is a
//! second rule: each form is the rule rewritten for a range of shifts, and the
//! tests hold every form to [`Requant::apply`].
//!
//! With `k = 31 − shift` the rule is `floor((x·m + 2^(k−1)) / 2^k)`:
//! - `k ≥ 33` (every conv multiplier of a quantized model): the rounding term
//!   `2^(k−1)` is a whole multiple of `2^32`, so it passes the floor of the
//!   high word unchanged and the rule is `(hi32(x·m) + 2^(k−33)) >> (k − 32)`
//!   (`SMMUL`, add, shift on Armv7E-M);
//! - `k = 32`: `hi32(x·m + 2^31)`, the rule unshifted (`SMMULR`);
//! - `k < 32` (scales of 1/2 and more): no fast form, the rule as it stands.
//!
//! [`FastRq`] holds one multiplier in its form (the Armv7E-M conv epilogue,
//! `kernels::conv2d_s8::dsp`); `Finish8` (x86-64, [`x86`]) is the whole conv
//! epilogue of eight channels in AVX2 on the `k ≥ 32` forms (the host conv,
//! `kernels::conv2d_s8::x86`).

use super::Requant;
#[cfg(doc)]
use super::{leaky_relu_acc, PreparedRequant};

// The AVX2 epilogue: intrinsics behind run-time detection, so unsafe code
// (each block with its safety argument).
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
pub(crate) mod x86;

/// A multiplier of the requantization rule ([`Requant::apply`],
/// `floor((x·m + 2^(k−1)) / 2^k)`, `k = 31 − shift`) in the cheapest
/// exact form for its `k` (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum FastRq {
    /// `k ≥ 33`: the rounding term `2^(k−1)` is a whole multiple of
    /// `2^32`, so `floor(v / 2^32) = hi(x·m) + 2^(k−33)` exactly and the
    /// rule is `(hi(x·m) + add) >> sh` with `sh = k − 32` (`SMMUL`, add,
    /// shift). The sum fits an i32: it is the rule's own `v >> 32`.
    Hi {
        /// The multiplier.
        m: i32,
        /// `2^(k−33)`.
        add: i32,
        /// `k − 32`.
        sh: u32,
    },
    /// `k = 32`: `hi(x·m + 2^31)`, the rule unshifted (`SMMULR`).
    Round {
        /// The multiplier.
        m: i32,
    },
    /// `k < 32` (scales of 1/2 and more): the rule as it stands.
    Other,
}

impl FastRq {
    /// The form of `r`.
    pub(crate) fn new(r: Requant) -> FastRq {
        let k = 31 - r.shift as i32;
        if (33..=62).contains(&k) {
            FastRq::Hi {
                m: r.mult,
                add: 1 << (k - 33),
                sh: (k - 32) as u32,
            }
        } else if k == 32 {
            FastRq::Round { m: r.mult }
        } else {
            FastRq::Other
        }
    }
}

/// [`FastRq::Hi`] on `x`.
#[inline(always)]
pub(crate) fn hi(x: i32, m: i32, add: i32, sh: u32) -> i32 {
    (((x as i64 * m as i64) >> 32) as i32).wrapping_add(add) >> sh
}

/// [`FastRq::Round`] on `x`.
#[inline(always)]
pub(crate) fn round(x: i32, m: i32) -> i32 {
    ((x as i64 * m as i64 + (1 << 31)) >> 32) as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{rngs::SmallRng, Rng, SeedableRng};

    /// Accumulators at both i32 ends, around 0 and random.
    fn sample(rng: &mut SmallRng, i: usize) -> i32 {
        match i % 6 {
            0 => i32::MAX - rng.gen_range(0..1000),
            1 => i32::MIN + rng.gen_range(0..1000),
            2 => rng.gen_range(-1000..1000),
            _ => rng.gen(),
        }
    }

    /// Every form equals the rule on every shift the blob allows (mantissas
    /// at both ends of `[2^30, 2^31)` and random; multipliers of 0) and on
    /// accumulators at both i32 ends; `k < 32` has no form.
    #[test]
    fn every_fast_form_is_the_rule() {
        let mut rng = SmallRng::seed_from_u64(41);
        let (mut his, mut rounds) = (0, 0);
        for shift in -31i8..=30 {
            for j in 0..40 {
                let mult = match j {
                    0 => 1 << 30,
                    1 => i32::MAX,
                    2 => 0,
                    _ => rng.gen_range(1 << 30..=i32::MAX),
                };
                let rq = Requant { mult, shift };
                let k = 31 - shift as i32;
                let f = FastRq::new(rq);
                for i in 0..200 {
                    let x = sample(&mut rng, i);
                    let want = rq.apply(x);
                    match f {
                        FastRq::Hi { m, add, sh } => {
                            assert!(k >= 33);
                            assert_eq!(hi(x, m, add, sh), want, "{rq:?} x={x}");
                            his += 1;
                        }
                        FastRq::Round { m } => {
                            assert_eq!(k, 32);
                            assert_eq!(round(x, m), want, "{rq:?} x={x}");
                            rounds += 1;
                        }
                        FastRq::Other => assert!(k < 32, "{rq:?} has a form"),
                    }
                }
            }
        }
        assert!(his > 100_000 && rounds > 1000, "{his} {rounds}");
    }

    /// The LeakyReLU slope is of the `Round` form: the epilogues' `x < 0 ?
    /// round(x, slope) : x` is [`leaky_relu_acc`] with it.
    #[test]
    fn the_leaky_slope_has_the_round_form() {
        let FastRq::Round { m } = FastRq::new(crate::fixed::LEAKY_SLOPE) else {
            panic!("LEAKY_SLOPE is not k = 32");
        };
        let mut rng = SmallRng::seed_from_u64(42);
        for i in 0..100_000 {
            let x = sample(&mut rng, i);
            let fast = if x >= 0 { x } else { round(x, m) };
            assert_eq!(
                fast,
                crate::fixed::leaky_relu_acc(x, crate::fixed::LEAKY_SLOPE)
            );
        }
    }
}
