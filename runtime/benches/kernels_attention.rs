//! Benchmarks of the softmax/attention kernels at model.md shapes (host CPU;
//! the figures rank kernels and catch regressions, they are not MCU timings).
//! Throughput is MACs for the pooling/similarity/attention kernels and
//! elements for the softmax and exp kernels.

use a3rnn_runtime::kernels::attention_pool_s16::{
    bu_pool_requant, bu_pool_s16, td_attention_s16, td_requant, TdParams,
};
use a3rnn_runtime::kernels::exp_s16::exp_neg_q26;
use a3rnn_runtime::kernels::mha_s16::{mha_s16, MhaParams};
use a3rnn_runtime::kernels::softmax_s16::{logit_requant, softmax_s16, PRE_SHIFT_I32};
use a3rnn_runtime::kernels::spatial_softmax_s16::{
    spatial_requant, spatial_softmax_s16, MapShape, PointQ15,
};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{rngs::SmallRng, Rng, SeedableRng};
use std::hint::black_box;

const H: usize = 32;
const W: usize = 32;
const HW: usize = H * W;
const N_BU: usize = 16;
const N_TD: usize = 4;
const D: usize = 32;
const HEADS: usize = 2;

fn bench(c: &mut Criterion) {
    let mut rng = SmallRng::seed_from_u64(1);
    let mut g = c.benchmark_group("attention");

    let xs: Vec<i32> = (0..N_BU * HW)
        .map(|_| rng.gen_range(i32::MIN..=0))
        .collect();
    g.throughput(Throughput::Elements(xs.len() as u64));
    g.bench_function("exp_neg_q26 16384", |b| {
        b.iter(|| xs.iter().fold(0u32, |a, &x| a ^ exp_neg_q26(black_box(x))))
    });

    let logits: Vec<i32> = (0..HW).map(|_| rng.gen_range(-1 << 20..1 << 20)).collect();
    let rq = logit_requant(1e-5, PRE_SHIFT_I32).unwrap();
    let mut out = vec![0i16; HW];
    g.throughput(Throughput::Elements(HW as u64));
    g.bench_function("softmax_s16 1024", |b| {
        b.iter(|| softmax_s16(black_box(&logits), rq, &mut out).unwrap())
    });

    let bu: Vec<i8> = (0..HW * N_BU).map(|_| rng.gen()).collect();
    let rq = spatial_requant(0.03, 1e-2).unwrap();
    let mut exps = vec![0u32; HW];
    let mut maps = vec![0i16; N_BU * HW];
    let mut pts = [PointQ15::default(); N_BU];
    g.throughput(Throughput::Elements((N_BU * HW) as u64));
    g.bench_function("spatial_softmax_s16 16x32x32", |b| {
        b.iter(|| {
            spatial_softmax_s16(
                black_box(&bu),
                MapShape {
                    h: H,
                    w: W,
                    c: N_BU,
                },
                rq,
                &mut exps,
                &mut maps,
                &mut pts,
            )
            .unwrap()
        })
    });

    let feat: Vec<i8> = (0..HW * D).map(|_| rng.gen()).collect();
    let rq = bu_pool_requant(0.05, 0.05 * 256.0 / 32767.0).unwrap();
    let mut tok = vec![0i16; N_BU * D];
    g.throughput(Throughput::Elements((N_BU * HW * D) as u64));
    g.bench_function("bu_pool_s16 16x1024x32", |b| {
        b.iter(|| {
            bu_pool_s16(
                black_box(&maps),
                N_BU,
                black_box(&feat),
                MapShape { h: H, w: W, c: D },
                3,
                rq,
                &mut tok,
            )
            .unwrap()
        })
    });

    let queries: Vec<i16> = (0..N_TD * D).map(|_| rng.gen_range(-8000..8000)).collect();
    let td = TdParams {
        n_q: N_TD,
        shape: MapShape { h: H, w: W, c: D },
        feat_zp: 3,
        rq: td_requant(2.0 / 32767.0, 0.05, D, 1e-2).unwrap(),
    };
    let mut scores = vec![0i32; HW];
    let mut td_maps = vec![0i16; N_TD * HW];
    let mut td_pts = [PointQ15::default(); N_TD];
    g.throughput(Throughput::Elements((N_TD * HW * D) as u64));
    g.bench_function("td_attention_s16 4x1024x32 + softmax", |b| {
        b.iter(|| {
            td_attention_s16(
                black_box(&queries),
                black_box(&feat),
                &td,
                &mut scores,
                &mut exps,
                &mut td_maps,
                &mut td_pts,
            )
            .unwrap()
        })
    });

    let s = 4.0 / 32767.0;
    let (score_rq, out_rq) = MhaParams::requants(s, s, s, s, D / HEADS).unwrap();
    for (name, n_q, n_k) in [
        ("mha_s16 self 16 tok d32 h2", 16, 16),
        ("mha_s16 cross 4x16 d32 h2", 4, 16),
    ] {
        let q: Vec<i16> = (0..n_q * D).map(|_| rng.gen_range(-8000..8000)).collect();
        let kv: Vec<i16> = (0..n_k * D).map(|_| rng.gen_range(-8000..8000)).collect();
        let p = MhaParams {
            n_q,
            n_k,
            d: D,
            heads: HEADS,
            score_rq,
            out_rq,
        };
        let mut scratch = vec![0i64; n_k];
        let mut o = vec![0i16; n_q * D];
        // QKᵀ and AV: 2 · n_q · n_k · d MACs.
        g.throughput(Throughput::Elements((2 * n_q * n_k * D) as u64));
        g.bench_function(name, |b| {
            b.iter(|| {
                mha_s16(
                    black_box(&q),
                    black_box(&kv),
                    black_box(&kv),
                    &p,
                    &mut scratch,
                    &mut o,
                )
                .unwrap()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
