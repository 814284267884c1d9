//! Byte offsets of format v3: the one definition the parser, the writer,
//! `a3 inspect` and the corruption tests share. All integers little-endian;
//! offsets of header fields are from the blob start, offsets of entry fields
//! from the entry start. `ARCHITECTURE.md` ("Model blob, format v3") draws
//! the same table.
//!
//! v2 = v1 plus the joint I/O table ([`joint_io`]) between the fixed header
//! and the tensor table. v3 = v2's layout with the BU head's output
//! (`cnn.bu_head`) stored int16 instead of int8, which the step requires, so
//! a v2 blob would not run: v1 and v2 blobs are refused (re-run `a3 quantize`).

/// `b"A3RB"`: A3RNN blob.
pub const MAGIC: [u8; 4] = *b"A3RB";
/// The only format version this runtime reads and writes.
pub const VERSION: u16 = 3;
/// Header flag: hold the episode's first frame during the blind ticks.
pub const FLAG_HOLD_FIRST_FRAME: u16 = 1 << 0;
/// Every header flag format v3 defines.
pub const KNOWN_FLAGS: u16 = FLAG_HOLD_FIRST_FRAME;
/// Every weight tensor starts at a multiple of this (from the blob start), and
/// the blob buffer itself must start at such an address: i16/i32 weights are
/// then read in place.
pub const ALIGN: usize = 16;
/// Bytes of the fixed part of the header (magic … bounds, reserved tail).
pub const FIXED_HEADER_LEN: usize = 128;
/// Bytes of one joint I/O table entry.
pub const JOINT_IO_ENTRY_LEN: usize = 24;
/// Entries of the joint I/O table: one per joint dimension.
pub const JOINT_IO_ENTRIES: usize = crate::config::cap::JOINTS;
/// Bytes of the whole header: the fixed part, then the joint I/O table at
/// [`hdr::JOINT_IO`]. The tensor table starts here.
pub const HEADER_LEN: usize = FIXED_HEADER_LEN + JOINT_IO_ENTRIES * JOINT_IO_ENTRY_LEN;
const _: () = assert!(HEADER_LEN == 320 && HEADER_LEN.is_multiple_of(ALIGN));
/// Bytes of one tensor-table entry.
pub const ENTRY_LEN: usize = 48;
/// Bytes of one activation-table entry.
pub const ACT_ENTRY_LEN: usize = 20;
/// Bytes of the CRC-32 trailer.
pub const CRC_LEN: usize = 4;
/// The smallest possible blob: a header and a CRC.
pub const MIN_LEN: usize = HEADER_LEN + CRC_LEN;

/// Header fields (offset from the blob start).
pub mod hdr {
    /// `[u8; 4]` magic.
    pub const MAGIC: usize = 0;
    /// `u16` format version.
    pub const VERSION: usize = 4;
    /// `u16` flags: [`super::FLAG_HOLD_FIRST_FRAME`]; other bits must be 0.
    pub const FLAGS: usize = 6;
    /// `u32` total blob length including the CRC, a multiple of 4.
    pub const TOTAL_LEN: usize = 8;
    /// `u32` start of the payload (tensor data), = the table end rounded up to 16.
    pub const PAYLOAD_OFFSET: usize = 12;
    /// `u16` number of tensor-table entries.
    pub const TENSOR_COUNT: usize = 16;
    /// `u16` number of activation-table entries.
    pub const ACT_COUNT: usize = 18;
    /// `u8` [`crate::config::Variant`] code.
    pub const VARIANT: usize = 20;
    /// `u8` reserved, 0.
    pub const RESERVED0: usize = 21;
    /// 12 × `u16`: the dimension fields in the order of
    /// [`ModelConfig::dims`](crate::config::ModelConfig::dims).
    pub const DIMS: usize = 22;
    /// Number of `u16` dims at [`DIMS`].
    pub const N_DIMS: usize = crate::config::N_DIMS;
    /// `f32` τ_BU (informational: the quantizer folded it into multipliers).
    pub const TAU_BU: usize = 46;
    /// `f32` τ_TD (informational).
    pub const TAU_TD: usize = 50;
    /// `u16` blind ticks of the recipe: episode ticks `1..blind_ticks` feed
    /// back the model's own joint prediction (0 = off).
    pub const BLIND_TICKS: usize = 54;
    /// `[f32; 8]` joint bounds minimum.
    pub const BOUNDS_MIN: usize = 56;
    /// `[f32; 8]` joint bounds maximum.
    pub const BOUNDS_MAX: usize = 88;
    /// 8 reserved bytes, 0, up to [`super::FIXED_HEADER_LEN`].
    pub const RESERVED2: usize = 120;
    /// The joint I/O table: [`super::JOINT_IO_ENTRIES`] entries of
    /// [`super::JOINT_IO_ENTRY_LEN`] bytes (fields in [`super::joint_io`]),
    /// entry `d` for joint dimension `d`.
    pub const JOINT_IO: usize = super::FIXED_HEADER_LEN;
}

