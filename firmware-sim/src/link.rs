//! The host ⇄ firmware link, version [`LINK_VERSION`]: typed messages,
//! postcard-encoded, each in a checked envelope, COBS-framed on a byte stream.
//!
//! One frame on the wire is `0x00 · COBS(postcard(Envelope)) · 0x00`:
//! - [`Envelope`] = `{ version: u16, tick: u32, payload: bytes, crc: u32 }`,
//!   `payload` = postcard of a [`HostMsg`] (host → firmware) or a [`FwMsg`]
//!   (firmware → host), `crc` = CRC-32/ISO-HDLC ([`a3rnn_runtime::blob::CRC`])
//!   over `direction · version (LE) · tick (LE) · payload` ([`frame_crc`]).
//!   The direction byte (`'H'` or `'F'`) is not sent: it only makes a frame sent
//!   the wrong way fail its CRC. Because the CRC covers the header, a flipped
//!   tick or version bit is caught like a flipped payload bit.
//! - The envelope fills its frame exactly: bytes after it inside the same
//!   frame (a second envelope included) make the frame [`Reject::Malformed`]
//!   (dropped, counted, not answered), even when the first envelope is valid.
//! - The leading `0x00` ends whatever garbage preceded the frame; empty frames
//!   (two zeros in a row) are skipped, not counted. The COBS is this
//!   module's own ([`cobs_encode`], [`cobs_decode_in_place`]: the same bytes as
//!   postcard's `to_slice_cobs`/`CobsAccumulator`, tested against them, but with
//!   no panic path, so the Cortex-M7 firmware can be proven panic-free);
//!   postcard does the plain serialization.
//! - Every buffer is an array sized here at compile time: [`HOST_FRAME_MAX`]
//!   (an observation: 64×64×3 image + 8 joints) and [`FW_FRAME_MAX`].
//!
//! Joint units are the runtime's raw integers (`a3rnn_runtime::units`): arm
//! joints in micro-radians, the gripper (index 7) in Q15 (0 open …
//! [`GRIPPER_ONE`] = 32768 closed).
//! Attention points are Q15 `(x, y)` in `[0, 1]²` (`a3rnn_runtime::coords`).
//!
//! [`FrameReader`] accumulates a frame (as postcard's `CobsAccumulator` does)
//! and adds what a firmware needs beyond it: an oversized frame is dropped up
//! to its closing zero (postcard's accumulator would start a new frame in its
//! middle), and each frame ends in exactly one [`Event`], so counters can be
//! matched to what was sent.
use a3rnn_runtime::blob::CRC;
use a3rnn_runtime::config::{cap, N_DIMS};
use bitflags::bitflags;
use core::fmt;
use serde::{Deserialize, Serialize};

/// Link protocol version carried by every envelope.
pub const LINK_VERSION: u16 = 1;
/// Arm joints (micro-radians), the gripper's index and its closed value
/// (Q15): the runtime's raw joint units, re-exported.
pub use a3rnn_runtime::units::{ARM_JOINTS, GRIPPER_DIM, GRIPPER_ONE};
/// Joint-state width: 7 arm joints + the gripper.
pub const JOINTS: usize = cap::JOINTS;
/// Bytes of an observation's image: 64×64 RGB, row 0 = top.
pub const IMAGE_BYTES: usize = cap::IMG * cap::IMG * cap::IMG_C;
/// Most TD points a command carries.
pub const MAX_TD: usize = cap::MAX_N_TD;
/// Most BU points a command carries.
pub const MAX_BU: usize = cap::MAX_N_BU;
/// Longest safe-mode reason carried in a [`HelloReport`] (longer ones are cut).
pub const REASON_LEN: usize = 200;

const _: () = assert!(JOINTS == ARM_JOINTS + 1 && GRIPPER_DIM == ARM_JOINTS);

/// Which way a frame travels (salts its CRC).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dir {
    /// Host to firmware.
    HostToFw,
    /// Firmware to host.
    FwToHost,
}

impl Dir {
    fn byte(self) -> u8 {
        match self {
            Dir::HostToFw => b'H',
            Dir::FwToHost => b'F',
        }
    }
}

/// The checked envelope around every message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Envelope<'a> {
    /// [`LINK_VERSION`] of the sender.
    pub version: u16,
    /// Tick number: an observation's tick, the tick a command answers; 0 for
    /// messages outside the tick sequence.
    pub tick: u32,
    /// postcard bytes of the message.
    #[serde(borrow)]
    pub payload: &'a [u8],
    /// [`frame_crc`] of direction, version, tick and payload.
    pub crc: u32,
}

/// CRC-32 of a frame: direction byte, version and tick (little-endian), payload.
pub fn frame_crc(dir: Dir, version: u16, tick: u32, payload: &[u8]) -> u32 {
    let mut d = CRC.digest();
    d.update(&[dir.byte()]);
    d.update(&version.to_le_bytes());
    d.update(&tick.to_le_bytes());
    d.update(payload);
    d.finalize()
}

