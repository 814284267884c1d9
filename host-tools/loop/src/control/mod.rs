//! The closed loop: a [`Policy`] (observe → command) drives a
//! [`ClosedLoopPlant`] for one episode.
//!
//! Per tick, as in the demonstrations (`demo`): observe (image, 7 arm joints);
//! the policy adds the gripper input (the issued gripper commands smoothed
//! exactly as the dataset records them, `runtime::gripper`), steps its model,
//! and returns absolute joint targets and an open/close command; the plant holds
//! it for `repeat` control steps. An episode succeeds if the task's success
//! flag (cube lifted) is up at any tick.
//!
//! Policies: `a3rnn_train::policy::TrainablePolicy` (the trainer's f32 model, in the
//! trainer's crate so this one never depends on it), [`FixedPolicy`]
//! (the runtime's fixed-point step, in process), [`firmware::FirmwarePolicy`]
//! (the firmware process over its byte link).
use crate::plant::protocol::{Observation, ARM_JOINTS};
use crate::plant::{Plant, PlantError};
use a3rnn_runtime::blob::Blob;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::coords;
use a3rnn_runtime::gripper::GripperRule;
use a3rnn_runtime::step::{self, Observation as StepObs, Plan, Scratch, State};
use a3rnn_runtime::units;
use anyhow::{ensure, Context, Result};
use serde::Serialize;

pub mod firmware;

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

/// One tick's decision.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Action {
    /// Absolute arm joint targets, radians.
    pub targets: [f32; ARM_JOINTS],
    /// Gripper command: 1 closed, 0 open.
    pub gripper: f32,
    /// TD attention points of the tick, `[0,1]`.
    pub td_points: Vec<[f32; 2]>,
    /// BU attention points of the tick, `[0,1]`.
    pub bu_points: Vec<[f32; 2]>,
}

/// Observe → command, with its own recurrent state and gripper rule.
pub trait Policy {
    /// Start a new episode (the firmware over its link can fail to).
    fn reset(&mut self) -> Result<()>;
    /// One tick: the camera frame (64×64 RGB) and the 7 measured arm joints.
    fn act(&mut self, image: &[u8], arm: &[f32; ARM_JOINTS]) -> Result<Action>;
}

/// The gripper rule with a float face, for the f32 policy and the examples:
/// the one rule is [`GripperRule`] (integers, shared with the firmware).
#[derive(Clone, Copy, Debug, Default)]
pub struct Gripper(GripperRule);

impl Gripper {
    /// The smoothed gripper value the model is fed (as the dataset records it).
    pub fn input(&self) -> f32 {
        units::raw_to_joint(units::GRIPPER_DIM, self.0.input())
    }
    /// From the predicted (de-normalised) gripper value: the command, 1.0
    /// closed or 0.0 open; advances the smoothed input.
    pub fn command(&mut self, predicted: f32) -> f32 {
        let p = units::joint_to_raw(units::GRIPPER_DIM, predicted);
        if self.0.command(p) {
            1.0
        } else {
            0.0
        }
    }
}

/// The runtime's fixed-point step as a policy (in process). The host converts
/// at the boundary: radians → µrad in, µrad → radians out.
pub struct FixedPolicy<'b> {
    plan: Plan<'b>,
    state: Box<State>,
    scratch: Box<Scratch>,
    gripper: GripperRule,
    /// Saturations the step counted since the policy was made.
    pub saturations: u64,
}

impl<'b> FixedPolicy<'b> {
    /// Plan the blob (refused with the reason if the step cannot run it).
    pub fn new(blob: &Blob<'b>) -> Result<Self> {
        let plan =
            Plan::new(blob).map_err(|e| anyhow::anyhow!("the step cannot run this blob: {e}"))?;
        Ok(FixedPolicy {
            plan,
            state: Box::default(),
            scratch: Box::default(),
            gripper: GripperRule::default(),
            saturations: 0,
        })
    }
    /// One raw step: the command exactly as the controller decides it.
    pub fn step_raw(&mut self, image: &[u8], joints: [i32; cap::JOINTS]) -> step::Command {
        let obs = StepObs { image, joints };
        step::step(&self.plan, &mut self.state, &mut self.scratch, &obs)
    }
}

