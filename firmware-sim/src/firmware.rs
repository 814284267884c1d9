//! The firmware's control logic: bytes in, commands out, one policy tick per
//! valid observation, generic over the [`Policy`] so the fixed-point model
//! step plugs in without touching the link or the safety code.
//!
//! [`Firmware::feed`] runs, for every frame that closes in the bytes given:
//! frame accumulation and envelope check ([`FrameReader`]) → message decode →
//! tick-order check → policy tick (timed by the caller's [`CostMeter`], around
//! the call) → [`safety::clamp`] → command encoded and handed to `out`.
//!
//! What is answered (`Poll` is how the host says "nothing came back in time"):
//!
//! | received | answer |
//! |---|---|
//! | `Hello` | [`HelloReport`] |
//! | `Reset` | policy reset, tick order and watchdog restarted; [`HelloReport`] |
//! | `Observation`, tick newer than the last accepted | [`Command`] (the policy's, clamped; in safe mode the safe command) |
//! | `Poll` | the last command again, `POLL_REPLY` (+ `WATCHDOG_HOLD` once the watchdog tripped); a [`HelloReport`] if there is none since reset |
//! | anything rejected (CRC, COBS/postcard, oversize, version, malformed, duplicate, stale) | nothing; counted in [`Faults`], `FRAMES_DROPPED` on the next command |
//!
//! Safe mode (boot refused): the policy is never constructed, so it cannot
//! run; observations are answered with the observed joints (rate- and
//! limit-clamped like any command), the gripper unchanged, `SAFE_MODE`.
//! Nothing here can panic on input: every length is checked by the reader and
//! the decoder, counters saturate, and buffers are fixed arrays.
use crate::link::{
    self, decode_host, BootStatus, Command, ConfigSummary, Dir, Event, Faults, FrameReader, FwMsg,
    HelloReport, HostMsg, Reject, Status, Truncating, ARM_JOINTS, FW_FRAME_MAX, FW_PAYLOAD_MAX,
    GRIPPER_DIM, GRIPPER_ONE, HOST_FRAME_MAX, JOINTS, LINK_VERSION, MAX_BU, MAX_TD,
};
use crate::safety::{self, WATCHDOG_SLOTS};
use crate::{BootError, BootReport, Mode};

/// A control policy the firmware runs once per accepted observation.
pub trait Policy {
    /// Forget all recurrent state (a new episode).
    fn reset(&mut self);
    /// One tick: `image` is [`link::IMAGE_BYTES`] of RGB, `joints` 7 arm
    /// joints (µrad) and the gripper (Q15). The firmware clamps the result.
    fn tick(&mut self, image: &[u8], joints: &[i32; JOINTS]) -> PolicyOut;
}

/// What a policy decides in one tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct PolicyOut {
    /// Absolute arm joint targets, µrad.
    pub joint_targets: [i32; ARM_JOINTS],
    /// Gripper command.
    pub gripper_closed: bool,
    /// TD points, Q15 `(x, y)`.
    pub td_points: [(i16, i16); MAX_TD],
    /// How many TD points are meaningful (clamped to [`MAX_TD`]).
    pub n_td: u8,
    /// BU points, Q15 `(x, y)`.
    pub bu_points: [(i16, i16); MAX_BU],
    /// How many BU points are meaningful (clamped to [`MAX_BU`]).
    pub n_bu: u8,
    /// Saturation events in this tick.
    pub saturations: u32,
    /// The policy could not run its model this tick and holds the observed
    /// joints (the step's `status::REFUSED`): reported as `Status::MODEL_FAULT`.
    pub model_fault: bool,
}

/// Holds the observed joints and the observed gripper; no attention points.
/// It is what the `firmware-sim` binary runs until the fixed-point model step
/// lands (then the binary's one policy line changes).
#[derive(Clone, Copy, Debug, Default)]
pub struct HoldPolicy;

impl Policy for HoldPolicy {
    fn reset(&mut self) {}
    fn tick(&mut self, _image: &[u8], joints: &[i32; JOINTS]) -> PolicyOut {
        let mut t = [0i32; ARM_JOINTS];
        t.copy_from_slice(&joints[..ARM_JOINTS]);
        PolicyOut {
            joint_targets: t,
            gripper_closed: gripper_closed(joints),
            ..PolicyOut::default()
        }
    }
}