/// Host → firmware messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum HostMsg<'a> {
    /// Ask for the [`HelloReport`] (boot report or safe-mode reason).
    Hello,
    /// One tick's sensor frame; the tick is the envelope's.
    Observation {
        /// [`IMAGE_BYTES`] of RGB.
        #[serde(borrow)]
        image: &'a [u8],
        /// 7 arm joints (µrad) + gripper (Q15).
        joints: [i32; JOINTS],
    },
    /// Start a new episode: reset the policy state and the tick order.
    Reset,
    /// "No command arrived in time": the firmware answers with its current
    /// (possibly held) command. Advances the watchdog by one slot.
    Poll,
}

/// Firmware → host messages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FwMsg {
    /// Answer to `Hello` and `Reset` (and to `Poll` before any command).
    HelloReport(HelloReport),
    /// Answer to an observation (and to `Poll` once a command exists).
    Command(Command),
}

/// Who the firmware is and how it booted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HelloReport {
    /// The firmware's [`LINK_VERSION`].
    pub link_version: u16,
    /// Boot outcome.
    pub boot: BootStatus,
    /// Counters since boot.
    pub faults: Faults,
}

/// What boot found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum BootStatus {
    /// Image and blob valid: the policy runs.
    Ready {
        /// Bytes of the blob.
        blob_len: u32,
        /// The blob's CRC-32.
        blob_crc: u32,
        /// Tensors in the blob's table.
        tensors: u16,
        /// The model the blob holds.
        config: ConfigSummary,
    },
    /// Boot refused: every observation gets the safe command.
    Safe {
        /// Why (the boot error's sentence, cut at [`REASON_LEN`] bytes).
        reason: heapless::String<REASON_LEN>,
    },
}

/// The model configuration in a hello: variant code and dimensions in
/// `ModelConfig::dims` order (`a3rnn_runtime::config::DIM_NAMES`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConfigSummary {
    /// `config::Variant` code.
    pub variant: u8,
    /// The dimension fields.
    pub dims: [u16; N_DIMS],
}

bitflags! {
    /// Status flags of a [`Command`].
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
    pub struct Status: u16 {
        /// Boot was refused; this is the safe command (observed joints).
        const SAFE_MODE = 1 << 0;
        /// No valid observation for `WATCHDOG_SLOTS` frame slots: holding the last command.
        const WATCHDOG_HOLD = 1 << 1;
        /// A target was clamped to the joint limits.
        const CLAMPED_LIMIT = 1 << 2;
        /// A target was clamped to the per-tick change.
        const CLAMPED_RATE = 1 << 3;
        /// Either clamp bit.
        const CLAMPED = Self::CLAMPED_LIMIT.bits() | Self::CLAMPED_RATE.bits();
        /// The policy saturated somewhere in this tick.
        const SATURATED = 1 << 4;
        /// Frames were rejected since the previous command.
        const FRAMES_DROPPED = 1 << 5;
        /// Answers a `Poll`: repeats (or holds) the last decision, no new tick ran.
        const POLL_REPLY = 1 << 6;
        /// First command since boot or `Reset`.
        const FIRST = 1 << 7;
        /// The model's step refused a kernel's arguments this tick (never with
        /// a blob the firmware booted: `Plan::new` checked every shape); the
        /// command holds the observed joints.
        const MODEL_FAULT = 1 << 8;
    }
}

impl Serialize for Status {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.bits().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Status {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(Status::from_bits_retain(u16::deserialize(d)?))
    }
}

/// Fault and event counters since boot (never reset by `Reset`), in every
/// [`Command`] and [`HelloReport`]. Each received non-empty frame lands in
/// exactly one of `accepted`, `crc`, `decode`, `oversize`, `version`,
/// `malformed`, `duplicate`, `stale` (see [`Faults::frames`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Faults {
    /// Valid frames acted on (observations, polls, hellos, resets).
    pub accepted: u32,
    /// Frames whose CRC did not match.
    pub crc: u32,
    /// Frames that were not valid COBS or whose envelope postcard could not read.
    pub decode: u32,
    /// Frames longer than [`HOST_FRAME_MAX`], dropped up to their closing zero.
    pub oversize: u32,
    /// Frames of another link version.
    pub version: u32,
    /// CRC right but the message is unreadable or wrong (image length,
    /// bytes after the message in its payload, bytes after the envelope in
    /// its frame).
    pub malformed: u32,
    /// Observations whose tick equals the last accepted one.
    pub duplicate: u32,
    /// Observations whose tick is older than the last accepted one (stale, out of order).
    pub stale: u32,
    /// Valid `Poll`s (also in `accepted`).
    pub polls: u32,
    /// Times the watchdog tripped (entered the hold).
    pub watchdog_trips: u32,
    /// Commands sent with a clamp bit set.
    pub clamped: u32,
    /// Ticks in which the policy saturated.
    pub saturated: u32,
}

impl Faults {
    /// Frames dropped for any reason.
    pub fn rejected(&self) -> u32 {
        self.crc
            .saturating_add(self.decode)
            .saturating_add(self.oversize)
            .saturating_add(self.version)
            .saturating_add(self.malformed)
            .saturating_add(self.duplicate)
            .saturating_add(self.stale)
    }

    /// Every non-empty frame received.
    pub fn frames(&self) -> u32 {
        self.accepted.saturating_add(self.rejected())
    }

