//! `a3 import robosuite|robomimic FILE --out demos.mcap`: demonstrations recorded
//! elsewhere (robosuite's `demo.hdf5`, a robomimic dataset), replayed in the plant and
//! written as the `demos.mcap` `a3 collect` writes (`a3rnn_loop::import` has the rules).
//!
//! Atomic like `collect`: the recording goes to a temp file beside `--out` and replaces it
//! only when every episode was imported; any refusal leaves `--out` as it was.
use a3rnn_data::dataset::mcap_io::DemosWriter;
use a3rnn_loop::demo;
use a3rnn_loop::import::{self, ImportOptions, Layout};
use anyhow::{ensure, Context};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The source file's layout.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// robosuite's demo.hdf5 (DataCollectionWrapper + gather_demonstrations_as_hdf5).
    Robosuite,
    /// A robomimic dataset (data/demo_K/obs/agentview_image, …, data attr env_args).
    Robomimic,
}

/// Arguments of `a3 import`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Examples:\n  a3 import robosuite demo.hdf5 --out runs/demos-imported.mcap\n  a3 import robomimic low_dim.hdf5 --out runs/demos-rm.mcap --ticks 60 --pad-end"
)]
pub struct ImportArgs {
    /// The source's layout.
    #[arg(value_enum)]
    pub format: Format,
    /// The HDF5 file.
    pub file: PathBuf,
    /// Output recording (replaced only by a finished import of every episode).
    #[arg(long)]
    pub out: PathBuf,
    /// Ticks of 0.1 s per episode (a3 collect's 120; every episode gets exactly this many).
    #[arg(long, default_value_t = demo::TICKS)]
    pub ticks: usize,
    /// Hold the last state of an episode shorter than --ticks instead of refusing it.
    #[arg(long)]
    pub pad_end: bool,
    /// robomimic: render the frames from the states even when observations are stored.
    #[arg(long)]
    pub replay_images: bool,
    /// End with one JSON line: episodes, ticks, seconds, out, source_sha256.
    #[arg(long)]
    pub json: bool,
}

/// Most ticks per episode (`--ticks`): a minute at 0.1 s.
pub const MAX_TICKS: usize = 600;

impl ImportArgs {
    /// Check the flags before the simulator starts; the error names the flag.
    pub fn check(&self) -> anyhow::Result<()> {
        ensure!(
            (2..=MAX_TICKS).contains(&self.ticks),
            "--ticks {}: must be 2..={MAX_TICKS}",
            self.ticks
        );
        ensure!(self.file.is_file(), "{}: no such file", self.file.display());
        ensure!(
            !self.out.is_dir(),
            "--out {} is a directory; name the recording file",
            self.out.display()
        );
        a3rnn_data::fsutil::check_output("--out", &self.out, &[("the source", &self.file)])?;
        let parent = match self.out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        ensure!(
            parent.is_dir(),
            "--out {}: folder {} does not exist",
            self.out.display(),
            parent.display()
        );
        ensure!(
            !(self.replay_images && self.format == Format::Robosuite),
            "--replay-images is for robomimic files; robosuite's are always replayed"
        );
        Ok(())
    }
}

/// The SHA-256 of a file, lower-case hex.
pub fn sha256_hex(path: &Path) -> anyhow::Result<String> {
    let mut f = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let mut h = Sha256::new();
    std::io::copy(&mut f, &mut h).with_context(|| format!("reading {}", path.display()))?;
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// What an import wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportSummary {
    /// Episodes written.
    pub episodes: usize,
    /// The source's hash.
    pub sha256: String,
    /// The importer's report.
    pub report: import::ImportReport,
}

/// Import `args.file` into `args.out` with a started plant.
pub fn import_into(
    plant: &mut a3rnn_loop::plant::Plant,
    args: &ImportArgs,
    mut progress: impl FnMut(usize, usize, &str),
) -> anyhow::Result<ImportSummary> {
    let sha256 = sha256_hex(&args.file)?;
    let layout = match args.format {
        Format::Robosuite => Layout::Robosuite,
        Format::Robomimic => Layout::Robomimic,
    };
    let mut info = demo::recording_info(plant.hello(), args.ticks);
    let source = std::path::absolute(&args.file).unwrap_or_else(|_| args.file.clone());
    info.facts
        .insert("source".into(), source.display().to_string());
    info.facts.insert("source_sha256".into(), sha256.clone());
    info.facts
        .insert("source_format".into(), layout.name().into());
    info.facts
        .insert("pad_end".into(), args.pad_end.to_string());
    let opts = ImportOptions {
        ticks: args.ticks,
        tick_s: info.tick_seconds,
        pad_end: args.pad_end,
        replay_images: args.replay_images,
    };
    // Episodes stream into the writer; what the import found out goes into the metadata
    // record, written last. A refusal drops the writer and its temp file.
    let mut writer = DemosWriter::create(&args.out, &info)?;
    let report = import::import(plant, &args.file, layout, &opts, &mut progress, |ep| {
        writer.write_episode(&ep)
    })?;
    writer.add_facts(report_facts(&report)?)?;
    let episodes = writer.episodes() as usize;
    writer.finish()?;
    Ok(ImportSummary {
        episodes,
        sha256,
        report,
    })
}