/// Joint I/O table entry fields (offset from the entry start); the meaning is
/// [`crate::blob::JointIo`]'s.
pub mod joint_io {
    /// `i32` raw offset subtracted from a reading.
    pub const IN_OFFSET: usize = 0;
    /// `i32` input requantization multiplier (raw → Q14).
    pub const IN_MULT: usize = 4;
    /// `i32` raw offset added to a prediction.
    pub const OUT_OFFSET: usize = 8;
    /// `i32` output requantization multiplier (PredJoints → raw).
    pub const OUT_MULT: usize = 12;
    /// `i8` input requantization shift.
    pub const IN_SHIFT: usize = 16;
    /// `i8` output requantization shift.
    pub const OUT_SHIFT: usize = 17;
    /// 6 reserved bytes, 0, up to [`super::JOINT_IO_ENTRY_LEN`].
    pub const RESERVED: usize = 18;

    /// Offset of dimension `dim`'s entry from the blob start.
    pub const fn at(dim: usize) -> usize {
        super::hdr::JOINT_IO + dim * super::JOINT_IO_ENTRY_LEN
    }
}

/// Tensor-table entry fields (offset from the entry start).
pub mod entry {
    /// `u16` [`crate::params::Param`] index.
    pub const PARAM: usize = 0;
    /// `u8` [`crate::blob::Kind`] code.
    pub const KIND: usize = 2;
    /// `u8` [`crate::blob::DType`] code.
    pub const DTYPE: usize = 3;
    /// `u8` rank, ≤ 4.
    pub const RANK: usize = 4;
    /// 3 reserved bytes, 0.
    pub const RESERVED0: usize = 5;
    /// 4 × `u32` dims, outermost first; entries past the rank are 0.
    pub const DIMS: usize = 8;
    /// `u32` data offset from the blob start, a multiple of 16.
    pub const OFFSET: usize = 24;
    /// `u32` data length in bytes = numel × dtype size.
    pub const BYTE_LEN: usize = 28;
    /// `f32` real scale (informational).
    pub const SCALE: usize = 32;
    /// `i32` zero point.
    pub const ZERO_POINT: usize = 36;
    /// `i32` per-tensor requantization multiplier.
    pub const MULT: usize = 40;
    /// `i8` per-tensor requantization shift.
    pub const SHIFT: usize = 44;
    /// 3 reserved bytes, 0.
    pub const RESERVED1: usize = 45;
}

/// Activation-table entry fields (offset from the entry start).
pub mod act {
    /// `u16` [`crate::blob::Act`] id.
    pub const ACT: usize = 0;
    /// `u8` [`crate::blob::DType`] the activation is stored in.
    pub const DTYPE: usize = 2;
    /// `u8` reserved, 0.
    pub const RESERVED0: usize = 3;
    /// `f32` real scale (informational).
    pub const SCALE: usize = 4;
    /// `i32` zero point.
    pub const ZERO_POINT: usize = 8;
    /// `i32` requantization multiplier.
    pub const MULT: usize = 12;
    /// `i8` requantization shift.
    pub const SHIFT: usize = 16;
    /// 3 reserved bytes, 0.
    pub const RESERVED1: usize = 17;
}

/// Round `x` up to a multiple of `a` (a power of two). `None` on overflow.
pub const fn align_up(x: usize, a: usize) -> Option<usize> {
    match x.checked_add(a - 1) {
        Some(v) => Some(v & !(a - 1)),
        None => None,
    }
}

/// Where the tables end: the header plus both tables.
pub const fn tables_end(tensor_count: usize, act_count: usize) -> usize {
    HEADER_LEN + tensor_count * ENTRY_LEN + act_count * ACT_ENTRY_LEN
}
