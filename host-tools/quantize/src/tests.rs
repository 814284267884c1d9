//! The quantizer and the fixed-point step on small trained models: fidelity
//! within stated bounds for every variant, bit-identical repeats, and a step
//! that never panics on any observation.
use super::report::{fidelity, raw_joints};
use super::*;
use a3rnn_data::blob_writer::{write_blob, AlignedBlob};
use a3rnn_data::dataset::{compute_bounds, Dataset};
use a3rnn_runtime::config::Variant;
use a3rnn_runtime::step::{self, Observation, Plan, Scratch, State};
use a3rnn_train::adam::AdamConfig;
use a3rnn_train::api::TrainConfig;
use a3rnn_train::model::{synthetic_episodes, tiny_config as tiny};
use a3rnn_train::trainer::{train, TrainOptions};
use proptest::prelude::*;

/// The image side of [`tiny`].
const IMG: usize = 16;

struct Trained {
    model: A3Model,
    params: ParamStore,
    data: Dataset,
    ckpt: a3rnn_train::checkpoint::Checkpoint,
}

/// A tiny model trained for a few epochs on synthetic sequences (so its maps
/// and states are not those of a random initialisation).
fn trained(variant: Variant, blind_ticks: usize) -> Trained {
    let episodes = synthetic_episodes(IMG, 24, 5, 11);
    let data = Dataset {
        bounds: compute_bounds(&episodes),
        episodes,
    };
    let mut cfg = TrainConfig::paper(tiny(variant));
    cfg.blind_ticks = blind_ticks;
    cfg.blind_frames = blind_ticks > 0;
    let mut model = A3Model::new(cfg.model, false);
    model.threads = 1;
    let dir = tempfile::tempdir().unwrap();
    let opts = TrainOptions {
        epochs: 25,
        batch: 5,
        seed: 5,
        threads: 1,
        ckpt_every: 0,
        snapshots: None,
        out_dir: dir.path().to_path_buf(),
        adam: AdamConfig {
            lr: 1e-2,
            ..Default::default()
        },
        resume: None,
        init_from: None,
        progress: false,
        force: false,
    };
    let out = train(&model, &data, &cfg, &opts).unwrap();
    let ckpt = a3rnn_train::checkpoint::Checkpoint::load(
        &dir.path().join(a3rnn_train::trainer::CKPT_NAME),
    )
    .unwrap();
    model.blind_ticks = blind_ticks;
    model.blind_frames = blind_ticks > 0;
    Trained {
        model,
        params: out.params,
        data,
        ckpt,
    }
}

fn quantize(t: &Trained) -> Vec<u8> {
    let calib: Vec<&Episode> = t.data.episodes[..4].iter().collect();
    let cal = calibrate(&t.model, &t.params, &t.data.bounds, &calib, || {});
    let fmt = choose_formats(&t.model, &cal).unwrap();
    let spec = build_spec(&t.model, &t.params, &t.data.bounds, &fmt).unwrap();
    write_blob(&spec).unwrap()
}

#[test]
fn fixed_step_tracks_the_f32_step_over_whole_held_out_sequences_for_every_variant() {
    for v in Variant::ALL {
        let t = trained(v, 0);
        let bytes = quantize(&t);
        let blob = AlignedBlob::from_bytes(&bytes);
        let parsed = blob.parse().unwrap();
        let held = [&t.data.episodes[4]];
        let f = fidelity(&t.model, &t.params, &t.data.bounds, &parsed, &held, || {}).unwrap();
        eprintln!(
            "{v:?}: worst joint {:.3} % of range, TD {:.3} px (max {:.2}), BU {:.3} px, min SQNR {:.1} dB, {} saturations",
            f.worst_joint_pct(),
            f.td_point_err_px,
            f.td_point_max_px,
            f.bu_point_err_px,
            f.min_sqnr_db(),
            f.saturations
        );
        assert_eq!(f.ticks, 24);
        assert!(
            f.acts.len() > 10,
            "{v:?}: only {} points compared",
            f.acts.len()
        );
        assert!(
            f.worst_joint_pct() < 2.0,
            "{v:?}: joint RMSE {:?}",
            f.joint_rmse_pct
        );
        // The goal for the points, 0.5 px mean (the int16 BU head
        // holds the BU points to ≤ 0.14 px on these models).
        assert!(
            f.td_point_err_px < 0.5,
            "{v:?}: TD {} px",
            f.td_point_err_px
        );
        assert!(
            f.bu_point_err_px < 0.5,
            "{v:?}: BU {} px",
            f.bu_point_err_px
        );
    }
}

#[test]
fn blind_ticks_and_held_frames_are_honoured_like_the_f32_step() {
    let t = trained(Variant::A3rnn, 6);
    let bytes = quantize(&t);
    let blob = AlignedBlob::from_bytes(&bytes);
    let parsed = blob.parse().unwrap();
    let plan = Plan::new(&parsed).unwrap();
    assert_eq!((plan.blind_ticks(), plan.blind_frames()), (6, true));
    let held = [&t.data.episodes[4]];
    let f = fidelity(&t.model, &t.params, &t.data.bounds, &parsed, &held, || {}).unwrap();
    eprintln!(
        "blind 6: worst joint {:.3} %, TD {:.3} px",
        f.worst_joint_pct(),
        f.td_point_err_px
    );
    assert!(f.worst_joint_pct() < 2.0, "{:?}", f.joint_rmse_pct);
}

