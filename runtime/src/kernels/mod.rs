//! Fixed-point kernels, one per op, named by operation and data type
//! (CMSIS-NN style): a file, or a folder when the op has fast paths, whose
//! `mod.rs` holds the op's parameters, contract, shape check and dispatch and
//! whose `portable.rs`/`dsp.rs` (Armv7E-M)/`x86.rs` (x86-64 host) are its
//! backends, side by side (TFLM's `conv.cc` + `cmsis_nn/conv.cc`). Each
//! portable kernel is tested against an f64 reference, each fast path against
//! the portable kernel, bit for bit; error bounds are stated in each op's docs
//! and test names. `simd` holds the one SIMD helper several ops share.
//!
//! Every kernel checks its slices against its shape first and returns
//! [`ShapeError`] (naming itself, writing nothing) when they do not fit; it
//! never runs on a part of its arguments. The step's `Plan::new` runs the
//! same checks once at boot, so in the step a refusal cannot happen; the step
//! still counts one and holds the observed joints if it did.
pub mod attention_pool_s16;
pub mod conv2d_s8;
pub mod dense_s16;
pub mod dense_s8;
pub mod exp_s16;
pub mod layernorm_s16;
pub mod lstm_s16;
pub mod mha_s16;
pub mod sigmoid_tanh_s16;
// The SIMD helpers kernels share: the host's AVX2 probe and multiversioning
// (unsafe: CPUID, XGETBV, the `#[target_feature]` call; see lib.rs).
#[allow(unsafe_code)]
pub(crate) mod simd;
pub mod softmax_s16;
pub mod spatial_softmax_s16;

pub(crate) use simd::on_avx2;

/// A kernel's arguments do not fit its shape (a slice too short or too long,
/// a parameter outside its range): nothing was written. Carries the kernel's
/// name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShapeError(pub &'static str);

