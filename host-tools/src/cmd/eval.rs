//! `a3 eval`: a policy drives the simulated Panda in closed loop at the cube
//! places the checkpoint was trained on and at held-out places between them:
//! the checkpoint's f32 model, or with `--blob` the fixed-point step of that
//! blob (in process). The loop itself is [`crate::control::run_episode`]; its
//! per-tick rules (normalisation, the gripper rule, the held command) are in
//! `control`'s docs. An episode succeeds if the task's success flag (cube
//! lifted) is up at any tick.
use crate::blob_writer::AlignedBlob;
pub use crate::control::{run_episode, Approach, ClosedLoopPlant, Gripper, Outcome};
use crate::control::{FixedPolicy, Policy, TrainablePolicy};
use crate::demo::{STEPS_PER_TICK, TICKS};
use crate::train::checkpoint::Checkpoint;
use crate::train::model::A3Model;
use anyhow::{ensure, Context, Result};
use serde::Serialize;
use std::path::PathBuf;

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
    /// Episodes at the trained cube places (cycled through the places).
    #[arg(long, default_value_t = 3)]
    pub episodes: usize,
    /// Episodes at held-out places between the trained ones (default: --episodes).
    #[arg(long)]
    pub held_out_episodes: Option<usize>,
    /// Ticks per episode (default: the demonstrations' length).
    #[arg(long, default_value_t = TICKS)]
    pub ticks: usize,
    /// Control steps the plant holds each command (default: the demonstrations' tick).
    #[arg(long, default_value_t = STEPS_PER_TICK)]
    pub repeat: u16,
    /// First plant reset seed (episode k uses seed + k).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// End with one JSON summary line on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Held-out places: the midpoints between neighbouring trained places, with the
/// places ordered along their axis of largest spread (a line across the table).
pub fn held_out_places(trained: &[[f32; 2]]) -> Vec<[f32; 2]> {
    let mut p = trained.to_vec();
    let spread = |k: usize| {
        let (lo, hi) = p
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), v| {
                (l.min(v[k]), h.max(v[k]))
            });
        hi - lo
    };
    let axis = usize::from(spread(1) >= spread(0));
    p.sort_by(|a, b| a[axis].total_cmp(&b[axis]));
    p.windows(2)
        .map(|w| [(w[0][0] + w[1][0]) / 2.0, (w[0][1] + w[1][1]) / 2.0])
        .collect()
}

/// One closed-loop episode's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EpisodeResult {
    /// Cube place (x, y), metres.
    pub cube_xy: [f32; 2],
    /// Whether the place is held out (not in the training set).
    pub held_out: bool,
    /// Plant reset seed.
    pub seed: u64,
    /// First tick at which the success flag was up.
    pub lifted_at: Option<usize>,
    /// Why it failed, or how close it came: see [`Approach`].
    #[serde(flatten)]
    pub approach: Approach,
}

/// The report of `a3 eval`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    /// Episodes at trained places.
    pub episodes: usize,
    /// Of those, lifted.
    pub successes: usize,
    /// `successes / episodes`.
    pub success_rate: f64,
    /// Episodes at held-out places.
    pub held_out_episodes: usize,
    /// Of those, lifted.
    pub held_out_successes: usize,
    /// `held_out_successes / held_out_episodes`.
    pub held_out_success_rate: f64,
    /// Every episode.
    pub per_episode: Vec<EpisodeResult>,
}

fn rate(k: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        k as f64 / n as f64
    }
}

/// The episodes `a3 eval` (and `a3 verify`) run: `episodes` at the trained
/// places (cycled), then `held_out` at the held-out places; (place, held out).
pub fn episode_plan(
    ckpt: &Checkpoint,
    episodes: usize,
    held_out: usize,
) -> Result<Vec<([f32; 2], bool)>> {
    ensure!(
        !ckpt.places.is_empty(),
        "the checkpoint names no training cube places"
    );
    let held = held_out_places(&ckpt.places);
    ensure!(
        held_out == 0 || !held.is_empty(),
        "one trained place has no place between neighbours to hold out; pass --held-out-episodes 0"
    );
    Ok((0..episodes)
        .map(|k| (ckpt.places[k % ckpt.places.len()], false))
        .chain((0..held_out).map(|k| (held[k % held.len().max(1)], true)))
        .collect())
}

