//! Model blob writer (format v3): the `std` side of `a3rnn_runtime::blob`.
//!
//! The layout has one definition, the runtime's [`blob::write_into`]; this
//! module only sizes the `Vec`, derives every shape from the config (so a
//! caller cannot write a shape the runtime would refuse), and parses what it
//! wrote with the runtime's own [`Blob::parse`] before handing it out — a
//! blob this returns is one the controller will accept.
use a3rnn_runtime::blob::{
    self, ActRepr, Blob, BlobError, BlobRepr, Data, JointIo, Kind, Quant, TensorRepr, WriteError,
};
use a3rnn_runtime::config::{cap, JointBounds, ModelConfig};
use a3rnn_runtime::params::Param;
use std::path::Path;

/// Owned tensor elements, in the dtype the quantizer chose.
#[derive(Clone, Debug, PartialEq)]
pub enum TensorData {
    /// int8 elements.
    I8(Vec<i8>),
    /// int16 elements.
    I16(Vec<i16>),
    /// int32 elements.
    I32(Vec<i32>),
}

impl TensorData {
    /// Borrow as the runtime's [`Data`].
    pub fn as_data(&self) -> Data<'_> {
        match self {
            TensorData::I8(v) => Data::I8(v),
            TensorData::I16(v) => Data::I16(v),
            TensorData::I32(v) => Data::I32(v),
        }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.as_data().len()
    }

    /// True if there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// One tensor to store: identity, per-tensor quantization, elements
/// (row-major, in the parameter's [`Param::shape`] under the config).
#[derive(Clone, Debug, PartialEq)]
pub struct HostTensor {
    /// Which parameter.
    pub param: Param,
    /// Which part of it.
    pub kind: Kind,
    /// Per-tensor quantization parameters.
    pub quant: Quant,
    /// The elements.
    pub data: TensorData,
}

/// Everything a blob holds, owned.
#[derive(Clone, Debug, PartialEq)]
pub struct BlobSpec {
    /// The model config.
    pub config: ModelConfig,
    /// Joint normalisation bounds from the training set.
    pub bounds: JointBounds,
    /// Integer joint I/O maps (raw units ↔ Q14), entry `d` for dimension `d`;
    /// normally [`JointIo::table_from_bounds`] of `bounds` and the
    /// `PredJoints` scale.
    pub joint_io: [JointIo; cap::JOINTS],
    /// Control-path recipe options (blind ticks, held first frame).
    pub recipe: blob::Recipe,
    /// Tensors, in the order their data are laid out.
    pub tensors: Vec<HostTensor>,
    /// Activation-point quantization.
    pub acts: Vec<ActRepr>,
}

/// Why a blob could not be written.
#[derive(Debug, thiserror::Error)]
pub enum BlobWriteError {
    /// The element count does not match the shape the config implies.
    #[error("tensor {name} ({kind}) has {found} elements, but its shape {shape:?} under this config needs {expected}")]
    ElementCount {
        /// Checkpoint name.
        name: &'static str,
        /// Kind name.
        kind: &'static str,
        /// Shape dims.
        shape: Vec<u32>,
        /// Elements the shape needs.
        expected: usize,
        /// Elements given.
        found: usize,
    },
    /// The layout itself failed (counts or size beyond the format's fields).
    #[error("cannot lay out the blob: {0}")]
    Layout(WriteError),
    /// The written blob is not one the runtime accepts (missing tensor, bad
    /// quantization parameter, config beyond capacity, …).
    #[error("the runtime would refuse this blob: {0}")]
    Invalid(BlobError),
}

/// Lay `spec` out as a format v3 blob and check the runtime accepts it.
pub fn write_blob(spec: &BlobSpec) -> Result<Vec<u8>, BlobWriteError> {
    let mut reprs = Vec::with_capacity(spec.tensors.len());
    for t in &spec.tensors {
        let shape = t.kind.expected_shape(t.param, &spec.config);
        if t.data.len() != shape.numel() {
            return Err(BlobWriteError::ElementCount {
                name: t.param.name(),
                kind: t.kind.name(),
                shape: shape.dims().to_vec(),
                expected: shape.numel(),
                found: t.data.len(),
            });
        }
        reprs.push(TensorRepr {
            param: t.param,
            kind: t.kind,
            shape,
            quant: t.quant,
            data: t.data.as_data(),
        });
    }
    let repr = BlobRepr {
        config: spec.config,
        bounds: spec.bounds,
        joint_io: spec.joint_io,
        recipe: spec.recipe,
        tensors: &reprs,
        acts: &spec.acts,
    };
    let len = blob::encoded_len(&repr).map_err(BlobWriteError::Layout)?;
    let mut out = vec![0u8; len];
    blob::write_into(&repr, &mut out).map_err(BlobWriteError::Layout)?;
    AlignedBlob::from_bytes(&out)
        .parse()
        .map_err(BlobWriteError::Invalid)?;
    Ok(out)
}

