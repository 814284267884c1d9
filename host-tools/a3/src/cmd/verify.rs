//! `a3 verify`: the firmware process (`firmware-sim` on a flash image) drives
//! the simulated Panda in closed loop, at the checkpoint's trained cube places
//! and at held-out places between them (the episode plan of `a3 eval`). On
//! every tick the host also runs the checkpoint's f32 model on the same
//! observation (its own recurrent state and gripper rule, never fed back to
//! the plant) and measures how far the firmware's command is from it.
//!
//! Reported: success rates, fixed-vs-f32 divergence (joint targets in % of
//! each joint's range, TD and BU points in image pixels, gripper decisions
//! that differ), the firmware's tick cost (measured around `step` by the
//! firmware: wall-clock ns on the host) with deadline misses against
//! `--deadline-ms`, and the link's fault counters. `--record` writes the
//! session (`a3rnn_loop::session`) for `a3 replay` and Foxglove.
use super::eval::{episode_line, EpisodeArgs};
use crate::limits;
use a3rnn_firmware_sim::link::{BootStatus, Faults, LINK_VERSION};
use a3rnn_loop::control::firmware::{action_of, FirmwarePolicy};
use a3rnn_loop::control::{run_episode, Action, Policy};
use a3rnn_loop::eval::{summarize, EpisodeResult, EvalReport};
use a3rnn_loop::link::{FirmwareLink, LinkOptions, Target};
pub use a3rnn_loop::measure::{cost_unit, Divergence, DivergenceReport, TickCost};
use a3rnn_loop::plant::protocol::ARM_JOINTS;
use a3rnn_loop::session::{EpisodeRec, F32Rec, SessionInfo, SessionWriter, TickRec};
use a3rnn_runtime::config::JointBounds;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::A3Model;
use a3rnn_train::policy::TrainablePolicy;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `a3 verify`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Example:\n  a3 flash runs/model.a3b --image runs/flash.bin\n  \
    a3 verify --image runs/flash.bin --checkpoint runs/a3rnn-look-s0/ckpt.safetensors \\\n    \
    --episodes 3 --held-out-episodes 2 --record runs/session.mcap"
)]
pub struct VerifyArgs {
    /// Flash image the firmware boots (written by `a3 flash`).
    #[arg(long)]
    pub image: PathBuf,
    /// The checkpoint the image's blob was quantized from: its f32 model runs
    /// beside the firmware, and it names the trained places and joint bounds.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Which episodes run.
    #[command(flatten)]
    pub episodes: EpisodeArgs,
    /// Record the session (observations, commands, f32 commands, attention
    /// over the image) to this MCAP file, for `a3 replay` and Foxglove.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write pictures of what the firmware looked at (its TD points as rings,
    /// BU points as dots, over the camera frame) to this folder: five ticks
    /// per episode, `epNN_tTTT.png`.
    #[arg(long)]
    pub frames: Option<PathBuf>,
    /// Tick budget: a tick whose cost is above it counts as a deadline miss
    /// (default: the 0.1 s control tick).
    #[arg(long, default_value_t = 100.0, value_parser = limits::deadline_ms, allow_hyphen_values = true)]
    pub deadline_ms: f64,
    /// Where the firmware runs: `host` (the firmware-sim process; tick cost in
    /// wall-clock ns) or `qemu-m7` (the Cortex-M7 build under QEMU; tick cost
    /// in guest instructions, deterministic).
    #[arg(long, default_value = "host")]
    pub target: Target,
    /// Instruction budget per tick on `--target qemu-m7` (default: 100 ms of a
    /// 480 MHz Cortex-M7 at one instruction per cycle).
    #[arg(long, default_value_t = 48_000_000, value_parser = limits::deadline_insns)]
    pub deadline_insns: u64,
    /// The firmware binary: firmware-sim (default: beside `a3`, or
    /// $A3_FIRMWARE_SIM), or with `--target qemu-m7` the ELF (default:
    /// `scripts/build-m7.sh`'s, or $A3_FIRMWARE_M7).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The report of `a3 verify` (`--json` prints it as one line).
#[derive(Clone, Debug, Serialize)]
pub struct VerifyReport {
    /// Episodes at trained places.
    pub episodes: usize,
    /// Lifted / episodes.
    pub success_rate: f64,
    /// Episodes at held-out places.
    pub held_out_episodes: usize,
    /// Lifted / held-out episodes.
    pub held_out_success_rate: f64,
    /// RMS joint-target difference fixed vs f32, % of range.
    pub joint_rmse_vs_f32: f64,
    /// Every divergence figure.
    pub divergence: DivergenceReport,
    /// The firmware's tick cost.
    pub tick_cost: TickCost,
    /// Unit of `tick_cost`: `ns` (host: wall clock around `step` in the
    /// firmware process) or `insns` (qemu-m7: guest instructions of the tick).
    pub tick_cost_unit: String,
    /// Ticks over `--deadline-ms` (host) or `--deadline-insns` (qemu-m7).
    pub deadline_misses: usize,
    /// Frames the firmware dropped (all reasons).
    pub link_faults: u32,
    /// The firmware's counters at the end.
    pub faults: Faults,
    /// Per-episode results, as `a3 eval`.
    pub per_episode: Vec<EpisodeResult>,
    /// The firmware's TD attention judged in closed loop (Table I's rule), as `a3 eval`.
    pub attention: a3rnn_loop::judge::Verdict,
    /// Where the session was recorded.
    pub session: Option<PathBuf>,
}

/// The firmware drives; the f32 model shadows; the session is recorded.
struct Shadowed<'m> {
    fw: FirmwarePolicy,
    f32: TrainablePolicy<'m, A3Model>,
    bounds: JointBounds,
    rec: Option<SessionWriter>,
    div: Divergence,
    costs: Vec<u64>,
    faults: Faults,
    ticks_this_episode: u32,
    episode: usize,
    frames: Option<(PathBuf, Vec<usize>)>,
    bar: ProgressBar,
}

