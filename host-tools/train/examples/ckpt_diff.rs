//! Are two checkpoints the same model? Compares their parameter tensors by
//! name: bit-identical, or the largest absolute difference per tensor that
//! differs. Exit status 1 when any tensor differs.
//!
//! `cargo run --release -p a3rnn-train --example ckpt_diff -- A.safetensors B.safetensors`
use a3rnn_train::checkpoint::Checkpoint;
use anyhow::{ensure, Context};

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let x = Checkpoint::load(a.get(1).context("A")?.as_ref())?;
    let y = Checkpoint::load(a.get(2).context("B")?.as_ref())?;
    ensure!(
        x.params.names == y.params.names,
        "the checkpoints hold different tensors"
    );
    let mut differ = 0;
    for (i, name) in x.params.names.iter().enumerate() {
        let (u, v) = (&x.params.values[i], &y.params.values[i]);
        if u.iter().zip(v).any(|(p, q)| p.to_bits() != q.to_bits()) {
            let d = u
                .iter()
                .zip(v)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max);
            println!("{name}: max |difference| {d:e}");
            differ += 1;
        }
    }
    println!(
        "epochs {} and {}: {differ} of {} tensors differ",
        x.epoch,
        y.epoch,
        x.params.names.len()
    );
    std::process::exit(i32::from(differ > 0));
}