/// Blob bytes in a 16-byte aligned heap buffer, as [`Blob::parse`] requires
/// (a `Vec<u8>` read from a file has no alignment guarantee).
#[derive(Clone, Debug)]
pub struct AlignedBlob {
    words: Vec<u128>,
    len: usize,
}

const _: () = assert!(std::mem::align_of::<u128>() >= blob::layout::ALIGN);

impl AlignedBlob {
    /// Copy `bytes` into an aligned buffer.
    pub fn from_bytes(bytes: &[u8]) -> AlignedBlob {
        let mut words = vec![0u128; bytes.len().div_ceil(16)];
        bytemuck::cast_slice_mut::<u128, u8>(&mut words)[..bytes.len()].copy_from_slice(bytes);
        AlignedBlob {
            words,
            len: bytes.len(),
        }
    }

    /// Read a blob file into an aligned buffer.
    pub fn read(path: &Path) -> std::io::Result<AlignedBlob> {
        Ok(AlignedBlob::from_bytes(&std::fs::read(path)?))
    }

    /// The bytes.
    pub fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u128, u8>(&self.words)[..self.len]
    }

    /// Validate with the runtime's parser.
    pub fn parse(&self) -> Result<Blob<'_>, BlobError> {
        Blob::parse(self.bytes())
    }
}