/// The gripper reading as a command: closed when at least half closed.
pub fn gripper_closed(joints: &[i32; JOINTS]) -> bool {
    joints[GRIPPER_DIM] >= GRIPPER_ONE / 2
}

/// Measures a policy call: the firmware reads `now` right before and right
/// after [`Policy::tick`] and reports the difference as `tick_cost`. The
/// caller owns the clock (host: wall-clock ns; QEMU: an instruction count);
/// the control logic reads none.
pub trait CostMeter {
    /// A monotonic reading.
    fn now(&mut self) -> u64;
}

/// A meter that always reads 0 (costs are 0): for deterministic tests.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoMeter;

impl CostMeter for NoMeter {
    fn now(&mut self) -> u64 {
        0
    }
}

/// Link state apart from the receive buffer and the policy.
#[derive(Clone, Debug)]
struct State {
    boot: BootStatus,
    faults: Faults,
    /// Tick of the last accepted observation since reset.
    last_tick: Option<u32>,
    /// The last command sent since reset (the rate limit's reference and the hold).
    last_cmd: Option<Command>,
    /// Frame slots since the last accepted observation.
    slots: u32,
    /// Frames rejected since the last command.
    dropped: bool,
}

impl State {
    fn slot(&mut self) {
        self.slots = self.slots.saturating_add(1);
        // Armed once a command exists to hold.
        if self.slots == WATCHDOG_SLOTS && self.last_cmd.is_some() {
            self.faults.watchdog_trips = self.faults.watchdog_trips.saturating_add(1);
        }
    }

    fn holding(&self) -> bool {
        self.slots >= WATCHDOG_SLOTS && self.last_cmd.is_some()
    }

    fn reject(&mut self, r: Reject) {
        self.faults.count(r);
        self.dropped = true;
        self.slot();
    }

    fn accept(&mut self) {
        self.faults.accepted = self.faults.accepted.saturating_add(1);
    }

    fn hello(&self) -> HelloReport {
        HelloReport {
            link_version: LINK_VERSION,
            boot: self.boot.clone(),
            faults: self.faults,
        }
    }
}

/// The firmware: receive buffer, policy (absent in safe mode), link state and
/// transmit buffers, all fixed-size (≈ 14 KB, dominated by one observation frame).
pub struct Firmware<P> {
    rx: FrameReader<HOST_FRAME_MAX>,
    policy: Option<P>,
    st: State,
    scratch: [u8; FW_PAYLOAD_MAX],
    tx: [u8; FW_FRAME_MAX],
}

impl<P: Policy> Firmware<P> {
    /// The firmware of a boot ([`crate::boot`]): ready with the policy `make_policy` builds
    /// from the validated controller (never called when boot refused the image), or safe
    /// with the reason — boot's, or the policy's own refusal (a blob the step cannot plan).
    pub fn boot<'f>(
        boot: crate::Boot<'f>,
        make_policy: impl FnOnce(&crate::Controller<'f>) -> Result<P, BootError>,
    ) -> Self {
        match boot {
            crate::Boot::Ready(c) => match make_policy(&c) {
                Ok(p) => Firmware::ready(&c.report(), p),
                Err(e) => Firmware::safe(&e),
            },
            crate::Boot::Safe(e) => Firmware::safe(&e),
        }
    }

    /// A firmware that booted: `report` is what boot validated.
    pub fn ready(report: &BootReport, policy: P) -> Self {
        let boot = BootStatus::Ready {
            blob_len: report.blob_len as u32,
            blob_crc: report.crc,
            tensors: report.tensors as u16,
            config: ConfigSummary {
                variant: report.config.variant as u8,
                dims: report.config.dims(),
            },
        };
        Self::with(boot, Some(policy))
    }

    /// A firmware whose boot was refused: safe mode, answering with `reason`.
    pub fn safe(reason: &BootError) -> Self {
        use core::fmt::Write;
        let mut w = Truncating(heapless::String::new());
        let _ = write!(w, "{reason}");
        Self::with(BootStatus::Safe { reason: w.0 }, None)
    }

