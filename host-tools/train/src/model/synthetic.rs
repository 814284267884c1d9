//! A synthetic demonstration set for tests and benchmarks.
use a3rnn_runtime::config::cap;
use a3rnn_runtime::config::{ModelConfig, Variant};
use rand::SeedableRng;

/// A small config of `variant` (16-px image, a few channels) for fast tests
/// on [`synthetic_episodes`] at `img = 16` (the quantizer's tests use it too).
pub fn tiny_config(variant: Variant) -> ModelConfig {
    ModelConfig {
        variant,
        img: 16,
        trunk1: 4,
        trunk2: 8,
        n_bu: 4,
        d_td: 8,
        n_td: 2,
        heads: 2,
        ffn: 16,
        query_hidden: 16,
        lstm_hidden: 8,
        shared_hidden: 16,
        joints: 8,
        tau_bu: 0.05,
        tau_td: 0.1,
    }
}

/// A tiny synthetic demonstration set for tests and benchmarks: a red square
/// moving across a grey `img×img` table, joints that follow it, and its true
/// pixel as `cube_px`. Deterministic in `seed`.
pub fn synthetic_episodes(
    img: usize,
    ticks: usize,
    count: usize,
    seed: u64,
) -> Vec<a3rnn_data::dataset::Episode> {
    use rand::Rng;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..count)
        .map(|_| {
            let (x0, y0) = (rng.gen_range(0.2..0.8f32), rng.gen_range(0.2..0.8f32));
            let (vx, vy) = (rng.gen_range(-0.3..0.3f32), rng.gen_range(-0.3..0.3f32));
            let mut images = Vec::with_capacity(ticks * img * img * 3);
            let mut joints = Vec::with_capacity(ticks);
            let mut cube_px = Vec::with_capacity(ticks);
            for t in 0..ticks {
                let s = t as f32 / ticks.max(1) as f32;
                let (cx, cy) = (
                    (x0 + vx * s) * (img - 1) as f32,
                    (y0 + vy * s) * (img - 1) as f32,
                );
                for r in 0..img {
                    for c in 0..img {
                        let inside = (c as f32 - cx).abs() <= img as f32 / 10.0
                            && (r as f32 - cy).abs() <= img as f32 / 10.0;
                        let noise: u8 = rng.gen_range(0..8);
                        if inside {
                            images.extend_from_slice(&[200 + noise, 40, 30]);
                        } else {
                            images.extend_from_slice(&[110 + noise, 110, 100 + noise]);
                        }
                    }
                }
                let mut j = [0.0f32; cap::JOINTS];
                for (i, v) in j.iter_mut().enumerate() {
                    *v = (cx / img as f32) * (i as f32 * 0.3 - 1.0)
                        + (cy / img as f32) * 0.5
                        + s * 0.1 * i as f32;
                }
                j[cap::JOINTS - 1] = if s > 0.5 { 1.0 } else { 0.0 };
                joints.push(j);
                cube_px.push([cx, cy]);
            }
            let joints_copy = joints.clone();
            a3rnn_data::dataset::Episode {
                images,
                joints,
                cube_px,
                cube_xy: [x0, y0],
                targets: joints_copy,
                ..Default::default()
            }
        })
        .collect()
}
