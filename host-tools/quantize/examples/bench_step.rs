//! Host cost of the fixed-point step of the default-size model: one core, one
//! tick at a time, state carried (the figure the README quotes).
//!
//! `cargo run --release -p a3rnn-quantize --example bench_step [TICKS]`
//!
//! The model is the default config (64×64 image, ~20 M MAC per tick) at its
//! seeded initialisation, calibrated and quantized by `a3 quantize`'s own code
//! on synthetic sequences: the step's cost does not depend on the weights'
//! values. Prints MACs per tick, the time per tick (min / median / mean) and
//! MAC/s.
use a3rnn_data::blob_writer::{write_blob, AlignedBlob};
use a3rnn_data::dataset::compute_bounds;
use a3rnn_quantize::report::raw_joints;
use a3rnn_quantize::{build_spec, calibrate, choose_formats, frame};
use a3rnn_runtime::config::ModelConfig;
use a3rnn_runtime::step::{self, Observation, Plan, Scratch, State};
use a3rnn_train::api::Trainable;
use a3rnn_train::model::{synthetic_episodes, A3Model};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let ticks: usize = std::env::args().nth(1).map_or(Ok(400), |s| s.parse())?;
    let cfg = ModelConfig::default();
    let model = A3Model::new(cfg, false);
    let params = model.init(0);
    let eps = synthetic_episodes(64, 40, 3, 1);
    let bounds = compute_bounds(&eps);
    let refs: Vec<_> = eps.iter().collect();
    let cal = calibrate(&model, &params, &bounds, &refs[..2], || {});
    let fmt = choose_formats(&model, &cal)?;
    let bytes = write_blob(&build_spec(&model, &params, &bounds, &fmt)?)?;
    let blob = AlignedBlob::from_bytes(&bytes);
    let parsed = blob.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    let plan = Plan::new(&parsed).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
    let e = &eps[2];
    let mut times = Vec::with_capacity(ticks);
    for k in 0..ticks {
        let t = k % e.len();
        if t == 0 {
            *st = State::default();
        }
        let obs = Observation {
            image: frame(e, t, 64),
            joints: raw_joints(&e.joints[t]),
        };
        let t0 = Instant::now();
        let c = step::step(&plan, &mut st, &mut sc, &obs);
        times.push(t0.elapsed().as_secs_f64());
        std::hint::black_box(c);
    }
    times.sort_by(f64::total_cmp);
    let macs = plan.macs();
    let median = times[times.len() / 2];
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "fixed-point step, default model: {macs} MAC per tick; {} ticks: min {:.3} ms, median {:.3} ms, mean {:.3} ms; {:.2} GMAC/s at the median",
        times.len(),
        times[0] * 1e3,
        median * 1e3,
        mean * 1e3,
        macs as f64 / median / 1e9
    );
    println!(
        "blob {} B; RAM State {} B + Scratch {} B = {} B",
        bytes.len(),
        step::STATE_BYTES,
        step::SCRATCH_BYTES,
        step::STATE_BYTES + step::SCRATCH_BYTES
    );
    Ok(())
}