    /// Count one rejected frame.
    pub fn count(&mut self, r: Reject) {
        let c = match r {
            Reject::Crc => &mut self.crc,
            Reject::Decode => &mut self.decode,
            Reject::Oversize => &mut self.oversize,
            Reject::Version { .. } => &mut self.version,
            Reject::Malformed => &mut self.malformed,
            Reject::Duplicate => &mut self.duplicate,
            Reject::Stale => &mut self.stale,
        };
        *c = c.saturating_add(1);
    }
}

/// One tick's answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Command {
    /// Tick of the observation this decision answers.
    pub tick: u32,
    /// Absolute arm joint targets, µrad, within the joint limits and the per-tick change.
    pub joint_targets: [i32; ARM_JOINTS],
    /// Gripper command.
    pub gripper_closed: bool,
    /// TD attention points, Q15 `(x, y)`; the first `n_td` are meaningful.
    pub td_points: [(i16, i16); MAX_TD],
    /// Number of TD points.
    pub n_td: u8,
    /// BU attention points, Q15 `(x, y)`; the first `n_bu` are meaningful.
    pub bu_points: [(i16, i16); MAX_BU],
    /// Number of BU points.
    pub n_bu: u8,
    /// Status flags.
    pub status: Status,
    /// Counters since boot.
    pub faults: Faults,
    /// Saturation events the policy reported for this tick.
    pub saturations: u32,
    /// Cost of the policy call, measured around it by the caller's meter (host:
    /// wall-clock ns, varies run to run; 0 when no policy ran). Not a decision:
    /// replay compares everything else.
    pub tick_cost: u64,
}

/// Why a frame was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reject {
    /// CRC mismatch.
    Crc,
    /// Not COBS, or the envelope does not decode.
    Decode,
    /// Longer than the receive buffer.
    Oversize,
    /// Another link version.
    Version {
        /// The version the frame carried.
        found: u16,
    },
    /// CRC right, but the message is unreadable or invalid, or bytes follow
    /// the envelope in its frame.
    Malformed,
    /// Observation tick equal to the last accepted one.
    Duplicate,
    /// Observation tick older than the last accepted one.
    Stale,
}

impl fmt::Display for Reject {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reject::Crc => write!(f, "CRC mismatch"),
            Reject::Decode => write!(f, "not a COBS/postcard envelope"),
            Reject::Oversize => write!(f, "frame longer than the receive buffer"),
            Reject::Version { found } => {
                write!(f, "link version {found}, expected {LINK_VERSION}")
            }
            Reject::Malformed => write!(f, "message malformed"),
            Reject::Duplicate => write!(f, "duplicate tick"),
            Reject::Stale => write!(f, "stale or out-of-order tick"),
        }
    }
}

// ---- sizes, fixed at compile time ----

const fn varint_max(bits: usize) -> usize {
    bits.div_ceil(7)
}

const fn varint_len(v: usize) -> usize {
    let mut n = 1;
    let mut x = v >> 7;
    while x > 0 {
        n += 1;
        x >>= 7;
    }
    n
}

/// Most postcard bytes of a [`HostMsg`]: an observation (variant, image
/// length prefix and bytes, 8 zig-zag varint joints).
pub const HOST_PAYLOAD_MAX: usize =
    1 + varint_len(IMAGE_BYTES) + IMAGE_BYTES + JOINTS * varint_max(32);
/// Bound on the postcard bytes of a [`FwMsg`] (tested against the largest one).
pub const FW_PAYLOAD_MAX: usize = 512;

/// Most postcard bytes of an envelope around `payload_max` bytes.
pub const fn envelope_max(payload_max: usize) -> usize {
    varint_max(16) + varint_max(32) + varint_len(payload_max) + payload_max + varint_max(32)
}

/// Most bytes of a frame on the wire: leading zero, COBS of the envelope, trailing zero.
pub const fn frame_max(payload_max: usize) -> usize {
    let n = envelope_max(payload_max);
    1 + n + n.div_ceil(254) + 1 + 1
}

/// Longest host → firmware frame (an observation), bytes.
pub const HOST_FRAME_MAX: usize = frame_max(HOST_PAYLOAD_MAX);
/// Longest firmware → host frame, bytes.
pub const FW_FRAME_MAX: usize = frame_max(FW_PAYLOAD_MAX);

// ---- send ----

/// Why a frame could not be encoded (a buffer too small: a bug, not input).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncodeError;

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "link frame does not fit its buffer")
    }
}

/// Encode `msg` as one frame into `out` (via `scratch` for the payload);
/// returns the frame's bytes (`0x00 · COBS · 0x00`).
pub fn encode<'o, M: Serialize>(
    dir: Dir,
    tick: u32,
    msg: &M,
    scratch: &mut [u8],
    out: &'o mut [u8],
) -> Result<&'o [u8], EncodeError> {
    let payload = postcard::to_slice(msg, scratch).map_err(|_| EncodeError)?;
    let env = Envelope {
        version: LINK_VERSION,
        tick,
        payload,
        crc: frame_crc(dir, LINK_VERSION, tick, payload),
    };
    // postcard of the envelope = varints of version, tick and the payload's
    // length, the payload, the varint of the CRC: COBS'd from those parts.
    let mut head = [0u8; 16];
    let head = postcard::to_slice(&(env.version, env.tick, payload.len()), &mut head)
        .map_err(|_| EncodeError)?;
    let mut tail = [0u8; 8];
    let tail = postcard::to_slice(&env.crc, &mut tail).map_err(|_| EncodeError)?;
    let (first, rest) = out.split_first_mut().ok_or(EncodeError)?;
    *first = 0;
    let n = cobs_encode(&[head, payload, tail], rest).ok_or(EncodeError)?;
    out.get(..1 + n).ok_or(EncodeError)
}

