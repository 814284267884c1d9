//! `a3 collect --out demos.mcap [--json] [--frames DIR]`: scripted demonstrations
//! in the simulator, each replayed by its joint targets alone and kept only if the
//! replay lifts the cube.
//!
//! The demonstration itself renders nothing (it only needs the Jacobian); the replay
//! renders every tick and is what gets recorded, so the data is exactly what the
//! recorded commands produce.
use crate::dataset::mcap_io::{DemosInfo, DemosWriter};
use crate::demo::{self, DemoSpec};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `a3 collect`.
#[derive(clap::Args, Debug)]
pub struct CollectArgs {
    /// Output recording.
    #[arg(long, default_value = "demos.mcap")]
    pub out: PathBuf,
    /// Cube places: y coordinates on a line across the table, metres.
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        default_value = "-0.1,0,0.1"
    )]
    pub places_y: Vec<f32>,
    /// x coordinate of the cube places, metres.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub place_x: f32,
    /// Demonstrations kept per place.
    #[arg(long, default_value_t = 5)]
    pub per_place: u32,
    /// Attempts per demonstration before giving up on it (each with a new seed).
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
}

/// Ticks whose frames `--frames` saves: start, above the cube, grasp, lifted, end.
const FRAME_TICKS: [usize; 5] = [0, 40, 66, 100, 119];

/// Run `a3 collect`.
pub fn run(args: &CollectArgs) -> anyhow::Result<()> {
    let t0 = Instant::now();
    anyhow::ensure!(
        !args.places_y.is_empty(),
        "--places-y needs at least one place"
    );
    if let Some(dir) = &args.frames {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let total = args.places_y.len() as u64 * args.per_place as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} kept {msg} ({elapsed})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_prefix("collect");
    bar.set_message("starting the simulator…");
    let mut plant = crate::plant::start()?;
    let hello = plant.hello().clone();
    let mut facts = BTreeMap::new();
    facts.insert("plant".into(), hello.software.clone());
    facts.insert("control_freq".into(), hello.control_freq.to_string());
    facts.insert("kp".into(), hello.kp.to_string());
    facts.insert("steps_per_tick".into(), demo::STEPS_PER_TICK.to_string());
    facts.insert("ticks".into(), demo::TICKS.to_string());
    facts.insert("gripper_smooth".into(), demo::GRIPPER_SMOOTH.to_string());
    facts.insert("cube_half".into(), format!("{:?}", hello.cube_half));
    let info = DemosInfo {
        tick_seconds: demo::STEPS_PER_TICK as f64 / hello.control_freq as f64,
        facts,
    };
    let mut writer = DemosWriter::create(&args.out, &info)?;
    let (mut tried, mut kept) = (0u32, 0u32);
    for (place, &y) in args.places_y.iter().enumerate() {
        for k in 0..args.per_place {
            for attempt in 0..args.max_tries {
                let seed =
                    args.seed * 1_000_000 + place as u64 * 10_000 + k as u64 * 100 + attempt as u64;
                let spec = DemoSpec::new(place as u32, [args.place_x, y], seed);
                tried += 1;
                bar.set_message(format!("(tried {tried}) place {place} demo {k}"));
                let shown = demo::demonstrate(&mut plant, &spec, false)
                    .with_context(|| format!("demonstration seed {seed}"))?;
                if !shown.lifted() {
                    bar.println(format!(
                        "demo place {place} #{k} seed {seed}: the demonstration did not lift the cube; retrying"
                    ));
                    continue;
                }
                let replayed = demo::replay(&mut plant, &spec, &shown.commands(), true)
                    .with_context(|| format!("replay seed {seed}"))?;
                if !replayed.lifted() {
                    bar.println(format!(
                        "demo place {place} #{k} seed {seed}: the replay by joint targets did not lift the cube; retrying"
                    ));
                    continue;
                }
                let ep = replayed.to_episode()?;
                writer.write_episode(&ep)?;
                if let Some(dir) = &args.frames {
                    save_frames(dir, kept, &ep)?;
                }
                kept += 1;
                bar.inc(1);
                break;
            }
        }
    }
    writer.finish()?;
    plant.close()?;
    bar.finish_and_clear();
    let seconds = t0.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "episodes_tried": tried,
                "episodes_kept": kept,
                "seconds": (seconds * 10.0).round() / 10.0,
                "out": args.out.display().to_string(),
            })
        );
    } else {
        println!(
            "collect: kept {kept} of {tried} demonstrations in {seconds:.1} s → {}",
            args.out.display()
        );
    }
    anyhow::ensure!(
        kept as u64 == total,
        "only {kept} of the {total} demonstrations asked for were kept"
    );
    Ok(())
}

/// Save [`FRAME_TICKS`] of episode `index` as `ep{index}_t{tick}.png`, enlarged 4×.
fn save_frames(dir: &Path, index: u32, ep: &crate::dataset::Episode) -> anyhow::Result<()> {
    use a3rnn_runtime::config::cap;
    for &t in FRAME_TICKS.iter().filter(|&&t| t < ep.len()) {
        let img = image::RgbImage::from_raw(cap::IMG as u32, cap::IMG as u32, ep.frame(t).to_vec())
            .context("frame size")?;
        let big = image::imageops::resize(
            &img,
            4 * cap::IMG as u32,
            4 * cap::IMG as u32,
            image::imageops::FilterType::Nearest,
        );
        let path = dir.join(format!("ep{index:02}_t{t:03}.png"));
        big.save(&path)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
