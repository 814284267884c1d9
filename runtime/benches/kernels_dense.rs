//! Criterion benches of the conv, dense, LSTM, activation and LayerNorm
//! kernels at the shapes of model.md. Throughput is reported as elements =
//! multiply-accumulates (so criterion prints MAC/s) for conv, dense and LSTM;
//! for sigmoid/tanh and LayerNorm an element is one output value.
//!
//! Run: `cargo bench -p a3rnn-runtime --bench kernels_dense`.

use std::hint::black_box;

use a3rnn_runtime::fixed::Requant;
use a3rnn_runtime::kernels::conv2d_s8::{conv2d_3x3_s8, conv2d_3x3_s8_portable, Conv2dS8Params};
use a3rnn_runtime::kernels::dense_s16::{dense_s16, DenseS16Params};
use a3rnn_runtime::kernels::dense_s8::{dense_s8, DenseS8Params};
use a3rnn_runtime::kernels::layernorm_s16::{layernorm_s16, LayerNormS16Params};
use a3rnn_runtime::kernels::lstm_s16::{lstm_s16_step, LstmS16Weights};
use a3rnn_runtime::kernels::sigmoid_tanh_s16::{sigmoid_s16_slice, tanh_s16_slice};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{rngs::SmallRng, Rng, SeedableRng};

fn rq(rng: &mut SmallRng) -> Requant {
    Requant::from_f64(rng.gen_range(1e-4..1e-3)).unwrap()
}

fn bench_conv(c: &mut Criterion) {
    let mut rng = SmallRng::seed_from_u64(1);
    let mut g = c.benchmark_group("conv2d_3x3_s8");
    let slope = Some(Requant::from_f64(0.3).unwrap());
    // (name, in side, in ch, out ch, stride, LeakyReLU)
    let shapes = [
        ("trunk1_64x64x3_to_32x32x16_s2", 64, 3, 16, 2, slope),
        ("trunk2_32x32x16_to_32x32x32", 32, 16, 32, 1, slope),
        ("bu_head_32x32x32_to_16", 32, 32, 16, 1, None),
        // The step runs the BU head as groups of 4 channels (its RAM plan).
        ("bu_head_group_32x32x32_to_4", 32, 32, 4, 1, None),
        ("td_head_32x32x32_to_32", 32, 32, 32, 1, slope),
    ];
    for (name, side, ci, co, stride, leaky) in shapes {
        let p = Conv2dS8Params {
            in_h: side,
            in_w: side,
            in_c: ci,
            out_c: co,
            stride,
            input_zp: -12,
            output_zp: 5,
            leaky,
        };
        let x: Vec<i8> = (0..p.input_len()).map(|_| rng.gen()).collect();
        let w: Vec<i8> = (0..p.weight_len()).map(|_| rng.gen()).collect();
        let b: Vec<i32> = (0..co).map(|_| rng.gen_range(-5000..5000)).collect();
        let r: Vec<Requant> = (0..co).map(|_| rq(&mut rng)).collect();
        let mut out = vec![0i8; p.output_len()];
        g.throughput(Throughput::Elements(p.macs() as u64));
        // The dispatched kernel (on an x86-64 host with AVX2 the broadcast
        // path, `conv2d_s8::x86`) beside the portable reference it is
        // bit-identical to.
        g.bench_function(name, |bch| {
            bch.iter(|| {
                conv2d_3x3_s8(&p, black_box(&x), &w, &b, r[..].into(), black_box(&mut out)).unwrap()
            })
        });
        g.bench_function(format!("{name}_portable"), |bch| {
            bch.iter(|| {
                conv2d_3x3_s8_portable(&p, black_box(&x), &w, &b, r[..].into(), black_box(&mut out))
                    .unwrap()
            })
        });
    }
    g.finish();
}

