//! Scaled dot-product multi-head attention over a few int16 tokens
//! (model.md §2.4: the encoder/decoder self-attention and the decoder's
//! cross-attention).
//!
//! `out[i, head] = Σ_j softmax_j(Q[i,head]·K[j,head] / √hd) · V[j, head]`,
//! heads being contiguous column blocks of width `hd = d / heads`. Queries
//! `[n_q, d]`, keys and values `[n_k, d]`, output `[n_q, d]`, all int16
//! symmetric row-major. The Q/K/V and output projections are dense layers the
//! caller runs; self-attention is the call with K and V from the same tokens.
//!
//! # Arithmetic
//! - scores: exact i64 dot products (int16·int16 over `hd` terms can exceed
//!   i32); the difference to the row maximum is rounded down by
//!   [`SCORE_SHIFT`] bits (fine: one unit is then `2^6·s_q·s_k/√hd`, ~2e−7 of
//!   the exponent for tokens near ±4) so it fits the i32 a [`Requant`] takes,
//!   and enters the exponent domain of [`super::softmax_s16`].
//! - weights: Q0.31 (`round(e_j/S · 2^31)`, one [`Normalizer`] per row), not
//!   Q15: with 16 keys, Q15 weights would cost up to 16·2^−16 of the value range.
//! - output: `Σ_j w_j·V[j]` in i64 (Q31 value units), rounded to Q15 value
//!   units, then the one requant `s_v / (2^15·s_out)` to int16.
//!
//! # Error bound
//! Against f64 on the same int16 tokens with the exact real scales, every
//! output is within 0.5 + 2^−6 LSB of `y_f64 / s_out` (unsaturated outputs).

use super::softmax_s16::{exp_of_diff, logit_requant, Normalizer, PRE_SHIFT_I32};
use super::ShapeError;
use crate::fixed::{requant_to_i16, round_shift_i64, sat_i32, Requant};
use nalgebra::ComplexField;

/// Right shift of score differences before the exponent requant: supports
/// head widths up to 64 (`|Δscore| ≤ 2·hd·2^30 < 2^(31+6)`).
pub const SCORE_SHIFT: u32 = 6;

/// Shapes and requantization of one attention call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MhaParams {
    /// Number of query tokens.
    pub n_q: usize,
    /// Number of key/value tokens (the softmax length).
    pub n_k: usize,
    /// Token width d (all heads).
    pub d: usize,
    /// Number of heads; `d % heads == 0`, `d / heads ≤ 64`.
    pub heads: usize,
    /// Exponent requant of `Δscore >> SCORE_SHIFT` ([`MhaParams::requants`]).
    pub score_rq: Requant,
    /// Output requant `s_v / (2^15·s_out)` ([`MhaParams::requants`]).
    pub out_rq: Requant,
}

impl MhaParams {
    /// Host side: `(score_rq, out_rq)` for token scales `s_q, s_k, s_v`, output
    /// scale `s_out` and head width `hd`. `None` if a scale is out of range.
    pub fn requants(
        s_q: f64,
        s_k: f64,
        s_v: f64,
        s_out: f64,
        hd: usize,
    ) -> Option<(Requant, Requant)> {
        if hd == 0 || s_out.is_nan() || s_out <= 0.0 {
            return None;
        }
        let per_unit = s_q * s_k / ComplexField::sqrt(hd as f64) * (1u64 << SCORE_SHIFT) as f64;
        let score = logit_requant(per_unit, PRE_SHIFT_I32)?;
        let out = Requant::from_f64(s_v / (32768.0 * s_out))?;
        Some((score, out))
    }

    /// Head width `d / heads`.
    pub fn head_dim(&self) -> usize {
        self.d / self.heads.max(1)
    }

    /// Whether slices of these lengths fit: exactly `n_q·d` queries, `n_k·d`
    /// keys and values, `n_k` scratch and `n_q·d` outputs, `d` a multiple of
    /// `heads` with heads at most 64 wide ([`SCORE_SHIFT`]), `n_k > 0`. The
    /// check [`mha_s16`] runs first and the plan runs once at boot.
    pub const fn shapes_ok(
        &self,
        q: usize,
        k: usize,
        v: usize,
        scratch: usize,
        out: usize,
    ) -> bool {
        let (n_q, n_k, d, heads) = (self.n_q, self.n_k, self.d, self.heads);
        heads > 0
            && d > 0
            && d % heads == 0
            && d / heads <= 64
            && n_k > 0
            && q == n_q * d
            && k == n_k * d
            && v == n_k * d
            && scratch == n_k
            && out == n_q * d
    }
}