/// Success counts over the episodes that ran.
pub fn summarize(per_episode: Vec<EpisodeResult>) -> EvalReport {
    let count = |h: bool| {
        let e: Vec<_> = per_episode.iter().filter(|r| r.held_out == h).collect();
        (e.len(), e.iter().filter(|r| r.lifted_at.is_some()).count())
    };
    let (episodes, successes) = count(false);
    let (held_out_episodes, held_out_successes) = count(true);
    EvalReport {
        episodes,
        successes,
        success_rate: rate(successes, episodes),
        held_out_episodes,
        held_out_successes,
        held_out_success_rate: rate(held_out_successes, held_out_episodes),
        per_episode,
    }
}

/// Run the trained-place episodes, then the held-out ones.
pub fn evaluate<Po: Policy + ?Sized, P: ClosedLoopPlant>(
    policy: &mut Po,
    ckpt: &Checkpoint,
    plant: &mut P,
    args: &EvalArgs,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<EvalReport> {
    let n_held = args.held_out_episodes.unwrap_or(args.episodes);
    let plan = episode_plan(ckpt, args.episodes, n_held)?;
    let mut per_episode = Vec::new();
    for (k, (cube_xy, held_out)) in plan.into_iter().enumerate() {
        let seed = args.seed + k as u64;
        let outcome = run_episode(policy, plant, cube_xy, seed, args.ticks, args.repeat)
            .with_context(|| format!("episode {k} (cube at {cube_xy:?})"))?;
        let r = EpisodeResult {
            cube_xy,
            held_out,
            seed,
            lifted_at: outcome.lifted_at,
            approach: outcome.approach,
        };
        on_episode(&r);
        per_episode.push(r);
    }
    Ok(summarize(per_episode))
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
    }
    Ok(())
}

