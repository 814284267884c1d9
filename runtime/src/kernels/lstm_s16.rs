//! `lstm_s16_step`: one LSTM cell step in fixed point, int16 gates and cell
//! state, in the manner of TFLM's / CMSIS-NN's integer LSTM
//! (`arm_nn_lstm_step_s16`-style: separate input and recurrent requantization
//! to the gate format, LUT sigmoid/tanh, power-of-two cell scale).
//!
//! # Formats
//! | quantity | type | real value |
//! |---|---|---|
//! | input `x` | `i16` | `s_x·q` (symmetric; Q15 for coordinates, joints, hidden states) |
//! | hidden `h` | `i16` Q0.15 | `q/2^15` |
//! | cell `c` | `i16` | `q/2^k`, `k = cell_frac_bits ∈ [8, 15]` (k = 11: range ±16) |
//! | gate pre-activations | `i16` Q3.12 | `q/2^12` (saturate at ±8, where σ/tanh are flat to 3·10^−4) |
//! | gates `i, f, g, o` | `i16` Q0.15 | [`sigmoid_s16`] / [`tanh_s16`] |
//!
//! Weights: `W_ih` `[4h, in]`, `W_hh` `[4h, h]`, int8 symmetric per row, gate
//! order **i, f, g, o** (PyTorch), one bias `b = b_ih + b_hh` as i32 at the
//! input-product scale `s_x·s_w_ih[r]`. Per row `r`:
//! `z[r] = sat16(rq_ih[r](b[r] + W_ih[r]·x)) + sat16(rq_hh[r](W_hh[r]·h))`,
//! saturated to int16, with `rq_ih[r] ≈ s_x·s_w_ih[r]·2^12` and
//! `rq_hh[r] ≈ 2^−15·s_w_hh[r]·2^12`.
//!
//! Then `c' = f·c + i·g` (one rounding, from Q(30+k) to Qk),
//! `h' = o·tanh(c')` (the cell is moved to Q3.12 first; one rounding to Q15).
//!
//! # Error bound
//! Per step: gate pre-activations within 2^−12 (two half-LSB roundings) of the
//! exact products of the quantized data, so gates within ~2^−12·max σ' +
//! LUT error (2^−14 / 2^−13); cell rounding 2^−(k+1); hidden rounding 2^−16.
//! Through the recurrence the forget gate (`f < 1`) damps old errors, so the
//! state error stays bounded rather than growing. Measured over 120 steps
//! against an f64 LSTM with the same dequantized weights on random inputs
//! (tests below, cell format Q4.11, forget bias 1):
//! - PyTorch-init weights `U(±1/√h)`, hidden 32 (inputs 72, 96) and 64 (96):
//!   measured max |Δh| = 5.8·10^−4, max |Δc| = 1.03·10^−3; asserted
//!   **|Δh| ≤ 2^−10, |Δc| ≤ 2^−9**.
//! - weights ×4 (saturating gates): measured 1.2·10^−3 / 2.1·10^−3; asserted
//!   **|Δh| ≤ 2^−9, |Δc| ≤ 2^−8**.
//!
//! The tests also assert the error does not drift: max |Δh| over steps
//! 60..120 is at most twice that over steps 0..60 (measured ratio 0.8–1.6).
//! The cell rounding (2^−12 at Q4.11) dominates; a blob whose calibrated cell
//! range allows `k = 12` halves it.
//!
//! Precondition (the quantizer picks `k` from calibration): `|c|` stays below
//! `2^(15−k)`; beyond it the cell saturates (TFLM's cell clip).

use super::dense_s16::{dot_s8_s16, DENSE_S16_MAX_IN};
use super::sigmoid_tanh_s16::{sigmoid_s16, tanh_s16};
use super::ShapeError;
use crate::config::cap;
#[cfg(test)]
use crate::fixed::Requant;
use crate::fixed::{requant_to_i16, round_shift_i64, sat_i16, RequantRows};

