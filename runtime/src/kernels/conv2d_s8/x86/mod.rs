//! The x86-64 host paths of [`conv2d_3x3_s8`](super::conv2d_3x3_s8),
//! activations and weights widened to int16 for `PMADDWD`. Two paths:
//!
//! - **broadcast** (`conv_bcast`, AVX2, what runs on the model's layers): 4
//!   or a multiple of 8 output channels, every multiplier in the AVX2
//!   epilogue's form ([`Finish8`]). Input rows are widened into a ring of
//!   three as the output rows need them; weights packed once per call;
//!   [`broadcast`] then sums a block of pixels × output channels in
//!   registers by broadcasting four inputs at a time against packed weight
//!   vectors, and runs the epilogue there.
//! - **dot** (`conv_dot`, SSE2, or AVX2 where it runs): every other shape
//!   within the buffers. The whole padded input is widened once, weight rows
//!   are padded to 16 values, and [`dot::window_2x4`] sums two pixels ×
//!   four channels as dot products.
//!
//! Compiled for x86-64 only: the buffers (the dot path's ~100 KB, the broadcast
//! path's ~25 KB) live on the stack, which a microcontroller does not have to
//! spare (Armv7E-M takes the DSP path; other targets the portable kernel).
//!
//! # Bit-exactness
//! The input is widened to `q_x − z_x` with real zeros around it (padding 1)
//! and channels padded to a multiple of 4 with zeros; the padded weights are
//! zeros too. Every extra term is an exact `0·x`, the integer sums are those
//! of the portable kernel (no overflow either way: module docs of
//! `conv2d_s8`), and the epilogue is `finish` or its exact AVX2 rewrite, so
//! the outputs are bit-identical (tested below against the portable kernel,
//! and on the whole step: `tests/step_default_model.rs`).

use super::{check, finish, Conv2dS8Params, ConvOut};
use crate::config::cap;
use crate::fixed::fast::x86::Finish8;
use crate::fixed::{PreparedRequant, Requant, RequantRows};
use dot::window_2x4;

// The two paths' inner loops: SSE2/AVX2 intrinsics (unsafe, each block with
// its safety argument; see lib.rs).
#[allow(unsafe_code)]
mod broadcast;
#[allow(unsafe_code)]
mod dot;

/// Widest padded channel count the buffers hold.
const MAX_CP: usize = cap::MAX_CH;
/// Values of the padded input at most: `(h + 2)·(w + 2)·cp`, for the model's
/// 32×32×32 layers and trunk 1's 64×64×4 alike.
const MAX_IN: usize = (cap::FEAT + 2) * (cap::FEAT + 2) * MAX_CP;
/// Values of one padded weight row `(o, ky)` at most.
const MAX_K: usize = round16(3 * MAX_CP);
/// Output channels at most.
const MAX_OC: usize = cap::MAX_CH;
/// Output channels per block of [`window_2x4`].
const OB: usize = 4;

/// Window rows are padded to whole 16-lane (AVX2) vectors.
const fn round16(n: usize) -> usize {
    (n + 15) & !15
}

/// Run the layer; `false` (nothing written) if the shape exceeds the buffers
/// or the slices do not fit it, so the caller runs the portable kernel.
pub(crate) fn conv<T: ConvOut>(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [T],
) -> bool {
    conv_bcast(p, input, weights, bias, requant, output)
        || conv_dot(p, input, weights, bias, requant, output)
}

/// Values of one padded, widened input row at most (`(w + 2)·cp`: the
/// model's 32-wide rows of 32 channels; trunk 1's 64 × 4 is less).
const MAX_ROW: usize = (cap::FEAT + 2) * MAX_CP;

