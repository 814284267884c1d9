//! The firmware process runs the fixed-point model: every command that comes
//! back over the byte link is bit-identical to the same firmware logic run in
//! this process on the same frames (targets, gripper, points, status,
//! counters; the tick cost, wall time, is the one field that may differ), and
//! a changed weight byte makes them differ — so the comparison can fail.
use a3rnn_firmware_sim::link::Command;
use a3rnn_loop::link::{FirmwareLink, LinkOptions};
use a3rnn_quantize::quantize_initialised;
use a3rnn_quantize::report::raw_joints;
use a3rnn_runtime::config::ModelConfig;
use a3rnn_runtime::step::{Scratch, State};
use a3rnn_tests::{decided, firmware_binary, flash_image, with_changed_byte, InProcess};
use a3rnn_train::model::synthetic_episodes;
use std::time::Duration;

/// Run `frames` through the in-process firmware, returning each command.
fn in_process(image: &[u8], frames: &[(Vec<u8>, [i32; 8])]) -> Vec<Command> {
    let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut fw = InProcess::boot(image, &mut st, &mut sc);
    frames
        .iter()
        .enumerate()
        .map(|(k, (img, joints))| fw.observe(k as u32 + 1, img, *joints))
        .collect()
}

#[test]
fn the_firmware_process_runs_the_model_and_its_commands_equal_the_in_process_firmware() {
    // 12 ticks: the dev-profile binary runs the unoptimised step.
    let eps = synthetic_episodes(64, 12, 3, 9);
    let refs: Vec<_> = eps.iter().collect();
    let blob = quantize_initialised(ModelConfig::default(), 3, &refs[..2]).unwrap();
    let image = flash_image(&blob);
    let e = &eps[2];
    let frames: Vec<(Vec<u8>, [i32; 8])> = (0..e.len())
        .map(|t| (e.frame(t).to_vec(), raw_joints(&e.joints[t])))
        .collect();
    let want = in_process(&image, &frames);

    let dir = std::env::temp_dir().join(format!("a3-fwmodel-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flash.bin");
    std::fs::write(&path, &image).unwrap();
    let opts = LinkOptions {
        program: Some(firmware_binary()),
        timeout: Duration::from_secs(60),
        ..LinkOptions::default()
    };
    let mut link = FirmwareLink::spawn(&path, &opts).unwrap();
    let h = link.hello().unwrap();
    assert!(
        a3rnn_loop::link::boot_line(&h).starts_with("ready"),
        "{h:?}"
    );
    let mut got = Vec::new();
    for (k, (img, j)) in frames.iter().enumerate() {
        got.push(link.observe(k as u32 + 1, img, j).unwrap());
    }
    link.close().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert_eq!(got.len(), want.len());
    for (k, (a, b)) in got.iter().zip(&want).enumerate() {
        assert_eq!(decided(a), decided(b), "tick {k}");
    }
    // The model, not a hold: the targets move and attention points are reported.
    assert!(got.iter().all(|c| c.n_td == 4 && c.n_bu == 16));
    assert!(got
        .windows(2)
        .any(|w| w[0].joint_targets != w[1].joint_targets));
    let costs: Vec<u64> = got.iter().map(|c| c.tick_cost).collect();
    eprintln!(
        "firmware process: {} ticks bit-identical to in-process; wall tick cost min {} / max {} ns",
        got.len(),
        costs.iter().min().unwrap(),
        costs.iter().max().unwrap()
    );

    // One changed weight byte (CRCs made valid again): the commands differ.
    let at = blob.len() / 2;
    let bad = with_changed_byte(&blob, at, 97);
    let other = in_process(&flash_image(&bad), &frames);
    let first = other
        .iter()
        .zip(&want)
        .position(|(a, b)| decided(a) != decided(b));
    eprintln!("a weight byte changed at {at}: first different command at tick {first:?}");
    assert!(first.is_some(), "a changed weight changed no command");
}
