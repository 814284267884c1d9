//! The Cortex-M7 firmware under QEMU (`Target::QemuM7`) decides exactly what
//! the host firmware-sim decides: on a small quantized blob, every command
//! over the link is bit-identical to the host firmware logic's on the same
//! frames (all fields but `tick_cost`, which here is guest instructions and
//! the same every run), and a changed weight byte changes them — so the
//! comparison can fail.
use a3rnn_tests as common;

use a3rnn_firmware_sim::link::Command;
use a3rnn_loop::link::{boot_line, FirmwareLink, LinkOptions, Target};
use a3rnn_quantize::quantize_initialised;
use a3rnn_quantize::report::raw_joints;
use a3rnn_runtime::config::ModelConfig;
use a3rnn_runtime::step::{Scratch, State};
use a3rnn_train::model::synthetic_episodes;
use std::path::Path;
use std::time::Duration;

type Frames = Vec<(Vec<u8>, [i32; 8])>;

/// The host firmware logic in this process: the commands for `frames`.
fn host(image: &[u8], frames: &Frames) -> Vec<Command> {
    let (mut st, mut sc) = (Box::<State>::default(), Box::<Scratch>::default());
    let mut fw = common::InProcess::boot(image, &mut st, &mut sc);
    frames
        .iter()
        .enumerate()
        .map(|(k, (img, joints))| fw.observe(k as u32 + 1, img, *joints))
        .collect()
}

/// The M7 firmware under QEMU over the link: the commands for `frames`.
fn qemu(elf: &Path, image_file: &Path, frames: &[(Vec<u8>, [i32; 8])]) -> Vec<Command> {
    qemu_with(elf, image_file, frames, &[])
}

/// [`qemu`] with firmware arguments (`--layers`).
fn qemu_with(
    elf: &Path,
    image_file: &Path,
    frames: &[(Vec<u8>, [i32; 8])],
    args: &[&str],
) -> Vec<Command> {
    let opts = LinkOptions {
        program: Some(elf.to_path_buf()),
        timeout: Duration::from_secs(120),
        target: Target::QemuM7,
        args: args.iter().map(|a| a.to_string()).collect(),
    };
    let mut link = FirmwareLink::spawn(image_file, &opts).unwrap();
    let h = link.hello().unwrap();
    assert!(boot_line(&h).starts_with("ready"), "{h:?}");
    let got = frames
        .iter()
        .enumerate()
        .map(|(k, (img, j))| link.observe(k as u32 + 1, img, j).unwrap())
        .collect();
    assert!(link.close().unwrap().success());
    got
}

/// What the controller decided (everything but the cost).
fn decided(c: &Command) -> Command {
    Command { tick_cost: 0, ..*c }
}

#[test]
fn the_m7_firmware_under_qemu_decides_bit_for_bit_what_the_host_firmware_decides() {
    let elf = common::m7_elf();
    let eps = synthetic_episodes(64, 6, 3, 11);
    let refs: Vec<_> = eps.iter().collect();
    let blob = quantize_initialised(ModelConfig::default(), 7, &refs[..2]).unwrap();
    let image = common::flash_image(&blob);
    let e = &eps[2];
    let frames: Frames = (0..e.len())
        .map(|t| (e.frame(t).to_vec(), raw_joints(&e.joints[t])))
        .collect();
    let want = host(&image, &frames);

    let dir = common::temp_dir("qemu-m7");
    let path = dir.join("flash.bin");
    std::fs::write(&path, &image).unwrap();
    let t0 = std::time::Instant::now();
    let got = qemu(&elf, &path, &frames);
    let secs = t0.elapsed().as_secs_f64();
    assert_eq!(got.len(), want.len());
    for (k, (a, b)) in got.iter().zip(&want).enumerate() {
        assert_eq!(decided(a), decided(b), "tick {}", k + 1);
    }
    // The model ran (points, moving targets), and the cost is instructions.
    assert!(got.iter().all(|c| c.n_td == 4 && c.n_bu == 16));
    assert!(got
        .windows(2)
        .any(|w| w[0].joint_targets != w[1].joint_targets));
    let costs: Vec<u64> = got.iter().map(|c| c.tick_cost).collect();
    assert!(costs.iter().all(|&c| c > 1_000_000), "{costs:?}");
    eprintln!(
        "qemu-m7: {} ticks bit-identical to the host firmware in {secs:.1} s; guest instructions per tick {costs:?}",
        got.len()
    );
    // The cost is deterministic: a second run counts the same instructions.
    let again: Vec<u64> = qemu(&elf, &path, &frames[..2])
        .iter()
        .map(|c| c.tick_cost)
        .collect();
    assert_eq!(again, costs[..2], "tick_cost differs between two QEMU runs");
    // The per-layer probe (`--layers`) observes without changing a decision.
    let probed = qemu_with(&elf, &path, &frames[..2], &["--layers"]);
    for (k, (a, b)) in probed.iter().zip(&want).enumerate() {
        assert_eq!(decided(a), decided(b), "--layers, tick {}", k + 1);
    }

    // One changed weight byte (CRCs made valid again): QEMU's commands differ.
    let mut bad = blob.clone();
    let at = bad.len() / 2;
    bad[at] = bad[at].wrapping_add(97);
    let n = bad.len() - 4;
    let crc = a3rnn_runtime::blob::CRC.checksum(&bad[..n]);
    bad[n..].copy_from_slice(&crc.to_le_bytes());
    let bad_image = common::flash_image(&bad);
    let bad_host = host(&bad_image, &frames);
    let first = bad_host
        .iter()
        .zip(&want)
        .position(|(a, b)| decided(a) != decided(b));
    eprintln!("a weight byte changed at {at}: first different host command at tick {first:?}");
    let first = first.expect("a changed weight changed no host command");
    // QEMU on the changed blob, up to that tick: the same as the host on it.
    let bad_path = dir.join("bad.bin");
    std::fs::write(&bad_path, &bad_image).unwrap();
    let other = qemu(&elf, &bad_path, &frames[..=first]);
    let _ = std::fs::remove_dir_all(&dir);
    for (k, (a, b)) in other.iter().zip(&bad_host).enumerate() {
        assert_eq!(decided(a), decided(b), "changed blob, tick {}", k + 1);
    }
    assert_ne!(decided(&other[first]), decided(&want[first]));
}
