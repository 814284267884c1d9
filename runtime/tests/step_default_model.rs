//! The whole step on the committed default model (`models/default/model.a3b`)
//! gives the commands the portable kernels gave: 60 ticks of seeded noise,
//! black and white frames and random joints, state carried, hashed. The
//! constant was recorded with every kernel portable (below), so every host
//! fast path (the kernels' `x86` backends) is held to the portable bits on the real
//! model's shapes and multipliers. Re-record it whenever `model.a3b` changes
//! (`cargo test -p a3rnn-runtime --test step_default_model -- --nocapture`
//! prints the hash). The refusal of a plan edited after boot is tested in
//! the crate (`step/tests.rs`: a plan's fields are the crate's).
use a3rnn_runtime::blob::Blob;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::step::{self, Observation, Plan, Scratch, State, FRAME_BYTES};
use rand::{rngs::SmallRng, Rng, SeedableRng};

/// FNV-1a over the Debug text of every command (every field, in order).
fn fnv(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h = (*h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
}

/// The committed blob, 8-byte aligned (the blob is read in place as typed
/// slices), and its length in bytes.
fn default_blob() -> (Vec<u64>, usize) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.a3b");
    let bytes = std::fs::read(path).expect("models/default/model.a3b");
    let mut words = vec![0u64; bytes.len().div_ceil(8)];
    bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    (words, bytes.len())
}

#[test]
fn default_model_commands_equal_the_portable_kernels_bits() {
    let (words, len) = default_blob();
    let blob = Blob::parse(&bytemuck::cast_slice::<u64, u8>(&words)[..len]).expect("blob");
    let plan = Plan::new(&blob).expect("plan");
    let mut rng = SmallRng::seed_from_u64(77);
    let (mut state, mut scratch) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for tick in 0..60 {
        // Noise, then flat and extreme frames; joints random within ±3 rad.
        let frame: Vec<u8> = match tick % 10 {
            7 => vec![0; FRAME_BYTES],
            8 => vec![255; FRAME_BYTES],
            _ => (0..FRAME_BYTES).map(|_| rng.gen()).collect(),
        };
        let mut joints = [0i32; cap::JOINTS];
        for j in &mut joints[..7] {
            *j = rng.gen_range(-3_000_000..3_000_000);
        }
        joints[7] = rng.gen_range(0..32768);
        let obs = Observation {
            image: &frame,
            joints,
        };
        let cmd = step::step(&plan, &mut state, &mut scratch, &obs);
        fnv(&mut h, format!("{cmd:?}").as_bytes());
    }
    println!("commands hash {h:#018x}");
    assert_eq!(h, EXPECTED, "commands differ from the portable kernels'");
}

/// Recorded 2026-12-19 (blob v3, the int16 BU head) with the conv dispatch
/// forced to `conv2d_3x3_s8_portable` and the AVX2 pooling off (every kernel
/// portable); the AVX2/SSE2 paths give the same hash.
const EXPECTED: u64 = 0x7a02_8604_9ad8_1b80;
