//! The `emit` side of the format (smoltcp's `Repr::emit`): lay a
//! [`BlobRepr`] out into a caller-provided buffer. No allocation, so the same
//! code serves the host writer (`a3rnn_data::blob_writer`) and the
//! runtime's own tests.
//!
//! The writer does not judge content: it writes what it is given (so tests can
//! build deliberately bad blobs). Validation has one home, [`Blob::parse`];
//! the host writer parses what it wrote before returning it.
//!
//! [`Blob::parse`]: super::Blob::parse

use super::layout::{self, entry as ent, hdr};
use super::{Act, DType, Data, JointIo, Kind, Quant, CRC};
use crate::config::{cap, JointBounds, ModelConfig};
use crate::params::{Param, Shape};
use core::fmt;

/// One tensor to write.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TensorRepr<'d> {
    /// Which parameter.
    pub param: Param,
    /// Which part of it.
    pub kind: Kind,
    /// Shape written to the table (normally [`Kind::expected_shape`]).
    pub shape: Shape,
    /// Per-tensor quantization.
    pub quant: Quant,
    /// The elements; the dtype and byte length follow from it.
    pub data: Data<'d>,
}

/// One activation point to write.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActRepr {
    /// Which point.
    pub act: Act,
    /// Its storage dtype.
    pub dtype: DType,
    /// Its quantization.
    pub quant: Quant,
}

/// The high-level content of a blob.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BlobRepr<'d> {
    /// Model config.
    pub config: ModelConfig,
    /// Joint normalisation bounds (informational for the fixed-point path).
    pub bounds: JointBounds,
    /// The integer joint I/O maps, entry `d` for joint dimension `d`.
    pub joint_io: [JointIo; cap::JOINTS],
    /// Control-path recipe options.
    pub recipe: super::Recipe,
    /// Tensors, in the order their data are laid out.
    pub tensors: &'d [TensorRepr<'d>],
    /// Activation points.
    pub acts: &'d [ActRepr],
}

/// Why a [`BlobRepr`] could not be laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriteError {
    /// More tensors or activations than the `u16` counts can hold.
    TooManyEntries {
        /// Tensors given.
        tensors: usize,
        /// Activations given.
        acts: usize,
    },
    /// The blob would exceed the `u32` length field.
    TooLarge,
    /// The output buffer is shorter than [`encoded_len`].
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        len: usize,
    },
}

impl fmt::Display for WriteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            WriteError::TooManyEntries { tensors, acts } => write!(
                f,
                "{tensors} tensors and {acts} activations do not fit the blob's 16-bit counts (runtime capacity: {} tensors)",
                cap::MAX_TENSORS
            ),
            WriteError::TooLarge => f.write_str("the blob would exceed 4 GiB, the limit of its 32-bit length field"),
            WriteError::BufferTooSmall { needed, len } => {
                write!(f, "output buffer holds {len} bytes, the blob needs {needed}")
            }
        }
    }
}

/// Data offset of every tensor and the total length, in one pass.
fn layout_of(repr: &BlobRepr<'_>, mut each: impl FnMut(usize, usize)) -> Result<usize, WriteError> {
    let (nt, na) = (repr.tensors.len(), repr.acts.len());
    if nt > u16::MAX as usize || na > u16::MAX as usize {
        return Err(WriteError::TooManyEntries {
            tensors: nt,
            acts: na,
        });
    }
    let mut cursor = layout::tables_end(nt, na);
    for (i, t) in repr.tensors.iter().enumerate() {
        let at = layout::align_up(cursor, layout::ALIGN).ok_or(WriteError::TooLarge)?;
        each(i, at);
        cursor = at
            .checked_add(t.data.byte_len())
            .ok_or(WriteError::TooLarge)?;
    }
    let total = layout::align_up(cursor, 4)
        .and_then(|c| c.checked_add(layout::CRC_LEN))
        .ok_or(WriteError::TooLarge)?;
    if total > u32::MAX as usize {
        return Err(WriteError::TooLarge);
    }
    Ok(total)
}

/// Bytes [`write_into`] will write for `repr`.
pub fn encoded_len(repr: &BlobRepr<'_>) -> Result<usize, WriteError> {
    layout_of(repr, |_, _| {})
}

/// Bounds-checked little-endian writer (an out-of-range write is an error,
/// not a panic, though `layout_of` sized the buffer so none happens).
struct Wr<'o>(&'o mut [u8]);

impl Wr<'_> {
    fn put(&mut self, off: usize, b: &[u8]) -> Result<(), WriteError> {
        let len = self.0.len();
        let end = off.checked_add(b.len()).ok_or(WriteError::TooLarge)?;
        self.0
            .get_mut(off..end)
            .ok_or(WriteError::BufferTooSmall { needed: end, len })?
            .copy_from_slice(b);
        Ok(())
    }
}

fn put_quant(
    w: &mut Wr<'_>,
    at: usize,
    scale: usize,
    zp: usize,
    mult: usize,
    shift: usize,
    q: &Quant,
) -> Result<(), WriteError> {
    w.put(at + scale, &q.scale.to_le_bytes())?;
    w.put(at + zp, &q.zero_point.to_le_bytes())?;
    w.put(at + mult, &q.requant.mult.to_le_bytes())?;
    w.put(at + shift, &q.requant.shift.to_le_bytes())
}

