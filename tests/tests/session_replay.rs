//! Bit-exact replay of a committed session (`tests/fixtures/session-default.mcap`,
//! recorded by `a3 verify --record` with the committed default model
//! `models/default/model.a3b` driving the simulated Panda): a fresh firmware
//! process fed the recorded observations answers every recorded command bit
//! for bit. And the check can fail: one changed weight byte makes the replay
//! fail at the tick where the in-process firmware on that blob first decides
//! differently, and a tampered recorded command is named by tick and field.
//! The same session replays bit-exactly on the Cortex-M7 build under QEMU
//! (`a3 replay --target qemu-m7`): host and microcontroller decide the same bits.
use a3rnn_loop::link::{LinkOptions, Target};
use a3rnn_loop::replay::{first_difference, replay};
use a3rnn_loop::session::{self, Session};
use a3rnn_runtime::step::{Scratch, State};
use a3rnn_tests::{
    decided, firmware_binary, flash_image, m7_elf, repo, with_changed_byte, InProcess,
};
use std::path::PathBuf;
use std::time::Duration;

fn fixture() -> Session {
    session::load(&repo().join("tests/fixtures/session-default.mcap")).unwrap()
}

fn default_blob() -> Vec<u8> {
    std::fs::read(repo().join("models/default/model.a3b")).unwrap()
}

fn opts() -> LinkOptions {
    LinkOptions {
        program: Some(firmware_binary()),
        timeout: Duration::from_secs(120),
        ..LinkOptions::default()
    }
}

fn image_file(tag: &str, blob: &[u8]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::Builder::new().prefix(tag).tempdir().unwrap();
    let p = dir.path().join("flash.bin");
    std::fs::write(&p, flash_image(blob)).unwrap();
    (dir, p)
}

/// (episode, tick) of the first command the in-process firmware on `blob`
/// decides differently from the recording.
fn first_in_process_divergence(s: &Session, blob: &[u8]) -> Option<(u32, u32)> {
    let image = flash_image(blob);
    let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut fw = InProcess::boot(&image, &mut st, &mut sc);
    for ep in &s.episodes {
        fw.reset();
        for t in &ep.ticks {
            let c = fw.observe(t.command.tick, &t.image, t.joints);
            if decided(&c) != decided(&t.command) {
                return Some((ep.record.episode, t.command.tick));
            }
        }
    }
    None
}

#[test]
fn the_committed_session_replays_bit_exactly_on_the_committed_model() {
    let s = fixture();
    assert!(s.ticks() >= 8, "the fixture is a real session");
    let (_dir, image) = image_file("a3-replay", &default_blob());
    let r = replay(&s, &image, &opts(), || {}).unwrap();
    assert!(
        r.same_blob,
        "the fixture was recorded with the committed blob"
    );
    assert_eq!(r.first_divergence, None);
    assert_eq!((r.ticks, r.identical), (s.ticks(), s.ticks()));
    // The recording is of a model that moves and looks: not a hold.
    let cmds: Vec<_> = s.episodes[0].ticks.iter().map(|t| t.command).collect();
    assert!(cmds
        .windows(2)
        .any(|w| w[0].joint_targets != w[1].joint_targets));
    assert!(cmds.iter().all(|c| c.n_td > 0 && c.n_bu > 0));
}

#[test]
fn a_changed_weight_byte_fails_the_replay_at_the_tick_it_first_changes() {
    let s = fixture();
    let blob = default_blob();
    // A byte in the middle of the blob lies in the CNN's weights (most of the blob).
    let bad = with_changed_byte(&blob, blob.len() / 2, 97);
    let want = first_in_process_divergence(&s, &bad).expect("the changed weight changes a command");
    let (_dir, image) = image_file("a3-replay-bad", &bad);
    let r = replay(&s, &image, &opts(), || {}).unwrap();
    assert!(!r.same_blob);
    let d = r.first_divergence.expect("the replay must fail");
    assert_eq!((d.episode, d.tick), want, "{d:?}");
    assert_eq!(r.identical, r.ticks - 1);
    eprintln!(
        "changed weight byte: replay fails at episode {}, tick {}, field {}",
        d.episode, d.tick, d.field
    );
}

#[test]
fn a_session_with_no_ticks_is_refused_not_replayed() {
    let mut s = fixture();
    for ep in &mut s.episodes {
        ep.ticks.clear();
    }
    let (_dir, image) = image_file("a3-replay-empty", &default_blob());
    let err = replay(&s, &image, &opts(), || {}).unwrap_err().to_string();
    assert!(err.contains("no ticks"), "{err}");
}

#[test]
fn a_tampered_recorded_command_is_named_by_tick_and_field() {
    let mut s = fixture();
    let k = s.episodes[0].ticks.len() / 2;
    let t = &mut s.episodes[0].ticks[k];
    t.command.joint_targets[3] += 1;
    let tick = t.command.tick;
    let (_dir, image) = image_file("a3-replay-tamper", &default_blob());
    let r = replay(&s, &image, &opts(), || {}).unwrap();
    let d = r.first_divergence.expect("the replay must fail");
    assert_eq!(
        (d.episode, d.tick, d.field.as_str()),
        (0, tick, "joint_targets")
    );
    assert_eq!(r.identical, k);
    // The comparison ignores the cost alone.
    let mut c = s.episodes[0].ticks[0].command;
    c.tick_cost ^= 1;
    assert_eq!(first_difference(&s.episodes[0].ticks[0].command, &c), None);
}

#[test]
fn the_committed_session_replays_bit_exactly_on_the_cortex_m7_under_qemu() {
    let s = fixture();
    assert_eq!(s.info.target, "host", "recorded with the host firmware-sim");
    let (_dir, image) = image_file("a3-replay-m7", &default_blob());
    let opts = LinkOptions {
        program: Some(m7_elf()),
        target: Target::QemuM7,
        timeout: Duration::from_secs(120),
        ..LinkOptions::default()
    };
    let r = replay(&s, &image, &opts, || {}).unwrap();
    assert!(r.same_blob);
    assert_eq!(r.first_divergence, None);
    assert_eq!(r.identical, s.ticks());
}
