//! Bit-exact replay: a recorded session's observations, in order, to a fresh firmware
//! booted on a flash image; every command must be bit-identical to the recorded one —
//! everything the controller decided (targets, gripper, points, status, fault counters,
//! saturations). The tick cost is a measurement, not a decision, and is compared by nobody.
//!
//! The frames go out exactly as `a3 verify` sent them: a hello, then per episode a reset
//! and the observations with their link ticks.
use crate::link::{FirmwareLink, LinkOptions};
use crate::session::Session;
use a3rnn_firmware_sim::link::{BootStatus, Command};
use anyhow::{bail, Context, Result};
use serde::Serialize;
use std::path::Path;

/// Where the replayed commands first differ from the recording.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct FirstDivergence {
    /// Episode index in the session.
    pub episode: u32,
    /// Link tick within the episode.
    pub tick: u32,
    /// The command field that differs.
    pub field: String,
    /// Its recorded value.
    pub recorded: String,
    /// Its replayed value.
    pub replayed: String,
}

/// The report of `a3 replay` (`--json`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ReplayReport {
    /// Ticks replayed (up to and including the first divergence).
    pub ticks: usize,
    /// Ticks whose command was identical.
    pub identical: usize,
    /// The first difference, `null` when none.
    pub first_divergence: Option<FirstDivergence>,
    /// Whether the booted blob is the recording's (CRC and length from the hellos).
    pub same_blob: bool,
}

/// The first field (in declaration order) in which two commands differ,
/// ignoring `tick_cost`; `(field, recorded, replayed)`.
pub fn first_difference(rec: &Command, got: &Command) -> Option<(String, String, String)> {
    // Destructured so a new Command field cannot be forgotten here.
    let Command {
        tick,
        joint_targets,
        gripper_closed,
        td_points,
        n_td,
        bu_points,
        n_bu,
        status,
        faults,
        saturations,
        tick_cost: _,
    } = rec;
    let fields: [(&str, bool, String, String); 10] = [
        field("tick", tick, &got.tick),
        field("joint_targets", joint_targets, &got.joint_targets),
        field("gripper_closed", gripper_closed, &got.gripper_closed),
        field("n_td", n_td, &got.n_td),
        field("td_points", td_points, &got.td_points),
        field("n_bu", n_bu, &got.n_bu),
        field("bu_points", bu_points, &got.bu_points),
        field("status", status, &got.status),
        field("faults", faults, &got.faults),
        field("saturations", saturations, &got.saturations),
    ];
    fields
        .into_iter()
        .find(|(_, same, _, _)| !same)
        .map(|(n, _, a, b)| (n.to_string(), a, b))
}

fn field<T: PartialEq + std::fmt::Debug>(
    name: &'static str,
    a: &T,
    b: &T,
) -> (&'static str, bool, String, String) {
    (name, a == b, format!("{a:?}"), format!("{b:?}"))
}

/// Replay `s` against a fresh firmware on `image`; stops at the first
/// divergence. `on_tick` runs after each tick (a progress bar).
pub fn replay(
    s: &Session,
    image: &Path,
    opts: &LinkOptions,
    mut on_tick: impl FnMut(),
) -> Result<ReplayReport> {
    // A session with no ticks would "replay" against any image: nothing was compared.
    anyhow::ensure!(
        s.ticks() > 0,
        "the session holds no ticks: there is nothing to replay, so nothing could be checked"
    );
    let mut link = FirmwareLink::spawn(image, opts)?;
    let hello = link.hello().context("asking the firmware for its hello")?;
    let same_blob = match &hello.boot {
        BootStatus::Ready {
            blob_crc, blob_len, ..
        } => *blob_crc == s.info.blob_crc && *blob_len == s.info.blob_len,
        BootStatus::Safe { reason } => {
            bail!("the firmware refused {} at boot: {reason}", image.display())
        }
    };
    let mut ticks = 0;
    for ep in &s.episodes {
        link.reset().context("resetting the firmware")?;
        for t in &ep.ticks {
            let got = link
                .observe(t.command.tick, &t.image, &t.joints)
                .with_context(|| {
                    format!("episode {}, tick {}", ep.record.episode, t.command.tick)
                })?;
            ticks += 1;
            on_tick();
            if let Some((field, recorded, replayed)) = first_difference(&t.command, &got) {
                return Ok(ReplayReport {
                    ticks,
                    identical: ticks - 1,
                    first_divergence: Some(FirstDivergence {
                        episode: ep.record.episode,
                        tick: t.command.tick,
                        field,
                        recorded,
                        replayed,
                    }),
                    same_blob,
                });
            }
        }
    }
    let status = link.close()?;
    if !status.success() {
        bail!("the firmware exited with {status} after the replay");
    }
    Ok(ReplayReport {
        ticks,
        identical: ticks,
        first_divergence: None,
        same_blob,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_differing_field_is_named_and_tick_cost_is_ignored() {
        let a = Command {
            tick: 3,
            joint_targets: [1; 7],
            gripper_closed: false,
            td_points: Default::default(),
            n_td: 1,
            bu_points: Default::default(),
            n_bu: 1,
            status: Default::default(),
            faults: Default::default(),
            saturations: 0,
            tick_cost: 5,
        };
        let mut b = a;
        b.tick_cost = 99;
        assert_eq!(first_difference(&a, &b), None);
        b.bu_points[0].1 = 7;
        b.saturations = 1;
        let (f, rec, got) = first_difference(&a, &b).unwrap();
        assert_eq!(f, "bu_points");
        assert!(rec.starts_with("[(0, 0)"), "{rec}");
        assert!(got.starts_with("[(0, 7)"), "{got}");
    }
}
