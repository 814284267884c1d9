//! The model blob, format v3: what the quantizer writes, `a3 flash` puts in
//! flash, and the runtime reads its weights from — in place.
//!
//! The shape follows smoltcp: [`Blob::parse`] is the checked constructor. It
//! validates everything once (magic, version, lengths, CRC, the config against
//! the compiled capacities, every table entry: known ids, dtype, rank, shape
//! against [`Param::shape`], offsets in bounds, aligned, non-overlapping, quant
//! parameters valid, every parameter the variant uses present, padding zero,
//! the joint I/O table agreeing with the bounds) and returns a
//! [`Blob`] view whose accessors need no further checks and never copy data.
//! [`write_into`] is the matching `emit`: it lays a [`BlobRepr`] out into a
//! caller-provided buffer, so the host writer and the tests build blobs with
//! the same layout code (no `alloc` needed).
//!
//! The exact byte layout is in [`layout`] and in `ARCHITECTURE.md`.
//!
//! # Alignment
//! Tensor data start at multiples of [`layout::ALIGN`] (16) *from the blob
//! start*, and [`Blob::parse`] **refuses** a buffer whose first byte is not
//! 16-byte aligned ([`BlobError::MisalignedBuffer`]) rather than copying:
//! flash images are aligned, and host code copies files into an aligned
//! buffer first. That is what lets `i16`/`i32` tensors be cast in place with
//! `bytemuck`.
//!
//! # Trailing bytes
//! A buffer longer than the header's `total_len` is accepted and the tail
//! ignored: a flash partition is usually larger than the blob in it.
//! [`Blob::as_bytes`] is exactly the blob.
//!
//! # Tensor identity
//! A tensor is a ([`Param`], [`Kind`]) pair: `Values` is the parameter itself
//! (int8/int16 weights, int32 biases — the quantizer's choice, recorded as
//! [`DType`]), and `ChannelMult`/`ChannelShift` carry an optional per-output-
//! channel requantization of that parameter (always both or neither). Each
//! entry also carries per-tensor [`Quant`] parameters. Activation points
//! ([`Act`]) have only quantization parameters, in a second table.
//!
//! # Joint I/O
//! The header carries, per joint dimension, the integer maps between raw
//! joint units ([`crate::units`]) and the model's Q14 normalised joints
//! ([`JointIo`], [`Blob::joint_io`]), so the step converts readings and
//! predictions without floats. The float [`JointBounds`] stay for reports
//! and the f32 reference.

/// The training-recipe options that change the control path, stored so the
/// step runs the checkpoint exactly as `a3 eval` runs it (header field
/// `blind_ticks` and flag [`layout::FLAG_HOLD_FIRST_FRAME`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Recipe {
    /// Episode ticks `1..blind_ticks` feed LSTM_J the model's own previous
    /// joint prediction instead of the measured joints (0 = off).
    pub blind_ticks: u16,
    /// During the blind ticks, show the episode's first frame again.
    pub blind_frames: bool,
}

#[cfg(target_endian = "big")]
compile_error!(
    "the model blob format is little-endian and read in place; big-endian targets are not supported"
);

mod act;
mod error;
mod joint_io;
pub mod layout;
mod view;
mod write;

pub use act::{Act, N_ACTS};
pub use error::{BlobError, F32Text};
pub use joint_io::{JointIo, JointIoSide};
pub use write::{encoded_len, write_into, ActRepr, BlobRepr, TensorRepr, WriteError};

use crate::config::{cap, ConfigError, JointBounds, ModelConfig, Variant};
use crate::fixed::Requant;
use crate::params::{Param, Shape, MAX_RANK};
use crate::units::joint_to_raw_int;
use core::fmt;
use layout::{entry as ent, hdr};

/// Number of control-path parameters.
pub const N_PARAMS: usize = Param::ALL.len();

/// The CRC of the blob: CRC-32/IEEE (ISO-HDLC, as zlib and PNG).
pub const CRC: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC);