/// `a3 eval`: load the checkpoint, start the plant, run the episodes.
pub fn run(args: &EvalArgs) -> Result<()> {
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
    let mut fixed = match &parsed {
        Some(b) => Some(FixedPolicy::new(b)?),
        None => None,
    };
    let policy: &mut dyn Policy = match fixed.as_mut() {
        Some(f) => f,
        None => &mut f32_policy,
    };
    let mut plant = crate::plant::start()?;
    let report = evaluate(policy, &ckpt, &mut plant, args, |r| {
        if !args.json {
            println!("{}", episode_line(r));
        }
    });
    let closed = plant.close();
    let report = report?;
    closed.context("closing the plant")?;
    print_report(&report, args.json)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::protocol::{Image, Observation};
    use crate::train::api::{ParamStore, TickView, Trainable};
    use a3rnn_runtime::config::JointBounds;

    #[test]
    fn gripper_thresholds_the_command_implied_by_the_smoothed_prediction() {
        let mut g = Gripper::default();
        // From s = 0, a predicted 0.3 implies a command of 0.6: dead band, stays open.
        assert_eq!(g.command(0.3), 0.0);
        assert_eq!(g.input(), 0.0);
        // The data's first step after a close is 0.5: implies 1.0, closes.
        assert_eq!(g.command(0.5), 1.0);
        assert_eq!(g.input(), 0.5);
        // From s = 0.5, predicting 0.5 implies 0.5: dead band, holds closed.
        assert_eq!(g.command(0.5), 1.0, "holds closed in the dead band");
        assert_eq!(g.input(), 0.75);
        // From s = 0.75, predicting 0.55 implies 0.35: still holds; 0.45 implies 0.15: opens.
        assert_eq!(g.command(0.55), 1.0);
        assert_eq!(g.command(0.45), 0.0);
    }

    #[test]
    fn held_out_places_are_midpoints_along_the_line() {
        let h = held_out_places(&[[0.0, 0.1], [0.0, -0.1], [0.0, 0.0]]);
        assert_eq!(h, vec![[0.0, -0.05], [0.0, 0.05]]);
        assert!(held_out_places(&[[0.0, 0.0]]).is_empty());
    }

    /// Moves each joint to its target; "lifts" once the gripper is closed with
    /// joint 0 above 0.5.
    struct FakePlant {
        joints: [f32; 7],
        gripper: f32,
        commands: Vec<([f32; 7], f32)>,
    }

    fn obs(joints: [f32; 7], success: bool) -> Observation {
        Observation {
            tick: 0,
            sim_time: 0.0,
            joints,
            joint_vel: [0.0; 7],
            fingers: [0.0; 2],
            cube_pos: [0.0; 3],
            cube_quat: [0.0, 0.0, 0.0, 1.0],
            cube_px: [32.0; 2],
            ee_pos: [0.0; 3],
            ee_rot: [0.0; 9],
            jacobian: [0.0; 42],
            success,
            image: Some(Image {
                w: 64,
                h: 64,
                data: vec![128; 64 * 64 * 3],
            }),
        }
    }

    impl ClosedLoopPlant for FakePlant {
        fn reset_at(&mut self, _: [f32; 2], _: u64) -> Result<Observation> {
            self.joints = [0.0; 7];
            Ok(obs(self.joints, false))
        }
        fn command(&mut self, t: [f32; 7], g: f32, repeat: u16) -> Result<Observation> {
            assert_eq!(repeat, 5);
            self.joints = t;
            self.gripper = g;
            self.commands.push((t, g));
            Ok(obs(t, g == 1.0 && t[0] > 0.5))
        }
    }

    /// Predicts "joint 0 rises by 0.25 of the range, the gripper closes";
    /// records the gripper inputs it is fed.
    #[derive(Default)]
    struct Ramp {
        gripper_inputs: std::cell::RefCell<Vec<f32>>,
    }
    impl Trainable for Ramp {
        fn init(&self, _: u64) -> ParamStore {
            ParamStore::default()
        }
        fn forward_backward(
            &self,
            _: &mut ParamStore,
            _: &crate::train::api::Batch,
            _: &crate::train::api::TrainConfig,
            _: u64,
        ) -> (crate::train::api::LossTerms, crate::train::api::AttnMetrics) {
            Default::default()
        }
        type State = ();
        fn zero_state(&self) {}
        fn step(&self, _: &ParamStore, _: &mut (), image: &[u8], j: &[f32]) -> TickView {
            assert_eq!(image.len(), 64 * 64 * 3);
            self.gripper_inputs.borrow_mut().push(j[7]);
            let mut next = j.to_vec();
            next[0] += 0.25;
            next[7] = 1.0;
            TickView {
                joints_next: next,
                ..Default::default()
            }
        }
    }

    #[test]
    fn closed_loop_denormalises_smooths_the_gripper_and_detects_the_lift() {
        let bounds = JointBounds {
            min: [-1.0; 8],
            max: [1.0; 8],
        };
        let mut plant = FakePlant {
            joints: [0.0; 7],
            gripper: 0.0,
            commands: Vec::new(),
        };
        let model = Ramp::default();
        let params = ParamStore::default();
        let mut policy = TrainablePolicy::new(&model, &params, bounds);
        let lifted = run_episode(&mut policy, &mut plant, [0.0, 0.0], 1, 20, 5).unwrap();
        assert_eq!(lifted.approach.closed_at, Some(0));
        let lifted = lifted.lifted_at;
        // Joint 0 (range 2): normalised 0.5 → 0.75 is 0.5 rad, then 1.0 rad; the
        // gripper closes at once and its smoothed input goes 0 → 0.5 (normalised 0.5 → 0.75).
        assert_eq!(
            plant.commands[0],
            ([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0)
        );
        assert_eq!(plant.commands[1].0[0], 1.0);
        assert_eq!(*model.gripper_inputs.borrow(), vec![0.5, 0.75]);
        // The flag is up on the observation after tick 1's command.
        assert_eq!(lifted, Some(2));
        assert_eq!(plant.commands.len(), 2, "stops stepping once lifted");
    }
}
