//! `a3 eval`: a policy drives the simulated Panda in closed loop at the cube
//! places the checkpoint was trained on and at held-out places between them:
//! the checkpoint's f32 model, or with `--blob` the fixed-point step of that
//! blob (in process). The loop itself is [`a3rnn_loop::control::run_episode`]; its
//! per-tick rules (normalisation, the gripper rule, the held command) are in
//! `control`'s docs. An episode succeeds if the task's success flag (cube
//! lifted) is up at any tick.
use crate::limits;
use a3rnn_data::blob_writer::AlignedBlob;
use a3rnn_loop::control::{FixedPolicy, Policy};
use a3rnn_loop::demo::{STEPS_PER_TICK, TICKS};
pub use a3rnn_loop::eval::{evaluate, EpisodeResult, Episodes, EvalReport};
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::A3Model;
use a3rnn_train::policy::TrainablePolicy;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// The episodes `a3 eval` and `a3 verify` run (one set of flags for both).
#[derive(clap::Args, Debug, Clone, PartialEq)]
pub struct EpisodeArgs {
    /// Episodes at the trained cube places (cycled through the places).
    #[arg(long, default_value_t = 3, value_parser = limits::episodes)]
    pub episodes: usize,
    /// Episodes at held-out places between the trained ones (default: --episodes).
    #[arg(long, value_parser = limits::episodes)]
    pub held_out_episodes: Option<usize>,
    /// Ticks per episode (default: the demonstrations' length).
    #[arg(long, default_value_t = TICKS, value_parser = limits::ticks)]
    pub ticks: usize,
    /// Control steps the plant holds each command (default: the demonstrations' tick).
    #[arg(long, default_value_t = STEPS_PER_TICK, value_parser = limits::repeat)]
    pub repeat: u16,
    /// First plant reset seed (episode k uses seed + k).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Cube places to evaluate at, one episode each, in the task's table frame
    /// (metres): "x,y;x,y;…". Instead of the trained and held-out places.
    #[arg(long, value_parser = crate::limits::places, allow_hyphen_values = true, conflicts_with_all = ["episodes", "held_out_episodes", "grid"])]
    pub places: Option<Places>,
    /// A grid of cube places, one episode each: "X0:X1:NX,Y0:Y1:NY" (metres; NX × NY
    /// places from X0 to X1 and Y0 to Y1, both ends included).
    #[arg(long, value_parser = crate::limits::grid, allow_hyphen_values = true, conflicts_with_all = ["episodes", "held_out_episodes"])]
    pub grid: Option<Places>,
    /// Write the success map to this PNG: one cell per cube place, coloured by
    /// the share of its episodes that lifted (red 0 → green 1), with its
    /// successes/tries and the closest approach; trained places ringed.
    #[arg(long)]
    pub map: Option<PathBuf>,
}

/// A list of cube places parsed from `--places` or `--grid`.
#[derive(Clone, Debug, PartialEq)]
pub struct Places(pub Vec<[f32; 2]>);

impl EpisodeArgs {
    /// The loop's plan of these flags.
    pub fn episodes(&self) -> Episodes {
        Episodes {
            episodes: self.episodes,
            held_out_episodes: self.held_out_episodes.unwrap_or(self.episodes),
            ticks: self.ticks,
            repeat: self.repeat,
            seed: self.seed,
            places: self
                .places
                .as_ref()
                .or(self.grid.as_ref())
                .map_or(Vec::new(), |p| p.0.clone()),
        }
    }
}

impl Default for EpisodeArgs {
    fn default() -> Self {
        EpisodeArgs {
            episodes: 3,
            held_out_episodes: None,
            ticks: TICKS,
            repeat: STEPS_PER_TICK,
            seed: 1_000_000,
            places: None,
            grid: None,
            map: None,
        }
    }
}

/// Arguments of `a3 eval`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Examples:\n  a3 eval --checkpoint models/default/ckpt.safetensors --episodes 9 --held-out-episodes 4\n  a3 eval --checkpoint models/default/ckpt.safetensors --blob models/default/model.a3b --json"
)]
pub struct EvalArgs {
    /// Checkpoint written by `a3 train` (its trained cube places and bounds;
    /// its f32 model drives the loop unless `--blob` is given).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Drive the loop with this model blob's fixed-point step instead (the
    /// blob `a3 quantize` made of the checkpoint).
    #[arg(long)]
    pub blob: Option<PathBuf>,
    /// Which episodes run.
    #[command(flatten)]
    pub episodes: EpisodeArgs,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// One line for an episode that ended.
pub fn episode_line(r: &EpisodeResult) -> String {
    format!(
        "{} place ({:+.3}, {:+.3}) seed {}: {}",
        if r.held_out { "held-out" } else { "trained " },
        r.cube_xy[0],
        r.cube_xy[1],
        r.seed,
        match r.lifted_at {
            Some(t) => format!("lifted at tick {t}"),
            None => format!(
                "not lifted (closest {:.1} cm, gripper closed at {}, cube rose {:.1} cm)",
                100.0 * r.approach.closest_m,
                r.approach
                    .closed_at
                    .map_or("never".to_string(), |t| format!("tick {t}")),
                100.0 * r.approach.cube_rise_m
            ),
        }
    )
}

/// Print the report: a line per episode as it ends, then the summary.
pub fn print_report(r: &EvalReport, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(r)?);
    } else {
        println!(
            "trained places: {}/{} lifted ({:.0}%); held-out places: {}/{} lifted ({:.0}%)",
            r.successes,
            r.episodes,
            100.0 * r.success_rate,
            r.held_out_successes,
            r.held_out_episodes,
            100.0 * r.held_out_success_rate
        );
        println!("{}", attention_line(&r.attention));
    }
    Ok(())
}