/// Quantized weights of one LSTM cell, read in place from the blob.
#[derive(Clone, Copy, Debug)]
pub struct LstmS16Weights<'a> {
    /// Input length.
    pub input_len: usize,
    /// Hidden size `h` (≤ `cap::MAX_HIDDEN`).
    pub hidden: usize,
    /// `[4h, input_len]`, rows i, f, g, o.
    pub w_ih: &'a [i8],
    /// `[4h, h]`, rows i, f, g, o.
    pub w_hh: &'a [i8],
    /// `[4h]` one bias, at scale `s_x·s_w_ih[r]`.
    pub bias: &'a [i32],
    /// `[4h]` input product → Q3.12.
    pub rq_ih: RequantRows<'a>,
    /// `[4h]` recurrent product → Q3.12.
    pub rq_hh: RequantRows<'a>,
    /// Fractional bits `k` of the cell state (`c = q/2^k`), in `[8, 15]`.
    pub cell_frac_bits: u32,
}

impl LstmS16Weights<'_> {
    /// Multiply-accumulates of one step (both matrix products).
    pub const fn macs(&self) -> usize {
        4 * self.hidden * (self.input_len + self.hidden)
    }

    /// Whether the slices fit the declared shape (checked once by the caller;
    /// the step only debug-asserts).
    pub const fn shapes_ok(&self, x: usize, h: usize, c: usize) -> bool {
        let g = 4 * self.hidden;
        self.hidden > 0
            && self.hidden <= cap::MAX_HIDDEN
            && self.input_len > 0
            && self.input_len <= DENSE_S16_MAX_IN
            && self.cell_frac_bits >= 8
            && self.cell_frac_bits <= 15
            && self.w_ih.len() == g * self.input_len
            && self.w_hh.len() == g * self.hidden
            && self.bias.len() == g
            && self.rq_ih.len() == g
            && self.rq_hh.len() == g
            && x == self.input_len
            && h == self.hidden
            && c == self.hidden
    }
}

/// Q15 × Q15 → Q15 with the runtime's rounding (round half up), saturated.
/// Used for `o·tanh(c)`; it is a fixed power-of-two shift, not a scale, so it
/// is not a [`Requant`](crate::fixed::Requant).
#[inline(always)]
pub fn mul_q15(a: i16, b: i16) -> i16 {
    sat_i16(round_shift_i64(a as i64 * b as i64, 15) as i32)
}

/// Cell state `q/2^k` → Q3.12 (saturating: |c| ≥ 8 maps to tanh ≈ ±1).
#[inline(always)]
fn cell_to_q3_12(c: i16, k: u32) -> i16 {
    if k <= 12 {
        sat_i16((c as i32) << (12 - k))
    } else {
        round_shift_i64(c as i64, k - 12) as i16
    }
}

/// Gate pre-activation of row `r` in Q3.12. The rows are taken with `get`
/// (no panic path; [`LstmS16Weights::shapes_ok`], checked once, makes every
/// row present).
#[inline(always)]
fn gate(w: &LstmS16Weights, r: usize, x: &[i16], h: &[i16]) -> i16 {
    let n = w.input_len;
    let hd = w.hidden;
    let row_ih = w.w_ih.get(r * n..).and_then(|s| s.get(..n)).unwrap_or(&[]);
    let row_hh = w
        .w_hh
        .get(r * hd..)
        .and_then(|s| s.get(..hd))
        .unwrap_or(&[]);
    let bias = w.bias.get(r).copied().unwrap_or(0);
    let zi = dot_s8_s16(row_ih, x).saturating_add(bias);
    let zh = dot_s8_s16(row_hh, h);
    sat_i16(requant_to_i16(zi, w.rq_ih.at(r)) as i32 + requant_to_i16(zh, w.rq_hh.at(r)) as i32)
}

