//! The fixed-point A³RNN step as the firmware's [`Policy`]: the runtime's
//! [`step`] on the blob in flash, with the integer gripper rule.
//!
//! The firmware owns the gripper rule (it decides open/close), so the model's
//! gripper input is the rule's smoothed command, not the host's gripper field:
//! the same closed loop as `a3 eval`, decided on the controller. `State` and
//! `Scratch` are the caller's (statics on the MCU, a box on the host).

use crate::firmware::{Firmware, Policy, PolicyOut};
use crate::BootError;
use a3rnn_runtime::config::cap;
use a3rnn_runtime::gripper::GripperRule;
use a3rnn_runtime::step::{self, Observation, Plan, Probe, Scratch, State};
use a3rnn_runtime::units::ARM_JOINTS;

/// Observes the ticks of a [`StepPolicy`]: [`StepProbe::begin`] right before
/// each step, then every activation ([`Probe`]). The unit type observes
/// nothing and compiles away (the plain [`step::step`]); the Cortex-M7 build's
/// per-layer instruction counts are the other one.
pub trait StepProbe: Probe {
    /// A tick's step is about to run.
    fn begin(&mut self) {}
}

impl StepProbe for () {}

/// The step with its state, arena and gripper rule (and a probe, `()` unless
/// asked for: [`StepPolicy::with_probe`]).
pub struct StepPolicy<'f, 's, P = ()> {
    plan: Plan<'f>,
    state: &'s mut State,
    scratch: &'s mut Scratch,
    gripper: GripperRule,
    probe: P,
}

impl<'f, 's> StepPolicy<'f, 's> {
    /// A policy over a planned blob.
    pub fn new(plan: Plan<'f>, state: &'s mut State, scratch: &'s mut Scratch) -> Self {
        Self::with_probe(plan, state, scratch, ())
    }
}

impl<'f, 's, P: StepProbe> StepPolicy<'f, 's, P> {
    /// A policy over a planned blob whose steps `probe` observes.
    pub fn with_probe(
        plan: Plan<'f>,
        state: &'s mut State,
        scratch: &'s mut Scratch,
        probe: P,
    ) -> Self {
        *state = State::default();
        StepPolicy {
            plan,
            state,
            scratch,
            gripper: GripperRule::default(),
            probe,
        }
    }

    /// The probe.
    pub fn probe(&self) -> &P {
        &self.probe
    }
}

impl<P: StepProbe> Policy for StepPolicy<'_, '_, P> {
    fn reset(&mut self) {
        *self.state = State::default();
        self.gripper = GripperRule::default();
    }

    fn tick(&mut self, image: &[u8], joints: &[i32; cap::JOINTS]) -> PolicyOut {
        let mut j = *joints;
        j[ARM_JOINTS] = self.gripper.input();
        let obs = Observation { image, joints: j };
        self.probe.begin();
        let c = step::step_probed(&self.plan, self.state, self.scratch, &obs, &mut self.probe);
        let mut out = PolicyOut {
            saturations: c.saturations,
            model_fault: c.status & step::status::REFUSED != 0,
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
    boot_model_probed(image, state, scratch, ())
}

/// [`boot_model`] with a probe observing every step.
pub fn boot_model_probed<'f, 's, P: StepProbe>(
    image: &'f [u8],
    state: &'s mut State,
    scratch: &'s mut Scratch,
    probe: P,
) -> Firmware<StepPolicy<'f, 's, P>> {
    Firmware::boot(crate::boot(image), |c| {
        Plan::new(c.blob())
            .map(|plan| StepPolicy::with_probe(plan, state, scratch, probe))
            .map_err(BootError::Plan)
    })
}
