//! Fixed-point core: the Q-formats, saturating conversions, and the ONE
//! requantization rule of the runtime.
//!
//! # The requantization rule
//! A real scale `s > 0` is stored as an int32 multiplier `m` and a shift `e`
//! with `s = m · 2^(e − 31)`, `m ∈ [2^30, 2^31)` (or `m = 0` for `s = 0`).
//! Applying it to an int32 accumulator `x` is **single rounding**:
//!
//! ```text
//! requant(x) = floor( x·m / 2^(31−e) + 1/2 )      (round half toward +∞)
//! ```
//!
//! computed exactly in i64: one product, one rounding add, one arithmetic
//! shift. We chose single rounding (CMSIS-NN's newer path) over TFLM's double
//! rounding (`SaturatingRoundingDoublingHighMul` then `RoundingDivideByPOT`)
//! because it is exactly the rational result rounded once — the test below
//! checks it against an i128 rational reference — and it is one instruction
//! sequence on Cortex-M7 (`SMULL` + add + shift). Every kernel calls
//! [`Requant::apply`]; none re-derives it inline. The exact fast forms of the
//! rule that the kernels' epilogues run (`SMMUL`/`SMMULR` on Armv7E-M, AVX2
//! lanes on the host) are in `fixed::fast`, beside it, each tested against
//! [`Requant::apply`].
//!
//! # Q-formats used
//! | name | type | real value | used for |
//! |---|---|---|---|
//! | int8 affine | `i8` | `s·(q − z)` | conv/dense activations |
//! | int8 symmetric | `i8` | `s·q` (per output channel) | conv/dense weights |
//! | Q15 | `i16` | `q / 2^15` | probabilities, attention maps, coordinates in `[0,1]` |
//! | Q3.12 | `i16` | `q / 2^12` | sigmoid/tanh inputs (range ±8), LSTM gate pre-activations |
//! | Q0.15 (= Q15) | `i16` | `q / 2^15` | sigmoid/tanh outputs, LSTM hidden state |
//! | int16 symmetric | `i16` | `s·q` | recurrent-part activations, LSTM cell state |
//! | int32 | `i32` | `s_in·s_w·q` | accumulators and biases |

pub(crate) mod fast;

/// Q15 one: `1.0` would be 32768, which does not fit; the largest value is 32767.
pub const Q15_ONE: i32 = 1 << 15;
/// Fractional bits of the Q3.12 format (sigmoid/tanh inputs).
pub const Q3_12_FRAC: u32 = 12;
/// The real value of one Q15 step, `2^−15`, for the host side (the quantizer's
/// formats); the step never uses it.
pub const Q15_SCALE: f64 = 1.0 / Q15_ONE as f64;
/// The real value of one Q3.12 step, `2^−12`.
pub const Q3_12_SCALE: f64 = 1.0 / (1u32 << Q3_12_FRAC) as f64;

/// Saturate an i32 to the i8 range.
#[inline(always)]
pub const fn sat_i8(x: i32) -> i8 {
    if x > i8::MAX as i32 {
        i8::MAX
    } else if x < i8::MIN as i32 {
        i8::MIN
    } else {
        x as i8
    }
}

/// Saturate an i32 to the i16 range.
#[inline(always)]
pub const fn sat_i16(x: i32) -> i16 {
    if x > i16::MAX as i32 {
        i16::MAX
    } else if x < i16::MIN as i32 {
        i16::MIN
    } else {
        x as i16
    }
}

/// Saturate an i64 to the i32 range.
#[inline(always)]
pub const fn sat_i32(x: i64) -> i32 {
    if x > i32::MAX as i64 {
        i32::MAX
    } else if x < i32::MIN as i64 {
        i32::MIN
    } else {
        x as i32
    }
}

/// Arithmetic right shift by `k` with round-half-up (`floor(x/2^k + 1/2)`).
/// `k = 0` returns `x`. Requires `k < 63`.
#[inline(always)]
pub const fn round_shift_i64(x: i64, k: u32) -> i64 {
    if k == 0 {
        x
    } else {
        (x + (1i64 << (k - 1))) >> k
    }
}

/// A real multiplier `m · 2^(shift − 31)` (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Requant {
    /// Q31 mantissa in `[2^30, 2^31)`, or 0.
    pub mult: i32,
    /// Power-of-two exponent, in `[Requant::MIN_SHIFT, Requant::MAX_SHIFT]`.
    pub shift: i8,
}

impl Requant {
    /// Smallest exponent: scales down to about 2^−32.
    pub const MIN_SHIFT: i8 = -31;
    /// Largest exponent: scales up to 2^30.
    pub const MAX_SHIFT: i8 = 30;