/// Refuse a `--map` that is one of `inputs` or not a plain file path (before any work).
pub fn check_map(ep: &EpisodeArgs, inputs: &[(&str, &Path)]) -> Result<()> {
    match &ep.map {
        Some(m) => a3rnn_data::fsutil::check_output("--map", m, inputs),
        None => Ok(()),
    }
}

/// Write `--map` (if asked) from the episodes; says where unless `json`.
pub fn write_map(
    ep: &EpisodeArgs,
    per_episode: &[EpisodeResult],
    trained: &[[f32; 2]],
    what: &str,
    json: bool,
) -> Result<()> {
    let Some(path) = &ep.map else {
        return Ok(());
    };
    let cells = a3rnn_loop::map::cells(per_episode);
    let lifted: usize = cells.iter().map(|c| c.successes).sum();
    let tries: usize = cells.iter().map(|c| c.tries).sum();
    let title = format!(
        "{what}: {lifted}/{tries} lifted over {} places",
        cells.len()
    );
    a3rnn_loop::map::write_png(path, &cells, trained, &title)
        .with_context(|| format!("writing the success map {}", path.display()))?;
    if !json {
        println!("success map → {}", path.display());
    }
    Ok(())
}

/// `a3 eval`: load the checkpoint, start the plant, run the episodes.
pub fn run(args: &EvalArgs) -> Result<()> {
    let mut inputs = vec![("--checkpoint", args.checkpoint.as_path())];
    if let Some(b) = &args.blob {
        inputs.push(("--blob", b.as_path()));
    }
    check_map(&args.episodes, &inputs)?;
    let ckpt = Checkpoint::load(&args.checkpoint)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let blob = match &args.blob {
        Some(p) => Some(AlignedBlob::read(p).with_context(|| format!("reading {}", p.display()))?),
        None => None,
    };
    let mut f32_policy = TrainablePolicy::new(&model, &params, ckpt.bounds);
    let parsed = match &blob {
        Some(b) => Some(
            b.parse()
                .map_err(|e| anyhow::anyhow!("blob refused: {e}"))?,
        ),
        None => None,
    };
    if let (Some(b), Some(path)) = (&parsed, &args.blob) {
        ckpt.ensure_blob_matches(b, &format!("--blob {}", path.display()))?;
    }
    let mut fixed = match &parsed {
        Some(b) => Some(FixedPolicy::new(b)?),
        None => None,
    };
    let policy: &mut dyn Policy = match fixed.as_mut() {
        Some(f) => f,
        None => &mut f32_policy,
    };
    let mut plant = a3rnn_loop::plant::start()?;
    let report = evaluate(
        policy,
        &ckpt.places,
        &mut plant,
        &args.episodes.episodes(),
        |r| {
            if !args.json {
                println!("{}", episode_line(r));
            }
        },
    );
    let closed = plant.close();
    let report = report?;
    closed.context("closing the plant")?;
    print_report(&report, args.json)?;
    let what = if args.blob.is_some() {
        "a3 eval --blob (fixed point)"
    } else {
        "a3 eval (f32)"
    };
    write_map(
        &args.episodes,
        &report.per_episode,
        &ckpt.places,
        what,
        args.json,
    )
}

/// The closed-loop judge's line (Table I's rule, `a3 judge`'s numbers, on the episodes
/// just run: the reach phase ends when the policy first closes the gripper).
pub fn attention_line(v: &a3rnn_loop::judge::Verdict) -> String {
    format!(
        "closed-loop attention: TD {} on the cube — {:.1} % of {} reach-phase ticks within {} px \
         (needs {:.0} %), nearest TD point {:.1} px from the cube on average",
        if v.settled { "SETTLED" } else { "not settled" },
        100.0 * v.share_within,
        v.ticks,
        v.rule.radius_px,
        100.0 * v.rule.share,
        v.mean_nearest_px
    )
}
