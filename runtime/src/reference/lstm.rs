//! f32 LSTM cell of the reference path (PyTorch semantics, gate order
//! i, f, g, o, one bias `b_ih + b_hh`):
//! `z = W_ih·x + W_hh·h + b`, `c' = σ(z_f)·c + σ(z_i)·tanh(z_g)`,
//! `h' = σ(z_o)·tanh(c')`. Matrix products by [`dense_f32`] (nalgebra views),
//! activations from [`activations`](super::activations) (libm).
//! Accuracy: f32 rounding only, ≲ 10^−6 per step on the state for our sizes.

use super::activations::{sigmoid_f32, tanh_f32};
use super::dense::dense_f32;
use crate::config::cap;

/// f32 weights of one LSTM cell (row-major, PyTorch layouts).
#[derive(Clone, Copy, Debug)]
pub struct LstmF32Weights<'a> {
    /// `[4h, in]`.
    pub w_ih: &'a [f32],
    /// `[4h, h]`.
    pub w_hh: &'a [f32],
    /// `[4h]`, `b_ih + b_hh`.
    pub bias: &'a [f32],
}

/// One step, updating `h` and `c` in place (`h.len() = c.len() ≤
/// cap::MAX_HIDDEN`, weight lengths debug-asserted).
pub fn lstm_f32_step(w: &LstmF32Weights, x: &[f32], h: &mut [f32], c: &mut [f32]) {
    let hd = h.len();
    debug_assert!(hd <= cap::MAX_HIDDEN && c.len() == hd && w.bias.len() == 4 * hd);
    let mut z = [0f32; 4 * cap::MAX_HIDDEN];
    let mut zh = [0f32; 4 * cap::MAX_HIDDEN];
    let (z, zh) = (&mut z[..4 * hd], &mut zh[..4 * hd]);
    dense_f32(w.w_ih, x, w.bias, None, z);
    let zero = [0f32; 4 * cap::MAX_HIDDEN];
    dense_f32(w.w_hh, h, &zero[..4 * hd], None, zh);
    for j in 0..hd {
        let gate = |g: usize| z[g * hd + j] + zh[g * hd + j];
        let (i, f, g, o) = (
            sigmoid_f32(gate(0)),
            sigmoid_f32(gate(1)),
            tanh_f32(gate(2)),
            sigmoid_f32(gate(3)),
        );
        c[j] = f * c[j] + i * g;
        h[j] = o * tanh_f32(c[j]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Requant;
    use crate::kernels::lstm_s16::{lstm_s16_step, LstmS16Weights};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    #[test]
    fn lstm_f32_zero_weights_halve_the_cell() {
        let (wi, wh, b) = ([0f32; 8 * 3], [0f32; 8 * 2], [0f32; 8]);
        let w = LstmF32Weights {
            w_ih: &wi,
            w_hh: &wh,
            bias: &b,
        };
        let (mut h, mut c) = ([0f32; 2], [1.0f32, -2.0]);
        lstm_f32_step(&w, &[1.0, 2.0, 3.0], &mut h, &mut c);
        assert_eq!(c, [0.5, -1.0]);
        assert!((h[0] - 0.5 * 0.5f32.tanh()).abs() < 1e-6);
    }

    /// The fixed-point LSTM and this f32 path, same dequantized weights, 120
    /// steps of the LSTM_J shape (8 + 64 inputs, hidden 32): the state stays
    /// within the bound the kernel documents for PyTorch-init weights.
    #[test]
    fn lstm_s16_tracks_f32_reference_over_120_steps_within_2_pow_minus_10() {
        let mut rng = SmallRng::seed_from_u64(81);
        let (n, hd) = (72usize, 32usize);
        let a = 1.0 / (hd as f64).sqrt();
        let mut quant = |len: usize, cols: usize| {
            let real: Vec<f64> = (0..len).map(|_| rng.gen_range(-a..a)).collect();
            let mut q = Vec::new();
            let mut s = Vec::new();
            for row in real.chunks(cols) {
                let sc = row.iter().fold(0.0f64, |m, v| m.max(v.abs())) / 127.0;
                s.push(sc);
                q.extend(row.iter().map(|v| (v / sc).round() as i8));
            }
            (q, s)
        };
        let (qih, sih) = quant(4 * hd * n, n);
        let (qhh, shh) = quant(4 * hd * hd, hd);
        let s_x = 1.0 / 32768.0;
        let qb: Vec<i32> = (0..4 * hd)
            .map(|r| ((if r / hd == 1 { 1.0 } else { 0.0 }) / (s_x * sih[r])).round() as i32)
            .collect();
        let rq_ih: Vec<Requant> = sih
            .iter()
            .map(|s| Requant::from_f64(s_x * s * 4096.0).unwrap())
            .collect();
        let rq_hh: Vec<Requant> = shh
            .iter()
            .map(|s| Requant::from_f64(s / 8.0).unwrap())
            .collect();
        let wq = LstmS16Weights {
            input_len: n,
            hidden: hd,
            w_ih: &qih,
            w_hh: &qhh,
            bias: &qb,
            rq_ih: rq_ih[..].into(),
            rq_hh: rq_hh[..].into(),
            cell_frac_bits: 11,
        };
        let wih: Vec<f32> = (0..qih.len())
            .map(|k| (qih[k] as f64 * sih[k / n]) as f32)
            .collect();
        let whh: Vec<f32> = (0..qhh.len())
            .map(|k| (qhh[k] as f64 * shh[k / hd]) as f32)
            .collect();
        let b: Vec<f32> = (0..4 * hd)
            .map(|r| (qb[r] as f64 * s_x * sih[r]) as f32)
            .collect();
        let wf = LstmF32Weights {
            w_ih: &wih,
            w_hh: &whh,
            bias: &b,
        };
        let (mut hq, mut cq) = ([0i16; 32], [0i16; 32]);
        let (mut hf, mut cf) = ([0f32; 32], [0f32; 32]);
        let mut worst = 0.0f32;
        for _ in 0..120 {
            let xq: Vec<i16> = (0..n).map(|_| rng.gen_range(-32767..32767)).collect();
            let xf: Vec<f32> = xq.iter().map(|&q| q as f32 / 32768.0).collect();
            lstm_s16_step(&wq, &xq, &mut hq, &mut cq).unwrap();
            lstm_f32_step(&wf, &xf, &mut hf, &mut cf);
            for j in 0..hd {
                worst = worst.max((hq[j] as f32 / 32768.0 - hf[j]).abs());
            }
        }
        assert!(worst <= 2f32.powi(-10), "max |dh| = {worst:e}");
    }
}