/// What a tensor-table entry holds about its parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[repr(u8)]
pub enum Kind {
    /// The parameter's own values; shape = [`Param::shape`]; i8, i16 or i32.
    Values = 0,
    /// Per-output-channel requantization multipliers, i32 `[dims[0]]`.
    ChannelMult = 1,
    /// Per-output-channel requantization shifts, i8 `[dims[0]]`.
    ChannelShift = 2,
}

/// Number of [`Kind`]s.
pub const N_KINDS: usize = 3;

impl Kind {
    /// All kinds, in code order.
    pub const ALL: [Kind; N_KINDS] = [Kind::Values, Kind::ChannelMult, Kind::ChannelShift];

    /// Decode the blob byte.
    pub fn from_u8(b: u8) -> Option<Kind> {
        Kind::ALL.get(b as usize).copied()
    }

    /// A short name for messages and `a3 inspect`.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Values => "values",
            Kind::ChannelMult => "channel_mult",
            Kind::ChannelShift => "channel_shift",
        }
    }

    /// The shape a `(param, self)` tensor must have under `cfg`.
    pub fn expected_shape(self, param: Param, cfg: &ModelConfig) -> Shape {
        let s = param.shape(cfg);
        match self {
            Kind::Values => s,
            Kind::ChannelMult | Kind::ChannelShift => Shape::of(&[s.dims[0] as usize]),
        }
    }

    /// The dtypes a tensor of this kind may be stored in.
    pub fn allows(self, d: DType) -> bool {
        match self {
            Kind::Values => true,
            Kind::ChannelMult => d == DType::I32,
            Kind::ChannelShift => d == DType::I8,
        }
    }
}

/// Element type of a stored tensor or of an activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum DType {
    /// Signed 8-bit.
    I8 = 1,
    /// Signed 16-bit.
    I16 = 2,
    /// Signed 32-bit.
    I32 = 3,
}

impl DType {
    /// Decode the blob byte (0 is never a dtype, so zeroed bytes are refused).
    pub fn from_u8(b: u8) -> Option<DType> {
        Some(match b {
            1 => DType::I8,
            2 => DType::I16,
            3 => DType::I32,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            DType::I8 => 1,
            DType::I16 => 2,
            DType::I32 => 4,
        }
    }

    /// The value range a zero point of this dtype must lie in.
    pub fn range(self) -> (i32, i32) {
        match self {
            DType::I8 => (i8::MIN as i32, i8::MAX as i32),
            DType::I16 => (i16::MIN as i32, i16::MAX as i32),
            DType::I32 => (i32::MIN, i32::MAX),
        }
    }

    /// Lower-case name (`i8`, `i16`, `i32`).
    pub fn name(self) -> &'static str {
        match self {
            DType::I8 => "i8",
            DType::I16 => "i16",
            DType::I32 => "i32",
        }
    }
}

/// Quantization parameters of one tensor or activation.
///
/// Real value `= scale · (q − zero_point)`. `scale` is informational (reports,
/// the f32 cross-check); the fixed-point path uses `zero_point` and
/// `requant`, whose meaning the quantizer and the kernel that consumes the
/// tensor agree on (for a layer's weights: the per-tensor output
/// requantization `s_in·s_w/s_out`).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Quant {
    /// Real scale, finite and ≥ 0.
    pub scale: f32,
    /// Zero point, within the range of the tensor's dtype.
    pub zero_point: i32,
    /// Per-tensor requantization, valid per [`Requant::new_checked`].
    pub requant: Requant,
}

