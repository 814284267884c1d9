//! `a3 eval`: the f32 model drives the simulated Panda in closed loop, one
//! [`Trainable::step`] per tick with the recurrent state carried, at the cube
//! places it was trained on and at held-out places between them.
//!
//! Per tick, as in the demonstrations (`demo`): observe (image, 7 arm joints)
//! → normalise with the checkpoint's bounds; the gripper input is the issued
//! gripper commands smoothed exactly as the dataset records them
//! (`s ← s + GRIPPER_SMOOTH·(g − s)`, 0 at the first tick) → step →
//! de-normalise the predicted joints into absolute targets; the gripper command
//! closes above 0.7 and opens below 0.3 (EIPL's thresholds, model.md), applied
//! to the command implied by the predicted smoothed value ([`Gripper`]) → the
//! plant holds the command for `STEPS_PER_TICK` control steps. An episode
//! succeeds if the task's success flag (cube lifted) is up at any tick.
use crate::demo::{smooth_gripper, GRIPPER_SMOOTH, STEPS_PER_TICK, TICKS};
use crate::plant::protocol::{Observation, ARM_JOINTS};
use crate::plant::{Plant, PlantError};
use crate::train::api::{ParamStore, Trainable};
use crate::train::checkpoint::Checkpoint;
use crate::train::model::A3Model;
use a3rnn_runtime::config::{cap, JointBounds};
use anyhow::{ensure, Context, Result};
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `a3 eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Checkpoint written by `a3 train`.
    #[arg(long)]
    pub checkpoint: PathBuf,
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

/// What the closed loop needs of a plant (the real one, or a fake in tests).
pub trait ClosedLoopPlant {
    /// Reset with the cube at `cube_xy`; rendered observation.
    fn reset_at(&mut self, cube_xy: [f32; 2], seed: u64) -> Result<Observation>;
    /// Hold targets + gripper for `repeat` control steps; rendered observation.
    fn command(
        &mut self,
        targets: [f32; ARM_JOINTS],
        gripper: f32,
        repeat: u16,
    ) -> Result<Observation>;
}

impl ClosedLoopPlant for Plant {
    fn reset_at(&mut self, cube_xy: [f32; 2], seed: u64) -> Result<Observation> {
        self.reset(cube_xy, 0.0, seed, true)
            .map_err(|e: PlantError| anyhow::Error::new(e))
    }
    fn command(
        &mut self,
        targets: [f32; ARM_JOINTS],
        gripper: f32,
        repeat: u16,
    ) -> Result<Observation> {
        self.step(targets, gripper, repeat, true)
            .map_err(|e: PlantError| anyhow::Error::new(e))
    }
}

/// Gripper command with hysteresis: closes above 0.7, opens below 0.3.
///
/// The model predicts the next *recorded* gripper value, which is the issued
/// command smoothed (`s ← s + k·(g − s)`, k = [`GRIPPER_SMOOTH`]). Its first
/// step after a close is only k = 0.5, under the 0.7 threshold, so thresholding
/// the prediction itself never closes in closed loop (the smoothed input stays
/// 0 and the model keeps predicting 0.5). The thresholds therefore apply to the
/// command that would produce the prediction: `g = s + (p − s)/k`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Gripper {
    closed: bool,
    smoothed: f32,
}

impl Gripper {
    /// The smoothed gripper value the model is fed (as the dataset records it).
    pub fn input(&self) -> f32 {
        self.smoothed
    }

    /// Update from the predicted (de-normalised) gripper value; returns the
    /// command, 1.0 closed, 0.0 open, and advances the smoothed input.
    pub fn command(&mut self, predicted: f32) -> f32 {
        let implied = self.smoothed + (predicted - self.smoothed) / GRIPPER_SMOOTH;
        if implied > 0.7 {
            self.closed = true;
        } else if implied < 0.3 {
            self.closed = false;
        }
        let g = if self.closed { 1.0 } else { 0.0 };
        self.smoothed = smooth_gripper(self.smoothed, g);
        g
    }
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

/// How close an episode came to the cube: what tells a wrong place (the arm
/// never got there) from a wrong grasp (it got there, closed, and missed).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Approach {
    /// Smallest distance from the grip site to the cube's centre, metres.
    pub closest_m: f32,
    /// First tick the gripper command was "closed".
    pub closed_at: Option<usize>,
    /// Highest rise of the cube above its start height, metres.
    pub cube_rise_m: f32,
}

/// What one closed-loop episode did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Outcome {
    /// First tick at which the success flag was up.
    pub lifted_at: Option<usize>,
    /// How close it came.
    pub approach: Approach,
}

impl Approach {
    fn observe(&mut self, obs: &Observation, start_z: f32) {
        let d = (0..3)
            .map(|i| (obs.ee_pos[i] - obs.cube_pos[i]).powi(2))
            .sum::<f32>()
            .sqrt();
        self.closest_m = self.closest_m.min(d);
        self.cube_rise_m = self.cube_rise_m.max(obs.cube_pos[2] - start_z);
    }
}

/// Run one episode: reset at `cube_xy`, then `ticks` model steps.
#[allow(clippy::too_many_arguments)]
pub fn run_episode<M: Trainable, P: ClosedLoopPlant>(
    model: &M,
    params: &ParamStore,
    bounds: &JointBounds,
    plant: &mut P,
    cube_xy: [f32; 2],
    seed: u64,
    ticks: usize,
    repeat: u16,
) -> Result<Outcome> {
    let mut obs = plant.reset_at(cube_xy, seed)?;
    let start_z = obs.cube_pos[2];
    let mut approach = Approach {
        closest_m: f32::INFINITY,
        ..Approach::default()
    };
    let mut state = model.zero_state();
    let mut gripper = Gripper::default();
    for t in 0..ticks {
        approach.observe(&obs, start_z);
        if obs.success {
            return Ok(Outcome {
                lifted_at: Some(t),
                approach,
            });
        }
        let img = obs
            .image
            .as_ref()
            .context("the plant sent no image (render was requested)")?;
        ensure!(
            img.w as usize == cap::IMG && img.h as usize == cap::IMG,
            "the plant renders {}×{}, the model takes {}×{}",
            img.w,
            img.h,
            cap::IMG,
            cap::IMG
        );
        let mut raw = [0.0f32; cap::JOINTS];
        raw[..ARM_JOINTS].copy_from_slice(&obs.joints);
        raw[ARM_JOINTS] = gripper.input();
        let view = model.step(params, &mut state, &img.data, &bounds.normalize(&raw));
        ensure!(
            view.joints_next.len() == cap::JOINTS,
            "the model predicted {} joint values, expected {}",
            view.joints_next.len(),
            cap::JOINTS
        );
        let mut pred = [0.0f32; cap::JOINTS];
        pred.copy_from_slice(&view.joints_next);
        let next = bounds.denormalize(&pred);
        ensure!(
            next.iter().all(|v| v.is_finite()),
            "tick {t}: the model predicted non-finite joints {next:?}"
        );
        let mut targets = [0.0f32; ARM_JOINTS];
        targets.copy_from_slice(&next[..ARM_JOINTS]);
        let g = gripper.command(next[ARM_JOINTS]);
        if g > 0.5 && approach.closed_at.is_none() {
            approach.closed_at = Some(t);
        }
        obs = plant.command(targets, g, repeat)?;
    }
    approach.observe(&obs, start_z);
    Ok(Outcome {
        lifted_at: obs.success.then_some(ticks),
        approach,
    })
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

/// Run the trained-place episodes, then the held-out ones.
pub fn evaluate<M: Trainable, P: ClosedLoopPlant>(
    model: &M,
    params: &ParamStore,
    ckpt: &Checkpoint,
    plant: &mut P,
    args: &EvalArgs,
    mut on_episode: impl FnMut(&EpisodeResult),
) -> Result<EvalReport> {
    ensure!(
        !ckpt.places.is_empty(),
        "the checkpoint names no training cube places"
    );
    let held = held_out_places(&ckpt.places);
    let n_held = args.held_out_episodes.unwrap_or(args.episodes);
    ensure!(
        n_held == 0 || !held.is_empty(),
        "one trained place has no place between neighbours to hold out; pass --held-out-episodes 0"
    );
    let plan = (0..args.episodes)
        .map(|k| (ckpt.places[k % ckpt.places.len()], false))
        .chain((0..n_held).map(|k| (held[k % held.len().max(1)], true)));
    let mut per_episode = Vec::new();
    for (k, (cube_xy, held_out)) in plan.enumerate() {
        let seed = args.seed + k as u64;
        let outcome = run_episode(
            model,
            params,
            &ckpt.bounds,
            plant,
            cube_xy,
            seed,
            args.ticks,
            args.repeat,
        )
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
    let count = |h: bool| {
        let e: Vec<_> = per_episode.iter().filter(|r| r.held_out == h).collect();
        (e.len(), e.iter().filter(|r| r.lifted_at.is_some()).count())
    };
    let (episodes, successes) = count(false);
    let (held_out_episodes, held_out_successes) = count(true);
    Ok(EvalReport {
        episodes,
        successes,
        success_rate: rate(successes, episodes),
        held_out_episodes,
        held_out_successes,
        held_out_success_rate: rate(held_out_successes, held_out_episodes),
        per_episode,
    })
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
    let mut plant = crate::plant::start()?;
    let report = evaluate(&model, &params, &ckpt, &mut plant, args, |r| {
        if !args.json {
            println!(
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
            );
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
    use crate::plant::protocol::Image;
    use crate::train::api::TickView;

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
        let lifted = run_episode(
            &model,
            &ParamStore::default(),
            &bounds,
            &mut plant,
            [0.0, 0.0],
            1,
            20,
            5,
        )
        .unwrap();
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