#[test]
fn the_same_blob_and_observations_give_the_same_bits_twice() {
    let t = trained(Variant::A3rnn, 0);
    let bytes = quantize(&t);
    let blob = AlignedBlob::from_bytes(&bytes);
    let parsed = blob.parse().unwrap();
    let plan = Plan::new(&parsed).unwrap();
    let e = &t.data.episodes[4];
    let run = || {
        let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
        (0..e.len())
            .map(|k| {
                let obs = Observation {
                    image: frame(e, k, IMG),
                    joints: raw_joints(&e.joints[k]),
                };
                step::step(&plan, &mut st, &mut sc, &obs)
            })
            .collect::<Vec<_>>()
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b);
    // And the commands move: the check compares something.
    assert!(a.windows(2).any(|w| w[0].joints != w[1].joints));
}

#[test]
fn a_wrong_sized_image_is_refused_without_touching_the_state() {
    let t = trained(Variant::A2rnn, 0);
    let bytes = quantize(&t);
    let blob = AlignedBlob::from_bytes(&bytes);
    let parsed = blob.parse().unwrap();
    let plan = Plan::new(&parsed).unwrap();
    let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
    let obs = Observation {
        image: &[0u8; 10],
        joints: [7; 8],
    };
    let c = step::step(&plan, &mut st, &mut sc, &obs);
    assert_eq!(c.status, step::status::BAD_IMAGE);
    assert_eq!(c.joints, [7; 8]);
    assert_eq!(*st, State::default());
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]
    #[test]
    fn step_never_panics_on_any_image_or_joints(
        seed in any::<u64>(),
        fill in prop_oneof![Just(0u8), Just(255u8), any::<u8>()],
        random_image in any::<bool>(),
        joints in prop::array::uniform8(prop_oneof![Just(i32::MIN), Just(i32::MAX), Just(0), any::<i32>()]),
        ticks in 1usize..6,
    ) {
        use rand::{Rng, SeedableRng};
        thread_local! {
            static BLOB: Vec<u8> = quantize(&trained(Variant::V4, 3));
        }
        BLOB.with(|bytes| {
            let blob = AlignedBlob::from_bytes(bytes);
            let parsed = blob.parse().unwrap();
            let plan = Plan::new(&parsed).unwrap();
            let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
            let image: Vec<u8> = (0..IMG * IMG * 3)
                .map(|_| if random_image { rng.gen() } else { fill })
                .collect();
            let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
            for _ in 0..ticks {
                let c = step::step(&plan, &mut st, &mut sc, &Observation { image: &image, joints });
                prop_assert!(c.n_td as usize <= 4);
            }
            Ok(())
        })?;
    }
}

#[test]
fn a_blob_is_matched_to_its_checkpoint_and_another_models_blob_is_named_by_its_differences() {
    let t = trained(Variant::V1, 0);
    let bytes = quantize(&t);
    let blob = AlignedBlob::from_bytes(&bytes);
    let b = blob.parse().unwrap();
    assert_eq!(t.ckpt.blob_differences(&b), Vec::<String>::new());
    t.ckpt.ensure_blob_matches(&b, "the blob").unwrap();
    // Another recipe and other bounds: each difference is named.
    let mut other = t.ckpt.clone();
    other.bounds.max[2] += 0.125;
    other.train.blind_ticks = 7;
    let d = other.blob_differences(&b);
    assert_eq!(d.len(), 2, "{d:?}");
    assert!(d[0].starts_with("joint 2 bounds"), "{d:?}");
    assert!(d[1].starts_with("recipe"), "{d:?}");
    let err = other
        .ensure_blob_matches(&b, "--blob x.a3b")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("--blob x.a3b was not quantized from this checkpoint"),
        "{err}"
    );
    // Another variant's blob.
    let a2 = trained(Variant::A2rnn, 0);
    let b2_bytes = quantize(&a2);
    let b2 = AlignedBlob::from_bytes(&b2_bytes);
    let d = t.ckpt.blob_differences(&b2.parse().unwrap());
    assert!(d.iter().any(|l| l.starts_with("variant")), "{d:?}");
}

#[test]
fn inspect_reports_the_steps_macs_and_ram_for_a_quantized_blob() {
    let t = trained(Variant::V1, 0);
    let bytes = quantize(&t);
    let blob = AlignedBlob::from_bytes(&bytes);
    let v: serde_json::Value =
        serde_json::from_str(&crate::inspect::render(blob.bytes(), true).unwrap()).unwrap();
    let plan = Plan::new(&blob.parse().unwrap()).unwrap();
    assert_eq!(v["step"]["plannable"], serde_json::json!(true));
    assert_eq!(v["step"]["macs_per_tick"], serde_json::json!(plan.macs()));
    assert_eq!(
        v["step"]["ram_bytes"],
        serde_json::json!(step::STATE_BYTES + step::SCRATCH_BYTES)
    );
    let text = crate::inspect::render(blob.bytes(), false).unwrap();
    assert!(text.contains("MAC per tick"), "{text}");
}