/// One step: updates `h` (Q0.15) and `c` (`q/2^k`) in place from input `x`.
/// Error bound in the module docs. Shapes per [`LstmS16Weights::shapes_ok`],
/// else [`ShapeError`] (the state untouched).
pub fn lstm_s16_step(
    w: &LstmS16Weights,
    x: &[i16],
    h: &mut [i16],
    c: &mut [i16],
) -> Result<(), ShapeError> {
    // The same code built for AVX2 on the host where it runs (same bits).
    if let Some(r) = super::on_avx2(|| lstm_s16_step_body(w, x, h, c)) {
        return r;
    }
    lstm_s16_step_body(w, x, h, c)
}

#[inline(always)]
fn lstm_s16_step_body(
    w: &LstmS16Weights,
    x: &[i16],
    h: &mut [i16],
    c: &mut [i16],
) -> Result<(), ShapeError> {
    if !w.shapes_ok(x.len(), h.len(), c.len()) {
        return Err(ShapeError("lstm_s16_step"));
    }
    let hd = w.hidden;
    let k = w.cell_frac_bits;
    // Every gate reads the previous hidden state, so keep a copy (the gate's
    // dot product reads its first `hd` values).
    let mut h_prev = [0i16; cap::MAX_HIDDEN];
    for (p, &v) in h_prev.iter_mut().zip(&*h) {
        *p = v;
    }
    let h_prev = &h_prev[..];
    for (j, (hj, cj)) in h.iter_mut().zip(c.iter_mut()).enumerate().take(hd) {
        let i_g = sigmoid_s16(gate(w, j, x, h_prev)) as i64;
        let f_g = sigmoid_s16(gate(w, hd + j, x, h_prev)) as i64;
        let g_g = tanh_s16(gate(w, 2 * hd + j, x, h_prev)) as i64;
        let o_g = sigmoid_s16(gate(w, 3 * hd + j, x, h_prev));
        // f·c is Q(15+k), i·g is Q30: sum in Q(30+k), one rounding to Qk.
        let sum = ((f_g * *cj as i64) << 15) + ((i_g * g_g) << k);
        let c_new = sat_i16(round_shift_i64(sum, 30) as i32);
        *cj = c_new;
        *hj = mul_q15(o_g, tanh_s16(cell_to_q3_12(c_new, k)));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    struct QuantCell {
        w_ih: Vec<i8>,
        w_hh: Vec<i8>,
        bias: Vec<i32>,
        rq_ih: Vec<Requant>,
        rq_hh: Vec<Requant>,
        // Dequantized copies for the f64 reference.
        wih_r: Vec<f64>,
        whh_r: Vec<f64>,
        b_r: Vec<f64>,
    }

    fn quant_rows(w: &[f64], cols: usize) -> (Vec<i8>, Vec<f64>, Vec<f64>) {
        let mut q = Vec::new();
        let mut deq = Vec::new();
        let mut scales = Vec::new();
        for row in w.chunks(cols) {
            let s = row.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-12) / 127.0;
            scales.push(s);
            for &v in row {
                let qv = (v / s).round() as i8;
                q.push(qv);
                deq.push(qv as f64 * s);
            }
        }
        (q, deq, scales)
    }

    fn make_cell(rng: &mut SmallRng, n: usize, h: usize, gain: f64) -> QuantCell {
        let a = gain / (h as f64).sqrt();
        let wih: Vec<f64> = (0..4 * h * n).map(|_| rng.gen_range(-a..a)).collect();
        let whh: Vec<f64> = (0..4 * h * h).map(|_| rng.gen_range(-a..a)).collect();
        // Forget-gate bias 1 (the common choice; model.md allows it).
        let b: Vec<f64> = (0..4 * h)
            .map(|r| rng.gen_range(-a..a) + if r / h == 1 { 1.0 } else { 0.0 })
            .collect();
        let s_x = 1.0 / 32768.0;
        let (w_ih, wih_r, s_ih) = quant_rows(&wih, n);
        let (w_hh, whh_r, s_hh) = quant_rows(&whh, h);
        let bias: Vec<i32> = (0..4 * h)
            .map(|r| (b[r] / (s_x * s_ih[r])).round() as i32)
            .collect();
        let b_r = (0..4 * h).map(|r| bias[r] as f64 * s_x * s_ih[r]).collect();
        let rq_ih = s_ih
            .iter()
            .map(|s| Requant::from_f64(s_x * s * 4096.0).unwrap())
            .collect();
        let rq_hh = s_hh
            .iter()
            .map(|s| Requant::from_f64(s * 4096.0 / 32768.0).unwrap())
            .collect();
        QuantCell {
            w_ih,
            w_hh,
            bias,
            rq_ih,
            rq_hh,
            wih_r,
            whh_r,
            b_r,
        }
    }

    fn sig(x: f64) -> f64 {
        1.0 / (1.0 + (-x).exp())
    }

    /// Runs 120 steps; returns (max |Δh|, max |Δc|, max |c_ref|), and asserts
    /// the error of the second half is not more than twice the first (no drift).
    fn run_120_steps(seed: u64, n: usize, h: usize, gain: f64) -> (f64, f64, f64) {
        let mut rng = SmallRng::seed_from_u64(seed);
        let cell = make_cell(&mut rng, n, h, gain);
        let k = 11;
        let w = LstmS16Weights {
            input_len: n,
            hidden: h,
            w_ih: &cell.w_ih,
            w_hh: &cell.w_hh,
            bias: &cell.bias,
            rq_ih: cell.rq_ih[..].into(),
            rq_hh: cell.rq_hh[..].into(),
            cell_frac_bits: k,
        };
        let (mut hq, mut cq) = (std::vec![0i16; h], std::vec![0i16; h]);
        let (mut hr, mut cr) = (std::vec![0f64; h], std::vec![0f64; h]);
        let (mut eh, mut ec, mut cmax) = (0.0f64, 0.0f64, 0.0f64);
        // Max |Δh| over steps 0..60 and 60..120: a growing error would show here.
        let mut eh_half = [0.0f64; 2];
        for step in 0..120 {
            // Inputs as in the H-LSTM: coordinates/joints in [0, 1), hidden states in (−1, 1).
            let xq: Vec<i16> = (0..n)
                .map(|i| {
                    if i < 8 {
                        rng.gen_range(0..32767)
                    } else {
                        rng.gen_range(-32767..32767)
                    }
                })
                .collect();
            let xr: Vec<f64> = xq.iter().map(|&q| q as f64 / 32768.0).collect();
            lstm_s16_step(&w, &xq, &mut hq, &mut cq).unwrap();
            let mut z = std::vec![0f64; 4 * h];
            for (r, zr) in z.iter_mut().enumerate() {
                *zr = cell.b_r[r]
                    + (0..n).map(|i| cell.wih_r[r * n + i] * xr[i]).sum::<f64>()
                    + (0..h).map(|i| cell.whh_r[r * h + i] * hr[i]).sum::<f64>();
            }
            for j in 0..h {
                let (ig, fg, gg, og) = (
                    sig(z[j]),
                    sig(z[h + j]),
                    z[2 * h + j].tanh(),
                    sig(z[3 * h + j]),
                );
                cr[j] = fg * cr[j] + ig * gg;
                hr[j] = og * cr[j].tanh();
                cmax = cmax.max(cr[j].abs());
                let d = (hq[j] as f64 / 32768.0 - hr[j]).abs();
                eh = eh.max(d);
                eh_half[step / 60] = eh_half[step / 60].max(d);
                ec = ec.max((cq[j] as f64 / (1 << k) as f64 - cr[j]).abs());
            }
        }
        std::eprintln!(
            "lstm n={n} h={h} gain={gain}: max|dh|={eh:e} max|dc|={ec:e} max|c|={cmax:.2}"
        );
        std::eprintln!(
            "  max|dh| steps 0..60: {:e}, 60..120: {:e}",
            eh_half[0],
            eh_half[1]
        );
        assert!(
            eh_half[1] <= 2.0 * eh_half[0],
            "state error grows over the recurrence"
        );
        (eh, ec, cmax)
    }

    #[test]
    fn lstm_120_steps_pytorch_init_h_err_below_2_pow_minus_10_c_err_below_2_pow_minus_9() {
        // Modality cell (8 + 64 inputs, hidden 32) and shared cell (96 inputs, hidden 64).
        for (seed, n, h) in [(1u64, 72usize, 32usize), (2, 96, 32), (3, 96, 64)] {
            let (eh, ec, cmax) = run_120_steps(seed, n, h, 1.0);
            assert!(cmax < 15.0, "reference cell left the Q4.11 range");
            assert!(eh <= 2f64.powi(-10), "max |dh| = {eh:e}");
            assert!(ec <= 2f64.powi(-9), "max |dc| = {ec:e}");
        }
    }

    #[test]
    fn lstm_120_steps_large_weights_h_err_below_2_pow_minus_9_c_err_below_2_pow_minus_8() {
        for (seed, n, h) in [(4u64, 72usize, 32usize), (5, 96, 64)] {
            let (eh, ec, cmax) = run_120_steps(seed, n, h, 4.0);
            assert!(cmax < 15.0, "reference cell left the Q4.11 range");
            assert!(eh <= 2f64.powi(-9), "max |dh| = {eh:e}");
            assert!(ec <= 2f64.powi(-8), "max |dc| = {ec:e}");
        }
    }

    #[test]
    fn zero_weights_and_bias_keep_state_at_zero_and_halve_the_cell() {
        // With all-zero weights every gate pre-activation is 0: i = f = o = 1/2, g = 0,
        // so c' = c/2 and h' = tanh(c')/2 — pins the gate order and the cell update.
        let (w_ih, w_hh, b) = ([0i8; 4 * 2 * 3], [0i8; 4 * 2 * 2], [0i32; 8]);
        let rq = [Requant::from_f64(0.01).unwrap(); 8];
        let w = LstmS16Weights {
            input_len: 3,
            hidden: 2,
            w_ih: &w_ih,
            w_hh: &w_hh,
            bias: &b,
            rq_ih: rq[..].into(),
            rq_hh: rq[..].into(),
            cell_frac_bits: 11,
        };
        let (mut h, mut c) = ([0i16; 2], [2048i16, -4096]); // c = 1.0, −2.0
        lstm_s16_step(&w, &[100, -200, 300], &mut h, &mut c).unwrap();
        assert_eq!(c, [1024, -2048]);
        let want0 = 0.5 * 0.5f64.tanh();
        assert!((h[0] as f64 / 32768.0 - want0).abs() < 2e-4);
        assert!((h[1] as f64 / 32768.0 + 0.5 * 1f64.tanh()).abs() < 2e-4);
    }

    #[test]
    fn shapes_ok_refuses_hidden_above_capacity_and_bad_cell_bits() {
        let big = cap::MAX_HIDDEN + 1;
        let (a, b, r) = (
            std::vec![0i8; 4 * big * big],
            std::vec![0i32; 4 * big],
            std::vec![Requant::default(); 4 * big],
        );
        let w = LstmS16Weights {
            input_len: big,
            hidden: big,
            w_ih: &a,
            w_hh: &a,
            bias: &b,
            rq_ih: r[..].into(),
            rq_hh: r[..].into(),
            cell_frac_bits: 11,
        };
        assert!(!w.shapes_ok(big, big, big));
        let small = LstmS16Weights {
            input_len: 2,
            hidden: 1,
            w_ih: &a[..8],
            w_hh: &a[..4],
            bias: &b[..4],
            rq_ih: r[..4].into(),
            rq_hh: r[..4].into(),
            cell_frac_bits: 11,
        };
        assert!(small.shapes_ok(2, 1, 1));
        assert!(!LstmS16Weights {
            cell_frac_bits: 16,
            ..small
        }
        .shapes_ok(2, 1, 1));
    }
}
