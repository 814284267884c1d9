//! Criterion bench of the whole fixed-point step on the committed default
//! model (`models/default/model.a3b`, the blob `scripts/run.sh` flashes): one
//! tick at a time on one core, state carried across ticks, as the firmware
//! runs it. Throughput is in MACs (the plan's count per tick), so criterion
//! prints MAC/s beside the time per tick.
//!
//! Run: `cargo bench -p a3rnn-runtime --bench step`.

use std::hint::black_box;

use a3rnn_runtime::blob::Blob;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::step::{self, Observation, Plan, Scratch, State, FRAME_BYTES};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::{rngs::SmallRng, Rng, SeedableRng};

fn bench_step(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.a3b");
    let bytes = std::fs::read(path).expect("models/default/model.a3b");
    // The blob is read in place as typed slices: hold it 8-byte aligned.
    let mut words = vec![0u64; bytes.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    let blob = Blob::parse(&bytemuck::cast_slice::<u64, u8>(&words)[..bytes.len()]).expect("blob");
    let plan = Plan::new(&blob).expect("plan");
    let mut rng = SmallRng::seed_from_u64(3);
    // Eight camera frames of noise: the step's cost does not depend on content.
    let frames: Vec<Vec<u8>> = (0..8)
        .map(|_| (0..FRAME_BYTES).map(|_| rng.gen()).collect())
        .collect();
    let (mut state, mut scratch) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut k = 0usize;
    let mut g = c.benchmark_group("step");
    g.throughput(Throughput::Elements(plan.macs() as u64));
    g.bench_function("default_model_tick", |b| {
        b.iter(|| {
            k += 1;
            let obs = Observation {
                image: &frames[k % frames.len()],
                joints: [0; cap::JOINTS],
            };
            black_box(step::step(&plan, &mut state, &mut scratch, black_box(&obs)))
        })
    });
    g.finish();
    println!("default model: {} MAC per tick", plan.macs());
}

criterion_group!(benches, bench_step);
criterion_main!(benches);
