//! `a3 collect --out demos.mcap [--json] [--frames DIR]`: scripted demonstrations
//! in the simulator, each replayed by its joint targets alone and kept only if the
//! replay lifts the cube.
//!
//! The demonstration itself renders nothing (it only needs the Jacobian); the replay
//! renders every tick and is what gets recorded, so the data is exactly what the
//! recorded commands produce.
//!
//! Nothing is lost: every flag is checked before the simulator starts
//! ([`CollectArgs::check`]); the recording goes to a temp file beside `--out` and
//! replaces it only when every demonstration asked for was kept, so a run that
//! fails (the simulator dies, a demonstration keeps failing) or is interrupted
//! leaves the previous `--out` exactly as it was. The `--frames` PNGs are written
//! after the recording, for a finished recording only. `--check` reads an existing
//! recording instead (complete, every value valid) and prints its episode count.
use a3rnn_data::dataset::mcap_io::{read_recording, DemosInfo, DemosWriter};
use a3rnn_data::dataset::Episode;
use a3rnn_loop::demo::{self, DemoSpec, Region};
use anyhow::{ensure, Context};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `a3 collect`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Example (15 demonstrations at 3 cube places, ~10 min):\n  a3 collect --out runs/demos.mcap --frames runs/demo-frames --json\n  a3 collect --check --out runs/demos.mcap   # is it a finished, valid recording?"
)]
pub struct CollectArgs {
    /// Output recording (replaced only by a finished recording).
    #[arg(long, default_value = "demos.mcap")]
    pub out: PathBuf,
    /// Cube places: y coordinates on a line across the table, metres (each within ±0.3).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "-0.1,0,0.1"
    )]
    pub places_y: Vec<f32>,
    /// x coordinate of the cube places, metres (within ±0.3).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub place_x: f32,
    /// Demonstrations kept per place (1..=99).
    #[arg(long, default_value_t = 5)]
    pub per_place: u32,
    /// Draw the cube places uniformly from this region of the table instead of
    /// --places-y/--place-x: "X0:X1,Y0:Y1" (metres, table frame; seeded by
    /// --seed), one demonstration per place, --episodes of them.
    #[arg(long, value_parser = parse_region, allow_hyphen_values = true,
          conflicts_with_all = ["places_y", "place_x", "per_place"], requires = "episodes")]
    pub region: Option<Region>,
    /// With --region: demonstrations, each at its own sampled place (1..=100).
    #[arg(long, requires = "region")]
    pub episodes: Option<u32>,
    /// Attempts per demonstration before giving up on it (each with a new seed; 1..=100).
    #[arg(long, default_value_t = 3)]
    pub max_tries: u32,
    /// Base seed; demonstration seeds derive from it.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also save a few frames of every kept episode as PNG (4× enlarged) in this directory.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// End with one JSON line: episodes_tried, episodes_kept, seconds, out.
    #[arg(long)]
    pub json: bool,
    /// Record nothing: read the existing --out (finished, every value valid) and
    /// print its episode count; exit status 1 with the reason if it is refused.
    #[arg(long = "check")]
    pub check_only: bool,
}

/// clap value parser for `--region "X0:X1,Y0:Y1"`.
pub fn parse_region(s: &str) -> Result<Region, String> {
    let axes: Vec<&str> = s.split(',').map(str::trim).collect();
    let bad = || format!("`{s}`: write the region as X0:X1,Y0:Y1 (metres)");
    if axes.len() != 2 {
        return Err(bad());
    }
    let mut r = [[0f32; 2]; 2];
    for (k, a) in axes.iter().enumerate() {
        let f: Vec<&str> = a.split(':').map(str::trim).collect();
        if f.len() != 2 {
            return Err(bad());
        }
        for (i, v) in f.iter().enumerate() {
            r[k][i] = v.parse().map_err(|e| format!("`{a}`: {e}"))?;
        }
    }
    Region::new(r[0], r[1]).map_err(|e| e.to_string())
}

