//! The whole-model fixed-point step: one control tick of A³RNN over a parsed
//! [`Blob`](crate::blob::Blob), integers only.
//!
//! Shape (TFLM's Prepare/Eval, tract's plan/state): [`Plan::new`] resolves
//! every weight slice, per-row multiplier and activation quantization from the
//! blob and runs every kernel's shape check once, at boot; [`step`] then
//! cannot fail, allocates nothing and does no floating-point arithmetic. The
//! caller owns all memory: the immutable [`Plan`] (borrows flash), the
//! recurrent [`State`] (plain data, reset = `Default`), and the one activation
//! arena [`Scratch`] ([`SCRATCH_BYTES`], sized from [`crate::config::cap`]).
//!
//! Files, one per part of the model (model.md's names): `plan` (boot-time
//! resolution and checks), `cnn` (trunk and heads), `attend` (BU spatial
//! softmax and pooling, TD attention), `fusion` (Transformer encoder-decoder,
//! variant (4)'s MLP), `hlstm` (the four cells and the joint head).
//!
//! # Where each requantization lives (the quantizer's contract)
//! `s_X` is the real scale of activation point `X` (`blob::Act`), `s_w[r]` a
//! weight row's scale. Per-row multipliers are the `ChannelMult`/`ChannelShift`
//! tensors of the weight parameter; single multipliers are the `requant`
//! field of an activation entry (`act(X).requant`) or of a tensor entry.
//!
//! | step | int type in → out | requantization |
//! |---|---|---|
//! | image | u8 → i8, `q = v − 128` | `Image`: scale 1/255, zp −128 (exact) |
//! | trunk1, trunk2, TD head | conv i8 → i8, LeakyReLU | rows of `*W`: `s_in·s_w[r]/s_out` |
//! | BU head | conv i8 → i16 (the BU logits: blob v3) | rows of `BuHeadW` |
//! | BU maps | spatial softmax → Q15 | `act(BuMap)`: `spatial_requant_i16(s_BuFeat, τ_BU)` |
//! | BU pseudo-queries | pool → i16 | `act(BuQueries)`: `bu_pool_requant(s_TdFeat, s_BuQueries)` |
//! | query MLP | i16 (h_shared, Q15) → i16 → i16 | rows of `QueryW1` (LeakyReLU on the accumulator), `QueryW2` |
//! | token + slot embedding | i16 | `act(EncIn)`/`act(DecIn)`: `s_queries/s_in`; the embedding is stored at `s_in` |
//! | LayerNorm | i16 → i16 | gain tensor's `requant`: `s_γ·2^−12/s_out`; ε folded to 0 (see `fusion.rs`) |
//! | Q,K,V | i16 → i16 | rows of `*InW` (cross-attention: Q rows from the decoder tokens, K/V rows from the encoder output) |
//! | attention | i16 → i16 | `act(*Probs)`: score exponent requant; `act(*Ctx)`: value requant ([`MhaParams::requants`](crate::kernels::mha_s16::MhaParams::requants)) |
//! | out proj / FFN2 + residual | i16 → i16 | rows of `*OutW`/`*FfnW2`: `s_in·s_w[r]/s_res`; residual: `act(*Res*)`: `s_prev/s_res` |
//! | variant (4) MLP | i16 → i16 → i16 | `FuseMlpW1` tensor `requant`: `s_BuQueries/s_TdQueries` (q_BU joins q_TD's scale); rows of `FuseMlpW1` (LeakyReLU), `FuseMlpW2` |
//! | TD attention | i16·i8 → Q15 maps, points | `act(TdMap)`: `td_requant(s_qA, s_TdFeat, D, τ_TD)` (the learned or the epoch's τ folded in) |
//! | LSTM cells | i16 | rows of `*Wih`: `s_x·s_w[r]·2^12`, of `*Whh`: `2^−15·s_w[r]·2^12`; `act(*Cell)`: `requant = 2^−k` exactly (mult 2^30, shift 1 − k) gives the cell format Qk |
//! | joint head | i16 (h_J, Q15) → i16 | rows of `HeadJW`: `2^−15·s_w[r]/s_PredJoints`; `act(PredJoints)`: `s_PredJoints·2^14` (the blind-tick feedback into Q14) |
//! | joint I/O | raw ↔ Q14 / PredJoints | the blob's joint I/O table ([`crate::blob::JointIo`]) |
//!
//! LSTM inputs: LSTM_TD and LSTM_BU take `points ⊕ h_shared`, all Q15
//! (`s_x = 2^−15`); LSTM_J takes `joints ⊕ h_shared` in Q14 (`s_x = 2^−14`:
//! normalised joints at a held-out place may leave `[0, 1]`); the shared cell
//! takes `h_TD ⊕ h_BU ⊕ h_J` in Q15. The prediction heads of the next TD and
//! BU points are training-only outputs and are not run.
//!
//! # Saturation
//! Residual adds, embedding adds, the joint normalisation and the command's
//! de-normalisation saturate rather than wrap, and every saturation is
//! counted in [`Command::saturations`]; the kernels saturate at their outputs
//! as their docs state.