    /// Build from raw parts, refusing values outside the documented range.
    /// This is the checked constructor the blob parser uses.
    pub const fn new_checked(mult: i32, shift: i8) -> Option<Requant> {
        let mult_ok = mult == 0 || (mult >= (1 << 30));
        if !mult_ok || shift < Self::MIN_SHIFT || shift > Self::MAX_SHIFT {
            return None;
        }
        Some(Requant { mult, shift })
    }

    /// Quantize a real scale (host/quantizer side; never called per tick).
    /// Returns `None` for negative, non-finite, or out-of-range scales.
    pub fn from_f64(scale: f64) -> Option<Requant> {
        if !scale.is_finite() || scale < 0.0 {
            return None;
        }
        if scale == 0.0 {
            return Some(Requant { mult: 0, shift: 0 });
        }
        // scale = f · 2^e with f ∈ [0.5, 1): read the exponent from the bits
        // (no libm in no_std), then normalise.
        let bits = scale.to_bits();
        let biased = ((bits >> 52) & 0x7ff) as i32;
        if biased == 0 {
            return None; // subnormal: far below MIN_SHIFT anyway
        }
        let mut e = biased - 1022;
        let mut f = scale / pow2(e);
        // f ∈ [0.5, 1); m = round(f · 2^31) may round up to 2^31.
        let mut m = (f * 2147483648.0 + 0.5) as i64;
        if m == 1i64 << 31 {
            m >>= 1;
            e += 1;
            f = 0.5;
        }
        let _ = f;
        if e < Self::MIN_SHIFT as i32 || e > Self::MAX_SHIFT as i32 {
            return None;
        }
        Some(Requant {
            mult: m as i32,
            shift: e as i8,
        })
    }

    /// The real value this multiplier stands for (host side, for reports and tests).
    pub fn to_f64(self) -> f64 {
        self.mult as f64 * pow2(self.shift as i32 - 31)
    }

    /// Apply the rule: `floor(x·m / 2^(31−shift) + 1/2)`, saturated to i32.
    #[inline(always)]
    pub fn apply(self, x: i32) -> i32 {
        self.prepare().apply(x)
    }

    /// The rule with the shift decoded, for a kernel that applies one
    /// multiplier to many accumulators (the decoding is then done once).
    #[inline(always)]
    pub const fn prepare(self) -> PreparedRequant {
        // shift ∈ [-31, 30] → k ∈ [1, 62].
        let k = (31 - self.shift as i32) as u32;
        PreparedRequant {
            mult: self.mult,
            // k = 0 only for a shift outside the documented range (pub fields):
            // the old rule's "no rounding" there, rather than an overflow.
            round: if k == 0 { 0 } else { 1i64 << (k - 1) },
            k,
        }
    }
}

/// A [`Requant`] with its shift decoded ([`Requant::prepare`]). Its
/// [`apply`](PreparedRequant::apply) *is* the rule ([`Requant::apply`] calls
/// it), so every kernel still rounds one way.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct PreparedRequant {
    mult: i32,
    /// `2^(k−1)`, the rounding term.
    round: i64,
    /// `31 − shift` ∈ [1, 62].
    k: u32,
}

impl PreparedRequant {
    /// `floor((x·m + 2^(k−1)) / 2^k)`, saturated to i32: one product, one
    /// rounding add, one shift.
    #[inline(always)]
    pub fn apply(self, x: i32) -> i32 {
        // |x·m| ≤ 2^62 and round ≤ 2^61: the i64 sum cannot overflow (it is
        // one SMLAL on Cortex-M).
        let v = x as i64 * self.mult as i64 + self.round;
        if self.k >= 32 {
            // The usual case (scales below 1/2): floor shifts compose, and
            // |v >> 32| < 2^31 so the result fits without saturation.
            ((v >> 32) as i32) >> (self.k - 32)
        } else {
            sat_i32(v >> self.k)
        }
    }
}

impl From<Requant> for PreparedRequant {
    #[inline(always)]
    fn from(rq: Requant) -> Self {
        rq.prepare()
    }
}

/// Per-row (per-output-channel) requantization, read in place.
///
/// A blob stores a layer's multipliers and shifts as two arrays (`i32`, `i8`)
/// that the runtime reads where they lie in flash; tests and host code often
/// hold `[Requant]`. Kernels take this view so both work without a copy. The
/// parts are validated by whoever builds the view (the blob parser checks every
/// pair with [`Requant::new_checked`]; a `[Requant]` is valid by construction).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RequantRows<'a> {
    /// An array of validated pairs.
    Pairs(&'a [Requant]),
    /// Two parallel arrays of equal length, every pair validated.
    Split {
        /// Mantissas.
        mult: &'a [i32],
        /// Exponents.
        shift: &'a [i8],
    },
}

