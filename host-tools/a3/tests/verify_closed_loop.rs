//! `a3 verify` end to end on the committed default model: the firmware process
//! drives the simulated Panda for a few ticks with the f32 model beside it, the
//! session it records reads back, and `a3 replay` of that session on a fresh
//! firmware is bit-identical. Needs the simulator venv (`scripts/setup.sh`,
//! `$A3_VENV`), as the test command provides.
use a3::cmd::eval::EpisodeArgs;
use a3::cmd::replay::replay;
use a3::cmd::verify::{verify, VerifyArgs};
use a3rnn_loop::link::LinkOptions;
use a3rnn_loop::session;
use a3rnn_tests::{firmware_binary, flash_image, repo};

#[test]
fn verify_drives_the_plant_with_the_firmware_and_its_session_replays_bit_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let image = dir.path().join("flash.bin");
    let blob = std::fs::read(repo().join("models/default/model.a3b")).unwrap();
    std::fs::write(&image, flash_image(&blob)).unwrap();
    let record = dir.path().join("session.mcap");
    let fw = firmware_binary();
    let ticks = 6;
    let args = VerifyArgs {
        image: image.clone(),
        checkpoint: repo().join("models/default/ckpt.safetensors"),
        episodes: EpisodeArgs {
            episodes: 1,
            held_out_episodes: Some(1),
            ticks,
            repeat: a3rnn_loop::demo::STEPS_PER_TICK,
            seed: 1_000_000,
            places: None,
            grid: None,
            map: Some(dir.path().join("map.png")),
        },
        record: Some(record.clone()),
        frames: Some(dir.path().join("frames")),
        deadline_ms: 100.0,
        target: Default::default(),
        deadline_insns: 48_000_000,
        firmware: Some(fw.clone()),
        json: true,
    };
    let r = verify(&args).unwrap();
    assert_eq!((r.episodes, r.held_out_episodes), (1, 1));
    // The success map: one PNG of the two places' cells.
    let map = std::fs::read(dir.path().join("map.png")).unwrap();
    assert_eq!(&map[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(r.divergence.ticks, 2 * ticks as u64);
    assert_eq!(r.link_faults, 0, "a clean link drops nothing");
    // hello + per episode a reset and its observations.
    assert_eq!(r.faults.accepted, 1 + 2 * (1 + ticks as u32));
    // The quantized controller stays close to its f32 model (issue 11's fidelity).
    assert!(
        r.joint_rmse_vs_f32 < 2.0,
        "fixed vs f32 joint RMSE {} % of range",
        r.joint_rmse_vs_f32
    );
    assert!(r.tick_cost.min > 0 && r.tick_cost.min <= r.tick_cost.max);

    // Five pictures per episode (ticks 0, 1, 2, 3, 5 of 6).
    let pngs = std::fs::read_dir(dir.path().join("frames"))
        .unwrap()
        .count();
    assert_eq!(pngs, 2 * 5);
    let s = session::load(&record).unwrap();
    assert_eq!(s.episodes.len(), 2);
    assert_eq!(s.ticks(), 2 * ticks);
    assert!(s.episodes[1].record.held_out);
    let opts = LinkOptions {
        program: Some(fw),
        ..LinkOptions::default()
    };
    let rep = replay(&s, &image, &opts, || {}).unwrap();
    assert_eq!(rep.first_divergence, None);
    assert_eq!(rep.identical, 2 * ticks);
}