/// The broadcast path ([`broadcast`], AVX2): `4` or a multiple of 8 output
/// channels, every multiplier in [`Finish8`]'s form. Input rows are widened
/// into a ring of three as the output rows need them (6.5 KB, not the whole
/// padded map), weights packed once per call (≤ 18 KB). `false` (nothing
/// written) where it does not apply.
#[inline(never)]
fn conv_bcast<T: ConvOut>(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [T],
) -> bool {
    let (h, w, c, s) = (p.in_h, p.in_w, p.in_c, p.stride);
    let cp = (c + 3) & !3;
    let (ow, oc) = (p.out_w(), p.out_c);
    let Some(wlen) = broadcast::packed_len(cp, oc) else {
        return false;
    };
    if cp > MAX_CP
        || (w + 2) * cp > MAX_ROW
        || oc > MAX_OC
        || !(-128..=127).contains(&p.input_zp)
        || check(p, input, weights, bias, requant, output.len()).is_err()
    {
        return false;
    }
    // The epilogues first: without AVX2 or with a multiplier outside the
    // form there are none, and the dot path runs instead.
    let mut fins: heapless::Vec<Finish8<T>, { MAX_OC / 8 }> = heapless::Vec::new();
    for g in 0..oc.div_ceil(8) {
        // For 4 channels the one epilogue is of two pixels: 0–3, 0–3.
        let ch = |j: usize| if oc == 4 { j % 4 } else { 8 * g + j };
        let f = Finish8::new(
            core::array::from_fn(|j| bias.get(ch(j)).copied().unwrap_or(0)),
            core::array::from_fn(|j| requant.at(ch(j))),
            p.leaky,
            p.output_zp,
        );
        match f {
            Some(f) if fins.push(f).is_ok() => {}
            _ => return false,
        }
    }
    let mut ws = [0i16; MAX_OC * 9 * MAX_CP];
    let Some(ws) = ws.get_mut(..wlen) else {
        return false;
    };
    if !broadcast::pack_weights(weights, c, cp, oc, ws) {
        return false;
    }
    let g = broadcast::RowGeom {
        cp,
        stride: s,
        ow,
        oc,
    };
    let row_len = (w + 2) * cp;
    let zp = p.input_zp as i16;
    // Padded row r (0 and h + 1 are the zero padding) lives in ring[r % 3].
    let mut ring = [[0i16; MAX_ROW]; 3];
    let mut next = 0;
    for (oy, out_row) in output.chunks_exact_mut(ow * oc).enumerate() {
        while next <= oy * s + 2 {
            let Some(dst) = ring.get_mut(next % 3).and_then(|r| r.get_mut(..row_len)) else {
                return false;
            };
            let src = next
                .checked_sub(1)
                .and_then(|y| input.get(y * w * c..(y + 1) * w * c))
                .filter(|_| next <= h);
            // Built for AVX2 too where it runs (the same values).
            if crate::kernels::on_avx2(|| widen_row(dst, src, c, cp, zp)).is_none() {
                widen_row(dst, src, c, cp, zp);
            }
            next += 1;
        }
        let r = |ky: usize| ring.get((oy * s + ky) % 3).map_or(&[][..], |r| &r[..]);
        if !broadcast::conv_row([r(0), r(1), r(2)], g, ws, &fins, out_row) {
            return false;
        }
    }
    true
}

/// Padded row `dst` (`(w + 2)·cp` values) from input row `src` (`w·c`), or
/// zeros for a padding row (`None`): `q_x − z_x` at pixels 1..=w, channels
/// below `c`; the padding pixels and channels are never written, so they stay
/// the zeros the ring starts with.
#[inline(always)]
fn widen_row(dst: &mut [i16], src: Option<&[i8]>, c: usize, cp: usize, zp: i16) {
    let Some(src) = src else {
        dst.fill(0);
        return;
    };
    let inner = dst.get_mut(cp..).unwrap_or_default();
    if c == cp {
        for (d, &v) in inner.iter_mut().zip(src) {
            *d = v as i16 - zp;
        }
    } else {
        for (d, x) in inner.chunks_exact_mut(cp).zip(src.chunks_exact(c)) {
            for (d, &v) in d.iter_mut().zip(x) {
                *d = v as i16 - zp;
            }
        }
    }
}