/// The metadata facts of an import's report (ARCHITECTURE.md, "Imported demonstrations").
pub fn report_facts(report: &import::ImportReport) -> anyhow::Result<BTreeMap<String, String>> {
    let mut f = BTreeMap::new();
    f.insert(
        "source_env".into(),
        format!("{} {:?}", report.env.task, report.env.robots),
    );
    f.insert(
        "source_controller".into(),
        report
            .env
            .controller
            .clone()
            .unwrap_or_else(|| "unknown".into()),
    );
    f.insert(
        "source_episodes".into(),
        serde_json::to_string(&report.names)?,
    );
    f.insert("source_control_period".into(), report.period_s.to_string());
    f.insert("source_states_per_tick".into(), report.stride.to_string());
    f.insert(
        "targets".into(),
        match report.env.targets {
            import::Targets::Actions => "actions",
            import::Targets::NextJoints => "next_joints",
        }
        .into(),
    );
    f.insert("frames".into(), report.frames.clone());
    if let Some(flip) = report.flipped {
        f.insert("frames_flipped".into(), flip.to_string());
    }
    f.insert("padded_ticks".into(), report.padded.to_string());
    if let Some(c) = report.cube_half {
        // The source's own cube, in place of the plant's (a3 collect's) one.
        f.insert("cube_half".into(), format!("{c:?}"));
    }
    Ok(f)
}

/// Run `a3 import`.
pub fn run(args: &ImportArgs) -> anyhow::Result<()> {
    args.check()?;
    let t0 = Instant::now();
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed})",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix("import");
    bar.set_message("starting the simulator…");
    let mut plant = a3rnn_loop::plant::start()?;
    let s = import_into(&mut plant, args, |k, n, name| {
        bar.set_length(n as u64);
        bar.set_position(k as u64);
        bar.set_message(name.to_string());
    })
    .with_context(|| {
        format!(
            "importing {}; {} was not written",
            args.file.display(),
            args.out.display()
        )
    })?;
    plant.close()?;
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "episodes": s.episodes,
                "ticks": args.ticks,
                "frames": s.report.frames,
                "seconds": (seconds * 10.0).round() / 10.0,
                "out": args.out.display().to_string(),
                "source_sha256": s.sha256,
            })
        );
    } else {
        println!(
            "import: {} episodes of {} ticks from {} ({}, frames from {}) in {seconds:.1} s → {}",
            s.episodes,
            args.ticks,
            args.file.display(),
            s.report.env.task,
            s.report.frames,
            args.out.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_loop::import::{ImportReport, SourceEnv, Targets};
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: ImportArgs,
    }

    fn parse(argv: &[&str]) -> ImportArgs {
        Cli::try_parse_from(["a3"].iter().chain(argv)).unwrap().args
    }

    #[test]
    fn the_source_hash_is_the_files_sha256() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("abc");
        std::fs::write(&p, b"abc").unwrap();
        assert_eq!(
            sha256_hex(&p).unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn bad_flags_are_refused_by_name_before_the_simulator_starts() {
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("demo.hdf5");
        std::fs::write(&src, b"x").unwrap();
        let (s, d) = (src.to_str().unwrap(), dir.path().to_str().unwrap());
        let out = dir.path().join("o.mcap");
        let o = out.to_str().unwrap();
        assert!(parse(&["robosuite", s, "--out", o]).check().is_ok());
        let missing = dir.path().join("none.hdf5");
        let cases: &[(&[&str], &str)] = &[
            (&["robosuite", s, "--out", o, "--ticks", "1"], "--ticks 1"),
            (
                &["robosuite", s, "--out", o, "--ticks", "601"],
                "--ticks 601",
            ),
            (
                &["robosuite", missing.to_str().unwrap(), "--out", o],
                "no such file",
            ),
            (&["robosuite", s, "--out", d], "is a directory"),
            (&["robosuite", s, "--out", s], "same file as the source"),
            (
                &["robosuite", s, "--out", o, "--replay-images"],
                "--replay-images",
            ),
        ];
        for (argv, want) in cases {
            let err = parse(argv).check().unwrap_err().to_string();
            assert!(err.contains(want), "{argv:?}: {err}");
        }
        assert!(parse(&["robomimic", s, "--out", o, "--replay-images"])
            .check()
            .is_ok());
    }

    #[test]
    fn the_report_becomes_the_documented_metadata_keys() {
        let report = ImportReport {
            names: vec!["demo_1".into(), "demo_2".into()],
            env: SourceEnv {
                task: "Lift".into(),
                robots: vec!["Panda".into()],
                controller: Some("JOINT_POSITION".into()),
                targets: Targets::Actions,
            },
            period_s: 0.05,
            stride: 2,
            padded: 0,
            frames: "stored observations".into(),
            flipped: Some(true),
            cube_half: Some([0.02, 0.021, 0.0205]),
        };
        let f = report_facts(&report).unwrap();
        assert_eq!(f["source_env"], r#"Lift ["Panda"]"#);
        assert_eq!(f["source_controller"], "JOINT_POSITION");
        assert_eq!(f["source_episodes"], r#"["demo_1","demo_2"]"#);
        assert_eq!(f["source_control_period"], "0.05");
        assert_eq!(f["source_states_per_tick"], "2");
        assert_eq!(f["targets"], "actions");
        assert_eq!(f["frames"], "stored observations");
        assert_eq!(f["frames_flipped"], "true");
        assert_eq!(f["padded_ticks"], "0");
        assert_eq!(f["cube_half"], "[0.02, 0.021, 0.0205]");
        // None of them is a key the writer reserves.
        let mut w_info = a3rnn_data::dataset::DemosInfo {
            tick_seconds: 0.1,
            facts: BTreeMap::new(),
        };
        w_info.facts.extend(f);
        let dir = tempfile::tempdir().unwrap();
        assert!(DemosWriter::create(&dir.path().join("x.mcap"), &w_info).is_ok());
    }
}