impl Policy for Shadowed<'_> {
    fn reset(&mut self) -> Result<()> {
        self.ticks_this_episode = 0;
        self.fw.reset()?;
        self.f32.reset()
    }
    fn act(&mut self, image: &[u8], arm: &[f32; ARM_JOINTS]) -> Result<Action> {
        let fixed = self.fw.act(image, arm)?;
        let f = self.f32.act(image, arm).context("the f32 model")?;
        let (tick, joints, cmd) = *self.fw.last().context("the firmware answered nothing")?;
        self.div.add(&fixed, &f, &self.bounds);
        self.costs.push(cmd.tick_cost);
        self.faults = cmd.faults;
        if let Some((dir, at)) = &self.frames {
            let t = self.ticks_this_episode as usize;
            if at.contains(&t) {
                // The cube's cross is drawn off the canvas: the loop knows no cube pixel.
                let img = a3rnn_train::snapshot::render_frame(
                    image,
                    &[],
                    0,
                    &fixed.td_points,
                    &fixed.bu_points,
                    [-1e3, -1e3],
                );
                let png = a3rnn_train::plot::png_bytes(&img)?;
                let path = dir.join(format!("ep{:02}_t{t:03}.png", self.episode));
                a3rnn_data::fsutil::atomic_write_bytes(&path, &png)?;
            }
        }
        self.ticks_this_episode += 1;
        self.bar.inc(1);
        if let Some(w) = self.rec.as_mut() {
            let f = F32Rec {
                episode: 0, // the writer numbers episodes itself
                tick,
                targets: f.targets,
                gripper: f.gripper,
                td_points: f.td_points,
                bu_points: f.bu_points,
            };
            w.tick(&TickRec {
                image,
                joints: &joints,
                measured: arm,
                command: &cmd,
                f32: Some(&f),
            })?;
        }
        debug_assert_eq!(fixed, action_of(&cmd));
        Ok(fixed)
    }
}

/// Refuse an image whose blob was not quantized from `ckpt` (its f32 model would be
/// compared with another model). An image the firmware would refuse is left to the
/// firmware, whose boot reason is the better message.
fn ensure_image_of(ckpt: &Checkpoint, image: &std::path::Path) -> Result<()> {
    let bytes = std::fs::read(image).with_context(|| format!("reading {}", image.display()))?;
    let Ok(img) = a3rnn_firmware_sim::flash::FlashImage::parse(&bytes) else {
        return Ok(());
    };
    let blob = a3rnn_data::blob_writer::AlignedBlob::from_bytes(img.blob());
    match blob.parse() {
        Ok(b) => ckpt.ensure_blob_matches(&b, &format!("the blob in {}", image.display())),
        Err(_) => Ok(()),
    }
}