/// Ticks whose frames `--frames` saves: start, above the cube, grasp, lifted, end.
const FRAME_TICKS: [usize; 5] = [0, 40, 66, 100, 119];
/// Largest |x| and |y| of a cube place, metres (the plant's).
pub use a3rnn_loop::plant::MAX_PLACE_M;
/// Most cube places (`--places-y` entries): demonstration seeds give each place a block of 10 000.
pub const MAX_PLACES: usize = 100;
/// Most demonstrations per place: each gets a block of 100 seeds.
pub const MAX_PER_PLACE: u32 = 99;
/// Most attempts per demonstration (its block of 100 seeds).
pub const MAX_TRIES: u32 = 100;

impl CollectArgs {
    /// Check every flag, before the simulator starts or a file is touched;
    /// the error names the flag.
    pub fn check(&self) -> anyhow::Result<()> {
        ensure!(
            !self.places_y.is_empty(),
            "--places-y needs at least one place"
        );
        ensure!(
            self.places_y.len() <= MAX_PLACES,
            "--places-y has {} places, at most {MAX_PLACES}",
            self.places_y.len()
        );
        for &y in &self.places_y {
            ensure!(
                y.is_finite() && y.abs() <= MAX_PLACE_M,
                "--places-y {y}: a place must be a number of metres within ±{MAX_PLACE_M} (on the table)"
            );
        }
        ensure!(
            self.place_x.is_finite() && self.place_x.abs() <= MAX_PLACE_M,
            "--place-x {}: must be a number of metres within ±{MAX_PLACE_M} (on the table)",
            self.place_x
        );
        if let Some(n) = self.episodes {
            ensure!(
                (1..=MAX_PLACES as u32).contains(&n),
                "--episodes {n}: must be 1..={MAX_PLACES} (each sampled place gets its block of seeds)"
            );
        }
        ensure!(
            (1..=MAX_PER_PLACE).contains(&self.per_place),
            "--per-place {}: must be 1..={MAX_PER_PLACE}",
            self.per_place
        );
        ensure!(
            (1..=MAX_TRIES).contains(&self.max_tries),
            "--max-tries {}: must be 1..={MAX_TRIES}",
            self.max_tries
        );
        ensure!(
            self.seed <= (u64::MAX - 999_999) / 1_000_000,
            "--seed {}: demonstration seeds are seed·10⁶ + …, so it must be at most {}",
            self.seed,
            (u64::MAX - 999_999) / 1_000_000
        );
        ensure!(
            !self.out.is_dir(),
            "--out {} is a directory; name the recording file",
            self.out.display()
        );
        if !self.check_only {
            a3rnn_data::fsutil::check_output("--out", &self.out, &[])?;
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
        }
        if let Some(dir) = &self.frames {
            ensure!(
                !dir.exists() || dir.is_dir(),
                "--frames {} exists and is not a directory",
                dir.display()
            );
        }
        Ok(())
    }

    /// Make the `--frames` folder and prove it writable, before the first
    /// demonstration (not after the whole collection).
    fn prepare_frames(&self) -> anyhow::Result<()> {
        let Some(dir) = &self.frames else {
            return Ok(());
        };
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--frames {}: cannot create the folder", dir.display()))?;
        let probe = dir.join(format!(".a3-write-probe-{}", std::process::id()));
        std::fs::write(&probe, b"")
            .with_context(|| format!("--frames {}: the folder is not writable", dir.display()))?;
        let _ = std::fs::remove_file(&probe);
        Ok(())
    }

    /// The cube places and how many demonstrations each gets: the fixed places
    /// (`--places-y` at `--place-x`, `--per-place` each), or `--episodes` places
    /// drawn from `--region`, one each.
    pub fn places(&self) -> Vec<([f32; 2], u32)> {
        match (&self.region, self.episodes) {
            (Some(r), Some(n)) => r
                .sample(n as usize, self.seed)
                .into_iter()
                .map(|p| (p, 1))
                .collect(),
            _ => self
                .places_y
                .iter()
                .map(|&y| ([self.place_x, y], self.per_place))
                .collect(),
        }
    }

    /// Demonstrations asked for.
    pub fn total(&self) -> u64 {
        self.places().iter().map(|p| p.1 as u64).sum()
    }

    /// Seed of attempt `attempt` of demonstration `k` at place `place`.
    pub fn demo_seed(&self, place: usize, k: u32, attempt: u32) -> u64 {
        self.seed * 1_000_000 + place as u64 * 10_000 + k as u64 * 100 + attempt as u64
    }

