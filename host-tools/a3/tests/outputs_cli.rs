//! Nothing lost, as a careless user would try it: every output that names one of the
//! command's inputs (by any path: the same name, `./x`, a hard link) or a special file is
//! refused before any work, with both flags named, and the earlier file is byte-identical
//! afterwards; every count and duration flag past its bound is refused by the parser,
//! naming the flag.
use a3rnn_data::blob_writer::{synthetic_spec, write_blob};
use a3rnn_runtime::config::ModelConfig;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn a3(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_a3"))
        .args(args)
        .output()
        .expect("a3 runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn refused(o: &Output, want: &[&str]) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "accepted: {err}");
    for w in want {
        assert!(err.contains(w), "missing {w:?} in: {err}");
    }
    err
}

/// A folder with a checkpoint-like file, a blob and a flash-image-like file (the
/// refusals come before anything is read, so their contents only need to be kept).
struct Files {
    _dir: tempfile::TempDir,
    root: PathBuf,
    ckpt: PathBuf,
    blob: PathBuf,
    calib: PathBuf,
}

fn files() -> Files {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let ckpt = root.join("ckpt.safetensors");
    std::fs::write(&ckpt, b"the only copy of a trained model").unwrap();
    let blob = root.join("model.a3b");
    std::fs::write(
        &blob,
        write_blob(&synthetic_spec(ModelConfig::default(), 4)).unwrap(),
    )
    .unwrap();
    let calib = root.join("demos.mcap");
    std::fs::write(&calib, b"a day of demonstrations").unwrap();
    Files {
        _dir: dir,
        root,
        ckpt,
        blob,
        calib,
    }
}

#[test]
fn quantize_out_naming_its_checkpoint_or_calibration_is_refused_and_both_kept() {
    let f = files();
    let before = (
        std::fs::read(&f.ckpt).unwrap(),
        std::fs::read(&f.calib).unwrap(),
    );
    let hard = f.root.join("hard-link-to-ckpt");
    std::fs::hard_link(&f.ckpt, &hard).unwrap();
    let dotted = f.root.join(".").join("ckpt.safetensors");
    for (out, input) in [
        (&f.ckpt, "--checkpoint"),
        (&dotted, "--checkpoint"),
        (&hard, "--checkpoint"),
        (&f.calib, "--calib"),
    ] {
        let o = a3(&[
            "quantize",
            "--checkpoint",
            s(&f.ckpt),
            "--calib",
            s(&f.calib),
            "--out",
            s(out),
        ]);
        refused(&o, &["--out", input, "same file"]);
    }
    assert_eq!(
        (
            std::fs::read(&f.ckpt).unwrap(),
            std::fs::read(&f.calib).unwrap()
        ),
        before
    );
}

#[test]
fn verify_record_naming_its_image_or_checkpoint_is_refused_and_both_kept() {
    let f = files();
    let image = f.root.join("flash.bin");
    let o = a3(&["flash", s(&f.blob), "--image", s(&image)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let before = std::fs::read(&image).unwrap();
    for (rec, input) in [(&image, "--image"), (&f.ckpt, "--checkpoint")] {
        let o = a3(&[
            "verify",
            "--image",
            s(&image),
            "--checkpoint",
            s(&f.ckpt),
            "--record",
            s(rec),
        ]);
        refused(&o, &["--record", input, "same file"]);
    }
    assert_eq!(std::fs::read(&image).unwrap(), before);
    assert_eq!(
        std::fs::read(&f.ckpt).unwrap(),
        b"the only copy of a trained model"
    );
}

#[test]
fn a_success_map_naming_an_input_is_refused_before_any_work_and_the_input_kept() {
    let f = files();
    let o = a3(&["eval", "--checkpoint", s(&f.ckpt), "--map", s(&f.ckpt)]);
    refused(&o, &["--map", "--checkpoint", "same file"]);
    let o = a3(&[
        "eval",
        "--checkpoint",
        s(&f.ckpt),
        "--blob",
        s(&f.blob),
        "--map",
        s(&f.blob),
    ]);
    refused(&o, &["--map", "--blob", "same file"]);
    let image = f.root.join("flash.bin");
    let o = a3(&["flash", s(&f.blob), "--image", s(&image)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // An earlier session: the map must not be written over it.
    let rec = f.root.join("s.mcap");
    std::fs::write(&rec, b"an earlier session").unwrap();
    let o = a3(&[
        "verify",
        "--image",
        s(&image),
        "--checkpoint",
        s(&f.ckpt),
        "--record",
        s(&rec),
        "--map",
        s(&rec),
    ]);
    refused(&o, &["--map", "--record", "same file"]);
    assert_eq!(std::fs::read(&rec).unwrap(), b"an earlier session");
    assert_eq!(
        std::fs::read(&f.ckpt).unwrap(),
        b"the only copy of a trained model"
    );
}

#[test]
fn flash_into_its_own_blob_a_device_a_fifo_or_a_symlink_is_refused() {
    let f = files();
    let blob_before = std::fs::read(&f.blob).unwrap();
    let o = a3(&["flash", s(&f.blob), "--image", s(&f.blob)]);
    refused(&o, &["--image", "same file"]);
    assert_eq!(std::fs::read(&f.blob).unwrap(), blob_before);
    let o = a3(&["flash", s(&f.blob), "--image", "/dev/null"]);
    refused(&o, &["--image", "character device"]);
    let fifo = f.root.join("fifo");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let o = a3(&["flash", s(&f.blob), "--image", s(&fifo)]);
    refused(&o, &["FIFO"]);
    let target = f.root.join("old-image.bin");
    std::fs::write(&target, b"an image someone kept").unwrap();
    let link = f.root.join("link.bin");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let o = a3(&["flash", s(&f.blob), "--image", s(&link)]);
    refused(&o, &["symbolic link"]);
    assert_eq!(std::fs::read(&target).unwrap(), b"an image someone kept");
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
}

#[test]
fn counts_sizes_and_durations_past_their_bounds_are_refused_by_name() {
    let f = files();
    let ck = s(&f.ckpt);
    let image = f.root.join("flash.bin");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "eval",
                "--checkpoint",
                ck,
                "--episodes",
                "18446744073709551615",
            ],
            "--episodes",
        ),
        (
            vec!["eval", "--checkpoint", ck, "--held-out-episodes", "10001"],
            "--held-out-episodes",
        ),
        (vec!["eval", "--checkpoint", ck, "--ticks", "0"], "--ticks"),
        (
            vec!["eval", "--checkpoint", ck, "--places", "0,0;0.5,0"],
            "--places",
        ),
        (
            vec![
                "eval",
                "--checkpoint",
                ck,
                "--grid",
                "-0.1:0.1:200,0:0.1:100",
            ],
            "--grid",
        ),
        (
            vec![
                "flash",
                s(&f.blob),
                "--image",
                s(&image),
                "--image-size",
                "4294967296",
            ],
            "--image-size",
        ),
        (
            vec![
                "verify",
                "--image",
                s(&image),
                "--checkpoint",
                ck,
                "--deadline-ms",
                "NaN",
            ],
            "--deadline-ms",
        ),
        (
            vec![
                "verify",
                "--image",
                s(&image),
                "--checkpoint",
                ck,
                "--deadline-ms",
                "-1",
            ],
            "--deadline-ms",
        ),
        (
            vec![
                "verify",
                "--image",
                s(&image),
                "--checkpoint",
                ck,
                "--deadline-ms",
                "inf",
            ],
            "--deadline-ms",
        ),
        (
            vec![
                "train",
                "--data",
                s(&f.calib),
                "--epochs",
                "1",
                "--threads",
                "100000",
            ],
            "--threads",
        ),
        (
            vec![
                "quantize",
                "--checkpoint",
                ck,
                "--calib",
                s(&f.calib),
                "--out",
                "x.a3b",
                "--calib-episodes",
                "99999",
            ],
            "--calib-episodes",
        ),
    ];
    for (argv, flag) in cases {
        let o = a3(&argv);
        let err = refused(&o, &[flag]);
        // The parser refused it: no "error: " from a command that started work.
        assert!(err.contains("invalid value"), "{argv:?}: {err}");
    }
    assert!(!image.exists(), "no flash image was written");
}

#[test]
fn collect_refuses_a_frames_folder_it_cannot_write_before_the_first_demonstration() {
    // (As root a chmod'ed folder is still writable: /proc is not, for anyone.)
    let f = files();
    let out = f.root.join("d.mcap");
    let t0 = std::time::Instant::now();
    let o = a3(&[
        "collect",
        "--out",
        s(&out),
        "--frames",
        "/proc/a3-no-such-folder/frames",
    ]);
    refused(&o, &["--frames", "cannot create the folder"]);
    assert!(!out.exists(), "nothing recorded");
    // Refused up front: the simulator (seconds to start) never ran.
    assert!(
        !String::from_utf8_lossy(&o.stderr).contains("simulator"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(t0.elapsed() < std::time::Duration::from_secs(30));
}

#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_a3_as_a_filter_not_with_a_panic() {
    use std::os::unix::process::ExitStatusExt;
    // The reader is gone before `a3` writes: its first print meets a closed pipe.
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_a3"))
        .arg("--help")
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(out.status.signal(), Some(libc::SIGPIPE), "{:?}", out.status);
}
