//! Where are a trained model's TD points, against the cube? Runs `step` over
//! every episode of the dataset (as in training: measured joints, the
//! checkpoint's blind ticks) and prints, per cube place and over all ticks,
//! the distance in image pixels from the *nearest* TD point to the cube's
//! pixel, and the share of ticks whose nearest TD point is within 3 and 5 px.
//! (`losses.csv`'s `td_px_dist` is the mean over every TD point instead.)
//!
//! `cargo run --release -p a3rnn-train --example td_on_cube -- CKPT DEMOS`
use a3rnn_data::dataset::{Dataset, FRAME_BYTES};
use a3rnn_train::api::Trainable;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::{point_px_dist, A3Model};
use anyhow::Context;
use std::collections::BTreeMap;

#[derive(Default)]
struct Tally {
    ticks: usize,
    dist: f64,
    within3: usize,
    within5: usize,
}

impl Tally {
    fn add(&mut self, d: f64) {
        self.ticks += 1;
        self.dist += d;
        self.within3 += (d <= 3.0) as usize;
        self.within5 += (d <= 5.0) as usize;
    }

    fn line(&self, what: &str) -> String {
        let n = self.ticks.max(1) as f64;
        format!(
            "{what}: nearest TD point {:.1} px on average, within 3 px {:.1} %, within 5 px {:.1} % ({} ticks)",
            self.dist / n,
            100.0 * self.within3 as f64 / n,
            100.0 * self.within5 as f64 / n,
            self.ticks
        )
    }
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let ckpt = Checkpoint::load(a.get(1).context("CKPT")?.as_ref())?;
    let ds = Dataset::load_mcap(a.get(2).context("DEMOS")?)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    // Ordered by place index, so the output is stable.
    let mut per_place: BTreeMap<u32, Tally> = BTreeMap::new();
    let mut all = Tally::default();
    for e in &ds.episodes {
        let mut state = model.zero_state();
        let place = per_place.entry(e.place).or_default();
        for t in 0..e.joints.len() {
            let img = &e.images[t * FRAME_BYTES..(t + 1) * FRAME_BYTES];
            let view = model.step(
                &params,
                &mut state,
                img,
                &ckpt.bounds.normalize(&e.joints[t]),
            );
            let d = view
                .td_points
                .iter()
                .map(|&p| point_px_dist(p, e.cube_px[t]))
                .fold(f64::INFINITY, f64::min);
            place.add(d);
            all.add(d);
        }
    }
    for (i, t) in &per_place {
        let y = ckpt.places.get(*i as usize).map_or(f32::NAN, |p| p[1]);
        println!("{}", t.line(&format!("place {i} (y = {y:+.2} m)")));
    }
    println!("{}", all.line("all ticks"));
    Ok(())
}