/// Run the verification; prints a line per episode unless `--json`.
pub fn verify(args: &VerifyArgs) -> Result<VerifyReport> {
    let mut inputs = vec![
        ("--image", args.image.as_path()),
        ("--checkpoint", args.checkpoint.as_path()),
    ];
    if let Some(fw) = &args.firmware {
        inputs.push(("--firmware", fw.as_path()));
    }
    if let Some(record) = &args.record {
        a3rnn_data::fsutil::check_output("--record", record, &inputs)?;
        inputs.push(("--record", record.as_path()));
    }
    super::eval::check_map(&args.episodes, &inputs)?;
    let ckpt = Checkpoint::load(&args.checkpoint)?;
    ensure_image_of(&ckpt, &args.image)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let ep = args.episodes.episodes();
    let plan = ep.plan(&ckpt.places)?;
    let opts = LinkOptions {
        program: args.firmware.clone(),
        target: args.target,
        ..LinkOptions::default()
    };
    let link = FirmwareLink::spawn(&args.image, &opts)?;
    let unit = cost_unit(args.target);
    let fw = FirmwarePolicy::new(link)
        .with_context(|| format!("booting the firmware on {}", args.image.display()))?;
    let (blob_crc, blob_len) = match &fw.hello().boot {
        BootStatus::Ready {
            blob_crc, blob_len, ..
        } => (*blob_crc, *blob_len),
        BootStatus::Safe { .. } => unreachable!("FirmwarePolicy refuses safe mode"),
    };
    if !args.json {
        println!(
            "firmware: {}",
            a3rnn_loop::link::boot_line(fw.hello()).trim_end()
        );
    }
    let mut plant = a3rnn_loop::plant::start()?;
    let tick_seconds = ep.repeat as f64 / plant.hello().control_freq as f64;
    let rec = match &args.record {
        Some(p) => Some(SessionWriter::create(
            p,
            &SessionInfo {
                tick_seconds,
                link_version: LINK_VERSION,
                target: args.target.name().into(),
                blob_crc,
                blob_len,
                tick_cost_unit: unit.into(),
            },
        )?),
        None => None,
    };
    let bar = ProgressBar::new((plan.len() * ep.ticks) as u64);
    bar.set_style(
        ProgressStyle::with_template("verify {bar:30} {pos}/{len} ticks {msg} [{elapsed}]")
            .expect("valid template"),
    );
    let frames = match &args.frames {
        Some(d) => {
            std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
            let at = a3rnn_train::snapshot::SnapshotPlan::default_frames(ep.ticks);
            Some((d.clone(), at))
        }
        None => None,
    };
    let mut sh = Shadowed {
        fw,
        f32: TrainablePolicy::new(&model, &params, ckpt.bounds),
        bounds: ckpt.bounds,
        rec,
        div: Divergence::default(),
        costs: Vec::new(),
        faults: Faults::default(),
        ticks_this_episode: 0,
        episode: 0,
        frames,
        bar: bar.clone(),
    };
    let mut per_episode = Vec::new();
    for (k, (cube_xy, held_out)) in plan.into_iter().enumerate() {
        let seed = ep.seed + k as u64;
        sh.episode = k;
        let outcome = run_episode(&mut sh, &mut plant, cube_xy, seed, ep.ticks, ep.repeat)
            .with_context(|| format!("episode {k} (cube at {cube_xy:?})"))?;
        // An episode that lifts early stops early: keep the bar's total honest.
        bar.inc((ep.ticks as u32 - sh.ticks_this_episode.min(ep.ticks as u32)) as u64);
        let r = EpisodeResult {
            cube_xy,
            held_out,
            in_training_region: a3rnn_loop::eval::in_training_region(&ckpt.places, cube_xy),
            seed,
            lifted_at: outcome.lifted_at,
            approach: outcome.approach,
            attention: outcome.attention,
        };
        if let Some(w) = sh.rec.as_mut() {
            w.end_episode(EpisodeRec {
                format_version: 0,
                episode: 0,
                cube_xy,
                held_out,
                seed,
                ticks: sh.ticks_this_episode,
                lifted_at: r.lifted_at.map(|t| t as u32),
            })?;
        }
        if !args.json {
            bar.suspend(|| println!("{}", episode_line(&r)));
        }
        per_episode.push(r);
    }
    bar.finish_and_clear();
    let closed = plant.close();
    let Shadowed {
        fw,
        rec,
        div,
        costs,
        faults,
        ..
    } = sh;
    fw.close().context("closing the firmware")?;
    closed.context("closing the plant")?;
    if let Some(w) = rec {
        w.finish()?;
    }
    let eval: EvalReport = summarize(per_episode);
    let deadline = match args.target {
        Target::Host => (args.deadline_ms * 1e6).round() as u64,
        Target::QemuM7 => args.deadline_insns,
    };
    let divergence = div.report();
    let what = "a3 verify (fixed point, through the firmware)";
    super::eval::write_map(
        &args.episodes,
        &eval.per_episode,
        &ckpt.places,
        what,
        args.json,
    )?;
    Ok(VerifyReport {
        episodes: eval.episodes,
        success_rate: eval.success_rate,
        held_out_episodes: eval.held_out_episodes,
        held_out_success_rate: eval.held_out_success_rate,
        joint_rmse_vs_f32: divergence.joint_rmse_pct,
        divergence,
        tick_cost: TickCost::of(&costs),
        tick_cost_unit: unit.into(),
        deadline_misses: costs.iter().filter(|&&c| c > deadline).count(),
        link_faults: faults.rejected(),
        faults,
        per_episode: eval.per_episode,
        attention: eval.attention,
        session: args.record.clone(),
    })
}