    fn with(boot: BootStatus, policy: Option<P>) -> Self {
        Firmware {
            rx: FrameReader::new(Dir::HostToFw),
            policy,
            st: State {
                boot,
                faults: Faults::default(),
                last_tick: None,
                last_cmd: None,
                slots: 0,
                dropped: false,
            },
            scratch: [0; FW_PAYLOAD_MAX],
            tx: [0; FW_FRAME_MAX],
        }
    }

    /// Ready or safe.
    pub fn mode(&self) -> Mode {
        if self.policy.is_some() {
            Mode::Ready
        } else {
            Mode::Safe
        }
    }

    /// Counters since boot.
    pub fn faults(&self) -> &Faults {
        &self.st.faults
    }

    /// What a `Hello` would be answered with now.
    pub fn hello(&self) -> HelloReport {
        self.st.hello()
    }

    /// The policy (absent in safe mode).
    pub fn policy(&self) -> Option<&P> {
        self.policy.as_ref()
    }

    /// Consume `bytes` from the link (any chunking, any content); for every
    /// answer, call `out` with one encoded frame. `meter` times policy calls.
    pub fn feed(&mut self, bytes: &[u8], meter: &mut impl CostMeter, out: &mut impl FnMut(&[u8])) {
        let mut rest = bytes;
        while !rest.is_empty() {
            let (ev, r) = self.rx.next(rest);
            rest = r;
            let reply = match ev {
                None => None,
                Some(Event::Rejected(j)) => {
                    self.st.reject(j);
                    None
                }
                Some(Event::Frame(f)) => match decode_host(f.payload) {
                    Err(j) => {
                        self.st.reject(j);
                        None
                    }
                    Ok(msg) => handle(&mut self.policy, &mut self.st, f.tick, msg, meter),
                },
            };
            if let Some((tick, msg)) = reply {
                // Cannot fail: the largest message fits (tested in `link`).
                if let Ok(frame) =
                    link::encode(Dir::FwToHost, tick, &msg, &mut self.scratch, &mut self.tx)
                {
                    out(frame);
                }
            }
        }
    }
}

