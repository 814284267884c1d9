//! The conv's tests: the portable kernel against an i64 sum and i128
//! rational rounding (0 LSB), against an f64 conv of the unquantized data
//! (within the quantization bound), and the DSP path's packing and epilogue
//! (plain-Rust twins on the host) bit for bit against the portable kernel.

use super::*;
extern crate std;
use rand::{rngs::SmallRng, Rng, SeedableRng};
use std::vec::Vec;

/// Exact rational rounding of `acc·r` where `r = m·2^(shift−31)`, half up, in i128.
pub(crate) fn exact_requant(acc: i64, rq: Requant) -> i64 {
    let num = acc as i128 * rq.mult as i128;
    let den = 1i128 << (31 - rq.shift as i32);
    (2 * num + den).div_euclid(2 * den) as i64
}

/// Exact i64 conv sum at one output (padding = real zero).
fn exact_sum(
    p: &Conv2dS8Params,
    x: &[i8],
    w: &[i8],
    b: &[i32],
    oy: usize,
    ox: usize,
    o: usize,
) -> i64 {
    let mut acc = b[o] as i64;
    for ky in 0..3 {
        for kx in 0..3 {
            let iy = (oy * p.stride + ky) as isize - 1;
            let ix = (ox * p.stride + kx) as isize - 1;
            if iy < 0 || ix < 0 || iy >= p.in_h as isize || ix >= p.in_w as isize {
                continue;
            }
            for i in 0..p.in_c {
                let xv =
                    x[(iy as usize * p.in_w + ix as usize) * p.in_c + i] as i64 - p.input_zp as i64;
                acc += xv * w[((o * 3 + ky) * 3 + kx) * p.in_c + i] as i64;
            }
        }
    }
    acc
}

fn random_case(
    rng: &mut SmallRng,
    stride: usize,
    leaky: bool,
) -> (Conv2dS8Params, Vec<i8>, Vec<i8>, Vec<i32>, Vec<Requant>) {
    let p = Conv2dS8Params {
        in_h: rng.gen_range(1..12),
        in_w: rng.gen_range(1..12),
        in_c: rng.gen_range(1..9),
        out_c: rng.gen_range(1..7),
        stride,
        input_zp: rng.gen_range(-128..=127),
        output_zp: rng.gen_range(-128..=127),
        leaky: leaky.then(|| Requant::from_f64(0.3).unwrap()),
    };
    let x = (0..p.input_len()).map(|_| rng.gen()).collect();
    let w = (0..p.weight_len()).map(|_| rng.gen()).collect();
    let b = (0..p.out_c)
        .map(|_| rng.gen_range(-100_000..100_000))
        .collect();
    let rq = (0..p.out_c)
        .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-5.0..-2.0))).unwrap())
        .collect();
    (p, x, w, b, rq)
}

/// Biases for the fast paths' tests: a quarter near `i32::MAX`, a quarter
/// near `i32::MIN` (the saturating bias add), the rest moderate.
pub(crate) fn extreme_biases(rng: &mut SmallRng, n: usize) -> Vec<i32> {
    (0..n)
        .map(|_| match rng.gen_range(0..4) {
            0 => i32::MAX - rng.gen_range(0..1000),
            1 => i32::MIN + rng.gen_range(0..1000),
            _ => rng.gen_range(-2_000_000..2_000_000),
        })
        .collect()
}

/// Multipliers `10^u`, `u` uniform in `[−9, top)`: from all-zero outputs
/// to saturating ones.
pub(crate) fn wide_requants(rng: &mut SmallRng, n: usize, top: f64) -> Vec<Requant> {
    (0..n)
        .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-9.0..top))).unwrap())
        .collect()
}

