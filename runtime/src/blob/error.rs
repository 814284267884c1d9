//! Why a blob was refused ([`BlobError`], one variant per failure with the offending
//! field and values) and the sentences that say it. Messages print f32s with
//! [`F32Text`] (integers only: core's float formatting keeps bounds checks, and the
//! Cortex-M7 firmware must link without a panic path).
use super::*;

/// Why a blob was refused. Every failure has its own variant, carrying the
/// offending field and values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BlobError {
    /// The buffer ends before `needed` bytes.
    Truncated {
        /// Bytes the blob needs.
        needed: usize,
        /// Bytes there are.
        len: usize,
    },
    /// The first four bytes are not [`layout::MAGIC`].
    BadMagic {
        /// What was there.
        found: [u8; 4],
    },
    /// A format version this runtime does not read.
    UnsupportedVersion {
        /// The blob's version.
        found: u16,
        /// The one this runtime reads.
        supported: u16,
    },
    /// Flag bits that v3 does not define.
    UnknownFlags {
        /// The flags field.
        found: u16,
    },
    /// `total_len` is smaller than a header plus CRC, or not a multiple of 4.
    BadTotalLen {
        /// The field.
        found: u32,
    },
    /// The CRC over the blob does not match the stored one.
    CrcMismatch {
        /// CRC stored in the trailer.
        stored: u32,
        /// CRC of the bytes.
        computed: u32,
    },
    /// The buffer does not start at a 16-byte aligned address.
    MisalignedBuffer {
        /// Address modulo 16.
        addr_mod: usize,
    },
    /// A reserved byte is not zero.
    ReservedNonZero {
        /// Offset of the byte from the blob start.
        offset: usize,
    },
    /// The variant byte names no [`Variant`].
    BadVariant {
        /// The byte.
        found: u8,
    },
    /// The config does not fit this runtime build.
    Config(ConfigError),
    /// A joint I/O table entry's requantization is refused by
    /// [`Requant::new_checked`].
    BadJointIo {
        /// Joint dimension (entry index).
        dim: usize,
        /// Which of its two maps.
        side: JointIoSide,
        /// Multiplier.
        mult: i32,
        /// Shift.
        shift: i8,
    },
    /// A joint I/O entry's offset is not the raw value of its dimension's
    /// bound minimum (`units::joint_to_raw(dim, min)`), which it is derived
    /// from ([`JointIo::from_bounds`]): table and bounds disagree.
    JointIoOffset {
        /// Joint dimension (entry index).
        dim: usize,
        /// Which offset: input (subtracted) or output (added).
        side: JointIoSide,
        /// The entry's offset.
        found: i32,
        /// The raw value of the bound minimum.
        expected: i32,
    },
    /// A joint I/O entry's requantization disagrees with its bounds' range:
    /// a zero range (`min == max`) has both multipliers 0, a non-zero range a
    /// non-zero input multiplier ([`JointIo::from_bounds`]).
    JointIoRange {
        /// Joint dimension (entry index).
        dim: usize,
        /// Which requantization.
        side: JointIoSide,
        /// Its multiplier.
        mult: i32,
        /// Whether the bounds give the dimension a zero range.
        zero_range: bool,
    },
    /// A joint bound is not finite, or `min > max`.
    BadBounds {
        /// Joint index.
        joint: usize,
        /// Its minimum.
        min: f32,
        /// Its maximum.
        max: f32,
    },
    /// More tensors than [`cap::MAX_TENSORS`].
    TooManyTensors {
        /// The count field.
        count: u16,
        /// The capacity.
        max: usize,
    },
    /// More activation entries than there are [`Act`]s.
    TooManyActs {
        /// The count field.
        count: u16,
        /// The number of activation points.
        max: usize,
    },
    /// The tables do not fit before the CRC trailer.
    TablesOverflow {
        /// Where the tables end.
        tables_end: usize,
        /// Where the payload region ends (the CRC starts).
        limit: usize,
    },
    /// `payload_offset` is not the tables' end rounded up to 16.
    BadPayloadOffset {
        /// Required value.
        expected: usize,
        /// The field.
        found: u32,
    },
    /// A tensor entry names no [`Param`].
    UnknownParam {
        /// Entry index in the table.
        entry: usize,
        /// The index found.
        index: u16,
    },
    /// A tensor entry's kind byte names no [`Kind`].
    UnknownKind {
        /// The parameter.
        param: Param,
        /// The byte.
        found: u8,
    },
    /// A tensor the config's variant does not use.
    UnexpectedTensor {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
    },
    /// The same `(param, kind)` twice.
    DuplicateTensor {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
    },
    /// Unknown dtype byte, or one the kind does not allow.
    BadDtype {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// The byte.
        found: u8,
    },
    /// Rank above [`MAX_RANK`].
    BadRank {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// The rank found.
        rank: u8,
    },
    /// The shape differs from the one the config implies.
    ShapeMismatch {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// What the config implies.
        expected: Shape,
        /// What the entry says.
        found: Shape,
    },
    /// `byte_len` differs from `numel × dtype size`.
    BadByteLen {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// Required length.
        expected: usize,
        /// The field.
        found: u32,
    },
    /// Data offset not a multiple of [`layout::ALIGN`].
    Misaligned {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// The offset.
        offset: u32,
    },
    /// Data outside the payload region.
    OutOfBounds {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// The offset.
        offset: u32,
        /// The byte length.
        len: u32,
        /// Payload start.
        start: usize,
        /// Payload end (the CRC trailer's offset).
        end: usize,
    },
    /// A padding byte is not zero: between the tables and the payload,
    /// between two tensors' data, or after the last tensor before the CRC.
    NonZeroPadding {
        /// Offset of the byte from the blob start.
        offset: usize,
        /// Its value.
        found: u8,
    },
    /// Data starts before the previous entry's data end (tensors are stored
    /// in table order, without overlap).
    Overlap {
        /// The parameter.
        param: Param,
        /// Its kind.
        kind: Kind,
        /// The offset.
        offset: u32,
        /// Where the previous tensor ends.
        prev_end: usize,
    },
    /// A scale that is not finite and ≥ 0.
    BadScale {
        /// Whose.
        owner: QuantOwner,
        /// The scale.
        scale: f32,
    },
    /// A zero point outside its dtype's range.
    BadZeroPoint {
        /// Whose.
        owner: QuantOwner,
        /// The zero point.
        zero_point: i32,
    },
    /// A requantization refused by [`Requant::new_checked`].
    BadRequant {
        /// Whose.
        owner: QuantOwner,
        /// Multiplier.
        mult: i32,
        /// Shift.
        shift: i8,
    },
    /// One channel of a per-channel requantization is invalid.
    BadChannelRequant {
        /// The parameter.
        param: Param,
        /// The channel.
        channel: usize,
        /// Its multiplier.
        mult: i32,
        /// Its shift.
        shift: i8,
    },
    /// A tensor the variant needs is absent (or half of a per-channel pair).
    MissingTensor {
        /// The parameter.
        param: Param,
        /// The kind missing.
        kind: Kind,
    },
    /// An activation entry names no [`Act`].
    UnknownAct {
        /// Entry index in the activation table.
        entry: usize,
        /// The id found.
        index: u16,
    },
    /// The same activation twice.
    DuplicateAct {
        /// The point.
        act: Act,
    },
    /// An activation dtype byte that names no [`DType`].
    BadActDtype {
        /// The point.
        act: Act,
        /// The byte.
        found: u8,
    },
}