    /// The facts of the recording's metadata record that come from these flags.
    fn facts(&self) -> BTreeMap<String, String> {
        let mut f = BTreeMap::new();
        f.insert("seed".into(), self.seed.to_string());
        f.insert(
            "places_y".into(),
            serde_json::to_string(&self.places_y).unwrap_or_default(),
        );
        f.insert("place_x".into(), self.place_x.to_string());
        f.insert("per_place".into(), self.per_place.to_string());
        f.insert("max_tries".into(), self.max_tries.to_string());
        if let (Some(r), Some(n)) = (&self.region, self.episodes) {
            // The fixed-place keys do not apply to a region's recording.
            for k in ["places_y", "place_x", "per_place"] {
                f.remove(k);
            }
            f.insert("region".into(), r.spec());
            // Not `episodes`: the writer sets that key itself (the count it wrote).
            f.insert("region_episodes".into(), n.to_string());
        }
        f
    }
}

/// The `--frames` ticks of each kept episode: `(tick, RGB frame)`.
pub type KeptFrames = Vec<Vec<(usize, Vec<u8>)>>;

/// What one attempt at a demonstration gave.
pub enum Attempt {
    /// The replay lifted the cube: record this episode.
    Kept(Episode),
    /// Not kept (the reason is printed); the next attempt gets a new seed.
    Retry(String),
}

/// How a collection went.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CollectReport {
    /// Attempts made.
    pub tried: u32,
    /// Episodes recorded.
    pub kept: u32,
}

/// The collection loop, with the simulator behind `attempt` (the plant in
/// [`run`], a fake in tests): every demonstration asked for, up to
/// `--max-tries` attempts each, written to `args.out` only if all were kept.
/// An error from `attempt` ends the run; in every failure `args.out` is left as
/// it was. Returns the kept episodes' `--frames` ticks with the report.
pub fn collect_into(
    args: &CollectArgs,
    info: &DemosInfo,
    bar: &ProgressBar,
    mut attempt: impl FnMut(&DemoSpec) -> anyhow::Result<Attempt>,
) -> anyhow::Result<(CollectReport, KeptFrames)> {
    let mut info = info.clone();
    info.facts.extend(args.facts());
    let mut writer = DemosWriter::create(&args.out, &info)?;
    let (mut tried, mut kept) = (0u32, 0u32);
    let mut frames = Vec::new();
    let region = args.region.is_some();
    for (place, (xy, count)) in args.places().into_iter().enumerate() {
        for k in 0..count {
            for a in 0..args.max_tries {
                let seed = args.demo_seed(place, k, a);
                let mut spec = DemoSpec::new(place as u32, xy, seed);
                if region {
                    // A sampled place is already random: no ±5 mm jitter on top, so
                    // the recorded place is the sample and stays inside the region.
                    spec.cube_xy = xy;
                }
                tried += 1;
                bar.set_message(format!("(tried {tried}) place {place} demo {k}"));
                match attempt(&spec)? {
                    Attempt::Retry(why) => {
                        bar.println(format!(
                            "demo place {place} #{k} seed {seed}: {why}; retrying"
                        ));
                    }
                    Attempt::Kept(ep) => {
                        writer.write_episode(&ep)?;
                        frames.push(
                            FRAME_TICKS
                                .iter()
                                .filter(|&&t| t < ep.len())
                                .map(|&t| (t, ep.frame(t).to_vec()))
                                .collect(),
                        );
                        kept += 1;
                        bar.inc(1);
                        break;
                    }
                }
            }
        }
    }
    let report = CollectReport { tried, kept };
    ensure!(
        kept as u64 == args.total(),
        "only {kept} of the {} demonstrations asked for were kept ({tried} tried); {} was not \
         written and is as it was (raise --max-tries or try another --seed)",
        args.total(),
        args.out.display()
    );
    writer.finish()?;
    Ok((report, frames))
}