mod attend;
mod cnn;
mod fusion;
mod hlstm;
mod plan;

pub use plan::{Plan, PlanError};

use crate::blob::Act;
use crate::config::cap;
use crate::kernels::spatial_softmax_s16::PointQ15;
use crate::kernels::ShapeError;

/// Bytes of one camera frame at the compiled capacity (64×64 RGB).
pub const FRAME_BYTES: usize = cap::IMG * cap::IMG * cap::IMG_C;
/// Positions of the feature map at the compiled capacity.
const HW: usize = cap::FEAT * cap::FEAT;
/// BU head output channels computed per pass (the BU maps are made group by
/// group, so the whole `f_BU` never needs to be in RAM).
pub const BU_GROUP: usize = 4;

/// The first `n` elements of `s`. [`Plan::new`] checked every length the
/// step asks for, so this is `&s[..n]`; written with `get` so the step has no
/// panic path (`scripts/check-panic-paths.py`): a length it never sees reads
/// as empty.
#[inline(always)]
pub(crate) fn front<T>(s: &[T], n: usize) -> &[T] {
    s.get(..n).unwrap_or(&[])
}

/// [`front`] for a mutable slice.
#[inline(always)]
pub(crate) fn front_mut<T>(s: &mut [T], n: usize) -> &mut [T] {
    s.get_mut(..n).unwrap_or_default()
}

/// Elements `start .. start + n` of `s` (as [`front`]: `&s[start..][..n]`).
#[inline(always)]
pub(crate) fn part<T>(s: &[T], start: usize, n: usize) -> &[T] {
    s.get(start..).map_or(&[], |r| front(r, n))
}

/// [`part`] for a mutable slice.
#[inline(always)]
pub(crate) fn part_mut<T>(s: &mut [T], start: usize, n: usize) -> &mut [T] {
    match s.get_mut(start..) {
        Some(r) => front_mut(r, n),
        None => Default::default(),
    }
}

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}
/// Token arena (bytes): the fusion's buffers (see `fusion`).
const TOKENS_BYTES: usize = 2 * fusion::TOKENS_LEN;
/// TD attention's buffers (bytes): scores (i32), exps (u32), maps (Q15).
const TD_BYTES: usize = 4 * HW + 4 * HW + 2 * cap::MAX_N_TD * HW;
/// Region A: the int8 image, then trunk 2's output, then tokens + TD attention.
const A_BYTES: usize = max(max(FRAME_BYTES, HW * cap::MAX_CH), TOKENS_BYTES + TD_BYTES);
/// Region B: trunk 1's output, then the TD feature map `f_TD`.
const B_BYTES: usize = HW * cap::MAX_CH;
/// Region G: one group of BU head channels (HWC, int16 logits).
const G_BYTES: usize = 2 * HW * BU_GROUP;
/// Region M: one BU map (Q15), its exps (u32), the BU pseudo-queries (i16).
const M_BYTES: usize = 2 * HW + 4 * HW + 2 * cap::MAX_N_BU * cap::MAX_D;

/// The one activation arena of [`step`], owned by the caller (the firmware
/// puts it in a static). Regions are reused across the tick in the order the
/// module docs give, so the peak is the sum of four regions, not of every
/// activation. Words of 8 bytes keep every typed view aligned.
#[derive(Clone)]
pub struct Scratch {
    a: [u64; A_BYTES / 8],
    b: [u64; B_BYTES / 8],
    g: [u64; G_BYTES / 8],
    m: [u64; M_BYTES / 8],
}

impl Default for Scratch {
    fn default() -> Self {
        Scratch {
            a: [0; A_BYTES / 8],
            b: [0; B_BYTES / 8],
            g: [0; G_BYTES / 8],
            m: [0; M_BYTES / 8],
        }
    }
}

impl core::fmt::Debug for Scratch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "Scratch({SCRATCH_BYTES} bytes)")
    }
}

/// Bytes of [`Scratch`].
pub const SCRATCH_BYTES: usize = core::mem::size_of::<Scratch>();
/// Bytes of [`State`].
pub const STATE_BYTES: usize = core::mem::size_of::<State>();

/// One LSTM cell's state: hidden `h` (Q15) and cell `c` (`q/2^k`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellState {
    /// Hidden state, Q15.
    pub h: [i16; cap::MAX_HIDDEN],
    /// Cell state in the blob's cell format.
    pub c: [i16; cap::MAX_HIDDEN],
}