/// Act on one valid message; the answer (envelope tick, message), if any.
fn handle<P: Policy>(
    policy: &mut Option<P>,
    st: &mut State,
    tick: u32,
    msg: HostMsg<'_>,
    meter: &mut impl CostMeter,
) -> Option<(u32, FwMsg)> {
    match msg {
        HostMsg::Hello => {
            st.accept();
            st.slot();
            Some((0, FwMsg::HelloReport(st.hello())))
        }
        HostMsg::Reset => {
            st.accept();
            if let Some(p) = policy.as_mut() {
                p.reset();
            }
            st.last_tick = None;
            st.last_cmd = None;
            st.slots = 0;
            st.dropped = false;
            Some((0, FwMsg::HelloReport(st.hello())))
        }
        HostMsg::Poll => {
            st.accept();
            st.faults.polls = st.faults.polls.saturating_add(1);
            st.slot();
            let hold = st.holding();
            let dropped = st.dropped;
            let faults = st.faults;
            match st.last_cmd.as_mut() {
                None => Some((0, FwMsg::HelloReport(st.hello()))),
                Some(c) => {
                    let mut status = (c.status & Status::SAFE_MODE) | Status::POLL_REPLY;
                    status.set(Status::WATCHDOG_HOLD, hold);
                    status.set(Status::FRAMES_DROPPED, dropped);
                    let mut cmd = *c;
                    cmd.status = status;
                    cmd.faults = faults;
                    cmd.saturations = 0;
                    cmd.tick_cost = 0;
                    st.dropped = false;
                    Some((cmd.tick, FwMsg::Command(cmd)))
                }
            }
        }
        HostMsg::Observation { image, joints } => {
            if let Some(last) = st.last_tick {
                if tick == last {
                    st.reject(Reject::Duplicate);
                    return None;
                }
                if tick < last {
                    st.reject(Reject::Stale);
                    return None;
                }
            }
            st.accept();
            st.last_tick = Some(tick);
            st.slots = 0;
            let mut observed = [0i32; ARM_JOINTS];
            observed.copy_from_slice(&joints[..ARM_JOINTS]);
            let reference = match &st.last_cmd {
                Some(c) => c.joint_targets,
                None => safety::within_limits(&observed),
            };
            let mut status = Status::empty();
            let (out, cost) = match policy.as_mut() {
                Some(p) => {
                    let t0 = meter.now();
                    let out = p.tick(image, &joints);
                    let t1 = meter.now();
                    (out, t1.saturating_sub(t0))
                }
                None => {
                    status |= Status::SAFE_MODE;
                    let gripper = match &st.last_cmd {
                        Some(c) => c.gripper_closed,
                        None => gripper_closed(&joints),
                    };
                    let out = PolicyOut {
                        joint_targets: observed,
                        gripper_closed: gripper,
                        ..PolicyOut::default()
                    };
                    (out, 0)
                }
            };
            let (targets, clamped) = safety::clamp(&out.joint_targets, &reference);
            status |= clamped;
            if !clamped.is_empty() {
                st.faults.clamped = st.faults.clamped.saturating_add(1);
            }
            status.set(Status::MODEL_FAULT, out.model_fault);
            if out.saturations > 0 {
                status |= Status::SATURATED;
                st.faults.saturated = st.faults.saturated.saturating_add(1);
            }
            status.set(Status::FRAMES_DROPPED, st.dropped);
            status.set(Status::FIRST, st.last_cmd.is_none());
            let n_td = out.n_td.min(MAX_TD as u8);
            let n_bu = out.n_bu.min(MAX_BU as u8);
            let cmd = Command {
                tick,
                joint_targets: targets,
                gripper_closed: out.gripper_closed,
                td_points: out.td_points,
                n_td,
                bu_points: out.bu_points,
                n_bu,
                status,
                faults: st.faults,
                saturations: out.saturations,
                tick_cost: cost,
            };
            st.last_cmd = Some(cmd);
            st.dropped = false;
            Some((tick, FwMsg::Command(cmd)))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{decode_fw, HOST_PAYLOAD_MAX, IMAGE_BYTES};
    use a3rnn_runtime::config::ModelConfig;
    use std::vec;
    use std::vec::Vec;

    /// Moves every joint by +0.5 rad from the observation (always rate-clamped).
    struct Runaway(u32);

    impl Policy for Runaway {
        fn reset(&mut self) {
            self.0 = 0;
        }
        fn tick(&mut self, _image: &[u8], joints: &[i32; JOINTS]) -> PolicyOut {
            self.0 += 1;
            let mut t = [0; ARM_JOINTS];
            for (j, v) in t.iter_mut().enumerate() {
                *v = joints[j] + 500_000;
            }
            PolicyOut {
                joint_targets: t,
                n_td: 9,
                saturations: self.0 % 2,
                ..PolicyOut::default()
            }
        }
    }

    fn report() -> BootReport {
        BootReport {
            blob_len: 1000,
            crc: 0x1234,
            tensors: 10,
            config: ModelConfig::default(),
        }
    }

    fn send(fw: &mut Firmware<impl Policy>, tick: u32, msg: &HostMsg<'_>) -> Vec<FwMsg> {
        let mut scratch = vec![0u8; HOST_PAYLOAD_MAX];
        let mut buf = vec![0u8; HOST_FRAME_MAX];
        let f = link::encode(Dir::HostToFw, tick, msg, &mut scratch, &mut buf).unwrap();
        feed(fw, f)
    }

    fn feed(fw: &mut Firmware<impl Policy>, bytes: &[u8]) -> Vec<FwMsg> {
        let mut got = Vec::new();
        fw.feed(bytes, &mut NoMeter, &mut |frame: &[u8]| {
            let mut r = FrameReader::<FW_FRAME_MAX>::new(Dir::FwToHost);
            let mut rest = frame;
            while !rest.is_empty() {
                let (ev, r2) = r.next(rest);
                rest = r2;
                match ev {
                    Some(Event::Frame(f)) => got.push(decode_fw(f.payload).unwrap()),
                    Some(Event::Rejected(j)) => panic!("firmware sent a bad frame: {j:?}"),
                    None => {}
                }
            }
        });
        got
    }

    fn obs(joints: [i32; JOINTS], image: &[u8]) -> HostMsg<'_> {
        HostMsg::Observation { image, joints }
    }

    fn command(m: &[FwMsg]) -> Command {
        match m {
            [FwMsg::Command(c)] => *c,
            other => panic!("expected one command, got {other:?}"),
        }
    }

    /// Holds the observed joints and says its model refused (the step's
    /// `status::REFUSED`).
    struct Refusing;

    impl Policy for Refusing {
        fn reset(&mut self) {}
        fn tick(&mut self, _image: &[u8], joints: &[i32; JOINTS]) -> PolicyOut {
            let mut t = [0; ARM_JOINTS];
            t.copy_from_slice(&joints[..ARM_JOINTS]);
            PolicyOut {
                joint_targets: t,
                model_fault: true,
                ..PolicyOut::default()
            }
        }
    }

    #[test]
    fn a_model_fault_is_reported_in_the_command_status() {
        let image = vec![0u8; IMAGE_BYTES];
        let joints = [
            100_000, -200_000, 0, -1_500_000, 0, 1_800_000, 700_000, 30_000,
        ];
        let mut fw = Firmware::ready(&report(), Refusing);
        let c = command(&send(&mut fw, 1, &obs(joints, &image)));
        assert!(c.status.contains(Status::MODEL_FAULT), "{:?}", c.status);
        assert_eq!(c.joint_targets, joints[..ARM_JOINTS]);
        let mut fw = Firmware::ready(&report(), Runaway(0));
        let c = command(&send(&mut fw, 1, &obs(joints, &image)));
        assert!(!c.status.contains(Status::MODEL_FAULT), "{:?}", c.status);
    }

    #[test]
    fn every_command_is_clamped_and_counted_and_old_ticks_are_dropped() {
        let image = vec![0u8; IMAGE_BYTES];
        let mut fw = Firmware::ready(&report(), Runaway(0));
        let j = [0, 0, 0, -1_000_000, 0, 1_000_000, 0, 0];
        let c1 = command(&send(&mut fw, 5, &obs(j, &image)));
        assert!(c1.status.contains(Status::CLAMPED_RATE | Status::FIRST));
        assert!(c1.status.contains(Status::SATURATED));
        assert_eq!(c1.n_td as usize, MAX_TD);
        assert_eq!(c1.joint_targets[0], 200_000);
        assert!(send(&mut fw, 5, &obs(j, &image)).is_empty());
        assert!(send(&mut fw, 4, &obs(j, &image)).is_empty());
        let c2 = command(&send(&mut fw, 6, &obs(j, &image)));
        assert!(c2.status.contains(Status::FRAMES_DROPPED));
        assert!(!c2.status.contains(Status::FIRST));
        // Relative to the last command, not to the observation.
        assert_eq!(c2.joint_targets[0], 400_000);
        assert_eq!(c2.faults.duplicate, 1);
        assert_eq!(c2.faults.stale, 1);
        assert_eq!(c2.faults.accepted, 2);
        assert_eq!(c2.faults.clamped, 2);
    }

    #[test]
    fn the_watchdog_holds_after_k_empty_slots_and_releases_on_a_valid_observation() {
        let image = vec![0u8; IMAGE_BYTES];
        let mut fw = Firmware::ready(&report(), HoldPolicy);
        let j = [0, 0, 0, -1_000_000, 0, 1_000_000, 0, GRIPPER_ONE];
        let c = command(&send(&mut fw, 1, &obs(j, &image)));
        assert!(c.gripper_closed);
        for k in 1..=WATCHDOG_SLOTS + 1 {
            let p = command(&send(&mut fw, 0, &HostMsg::Poll));
            assert!(p.status.contains(Status::POLL_REPLY));
            assert_eq!(
                p.status.contains(Status::WATCHDOG_HOLD),
                k >= WATCHDOG_SLOTS
            );
            assert_eq!(p.joint_targets, c.joint_targets);
            assert_eq!(p.tick, 1);
        }
        let c2 = command(&send(&mut fw, 2, &obs(j, &image)));
        assert!(!c2.status.contains(Status::WATCHDOG_HOLD));
        assert_eq!(c2.faults.watchdog_trips, 1);
        assert_eq!(c2.faults.polls, WATCHDOG_SLOTS + 1);
    }

    #[test]
    fn safe_mode_answers_observations_with_the_observed_joints_and_never_runs_a_policy() {
        let image = vec![0u8; IMAGE_BYTES];
        let mut fw: Firmware<Runaway> = Firmware::safe(&BootError::EmptyFlash);
        assert_eq!(fw.mode(), Mode::Safe);
        match &send(&mut fw, 0, &HostMsg::Hello)[..] {
            [FwMsg::HelloReport(h)] => match &h.boot {
                BootStatus::Safe { reason } => assert!(reason.contains("flash is empty")),
                b => panic!("{b:?}"),
            },
            m => panic!("{m:?}"),
        }
        let j = [1, 2, 3, -100_000, 5, 6, 7, 0];
        let c = command(&send(&mut fw, 1, &obs(j, &image)));
        assert_eq!(c.status, Status::SAFE_MODE | Status::FIRST);
        assert_eq!(&c.joint_targets[..], &j[..ARM_JOINTS]);
        assert!(!c.gripper_closed);
        assert_eq!(c.n_td + c.n_bu, 0);
    }

    #[test]
    fn reset_restarts_the_tick_order_and_the_rate_reference() {
        let image = vec![0u8; IMAGE_BYTES];
        let mut fw = Firmware::ready(&report(), Runaway(0));
        let j = [0, 0, 0, -1_000_000, 0, 1_000_000, 0, 0];
        command(&send(&mut fw, 10, &obs(j, &image)));
        assert!(matches!(
            &send(&mut fw, 0, &HostMsg::Reset)[..],
            [FwMsg::HelloReport(_)]
        ));
        assert_eq!(fw.policy().unwrap().0, 0);
        let c = command(&send(&mut fw, 1, &obs(j, &image)));
        assert!(c.status.contains(Status::FIRST));
        assert_eq!(c.joint_targets[0], 200_000);
    }

    #[test]
    fn a_frame_with_bytes_after_its_envelope_is_dropped_counted_and_not_answered() {
        let image = vec![0u8; IMAGE_BYTES];
        let j = [0, 0, 0, -1_000_000, 0, 1_000_000, 0, 0];
        let mut fw = Firmware::ready(&report(), HoldPolicy);
        // A valid observation envelope, then a second one (a Hello) in the
        // same COBS frame: the frame's decoded bytes are both envelopes.
        let mut scratch = vec![0u8; HOST_PAYLOAD_MAX];
        let mut buf = vec![0u8; HOST_FRAME_MAX];
        let mut decoded = Vec::new();
        for (tick, msg) in [(1, obs(j, &image)), (0, HostMsg::Hello)] {
            let f = link::encode(Dir::HostToFw, tick, &msg, &mut scratch, &mut buf).unwrap();
            let mut body = f[1..].to_vec();
            let n = link::cobs_decode_in_place(&mut body).unwrap();
            decoded.extend_from_slice(&body[..n]);
        }
        let mut spliced = vec![0u8; decoded.len() + decoded.len() / 254 + 3];
        let n = link::cobs_encode(&[&decoded], &mut spliced[1..]).unwrap();
        assert!(feed(&mut fw, &spliced[..1 + n]).is_empty(), "not answered");
        assert_eq!(fw.faults().malformed, 1);
        assert_eq!(fw.faults().accepted, 0);
        // Negative twin: the observation alone is answered, and says a frame
        // was dropped before it.
        let c = command(&send(&mut fw, 1, &obs(j, &image)));
        assert!(c.status.contains(Status::FRAMES_DROPPED | Status::FIRST));
        assert_eq!((c.faults.malformed, c.faults.accepted), (1, 1));
        assert_eq!(c.faults.frames(), 2);
    }

    #[test]
    fn garbage_of_every_kind_never_stops_the_answers() {
        let image = vec![7u8; IMAGE_BYTES];
        let mut fw = Firmware::ready(&report(), HoldPolicy);
        let mut rng = 0x1234_5678u32;
        let mut junk = vec![0u8; 50_000];
        for b in junk.iter_mut() {
            rng ^= rng << 13;
            rng ^= rng >> 17;
            rng ^= rng << 5;
            *b = (rng >> 24) as u8;
        }
        for chunk in [1usize, 17, 4096, 50_000] {
            for part in junk.chunks(chunk) {
                let _ = feed(&mut fw, part);
            }
        }
        let j = [0, 0, 0, -1_000_000, 0, 1_000_000, 0, 0];
        let c = command(&send(&mut fw, 1, &obs(j, &image)));
        assert!(c.faults.rejected() > 0);
        assert!(c.status.contains(Status::FRAMES_DROPPED));
    }
}