#[test]
fn conv_equals_requant_of_exact_integer_sum_without_activation() {
    let mut rng = SmallRng::seed_from_u64(11);
    for case in 0..300 {
        let (p, x, w, b, rq) = random_case(&mut rng, 1 + case % 2, false);
        let mut out = std::vec![0i8; p.output_len()];
        conv2d_3x3_s8(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
        for oy in 0..p.out_h() {
            for ox in 0..p.out_w() {
                for o in 0..p.out_c {
                    let acc = exact_sum(&p, &x, &w, &b, oy, ox, o);
                    let want = (exact_requant(acc, rq[o]) + p.output_zp as i64).clamp(-128, 127);
                    let got = out[(oy * p.out_w() + ox) * p.out_c + o] as i64;
                    assert_eq!(got, want, "case {case} p={p:?} at ({oy},{ox},{o})");
                }
            }
        }
    }
}

#[test]
fn conv_with_leaky_relu_is_within_1_lsb_of_exact() {
    let mut rng = SmallRng::seed_from_u64(12);
    let mut max_diff = 0;
    for case in 0..300 {
        let (p, x, w, b, rq) = random_case(&mut rng, 1 + case % 2, true);
        let mut out = std::vec![0i8; p.output_len()];
        conv2d_3x3_s8(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
        for oy in 0..p.out_h() {
            for ox in 0..p.out_w() {
                for o in 0..p.out_c {
                    let acc = exact_sum(&p, &x, &w, &b, oy, ox, o);
                    // Exact real result: acc·(acc<0 ? 0.3 : 1)·rq, rounded once.
                    let real = if acc < 0 {
                        0.3 * acc as f64
                    } else {
                        acc as f64
                    } * rq[o].to_f64();
                    let want = ((real + 0.5).floor() as i64 + p.output_zp as i64).clamp(-128, 127);
                    let got = out[(oy * p.out_w() + ox) * p.out_c + o] as i64;
                    let d = (got - want).abs();
                    max_diff = max_diff.max(d);
                    assert!(
                        d <= 1,
                        "case {case} at ({oy},{ox},{o}): got {got} want {want}"
                    );
                }
            }
        }
    }
    assert!(max_diff <= 1);
}

/// Against an f64 conv of the *unquantized* data. Per output the test
/// derives the bound from the quantization steps:
/// `s_y/2 + Σ|w|·s_x/2 + Σ|x|·s_w/2 + (s_x/2)(s_w/2)·taps + s_b/2`,
/// plus saturation excluded by choosing scales that cover the range.
#[test]
fn conv_matches_f64_float_conv_within_quantization_bound() {
    let mut rng = SmallRng::seed_from_u64(13);
    for &(h, c_in, c_out, stride) in &[(9usize, 3usize, 5usize, 2usize), (8, 6, 4, 1)] {
        let xr: Vec<f64> = (0..h * h * c_in)
            .map(|_| rng.gen_range(-0.2..0.95))
            .collect();
        let wr: Vec<f64> = (0..c_out * 9 * c_in)
            .map(|_| rng.gen_range(-0.5..0.5))
            .collect();
        let br: Vec<f64> = (0..c_out).map(|_| rng.gen_range(-0.3..0.3)).collect();
        // Input affine over [-0.2, 1.0].
        let s_x: f64 = 1.2 / 255.0;
        let z_x = -128 + (0.2 / s_x).round() as i32;
        let qx: Vec<i8> = xr
            .iter()
            .map(|&v| ((v / s_x).round() as i32 + z_x).clamp(-128, 127) as i8)
            .collect();
        let mut s_w = std::vec![0.0; c_out];
        let mut qw = std::vec![0i8; wr.len()];
        for o in 0..c_out {
            let row = &wr[o * 9 * c_in..][..9 * c_in];
            s_w[o] = row.iter().fold(0.0f64, |m, v| m.max(v.abs())) / 127.0;
            for (k, v) in row.iter().enumerate() {
                qw[o * 9 * c_in + k] = (v / s_w[o]).round() as i8;
            }
        }
        let qb: Vec<i32> = (0..c_out)
            .map(|o| (br[o] / (s_x * s_w[o])).round() as i32)
            .collect();
        let p = Conv2dS8Params {
            in_h: h,
            in_w: h,
            in_c: c_in,
            out_c: c_out,
            stride,
            input_zp: z_x,
            output_zp: 0,
            leaky: None,
        };
        // f64 conv of the unquantized data, with the per-output error bound.
        let mut want = Vec::new();
        for oy in 0..p.out_h() {
            for ox in 0..p.out_w() {
                for o in 0..c_out {
                    let (mut y, mut sw_abs, mut sx_abs, mut taps) = (br[o], 0.0, 0.0, 0.0);
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let iy = (oy * stride + ky) as isize - 1;
                            let ix = (ox * stride + kx) as isize - 1;
                            if iy < 0 || ix < 0 || iy >= h as isize || ix >= h as isize {
                                continue;
                            }
                            for i in 0..c_in {
                                let xv = xr[(iy as usize * h + ix as usize) * c_in + i];
                                let wv = wr[((o * 3 + ky) * 3 + kx) * c_in + i];
                                y += xv * wv;
                                sw_abs += wv.abs();
                                sx_abs += xv.abs();
                                taps += 1.0;
                            }
                        }
                    }
                    want.push((y, sw_abs, sx_abs, taps));
                }
            }
        }
        // Symmetric output scale covering the range, so nothing saturates.
        let s_y = want.iter().fold(0.0f64, |m, w| m.max(w.0.abs())) * 1.05 / 127.0;
        let rq: Vec<Requant> = (0..c_out)
            .map(|o| Requant::from_f64(s_x * s_w[o] / s_y).unwrap())
            .collect();
        let mut out = std::vec![0i8; p.output_len()];
        conv2d_3x3_s8(&p, &qx, &qw, &qb, rq[..].into(), &mut out).unwrap();
        for (k, &(y, sw_abs, sx_abs, taps)) in want.iter().enumerate() {
            let o = k % c_out;
            let bound = s_y / 2.0
                + sw_abs * s_x / 2.0
                + sx_abs * s_w[o] / 2.0
                + taps * s_x * s_w[o] / 4.0
                + s_x * s_w[o] / 2.0
                + 1e-9;
            let got = s_y * out[k] as f64;
            assert!(
                (got - y).abs() <= bound,
                "output {k}: got {got} want {y} bound {bound}"
            );
        }
    }
}