/// Lay `repr` out into `out` (which must hold [`encoded_len`] bytes; the
/// rest is left alone) and return the blob length. Padding and reserved
/// bytes are zero; the CRC is computed last.
pub fn write_into(repr: &BlobRepr<'_>, out: &mut [u8]) -> Result<usize, WriteError> {
    let total = encoded_len(repr)?;
    let len = out.len();
    let out = out
        .get_mut(..total)
        .ok_or(WriteError::BufferTooSmall { needed: total, len })?;
    out.fill(0);
    let mut w = Wr(out);
    let (nt, na) = (repr.tensors.len(), repr.acts.len());
    let tables_end = layout::tables_end(nt, na);
    let payload = layout::align_up(tables_end, layout::ALIGN).ok_or(WriteError::TooLarge)?;

    w.put(hdr::MAGIC, &layout::MAGIC)?;
    w.put(hdr::VERSION, &layout::VERSION.to_le_bytes())?;
    let flags = if repr.recipe.blind_frames {
        layout::FLAG_HOLD_FIRST_FRAME
    } else {
        0
    };
    w.put(hdr::FLAGS, &flags.to_le_bytes())?;
    w.put(hdr::BLIND_TICKS, &repr.recipe.blind_ticks.to_le_bytes())?;
    w.put(hdr::TOTAL_LEN, &(total as u32).to_le_bytes())?;
    w.put(hdr::PAYLOAD_OFFSET, &(payload as u32).to_le_bytes())?;
    w.put(hdr::TENSOR_COUNT, &(nt as u16).to_le_bytes())?;
    w.put(hdr::ACT_COUNT, &(na as u16).to_le_bytes())?;
    let c = &repr.config;
    w.put(hdr::VARIANT, &[c.variant as u8])?;
    let dims = c.dims();
    for (k, d) in dims.iter().enumerate() {
        w.put(hdr::DIMS + 2 * k, &d.to_le_bytes())?;
    }
    w.put(hdr::TAU_BU, &c.tau_bu.to_le_bytes())?;
    w.put(hdr::TAU_TD, &c.tau_td.to_le_bytes())?;
    for j in 0..cap::JOINTS {
        w.put(hdr::BOUNDS_MIN + 4 * j, &repr.bounds.min[j].to_le_bytes())?;
        w.put(hdr::BOUNDS_MAX + 4 * j, &repr.bounds.max[j].to_le_bytes())?;
    }
    for (dim, io) in repr.joint_io.iter().enumerate() {
        use layout::joint_io as jio;
        let e = jio::at(dim);
        w.put(e + jio::IN_OFFSET, &io.in_offset.to_le_bytes())?;
        w.put(e + jio::IN_MULT, &io.in_rq.mult.to_le_bytes())?;
        w.put(e + jio::OUT_OFFSET, &io.out_offset.to_le_bytes())?;
        w.put(e + jio::OUT_MULT, &io.out_rq.mult.to_le_bytes())?;
        w.put(e + jio::IN_SHIFT, &io.in_rq.shift.to_le_bytes())?;
        w.put(e + jio::OUT_SHIFT, &io.out_rq.shift.to_le_bytes())?;
    }

    // Offsets first (the closure cannot borrow `w`), then the entries.
    let mut result = Ok(());
    layout_of(repr, |i, at| {
        if result.is_err() {
            return;
        }
        if let Some(t) = repr.tensors.get(i) {
            result = write_tensor(&mut w, i, at, t);
        }
    })?;
    result?;

    let acts_at = layout::HEADER_LEN + nt * layout::ENTRY_LEN;
    for (i, a) in repr.acts.iter().enumerate() {
        let at = acts_at + i * layout::ACT_ENTRY_LEN;
        w.put(at + layout::act::ACT, &(a.act as u16).to_le_bytes())?;
        w.put(at + layout::act::DTYPE, &[a.dtype as u8])?;
        put_quant(
            &mut w,
            at,
            layout::act::SCALE,
            layout::act::ZERO_POINT,
            layout::act::MULT,
            layout::act::SHIFT,
            &a.quant,
        )?;
    }

    let crc_at = total - layout::CRC_LEN;
    let crc = CRC.checksum(w.0.get(..crc_at).unwrap_or_default());
    w.put(crc_at, &crc.to_le_bytes())?;
    Ok(total)
}

fn write_tensor(w: &mut Wr<'_>, i: usize, at: usize, t: &TensorRepr<'_>) -> Result<(), WriteError> {
    let e = layout::HEADER_LEN + i * layout::ENTRY_LEN;
    w.put(e + ent::PARAM, &(t.param as u16).to_le_bytes())?;
    w.put(e + ent::KIND, &[t.kind as u8])?;
    w.put(e + ent::DTYPE, &[t.data.dtype() as u8])?;
    w.put(e + ent::RANK, &[t.shape.rank])?;
    for (k, d) in t.shape.dims.iter().enumerate() {
        w.put(e + ent::DIMS + 4 * k, &d.to_le_bytes())?;
    }
    let byte_len = u32::try_from(t.data.byte_len()).map_err(|_| WriteError::TooLarge)?;
    w.put(e + ent::OFFSET, &(at as u32).to_le_bytes())?;
    w.put(e + ent::BYTE_LEN, &byte_len.to_le_bytes())?;
    put_quant(
        w,
        e,
        ent::SCALE,
        ent::ZERO_POINT,
        ent::MULT,
        ent::SHIFT,
        &t.quant,
    )?;
    // Element by element, little-endian: the host's byte order never leaks in.
    match t.data {
        Data::I8(d) => {
            for (k, v) in d.iter().enumerate() {
                w.put(at + k, &v.to_le_bytes())?;
            }
        }
        Data::I16(d) => {
            for (k, v) in d.iter().enumerate() {
                w.put(at + 2 * k, &v.to_le_bytes())?;
            }
        }
        Data::I32(d) => {
            for (k, v) in d.iter().enumerate() {
                w.put(at + 4 * k, &v.to_le_bytes())?;
            }
        }
    }
    Ok(())
}
