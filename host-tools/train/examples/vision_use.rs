//! Does a trained model use what it sees? Teacher-forced over each episode of
//! the dataset, once with its own frames and once with the frames of an
//! episode at another cube place; prints the joint MSE of both (normalised)
//! over the first `K` ticks and over all ticks. Equal errors mean the joint
//! prediction ignores the image.
//!
//! `cargo run --release -p a3rnn-train --example vision_use -- CKPT DEMOS [K]`
use a3rnn_data::dataset::{Dataset, FRAME_BYTES};
use a3rnn_runtime::coords::image_px_to_feat;
use a3rnn_train::api::Trainable;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::A3Model;
use anyhow::Context;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let ckpt = Checkpoint::load(a.get(1).context("CKPT")?.as_ref())?;
    let ds = Dataset::load_mcap(a.get(2).context("DEMOS")?)?;
    let k: usize = a.get(3).map_or(Ok(20), |s| s.parse())?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let bounds = &ckpt.bounds;
    let mut sums = [[0.0f64; 2]; 2];
    let mut counts = [0usize; 2];
    for e in &ds.episodes {
        let other = ds
            .episodes
            .iter()
            .find(|o| o.place != e.place)
            .context("one place only")?;
        for (v, frames) in [&e.images, &other.images].into_iter().enumerate() {
            let mut state = model.zero_state();
            for t in 0..e.joints.len() - 1 {
                let img = &frames[t * FRAME_BYTES..(t + 1) * FRAME_BYTES];
                let view = model.step(&params, &mut state, img, &bounds.normalize(&e.joints[t]));
                let y = bounds.normalize(&e.joints[t + 1]);
                let se: f64 = (0..8)
                    .map(|i| ((view.joints_next[i] - y[i]) as f64).powi(2))
                    .sum::<f64>()
                    / 8.0;
                sums[v][1] += se;
                if t < k {
                    sums[v][0] += se;
                }
            }
        }
        counts[0] += k;
        counts[1] += e.joints.len() - 1;
    }
    // Do the attention points at tick 0 tell the place? Per point coordinate,
    // the spread of the place means against the spread within a place.
    let mut pts: Vec<(u32, Vec<f32>)> = Vec::new();
    // Per BU channel: the mean share of its tick-0 map within one feature cell
    // of the cube (a uniform map puts 9/1024 there).
    let mut on_cube: Vec<f64> = Vec::new();
    for e in &ds.episodes {
        let mut state = model.zero_state();
        let v = model.step(
            &params,
            &mut state,
            &e.images[..FRAME_BYTES],
            &bounds.normalize(&e.joints[0]),
        );
        let nbu = v.bu_points.len();
        if let Some(hw) = v.bu_maps.len().checked_div(nbu) {
            let side = (hw as f64).sqrt() as usize;
            on_cube.resize(nbu, 0.0);
            let to_cell = |px: f32| (image_px_to_feat(px) * (side - 1) as f32).round() as i64;
            let (cx, cy) = (to_cell(e.cube_px[0][0]), to_cell(e.cube_px[0][1]));
            for (n, map) in v.bu_maps.chunks_exact(hw).enumerate() {
                for (i, &m) in map.iter().enumerate() {
                    let (x, y) = ((i % side) as i64, (i / side) as i64);
                    if (x - cx).abs() <= 1 && (y - cy).abs() <= 1 {
                        on_cube[n] += m as f64 / ds.episodes.len() as f64;
                    }
                }
            }
        }
        let flat = v
            .td_points
            .iter()
            .chain(&v.bu_points)
            .flat_map(|p| [p[0], p[1]])
            .collect();
        pts.push((e.place, flat));
    }
    let dims = pts[0].1.len();
    let mut places: Vec<u32> = pts.iter().map(|p| p.0).collect();
    places.sort_unstable();
    places.dedup();
    let mut best = (0.0f32, 0usize);
    let mut best_means = Vec::new();
    for k in 0..dims {
        let mean = |pl: u32| {
            let v: Vec<f32> = pts.iter().filter(|p| p.0 == pl).map(|p| p.1[k]).collect();
            v.iter().sum::<f32>() / v.len() as f32
        };
        let means: Vec<f32> = places.iter().map(|&pl| mean(pl)).collect();
        let between = means.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b))
            - means.iter().fold(f32::INFINITY, |a, &b| a.min(b));
        let within = pts
            .iter()
            .map(|p| (p.1[k] - means[places.iter().position(|&q| q == p.0).unwrap()]).abs())
            .fold(0.0f32, f32::max);
        let score = between / (within + 1e-3);
        if score > best.0 {
            best = (score, k);
            best_means = means;
        }
    }
    let ntd = 2 * pts[0].1.len().min(8) / 2;
    println!(
        "tick-0 point coordinate that best tells the place: #{} ({}), between-place range / within-place range = {:.2}",
        best.1,
        if best.1 < ntd { "TD" } else { "BU" },
        best.0
    );
    println!("  its mean per place: {best_means:.3?}");
    let cube: Vec<[f32; 2]> = places
        .iter()
        .map(|&pl| {
            ds.episodes
                .iter()
                .find(|e| e.place == pl)
                .map_or([0.0; 2], |e| e.cube_px[0])
        })
        .collect();
    println!("  the cube's pixel (x, y) at tick 0 per place: {cube:.1?}");
    if let Some((n, m)) = on_cube.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)) {
        println!(
            "  BU map mass within 1 cell of the cube at tick 0: best channel {n} {m:.3} (uniform {:.4})",
            9.0 / 1024.0
        );
    }
    for (v, name) in ["own frames", "other place's frames"].iter().enumerate() {
        println!(
            "{name:>22}: joint MSE first {k} ticks {:.3e}, all ticks {:.3e}",
            sums[v][0] / counts[0] as f64,
            sums[v][1] / counts[1] as f64
        );
    }
    Ok(())
}