/// A borrowed tensor, read in place from the blob bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Data<'a> {
    /// int8 elements.
    I8(&'a [i8]),
    /// int16 elements.
    I16(&'a [i16]),
    /// int32 elements.
    I32(&'a [i32]),
}

impl<'a> Data<'a> {
    /// The element type.
    pub fn dtype(&self) -> DType {
        match self {
            Data::I8(_) => DType::I8,
            Data::I16(_) => DType::I16,
            Data::I32(_) => DType::I32,
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Data::I8(d) => d.len(),
            Data::I16(d) => d.len(),
            Data::I32(d) => d.len(),
        }
    }

    /// True if there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Bytes the data occupies.
    pub fn byte_len(&self) -> usize {
        self.len() * self.dtype().size()
    }
}

/// One validated tensor of a [`Blob`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tensor<'a> {
    /// Which parameter.
    pub param: Param,
    /// Which part of it.
    pub kind: Kind,
    /// Its shape (equal to [`Kind::expected_shape`] under the blob's config).
    pub shape: Shape,
    /// Offset of the data from the blob start.
    pub offset: u32,
    /// Per-tensor quantization.
    pub quant: Quant,
    /// The elements, in place.
    pub data: Data<'a>,
}

/// Quantization of one activation point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActQuant {
    /// Which point.
    pub act: Act,
    /// The dtype the activation is stored in.
    pub dtype: DType,
    /// Its quantization parameters.
    pub quant: Quant,
}

/// Per-output-channel requantization of one parameter: validated pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChannelRequant<'a> {
    mult: &'a [i32],
    shift: &'a [i8],
}

impl<'a> ChannelRequant<'a> {
    /// Number of channels.
    pub fn len(&self) -> usize {
        self.mult.len()
    }

    /// True if there are no channels (never, for a parsed blob).
    pub fn is_empty(&self) -> bool {
        self.mult.is_empty()
    }

    /// The requantization of channel `ch`, `None` past the last channel.
    pub fn get(&self, ch: usize) -> Option<Requant> {
        let (m, s) = (*self.mult.get(ch)?, *self.shift.get(ch)?);
        // Validated at parse; the constructor is the one rule.
        Requant::new_checked(m, s)
    }

    /// The raw multipliers.
    pub fn mults(&self) -> &'a [i32] {
        self.mult
    }

    /// The raw shifts.
    pub fn shifts(&self) -> &'a [i8] {
        self.shift
    }
}

/// Who a quantization error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuantOwner {
    /// A tensor-table entry.
    Tensor {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
    },
    /// An activation-table entry.
    Act(Act),
}

impl fmt::Display for QuantOwner {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            QuantOwner::Tensor { param, kind } => {
                write!(f, "tensor {} ({})", param.name(), kind.name())
            }
            QuantOwner::Act(a) => write!(f, "activation {}", a.name()),
        }
    }
}

/// Bounds-checked little-endian reads: every read of untrusted bytes goes
/// through here, so a short buffer is an error, never a panic.
#[derive(Clone, Copy)]
struct Rd<'a>(&'a [u8]);

impl<'a> Rd<'a> {
    fn arr<const N: usize>(self, off: usize) -> Result<[u8; N], BlobError> {
        let end = off.checked_add(N).ok_or(BlobError::Truncated {
            needed: usize::MAX,
            len: self.0.len(),
        })?;
        self.0
            .get(off..end)
            .and_then(|s| s.try_into().ok())
            .ok_or(BlobError::Truncated {
                needed: end,
                len: self.0.len(),
            })
    }
    fn u8(self, off: usize) -> Result<u8, BlobError> {
        self.arr::<1>(off).map(|b| b[0])
    }
    fn i8(self, off: usize) -> Result<i8, BlobError> {
        self.arr::<1>(off).map(i8::from_le_bytes)
    }
    fn u16(self, off: usize) -> Result<u16, BlobError> {
        self.arr(off).map(u16::from_le_bytes)
    }
    fn u32(self, off: usize) -> Result<u32, BlobError> {
        self.arr(off).map(u32::from_le_bytes)
    }
    fn i32(self, off: usize) -> Result<i32, BlobError> {
        self.arr(off).map(i32::from_le_bytes)
    }
    fn f32(self, off: usize) -> Result<f32, BlobError> {
        self.arr(off).map(f32::from_le_bytes)
    }
    /// Refuse a non-zero padding byte in `from..to`. Padding is zero so that
    /// one model has one byte string (its CRC names it) and nothing can
    /// ride along unseen in a blob, and so an offset written wrong shows up
    /// as the data it points past.
    fn padding(self, from: usize, to: usize) -> Result<(), BlobError> {
        let gap = self.0.get(from..to).unwrap_or_default();
        match gap.iter().enumerate().find(|(_, &b)| b != 0) {
            Some((k, &found)) => Err(BlobError::NonZeroPadding {
                offset: from + k,
                found,
            }),
            None => Ok(()),
        }
    }
    /// Refuse a non-zero byte in `off..off+n`.
    fn zeros(self, off: usize, n: usize) -> Result<(), BlobError> {
        for o in off..off + n {
            if self.u8(o)? != 0 {
                return Err(BlobError::ReservedNonZero { offset: o });
            }
        }
        Ok(())
    }
}

