//! `a3 flash`: a valid blob becomes a 2 MiB image the firmware boots; every
//! failure (blob refused by the parser, image too small, unreadable file) is
//! a clear message, a non-zero exit and an untouched previous image.
use a3rnn_data::blob_writer::{synthetic_spec, write_blob, AlignedBlob};
use a3rnn_firmware_sim::flash::{FlashImage, BLOB_OFFSET, ERASED, FLASH_SIZE};
use a3rnn_firmware_sim::{boot, Mode};
use a3rnn_runtime::config::ModelConfig;
use std::path::Path;
use std::process::{Command, Output};

fn a3(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_a3"))
        .args(args)
        .output()
        .expect("a3 runs")
}

fn valid_blob(dir: &Path) -> (std::path::PathBuf, Vec<u8>) {
    let bytes = write_blob(&synthetic_spec(ModelConfig::default(), 3)).unwrap();
    let p = dir.join("model.a3b");
    std::fs::write(&p, &bytes).unwrap();
    (p, bytes)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

#[test]
fn a_valid_blob_is_flashed_into_a_2_mib_image_that_boots() {
    let dir = tempfile::tempdir().unwrap();
    let (blob, bytes) = valid_blob(dir.path());
    let image = dir.path().join("flash.bin");
    let out = a3(&["flash", s(&blob), "--image", s(&image), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["image_len"], FLASH_SIZE);
    assert_eq!(v["blob_offset"], BLOB_OFFSET);
    assert_eq!(v["blob_len"], bytes.len());
    assert_eq!(v["verified"], true);
    let img = std::fs::read(&image).unwrap();
    assert_eq!(img.len(), FLASH_SIZE);
    assert!(img[BLOB_OFFSET + bytes.len()..]
        .iter()
        .all(|&b| b == ERASED));
    let aligned = AlignedBlob::from_bytes(&img);
    assert_eq!(
        FlashImage::parse(aligned.bytes()).unwrap().blob(),
        &bytes[..]
    );
    let b = boot(aligned.bytes());
    assert_eq!(b.mode(), Mode::Ready, "{b:?}");
    assert!(leftovers(dir.path()).is_empty());

    // The text form says what happened.
    let out = a3(&["flash", s(&blob), "--image", s(&image)]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("read back and verified"), "{text}");
}

#[test]
fn a_blob_the_parser_refuses_is_not_flashed_and_the_old_image_stays() {
    let dir = tempfile::tempdir().unwrap();
    let (blob, mut bytes) = valid_blob(dir.path());
    let image = dir.path().join("flash.bin");
    std::fs::write(&image, b"previous image").unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x04;
    std::fs::write(&blob, &bytes).unwrap();
    let out = a3(&["flash", s(&blob), "--image", s(&image)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("refused by the runtime's blob parser"),
        "{err}"
    );
    assert!(err.contains("CRC"), "{err}");
    assert_eq!(std::fs::read(&image).unwrap(), b"previous image");
    assert!(leftovers(dir.path()).is_empty());
}

#[test]
fn an_image_too_small_for_the_blob_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (blob, _) = valid_blob(dir.path());
    let image = dir.path().join("flash.bin");
    let out = a3(&[
        "flash",
        s(&blob),
        "--image",
        s(&image),
        "--image-size",
        "4096",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("flash image too small"), "{err}");
    assert!(!image.exists());
}

#[test]
fn an_unreadable_blob_or_an_unwritable_image_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.a3b");
    let image = dir.path().join("flash.bin");
    let out = a3(&["flash", s(&missing), "--image", s(&image)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot read the blob"), "{err}");
    assert!(err.contains("nope.a3b"), "{err}");

    let (blob, _) = valid_blob(dir.path());
    let bad = dir.path().join("no/such/dir/flash.bin");
    let out = a3(&["flash", s(&blob), "--image", s(&bad)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("cannot write the image"), "{err}");
}
