//! Throughput of the trainer's forward + full BPTT (no optimizer step) on the
//! full model of model.md, synthetic 64×64 data, in sequence-ticks per second.
//!
//! `cargo run --release -p a3rnn-train --example bench_model -- [variant] [batch] [ticks] [reps] [threads]`
//! (defaults: a3rnn 15 120 3 2 — one epoch of the paper's data per repetition).
//!
//! `… --example bench_model -- convs [frames] [reps] [threads] [shape]` instead times
//! each convolution shape of the model alone (forward, and backward with `dx`).
use a3rnn_data::dataset::compute_bounds;
use a3rnn_runtime::config::{ModelConfig, Variant};
use a3rnn_train::api::{Batch, TrainConfig, Trainable};
use a3rnn_train::model::{synthetic_episodes, A3Model, FOV_FEAT, FOV_IMG, REC_CH};
use a3rnn_train::ops::conv2d::{self, ConvGeom, ConvWs};
use a3rnn_train::ops::conv_transpose::{self, ConvTGeom, ConvTWs};
use faer::Par;
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: usize| a.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    if a.first().map(String::as_str) == Some("convs") {
        return bench_convs(
            arg(1, 1800),
            arg(2, 3),
            arg(3, 1),
            a.get(4).map(String::as_str),
        );
    }
    let variant = a
        .first()
        .and_then(|s| Variant::from_name(s))
        .unwrap_or(Variant::A3rnn);
    let (b, t, reps, threads) = (arg(1, 15), arg(2, 120), arg(3, 3), arg(4, 2));
    let cfg = ModelConfig {
        variant,
        ..Default::default()
    };
    let mut model = A3Model::new(cfg, false);
    model.threads = threads;
    let eps = synthetic_episodes(64, t, b, 1);
    let batch = Batch {
        episodes: eps.iter().collect(),
        bounds: compute_bounds(&eps),
    };
    let tc = TrainConfig {
        image_noise: 0.02,
        ..TrainConfig::paper(cfg)
    };
    let mut ps = model.init(0);
    // Warm-up (page faults, rayon pool).
    model.forward_backward(&mut ps, &batch, &tc, 0);
    let t0 = Instant::now();
    for r in 0..reps {
        ps.zero_grad();
        let (l, _) = model.forward_backward(&mut ps, &batch, &tc, r as u64 + 1);
        assert!(l.total.is_finite());
    }
    let s = t0.elapsed().as_secs_f64() / reps as f64;
    println!(
        "{} B={b} T={t} threads={threads}: {:.3} s per forward+backward, {:.1} sequence-ticks/s",
        variant.name(),
        s,
        (b * t) as f64 / s
    );
}

/// Per-shape conv timings on `nf` frames (the peripheral decoder's shapes in
/// the model's 32-frame chunks, like `PerCtx::run`).
fn bench_convs(nf: usize, reps: usize, threads: usize, only: Option<&str>) {
    let cfg = ModelConfig::default();
    let (img, feat) = (cfg.img as usize, cfg.img as usize / 2);
    let (t1, t2, nbu, d) = (
        cfg.trunk1 as usize,
        cfg.trunk2 as usize,
        cfg.n_bu as usize,
        cfg.d_td as usize,
    );
    let par = match threads {
        0 | 1 => Par::Seq,
        k => Par::rayon(k),
    };
    let convs = [
        ("trunk1", ConvGeom::new(img, img, 3, t1, 3, 2, 1), par, nf),
        (
            "trunk2",
            ConvGeom::new(feat, feat, t1, t2, 3, 1, 1),
            par,
            nf,
        ),
        (
            "bu_head",
            ConvGeom::new(feat, feat, t2, nbu, 3, 1, 1),
            par,
            nf,
        ),
        (
            "td_head",
            ConvGeom::new(feat, feat, t2, d, 3, 1, 1),
            par,
            nf,
        ),
        (
            "per2",
            ConvGeom::new(img, img, REC_CH, 3, 3, 1, 1),
            Par::Seq,
            32,
        ),
        (
            "fov2",
            ConvGeom::new(FOV_IMG, FOV_IMG, REC_CH, 3, 3, 1, 1),
            par,
            nf,
        ),
    ];
    let fill = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5)
            .collect()
    };
    let mut ws = ConvWs::default();
    for (name, g, par, chunk) in convs {
        if only.is_some_and(|o| o != name) {
            continue;
        }
        let w = fill(g.cout * g.kkc());
        let b = fill(g.cout);
        let x = fill(chunk * g.in_len());
        let [mut y, mut dx, mut dw, mut db] =
            [chunk * g.out_len(), x.len(), w.len(), b.len()].map(|n| vec![0.0f32; n]);
        let time = |f: &mut dyn FnMut()| time_ms(reps * nf.div_ceil(chunk), reps, f);
        let tf = time(&mut || conv2d::forward(&g, &x, chunk, &w, &b, &mut y, &mut ws, par));
        let tb = time(&mut || {
            conv2d::backward(
                &g,
                &x,
                chunk,
                &w,
                &y,
                Some(&mut dx),
                &mut dw,
                &mut db,
                &mut ws,
                par,
            )
        });
        println!("{name:8} fwd {tf:7.1} ms  bwd {tb:7.1} ms  ({nf} frames)");
    }
    let convts = [
        (
            "per0",
            ConvTGeom::new(feat, feat, d, REC_CH, 4, 2, 1),
            Par::Seq,
            32,
        ),
        (
            "fov0",
            ConvTGeom::new(FOV_FEAT, FOV_FEAT, d, REC_CH, 4, 2, 1),
            par,
            nf,
        ),
    ];
    let mut ws = ConvTWs::default();
    for (name, g, par, chunk) in convts {
        if only.is_some_and(|o| o != name) {
            continue;
        }
        let w = fill(g.in_ch() * g.out_ch() * g.conv.k * g.conv.k);
        let b = fill(g.out_ch());
        let x = fill(chunk * g.in_len());
        let [mut y, mut dx, mut dw, mut db] =
            [chunk * g.out_len(), x.len(), w.len(), b.len()].map(|n| vec![0.0f32; n]);
        let time = |f: &mut dyn FnMut()| time_ms(reps * nf.div_ceil(chunk), reps, f);
        let tf = time(&mut || conv_transpose::forward(&g, &x, chunk, &w, &b, &mut y, &mut ws, par));
        let tb = time(&mut || {
            conv_transpose::backward(
                &g,
                &x,
                chunk,
                &w,
                &y,
                Some(&mut dx),
                &mut dw,
                &mut db,
                &mut ws,
                par,
            )
        });
        println!("{name:8} fwd {tf:7.1} ms  bwd {tb:7.1} ms  ({nf} frames)");
    }
}

/// Milliseconds per repetition of `calls` calls of `f` (after one warm-up call).
fn time_ms(calls: usize, reps: usize, f: &mut dyn FnMut()) -> f64 {
    f();
    let t0 = Instant::now();
    for _ in 0..calls {
        f();
    }
    t0.elapsed().as_secs_f64() * 1e3 / reps as f64
}
