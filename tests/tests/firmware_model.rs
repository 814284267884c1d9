//! The firmware process runs the fixed-point model: every command that comes
//! back over the byte link is bit-identical to the same firmware logic run in
//! this process on the same frames (targets, gripper, points, status,
//! counters; the tick cost, wall time, is the one field that may differ), and
//! a changed weight byte makes them differ — so the comparison can fail.
use a3rnn_firmware_sim::firmware::{Firmware, NoMeter};
use a3rnn_firmware_sim::flash::{self, FLASH_SIZE};
use a3rnn_firmware_sim::link::{self, decode_fw, Command, Dir, Event, FrameReader, FwMsg, HostMsg};
use a3rnn_firmware_sim::model::{boot_model, StepPolicy};
use a3rnn_host_tools::link::{FirmwareLink, LinkOptions};
use a3rnn_host_tools::quantize::quantize_initialised;
use a3rnn_host_tools::quantize::report::raw_joints;
use a3rnn_host_tools::train::model::synthetic_episodes;
use a3rnn_runtime::config::ModelConfig;
use a3rnn_runtime::step::{Scratch, State};
use std::time::Duration;

fn firmware_binary() -> std::path::PathBuf {
    // This tree's binary, built in this test's target dir and profile (no stale binary).
    let exe = std::env::current_exe().unwrap();
    let profile_dir = exe.parent().and_then(|d| d.parent()).unwrap().to_path_buf();
    let target_dir = profile_dir.parent().unwrap();
    let mut cmd = std::process::Command::new(env!("CARGO"));
    cmd.args([
        "build",
        "-q",
        "-p",
        "a3rnn-firmware-sim",
        "--bin",
        "firmware-sim",
    ])
    .env("CARGO_TARGET_DIR", target_dir);
    if profile_dir.file_name().is_some_and(|n| n == "release") {
        cmd.arg("--release");
    }
    assert!(
        cmd.status().expect("cargo runs").success(),
        "building firmware-sim failed"
    );
    profile_dir.join(format!("firmware-sim{}", std::env::consts::EXE_SUFFIX))
}

/// Run `frames` through the in-process firmware, returning each command.
fn in_process(image: &[u8], frames: &[(Vec<u8>, [i32; 8])]) -> Vec<Command> {
    let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut fw: Firmware<StepPolicy> = boot_model(image, &mut st, &mut sc);
    let mut scratch = vec![0u8; link::HOST_FRAME_MAX];
    let mut frame = vec![0u8; link::HOST_FRAME_MAX];
    let mut out = Vec::new();
    // The hello the host link sends first (it counts as an accepted frame).
    let hello = link::encode(Dir::HostToFw, 0, &HostMsg::Hello, &mut scratch, &mut frame)
        .unwrap()
        .to_vec();
    fw.feed(&hello, &mut NoMeter, &mut |_: &[u8]| {});
    for (k, (img, joints)) in frames.iter().enumerate() {
        let msg = HostMsg::Observation {
            image: img,
            joints: *joints,
        };
        let bytes = link::encode(Dir::HostToFw, k as u32 + 1, &msg, &mut scratch, &mut frame)
            .unwrap()
            .to_vec();
        let mut got = Vec::new();
        fw.feed(&bytes, &mut NoMeter, &mut |f: &[u8]| {
            let mut r = FrameReader::<{ link::FW_FRAME_MAX }>::new(Dir::FwToHost);
            let mut rest = f;
            while !rest.is_empty() {
                let (ev, r2) = r.next(rest);
                rest = r2;
                if let Some(Event::Frame(fr)) = ev {
                    if let Ok(FwMsg::Command(c)) = decode_fw(fr.payload) {
                        got.push(c);
                    }
                }
            }
        });
        assert_eq!(got.len(), 1, "one command per observation");
        out.push(got[0]);
    }
    out
}

fn flash_image(blob: &[u8]) -> Vec<u8> {
    let mut img = vec![0u8; FLASH_SIZE];
    flash::write_image(blob, &mut img).unwrap();
    img
}

/// What the controller decided (everything but the wall-clock cost).
fn decided(c: &Command) -> Command {
    Command { tick_cost: 0, ..*c }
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
        a3rnn_host_tools::link::boot_line(&h).starts_with("ready"),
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
    let mut bad = blob.clone();
    let at = bad.len() / 2;
    bad[at] = bad[at].wrapping_add(97);
    let n = bad.len() - 4;
    let crc = a3rnn_runtime::blob::CRC.checksum(&bad[..n]);
    bad[n..].copy_from_slice(&crc.to_le_bytes());
    let other = in_process(&flash_image(&bad), &frames);
    let first = other
        .iter()
        .zip(&want)
        .position(|(a, b)| decided(a) != decided(b));
    eprintln!("a weight byte changed at {at}: first different command at tick {first:?}");
    assert!(first.is_some(), "a changed weight changed no command");
}
