//! `a3 replay`: feed a recorded session's observations, in order, to a fresh
//! firmware process booted on a flash image, and check that every command is
//! bit-identical to the recorded one — everything the controller decided
//! (targets, gripper, points, status, fault counters, saturations); the tick
//! cost is a measurement, not a decision, and is compared by nobody.
//!
//! The frames go out exactly as `a3 verify` sent them: a hello, then per
//! episode a reset and the observations with their link ticks. The first
//! differing tick and field is named, and the command exits non-zero.
//!
//! The replay itself is [`a3rnn_loop::replay`]; this module is its arguments and printing.
use a3rnn_loop::link::{LinkOptions, Target};
pub use a3rnn_loop::replay::{first_difference, replay, FirstDivergence, ReplayReport};
use a3rnn_loop::session;
use anyhow::{bail, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;

/// Arguments of `a3 replay`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Examples:\n  a3 replay runs/session.mcap --image runs/flash.bin --json\n  \
    scripts/build-m7.sh && a3 replay runs/session.mcap --image runs/flash.bin --target qemu-m7"
)]
pub struct ReplayArgs {
    /// Session recorded by `a3 verify --record`.
    pub session: PathBuf,
    /// Flash image the fresh firmware boots.
    #[arg(long)]
    pub image: PathBuf,
    /// Where the fresh firmware runs: `host` (firmware-sim) or `qemu-m7` (the
    /// Cortex-M7 build under QEMU). A session recorded on one target replays
    /// on the other: same bits is the point.
    #[arg(long, default_value = "host")]
    pub target: Target,
    /// The firmware binary (default: as `a3 verify` finds it for `--target`).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    /// Accept an image whose blob is not the one the session was recorded with
    /// (by default that is a failure: a changed model whose commands happen not to
    /// differ on these ticks would otherwise pass).
    #[arg(long)]
    pub allow_other_blob: bool,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `a3 replay`: exit status non-zero (an error naming the tick and field) on a divergence.
pub fn run(args: &ReplayArgs) -> Result<()> {
    let s = session::load(&args.session)?;
    let bar = ProgressBar::new(s.ticks() as u64);
    bar.set_style(
        ProgressStyle::with_template("replay {bar:30} {pos}/{len} ticks [{elapsed}]")
            .expect("valid template"),
    );
    let opts = LinkOptions {
        program: args.firmware.clone(),
        target: args.target,
        ..LinkOptions::default()
    };
    let r = replay(&s, &args.image, &opts, || bar.inc(1))?;
    bar.finish_and_clear();
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
    }
    if !r.same_blob {
        if !args.allow_other_blob {
            bail!(
                "the image's blob is not the one the session was recorded with (crc {:08x}, \
                 {} bytes): the replay proves nothing about this model. Flash the recording's \
                 blob, or pass --allow-other-blob to compare anyway",
                s.info.blob_crc,
                s.info.blob_len
            );
        }
        if !args.json {
            println!(
                "note: the image's blob is not the one the session was recorded with \
                 (crc {:08x}, {} bytes); compared anyway (--allow-other-blob)",
                s.info.blob_crc, s.info.blob_len
            );
        }
    }
    match &r.first_divergence {
        None => {
            if !args.json {
                println!(
                    "replay on {}: {} ticks in {} episodes, every command bit-identical to the \
                     recording (made on {})",
                    args.target.name(),
                    r.ticks,
                    s.episodes.len(),
                    s.info.target
                );
            }
            Ok(())
        }
        Some(d) => bail!(
            "replay diverges at episode {}, tick {}, field `{}`: recorded {}, replayed {} \
             ({} ticks identical before it)",
            d.episode,
            d.tick,
            d.field,
            d.recorded,
            d.replayed,
            r.identical
        ),
    }
}
