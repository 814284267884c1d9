//! `a3 import` end to end on the simulator (issue 26).
//!
//! `a3 collect` records 2 demonstrations; their commands drive robosuite's own
//! `DataCollectionWrapper` + `gather_demonstrations_as_hdf5` (host-tools/plant/tests/
//! make_hdf5.py) into a real `demo.hdf5`, from which the helper also writes robomimic-layout
//! files (with and without observations) and one defective file per refusal. Then:
//! - `a3 import robosuite` gives the collected episodes back (frames, joints, targets, cube
//!   pixel; tolerances below), and `a3 train` runs an epoch on it;
//! - `a3 import robomimic` gives the same episode from stored observations as from replayed
//!   states;
//! - every defect is refused with its reason and the episode's name, `--out` untouched.
//!
//! Needs the simulator venv with h5py (`scripts/setup.sh`, `$A3_VENV`), as the test command
//! provides.
#[path = "support/make_hdf5.rs"]
mod make_hdf5;

use a3::cmd::import::{import_into, Format, ImportArgs};
use a3rnn_data::dataset::mcap_io::read_recording;
use a3rnn_data::dataset::{Episode, FRAME_BYTES};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

const A3: &str = env!("CARGO_BIN_EXE_a3");

/// The files every test reads, made once per test binary.
struct Fixture {
    dir: tempfile::TempDir,
    collected: Vec<Episode>,
}

impl Fixture {
    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
}

fn run(cmd: &mut Command) -> String {
    let o = cmd.output().unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "{cmd:?} failed:\n{text}");
    text
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let demos = dir.path().join("collected.mcap");
        run(Command::new(A3)
            .args(["collect", "--places-y", "0", "--per-place", "2", "--out"])
            .arg(&demos));
        let collected = read_recording(&std::fs::read(&demos).unwrap())
            .unwrap()
            .episodes;
        make_hdf5::make_hdf5(&collected, dir.path(), false);
        Fixture { dir, collected }
    })
}

fn import(f: &Fixture, format: &str, src: &str, out: &str, extra: &[&str]) -> Vec<Episode> {
    let out = f.path(out);
    run(Command::new(A3)
        .args(["import", format])
        .arg(f.path(src))
        .arg("--out")
        .arg(&out)
        .args(extra));
    let rec = read_recording(&std::fs::read(&out).unwrap()).unwrap();
    let sha = a3::cmd::import::sha256_hex(&f.path(src)).unwrap();
    assert_eq!(rec.info.facts["source_sha256"], sha);
    assert!(rec.info.facts["source"].ends_with(src));
    assert_eq!(rec.info.facts["source_format"], format);
    rec.episodes
}

/// The collected episode with the nearest starting cube (robosuite's gather lists episode
/// folders in directory order, so demo_1 need not be the first collected).
fn collected_match<'a>(f: &'a Fixture, e: &Episode) -> &'a Episode {
    f.collected
        .iter()
        .min_by(|a, b| {
            let d = |x: &Episode| (x.cube_xy[0] - e.cube_xy[0]).hypot(x.cube_xy[1] - e.cube_xy[1]);
            d(a).total_cmp(&d(b))
        })
        .unwrap()
}

