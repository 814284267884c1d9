//! `a3 quantize`: checkpoint + calibration demonstrations → model blob, with a
//! per-activation fidelity report on sequences held out of calibration.
use a3rnn_data::dataset::Dataset;
use a3rnn_data::fsutil::check_output;
use a3rnn_quantize::pipeline::{default_calib, pass_ticks, quantize_checkpoint, Pass};
use a3rnn_quantize::report::Fidelity;
use a3rnn_quantize::{why, Format};
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::step::{SCRATCH_BYTES, STATE_BYTES};
use a3rnn_train::checkpoint::Checkpoint;
use anyhow::{ensure, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Arguments of `a3 quantize`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Example:\n  a3 quantize --checkpoint runs/a3rnn-look-s0/ckpt.safetensors \\\n      --calib runs/demos.mcap --out runs/model.a3b --json"
)]
pub struct QuantizeArgs {
    /// Checkpoint written by `a3 train`.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Demonstrations to calibrate on (`a3 collect`'s demos.mcap).
    #[arg(long)]
    pub calib: PathBuf,
    /// Where to write the blob (written beside it and renamed on success).
    #[arg(long)]
    pub out: PathBuf,
    /// Episodes used for calibration; the rest (spread over the recording)
    /// measure fidelity. Default: all but one in five (12 of 15).
    #[arg(long, value_parser = crate::limits::episodes)]
    pub calib_episodes: Option<usize>,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// The summary line of `--json`.
#[derive(Debug, Serialize)]
pub struct QuantizeSummary {
    /// Blob bytes (what goes to flash).
    pub flash_bytes: usize,
    /// `State` + `Scratch` bytes of the step.
    pub ram_bytes: usize,
    /// The worst joint's RMSE as a percentage of its range (held-out sequences).
    pub joint_rmse_pct: f64,
    /// Mean TD point error, image pixels.
    pub td_point_err_px: f64,
    /// Mean BU point error, image pixels.
    pub bu_point_err_px: f64,
    /// Lowest SQNR over the activation points, dB.
    pub min_sqnr_db: f64,
    /// Multiply-accumulates per tick.
    pub macs_per_tick: usize,
    /// Calibration / held-out episode counts.
    pub calib_episodes: usize,
    /// Held-out episodes.
    pub heldout_episodes: usize,
    /// Where the blob went.
    pub out: String,
}

fn bar(n: u64, what: &str, quiet: bool) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(n);
    b.set_style(
        ProgressStyle::with_template("{msg:12} [{bar:30}] {pos}/{len} ticks ({eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    b.set_message(what.to_string());
    b
}

/// Print the per-point table.
fn print_table(formats: &BTreeMap<Act, Format>, fid: &Fidelity) {
    println!(
        "{:<28} {:>5} {:>11} {:>9} {:>11}  why",
        "activation point", "dtype", "scale", "SQNR dB", "max |err|"
    );
    for (a, f) in formats {
        let st = fid.acts.get(a.name());
        let (sq, me) = st.map_or((f64::NAN, f64::NAN), |s| (s.sqnr_db(), s.max_abs_err));
        println!(
            "{:<28} {:>5} {:>11.3e} {:>9.1} {:>11.3e}  {}",
            a.name(),
            f.dtype.name(),
            f.scale,
            sq,
            me,
            why(*a)
        );
    }
}

/// `a3 quantize`.
pub fn run(args: &QuantizeArgs) -> Result<()> {
    check_output(
        "--out",
        &args.out,
        &[("--checkpoint", &args.checkpoint), ("--calib", &args.calib)],
    )?;
    let ckpt = Checkpoint::load(&args.checkpoint)?;
    let data = Dataset::load_mcap(&args.calib)?;
    ensure!(
        !data.episodes.is_empty(),
        "{} holds no episodes",
        args.calib.display()
    );
    let n_calib = args
        .calib_episodes
        .unwrap_or(default_calib(data.episodes.len()));
    let (n_cal_ticks, n_fid_ticks) = pass_ticks(&data, n_calib.min(data.episodes.len()));
    let cal_bar = bar(n_cal_ticks, "calibrating", args.json);
    let mut fid_bar: Option<ProgressBar> = None;
    let q = quantize_checkpoint(&ckpt, &data, Some(n_calib), |pass| match pass {
        Pass::Calibrate => cal_bar.inc(1),
        Pass::Fidelity => {
            let b = fid_bar.get_or_insert_with(|| {
                cal_bar.finish_and_clear();
                bar(n_fid_ticks, "fidelity", args.json)
            });
            b.inc(1);
        }
    });
    cal_bar.finish_and_clear();
    if let Some(b) = &fid_bar {
        b.finish_and_clear();
    }
    let q = q?;
    let (bytes, formats, fid) = (&q.bytes, &q.formats, &q.fidelity);
    let (ci, hi) = (&q.calib, &q.held_out);
    a3rnn_data::fsutil::atomic_write_bytes(&args.out, bytes)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let summary = QuantizeSummary {
        flash_bytes: bytes.len(),
        ram_bytes: STATE_BYTES + SCRATCH_BYTES,
        joint_rmse_pct: fid.worst_joint_pct(),
        td_point_err_px: fid.td_point_err_px,
        bu_point_err_px: fid.bu_point_err_px,
        min_sqnr_db: fid.min_sqnr_db(),
        macs_per_tick: q.macs,
        calib_episodes: ci.len(),
        heldout_episodes: hi.len(),
        out: args.out.display().to_string(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
        return Ok(());
    }
    print_table(formats, fid);
    let held = if hi.is_empty() {
        "calibration episodes (none held out)".to_string()
    } else {
        format!("{} held-out episodes {:?}", hi.len(), hi)
    };
    println!(
        "fidelity on {held}, {} ticks, state carried:\n  joint RMSE (% of range) per dim: {}\n  worst joint {:.3} %; TD points {:.3} px mean ({:.2} max); BU points {:.3} px mean ({:.2} max); min SQNR {:.1} dB; {} saturations",
        fid.ticks,
        fid.joint_rmse_pct
            .iter()
            .map(|v| format!("{v:.3}"))
            .collect::<Vec<_>>()
            .join(" "),
        summary.joint_rmse_pct,
        fid.td_point_err_px,
        fid.td_point_max_px,
        fid.bu_point_err_px,
        fid.bu_point_max_px,
        summary.min_sqnr_db,
        fid.saturations
    );
    println!(
        "flash {} B (blob), RAM {} B (State {} + Scratch {}), {} MAC per tick\nwrote {}",
        summary.flash_bytes,
        summary.ram_bytes,
        STATE_BYTES,
        SCRATCH_BYTES,
        summary.macs_per_tick,
        args.out.display()
    );
    Ok(())
}