fn point(p: &a3rnn_runtime::kernels::spatial_softmax_s16::PointQ15) -> [f32; 2] {
    [coords::q15_to_unit(p.x), coords::q15_to_unit(p.y)]
}

impl Policy for FixedPolicy<'_> {
    fn reset(&mut self) -> Result<()> {
        *self.state = State::default();
        self.gripper = GripperRule::default();
        Ok(())
    }
    fn act(&mut self, image: &[u8], arm: &[f32; ARM_JOINTS]) -> Result<Action> {
        let mut raw = [0i32; cap::JOINTS];
        for (d, r) in raw[..ARM_JOINTS].iter_mut().enumerate() {
            *r = units::joint_to_raw(d, arm[d]);
        }
        raw[ARM_JOINTS] = self.gripper.input();
        let cmd = self.step_raw(image, raw);
        ensure!(
            cmd.status & step::status::BAD_IMAGE == 0,
            "the image has {} bytes, the blob's model takes {}",
            image.len(),
            self.plan.frame_len()
        );
        self.saturations += cmd.saturations as u64;
        let mut targets = [0.0f32; ARM_JOINTS];
        for (d, t) in targets.iter_mut().enumerate() {
            *t = units::raw_to_joint(d, cmd.joints[d]);
        }
        let closed = self.gripper.command(cmd.joints[ARM_JOINTS]);
        Ok(Action {
            targets,
            gripper: if closed { 1.0 } else { 0.0 },
            td_points: cmd.td_points[..cmd.n_td as usize]
                .iter()
                .map(point)
                .collect(),
            bu_points: cmd.bu_points[..cmd.n_bu as usize]
                .iter()
                .map(point)
                .collect(),
        })
    }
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

/// What one closed-loop episode did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Outcome {
    /// First tick at which the success flag was up.
    pub lifted_at: Option<usize>,
    /// How close it came.
    pub approach: Approach,
    /// Where its TD attention was, tick by tick, against the cube's pixel; the reach
    /// phase ends when the policy first closes the gripper (Table I's judge, closed loop).
    pub attention: crate::judge::Trace,
}

/// Run one episode: reset at `cube_xy`, then up to `ticks` policy steps.
pub fn run_episode<Po: Policy + ?Sized, P: ClosedLoopPlant>(
    policy: &mut Po,
    plant: &mut P,
    cube_xy: [f32; 2],
    seed: u64,
    ticks: usize,
    repeat: u16,
) -> Result<Outcome> {
    let mut obs = plant.reset_at(cube_xy, seed)?;
    policy.reset()?;
    let start_z = obs.cube_pos[2];
    let mut approach = Approach {
        closest_m: f32::INFINITY,
        ..Approach::default()
    };
    let (mut td, mut cube) = (Vec::new(), Vec::new());
    let attention = |td: &[Vec<[f32; 2]>], cube: &[[f32; 2]], a: &Approach| {
        crate::judge::Trace::of_points(td, cube, a.closed_at.unwrap_or(td.len()))
    };
    for t in 0..ticks {
        approach.observe(&obs, start_z);
        if obs.success {
            return Ok(Outcome {
                lifted_at: Some(t),
                attention: attention(&td, &cube, &approach),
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
        let a = policy
            .act(&img.data, &obs.joints)
            .with_context(|| format!("tick {t}"))?;
        if a.gripper > 0.5 && approach.closed_at.is_none() {
            approach.closed_at = Some(t);
        }
        td.push(a.td_points.clone());
        cube.push(obs.cube_px);
        obs = plant.command(a.targets, a.gripper, repeat)?;
    }
    approach.observe(&obs, start_z);
    Ok(Outcome {
        lifted_at: obs.success.then_some(ticks),
        attention: attention(&td, &cube, &approach),
        approach,
    })
}