impl<'a> RequantRows<'a> {
    /// A split view, if the arrays have equal length and every pair is valid.
    pub fn split(mult: &'a [i32], shift: &'a [i8]) -> Option<RequantRows<'a>> {
        let ok = mult.len() == shift.len()
            && mult
                .iter()
                .zip(shift)
                .all(|(&m, &s)| Requant::new_checked(m, s).is_some());
        ok.then_some(RequantRows::Split { mult, shift })
    }

    /// Number of rows.
    pub const fn len(&self) -> usize {
        match self {
            RequantRows::Pairs(p) => p.len(),
            RequantRows::Split { mult, .. } => mult.len(),
        }
    }

    /// True if there are no rows.
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Row `i`'s multiplier. `i < len()` is the caller's contract (checked once
    /// by each kernel's `shapes_ok`); past the end it returns a zero scale
    /// rather than panic.
    #[inline(always)]
    pub fn at(&self, i: usize) -> Requant {
        match self {
            RequantRows::Pairs(p) => p.get(i).copied().unwrap_or_default(),
            RequantRows::Split { mult, shift } => match (mult.get(i), shift.get(i)) {
                (Some(&mult), Some(&shift)) => Requant { mult, shift },
                _ => Requant::default(),
            },
        }
    }

    /// Rows `start..start + len` (for kernels run over a group of channels);
    /// rows past the end are left out (no panic path: callers ask only for
    /// rows the plan checked).
    pub fn sub(&self, start: usize, len: usize) -> RequantRows<'a> {
        let range = start..start.saturating_add(len);
        match *self {
            RequantRows::Pairs(p) => RequantRows::Pairs(p.get(range).unwrap_or(&[])),
            RequantRows::Split { mult, shift } => match (mult.get(range.clone()), shift.get(range))
            {
                (Some(mult), Some(shift)) => RequantRows::Split { mult, shift },
                _ => RequantRows::Split {
                    mult: &[],
                    shift: &[],
                },
            },
        }
    }
}

impl<'a> From<&'a [Requant]> for RequantRows<'a> {
    fn from(p: &'a [Requant]) -> Self {
        RequantRows::Pairs(p)
    }
}

impl<'a, const N: usize> From<&'a [Requant; N]> for RequantRows<'a> {
    fn from(p: &'a [Requant; N]) -> Self {
        RequantRows::Pairs(p)
    }
}

/// The LeakyReLU negative slope of model.md, 0.3, as a [`Requant`]
/// (`0.6·2^−1`, mantissa `round(0.6·2^31)`): a constant, so the step never
/// derives it from a float.
pub const LEAKY_SLOPE: Requant = Requant {
    mult: 1_288_490_189,
    shift: -1,
};

/// The same slope as a real number: the trainer's LeakyReLU (the one value both
/// read; the test pins [`LEAKY_SLOPE`] to it).
pub const LEAKY_SLOPE_F64: f64 = 0.3;

/// `2^e` as f64 for |e| < 1023, built from the bits (no libm).
fn pow2(e: i32) -> f64 {
    f64::from_bits(((e + 1023) as u64) << 52)
}

/// Requantize an i32 accumulator to affine int8: `sat(requant(acc) + zp)`.
#[inline(always)]
pub fn requant_to_i8(acc: i32, rq: impl Into<PreparedRequant>, zero_point: i32) -> i8 {
    sat_i8(rq.into().apply(acc).saturating_add(zero_point))
}

/// Requantize an i32 accumulator to symmetric int16: `sat(requant(acc))`.
#[inline(always)]
pub fn requant_to_i16(acc: i32, rq: Requant) -> i16 {
    sat_i16(rq.apply(acc))
}

/// The output integer of a requantizing kernel whose result may be `i8` or
/// `i16` (the conv: int8 maps, int16 BU logits). Every path saturates its
/// requantized value to `[MIN, MAX]` and stores it with [`ConvOut::narrow`],
/// so one rule serves both widths.
pub trait ConvOut: Copy + Default + sealed::Sealed + 'static {
    /// Smallest value.
    const MIN: i32;
    /// Largest value.
    const MAX: i32;
    /// A value already in `[MIN, MAX]` as this type.
    fn narrow(v: i32) -> Self;
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for i8 {}
    impl Sealed for i16 {}
}

impl ConvOut for i8 {
    const MIN: i32 = i8::MIN as i32;
    const MAX: i32 = i8::MAX as i32;
    #[inline(always)]
    fn narrow(v: i32) -> i8 {
        v as i8
    }
}

impl ConvOut for i16 {
    const MIN: i32 = i16::MIN as i32;
    const MAX: i32 = i16::MAX as i32;
    #[inline(always)]
    fn narrow(v: i32) -> i16 {
        v as i16
    }
}