/// The dot-product path ([`window_2x4`]: SSE2, or AVX2 where it runs):
/// every shape within the buffers.
#[inline(never)]
fn conv_dot<T: ConvOut>(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [T],
) -> bool {
    let (h, w, c, s) = (p.in_h, p.in_w, p.in_c, p.stride);
    let cp = (c + 3) & !3;
    // Window rows are read `k` values from their start: slack after the last
    // pixel so the padded run never leaves the buffer.
    let k = round16(3 * cp);
    let (pw, ph) = (w + 2, h + 2);
    let padded_len = ph * pw * cp + (k - 3 * cp);
    let (ow, oc) = (p.out_w(), p.out_c);
    if cp > MAX_CP
        || padded_len > MAX_IN + MAX_K
        || oc > MAX_OC
        || !(-128..=127).contains(&p.input_zp)
        || check(p, input, weights, bias, requant, output.len()).is_err()
    {
        return false;
    }
    let mut xs = [0i16; MAX_IN + MAX_K];
    let xs = &mut xs[..padded_len];
    // Padded rows 1..=h are the input rows, widened as the broadcast path's.
    let rows = xs.chunks_exact_mut(pw * cp).skip(1);
    for (dst, src) in rows.zip(input.chunks_exact(w * c)) {
        widen_row(dst, Some(src), c, cp, p.input_zp as i16);
    }
    // Weights of the output channels rounded up to whole blocks (the extra
    // channels are zeros whose sums are dropped).
    let ocb = oc.div_ceil(OB) * OB;
    let mut ws = [0i16; MAX_OC * 3 * MAX_K];
    let ws = &mut ws[..ocb * 3 * k];
    for (dst, src) in ws.chunks_exact_mut(k).zip(weights.chunks_exact(3 * c)) {
        // Row (o, ky): three taps of c values, each at a cp stride.
        for (d, tap) in dst.chunks_exact_mut(cp).zip(src.chunks_exact(c)) {
            for (d, &v) in d.iter_mut().zip(tap) {
                *d = v as i16;
            }
        }
    }
    let leaky = p.leaky.map(Requant::prepare);
    let mut rq = [PreparedRequant::default(); MAX_OC];
    for (o, r) in rq.iter_mut().take(oc).enumerate() {
        *r = requant.at(o).prepare();
    }
    // The epilogue eight channels at a time where AVX2 runs and the channels'
    // multipliers allow it ([`Finish8`]), else `finish` per output.
    let mut fin8: [Option<Finish8<T>>; MAX_OC / 8] = [None; MAX_OC / 8];
    for (g, f) in fin8.iter_mut().enumerate().take(oc.div_ceil(8)) {
        // Lanes past the last channel repeat it; their results are dropped.
        let ch = |j: usize| (8 * g + j).min(oc - 1);
        *f = Finish8::new(
            core::array::from_fn(|j| bias[ch(j)]),
            core::array::from_fn(|j| requant.at(ch(j))),
            p.leaky,
            p.output_zp,
        );
    }
    let (xs, ws) = (&*xs, &*ws);
    let mut sums = [[0i32; MAX_OC]; 2];
    for (oy, out_row) in output.chunks_exact_mut(ow * oc).enumerate() {
        // Window row ky of output row oy is padded row oy·s + ky.
        let rows = [0, 1, 2].map(|ky| &xs[(oy * s + ky) * pw * cp..]);
        for (pair, out_px) in out_row.chunks_mut(2 * oc).enumerate() {
            // An odd last pixel is computed twice and written once.
            let ox = [2 * pair, (2 * pair + 1).min(ow - 1)];
            let win = ox.map(|x| rows.map(|r| &r[x * s * cp..][..k]));
            for (b, wb) in ws.chunks_exact(OB * 3 * k).enumerate() {
                let mut wj = wb.chunks_exact(3 * k);
                let w4 = [0; OB].map(|_| wj.next().unwrap_or(&[]));
                let s4 = window_2x4(win, w4);
                for (sums, s4) in sums.iter_mut().zip(s4) {
                    sums[b * OB..][..OB].copy_from_slice(&s4);
                }
            }
            for (px, sums) in out_px.chunks_exact_mut(oc).zip(&sums) {
                for (g, (out, sum8)) in px.chunks_mut(8).zip(sums.chunks_exact(8)).enumerate() {
                    match &fin8[g] {
                        Some(f) => {
                            let y = f.run(sum8.try_into().unwrap_or(&[0; 8]));
                            out.copy_from_slice(&y[..out.len()]);
                        }
                        None => {
                            for (j, (out, &sum)) in out.iter_mut().zip(sum8).enumerate() {
                                let o = 8 * g + j;
                                *out = finish(sum, bias[o], leaky, rq[o], p.output_zp);
                            }
                        }
                    }
                }
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::conv2d_s8::conv2d_3x3_s8_portable;
    use crate::kernels::conv2d_s8::tests::{extreme_biases, i16_case, wide_requants};
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// Random shapes (odd channel counts and widths, both strides, the model's
    /// four layers), extreme biases and multipliers, LeakyReLU on and off.
    #[test]
    fn wide_path_is_bit_identical_to_portable_kernel() {
        let mut rng = SmallRng::seed_from_u64(21);
        let model = [
            (64, 3, 16, 2),
            (32, 16, 32, 1),
            (32, 32, 16, 1),
            (32, 32, 32, 1),
        ];
        for case in 0..300 {
            let (side, in_c, out_c, stride) = match model.get(case) {
                Some(&m) => m,
                None => (
                    rng.gen_range(1..14),
                    rng.gen_range(1..=32),
                    rng.gen_range(1..=32),
                    1 + case % 2,
                ),
            };
            let p = Conv2dS8Params {
                in_h: side,
                in_w: if case < 4 { side } else { rng.gen_range(1..14) },
                in_c,
                out_c,
                stride,
                input_zp: rng.gen_range(-128..=127),
                output_zp: rng.gen_range(-128..=127),
                leaky: (case % 3 == 0).then(|| Requant::from_f64(0.3).unwrap()),
            };
            let x: Vec<i8> = (0..p.input_len()).map(|_| rng.gen()).collect();
            let w: Vec<i8> = (0..p.weight_len()).map(|_| rng.gen()).collect();
            let b = extreme_biases(&mut rng, p.out_c);
            let rq = wide_requants(&mut rng, p.out_c, 1.0);
            let mut want = std::vec![0i8; p.output_len()];
            let mut got = std::vec![0x55i8; p.output_len()];
            conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
            assert!(
                conv(&p, &x, &w, &b, rq[..].into(), &mut got),
                "case {case} {p:?}"
            );
            assert_eq!(got, want, "case {case} {p:?}");
            // The dot path on its own too (the dispatch takes the broadcast
            // path for 4 or 8k channels where AVX2 runs).
            let mut got = std::vec![0x55i8; p.output_len()];
            assert!(conv_dot(&p, &x, &w, &b, rq[..].into(), &mut got));
            assert_eq!(got, want, "dot path, case {case} {p:?}");
        }
    }

    /// The broadcast path against the portable kernel: 4 or 8k output
    /// channels (every block width: 4, 8, 16, 16 + 8, 32), odd widths and
    /// channel counts, both strides, zero points at both ends, weights at
    /// −128, inputs at both ends, extreme biases, multipliers from 1e−9 to
    /// just under 1/2 (the epilogue's form; ≥ 1/2 must be refused), LeakyReLU
    /// on and off.
    #[test]
    fn broadcast_path_is_bit_identical_to_portable_kernel() {
        let mut rng = SmallRng::seed_from_u64(22);
        let model = [
            (64, 64, 3, 16, 2),
            (32, 32, 16, 32, 1),
            (32, 32, 32, 32, 1),
            (32, 32, 32, 4, 1),
        ];
        let (mut took, mut refused) = (0, 0);
        for case in 0..400 {
            let (in_h, in_w, in_c, out_c, stride) = match model.get(case) {
                Some(&m) => m,
                None => (
                    rng.gen_range(1..14),
                    rng.gen_range(1..20),
                    rng.gen_range(1..=32),
                    [4, 8, 16, 24, 32][rng.gen_range(0..5)],
                    1 + case % 2,
                ),
            };
            let ext = case % 5 == 1;
            let p = Conv2dS8Params {
                in_h,
                in_w,
                in_c,
                out_c,
                stride,
                input_zp: match case % 4 {
                    0 => -128,
                    1 => 127,
                    _ => rng.gen_range(-128..=127),
                },
                output_zp: match case % 3 {
                    0 => -128,
                    1 => 127,
                    _ => rng.gen_range(-128..=127),
                },
                leaky: (case % 2 == 0).then(|| Requant::from_f64(0.1).unwrap()),
            };
            let x: Vec<i8> = (0..p.input_len())
                .map(|_| {
                    if ext {
                        [-128, 127][rng.gen_range(0..2)]
                    } else {
                        rng.gen()
                    }
                })
                .collect();
            let w: Vec<i8> = (0..p.weight_len())
                .map(|_| if ext { -128 } else { rng.gen() })
                .collect();
            let b = extreme_biases(&mut rng, p.out_c);
            let top = if case % 50 == 7 { 0.0 } else { -0.302 };
            let rq = wide_requants(&mut rng, p.out_c, top);
            let mut want = std::vec![0i8; p.output_len()];
            let mut got = std::vec![0x55i8; p.output_len()];
            conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
            if conv_bcast(&p, &x, &w, &b, rq[..].into(), &mut got) {
                took += 1;
                assert_eq!(got, want, "case {case} {p:?}");
            } else {
                refused += 1;
                assert!(got.iter().all(|&v| v == 0x55), "refused, nothing written");
            }
            let mut got = std::vec![0x55i8; p.output_len()];
            assert!(conv(&p, &x, &w, &b, rq[..].into(), &mut got));
            assert_eq!(got, want, "dispatch, case {case} {p:?}");
        }
        std::println!("broadcast path took {took}, refused {refused} of 400");
        if crate::kernels::simd::avx2_runs() {
            assert!(took > 350 && refused > 0, "took {took}, refused {refused}");
        }
    }

    /// Both x86 paths with int16 outputs (the BU logits) against the portable
    /// kernel: the BU head's group shape, random shapes, output zero points at
    /// both int16 ends, outputs saturating both ends.
    #[test]
    fn int16_outputs_are_bit_identical_to_portable_kernel() {
        let mut rng = SmallRng::seed_from_u64(23);
        let mut took = 0;
        for case in 0..160 {
            let (p, x, w, b, rq) = i16_case(&mut rng, case, &[4, 8, 16, 24, 32]);
            let mut want = std::vec![0i16; p.output_len()];
            conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
            let mut got = std::vec![0x5555i16; p.output_len()];
            if conv_bcast(&p, &x, &w, &b, rq[..].into(), &mut got) {
                took += 1;
                assert_eq!(got, want, "broadcast, case {case} {p:?}");
            }
            let mut got = std::vec![0x5555i16; p.output_len()];
            assert!(conv_dot(&p, &x, &w, &b, rq[..].into(), &mut got));
            assert_eq!(got, want, "dot, case {case} {p:?}");
        }
        if crate::kernels::simd::avx2_runs() {
            assert!(took > 150, "broadcast took {took} of 160");
        }
    }

    #[test]
    fn shapes_beyond_the_buffers_are_left_to_the_portable_kernel() {
        let p = Conv2dS8Params {
            in_h: 8,
            in_w: 8,
            in_c: cap::MAX_CH + 1,
            out_c: 2,
            stride: 1,
            input_zp: 0,
            output_zp: 0,
            leaky: None,
        };
        let x = std::vec![1i8; p.input_len()];
        let w = std::vec![1i8; p.weight_len()];
        let rq = [Requant::from_f64(0.01).unwrap(); 2];
        let mut out = std::vec![7i8; p.output_len()];
        assert!(!conv(&p, &x, &w, &[0, 0], rq[..].into(), &mut out));
        assert!(out.iter().all(|&v| v == 7), "nothing written");
    }
}