/// `a3 collect --check`: read the recording, report it.
fn check_recording(args: &CollectArgs) -> anyhow::Result<()> {
    let bytes =
        std::fs::read(&args.out).with_context(|| format!("reading {}", args.out.display()))?;
    let rec = read_recording(&bytes).with_context(|| format!("in {}", args.out.display()))?;
    let ticks: usize = rec.episodes.iter().map(|e| e.len()).sum();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "out": args.out.display().to_string(),
                "episodes": rec.episodes.len(),
                "ticks": ticks,
                "complete": true,
            })
        );
    } else {
        println!(
            "collect --check: {} is a finished recording of {} episodes ({ticks} ticks)",
            args.out.display(),
            rec.episodes.len()
        );
    }
    Ok(())
}

/// Run `a3 collect`.
pub fn run(args: &CollectArgs) -> anyhow::Result<()> {
    args.check()?;
    if args.check_only {
        return check_recording(args);
    }
    args.prepare_frames()?;
    let t0 = Instant::now();
    let bar = ProgressBar::new(args.total());
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} kept {msg} ({elapsed})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("collect");
    bar.set_message("starting the simulator…");
    let mut plant = a3rnn_loop::plant::start()?;
    let info = demo::recording_info(plant.hello(), demo::TICKS);
    let (report, frames) = collect_into(args, &info, &bar, |spec| {
        let seed = spec.seed;
        let shown = demo::demonstrate(&mut plant, spec, false)
            .with_context(|| format!("demonstration seed {seed}"))?;
        if !shown.lifted() {
            return Ok(Attempt::Retry(
                "the demonstration did not lift the cube".into(),
            ));
        }
        let replayed = demo::replay(&mut plant, spec, &shown.commands(), true)
            .with_context(|| format!("replay seed {seed}"))?;
        if !replayed.lifted() {
            return Ok(Attempt::Retry(
                "the replay by joint targets did not lift the cube".into(),
            ));
        }
        Ok(Attempt::Kept(replayed.to_episode()?))
    })?;
    plant.close()?;
    if let Some(dir) = &args.frames {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (i, ep) in frames.iter().enumerate() {
            save_frames(dir, i, ep)?;
        }
    }
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "episodes_tried": report.tried,
                "episodes_kept": report.kept,
                "seconds": (seconds * 10.0).round() / 10.0,
                "out": args.out.display().to_string(),
            })
        );
    } else {
        println!(
            "collect: kept {} of {} demonstrations in {seconds:.1} s → {}",
            report.kept,
            report.tried,
            args.out.display()
        );
    }
    Ok(())
}

