//! Throughput of the trainer's forward + full BPTT (no optimizer step) on the
//! full model of model.md, synthetic 64×64 data, in sequence-ticks per second.
//!
//! `cargo run --release -p a3rnn-host-tools --example bench_model -- [variant] [batch] [ticks] [reps] [threads]`
//! (defaults: a3rnn 15 120 3 2 — one epoch of the paper's data per repetition).
use a3rnn_host_tools::dataset::compute_bounds;
use a3rnn_host_tools::train::api::{Batch, TrainConfig, Trainable};
use a3rnn_host_tools::train::model::{synthetic_episodes, A3Model};
use a3rnn_runtime::config::{ModelConfig, Variant};
use std::time::Instant;

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: usize| a.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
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
        model: cfg,
        losses: variant.losses(),
        alpha: 0.1,
        beta: 1.0,
        joint_noise: 0.1,
        image_noise: 0.02,
        heatmap_sigma2: 0.1,
        learn_tau_td: false,
        blind_ticks: 0,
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