impl Default for CellState {
    fn default() -> Self {
        CellState {
            h: [0; cap::MAX_HIDDEN],
            c: [0; cap::MAX_HIDDEN],
        }
    }
}

/// The recurrent state carried between ticks: plain data; an episode starts
/// from `State::default()`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct State {
    /// LSTM_TD.
    pub td: CellState,
    /// LSTM_BU (unused by A²RNN).
    pub bu: CellState,
    /// LSTM_J.
    pub joint: CellState,
    /// The shared cell.
    pub shared: CellState,
    /// Ticks stepped since the episode began.
    pub tick: u32,
    /// The last joint prediction (the `PredJoints` integers), fed back to
    /// LSTM_J during the blind ticks.
    pub fed_back: [i16; cap::JOINTS],
    /// The episode's first frame, shown again during the blind ticks when the
    /// blob's recipe holds frames.
    pub held_frame: [u8; FRAME_BYTES],
}

impl Default for State {
    fn default() -> Self {
        State {
            td: CellState::default(),
            bu: CellState::default(),
            joint: CellState::default(),
            shared: CellState::default(),
            tick: 0,
            fed_back: [0; cap::JOINTS],
            held_frame: [0; FRAME_BYTES],
        }
    }
}

/// One tick's input: the camera frame and the joint state in raw integer
/// units ([`crate::units`]: 7 arm joints in µrad, the gripper value in Q15).
#[derive(Clone, Copy, Debug)]
pub struct Observation<'a> {
    /// `img × img × 3` RGB bytes, row 0 = top (the blob's `img`).
    pub image: &'a [u8],
    /// Raw joint state.
    pub joints: [i32; cap::JOINTS],
}

/// Status bits of a [`Command`].
pub mod status {
    /// The observation's image did not have the plan's length: the model was
    /// not run and the command holds the observed joints.
    pub const BAD_IMAGE: u16 = 1 << 0;
    /// Some value saturated this tick ([`super::Command::saturations`] > 0).
    pub const SATURATED: u16 = 1 << 1;
    /// This tick fed the model its own previous joint prediction (blind tick).
    pub const BLIND: u16 = 1 << 2;
    /// A kernel refused its arguments ([`crate::kernels::ShapeError`]) and
    /// wrote nothing: the command holds the observed joints. `Plan::new` ran
    /// every kernel's shape check at boot, so this never happens with a
    /// plan; it is reported rather than run on a part of a buffer. The state
    /// may be part-updated: reset it (the firmware's hold does).
    pub const REFUSED: u16 = 1 << 3;
}

/// What a tick counts as it runs: values that saturated, and kernel calls
/// that refused their arguments (none, after `Plan::new`).
#[derive(Debug, Default)]
pub(crate) struct Tally {
    /// Saturated values.
    pub sat: u32,
    /// Kernel calls that returned a [`ShapeError`] (and wrote nothing).
    pub refused: u32,
}

impl Tally {
    /// A kernel call's value, counting a refusal (whose value is the default).
    #[inline(always)]
    pub(crate) fn ran<T: Default>(&mut self, r: Result<T, ShapeError>) -> T {
        match r {
            Ok(v) => v,
            Err(_) => {
                self.refused += 1;
                T::default()
            }
        }
    }
}

/// One tick's output, integers only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Command {
    /// Predicted next joint state in raw units: 7 arm targets (µrad) and the
    /// predicted gripper value (Q15); the gripper rule ([`crate::gripper`])
    /// turns the latter into open/close.
    pub joints: [i32; cap::JOINTS],
    /// TD attention points of this tick, Q15 `[0,1]` (first `n_td` valid).
    pub td_points: [PointQ15; cap::MAX_N_TD],
    /// BU attention points of this tick (first `n_bu` valid).
    pub bu_points: [PointQ15; cap::MAX_N_BU],
    /// Valid TD points.
    pub n_td: u8,
    /// Valid BU points (0 for A²RNN).
    pub n_bu: u8,
    /// [`status`] bits.
    pub status: u16,
    /// Values that saturated this tick (see the module docs).
    pub saturations: u32,
}

impl Command {
    fn hold(joints: [i32; cap::JOINTS], status: u16) -> Command {
        Command {
            joints,
            td_points: [PointQ15::default(); cap::MAX_N_TD],
            bu_points: [PointQ15::default(); cap::MAX_N_BU],
            n_td: 0,
            n_bu: 0,
            status,
            saturations: 0,
        }
    }
}

/// Which part of an activation a probe call carries: elements of rows/channels
/// `first .. first + count` of `of` (whole tensors: `first = 0, count = of`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Part {
    /// First channel or row.
    pub first: usize,
    /// Channels or rows in this call.
    pub count: usize,
    /// Channels or rows of the whole activation.
    pub of: usize,
}

impl Part {
    const fn whole(n: usize) -> Part {
        Part {
            first: 0,
            count: n,
            of: n,
        }
    }
}

