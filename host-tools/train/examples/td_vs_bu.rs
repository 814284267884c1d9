//! Does the BU branch guide the TD points (the paper's "BU-guided" top-down attention)?
//! Runs `step` over every episode (measured joints, as in training) and prints, over the
//! reach phase (ticks before the demonstrated gripper first closes) and over all ticks:
//! - the nearest BU point's distance to the cube (is some BU point on the cube?),
//! - the nearest TD point's distance to the cube,
//! - each TD point's distance to its nearest BU point (does TD look where BU looks?),
//! - the amalgamated queries' mean cosine similarity to the BU pseudo-queries (Fig. 3).
//!
//! `cargo run --release -p a3rnn-train --example td_vs_bu -- CKPT DEMOS`
use a3rnn_data::dataset::{Dataset, FRAME_BYTES};
use a3rnn_runtime::coords::feat_to_image_px;
use a3rnn_train::api::Trainable;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::{point_px_dist, A3Model};
use anyhow::Context;

#[derive(Default)]
struct Mean {
    n: usize,
    sum: f64,
    within4: usize,
}

impl Mean {
    fn add(&mut self, v: f64) {
        if v.is_finite() {
            self.n += 1;
            self.sum += v;
            self.within4 += usize::from(v <= 4.0);
        }
    }

    fn show(&self) -> String {
        let n = self.n.max(1) as f64;
        format!(
            "{:6.2} px (within 4 px {:5.1} %)",
            self.sum / n,
            100.0 * self.within4 as f64 / n
        )
    }
}

#[derive(Default)]
struct Phase {
    bu_cube: Mean,
    td_cube: Mean,
    td_bu: Mean,
    cos: Mean,
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let ckpt = Checkpoint::load(a.get(1).context("CKPT")?.as_ref())?;
    let ds = Dataset::load_mcap(a.get(2).context("DEMOS")?)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let (mut reach, mut all) = (Phase::default(), Phase::default());
    for e in &ds.episodes {
        let closes = (0..e.len())
            .find(|&t| e.joints[t][7] > 0.5)
            .unwrap_or(e.len());
        let mut state = model.zero_state();
        for t in 0..e.len() {
            let img = &e.images[t * FRAME_BYTES..(t + 1) * FRAME_BYTES];
            let v = model.step(
                &params,
                &mut state,
                img,
                &ckpt.bounds.normalize(&e.joints[t]),
            );
            let near = |pts: &[[f32; 2]], q: [f32; 2]| {
                pts.iter()
                    .map(|&p| point_px_dist(p, q))
                    .fold(f64::INFINITY, f64::min)
            };
            let cube = e.cube_px[t];
            let to_cube = |pts: &[[f32; 2]]| {
                pts.iter()
                    .map(|&p| point_px_dist(p, cube))
                    .fold(f64::INFINITY, f64::min)
            };
            for ph in [&mut all, &mut reach]
                .into_iter()
                .take(if t < closes { 2 } else { 1 })
            {
                ph.bu_cube.add(to_cube(&v.bu_points));
                ph.td_cube.add(to_cube(&v.td_points));
                for &p in &v.td_points {
                    // The TD point in image pixels (the one helper), against BU points.
                    let px = [feat_to_image_px(p[0]), feat_to_image_px(p[1])];
                    ph.td_bu.add(near(&v.bu_points, px));
                }
                let c: f64 = v.query_bu_cos.iter().map(|&c| f64::from(c)).sum::<f64>()
                    / v.query_bu_cos.len().max(1) as f64;
                ph.cos.add(c);
            }
        }
    }
    println!("checkpoint epoch {}", ckpt.epoch);
    for (name, ph) in [("reach phase", &reach), ("all ticks", &all)] {
        println!(
            "{name}: nearest BU point to the cube {}; nearest TD point to the cube {}; \
             TD point to its nearest BU point {}; mean cos(q_A, q_BU) {:.3}",
            ph.bu_cube.show(),
            ph.td_cube.show(),
            ph.td_bu.show(),
            ph.cos.sum / ph.cos.n.max(1) as f64
        );
    }
    Ok(())
}