/// Multi-head attention (module docs). `scratch` holds `n_k` i64 (scores,
/// then weights). Error bound: within 0.5 + 2^−6 output LSB of f64.
/// Shapes per [`MhaParams::shapes_ok`] (exact lengths), else [`ShapeError`]
/// (nothing written).
pub fn mha_s16(
    q: &[i16],
    k: &[i16],
    v: &[i16],
    p: &MhaParams,
    scratch: &mut [i64],
    out: &mut [i16],
) -> Result<(), ShapeError> {
    // The same code built for AVX2 on the host where it runs (same bits).
    if let Some(r) = super::on_avx2(|| mha_s16_body(q, k, v, p, scratch, out)) {
        return r;
    }
    mha_s16_body(q, k, v, p, scratch, out)
}

#[inline(always)]
fn mha_s16_body(
    q: &[i16],
    k: &[i16],
    v: &[i16],
    p: &MhaParams,
    scratch: &mut [i64],
    out: &mut [i16],
) -> Result<(), ShapeError> {
    let (n_q, n_k, d) = (p.n_q, p.n_k, p.d);
    let hd = p.head_dim();
    let ok = p.shapes_ok(q.len(), k.len(), v.len(), scratch.len(), out.len());
    let w = scratch.get_mut(..n_k);
    let (true, Some(w)) = (ok, w) else {
        return Err(ShapeError("mha_s16"));
    };
    // Tokens are rows of `d`; a head is columns `c0 .. c0 + hd` of each row.
    fn cols(row: &[i16], c0: usize, hd: usize) -> &[i16] {
        row.get(c0..c0 + hd).unwrap_or(&[])
    }
    for head in 0..p.heads {
        let c0 = head * hd;
        for (qi, oi) in q.chunks_exact(d).zip(out.chunks_exact_mut(d)).take(n_q) {
            let qi = cols(qi, c0, hd);
            for (s, kj) in w.iter_mut().zip(k.chunks_exact(d)) {
                let kj = cols(kj, c0, hd);
                *s = qi.iter().zip(kj).map(|(&a, &b)| a as i64 * b as i64).sum();
            }
            let max = w.iter().copied().max().unwrap_or(0);
            let mut sum = 0u64;
            for s in w.iter_mut() {
                let diff = sat_i32(round_shift_i64(*s - max, SCORE_SHIFT));
                let e = exp_of_diff(diff, PRE_SHIFT_I32, p.score_rq);
                sum += e as u64;
                *s = e as i64;
            }
            let norm = Normalizer::new(sum);
            for s in w.iter_mut() {
                *s = norm.scale(*s as u32, 31);
            }
            // Σ_j w_j·v_j per column: exact in i64 (Σ w·v ≤ 2^31 · 2^15 · n_k
            // fits for any realistic n_k), so the order of the sum is free.
            let mut acc = [0i64; 64];
            for (&wj, vj) in w.iter().zip(v.chunks_exact(d)) {
                for (a, &x) in acc.iter_mut().zip(cols(vj, c0, hd)) {
                    *a += wj * x as i64;
                }
            }
            let oi = oi.get_mut(c0..c0 + hd).unwrap_or_default();
            for (o, &a) in oi.iter_mut().zip(&acc) {
                let q15 = sat_i32(round_shift_i64(a, 16));
                *o = requant_to_i16(q15, p.out_rq);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// f64 attention on the same integers; returns outputs in units of s_out.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        q: &[i16],
        k: &[i16],
        v: &[i16],
        n_q: usize,
        n_k: usize,
        d: usize,
        heads: usize,
        s: (f64, f64, f64, f64),
    ) -> Vec<f64> {
        let hd = d / heads;
        let mut out = std::vec![0.0; n_q * d];
        for h in 0..heads {
            let c0 = h * hd;
            for i in 0..n_q {
                let sc: Vec<f64> = (0..n_k)
                    .map(|j| {
                        (0..hd)
                            .map(|c| q[i * d + c0 + c] as f64 * k[j * d + c0 + c] as f64)
                            .sum::<f64>()
                            * s.0
                            * s.1
                            / (hd as f64).sqrt()
                    })
                    .collect();
                let m = sc.iter().cloned().fold(f64::MIN, f64::max);
                let e: Vec<f64> = sc.iter().map(|x| (x - m).exp()).collect();
                let z: f64 = e.iter().sum();
                for c in 0..hd {
                    let y: f64 = (0..n_k)
                        .map(|j| e[j] / z * v[j * d + c0 + c] as f64 * s.2)
                        .sum();
                    out[i * d + c0 + c] = y / s.3;
                }
            }
        }
        out
    }

    /// Worst |fixed − f64| in output LSB over random cases of one shape.
    fn worst_case(
        n_q: usize,
        n_k: usize,
        d: usize,
        heads: usize,
        seed: u64,
        self_attn: bool,
    ) -> f64 {
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut worst = 0.0f64;
        for _ in 0..200 {
            // Amplitudes from near-uniform attention to nearly one-hot.
            let amp = 10f64.powf(rng.gen_range(2.0..4.5)).min(32767.0) as i16;
            let mut tok =
                |n: usize| -> Vec<i16> { (0..n * d).map(|_| rng.gen_range(-amp..=amp)).collect() };
            let q = tok(n_q);
            let k = if self_attn { q.clone() } else { tok(n_k) };
            let v = tok(n_k);
            let s = (4.0 / 32767.0, 4.0 / 32767.0, 4.0 / 32767.0, 4.0 / 32767.0);
            let (score_rq, out_rq) = MhaParams::requants(s.0, s.1, s.2, s.3, d / heads).unwrap();
            let p = MhaParams {
                n_q,
                n_k,
                d,
                heads,
                score_rq,
                out_rq,
            };
            let mut scratch = std::vec![0i64; n_k];
            let mut out = std::vec![0i16; n_q * d];
            mha_s16(&q, &k, &v, &p, &mut scratch, &mut out).unwrap();
            let want = reference(&q, &k, &v, n_q, n_k, d, heads, s);
            for (&o, &w) in out.iter().zip(&want) {
                worst = worst.max((o as f64 - w.clamp(-32768.0, 32767.0)).abs());
            }
        }
        worst
    }

    #[test]
    fn mha_self_attention_16_tokens_d32_2_heads_is_within_half_an_lsb_of_f64() {
        let worst = worst_case(16, 16, 32, 2, 41, true);
        std::eprintln!("mha self worst {worst} LSB");
        assert!(worst <= 0.5 + 1.0 / 64.0, "worst {worst} LSB");
    }

    #[test]
    fn mha_cross_attention_4_by_16_is_within_half_an_lsb_of_f64() {
        let worst = worst_case(4, 16, 32, 2, 42, false);
        std::eprintln!("mha cross worst {worst} LSB");
        assert!(worst <= 0.5 + 1.0 / 64.0, "worst {worst} LSB");
    }

    #[test]
    fn mha_with_one_key_returns_its_value_in_every_head() {
        let d = 8;
        let q: Vec<i16> = (0..2 * d as i16).map(|i| i * 1000 - 7000).collect();
        let k: Vec<i16> = (0..d as i16).map(|i| 3000 - i * 500).collect();
        let v: Vec<i16> = (0..d as i16).map(|i| i * 4000 - 16000).collect();
        let (score_rq, out_rq) = MhaParams::requants(1e-4, 1e-4, 1e-3, 1e-3, 4).unwrap();
        let p = MhaParams {
            n_q: 2,
            n_k: 1,
            d,
            heads: 2,
            score_rq,
            out_rq,
        };
        let mut scratch = [0i64; 1];
        let mut out = std::vec![0i16; 2 * d];
        mha_s16(&q, &k, &v, &p, &mut scratch, &mut out).unwrap();
        assert_eq!(&out[..d], &v[..]);
        assert_eq!(&out[d..], &v[..]);
    }

    #[test]
    fn mha_heads_attend_independently() {
        // Head 0's query matches key 0, head 1's matches key 1: each head
        // copies a different value row into its own column block.
        let (d, heads) = (4, 2);
        let q = [20000i16, 20000, 20000, 20000];
        let k = [
            20000i16, 20000, -20000, -20000, -20000, -20000, 20000, 20000,
        ];
        let v = [100i16, 200, 300, 400, -100, -200, -300, -400];
        let (score_rq, out_rq) = MhaParams::requants(1e-3, 1e-3, 1.0, 1.0, 2).unwrap();
        let p = MhaParams {
            n_q: 1,
            n_k: 2,
            d,
            heads,
            score_rq,
            out_rq,
        };
        let mut scratch = [0i64; 2];
        let mut out = [0i16; 4];
        mha_s16(&q, &k, &v, &p, &mut scratch, &mut out).unwrap();
        assert_eq!(out, [100, 200, -300, -400]);
    }
}