fn bench_dense(c: &mut Criterion) {
    let mut rng = SmallRng::seed_from_u64(2);
    let mut g = c.benchmark_group("dense");
    // Query MLP: 64 → 64 (LeakyReLU) → 128.
    for (n, m) in [(64usize, 64usize), (64, 128)] {
        let x8: Vec<i8> = (0..n).map(|_| rng.gen()).collect();
        let x16: Vec<i16> = (0..n).map(|_| rng.gen()).collect();
        let w: Vec<i8> = (0..n * m).map(|_| rng.gen()).collect();
        let b: Vec<i32> = (0..m).map(|_| rng.gen_range(-5000..5000)).collect();
        let r: Vec<Requant> = (0..m).map(|_| rq(&mut rng)).collect();
        let (mut o8, mut o16) = (vec![0i8; m], vec![0i16; m]);
        let p8 = DenseS8Params {
            in_len: n,
            out_len: m,
            input_zp: 3,
            output_zp: -2,
            leaky: Some(Requant::from_f64(0.3).unwrap()),
        };
        let p16 = DenseS16Params {
            in_len: n,
            out_len: m,
        };
        g.throughput(Throughput::Elements((n * m) as u64));
        g.bench_function(format!("dense_s8_{n}_to_{m}"), |bch| {
            bch.iter(|| {
                dense_s8(
                    &p8,
                    black_box(&x8),
                    &w,
                    &b,
                    r[..].into(),
                    black_box(&mut o8),
                )
                .unwrap()
            })
        });
        g.bench_function(format!("dense_s16_{n}_to_{m}"), |bch| {
            bch.iter(|| {
                dense_s16(
                    &p16,
                    black_box(&x16),
                    &w,
                    &b,
                    r[..].into(),
                    black_box(&mut o16),
                )
                .unwrap()
            })
        });
    }
    g.finish();
}

fn bench_lstm(c: &mut Criterion) {
    let mut rng = SmallRng::seed_from_u64(3);
    let mut g = c.benchmark_group("lstm_s16_step");
    // LSTM_TD (2·N_TD + 64), LSTM_BU (2·N_BU + 64), LSTM_J (8 + 64), shared (3·32).
    for (name, n, h) in [
        ("td_in72_h32", 72usize, 32usize),
        ("bu_in96_h32", 96, 32),
        ("j_in72_h32", 72, 32),
        ("shared_in96_h64", 96, 64),
    ] {
        let w_ih: Vec<i8> = (0..4 * h * n).map(|_| rng.gen()).collect();
        let w_hh: Vec<i8> = (0..4 * h * h).map(|_| rng.gen()).collect();
        let bias: Vec<i32> = (0..4 * h).map(|_| rng.gen_range(-5000..5000)).collect();
        let rq_ih: Vec<Requant> = (0..4 * h).map(|_| rq(&mut rng)).collect();
        let rq_hh: Vec<Requant> = (0..4 * h).map(|_| rq(&mut rng)).collect();
        let w = LstmS16Weights {
            input_len: n,
            hidden: h,
            w_ih: &w_ih,
            w_hh: &w_hh,
            bias: &bias,
            rq_ih: rq_ih[..].into(),
            rq_hh: rq_hh[..].into(),
            cell_frac_bits: 11,
        };
        let x: Vec<i16> = (0..n).map(|_| rng.gen()).collect();
        let (mut hs, mut cs) = (vec![0i16; h], vec![0i16; h]);
        g.throughput(Throughput::Elements(w.macs() as u64));
        g.bench_function(name, |bch| {
            bch.iter(|| {
                lstm_s16_step(&w, black_box(&x), black_box(&mut hs), black_box(&mut cs)).unwrap()
            })
        });
    }
    g.finish();
}

fn bench_activations_and_layernorm(c: &mut Criterion) {
    let mut rng = SmallRng::seed_from_u64(4);
    let mut g = c.benchmark_group("elementwise_s16");
    // One shared-cell gate vector: 4·64 values.
    let x: Vec<i16> = (0..256).map(|_| rng.gen()).collect();
    let mut y = vec![0i16; 256];
    g.throughput(Throughput::Elements(256));
    g.bench_function("sigmoid_s16_256", |bch| {
        bch.iter(|| sigmoid_s16_slice(black_box(&x), black_box(&mut y)).unwrap())
    });
    g.bench_function("tanh_s16_256", |bch| {
        bch.iter(|| tanh_s16_slice(black_box(&x), black_box(&mut y)).unwrap())
    });
    // One d_model = 32 token.
    let gain: Vec<i16> = (0..32).map(|_| rng.gen_range(8000..32000)).collect();
    let bias: Vec<i32> = (0..32).map(|_| rng.gen_range(-50_000..50_000)).collect();
    let p = LayerNormS16Params {
        gain: &gain,
        bias: &bias,
        eps_q: 168,
        rq_out: Requant::from_f64(0.01).unwrap(),
    };
    let t: Vec<i16> = (0..32).map(|_| rng.gen()).collect();
    let mut o = vec![0i16; 32];
    g.throughput(Throughput::Elements(32));
    g.bench_function("layernorm_s16_d32", |bch| {
        bch.iter(|| layernorm_s16(&p, black_box(&t), black_box(&mut o)).unwrap())
    });
    g.finish();
}

criterion_group!(
    benches,
    bench_conv,
    bench_dense,
    bench_lstm,
    bench_activations_and_layernorm
);
criterion_main!(benches);