/// Save the `(tick, frame)` pairs of episode `index` as `ep{index}_t{tick}.png`,
/// enlarged 4× (each written atomically).
fn save_frames(dir: &Path, index: usize, frames: &[(usize, Vec<u8>)]) -> anyhow::Result<()> {
    use a3rnn_runtime::config::cap;
    for (t, frame) in frames {
        let img = image::RgbImage::from_raw(cap::IMG as u32, cap::IMG as u32, frame.clone())
            .context("frame size")?;
        let big = image::imageops::resize(
            &img,
            4 * cap::IMG as u32,
            4 * cap::IMG as u32,
            image::imageops::FilterType::Nearest,
        );
        let path = dir.join(format!("ep{index:02}_t{t:03}.png"));
        a3rnn_data::fsutil::atomic_write_bytes(&path, &a3rnn_train::plot::png_bytes(&big)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: CollectArgs,
    }

    fn parse(extra: &[&str]) -> CollectArgs {
        Cli::try_parse_from(["a3"].iter().chain(extra))
            .unwrap()
            .args
    }

    #[test]
    fn every_bad_flag_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("d.mcap");
        let out = out.to_str().unwrap();
        assert!(parse(&["--out", out]).check().is_ok());
        let cases: &[(&[&str], &str)] = &[
            (&["--places-y", "nan"], "--places-y"),
            (&["--places-y", "0,inf"], "--places-y"),
            (&["--places-y", "2"], "--places-y"),
            (&["--place-x", "-1e30"], "--place-x"),
            (&["--place-x", "NaN"], "--place-x"),
            (&["--per-place", "0"], "--per-place"),
            (&["--per-place", "100"], "--per-place"),
            (&["--max-tries", "0"], "--max-tries"),
            (&["--seed", "18446744073709551615"], "--seed"),
        ];
        for (flags, name) in cases {
            let mut argv = vec!["--out", out];
            argv.extend_from_slice(flags);
            let err = parse(&argv).check().unwrap_err().to_string();
            assert!(err.contains(name), "{flags:?}: {err}");
        }
        let err = parse(&["--out", dir.path().to_str().unwrap()])
            .check()
            .unwrap_err()
            .to_string();
        assert!(err.contains("directory"), "{err}");
        let missing = dir.path().join("no/such/d.mcap");
        let err = parse(&["--out", missing.to_str().unwrap()])
            .check()
            .unwrap_err()
            .to_string();
        assert!(err.contains("does not exist"), "{err}");
    }

    #[test]
    fn a_region_gives_seeded_places_one_demonstration_each_and_its_metadata() {
        let a = parse(&["--region", "-0.05:0.05,-0.15:0.15", "--episodes", "30"]);
        a.check().unwrap();
        let p = a.places();
        assert_eq!(p.len(), 30);
        assert_eq!(a.total(), 30);
        assert!(p
            .iter()
            .all(|&(xy, n)| n == 1 && a.region.unwrap().contains(xy)));
        assert_eq!(
            p,
            parse(&["--region", "-0.05:0.05,-0.15:0.15", "--episodes", "30"]).places()
        );
        let other = parse(&[
            "--region",
            "-0.05:0.05,-0.15:0.15",
            "--episodes",
            "30",
            "--seed",
            "2",
        ]);
        assert_ne!(p, other.places());
        let f = a.facts();
        assert_eq!(f["region"], "-0.05:0.05,-0.15:0.15");
        assert_eq!(f["region_episodes"], "30");
        assert!(!f.contains_key("places_y") && !f.contains_key("per_place"));
        // No fact takes a key the MCAP writer sets itself (it would refuse the recording).
        for facts in [&f, &parse(&[]).facts()] {
            let clash: Vec<_> = a3rnn_data::dataset::mcap_io::RESERVED_KEYS
                .iter()
                .filter(|k| facts.contains_key(**k))
                .collect();
            assert!(clash.is_empty(), "{clash:?}");
        }
        // The fixed places are unchanged by the option's existence.
        let d = parse(&[]).places();
        assert_eq!(d, [([0.0, -0.1], 5), ([0.0, 0.0], 5), ([0.0, 0.1], 5)]);
    }

    #[test]
    fn region_flags_are_refused_with_their_reason() {
        let refuse = |argv: &[&str]| match Cli::try_parse_from(["a3"].iter().chain(argv)) {
            Ok(c) => c.args.check().unwrap_err().to_string(),
            Err(e) => e.to_string(),
        };
        assert!(refuse(&["--region", "0:0.1,0:0.1"]).contains("--episodes"));
        assert!(refuse(&["--episodes", "5"]).contains("--region"));
        assert!(refuse(&["--region", "0.1:0,0:0.1", "--episodes", "5"]).contains("FROM ≤ TO"));
        assert!(refuse(&["--region", "0:0.1", "--episodes", "5"]).contains("X0:X1,Y0:Y1"));
        assert!(refuse(&["--region", "0:0.5,0:0.1", "--episodes", "5"]).contains("within ±"));
        assert!(refuse(&["--region", "0:a,0:0.1", "--episodes", "5"]).contains("invalid float"));
        let e = refuse(&[
            "--region",
            "0:0.1,0:0.1",
            "--episodes",
            "5",
            "--per-place",
            "2",
        ]);
        assert!(e.contains("cannot be used with"), "{e}");
        assert!(refuse(&["--region", "0:0.1,0:0.1", "--episodes", "0"]).contains("--episodes 0"));
        assert!(refuse(&["--region", "0:0.1,0:0.1", "--episodes", "101"]).contains("1..=100"));
    }

    #[test]
    fn seeds_of_different_attempts_never_collide_within_the_limits() {
        let a = parse(&["--per-place", "99", "--max-tries", "100"]);
        let mut seen = std::collections::HashSet::new();
        for place in 0..3 {
            for k in 0..99 {
                for t in 0..100 {
                    assert!(seen.insert(a.demo_seed(place, k, t)));
                }
            }
        }
    }
}
