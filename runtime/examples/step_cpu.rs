//! CPU time of the whole fixed-point step on the committed default model, per
//! tick: the thread's CPU clock (`CLOCK_THREAD_CPUTIME_ID`), so other
//! processes sharing the cores do not inflate the figure the way they inflate
//! wall-clock benches (they still share the caches). State carried across ticks, one core.
//!
//! `cargo run --release -p a3rnn-runtime --example step_cpu [TICKS]`
//! (default 200). Prints min / median / mean per tick and MAC/s at the median.

use a3rnn_runtime::blob::Blob;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::step::{self, Observation, Plan, Scratch, State, FRAME_BYTES};
use rand::{rngs::SmallRng, Rng, SeedableRng};

/// CPU nanoseconds of this thread so far.
fn cpu_ns() -> u64 {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid, writable timespec for the call's duration.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

fn main() {
    let ticks: usize = std::env::args()
        .nth(1)
        .map_or(200, |s| s.parse().expect("TICKS"));
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.a3b");
    let bytes = std::fs::read(path).expect("models/default/model.a3b");
    // The blob is read in place as typed slices: hold it 8-byte aligned.
    let mut words = vec![0u64; bytes.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    let blob = Blob::parse(&bytemuck::cast_slice::<u64, u8>(&words)[..bytes.len()]).expect("blob");
    let plan = Plan::new(&blob).expect("plan");
    let mut rng = SmallRng::seed_from_u64(3);
    let frames: Vec<Vec<u8>> = (0..8)
        .map(|_| (0..FRAME_BYTES).map(|_| rng.gen()).collect())
        .collect();
    let (mut state, mut scratch) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut times = Vec::with_capacity(ticks);
    for k in 0..ticks + 5 {
        let obs = Observation {
            image: &frames[k % frames.len()],
            joints: [0; cap::JOINTS],
        };
        let t0 = cpu_ns();
        std::hint::black_box(step::step(&plan, &mut state, &mut scratch, &obs));
        let dt = cpu_ns() - t0;
        // The first ticks warm the caches (and probe the CPU's features).
        if k >= 5 {
            times.push(dt as f64 * 1e-9);
        }
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    println!(
        "step, default model: {} MAC per tick; {} ticks, CPU time per tick: min {:.3} ms, median {:.3} ms, mean {:.3} ms; {:.2} GMAC/s at the median",
        plan.macs(),
        times.len(),
        times[0] * 1e3,
        median * 1e3,
        mean * 1e3,
        plan.macs() as f64 / median * 1e-9
    );
}
