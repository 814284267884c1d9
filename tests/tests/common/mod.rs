//! Shared by the Cortex-M7 tests: build this tree's `firmware-m7` ELF, make
//! flash images of small quantized blobs.
use a3rnn_firmware_sim::flash::{self, FLASH_SIZE};
use std::path::{Path, PathBuf};

/// The repository's root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// This tree's Cortex-M7 firmware, built (release: opt-level 3, fat LTO) in
/// this test's target folder, where `host_tools::link::locate_m7_binary`
/// finds it too. Its own cargo invocation: `firmware-m7` is its own
/// workspace, so host features cannot leak into the thumb build.
pub fn m7_elf() -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let target_dir = exe.ancestors().nth(3).unwrap().to_path_buf();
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
        .env("CARGO_TARGET_DIR", &target_dir)
        .status()
        .expect("cargo runs");
    assert!(status.success(), "building firmware-m7 failed");
    target_dir.join("thumbv7em-none-eabihf/release/firmware-m7")
}

/// A 2 MiB flash image (what `a3 flash` writes) holding `blob`.
pub fn flash_image(blob: &[u8]) -> Vec<u8> {
    let mut img = vec![0u8; FLASH_SIZE];
    flash::write_image(blob, &mut img).unwrap();
    img
}

/// A fresh temporary folder for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("a3-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}