/// COBS of the concatenated `parts` into `out`, with the closing zero; the
/// bytes written, or `None` if they do not fit. The same bytes as postcard's
/// COBS flavor (the `cobs` crate's rule: a block closes at a zero or after
/// 254 non-zero bytes). Never panics.
pub fn cobs_encode(parts: &[&[u8]], out: &mut [u8]) -> Option<usize> {
    // `code_at`: where the open block's code goes; `code`: 1 + its bytes.
    let (mut code_at, mut code, mut n) = (0usize, 1u8, 1usize);
    *out.get_mut(0)? = 0;
    for &b in parts.iter().flat_map(|p| p.iter()) {
        if b != 0 {
            *out.get_mut(n)? = b;
            n += 1;
            code += 1;
        }
        if b == 0 || code == 0xFF {
            *out.get_mut(code_at)? = code;
            code_at = n;
            *out.get_mut(n)? = 0;
            n += 1;
            code = 1;
        }
    }
    *out.get_mut(code_at)? = code;
    *out.get_mut(n)? = 0;
    Some(n + 1)
}

/// Undo [`cobs_encode`] in place, up to the first zero (or the end): the
/// decoded length, or `None` for an empty or invalid frame. The `cobs`
/// crate's `decode_in_place` rule (postcard's `from_bytes_cobs`), so the same
/// frames are refused. Never panics.
pub fn cobs_decode_in_place(buf: &mut [u8]) -> Option<usize> {
    if buf.is_empty() {
        return None;
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    let (mut src, mut dst) = (0usize, 0usize);
    while src < end {
        let code = usize::from(*buf.get(src)?);
        if src + code > end && code != 1 {
            return None;
        }
        src += 1;
        for _ in 1..code {
            *buf.get_mut(dst)? = *buf.get(src)?;
            src += 1;
            dst += 1;
        }
        if code != 0xFF && src < end {
            *buf.get_mut(dst)? = 0;
            dst += 1;
        }
    }
    Some(dst)
}

// ---- receive ----

/// A frame whose envelope decoded with the right version and CRC.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Frame<'a> {
    /// The envelope's tick.
    pub tick: u32,
    /// postcard bytes of the message (borrowed from the reader's buffer).
    pub payload: &'a [u8],
}

/// What one closed frame turned out to be.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Event<'a> {
    /// Envelope valid.
    Frame(Frame<'a>),
    /// Dropped, with why.
    Rejected(Reject),
}

/// Receive side: COBS accumulation (`N` bytes, as postcard's
/// `CobsAccumulator<N>`), envelope decode, version and CRC check, and the
/// envelope filling its frame exactly (else [`Reject::Malformed`]). `N` must
/// hold the longest frame of the direction read ([`HOST_FRAME_MAX`] or
/// [`FW_FRAME_MAX`]).
pub struct FrameReader<const N: usize> {
    /// The frame so far (COBS bytes).
    buf: [u8; N],
    /// Bytes of `buf` in use.
    len: usize,
    /// Bytes of the current frame were consumed (so a zero closes a frame).
    in_frame: bool,
    /// Inside an oversized frame: drop bytes up to its closing zero.
    discarding: bool,
    dir: Dir,
}

impl<const N: usize> FrameReader<N> {
    /// A reader of frames travelling `dir`.
    pub const fn new(dir: Dir) -> Self {
        FrameReader {
            buf: [0; N],
            len: 0,
            in_frame: false,
            discarding: false,
            dir,
        }
    }

