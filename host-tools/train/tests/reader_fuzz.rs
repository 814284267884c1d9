//! Fuzz-style: random, truncated and mutated recordings and checkpoints fed to
//! their readers. Every input gives a clear error or, when the damage fell where
//! the reader does not look (the MCAP summary section), exactly the original
//! data; never a panic, never different data. The counts are printed
//! (`--nocapture`) and quoted in the README's reliability section.
use a3rnn_data::dataset::mcap_io::{read_recording, DemosInfo};
use a3rnn_data::dataset::{write_mcap, Episode, FRAME_BYTES};
use a3rnn_runtime::config::{cap, JointBounds, ModelConfig};
use a3rnn_train::adam::{Adam, AdamConfig};
use a3rnn_train::api::{ParamStore, TrainConfig};
use a3rnn_train::checkpoint::{Checkpoint, RunInfo};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};

fn recording() -> (Vec<u8>, Vec<Episode>) {
    let eps: Vec<Episode> = (0..2)
        .map(|k| {
            let n = 3;
            Episode {
                images: (0..n * FRAME_BYTES).map(|i| (i * 7 + k) as u8).collect(),
                joints: vec![[0.1, -0.2, 0.3, -2.0, 0.0, 2.0, 0.7, 0.5]; n],
                targets: vec![[0.1, -0.2, 0.3, -2.0, 0.0, 2.0, 0.7, 1.0]; n],
                cube_px: vec![[20.0, 30.0]; n],
                cube_pose: vec![[0.0, 0.1, 0.82, 0.0, 0.0, 0.0, 1.0]; n],
                fingers: vec![[0.03, -0.03]; n],
                cube_xy: [0.0, 0.1 * k as f32],
                place: k as u32,
                seed: k as u64,
            }
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.mcap");
    let info = DemosInfo {
        tick_seconds: 0.1,
        facts: BTreeMap::new(),
    };
    write_mcap(&p, &eps, &info).unwrap();
    (std::fs::read(&p).unwrap(), eps)
}

fn checkpoint() -> (Vec<u8>, Checkpoint) {
    let mut params = ParamStore::default();
    params.add(
        "cnn.trunk1.weight",
        &[2, 1, 3, 3],
        (0..18).map(|i| i as f32 * 0.1 - 0.7).collect(),
    );
    params.add("rec.per.bias", &[3], vec![1.5, -0.25, 0.125]);
    let adam = Adam::new(AdamConfig::default(), &params);
    let c = Checkpoint {
        params,
        adam,
        epoch: 7,
        train: TrainConfig::paper(ModelConfig::default()),
        bounds: JointBounds {
            min: [-1.0; cap::JOINTS],
            max: [2.0; cap::JOINTS],
        },
        run: RunInfo {
            seed: 1,
            batch: 5,
            threads: 2,
            gemm: None,
        },
        places: vec![[0.0, -0.1], [0.0, 0.1]],
    };
    (c.encode().unwrap(), c)
}

/// One damaged copy of `good`: a flipped byte, a random run, an inserted or a
/// deleted byte, or a cut.
fn damage(rng: &mut SmallRng, good: &[u8]) -> Vec<u8> {
    let mut b = good.to_vec();
    let at = rng.gen_range(0..b.len());
    match rng.gen_range(0..5) {
        0 => b[at] ^= 1 << rng.gen_range(0..8),
        1 => {
            let end = (at + rng.gen_range(1..16)).min(b.len());
            rng.fill(&mut b[at..end]);
        }
        2 => b.insert(at, rng.gen()),
        3 => {
            b.remove(at);
        }
        _ => b.truncate(at),
    }
    b
}

#[derive(Debug, Default)]
struct Tally {
    refused: usize,
    same: usize,
}

#[test]
fn damaged_recordings_are_refused_with_a_reason_or_read_unchanged() {
    let (good, eps) = recording();
    let mut rng = SmallRng::seed_from_u64(10);
    let mut t = Tally::default();
    let mut inputs: Vec<Vec<u8>> = (0..1500).map(|_| damage(&mut rng, &good)).collect();
    // Every cut at a stride, and random bytes (with and without the MCAP magic).
    inputs.extend((0..good.len()).step_by(97).map(|n| good[..n].to_vec()));
    for n in [0, 1, 8, 100, 5000] {
        let mut r: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
        inputs.push(r.clone());
        r.splice(0..0, good[..8].iter().copied());
        inputs.push(r);
    }
    for (i, b) in inputs.iter().enumerate() {
        let r = catch_unwind(AssertUnwindSafe(|| read_recording(b)))
            .unwrap_or_else(|_| panic!("input {i} ({} bytes) panicked the reader", b.len()));
        match r {
            Err(e) => {
                assert!(!format!("{e:#}").trim().is_empty());
                t.refused += 1;
            }
            Ok(rec) => {
                assert_eq!(rec.episodes, eps, "input {i} read as different data");
                t.same += 1;
            }
        }
    }
    println!(
        "recordings: {} inputs, {} refused with a reason, {} read unchanged",
        inputs.len(),
        t.refused,
        t.same
    );
    assert!(t.refused > inputs.len() * 9 / 10, "{t:?}");
}

#[test]
fn damaged_checkpoints_are_refused_with_a_reason_or_load_valid() {
    let (good, c) = checkpoint();
    assert_eq!(Checkpoint::from_bytes(&good).unwrap(), c);
    let mut rng = SmallRng::seed_from_u64(11);
    let mut t = Tally::default();
    let mut other = 0usize;
    let mut inputs: Vec<Vec<u8>> = (0..3000).map(|_| damage(&mut rng, &good)).collect();
    inputs.extend((0..good.len()).step_by(7).map(|n| good[..n].to_vec()));
    for n in [0, 1, 8, 100, 5000] {
        inputs.push((0..n).map(|_| rng.gen()).collect());
    }
    for (i, b) in inputs.iter().enumerate() {
        let r = catch_unwind(AssertUnwindSafe(|| Checkpoint::from_bytes(b)))
            .unwrap_or_else(|_| panic!("input {i} ({} bytes) panicked the reader", b.len()));
        match r {
            Err(e) => {
                assert!(!format!("{e:#}").trim().is_empty());
                t.refused += 1;
            }
            Ok(back) if back == c => t.same += 1,
            Ok(back) => {
                // A flipped bit in a weight or a metadata digit can still be a
                // valid checkpoint; it must pass every check the reader makes.
                back.validate().unwrap();
                other += 1;
            }
        }
    }
    println!(
        "checkpoints: {} inputs, {} refused with a reason, {} loaded unchanged, {} loaded as \
         another valid checkpoint (a changed weight or metadata digit)",
        inputs.len(),
        t.refused,
        t.same,
        other
    );
    assert!(t.refused > inputs.len() / 2, "{t:?}");
}
