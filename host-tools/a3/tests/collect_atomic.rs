//! `a3 collect` never loses a good recording: with a fake simulator behind
//! `collect_into`, a run whose simulator dies, a run that keeps too few
//! demonstrations, and a run killed (SIGKILL) mid-recording all leave the previous
//! `--out` byte for byte; a finished run replaces it. Bad flags are refused
//! before the simulator starts (the `a3` binary with no venv reachable).
use a3::cmd::collect::{collect_into, Attempt, CollectArgs};
use a3rnn_data::dataset::mcap_io::{read_recording, DemosInfo};
use a3rnn_data::dataset::{Episode, FRAME_BYTES};
use a3rnn_loop::demo::DemoSpec;
use clap::Parser;
use indicatif::ProgressBar;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    args: CollectArgs,
}

fn args(out: &Path, per_place: u32) -> CollectArgs {
    Cli::try_parse_from([
        "a3",
        "--out",
        out.to_str().unwrap(),
        "--per-place",
        &per_place.to_string(),
        "--max-tries",
        "2",
    ])
    .unwrap()
    .args
}

fn info() -> DemosInfo {
    DemosInfo {
        tick_seconds: 0.1,
        facts: BTreeMap::new(),
    }
}

/// A short episode as the fake simulator "records" it.
fn fake_episode(spec: &DemoSpec) -> Episode {
    let n = 4;
    Episode {
        images: vec![(spec.seed % 251) as u8; n * FRAME_BYTES],
        joints: vec![[0.0, 0.1, 0.0, -2.0, 0.0, 2.0, 0.7, 0.0]; n],
        targets: vec![[0.0, 0.1, 0.0, -2.0, 0.0, 2.0, 0.7, 0.0]; n],
        cube_px: vec![[30.0, 30.0]; n],
        cube_pose: vec![[0.0, 0.0, 0.82, 0.0, 0.0, 0.0, 1.0]; n],
        fingers: vec![[0.04, -0.04]; n],
        cube_xy: spec.cube_xy,
        place: spec.place,
        seed: spec.seed,
    }
}

fn temps(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

/// A good recording of 3 places × 1 demonstration at `path`; its bytes.
fn good_recording(path: &Path) -> Vec<u8> {
    let (report, _) = collect_into(&args(path, 1), &info(), &ProgressBar::hidden(), |s| {
        Ok(Attempt::Kept(fake_episode(s)))
    })
    .unwrap();
    assert_eq!((report.tried, report.kept), (3, 3));
    let bytes = std::fs::read(path).unwrap();
    let rec = read_recording(&bytes).unwrap();
    assert_eq!(rec.episodes.len(), 3);
    assert_eq!(rec.info.facts["per_place"], "1");
    bytes
}

#[test]
fn a_simulator_that_dies_mid_run_leaves_the_previous_recording_intact() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demos.mcap");
    let good = good_recording(&out);
    let mut calls = 0;
    let err = collect_into(&args(&out, 5), &info(), &ProgressBar::hidden(), |s| {
        calls += 1;
        if calls == 4 {
            anyhow::bail!("plant exited with status 139 (simulated)");
        }
        Ok(Attempt::Kept(fake_episode(s)))
    })
    .unwrap_err();
    assert!(format!("{err:#}").contains("simulated"), "{err:#}");
    assert_eq!(std::fs::read(&out).unwrap(), good);
    assert!(temps(dir.path()).is_empty());
}

#[test]
fn too_few_kept_demonstrations_leave_the_previous_recording_intact() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demos.mcap");
    let good = good_recording(&out);
    // Place 1's second demonstration fails both its tries.
    let err = collect_into(&args(&out, 2), &info(), &ProgressBar::hidden(), |s| {
        if s.place == 1 && s.seed % 10_000 / 100 == 1 {
            return Ok(Attempt::Retry("the replay did not lift the cube".into()));
        }
        Ok(Attempt::Kept(fake_episode(s)))
    })
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("only 5 of the 6 demonstrations asked for were kept (7 tried)"),
        "{err}"
    );
    assert!(err.contains("is as it was"), "{err}");
    assert_eq!(std::fs::read(&out).unwrap(), good);
    assert!(temps(dir.path()).is_empty());
}

