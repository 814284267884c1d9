//! `a3 replay` as a user runs it: the committed session against the committed model
//! passes; against an image of another blob it fails, naming the blob, unless
//! `--allow-other-blob` (then the changed weight's divergence is what fails it).
use a3rnn_tests::{firmware_binary, flash_image, repo, with_changed_byte};
use std::process::Command;

fn a3_replay(image: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_a3"))
        .arg("replay")
        .arg(repo().join("tests/fixtures/session-default.mcap"))
        .arg("--image")
        .arg(image)
        .arg("--firmware")
        .arg(firmware_binary())
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn replay_fails_on_another_blob_unless_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let blob = std::fs::read(repo().join("models/default/model.a3b")).unwrap();
    let good = dir.path().join("good.bin");
    std::fs::write(&good, flash_image(&blob)).unwrap();
    let o = a3_replay(&good, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("bit-identical"));

    let bad = dir.path().join("bad.bin");
    std::fs::write(
        &bad,
        flash_image(&with_changed_byte(&blob, blob.len() / 2, 97)),
    )
    .unwrap();
    let o = a3_replay(&bad, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("not the one the session was recorded with"),
        "{err}"
    );
    assert!(err.contains("--allow-other-blob"), "{err}");
    let o = a3_replay(&bad, &["--allow-other-blob"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("replay diverges at episode"), "{err}");
}
