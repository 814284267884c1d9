//! The fixed-point A³RNN step as the firmware's [`Policy`]: the runtime's
//! [`step`] on the blob in flash, with the integer gripper rule.
//!
//! The firmware owns the gripper rule (it decides open/close), so the model's
//! gripper input is the rule's smoothed command, not the host's gripper field:
//! the same closed loop as `a3 eval`, decided on the controller. `State` and
//! `Scratch` are the caller's (statics on the MCU, a box on the host).

use crate::firmware::{boot_firmware, Firmware, Policy, PolicyOut};
use crate::BootError;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::gripper::GripperRule;
use a3rnn_runtime::step::{self, Observation, Plan, Scratch, State};
use a3rnn_runtime::units::ARM_JOINTS;

/// The step with its state, arena and gripper rule.
pub struct StepPolicy<'f, 's> {
    plan: Plan<'f>,
    state: &'s mut State,
    scratch: &'s mut Scratch,
    gripper: GripperRule,
}

impl<'f, 's> StepPolicy<'f, 's> {
    /// A policy over a planned blob.
    pub fn new(plan: Plan<'f>, state: &'s mut State, scratch: &'s mut Scratch) -> Self {
        *state = State::default();
        StepPolicy {
            plan,
            state,
            scratch,
            gripper: GripperRule::default(),
        }
    }
}

impl Policy for StepPolicy<'_, '_> {
    fn reset(&mut self) {
        *self.state = State::default();
        self.gripper = GripperRule::default();
    }

    fn tick(&mut self, image: &[u8], joints: &[i32; cap::JOINTS]) -> PolicyOut {
        let mut j = *joints;
        j[ARM_JOINTS] = self.gripper.input();
        let obs = Observation { image, joints: j };
        let c = step::step(&self.plan, self.state, self.scratch, &obs);
        let mut out = PolicyOut {
            saturations: c.saturations,
            ..PolicyOut::default()
        };
        out.joint_targets.copy_from_slice(&c.joints[..ARM_JOINTS]);
        out.gripper_closed = self.gripper.command(c.joints[ARM_JOINTS]);
        let (ntd, nbu) = (
            (c.n_td as usize).min(out.td_points.len()),
            (c.n_bu as usize).min(out.bu_points.len()),
        );
        for (o, p) in out.td_points.iter_mut().zip(&c.td_points[..ntd]) {
            *o = (p.x, p.y);
        }
        for (o, p) in out.bu_points.iter_mut().zip(&c.bu_points[..nbu]) {
            *o = (p.x, p.y);
        }
        out.n_td = ntd as u8;
        out.n_bu = nbu as u8;
        out
    }
}

/// Boot from a flash image into a firmware running the model: any refusal
/// (image, blob, or a blob the step cannot plan) leaves it in safe mode with
/// the reason.
pub fn boot_model<'f, 's>(
    image: &'f [u8],
    state: &'s mut State,
    scratch: &'s mut Scratch,
) -> Firmware<StepPolicy<'f, 's>> {
    match crate::Controller::boot_image(image) {
        Ok(c) => match Plan::new(c.blob()) {
            Ok(plan) => boot_firmware(image, |_| StepPolicy::new(plan, state, scratch)),
            Err(e) => Firmware::safe(&BootError::Plan(e)),
        },
        Err(e) => Firmware::safe(&e),
    }
}