/// Fused LeakyReLU in the integer domain, applied *before* requantization:
/// `x ≥ 0 ? x : x·slope`, with `slope` a [`Requant`] of the negative slope
/// (0.3 in model.md). Keeping the slope as its own multiplier keeps the rule single.
#[inline(always)]
pub fn leaky_relu_acc(acc: i32, neg_slope: impl Into<PreparedRequant>) -> i32 {
    if acc >= 0 {
        acc
    } else {
        neg_slope.into().apply(acc)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};

    /// Exact rational reference of the rule, in i128.
    fn reference(x: i32, rq: Requant) -> i32 {
        let k = 31 - rq.shift as i32;
        let num = x as i128 * rq.mult as i128;
        let den = 1i128 << k;
        // floor(num/den + 1/2) = floor((2·num + den) / (2·den))
        let v = (2 * num + den).div_euclid(2 * den);
        v.clamp(i32::MIN as i128, i32::MAX as i128) as i32
    }

    #[test]
    fn requant_matches_exact_rational_on_random_values_and_extremes() {
        let mut rng = SmallRng::seed_from_u64(7);
        let extremes = [i32::MIN, i32::MIN + 1, -1, 0, 1, i32::MAX - 1, i32::MAX];
        for _ in 0..20_000 {
            let shift = rng.gen_range(Requant::MIN_SHIFT..=Requant::MAX_SHIFT);
            let mult = if rng.gen_bool(0.05) {
                i32::MAX
            } else {
                rng.gen_range(1 << 30..=i32::MAX)
            };
            let rq = Requant::new_checked(mult, shift).unwrap();
            let x = if rng.gen_bool(0.1) {
                extremes[rng.gen_range(0..extremes.len())]
            } else {
                rng.gen()
            };
            assert_eq!(rq.apply(x), reference(x, rq), "x={x} rq={rq:?}");
        }
        for &x in &extremes {
            for shift in [Requant::MIN_SHIFT, -1, 0, Requant::MAX_SHIFT] {
                for mult in [1 << 30, i32::MAX] {
                    let rq = Requant { mult, shift };
                    assert_eq!(rq.apply(x), reference(x, rq));
                }
            }
        }
    }

    #[test]
    fn requant_rounds_half_up() {
        let half = Requant::from_f64(0.5).unwrap();
        assert_eq!(half.apply(3), 2); // 1.5 → 2
        assert_eq!(half.apply(-3), -1); // -1.5 → -1
        assert_eq!(half.apply(1), 1); // 0.5 → 1
    }

    #[test]
    fn from_f64_is_within_half_a_mantissa_ulp() {
        let mut rng = SmallRng::seed_from_u64(3);
        for _ in 0..10_000 {
            let s: f64 = 10f64.powf(rng.gen_range(-9.0..9.0));
            let rq = Requant::from_f64(s).unwrap();
            assert!(rq.mult >= 1 << 30);
            let rel = (rq.to_f64() - s).abs() / s;
            assert!(rel <= 2f64.powi(-31), "s={s} rel={rel}");
        }
        assert_eq!(Requant::from_f64(-1.0), None);
        assert_eq!(Requant::from_f64(f64::NAN), None);
        assert_eq!(Requant::from_f64(2f64.powi(40)), None);
    }

    #[test]
    fn checked_constructor_refuses_denormal_mantissas_and_wild_shifts() {
        assert!(Requant::new_checked(1 << 29, 0).is_none());
        assert!(Requant::new_checked(-5, 0).is_none());
        assert!(Requant::new_checked(1 << 30, 31).is_none());
        assert!(Requant::new_checked(1 << 30, -32).is_none());
        assert!(Requant::new_checked(0, 0).is_some());
    }

    #[test]
    fn leaky_slope_constant_is_0_3() {
        assert_eq!(Some(LEAKY_SLOPE), Requant::from_f64(LEAKY_SLOPE_F64));
        assert_eq!(LEAKY_SLOPE_F64, 0.3);
        assert!((LEAKY_SLOPE.to_f64() - 0.3).abs() < 1e-9);
    }

    #[test]
    fn requant_rows_split_and_pairs_agree() {
        let pairs = [
            Requant::from_f64(0.25).unwrap(),
            Requant::from_f64(3.0).unwrap(),
        ];
        let mult = [pairs[0].mult, pairs[1].mult];
        let shift = [pairs[0].shift, pairs[1].shift];
        let split = RequantRows::split(&mult, &shift).unwrap();
        let p = RequantRows::from(&pairs);
        for i in 0..2 {
            assert_eq!(split.at(i), p.at(i));
        }
        assert_eq!(split.at(5), Requant::default());
        assert!(RequantRows::split(&[5], &[0]).is_none());
        assert!(RequantRows::split(&mult, &shift[..1]).is_none());
    }

    #[test]
    fn saturation_clamps() {
        assert_eq!(sat_i8(300), 127);
        assert_eq!(sat_i8(-300), -128);
        assert_eq!(sat_i16(40000), 32767);
        assert_eq!(sat_i32(i64::MAX), i32::MAX);
    }
}