    /// Consume bytes from `input` up to the end of the next frame (or all of
    /// it). Returns the frame's event, if one closed, and the unconsumed rest.
    /// Call again with the rest until it is empty. Never panics.
    pub fn next<'s, 'i>(&'s mut self, input: &'i [u8]) -> (Option<Event<'s>>, &'i [u8]) {
        if input.is_empty() {
            return (None, input);
        }
        let zero = input.iter().position(|&b| b == 0);
        if self.discarding {
            return match zero {
                None => (None, &[]),
                Some(n) => {
                    self.discarding = false;
                    self.in_frame = false;
                    let rest = input.get(n + 1..).unwrap_or(&[]);
                    (Some(Event::Rejected(Reject::Oversize)), rest)
                }
            };
        }
        if !self.in_frame && zero == Some(0) {
            // An empty frame: a delimiter, nothing to report.
            return (None, input.get(1..).unwrap_or(&[]));
        }
        let dir = self.dir;
        let Some(n) = zero else {
            // The frame goes on past this input: keep it, or, too long, drop
            // it up to its zero.
            let start = self.len;
            match self.buf.get_mut(start..start + input.len()) {
                Some(dst) => {
                    dst.iter_mut().zip(input).for_each(|(d, &b)| *d = b);
                    self.len = start + input.len();
                    self.in_frame = true;
                }
                None => {
                    self.len = 0;
                    self.in_frame = false;
                    self.discarding = true;
                }
            }
            return (None, &[]);
        };
        // The frame ends at `n` (its zero included in `take`).
        let (take, rest) = (
            input.get(..=n).unwrap_or(input),
            input.get(n + 1..).unwrap_or(&[]),
        );
        let start = core::mem::replace(&mut self.len, 0);
        self.in_frame = false;
        let Some(frame) = self.buf.get_mut(..start + take.len()) else {
            // The whole frame, zero included, was too long; it is over.
            return (Some(Event::Rejected(Reject::Oversize)), rest);
        };
        let new = frame.get_mut(start..).unwrap_or_default();
        new.iter_mut().zip(take).for_each(|(d, &b)| *d = b);
        let Some(len) = cobs_decode_in_place(frame) else {
            return (Some(Event::Rejected(Reject::Decode)), rest);
        };
        let frame: &'s [u8] = frame;
        let Some(Ok((data, after))) = frame
            .get(..len)
            .map(postcard::take_from_bytes::<Envelope<'s>>)
        else {
            return (Some(Event::Rejected(Reject::Decode)), rest);
        };
        let ev = if data.version != LINK_VERSION {
            Event::Rejected(Reject::Version {
                found: data.version,
            })
        } else if frame_crc(dir, data.version, data.tick, data.payload) != data.crc {
            Event::Rejected(Reject::Crc)
        } else if !after.is_empty() {
            // The envelope must fill its frame: bytes after it (a second
            // envelope, a splice) are not part of any checked message, so
            // the frame is dropped and counted, never half-answered.
            Event::Rejected(Reject::Malformed)
        } else {
            Event::Frame(Frame {
                tick: data.tick,
                payload: data.payload,
            })
        };
        (Some(ev), rest)
    }
}

/// Decode a host message from a valid frame's payload: the whole payload must
/// be one message, and an observation's image exactly [`IMAGE_BYTES`].
pub fn decode_host(payload: &[u8]) -> Result<HostMsg<'_>, Reject> {
    let (msg, rest) =
        postcard::take_from_bytes::<HostMsg<'_>>(payload).map_err(|_| Reject::Malformed)?;
    if !rest.is_empty() {
        return Err(Reject::Malformed);
    }
    if let HostMsg::Observation { image, .. } = msg {
        if image.len() != IMAGE_BYTES {
            return Err(Reject::Malformed);
        }
    }
    Ok(msg)
}

/// Decode a firmware message from a valid frame's payload.
pub fn decode_fw(payload: &[u8]) -> Result<FwMsg, Reject> {
    let (msg, rest) = postcard::take_from_bytes::<FwMsg>(payload).map_err(|_| Reject::Malformed)?;
    if !rest.is_empty() {
        return Err(Reject::Malformed);
    }
    Ok(msg)
}

/// `s` cut to at most `N` bytes at a character boundary (for reasons).
pub fn truncated<const N: usize>(s: &str) -> heapless::String<N> {
    let mut end = s.len().min(N);
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    let mut out = heapless::String::new();
    // Cannot fail: `end <= N`.
    let _ = out.push_str(&s[..end]);
    out
}

/// A `core::fmt::Write` into a fixed buffer that keeps what fits and drops the
/// rest, so a long `Display` never fails (for boot reasons).
pub struct Truncating<const N: usize>(pub heapless::String<N>);