/// The integers of one activation point, in the layout the trainer's f32 step
/// reports the same point in: conv outputs HWC, maps CHW, tokens row-major,
/// points `[x, y]` per point.
#[derive(Clone, Copy, Debug)]
pub enum ActData<'s> {
    /// int8 (affine, the point's zero point). For [`Act::BuFeat`], HWC over
    /// the channels of the [`Part`] only.
    I8(&'s [i8]),
    /// int16 (symmetric; Q15 maps; LSTM cells in their format).
    I16(&'s [i16]),
    /// Q15 points.
    Points(&'s [PointQ15]),
}

/// Observes the activations of a step (the quantizer's fidelity report). The
/// unit type observes nothing and compiles away.
pub trait Probe {
    /// Called once per produced part of `act`.
    fn act(&mut self, act: Act, part: Part, data: ActData<'_>);
}

impl Probe for () {
    #[inline(always)]
    fn act(&mut self, _: Act, _: Part, _: ActData<'_>) {}
}

/// One tick (module docs): a pure function of (plan, state, observation).
/// Never fails, never allocates, never panics; a wrong-sized image returns
/// the observed joints with [`status::BAD_IMAGE`] and leaves the state as it was.
pub fn step(plan: &Plan, state: &mut State, scratch: &mut Scratch, obs: &Observation) -> Command {
    step_probed(plan, state, scratch, obs, &mut ())
}

/// [`step`], handing every activation to `probe`.
pub fn step_probed<P: Probe>(
    plan: &Plan,
    state: &mut State,
    scratch: &mut Scratch,
    obs: &Observation,
    probe: &mut P,
) -> Command {
    // Plan::new checked frame_len ≤ FRAME_BYTES, so `held` is never `None`.
    let held = state.held_frame.get_mut(..plan.frame_len);
    let (Some(held), true) = (held, obs.image.len() == plan.frame_len) else {
        return Command::hold(obs.joints, status::BAD_IMAGE);
    };
    let mut tally = Tally::default();
    let tick = state.tick;
    let blind = tick > 0 && tick < plan.blind_ticks as u32;
    // The episode's first frame is kept for the blind ticks (training held it).
    if plan.blind_frames && tick == 0 {
        held.copy_from_slice(obs.image);
    }
    let image: &[u8] = if plan.blind_frames && tick < plan.blind_ticks as u32 {
        held
    } else {
        obs.image
    };
    let Scratch { a, b, g, m } = scratch;
    let a: &mut [u8] = bytemuck::cast_slice_mut(&mut a[..]);
    let b: &mut [u8] = bytemuck::cast_slice_mut(&mut b[..]);
    let g: &mut [u8] = bytemuck::cast_slice_mut(&mut g[..]);
    let m: &mut [u8] = bytemuck::cast_slice_mut(&mut m[..]);

    // CNN: image → A, trunk1 A → B, trunk2 B → A, TD head A → B.
    cnn::trunk_and_td_head(plan, image, a, b, &mut tally, probe);
    let mut cmd = Command::hold(obs.joints, 0);
    // BU: heads in groups from trunk2 (A) into G, maps in M, pooled with f_TD (B).
    let (bu_tokens, m_rest) = m.split_at_mut(2 * cap::MAX_N_BU * cap::MAX_D);
    let bu_tokens: &mut [i16] = bytemuck::cast_slice_mut(bu_tokens);
    if let Some(bu) = &plan.bu {
        let regions = attend::BuRegions {
            a,
            b,
            g,
            m: m_rest,
            tokens: bu_tokens,
        };
        attend::bu_branch(plan, bu, regions, &mut cmd, &mut tally, probe);
    }
    // A is free from here: tokens, then the TD attention buffers.
    let (tok, td) = a.split_at_mut(TOKENS_BYTES);
    let tok: &mut [i16] = bytemuck::cast_slice_mut(tok);
    let q_a = fusion::queries(plan, &state.shared.h, bu_tokens, tok, &mut tally, probe);
    attend::td_attention(plan, q_a, b, td, &mut cmd, &mut tally, probe);
    let pred =
        hlstm::cells_and_joint_head(plan, state, &cmd, &obs.joints, blind, &mut tally, probe);
    if tally.refused > 0 {
        return Command::hold(obs.joints, status::REFUSED);
    }
    for (d, (o, &q)) in cmd.joints.iter_mut().zip(pred.iter()).enumerate() {
        *o = plan.joint_io[d].denormalize(q);
    }
    state.fed_back = pred;
    state.tick = tick.saturating_add(1);
    let sat = tally.sat;
    cmd.saturations = sat;
    cmd.status =
        if sat > 0 { status::SATURATED } else { 0 } | if blind { status::BLIND } else { 0 };
    cmd
}

#[cfg(test)]
mod tests;