/// A deterministic blob spec with every tensor `config` uses, filled with
/// pseudo-random values: i8 matrices, i16 recurrent matrices, i32 vectors and
/// one per-channel requantization pair, and the joint I/O table of its bounds
/// for Q14 predictions. For tests of the writer, `a3 inspect`
/// and the firmware's boot path; it is not a trained model.
pub fn synthetic_spec(config: ModelConfig, seed: u64) -> BlobSpec {
    use a3rnn_runtime::blob::{Act, DType};
    use a3rnn_runtime::fixed::Requant;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    let mut rng = SmallRng::seed_from_u64(seed);
    let q = |scale: f32, zero_point: i32, real: f64| Quant {
        scale,
        zero_point,
        requant: Requant::from_f64(real).expect("valid scale"),
    };
    let mut tensors = Vec::new();
    for &p in Param::ALL.iter().filter(|p| p.used_by(&config)) {
        let s = p.shape(&config);
        let n = s.numel();
        let data = if s.rank == 1 {
            TensorData::I32((0..n).map(|_| rng.gen_range(-1000..1000)).collect())
        } else if p.name().ends_with("weight_hh") {
            TensorData::I16((0..n).map(|_| rng.gen()).collect())
        } else {
            TensorData::I8((0..n).map(|_| rng.gen()).collect())
        };
        tensors.push(HostTensor {
            param: p,
            kind: Kind::Values,
            quant: q(0.02, 0, 0.125),
            data,
        });
        if p == Param::Trunk2W {
            let rq: Vec<Requant> = (0..s.dims[0])
                .map(|c| Requant::from_f64(1e-3 * f64::from(c + 1)).expect("valid scale"))
                .collect();
            tensors.push(HostTensor {
                param: p,
                kind: Kind::ChannelMult,
                quant: Quant::default(),
                data: TensorData::I32(rq.iter().map(|r| r.mult).collect()),
            });
            tensors.push(HostTensor {
                param: p,
                kind: Kind::ChannelShift,
                quant: Quant::default(),
                data: TensorData::I8(rq.iter().map(|r| r.shift).collect()),
            });
        }
    }
    let mut bounds = JointBounds {
        min: [0.0; cap::JOINTS],
        max: [0.0; cap::JOINTS],
    };
    for j in 0..cap::JOINTS {
        bounds.min[j] = -2.0 + 0.125 * j as f32;
        bounds.max[j] = 1.5 + 0.25 * j as f32;
    }
    let joint_io = JointIo::table_from_bounds(&bounds, 1.0 / 16384.0).expect("valid bounds");
    BlobSpec {
        config,
        bounds,
        joint_io,
        recipe: blob::Recipe::default(),
        tensors,
        acts: vec![
            ActRepr {
                act: Act::Image,
                dtype: DType::I8,
                quant: q(1.0 / 255.0, -128, 0.5),
            },
            ActRepr {
                act: Act::TdMap,
                dtype: DType::I16,
                quant: q(1.0 / 32768.0, 0, 0.75),
            },
        ],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_runtime::config::Variant;

    fn check_round_trip(spec: &BlobSpec) {
        let bytes = write_blob(spec).unwrap();
        let a = AlignedBlob::from_bytes(&bytes);
        let blob = a.parse().unwrap();
        assert_eq!(*blob.config(), spec.config);
        assert_eq!(*blob.bounds(), spec.bounds);
        assert_eq!(*blob.joint_io(), spec.joint_io);
        assert_eq!(blob.total_len(), bytes.len());
        assert_eq!(blob.tensor_count(), spec.tensors.len());
        for (t, got) in spec.tensors.iter().zip(blob.tensors()) {
            assert_eq!((got.param, got.kind, got.quant), (t.param, t.kind, t.quant));
            assert_eq!(got.shape, t.kind.expected_shape(t.param, &spec.config));
            assert_eq!(got.data, t.data.as_data(), "{}", t.param.name());
            // And by lookup, not just in table order.
            assert_eq!(blob.tensor(t.param, t.kind).unwrap().data, t.data.as_data());
        }
        for a in &spec.acts {
            let got = blob.act(a.act).unwrap();
            assert_eq!((got.dtype, got.quant), (a.dtype, a.quant));
        }
    }

    #[test]
    fn blob_round_trip_at_full_default_size_for_every_variant() {
        for v in Variant::ALL {
            let cfg = ModelConfig {
                variant: v,
                ..ModelConfig::default()
            };
            check_round_trip(&synthetic_spec(cfg, 11));
        }
    }

    #[test]
    fn blob_writer_output_is_deterministic() {
        let spec = synthetic_spec(ModelConfig::default(), 5);
        assert_eq!(write_blob(&spec).unwrap(), write_blob(&spec).unwrap());
    }

    #[test]
    fn blob_writer_refuses_a_wrong_element_count_by_name() {
        let mut spec = synthetic_spec(ModelConfig::default(), 1);
        spec.tensors[0].data = TensorData::I8(vec![0; 5]);
        let e = write_blob(&spec).unwrap_err();
        assert!(
            matches!(
                e,
                BlobWriteError::ElementCount {
                    expected: 432,
                    found: 5,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("cnn.trunk1.weight"));
    }

    #[test]
    fn blob_writer_refuses_what_the_runtime_would_refuse() {
        let mut spec = synthetic_spec(ModelConfig::default(), 1);
        spec.tensors.retain(|t| t.param != Param::HeadJW);
        match write_blob(&spec) {
            Err(BlobWriteError::Invalid(BlobError::MissingTensor { param, kind })) => {
                assert_eq!((param, kind), (Param::HeadJW, Kind::Values));
            }
            other => panic!("{other:?}"),
        }
        let mut spec = synthetic_spec(ModelConfig::default(), 1);
        spec.joint_io[6].out_rq.shift = 31;
        match write_blob(&spec) {
            Err(BlobWriteError::Invalid(BlobError::BadJointIo { dim, side, .. })) => {
                assert_eq!((dim, side), (6, a3rnn_runtime::blob::JointIoSide::Output));
            }
            other => panic!("{other:?}"),
        }
        let mut spec = synthetic_spec(ModelConfig::default(), 1);
        spec.tensors[3].quant.requant.mult = 7;
        assert!(matches!(
            write_blob(&spec),
            Err(BlobWriteError::Invalid(BlobError::BadRequant {
                mult: 7,
                ..
            }))
        ));
    }

    #[test]
    fn blob_aligned_copy_is_aligned() {
        let a = AlignedBlob::from_bytes(&[1, 2, 3]);
        assert_eq!(a.bytes(), &[1, 2, 3]);
        assert_eq!(a.bytes().as_ptr() as usize % blob::layout::ALIGN, 0);
    }
}
