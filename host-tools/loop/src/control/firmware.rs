//! The firmware over its byte link as a [`Policy`]: each tick the host sends
//! the observation as integers (`runtime::units`: µrad arm joints, Q15
//! gripper) and gets the firmware's command back; the host converts at the
//! boundary and nowhere else.
//!
//! The firmware owns the gripper rule and the safety clamps, so the command
//! that comes back is what a real arm would be sent. The host's gripper field
//! is the last gripper command it issued (the firmware ignores it: its own rule
//! feeds the model; `firmware_sim::model`).
use super::{Action, Policy};
use crate::link::{FirmwareLink, LinkError};
use crate::plant::protocol::ARM_JOINTS;
use a3rnn_firmware_sim::link::{BootStatus, Command, HelloReport, JOINTS};
use a3rnn_runtime::coords;
use a3rnn_runtime::units;
use anyhow::{bail, Context, Result};

/// A point of a command (Q15 `(x, y)`) in the `[0, 1]` convention ([`coords`]).
pub fn point_q15(p: (i16, i16)) -> [f32; 2] {
    [coords::q15_to_unit(p.0), coords::q15_to_unit(p.1)]
}

/// The observation the host sends for measured arm joints (radians) and the
/// last issued gripper command: the link's integers.
pub fn raw_joints(arm: &[f32; ARM_JOINTS], gripper_closed: bool) -> [i32; JOINTS] {
    let mut raw = [0i32; JOINTS];
    for (d, r) in raw[..ARM_JOINTS].iter_mut().enumerate() {
        *r = units::joint_to_raw(d, arm[d]);
    }
    raw[ARM_JOINTS] = if gripper_closed {
        units::GRIPPER_ONE - 1
    } else {
        0
    };
    raw
}

/// A command as the plant takes it (radians, 0/1 gripper, points in `[0, 1]`).
pub fn action_of(c: &Command) -> Action {
    let mut targets = [0.0f32; ARM_JOINTS];
    for (d, t) in targets.iter_mut().enumerate() {
        *t = units::raw_to_joint(d, c.joint_targets[d]);
    }
    let n_td = (c.n_td as usize).min(c.td_points.len());
    let n_bu = (c.n_bu as usize).min(c.bu_points.len());
    Action {
        targets,
        gripper: if c.gripper_closed { 1.0 } else { 0.0 },
        td_points: c.td_points[..n_td].iter().copied().map(point_q15).collect(),
        bu_points: c.bu_points[..n_bu].iter().copied().map(point_q15).collect(),
    }
}

/// Image pixel (Foxglove's convention: origin at the top-left corner) of a
/// point in the `[0, 1]` feature-map convention.
pub fn image_px(p: [f32; 2]) -> [f32; 2] {
    [
        coords::feat_to_foxglove_px(p[0]),
        coords::feat_to_foxglove_px(p[1]),
    ]
}

/// The firmware process as a policy; it keeps what it sent and got last.
pub struct FirmwarePolicy {
    link: FirmwareLink,
    hello: HelloReport,
    tick: u32,
    gripper_closed: bool,
    last: Option<(u32, [i32; JOINTS], Command)>,
}

impl FirmwarePolicy {
    /// Over a started link: asks for the hello and refuses a firmware in safe
    /// mode, with its reason.
    pub fn new(mut link: FirmwareLink) -> Result<Self> {
        let hello = link.hello().context("asking the firmware for its hello")?;
        if let BootStatus::Safe { reason } = &hello.boot {
            bail!("the firmware refused its flash image at boot: {reason}");
        }
        Ok(FirmwarePolicy {
            link,
            hello,
            tick: 0,
            gripper_closed: false,
            last: None,
        })
    }
    /// The hello the firmware answered at start.
    pub fn hello(&self) -> &HelloReport {
        &self.hello
    }
    /// The last tick: link tick number, the joints sent, the command received.
    pub fn last(&self) -> Option<&(u32, [i32; JOINTS], Command)> {
        self.last.as_ref()
    }
    /// Close the link; an error if the firmware does not exit cleanly.
    pub fn close(self) -> Result<()> {
        let status = self.link.close()?;
        if !status.success() {
            bail!("the firmware exited with {status}");
        }
        Ok(())
    }
    /// Send one observation as integers; the command as decided.
    pub fn observe_raw(
        &mut self,
        image: &[u8],
        joints: &[i32; JOINTS],
    ) -> Result<Command, LinkError> {
        self.tick += 1;
        let c = self.link.observe(self.tick, image, joints)?;
        self.last = Some((self.tick, *joints, c));
        Ok(c)
    }
}

impl Policy for FirmwarePolicy {
    fn reset(&mut self) -> Result<()> {
        self.link.reset().context("resetting the firmware")?;
        self.tick = 0;
        self.gripper_closed = false;
        self.last = None;
        Ok(())
    }
    fn act(&mut self, image: &[u8], arm: &[f32; ARM_JOINTS]) -> Result<Action> {
        let raw = raw_joints(arm, self.gripper_closed);
        let c = self.observe_raw(image, &raw)?;
        self.gripper_closed = c.gripper_closed;
        Ok(action_of(&c))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_and_joints_convert_at_the_boundary_only() {
        assert_eq!(point_q15((32767, 0)), [1.0, 0.0]);
        // Feature cell 0 covers image columns 0 and 1: its centre is at 1.0 in
        // Foxglove's corner convention; cell 31 (x = 1) at 63.0.
        assert_eq!(image_px([0.0, 1.0]), [1.0, 63.0]);
        let raw = raw_joints(&[0.5, -0.25, 0.0, 0.0, 0.0, 0.0, 1.0], true);
        assert_eq!(raw[0], 500_000);
        assert_eq!(raw[1], -250_000);
        assert_eq!(raw[ARM_JOINTS], units::GRIPPER_ONE - 1);
        let mut c = Command {
            tick: 1,
            joint_targets: [0; ARM_JOINTS],
            gripper_closed: true,
            td_points: Default::default(),
            n_td: 1,
            bu_points: Default::default(),
            n_bu: 0,
            status: Default::default(),
            faults: Default::default(),
            saturations: 0,
            tick_cost: 0,
        };
        c.joint_targets[6] = -1_500_000;
        c.td_points[0] = (32767, 16384);
        let a = action_of(&c);
        assert_eq!(a.targets[6], -1.5);
        assert_eq!(a.gripper, 1.0);
        assert_eq!(a.td_points.len(), 1);
        assert!(a.bu_points.is_empty());
        assert!((a.td_points[0][1] - 0.5).abs() < 1e-4);
    }
}
