//! `a3 judge`: does a checkpoint's top-down attention settle on the cube? Table I's
//! judge ([`a3rnn_train::judge`], whose module docs state the rule and why) on
//! demonstration sequences, teacher-forced: per episode the share of reach-phase ticks
//! with a TD point on the cube, then the verdict and the curve over the radius.
use a3rnn_data::dataset::Dataset;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::judge::{judge, teacher_forced_trace, JudgeRule, Verdict};
use a3rnn_train::model::A3Model;
use anyhow::{ensure, Context, Result};
use std::path::PathBuf;

/// Arguments of `a3 judge`.
#[derive(clap::Args, Debug, Clone)]
#[command(
    after_help = "Example (demonstrations the model was not trained on: another collect seed):\n  \
    a3 collect --out runs/demos-judge.mcap --seed 2\n  \
    a3 judge --checkpoint models/default/ckpt.safetensors --data runs/demos-judge.mcap"
)]
pub struct JudgeArgs {
    /// Checkpoint written by `a3 train` (its last epoch is judged).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Demonstrations to judge on (`a3 collect`), ideally not the training set.
    #[arg(long)]
    pub data: PathBuf,
    /// A tick counts when a TD point is within this many image pixels of the cube.
    #[arg(long, default_value_t = JudgeRule::default().radius_px, value_parser = radius)]
    pub radius_px: f64,
    /// Settled when at least this share of the reach-phase ticks count.
    #[arg(long, default_value_t = JudgeRule::default().share, value_parser = share)]
    pub share: f64,
    /// Print one JSON line (the verdict with its curve and per-episode shares).
    #[arg(long)]
    pub json: bool,
}

fn radius(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if !(v.is_finite() && v > 0.0 && v <= 64.0) {
        return Err(format!("{v}: a radius in image pixels must be in (0, 64]"));
    }
    Ok(v)
}

fn share(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{e}"))?;
    if !(v.is_finite() && v > 0.0 && v <= 1.0) {
        return Err(format!("{v}: a share must be in (0, 1]"));
    }
    Ok(v)
}

/// The judge's verdict and each episode's own share.
#[derive(Debug, serde::Serialize)]
pub struct JudgeReport {
    /// The checkpoint's variant.
    pub variant: String,
    /// Its last epoch (the one judged).
    pub epoch: u64,
    /// Over all episodes together.
    pub verdict: Verdict,
    /// `(cube place index, share within the radius)` per episode, in file order.
    pub per_episode: Vec<(u32, f64)>,
}

/// Judge the checkpoint on the demonstrations.
pub fn judge_checkpoint(args: &JudgeArgs) -> Result<JudgeReport> {
    let ckpt = Checkpoint::load(&args.checkpoint)?;
    let (model, params) = A3Model::from_checkpoint(&ckpt)?;
    let data = Dataset::load_mcap(&args.data)
        .with_context(|| format!("loading demonstrations {}", args.data.display()))?;
    ensure!(
        !data.episodes.is_empty(),
        "{} holds no episodes",
        args.data.display()
    );
    let rule = JudgeRule {
        radius_px: args.radius_px,
        share: args.share,
    };
    let traces: Vec<_> = data
        .episodes
        .iter()
        .map(|e| teacher_forced_trace(&model, &params, &ckpt.bounds, e))
        .collect();
    let per_episode = data
        .episodes
        .iter()
        .zip(&traces)
        .map(|(e, t)| (e.place, judge(std::slice::from_ref(t), rule).share_within))
        .collect();
    Ok(JudgeReport {
        variant: ckpt.train.model.variant.name().to_string(),
        epoch: ckpt.epoch,
        verdict: judge(&traces, rule),
        per_episode,
    })
}

/// `a3 judge`.
pub fn run(args: &JudgeArgs) -> Result<()> {
    let r = judge_checkpoint(args)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    let v = &r.verdict;
    for (k, (place, s)) in r.per_episode.iter().enumerate() {
        println!(
            "episode {k:2} (place {place}): {:5.1} % of reach ticks with a TD point within {} px",
            100.0 * s,
            v.rule.radius_px
        );
    }
    let curve: Vec<String> = v
        .curve
        .iter()
        .map(|(r, s)| format!("{r:.0}:{:.0}%", 100.0 * s))
        .collect();
    println!("within R px (R:share): {}", curve.join(" "));
    println!(
        "{} epoch {}: {} — {:.1} % of {} reach-phase ticks in {} episodes within {} px (needs {:.0} %), \
         nearest TD point {:.1} px from the cube on average",
        r.variant,
        r.epoch,
        if v.settled { "SETTLED on the cube" } else { "not settled" },
        100.0 * v.share_within,
        v.ticks,
        v.episodes,
        v.rule.radius_px,
        100.0 * v.rule.share,
        v.mean_nearest_px
    );
    Ok(())
}