/// The blocked (DSP) path's packing and epilogue, with the primitives'
/// plain-Rust twins on the host: bit-identical to the portable kernel on
/// random shapes (odd channel counts, odd widths, both strides), extreme
/// biases and multipliers, LeakyReLU on and off. The same comparison runs
/// with the real SMLAD path under QEMU (`kernel-check-m7`).
#[test]
fn blocked_path_is_bit_identical_to_portable_kernel() {
    let mut rng = SmallRng::seed_from_u64(14);
    for case in 0..400 {
        // random_case's shape and zero points, with up to 32 input channels.
        let (mut p, ..) = random_case(&mut rng, 1 + case % 2, case % 3 == 0);
        p.in_c = rng.gen_range(1..=32);
        p.out_c = rng.gen_range(1..=20);
        let x: Vec<i8> = (0..p.input_len()).map(|_| rng.gen()).collect();
        let w: Vec<i8> = (0..p.weight_len()).map(|_| rng.gen()).collect();
        let b = extreme_biases(&mut rng, p.out_c);
        let rq = wide_requants(&mut rng, p.out_c, 1.0);
        let mut want = std::vec![0i8; p.output_len()];
        let mut got = std::vec![0x55i8; p.output_len()];
        conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
        assert!(
            dsp::conv(&p, &x, &w, &b, rq[..].into(), &mut got),
            "case {case} {p:?}"
        );
        assert_eq!(got, want, "case {case} {p:?}");
    }
}