/// A tensor-table entry as decoded, before validation.
#[derive(Clone, Copy, Debug)]
struct RawEntry {
    param: u16,
    kind: u8,
    dtype: u8,
    rank: u8,
    dims: [u32; MAX_RANK],
    offset: u32,
    byte_len: u32,
    scale: f32,
    zero_point: i32,
    mult: i32,
    shift: i8,
}

fn raw_entry(r: Rd<'_>, i: usize) -> Result<RawEntry, BlobError> {
    let e = layout::HEADER_LEN + i * layout::ENTRY_LEN;
    let mut dims = [0u32; MAX_RANK];
    for (k, d) in dims.iter_mut().enumerate() {
        *d = r.u32(e + ent::DIMS + 4 * k)?;
    }
    r.zeros(e + ent::RESERVED0, 3)?;
    r.zeros(e + ent::RESERVED1, 3)?;
    Ok(RawEntry {
        param: r.u16(e + ent::PARAM)?,
        kind: r.u8(e + ent::KIND)?,
        dtype: r.u8(e + ent::DTYPE)?,
        rank: r.u8(e + ent::RANK)?,
        dims,
        offset: r.u32(e + ent::OFFSET)?,
        byte_len: r.u32(e + ent::BYTE_LEN)?,
        scale: r.f32(e + ent::SCALE)?,
        zero_point: r.i32(e + ent::ZERO_POINT)?,
        mult: r.i32(e + ent::MULT)?,
        shift: r.i8(e + ent::SHIFT)?,
    })
}

fn check_quant(
    owner: QuantOwner,
    dtype: DType,
    scale: f32,
    zero_point: i32,
    mult: i32,
    shift: i8,
) -> Result<Quant, BlobError> {
    if !(scale.is_finite() && scale >= 0.0) {
        return Err(BlobError::BadScale { owner, scale });
    }
    let (lo, hi) = dtype.range();
    if zero_point < lo || zero_point > hi {
        return Err(BlobError::BadZeroPoint { owner, zero_point });
    }
    let requant =
        Requant::new_checked(mult, shift).ok_or(BlobError::BadRequant { owner, mult, shift })?;
    Ok(Quant {
        scale,
        zero_point,
        requant,
    })
}

/// Marker for "no entry" in the resolved indices.
const NONE: u8 = u8::MAX;
// Entry indices are stored in a u8, with u8::MAX meaning "none".
const _: () = assert!(cap::MAX_TENSORS < NONE as usize);
const _: () = assert!(N_ACTS < NONE as usize);

