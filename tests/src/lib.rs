//! Cross-crate tests live in `tests/tests/`; this library holds what several
//! of them share: this tree's firmware binaries (host and Cortex-M7), flash images, the in-process
//! firmware as the reference a process is compared against.
use a3rnn_firmware_sim::firmware::{Firmware, NoMeter};
use a3rnn_firmware_sim::flash::{self, FLASH_SIZE};
use a3rnn_firmware_sim::link::{
    self, decode_fw, Command, Dir, Event, FrameReader, FwMsg, HostMsg, JOINTS,
};
use a3rnn_firmware_sim::model::{boot_model, StepPolicy};
use a3rnn_runtime::step::{Scratch, State};
use std::path::{Path, PathBuf};

/// The repository's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// This tree's `firmware-sim` binary. Cargo builds a dependency's binaries
/// only for that package's own tests, so build it here (a no-op when fresh;
/// never a stale binary from an older build) in the calling test's target dir
/// and profile.
pub fn firmware_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its path");
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("tests live in target/<profile>/deps")
        .to_path_buf();
    let target_dir = profile_dir.parent().expect("target dir").to_path_buf();
    let mut cmd = std::process::Command::new(env!("CARGO"));
    cmd.args([
        "build",
        "-q",
        "-p",
        "a3rnn-firmware-sim",
        "--bin",
        "firmware-sim",
    ])
    .env("CARGO_TARGET_DIR", &target_dir);
    if profile_dir.file_name().is_some_and(|n| n == "release") {
        cmd.arg("--release");
    }
    assert!(
        cmd.status().expect("cargo runs").success(),
        "building firmware-sim failed"
    );
    let p = profile_dir.join(format!("firmware-sim{}", std::env::consts::EXE_SUFFIX));
    assert!(p.is_file(), "{} was not built", p.display());
    p
}

/// This tree's Cortex-M7 firmware, built (release: opt-level 3, fat LTO) in
/// the calling test's target folder, where `a3rnn_loop::link::locate_m7_binary`
/// finds it too. Its own cargo invocation: `firmware-m7` is its own
/// workspace, so host features cannot leak into the thumb build.
pub fn m7_elf() -> PathBuf {
    m7_elf_with(&[])
}

/// [`m7_elf`] built with `features` of firmware-m7 (in a target folder of their
/// own, so the plain ELF is not overwritten).
pub fn m7_elf_with(features: &[&str]) -> PathBuf {
    let exe = std::env::current_exe().expect("the test knows its path");
    let target_dir = exe
        .ancestors()
        .nth(3)
        .expect("tests live in target/<profile>/deps")
        .to_path_buf();
    let target_dir = if features.is_empty() {
        target_dir
    } else {
        target_dir.join(format!("m7-{}", features.join("-")))
    };
    let manifest = repo().join("firmware-m7").join("Cargo.toml");
    let status = std::process::Command::new(env!("CARGO"))
        .args([
            "build",
            "-q",
            "--release",
            "--target",
            "thumbv7em-none-eabihf",
        ])
        .arg("--manifest-path")
        .arg(&manifest)
        .args(if features.is_empty() {
            vec![]
        } else {
            vec!["--features".to_string(), features.join(",")]
        })
        .env("CARGO_TARGET_DIR", &target_dir)
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building firmware-m7 failed");
    target_dir.join("thumbv7em-none-eabihf/release/firmware-m7")
}

/// A fresh temporary folder for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("a3-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("a temp folder");
    d
}

/// A 2 MiB flash image (what `a3 flash` writes) holding `blob`.
pub fn flash_image(blob: &[u8]) -> Vec<u8> {
    let mut img = vec![0u8; FLASH_SIZE];
    flash::write_image(blob, &mut img).expect("the blob fits the flash image");
    img
}

/// `blob` with one byte changed and its CRC made valid again: boots, decides differently.
pub fn with_changed_byte(blob: &[u8], at: usize, delta: u8) -> Vec<u8> {
    let mut bad = blob.to_vec();
    bad[at] = bad[at].wrapping_add(delta);
    let n = bad.len() - 4;
    let crc = a3rnn_runtime::blob::CRC.checksum(&bad[..n]);
    bad[n..].copy_from_slice(&crc.to_le_bytes());
    bad
}

/// What the controller decided (everything but the measured cost).
pub fn decided(c: &Command) -> Command {
    Command { tick_cost: 0, ..*c }
}

/// The firmware logic in this process, fed frames as the host link sends them.
pub struct InProcess<'f> {
    fw: Firmware<StepPolicy<'f, 'f>>,
    scratch: Vec<u8>,
    frame: Vec<u8>,
}

impl<'f> InProcess<'f> {
    /// Boot `image` with caller-owned state and arena; sends the hello the host link sends first.
    pub fn boot(image: &'f [u8], state: &'f mut State, arena: &'f mut Scratch) -> Self {
        let mut p = InProcess {
            fw: boot_model(image, state, arena),
            scratch: vec![0u8; link::HOST_PAYLOAD_MAX],
            frame: vec![0u8; link::HOST_FRAME_MAX],
        };
        p.send(0, &HostMsg::Hello);
        p
    }

    /// Send one message; the commands that came back.
    pub fn send(&mut self, tick: u32, msg: &HostMsg<'_>) -> Vec<Command> {
        let bytes = link::encode(Dir::HostToFw, tick, msg, &mut self.scratch, &mut self.frame)
            .expect("host messages fit the frame")
            .to_vec();
        let mut got = Vec::new();
        self.fw.feed(&bytes, &mut NoMeter, &mut |f: &[u8]| {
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
        got
    }

    /// One observation; its command.
    pub fn observe(&mut self, tick: u32, image: &[u8], joints: [i32; JOINTS]) -> Command {
        let got = self.send(tick, &HostMsg::Observation { image, joints });
        assert_eq!(got.len(), 1, "one command per observation");
        got[0]
    }

    /// A new episode.
    pub fn reset(&mut self) {
        self.send(0, &HostMsg::Reset);
    }
}