/// The child half of the SIGKILL test: collect into `A3_TEST_COLLECT_OUT`,
/// hanging (as a stuck simulator would) after two episodes.
#[test]
fn child_collect_that_hangs() {
    let Ok(out) = std::env::var("A3_TEST_COLLECT_OUT") else {
        return; // only runs as the child of the test below
    };
    let mut n = 0;
    let _ = collect_into(
        &args(Path::new(&out), 5),
        &info(),
        &ProgressBar::hidden(),
        |s| {
            n += 1;
            if n > 2 {
                std::fs::write(format!("{out}.ready"), b"").unwrap();
                std::thread::sleep(Duration::from_secs(600));
            }
            Ok(Attempt::Kept(fake_episode(s)))
        },
    );
}

#[test]
fn a_collect_killed_mid_recording_leaves_the_previous_recording_intact() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demos.mcap");
    let good = good_recording(&out);
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_collect_that_hangs", "--nocapture"])
        .env("A3_TEST_COLLECT_OUT", &out)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait until the child has recorded two episodes into its temp file.
    let t0 = Instant::now();
    let ready = dir.path().join("demos.mcap.ready");
    loop {
        if ready.exists() {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the child never wrote its temp file"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        good,
        "the old recording is intact"
    );
    assert_eq!(
        temps(dir.path()).len(),
        1,
        "the killed run's temp file is left"
    );
    // The next run sweeps the dead process's temp file and replaces the recording.
    let (report, _) = collect_into(&args(&out, 2), &info(), &ProgressBar::hidden(), |s| {
        Ok(Attempt::Kept(fake_episode(s)))
    })
    .unwrap();
    assert_eq!(report.kept, 6);
    assert!(temps(dir.path()).is_empty());
    assert_eq!(
        read_recording(&std::fs::read(&out).unwrap())
            .unwrap()
            .episodes
            .len(),
        6
    );
}

#[test]
fn bad_flags_are_refused_before_the_simulator_starts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demos.mcap");
    std::fs::write(&out, b"previous").unwrap();
    for (flag, value) in [
        ("--places-y", "nan"),
        ("--places-y", "-0.1,inf"),
        ("--place-x", "1e30"),
        ("--per-place", "0"),
        ("--max-tries", "0"),
    ] {
        let t0 = Instant::now();
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_a3"))
            .args(["collect", "--out", out.to_str().unwrap(), flag, value])
            // A venv that cannot exist: had the simulator been started, the
            // error would be about the venv, not the flag.
            .env("A3_VENV", dir.path().join("no-venv"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{flag} {value}");
        assert!(err.contains(flag), "{flag} {value}: {err}");
        assert!(!err.contains("venv"), "{flag} {value}: {err}");
        assert!(t0.elapsed() < Duration::from_secs(10));
        assert_eq!(std::fs::read(&out).unwrap(), b"previous");
        assert!(!dir.path().join("no-venv").exists());
    }
    // --check reports a refused file with its reason and a failing status.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_a3"))
        .args(["collect", "--check", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a readable MCAP file"));
}

#[test]
fn a_region_recording_is_written_with_its_region_in_the_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("region.mcap");
    let a = Cli::try_parse_from([
        "a3",
        "--out",
        out.to_str().unwrap(),
        "--region=-0.05:0.05,-0.15:0.15",
        "--episodes",
        "4",
    ])
    .unwrap()
    .args;
    let (report, _) = collect_into(&a, &info(), &ProgressBar::hidden(), |s| {
        Ok(Attempt::Kept(fake_episode(s)))
    })
    .unwrap();
    assert_eq!((report.tried, report.kept), (4, 4));
    let rec = read_recording(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(rec.episodes.len(), 4);
    assert_eq!(rec.info.facts["region"], "-0.05:0.05,-0.15:0.15");
    assert_eq!(rec.info.facts["region_episodes"], "4");
    // Each episode at its own sampled place, inside the region.
    let xy: Vec<[f32; 2]> = rec.episodes.iter().map(|e| e.cube_xy).collect();
    assert!(xy
        .iter()
        .all(|p| (-0.05..=0.05).contains(&p[0]) && (-0.15..=0.15).contains(&p[1])));
    assert!(xy.windows(2).all(|w| w[0] != w[1]));
}