impl<const N: usize> fmt::Write for Truncating<N> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let mut end = s.len().min(N - self.0.len());
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        // Cannot fail: `end` bytes fit.
        let _ = self.0.push_str(&s[..end]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type HostReader = FrameReader<HOST_FRAME_MAX>;

    fn obs_frame(tick: u32, fill: u8, out: &mut [u8; HOST_FRAME_MAX]) -> usize {
        let image = [fill; IMAGE_BYTES];
        let msg = HostMsg::Observation {
            image: &image,
            joints: [i32::MIN, i32::MAX, -1, 0, 1, 2, 3, GRIPPER_ONE],
        };
        let mut scratch = [0u8; HOST_PAYLOAD_MAX];
        encode(Dir::HostToFw, tick, &msg, &mut scratch, out)
            .unwrap()
            .len()
    }

    /// Feed `bytes` in chunks of `chunk`; collect (tick, payload length) or rejects.
    fn read_all(
        r: &mut HostReader,
        bytes: &[u8],
        chunk: usize,
    ) -> ([Option<Result<u32, Reject>>; 16], usize) {
        let mut got = [None; 16];
        let mut n = 0;
        for part in bytes.chunks(chunk) {
            let mut rest = part;
            while !rest.is_empty() {
                let (ev, r2) = r.next(rest);
                rest = r2;
                if let Some(ev) = ev {
                    got[n] = Some(match ev {
                        Event::Frame(f) => {
                            assert!(decode_host(f.payload).is_ok());
                            Ok(f.tick)
                        }
                        Event::Rejected(j) => Err(j),
                    });
                    n += 1;
                }
            }
        }
        (got, n)
    }

    #[test]
    fn the_largest_observation_fits_the_compiled_frame_size() {
        let mut out = [0u8; HOST_FRAME_MAX];
        let n = obs_frame(u32::MAX, 0xAB, &mut out);
        assert!(n <= HOST_FRAME_MAX);
        // And an all-zero image (worst COBS case) too.
        let n0 = obs_frame(u32::MAX, 0, &mut out);
        assert!(n0 <= HOST_FRAME_MAX);
    }

    #[test]
    fn the_documented_frame_sizes_hold() {
        // ARCHITECTURE.md, "Link protocol v1".
        assert_eq!(HOST_FRAME_MAX, 12_398);
        assert_eq!(FW_FRAME_MAX, 533);
    }

    #[test]
    fn frames_round_trip_whatever_the_chunking() {
        let mut a = [0u8; HOST_FRAME_MAX];
        let mut b = [0u8; HOST_FRAME_MAX];
        let na = obs_frame(7, 1, &mut a);
        let nb = obs_frame(8, 0, &mut b);
        let mut stream = [0u8; 2 * HOST_FRAME_MAX];
        stream[..na].copy_from_slice(&a[..na]);
        stream[na..na + nb].copy_from_slice(&b[..nb]);
        for chunk in [1, 3, 64, 4096, 2 * HOST_FRAME_MAX] {
            let mut r = HostReader::new(Dir::HostToFw);
            let (got, n) = read_all(&mut r, &stream[..na + nb], chunk);
            assert_eq!(n, 2, "chunk {chunk}");
            assert_eq!(got[0], Some(Ok(7)));
            assert_eq!(got[1], Some(Ok(8)));
        }
    }

    #[test]
    fn a_flipped_bit_anywhere_in_a_frame_is_never_accepted() {
        // A small frame so every bit can be tried.
        let mut scratch = [0u8; 64];
        let mut out = [0u8; 128];
        let f = encode(Dir::HostToFw, 42, &HostMsg::Reset, &mut scratch, &mut out)
            .unwrap()
            .to_vec_free();
        for byte in 0..f.len {
            for bit in 0..8 {
                let mut bad = f;
                bad.buf[byte] ^= 1 << bit;
                let mut r = HostReader::new(Dir::HostToFw);
                let (got, n) = read_all(&mut r, &bad.buf[..bad.len], 1000);
                // Flushing zero: a frame still open at the end is closed.
                let mut r2 = r;
                let (tail, m) = read_all(&mut r2, &[0], 1);
                let all = got.iter().take(n).chain(tail.iter().take(m));
                for g in all {
                    // Even a flip of the closing delimiter (0x00 → 0x01, a
                    // COBS code adding one zero after the intact envelope)
                    // is refused: the envelope must fill its frame.
                    assert!(
                        !matches!(g, Some(Ok(_))),
                        "flip {byte}.{bit} was accepted: {g:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_frame_sent_the_wrong_way_fails_its_crc() {
        let mut scratch = [0u8; 64];
        let mut out = [0u8; 128];
        let f = encode(Dir::FwToHost, 1, &HostMsg::Hello, &mut scratch, &mut out).unwrap();
        let mut r = HostReader::new(Dir::HostToFw);
        let (got, n) = read_all(&mut r, f, 1000);
        assert_eq!(n, 1);
        assert_eq!(got[0], Some(Err(Reject::Crc)));
    }

    /// Payloads across the 254-byte COBS block boundary, with and without
    /// zeros: `encode` gives postcard's `to_slice_cobs` bytes, and the reader
    /// reads postcard's frames and refuses what `from_bytes_cobs` refuses.
    #[test]
    fn cobs_is_postcards_cobs_byte_for_byte() {
        let lens = [
            0usize, 1, 2, 200, 240, 244, 245, 246, 247, 248, 253, 254, 255, 256, 500, 508, 509,
            4000,
        ];
        for len in lens {
            for zeros in [0usize, 1, 7, 300] {
                let payload: std::vec::Vec<u8> = (0..len)
                    .map(|i| {
                        if zeros > 0 && i % zeros == 0 {
                            0
                        } else {
                            (i % 251 + 1) as u8
                        }
                    })
                    .collect();
                let env = Envelope {
                    version: LINK_VERSION,
                    tick: 77_000 + len as u32,
                    payload: &payload,
                    crc: frame_crc(Dir::FwToHost, LINK_VERSION, 77_000 + len as u32, &payload),
                };
                let mut want = std::vec![0u8; 8000];
                let k = postcard::to_slice_cobs(&env, &mut want[1..]).unwrap().len();
                let want = &want[..1 + k];
                // `encode` of a message whose postcard is `payload`: the raw bytes.
                struct Raw<'a>(&'a [u8]);
                impl Serialize for Raw<'_> {
                    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                        use serde::ser::SerializeTuple;
                        let mut t = s.serialize_tuple(self.0.len())?;
                        for b in self.0 {
                            t.serialize_element(b)?;
                        }
                        t.end()
                    }
                }
                let (mut scratch, mut out) = (std::vec![0u8; 8000], std::vec![0u8; 8000]);
                let got = encode(
                    Dir::FwToHost,
                    env.tick,
                    &Raw(&payload),
                    &mut scratch,
                    &mut out,
                )
                .unwrap();
                assert_eq!(got, want, "len {len} zeros every {zeros}");
                let mut r = FrameReader::<8000>::new(Dir::FwToHost);
                let (ev, rest) = r.next(&want[1..]);
                assert!(rest.is_empty());
                assert_eq!(
                    ev,
                    Some(Event::Frame(Frame {
                        tick: env.tick,
                        payload: &payload
                    }))
                );
                // Damaged COBS: the same verdict as postcard's decoder.
                for at in [1, 2, k / 2, k.saturating_sub(2)] {
                    let mut bad = want[1..].to_vec();
                    if at + 1 >= bad.len() {
                        continue;
                    }
                    bad[at] = bad[at].wrapping_add(3).max(1);
                    let mut copy = bad.clone();
                    let theirs = postcard::from_bytes_cobs::<Envelope>(&mut copy)
                        .ok()
                        .map(|e| (e.tick, e.payload.to_vec()));
                    let mut copy = bad.clone();
                    let ours = cobs_decode_in_place(&mut copy)
                        .and_then(|n| postcard::from_bytes::<Envelope>(&copy[..n]).ok())
                        .map(|e| (e.tick, e.payload.to_vec()));
                    assert_eq!(ours, theirs, "len {len} zeros every {zeros} byte {at}");
                }
            }
        }
    }

    #[test]
    fn oversized_frames_and_garbage_are_dropped_and_the_next_frame_reads() {
        let mut r = HostReader::new(Dir::HostToFw);
        // Garbage without a zero longer than the buffer, then a zero.
        let junk = [0x55u8; HOST_FRAME_MAX + 100];
        let mut out = [0u8; HOST_FRAME_MAX];
        let n = obs_frame(3, 9, &mut out);
        for chunk in [7, 5000, 40_000] {
            let mut stream = [0u8; 2 * HOST_FRAME_MAX + 200];
            stream[..junk.len()].copy_from_slice(&junk);
            stream[junk.len()..junk.len() + n].copy_from_slice(&out[..n]);
            let (got, k) = read_all(&mut r, &stream[..junk.len() + n], chunk);
            assert_eq!(k, 2, "chunk {chunk}");
            assert_eq!(got[0], Some(Err(Reject::Oversize)));
            assert_eq!(got[1], Some(Ok(3)));
        }
        // Short garbage ended by the frame's leading zero: one decode error.
        let mut stream = [0u8; HOST_FRAME_MAX + 3];
        stream[..3].copy_from_slice(&[1, 2, 3]);
        stream[3..3 + n].copy_from_slice(&out[..n]);
        let (got, k) = read_all(&mut r, &stream[..3 + n], 100);
        assert_eq!(k, 2);
        assert_eq!(got[0], Some(Err(Reject::Decode)));
        assert_eq!(got[1], Some(Ok(3)));
    }

    #[test]
    fn another_link_version_is_rejected_as_such() {
        let payload = [0u8]; // HostMsg::Hello
        let env = Envelope {
            version: LINK_VERSION + 1,
            tick: 3,
            payload: &payload,
            crc: frame_crc(Dir::HostToFw, LINK_VERSION + 1, 3, &payload),
        };
        let mut out = [0u8; 64];
        out[0] = 0;
        let n = postcard::to_slice_cobs(&env, &mut out[1..]).unwrap().len();
        let mut r = HostReader::new(Dir::HostToFw);
        let (got, k) = read_all(&mut r, &out[..1 + n], 64);
        assert_eq!(k, 1);
        assert_eq!(
            got[0],
            Some(Err(Reject::Version {
                found: LINK_VERSION + 1
            }))
        );
    }

    /// One COBS frame (`0x00 · COBS(bytes) · 0x00`) around arbitrary bytes.
    fn frame_of(bytes: &[u8]) -> std::vec::Vec<u8> {
        let mut out = std::vec![0u8; bytes.len() + bytes.len() / 254 + 3];
        let n = cobs_encode(&[bytes], &mut out[1..]).unwrap();
        out.truncate(1 + n);
        out
    }

    /// postcard bytes of a valid host → firmware envelope around `msg`.
    fn envelope_bytes(tick: u32, msg: &HostMsg<'_>) -> std::vec::Vec<u8> {
        let mut p = [0u8; 64];
        let payload = postcard::to_slice(msg, &mut p).unwrap();
        let env = Envelope {
            version: LINK_VERSION,
            tick,
            payload,
            crc: frame_crc(Dir::HostToFw, LINK_VERSION, tick, payload),
        };
        let mut out = [0u8; 128];
        postcard::to_slice(&env, &mut out).unwrap().to_vec()
    }

    #[test]
    fn bytes_after_a_valid_envelope_in_its_frame_make_it_malformed() {
        let env = envelope_bytes(9, &HostMsg::Hello);
        // Negative twin: the envelope alone is a valid frame.
        let mut r = HostReader::new(Dir::HostToFw);
        let (got, n) = read_all(&mut r, &frame_of(&env), 1000);
        assert_eq!((n, got[0]), (1, Some(Ok(9))));
        for tail in [
            &[0x01u8][..],
            &[0xAA, 0xBB, 0xCC],
            &[0x00],
            &[0x00, 0x00, 0x00],
        ] {
            let mut bytes = env.clone();
            bytes.extend_from_slice(tail);
            let mut r = HostReader::new(Dir::HostToFw);
            let (got, n) = read_all(&mut r, &frame_of(&bytes), 1000);
            assert_eq!(n, 1, "tail {tail:?}: one frame, one event");
            assert_eq!(got[0], Some(Err(Reject::Malformed)), "tail {tail:?}");
        }
    }

    #[test]
    fn two_envelopes_in_one_frame_are_one_malformed_frame() {
        let (a, b) = (
            envelope_bytes(1, &HostMsg::Hello),
            envelope_bytes(2, &HostMsg::Reset),
        );
        let mut both = a.clone();
        both.extend_from_slice(&b);
        for chunk in [1, 5, 1000] {
            let mut r = HostReader::new(Dir::HostToFw);
            let (got, n) = read_all(&mut r, &frame_of(&both), chunk);
            assert_eq!(n, 1, "chunk {chunk}");
            assert_eq!(got[0], Some(Err(Reject::Malformed)), "chunk {chunk}");
        }
        // Negative twin: the same two envelopes in two frames are two frames.
        let mut stream = frame_of(&a);
        stream.extend_from_slice(&frame_of(&b));
        let mut r = HostReader::new(Dir::HostToFw);
        let (got, n) = read_all(&mut r, &stream, 1000);
        assert_eq!(n, 2);
        assert_eq!((got[0], got[1]), (Some(Ok(1)), Some(Ok(2))));
    }

    #[test]
    fn trailing_bytes_or_a_short_image_are_malformed() {
        let image = [0u8; 10];
        let msg = HostMsg::Observation {
            image: &image,
            joints: [0; JOINTS],
        };
        let mut buf = [0u8; 100];
        let p = postcard::to_slice(&msg, &mut buf).unwrap();
        assert_eq!(decode_host(p), Err(Reject::Malformed));
        let mut buf = [0u8; 8];
        let p = postcard::to_slice(&HostMsg::Hello, &mut buf[..]).unwrap();
        let n = p.len();
        buf[n] = 0x01;
        assert_eq!(decode_host(&buf[..n + 1]), Err(Reject::Malformed));
    }

    #[test]
    fn the_largest_firmware_messages_fit_their_payload_bound() {
        let f = u32::MAX;
        let faults = Faults {
            accepted: f,
            crc: f,
            decode: f,
            oversize: f,
            version: f,
            malformed: f,
            duplicate: f,
            stale: f,
            polls: f,
            watchdog_trips: f,
            clamped: f,
            saturated: f,
        };
        let cmd = Command {
            tick: u32::MAX,
            joint_targets: [i32::MIN; ARM_JOINTS],
            gripper_closed: true,
            td_points: [(i16::MIN, i16::MIN); MAX_TD],
            n_td: u8::MAX,
            bu_points: [(i16::MIN, i16::MIN); MAX_BU],
            n_bu: u8::MAX,
            status: Status::all(),
            faults,
            saturations: u32::MAX,
            tick_cost: u64::MAX,
        };
        let mut reason = heapless::String::<REASON_LEN>::new();
        while reason.push('\u{7ff}').is_ok() {}
        let hello_safe = HelloReport {
            link_version: u16::MAX,
            boot: BootStatus::Safe { reason },
            faults,
        };
        let hello_ready = HelloReport {
            link_version: u16::MAX,
            boot: BootStatus::Ready {
                blob_len: u32::MAX,
                blob_crc: u32::MAX,
                tensors: u16::MAX,
                config: ConfigSummary {
                    variant: u8::MAX,
                    dims: [u16::MAX; N_DIMS],
                },
            },
            faults,
        };
        let mut scratch = [0u8; FW_PAYLOAD_MAX];
        let mut out = [0u8; FW_FRAME_MAX];
        for m in [
            FwMsg::Command(cmd),
            FwMsg::HelloReport(hello_safe),
            FwMsg::HelloReport(hello_ready),
        ] {
            let frame = encode(Dir::FwToHost, u32::MAX, &m, &mut scratch, &mut out).unwrap();
            let mut r = FrameReader::<FW_FRAME_MAX>::new(Dir::FwToHost);
            let (ev, _) = r.next(frame);
            let (ev, _) = match ev {
                None => r.next(&frame[1..]),
                some => (some, &[][..]),
            };
            match ev {
                Some(Event::Frame(f)) => assert_eq!(decode_fw(f.payload).unwrap(), m),
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn a_long_reason_is_cut_at_a_character_boundary() {
        use core::fmt::Write;
        let mut w = Truncating::<5>(heapless::String::new());
        let e = 'é';
        write!(w, "ab{e}cdé").unwrap();
        assert_eq!(w.0.as_str(), "abéc");
    }

    /// A copyable fixed buffer, so tests can flip bits in copies.
    #[derive(Clone, Copy)]
    struct Buf {
        buf: [u8; 128],
        len: usize,
    }

    trait ToBuf {
        fn to_vec_free(&self) -> Buf;
    }

    impl ToBuf for [u8] {
        fn to_vec_free(&self) -> Buf {
            let mut b = Buf {
                buf: [0; 128],
                len: self.len(),
            };
            b.buf[..self.len()].copy_from_slice(self);
            b
        }
    }
}