struct Dims<'s>(&'s Shape);

impl fmt::Display for Dims<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("[")?;
        let n = (self.0.rank as usize).min(MAX_RANK);
        for (i, d) in self.0.dims.iter().take(n).enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

/// An f32 in a message without core's float formatting (whose digit
/// generation keeps panic paths in the firmware): `NaN`, `inf`, `-inf`, or
/// the value truncated to six decimals when its magnitude is below 2^31
/// (otherwise its bits in hex). Integer arithmetic only.
pub struct F32Text(pub f32);

impl fmt::Display for F32Text {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let bits = self.0.to_bits();
        let sign = if bits >> 31 == 1 { "-" } else { "" };
        let e = (bits >> 23) & 0xff;
        let frac_bits = bits & 0x7f_ffff;
        if e == 0xff {
            return f.write_str(match (frac_bits, sign) {
                (0, "") => "inf",
                (0, _) => "-inf",
                _ => "NaN",
            });
        }
        // |x| = m·2^exp, m < 2^24.
        let m = (frac_bits | if e == 0 { 0 } else { 1 << 23 }) as u128;
        let exp = e.max(1) as i32 - 150;
        if exp > 7 {
            return write!(f, "{sign}(f32 bits {bits:#010x})");
        }
        let (int, micro) = if exp >= 0 {
            (m << exp, 0)
        } else if -exp < 100 {
            let sh = (-exp) as u32;
            (m >> sh, ((m & ((1 << sh) - 1)) * 1_000_000) >> sh)
        } else {
            (0, 0)
        };
        write!(f, "{sign}{int}.{micro:06}")
    }
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use BlobError::*;
        const REBUILD: &str = "rebuild it with `a3 quantize`";
        match *self {
            Truncated { needed, len } => write!(
                f,
                "blob is truncated: it needs {needed} bytes but only {len} are there; re-copy or re-flash the whole file"
            ),
            BadMagic { found } => write!(
                f,
                "not a model blob: it starts with \"{}\" ({found:02x?}), not \"A3RB\"; pass a file written by `a3 quantize`",
                found.escape_ascii()
            ),
            UnsupportedVersion { found, supported } => write!(
                f,
                "blob format version {found} is not supported (this runtime reads only version {supported}); re-run `a3 quantize` from the same source tree to rebuild the blob{}",
                if found < supported { " (older blobs lack the joint I/O table)" } else { "" }
            ),
            UnknownFlags { found } => write!(f, "blob sets flags {found:#06x}, which format v3 does not define; {REBUILD}"),
            BadTotalLen { found } => write!(
                f,
                "blob header says total length {found}, which is below the {} byte minimum or not a multiple of 4; the file is corrupt",
                layout::MIN_LEN
            ),
            CrcMismatch { stored, computed } => write!(
                f,
                "blob CRC mismatch (stored {stored:#010x}, computed {computed:#010x}): the bytes were corrupted; re-copy or re-flash it"
            ),
            MisalignedBuffer { addr_mod } => write!(
                f,
                "blob buffer starts {addr_mod} bytes past a 16-byte boundary; place it at a 16-byte aligned address (flash images are, host code must copy into an aligned buffer)"
            ),
            ReservedNonZero { offset } => write!(f, "reserved byte at offset {offset} is not zero; {REBUILD}"),
            BadVariant { found } => write!(f, "variant code {found} names no model variant; {REBUILD}"),
            Config(e) => match e {
                ConfigError::Dimension { field, value, max } => write!(
                    f,
                    "model config `{field}` = {value} does not fit this runtime (allowed 1..={max}); shrink the model or raise `config::cap`"
                ),
                ConfigError::HeadSplit => write!(f, "model config `d_td` is not a multiple of `heads`; fix the config and retrain"),
                ConfigError::Temperature => write!(f, "model config temperatures must be finite and positive; fix the config"),
            },
            BadJointIo { dim, side, mult, shift } => write!(
                f,
                "joint I/O entry of dimension {dim} has an invalid {} requantization: mult {mult} shift {shift} (mult must be 0 or in [2^30, 2^31), shift in [{}, {}]); {REBUILD}",
                side.name(),
                Requant::MIN_SHIFT,
                Requant::MAX_SHIFT
            ),
            JointIoOffset { dim, side, found, expected } => write!(
                f,
                "joint I/O entry of dimension {dim} has {} offset {found}, but the bounds' minimum is {expected} raw units; the table and the bounds disagree, {REBUILD}",
                side.name()
            ),
            JointIoRange { dim, side, mult, zero_range } => write!(
                f,
                "joint I/O entry of dimension {dim} has {} multiplier {mult}, but the bounds give it a {} range; the table and the bounds disagree, {REBUILD}",
                side.name(),
                if zero_range { "zero" } else { "non-zero" }
            ),
            BadBounds { joint, min, max } => write!(
                f,
                "joint {joint} bounds [{}, {}] are not finite with min <= max; recompute them from the training set",
                F32Text(min),
                F32Text(max)
            ),
            TooManyTensors { count, max } => write!(f, "blob has {count} tensors, more than the runtime's capacity of {max}"),
            TooManyActs { count, max } => write!(f, "blob has {count} activation entries, but only {max} activation points exist"),
            TablesOverflow { tables_end, limit } => write!(
                f,
                "blob tables end at byte {tables_end}, past the payload limit {limit}; the counts or the length are corrupt"
            ),
            BadPayloadOffset { expected, found } => {
                write!(f, "payload offset is {found}, expected {expected} (tables end rounded up to 16); {REBUILD}")
            }
            UnknownParam { entry, index } => write!(
                f,
                "tensor entry {entry} names parameter index {index}, which this runtime does not know ({N_PARAMS} parameters); {REBUILD}"
            ),
            UnknownKind { param, found } => write!(f, "tensor {} has unknown kind code {found}; {REBUILD}", param.name()),
            UnexpectedTensor { param, kind } => write!(
                f,
                "tensor {} ({}) is not used by this model variant; quantize with the matching --variant",
                param.name(),
                kind.name()
            ),
            DuplicateTensor { param, kind } => write!(f, "tensor {} ({}) appears twice; {REBUILD}", param.name(), kind.name()),
            BadDtype { param, kind, found } => write!(
                f,
                "tensor {} ({}) has dtype code {found}, which is unknown or not allowed for this kind; {REBUILD}",
                param.name(),
                kind.name()
            ),
            BadRank { param, kind, rank } => write!(
                f,
                "tensor {} ({}) has rank {rank}, above the maximum {MAX_RANK}; {REBUILD}",
                param.name(),
                kind.name()
            ),
            ShapeMismatch { param, kind, ref expected, ref found } => write!(
                f,
                "tensor {} ({}) has shape {}, but the config implies {}; the blob and its config disagree, {REBUILD}",
                param.name(),
                kind.name(),
                Dims(found),
                Dims(expected)
            ),
            BadByteLen { param, kind, expected, found } => write!(
                f,
                "tensor {} ({}) claims {found} bytes, but its shape and dtype need {expected}; {REBUILD}",
                param.name(),
                kind.name()
            ),
            Misaligned { param, kind, offset } => write!(
                f,
                "tensor {} ({}) starts at offset {offset}, not a multiple of {}; {REBUILD}",
                param.name(),
                kind.name(),
                layout::ALIGN
            ),
            OutOfBounds { param, kind, offset, len, start, end } => write!(
                f,
                "tensor {} ({}) occupies bytes {offset}..{offset}+{len}, outside the payload {start}..{end}; {REBUILD}",
                param.name(),
                kind.name()
            ),
            NonZeroPadding { offset, found } => write!(
                f,
                "padding byte at offset {offset} is {found:#04x}, not zero (the bytes between the tables, the tensors and the CRC are zero); {REBUILD}"
            ),
            Overlap { param, kind, offset, prev_end } => write!(
                f,
                "tensor {} ({}) starts at {offset}, before the previous tensor ends at {prev_end}; {REBUILD}",
                param.name(),
                kind.name()
            ),
            BadScale { owner, scale } => write!(f, "{owner} has scale {}, which is not finite and >= 0; {REBUILD}", F32Text(scale)),
            BadZeroPoint { owner, zero_point } => {
                write!(f, "{owner} has zero point {zero_point}, outside its dtype's range; {REBUILD}")
            }
            BadRequant { owner, mult, shift } => write!(
                f,
                "{owner} has requantization mult {mult} shift {shift}: mult must be 0 or in [2^30, 2^31), shift in [{}, {}]; {REBUILD}",
                Requant::MIN_SHIFT,
                Requant::MAX_SHIFT
            ),
            BadChannelRequant { param, channel, mult, shift } => write!(
                f,
                "tensor {} channel {channel} has requantization mult {mult} shift {shift}, which is invalid; {REBUILD}",
                param.name()
            ),
            MissingTensor { param, kind } => write!(
                f,
                "tensor {} ({}) is missing but this model variant needs it; quantize with the matching --variant",
                param.name(),
                kind.name()
            ),
            UnknownAct { entry, index } => write!(
                f,
                "activation entry {entry} names id {index}, which this runtime does not know ({N_ACTS} points); {REBUILD}"
            ),
            DuplicateAct { act } => write!(f, "activation {} appears twice; {REBUILD}", act.name()),
            BadActDtype { act, found } => write!(f, "activation {} has unknown dtype code {found}; {REBUILD}", act.name()),
        }
    }
}

impl From<ConfigError> for BlobError {
    fn from(e: ConfigError) -> Self {
        BlobError::Config(e)
    }
}