fn max_abs(a: impl IntoIterator<Item = f32>, b: impl IntoIterator<Item = f32>) -> f32 {
    a.into_iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn a_robosuite_demo_hdf5_imports_as_the_collected_episodes_and_trains() {
    let f = fixture();
    let imported = import(f, "robosuite", "demo.hdf5", "imported.mcap", &[]);
    assert_eq!(imported.len(), f.collected.len());
    for e in &imported {
        let c = collected_match(f, e);
        assert_eq!(e.len(), c.len(), "120 ticks, as collected");
        // The targets are the actions robosuite stored: the collected commands, bit for bit.
        assert_eq!(e.targets, c.targets);
        // robosuite's wrapper rebuilds the sim from its own XML at each reset and replays
        // from the restored state, so the dynamics may part from collect's in the last bits;
        // what the import replays is the stored states exactly. Measured here: identical.
        assert_eq!(e.joints[0], c.joints[0], "the same reset");
        // robosuite's DataCollectionWrapper rebuilds the sim from XML at each reset and
        // restores the flattened state (time, qpos, qvel), which leaves MuJoCo's solver
        // warm start behind: the recorded run parts from collect's by a little (measured,
        // 2026-12-22: joints up to 3.1e-4 rad at ticks 1–5, dying out by tick 10, up to
        // 6e-5 rad at the grasp; cube pixel up to 0.015 px; frames up to 0.44 levels per tick
        // on average). The import replays the stored states exactly; a tick off by one is off
        // by more than the tolerance wherever the arm moves (checked below).
        let jd = |a: &Episode, t: usize, u: usize| {
            max_abs(a.joints[t].iter().copied(), c.joints[u].iter().copied())
        };
        let joints = (0..e.len()).map(|t| jd(e, t, t)).fold(0.0, f32::max);
        let shifted = (0..e.len() - 1)
            .map(|t| jd(e, t, t + 1))
            .fold(0.0, f32::max);
        let px = max_abs(
            e.cube_px.iter().flatten().copied(),
            c.cube_px.iter().flatten().copied(),
        );
        let frame = (0..e.len())
            .map(|t| a3rnn_loop::import::frames::mad(e.frame(t), c.frame(t)))
            .fold(0.0, f64::max);
        eprintln!(
            "import vs collect, demo_{}: joints ≤ {joints:e} rad (one tick off: {shifted:e}); \
             cube pixel ≤ {px:e} px; frames ≤ {frame:.3} levels per tick",
            e.seed
        );
        assert!(joints <= 1e-3, "joints differ by up to {joints:e} rad");
        assert!(shifted > 1e-3, "the tolerance would pass a tick off by one");
        assert!(px <= 0.05, "cube pixel differs by up to {px} px");
        assert!(frame <= 1.0, "a frame differs by {frame} levels on average");
        assert_eq!(e.images.len(), c.len() * FRAME_BYTES);
    }
    // One epoch of the default recipe on the import.
    let run_dir = f.path("train-imported");
    let out = run(Command::new(A3)
        .args([
            "train",
            "--epochs",
            "1",
            "--batch",
            "2",
            "--threads",
            "1",
            "--json",
            "--data",
        ])
        .arg(f.path("imported.mcap"))
        .arg("--out")
        .arg(&run_dir));
    assert!(run_dir.join("ckpt.safetensors").is_file(), "{out}");
    let summary: serde_json::Value = out
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .unwrap_or_else(|| panic!("no JSON summary in: {out}"));
    assert_eq!(summary["epochs"], 1, "{out}");
    assert!(
        summary["total"].as_f64().is_some_and(f64::is_finite),
        "{out}"
    );
}

#[test]
fn a_robomimic_file_gives_the_same_episodes_from_observations_as_from_states() {
    let f = fixture();
    let obs = import(f, "robomimic", "robomimic.hdf5", "rm-obs.mcap", &[]);
    let states = import(
        f,
        "robomimic",
        "robomimic-states.hdf5",
        "rm-states.mcap",
        &[],
    );
    assert_eq!(obs.len(), 2);
    // Same episodes either way: the stored frames (bottom row first, as robomimic stores
    // them) flipped back, the stored joints, and the cube from the states.
    assert_eq!(obs, states);
    let rec = read_recording(&std::fs::read(f.path("rm-obs.mcap")).unwrap()).unwrap();
    assert_eq!(rec.info.facts["frames"], "stored observations");
    assert_eq!(rec.info.facts["frames_flipped"], "true");
    // And the robosuite import of the same states agrees, except the targets: robomimic's
    // env_args here name no controller, so they are the next tick's joints.
    let rs = import(f, "robosuite", "demo.hdf5", "rs-for-rm.mcap", &[]);
    for (a, b) in obs.iter().zip(&rs) {
        assert_eq!(a.images, b.images);
        assert_eq!(a.joints, b.joints);
        assert_eq!(a.cube_px, b.cube_px);
        assert_eq!(a.targets[0][..7], b.joints[1][..7]);
    }
}

#[test]
fn every_defect_is_refused_with_its_reason_and_the_out_file_is_left_alone() {
    let f = fixture();
    let text = f.path("not.hdf5");
    std::fs::write(&text, "just text\n").unwrap();
    let out = f.path("kept.mcap");
    let before = b"the previous recording".to_vec();
    std::fs::write(&out, &before).unwrap();
    let mut plant = a3rnn_loop::plant::start().unwrap();
    let cases: &[(Format, &Path, &[&str], &[&str])] = &[
        (Format::Robosuite, &text, &[], &["is not an HDF5 file"]),
        (
            Format::Robosuite,
            &f.path("bad-no-data.hdf5"),
            &[],
            &["no group `data`"],
        ),
        (
            Format::Robosuite,
            &f.path("bad-task.hdf5"),
            &[],
            &["demo_1", "`Stack`", "only `Lift`"],
        ),
        (
            Format::Robosuite,
            &f.path("bad-robot.hdf5"),
            &[],
            &["demo_1", "Sawyer", "Panda"],
        ),
        (
            Format::Robosuite,
            &f.path("bad-nan.hdf5"),
            &[],
            &["episode demo_2", "non-finite", "step 7", "column 3"],
        ),
        (
            Format::Robosuite,
            &f.path("bad-short.hdf5"),
            &[],
            &["demo_1", "too short for the tick"],
        ),
        (
            Format::Robosuite,
            &f.path("bad-no-states.hdf5"),
            &[],
            &["episode demo_2", "no dataset `states`"],
        ),
        (
            Format::Robosuite,
            &f.path("demo.hdf5"),
            &["--ticks", "100"],
            &["episode demo_1", "raise --ticks"],
        ),
        (
            Format::Robomimic,
            &f.path("demo.hdf5"),
            &[],
            &["no attribute `env_args`"],
        ),
    ];
    for (format, src, flags, want) in cases {
        let mut argv = vec![
            "a3",
            "robosuite",
            src.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        argv.extend_from_slice(flags);
        let mut args = <ImportCli as clap::Parser>::try_parse_from(&argv)
            .unwrap()
            .args;
        args.format = *format;
        args.check().unwrap();
        let err = format!(
            "{:#}",
            import_into(&mut plant, &args, |_, _, _| {}).unwrap_err()
        );
        for w in *want {
            assert!(err.contains(w), "{src:?}: want {w:?} in: {err}");
        }
        assert_eq!(
            std::fs::read(&out).unwrap(),
            before,
            "{src:?} touched --out"
        );
    }
    // A too-short episode is imported when asked to hold its end.
    let short_out = f.path("short.mcap");
    let mut args = <ImportCli as clap::Parser>::try_parse_from([
        "a3",
        "robosuite",
        f.path("bad-short.hdf5").to_str().unwrap(),
        "--out",
        short_out.to_str().unwrap(),
        "--pad-end",
    ])
    .unwrap()
    .args;
    args.format = Format::Robosuite;
    let s = import_into(&mut plant, &args, |_, _, _| {}).unwrap();
    assert_eq!(
        s.report.padded, 110,
        "demo_1: 20 states = 10 ticks, 110 held"
    );
    let rec = read_recording(&std::fs::read(&short_out).unwrap()).unwrap();
    let e = rec.episodes.iter().find(|e| e.seed == 1).unwrap();
    assert_eq!(e.frame(119), e.frame(9), "held at its last state");
    plant.close().unwrap();
    // No temp file left beside --out by the refusals.
    let stray: Vec<_> = std::fs::read_dir(f.dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp"))
        .collect();
    assert!(stray.is_empty(), "{stray:?}");
}

#[derive(clap::Parser)]
struct ImportCli {
    #[command(flatten)]
    args: ImportArgs,
}