/// `a3 verify`.
pub fn run(args: &VerifyArgs) -> Result<()> {
    let r = verify(args)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let lifted = |held: bool| {
        r.per_episode
            .iter()
            .filter(|e| e.held_out == held && e.lifted_at.is_some())
            .count()
    };
    println!(
        "closed loop with the firmware: trained places {}/{} lifted, held-out places {}/{} lifted",
        lifted(false),
        r.episodes,
        lifted(true),
        r.held_out_episodes
    );
    let d = &r.divergence;
    println!(
        "fixed vs f32 over {} ticks: joint targets RMSE {:.3} % of range (max {:.4} rad), \
         TD points {:.2} px, BU points {:.2} px, gripper differs at {} ticks",
        d.ticks, d.joint_rmse_pct, d.joint_max_rad, d.td_point_px, d.bu_point_px, d.gripper_differs
    );
    match args.target {
        Target::Host => {
            let ms = |ns: u64| ns as f64 / 1e6;
            println!(
                "tick cost (firmware-sim, wall clock around step): min {:.2} ms, median {:.2} ms, \
                 max {:.2} ms; {} ticks over the {:.1} ms deadline",
                ms(r.tick_cost.min),
                ms(r.tick_cost.median),
                ms(r.tick_cost.max),
                r.deadline_misses,
                args.deadline_ms
            );
        }
        Target::QemuM7 => {
            let m = |n: u64| n as f64 / 1e6;
            println!(
                "tick cost (Cortex-M7 under QEMU, guest instructions): min {:.2} M, median {:.2} M, \
                 max {:.2} M; {} ticks over the {:.1} M budget",
                m(r.tick_cost.min),
                m(r.tick_cost.median),
                m(r.tick_cost.max),
                r.deadline_misses,
                m(args.deadline_insns)
            );
        }
    }
    println!("{}", super::eval::attention_line(&r.attention));
    println!(
        "link: {} frames accepted, {} dropped",
        r.faults.accepted, r.link_faults
    );
    if let Some(d) = &args.frames {
        println!(
            "attention pictures: {}/epNN_tTTT.png (TD points: rings, BU points: dots)",
            d.display()
        );
    }
    if let Some(p) = &r.session {
        println!(
            "session: {} (replay: a3 replay {} --image {}; Foxglove: Image panel on /camera/agentview \
             with /attention, Plot panel on /joint_targets and /joint_targets_f32)",
            p.display(),
            p.display(),
            args.image.display()
        );
    }
    Ok(())
}
