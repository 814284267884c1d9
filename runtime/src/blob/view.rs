//! The checked blob's accessors: its bytes, identity, config and the tensors and
//! activation entries it holds (the validation is `Blob::parse`, in `mod.rs`).
use super::*;

impl<'a> Blob<'a> {
    /// Exactly the blob's bytes (`total_len` of them).
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Total length in bytes, CRC included.
    pub fn total_len(&self) -> usize {
        self.bytes.len()
    }

    /// The stored (and verified) CRC-32.
    pub fn crc(&self) -> u32 {
        let at = self.bytes.len().saturating_sub(layout::CRC_LEN);
        Rd(self.bytes).u32(at).unwrap_or(0)
    }

    /// Offset where tensor data begin.
    pub fn payload_offset(&self) -> usize {
        layout::align_up(
            layout::tables_end(self.tensor_count as usize, self.act_count as usize),
            layout::ALIGN,
        )
        .unwrap_or(0)
    }

    /// The model config (validated against the compiled capacities).
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Joint normalisation bounds (finite, `min ≤ max`).
    pub fn bounds(&self) -> &JointBounds {
        &self.bounds
    }

    /// The control-path recipe options (blind ticks, held first frame).
    pub fn recipe(&self) -> Recipe {
        self.recipe
    }

    /// The joint I/O table: entry `d` maps raw joint dimension `d` to the
    /// model's Q14 input and its prediction back (requants validated).
    pub fn joint_io(&self) -> &[JointIo; cap::JOINTS] {
        &self.joint_io
    }

    /// Number of tensor-table entries.
    pub fn tensor_count(&self) -> usize {
        self.tensor_count as usize
    }

    /// Number of activation-table entries.
    pub fn act_count(&self) -> usize {
        self.act_count as usize
    }

    /// Tensor-table entry `i`, decoded (already validated by `parse`).
    pub(super) fn entry(&self, i: usize) -> Option<Tensor<'a>> {
        let e = raw_entry(Rd(self.bytes), i).ok()?;
        let param = Param::from_index(e.param)?;
        let kind = Kind::from_u8(e.kind)?;
        let dtype = DType::from_u8(e.dtype)?;
        let start = e.offset as usize;
        let raw = self
            .bytes
            .get(start..start.checked_add(e.byte_len as usize)?)?;
        let data = match dtype {
            DType::I8 => Data::I8(bytemuck::try_cast_slice(raw).ok()?),
            DType::I16 => Data::I16(bytemuck::try_cast_slice(raw).ok()?),
            DType::I32 => Data::I32(bytemuck::try_cast_slice(raw).ok()?),
        };
        Some(Tensor {
            param,
            kind,
            shape: Shape {
                rank: e.rank,
                dims: e.dims,
            },
            offset: e.offset,
            quant: Quant {
                scale: e.scale,
                zero_point: e.zero_point,
                requant: Requant::new_checked(e.mult, e.shift)?,
            },
            data,
        })
    }

    /// The `(param, kind)` tensor. After a successful parse this is `Some`
    /// for `Kind::Values` of every parameter `param.used_by(config)`, and
    /// `None` for parameters the variant does not use; the per-channel kinds
    /// are present or absent together.
    pub fn tensor(&self, param: Param, kind: Kind) -> Option<Tensor<'a>> {
        let i = *self.index.get(param as usize)?.get(kind as usize)?;
        if i == NONE {
            return None;
        }
        self.entry(i as usize)
    }

    /// The tensor's elements if it is present and stored as i8.
    pub fn tensor_i8(&self, param: Param, kind: Kind) -> Option<&'a [i8]> {
        match self.tensor(param, kind)?.data {
            Data::I8(d) => Some(d),
            _ => None,
        }
    }

    /// The tensor's elements if it is present and stored as i16.
    pub fn tensor_i16(&self, param: Param, kind: Kind) -> Option<&'a [i16]> {
        match self.tensor(param, kind)?.data {
            Data::I16(d) => Some(d),
            _ => None,
        }
    }

    /// The tensor's elements if it is present and stored as i32.
    pub fn tensor_i32(&self, param: Param, kind: Kind) -> Option<&'a [i32]> {
        match self.tensor(param, kind)?.data {
            Data::I32(d) => Some(d),
            _ => None,
        }
    }

    /// The per-output-channel requantization of `param`, if the blob has one.
    pub fn channel_requant(&self, param: Param) -> Option<ChannelRequant<'a>> {
        Some(ChannelRequant {
            mult: self.tensor_i32(param, Kind::ChannelMult)?,
            shift: self.tensor_i8(param, Kind::ChannelShift)?,
        })
    }

    /// Every tensor, in table (= payload) order.
    pub fn tensors(&self) -> impl Iterator<Item = Tensor<'a>> + '_ {
        (0..self.tensor_count as usize).filter_map(|i| self.entry(i))
    }

    /// The quantization of activation point `act`, if the blob has it. The
    /// runtime's plan checks once, at boot, that the points it uses exist.
    pub fn act(&self, act: Act) -> Option<ActQuant> {
        let i = *self.act_index.get(act as usize)?;
        if i == NONE {
            return None;
        }
        self.act_entry(i as usize)
    }

    pub(super) fn act_entry(&self, i: usize) -> Option<ActQuant> {
        let r = Rd(self.bytes);
        let a = layout::HEADER_LEN
            + self.tensor_count as usize * layout::ENTRY_LEN
            + i * layout::ACT_ENTRY_LEN;
        Some(ActQuant {
            act: Act::from_index(r.u16(a + layout::act::ACT).ok()?)?,
            dtype: DType::from_u8(r.u8(a + layout::act::DTYPE).ok()?)?,
            quant: Quant {
                scale: r.f32(a + layout::act::SCALE).ok()?,
                zero_point: r.i32(a + layout::act::ZERO_POINT).ok()?,
                requant: Requant::new_checked(
                    r.i32(a + layout::act::MULT).ok()?,
                    r.i8(a + layout::act::SHIFT).ok()?,
                )?,
            },
        })
    }

    /// Every activation entry, in table order.
    pub fn acts(&self) -> impl Iterator<Item = ActQuant> + '_ {
        (0..self.act_count as usize).filter_map(|i| self.act_entry(i))
    }
}