impl core::fmt::Display for ShapeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{}: the arguments do not fit the shape", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::attention_pool_s16::{bu_pool_s16, td_attention_s16, TdParams};
    use super::conv2d_s8::{conv2d_3x3_s8, conv2d_3x3_s8_portable, Conv2dS8Params};
    use super::dense_s16::{dense_s16, dense_s16_acc, DenseS16Params};
    use super::dense_s8::{dense_s8, DenseS8Params};
    use super::layernorm_s16::{layernorm_s16, LayerNormS16Params};
    use super::lstm_s16::{lstm_s16_step, LstmS16Weights};
    use super::mha_s16::{mha_s16, MhaParams};
    use super::sigmoid_tanh_s16::{sigmoid_s16_slice, tanh_s16_slice};
    use super::softmax_s16::{softmax_s16, softmax_s16_from_i16};
    use super::spatial_softmax_s16::{softmax_map, spatial_softmax_s16, MapShape, PointQ15};
    use super::ShapeError;
    use crate::fixed::{Requant, RequantRows};

    /// Every kernel refuses arguments one element off its shape, names itself
    /// and writes nothing (each output is a sentinel before and after), where
    /// the same call with the right lengths runs.
    #[test]
    fn every_kernel_refuses_a_misfit_names_itself_and_writes_nothing() {
        let rq = Requant::from_f64(0.01).unwrap();
        let rqs = [rq; 8];
        let rows = |n: usize| RequantRows::from(&rqs[..n]);
        fn err<T>(name: &'static str) -> Result<T, ShapeError> {
            Err(ShapeError(name))
        }

        let p = Conv2dS8Params {
            in_h: 4,
            in_w: 4,
            in_c: 2,
            out_c: 3,
            stride: 1,
            input_zp: 0,
            output_zp: 0,
            leaky: None,
        };
        let (x, w, b) = ([1i8; 32], [1i8; 54], [0i32; 3]);
        let mut y8 = [7i8; 49];
        let mut y16 = [7i16; 49];
        assert_eq!(
            conv2d_3x3_s8(&p, &x, &w, &b, rows(3), &mut y8),
            err("conv2d_3x3_s8")
        );
        assert_eq!(
            conv2d_3x3_s8(&p, &x, &w, &b, rows(3), &mut y16),
            err("conv2d_3x3_s8")
        );
        assert_eq!(
            conv2d_3x3_s8_portable(&p, &x[..31], &w, &b, rows(3), &mut y8[..48]),
            err("conv2d_3x3_s8")
        );
        assert!(y8.iter().all(|&v| v == 7) && y16.iter().all(|&v| v == 7));
        assert_eq!(
            conv2d_3x3_s8(&p, &x, &w, &b, rows(3), &mut y8[..48]),
            Ok(())
        );

        let p = DenseS16Params {
            in_len: 4,
            out_len: 2,
        };
        let (x, w, b) = ([1i16; 4], [1i8; 8], [0i32; 2]);
        let mut y = [7i16; 3];
        let mut acc = [7i32; 3];
        assert_eq!(dense_s16(&p, &x, &w, &b, rows(2), &mut y), err("dense_s16"));
        assert_eq!(
            dense_s16_acc(&p, &x[..3], &w, &b, &mut acc[..2]),
            err("dense_s16_acc")
        );
        assert!(y.iter().all(|&v| v == 7) && acc.iter().all(|&v| v == 7));
        assert_eq!(dense_s16(&p, &x, &w, &b, rows(2), &mut y[..2]), Ok(()));

        let p8 = DenseS8Params {
            in_len: 4,
            out_len: 2,
            input_zp: 0,
            output_zp: 0,
            leaky: None,
        };
        let mut y = [7i8; 2];
        assert_eq!(
            dense_s8(&p8, &[1; 4], &w[..7], &b, rows(2), &mut y),
            err("dense_s8")
        );
        assert!(y.iter().all(|&v| v == 7));

        let ln = LayerNormS16Params {
            gain: &[1; 4],
            bias: &[0; 4],
            eps_q: 0,
            rq_out: rq,
        };
        let mut y = [7i16; 5];
        assert_eq!(
            layernorm_s16(&ln, &[1, 2, 3, 4], &mut y),
            err("layernorm_s16")
        );
        assert_eq!(layernorm_s16(&ln, &[], &mut y[..0]), err("layernorm_s16"));
        assert!(y.iter().all(|&v| v == 7));

        let cell = LstmS16Weights {
            input_len: 2,
            hidden: 2,
            w_ih: &[1; 16],
            w_hh: &[1; 16],
            bias: &[0; 8],
            rq_ih: rows(8),
            rq_hh: rows(8),
            cell_frac_bits: 12,
        };
        let (mut h, mut c) = ([7i16; 2], [7i16; 3]);
        assert_eq!(
            lstm_s16_step(&cell, &[1, 1], &mut h, &mut c),
            err("lstm_s16_step")
        );
        assert_eq!((h, c), ([7; 2], [7; 3]));
        assert_eq!(lstm_s16_step(&cell, &[1, 1], &mut h, &mut c[..2]), Ok(()));

        let mp = MhaParams {
            n_q: 2,
            n_k: 3,
            d: 4,
            heads: 2,
            score_rq: rq,
            out_rq: rq,
        };
        let (q, kv) = ([1i16; 8], [1i16; 12]);
        let mut scratch = [0i64; 3];
        let mut y = [7i16; 8];
        assert_eq!(
            mha_s16(&q, &kv[..11], &kv, &mp, &mut scratch, &mut y),
            err("mha_s16")
        );
        // Longer than the shape is refused too: the lengths are exact.
        assert_eq!(
            mha_s16(&q, &[1; 13], &kv, &mp, &mut scratch, &mut y),
            err("mha_s16")
        );
        assert_eq!(
            mha_s16(&q, &kv, &kv, &mp, &mut [0; 4], &mut y),
            err("mha_s16")
        );
        assert!(y.iter().all(|&v| v == 7));
        assert_eq!(mha_s16(&q, &kv, &kv, &mp, &mut scratch, &mut y), Ok(()));

        let mut y = [7i16; 4];
        assert_eq!(softmax_s16(&[1, 2, 3], rq, &mut y), err("softmax_s16"));
        assert_eq!(
            softmax_s16_from_i16(&[1; 5], rq, &mut y),
            err("softmax_s16")
        );
        assert!(y.iter().all(|&v| v == 7));

        let (mut exps, mut map) = ([0u32; 16], [7i16; 16]);
        assert_eq!(
            softmax_map(4, 4, |_| 0, 0, rq, &mut exps[..15], &mut map),
            err("softmax_map")
        );
        assert_eq!(
            softmax_map(0, 4, |_| 0, 0, rq, &mut exps, &mut map),
            err("softmax_map")
        );
        let shape = MapShape { h: 4, w: 4, c: 2 };
        let mut pts = [PointQ15::default(); 2];
        assert_eq!(
            spatial_softmax_s16(&[0; 31], shape, rq, &mut exps, &mut [7; 32], &mut pts),
            err("spatial_softmax_s16")
        );
        assert!(map.iter().all(|&v| v == 7));

        let mut tok = [7i16; 2];
        assert_eq!(
            bu_pool_s16(&map, 1, &[0; 31], shape, 0, rq, &mut tok),
            err("bu_pool_s16")
        );
        assert!(tok.iter().all(|&v| v == 7));
        let tp = TdParams {
            n_q: 1,
            shape,
            feat_zp: 0,
            rq,
        };
        let mut scores = [0i32; 16];
        let mut maps = [7i16; 16];
        let mut pts = [PointQ15 { x: 7, y: 7 }];
        assert_eq!(
            td_attention_s16(
                &[1; 2],
                &[0; 32],
                &tp,
                &mut scores,
                &mut exps[..15],
                &mut maps,
                &mut pts
            ),
            err("td_attention_s16")
        );
        assert!(maps.iter().all(|&v| v == 7) && pts[0] == PointQ15 { x: 7, y: 7 });

        let mut y = [7i16; 3];
        assert_eq!(sigmoid_s16_slice(&[1; 2], &mut y), err("sigmoid_s16_slice"));
        assert_eq!(tanh_s16_slice(&[1; 4], &mut y), err("tanh_s16_slice"));
        assert!(y.iter().all(|&v| v == 7));
    }
}