/// A case for the int16 output (the BU logits' kernel): the model's BU
/// head group shape first, then random shapes; output zero points at both
/// int16 ends; multipliers from 1e−9 to just under 1/2 (`top`), so the
/// outputs run from all-zero to saturating both int16 ends; LeakyReLU on
/// every other case.
#[allow(clippy::type_complexity)]
pub(crate) fn i16_case(
    rng: &mut SmallRng,
    case: usize,
    out_cs: &[usize],
) -> (Conv2dS8Params, Vec<i8>, Vec<i8>, Vec<i32>, Vec<Requant>) {
    let (in_h, in_w, in_c, out_c, stride) = match case {
        0 => (32, 32, 32, 4, 1),
        1 => (32, 32, 32, 16, 1),
        _ => (
            rng.gen_range(1..14),
            rng.gen_range(1..20),
            rng.gen_range(1..=32),
            out_cs[rng.gen_range(0..out_cs.len())],
            1 + case % 2,
        ),
    };
    let p = Conv2dS8Params {
        in_h,
        in_w,
        in_c,
        out_c,
        stride,
        input_zp: rng.gen_range(-128..=127),
        output_zp: match case % 4 {
            0 => 0,
            1 => -32768,
            2 => 32767,
            _ => rng.gen_range(-32768..=32767),
        },
        leaky: (case % 2 == 1).then_some(crate::fixed::LEAKY_SLOPE),
    };
    let x = (0..p.input_len()).map(|_| rng.gen()).collect();
    let w = (0..p.weight_len()).map(|_| rng.gen()).collect();
    let b = extreme_biases(rng, p.out_c);
    let rq = wide_requants(rng, p.out_c, -0.302);
    (p, x, w, b, rq)
}

/// int16 outputs: the requantization rule on the exact integer sum,
/// saturated to int16 (0 LSB without LeakyReLU), by the portable kernel
/// and by the host's dispatch; the blocked (DSP) path's packing and
/// epilogue bit-identical to them.
#[test]
fn int16_outputs_are_the_rule_on_the_exact_sum_on_every_path() {
    let mut rng = SmallRng::seed_from_u64(31);
    for case in 0..120 {
        let (p, x, w, b, rq) = i16_case(&mut rng, case, &[1, 3, 4, 8, 16]);
        let mut want = std::vec![0i16; p.output_len()];
        conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
        if p.leaky.is_none() {
            for oy in 0..p.out_h() {
                for ox in 0..p.out_w() {
                    for o in 0..p.out_c {
                        let acc = exact_sum(&p, &x, &w, &b, oy, ox, o)
                            .clamp(i32::MIN as i64, i32::MAX as i64);
                        let exact =
                            (exact_requant(acc, rq[o]) + p.output_zp as i64).clamp(-32768, 32767);
                        let got = want[(oy * p.out_w() + ox) * p.out_c + o] as i64;
                        assert_eq!(got, exact, "case {case} {p:?} at ({oy},{ox},{o})");
                    }
                }
            }
        }
        let mut got = std::vec![0x5555i16; p.output_len()];
        conv2d_3x3_s8(&p, &x, &w, &b, rq[..].into(), &mut got).unwrap();
        assert_eq!(got, want, "dispatch, case {case} {p:?}");
        let mut got = std::vec![0x5555i16; p.output_len()];
        assert!(dsp::conv(&p, &x, &w, &b, rq[..].into(), &mut got));
        assert_eq!(got, want, "blocked, case {case} {p:?}");
    }
}

#[test]
fn shapes_ok_refuses_wrong_lengths_and_strides() {
    let p = Conv2dS8Params {
        in_h: 64,
        in_w: 64,
        in_c: 3,
        out_c: 16,
        stride: 2,
        input_zp: 0,
        output_zp: 0,
        leaky: None,
    };
    assert_eq!((p.out_h(), p.out_w()), (32, 32));
    assert!(p.shapes_ok(64 * 64 * 3, 16 * 27, 16, 16, 32 * 32 * 16));
    assert!(!p.shapes_ok(64 * 64 * 3, 16 * 27, 16, 16, 32 * 32 * 16 - 1));
    assert!(!Conv2dS8Params { stride: 3, ..p }.shapes_ok(
        64 * 64 * 3,
        16 * 27,
        16,
        16,
        22 * 22 * 16
    ));
}