/// A validated model blob: a view over the original bytes.
///
/// Built only by [`Blob::parse`]; every `(param, kind)` lookup was resolved
/// to its table entry there, so accessors are plain reads.
#[derive(Clone, Copy, Debug)]
pub struct Blob<'a> {
    bytes: &'a [u8],
    config: ModelConfig,
    bounds: JointBounds,
    joint_io: [JointIo; cap::JOINTS],
    recipe: Recipe,
    tensor_count: u16,
    act_count: u16,
    /// Table entry of each `(param, kind)`, or [`NONE`].
    index: [[u8; N_KINDS]; N_PARAMS],
    /// Activation-table entry of each [`Act`], or [`NONE`].
    act_index: [u8; N_ACTS],
}

impl<'a> Blob<'a> {
    /// Validate `bytes` as a format v3 blob (trailing bytes past `total_len`
    /// are ignored) and return the checked view. Never panics.
    pub fn parse(bytes: &'a [u8]) -> Result<Blob<'a>, BlobError> {
        let (bytes, crc_at) = Self::check_envelope(bytes)?;
        let r = Rd(bytes);
        let flags = r.u16(hdr::FLAGS)?;
        // Content is intact from here on; what follows refuses blobs that are
        // well-formed bytes but not runnable (or were written wrongly).
        let addr_mod = bytes.as_ptr() as usize % layout::ALIGN;
        if addr_mod != 0 {
            return Err(BlobError::MisalignedBuffer { addr_mod });
        }
        r.zeros(hdr::RESERVED0, 1)?;
        let recipe = Recipe {
            blind_ticks: r.u16(hdr::BLIND_TICKS)?,
            blind_frames: flags & layout::FLAG_HOLD_FIRST_FRAME != 0,
        };
        r.zeros(hdr::RESERVED2, layout::FIXED_HEADER_LEN - hdr::RESERVED2)?;

        let config = Self::parse_config(r)?;
        let bounds = Self::parse_bounds(r)?;
        let joint_io = Self::parse_joint_io(r, &bounds)?;

        let tensor_count = r.u16(hdr::TENSOR_COUNT)?;
        if tensor_count as usize > cap::MAX_TENSORS {
            return Err(BlobError::TooManyTensors {
                count: tensor_count,
                max: cap::MAX_TENSORS,
            });
        }
        let act_count = r.u16(hdr::ACT_COUNT)?;
        if act_count as usize > N_ACTS {
            return Err(BlobError::TooManyActs {
                count: act_count,
                max: N_ACTS,
            });
        }
        let tables_end = layout::tables_end(tensor_count as usize, act_count as usize);
        if tables_end > crc_at {
            return Err(BlobError::TablesOverflow {
                tables_end,
                limit: crc_at,
            });
        }
        let payload = layout::align_up(tables_end, layout::ALIGN).unwrap_or(usize::MAX);
        let payload_offset = r.u32(hdr::PAYLOAD_OFFSET)?;
        if payload_offset as usize != payload || payload > crc_at {
            return Err(BlobError::BadPayloadOffset {
                expected: payload,
                found: payload_offset,
            });
        }
        r.padding(tables_end, payload)?;

        let index = Self::parse_tensor_table(r, tensor_count, &config, payload, crc_at)?;
        let act_index = Self::parse_act_table(r, tensor_count, act_count)?;
        let blob = Blob {
            bytes,
            config,
            bounds,
            joint_io,
            recipe,
            tensor_count,
            act_count,
            index,
            act_index,
        };
        blob.check_complete()?;
        Ok(blob)
    }

    /// The blob's envelope: identity (magic, version), header length, known flags,
    /// `total_len` and the CRC over everything before it. The bytes cut to
    /// `total_len`, and where the CRC sits.
    fn check_envelope(bytes: &'a [u8]) -> Result<(&'a [u8], usize), BlobError> {
        let len = bytes.len();
        let r = Rd(bytes);
        // Identity first, so a wrong file says so rather than "truncated".
        let magic: [u8; 4] = r.arr(hdr::MAGIC)?;
        if magic != layout::MAGIC {
            return Err(BlobError::BadMagic { found: magic });
        }
        let version = r.u16(hdr::VERSION)?;
        if version != layout::VERSION {
            return Err(BlobError::UnsupportedVersion {
                found: version,
                supported: layout::VERSION,
            });
        }
        if len < layout::HEADER_LEN {
            return Err(BlobError::Truncated {
                needed: layout::HEADER_LEN,
                len,
            });
        }
        let flags = r.u16(hdr::FLAGS)?;
        if flags & !layout::KNOWN_FLAGS != 0 {
            return Err(BlobError::UnknownFlags { found: flags });
        }
        let total_len = r.u32(hdr::TOTAL_LEN)?;
        let total = total_len as usize;
        if total < layout::MIN_LEN || !total.is_multiple_of(4) {
            return Err(BlobError::BadTotalLen { found: total_len });
        }
        let bytes = bytes
            .get(..total)
            .ok_or(BlobError::Truncated { needed: total, len })?;
        let r = Rd(bytes);
        let crc_at = total - layout::CRC_LEN;
        let stored = r.u32(crc_at)?;
        let computed = CRC.checksum(bytes.get(..crc_at).unwrap_or_default());
        if stored != computed {
            return Err(BlobError::CrcMismatch { stored, computed });
        }
        Ok((bytes, crc_at))
    }

    /// The tensor table: every entry a known, expected, unique parameter of the right
    /// dtype, shape and length, aligned, inside the payload, in order without overlap,
    /// with zero padding between; its requantization fields checked. The index
    /// (param, kind) → entry.
    fn parse_tensor_table(
        r: Rd<'_>,
        tensor_count: u16,
        config: &ModelConfig,
        payload: usize,
        crc_at: usize,
    ) -> Result<[[u8; N_KINDS]; N_PARAMS], BlobError> {
        let mut index = [[NONE; N_KINDS]; N_PARAMS];
        let mut prev_end = payload;
        for i in 0..tensor_count as usize {
            let e = raw_entry(r, i)?;
            let param = Param::from_index(e.param).ok_or(BlobError::UnknownParam {
                entry: i,
                index: e.param,
            })?;
            let kind = Kind::from_u8(e.kind).ok_or(BlobError::UnknownKind {
                param,
                found: e.kind,
            })?;
            if !param.used_by(config) {
                return Err(BlobError::UnexpectedTensor { param, kind });
            }
            let slot = index
                .get_mut(param as usize)
                .and_then(|s| s.get_mut(kind as usize))
                .ok_or(BlobError::UnknownParam {
                    entry: i,
                    index: e.param,
                })?;
            if *slot != NONE {
                return Err(BlobError::DuplicateTensor { param, kind });
            }
            let dtype =
                DType::from_u8(e.dtype)
                    .filter(|d| kind.allows(*d))
                    .ok_or(BlobError::BadDtype {
                        param,
                        kind,
                        found: e.dtype,
                    })?;
            if e.rank as usize > MAX_RANK {
                return Err(BlobError::BadRank {
                    param,
                    kind,
                    rank: e.rank,
                });
            }
            let found = Shape {
                rank: e.rank,
                dims: e.dims,
            };
            let expected = kind.expected_shape(param, config);
            if found != expected {
                return Err(BlobError::ShapeMismatch {
                    param,
                    kind,
                    expected,
                    found,
                });
            }
            // numel is bounded by the validated config (≤ 256·192 elements).
            let need = expected.numel() * dtype.size();
            if e.byte_len as usize != need {
                return Err(BlobError::BadByteLen {
                    param,
                    kind,
                    expected: need,
                    found: e.byte_len,
                });
            }
            if !(e.offset as usize).is_multiple_of(layout::ALIGN) {
                return Err(BlobError::Misaligned {
                    param,
                    kind,
                    offset: e.offset,
                });
            }
            let start = e.offset as usize;
            let end = start.saturating_add(need);
            if start < payload || end > crc_at {
                return Err(BlobError::OutOfBounds {
                    param,
                    kind,
                    offset: e.offset,
                    len: e.byte_len,
                    start: payload,
                    end: crc_at,
                });
            }
            if start < prev_end {
                return Err(BlobError::Overlap {
                    param,
                    kind,
                    offset: e.offset,
                    prev_end,
                });
            }
            r.padding(prev_end, start)?;
            prev_end = end;
            check_quant(
                QuantOwner::Tensor { param, kind },
                dtype,
                e.scale,
                e.zero_point,
                e.mult,
                e.shift,
            )?;
            *slot = i as u8;
        }
        r.padding(prev_end, crc_at)?;

        Ok(index)
    }

    /// The activation table: every entry a known, unique activation point with its
    /// dtype and requantization fields checked, reserved bytes zero. The index act → entry.
    fn parse_act_table(
        r: Rd<'_>,
        tensor_count: u16,
        act_count: u16,
    ) -> Result<[u8; N_ACTS], BlobError> {
        let mut act_index = [NONE; N_ACTS];
        let acts_at = layout::HEADER_LEN + tensor_count as usize * layout::ENTRY_LEN;
        for i in 0..act_count as usize {
            let a = acts_at + i * layout::ACT_ENTRY_LEN;
            let id = r.u16(a + layout::act::ACT)?;
            let act = Act::from_index(id).ok_or(BlobError::UnknownAct {
                entry: i,
                index: id,
            })?;
            let slot = act_index
                .get_mut(act as usize)
                .ok_or(BlobError::UnknownAct {
                    entry: i,
                    index: id,
                })?;
            if *slot != NONE {
                return Err(BlobError::DuplicateAct { act });
            }
            let code = r.u8(a + layout::act::DTYPE)?;
            let dtype = DType::from_u8(code).ok_or(BlobError::BadActDtype { act, found: code })?;
            r.zeros(a + layout::act::RESERVED0, 1)?;
            r.zeros(a + layout::act::RESERVED1, 3)?;
            check_quant(
                QuantOwner::Act(act),
                dtype,
                r.f32(a + layout::act::SCALE)?,
                r.i32(a + layout::act::ZERO_POINT)?,
                r.i32(a + layout::act::MULT)?,
                r.i8(a + layout::act::SHIFT)?,
            )?;
            *slot = i as u8;
        }

        Ok(act_index)
    }

    fn parse_config(r: Rd<'_>) -> Result<ModelConfig, BlobError> {
        let code = r.u8(hdr::VARIANT)?;
        let variant = Variant::from_u8(code).ok_or(BlobError::BadVariant { found: code })?;
        let mut d = [0u16; hdr::N_DIMS];
        for (k, v) in d.iter_mut().enumerate() {
            *v = r.u16(hdr::DIMS + 2 * k)?;
        }
        let config = ModelConfig::from_dims(variant, d, r.f32(hdr::TAU_BU)?, r.f32(hdr::TAU_TD)?);
        config.validate()?;
        Ok(config)
    }

    fn parse_bounds(r: Rd<'_>) -> Result<JointBounds, BlobError> {
        let mut b = JointBounds {
            min: [0.0; cap::JOINTS],
            max: [0.0; cap::JOINTS],
        };
        for j in 0..cap::JOINTS {
            let (min, max) = (
                r.f32(hdr::BOUNDS_MIN + 4 * j)?,
                r.f32(hdr::BOUNDS_MAX + 4 * j)?,
            );
            if !(min.is_finite() && max.is_finite() && min <= max) {
                return Err(BlobError::BadBounds { joint: j, min, max });
            }
            b.min[j] = min;
            b.max[j] = max;
        }
        Ok(b)
    }

    /// The joint I/O table, each entry checked on its own (requants valid,
    /// reserved bytes zero) and against the bounds it was derived from
    /// ([`JointIo::from_bounds`]): the step runs on the table, reports and
    /// the f32 path on the bounds, so a table that disagrees would make them
    /// two different models. Offsets must be exact (`joint_to_raw` is one
    /// f64 multiply and add: the same bits on every IEEE target); the
    /// requants are held only to what is exact without recomputing them
    /// (zero for a zero range, a non-zero input multiplier otherwise).
    fn parse_joint_io(
        r: Rd<'_>,
        bounds: &JointBounds,
    ) -> Result<[JointIo; cap::JOINTS], BlobError> {
        use layout::joint_io as jio;
        let mut t = [JointIo::default(); cap::JOINTS];
        for (dim, io) in t.iter_mut().enumerate() {
            let e = jio::at(dim);
            let rq = |side, m, s| {
                let (mult, shift) = (r.i32(e + m)?, r.i8(e + s)?);
                Requant::new_checked(mult, shift).ok_or(BlobError::BadJointIo {
                    dim,
                    side,
                    mult,
                    shift,
                })
            };
            *io = JointIo {
                in_offset: r.i32(e + jio::IN_OFFSET)?,
                in_rq: rq(JointIoSide::Input, jio::IN_MULT, jio::IN_SHIFT)?,
                out_offset: r.i32(e + jio::OUT_OFFSET)?,
                out_rq: rq(JointIoSide::Output, jio::OUT_MULT, jio::OUT_SHIFT)?,
            };
            r.zeros(
                e + jio::RESERVED,
                layout::JOINT_IO_ENTRY_LEN - jio::RESERVED,
            )?;
            let (min, max) = (
                bounds.min.get(dim).copied().unwrap_or_default(),
                bounds.max.get(dim).copied().unwrap_or_default(),
            );
            // Integers only: boot runs this on the controller (no f64 FPU).
            let expected = joint_to_raw_int(dim, min);
            for (side, found) in [
                (JointIoSide::Input, io.in_offset),
                (JointIoSide::Output, io.out_offset),
            ] {
                if found != expected {
                    return Err(BlobError::JointIoOffset {
                        dim,
                        side,
                        found,
                        expected,
                    });
                }
            }
            // `parse_bounds` checked min <= max, both finite.
            let zero_range = min == max;
            for (side, mult) in [
                (JointIoSide::Input, io.in_rq.mult),
                (JointIoSide::Output, io.out_rq.mult),
            ] {
                // A non-zero range may still have a zero output multiplier
                // (a zero PredJoints scale), never a zero input one.
                let bad = if zero_range {
                    mult != 0
                } else {
                    side == JointIoSide::Input && mult == 0
                };
                if bad {
                    return Err(BlobError::JointIoRange {
                        dim,
                        side,
                        mult,
                        zero_range,
                    });
                }
            }
        }
        Ok(t)
    }

    /// Every used parameter has its values; per-channel pairs are whole and
    /// every channel's requantization is valid.
    fn check_complete(&self) -> Result<(), BlobError> {
        for &param in Param::ALL {
            if !param.used_by(&self.config) {
                continue;
            }
            if self.tensor(param, Kind::Values).is_none() {
                return Err(BlobError::MissingTensor {
                    param,
                    kind: Kind::Values,
                });
            }
            let m = self.tensor_i32(param, Kind::ChannelMult);
            let s = self.tensor_i8(param, Kind::ChannelShift);
            match (m, s) {
                (None, None) => {}
                (Some(_), None) => {
                    return Err(BlobError::MissingTensor {
                        param,
                        kind: Kind::ChannelShift,
                    })
                }
                (None, Some(_)) => {
                    return Err(BlobError::MissingTensor {
                        param,
                        kind: Kind::ChannelMult,
                    })
                }
                (Some(m), Some(s)) => {
                    for (channel, (&mult, &shift)) in m.iter().zip(s).enumerate() {
                        if Requant::new_checked(mult, shift).is_none() {
                            return Err(BlobError::BadChannelRequant {
                                param,
                                channel,
                                mult,
                                shift,
                            });
                        }
                    }
                }
            }
        }
        Ok(())
    }
}
