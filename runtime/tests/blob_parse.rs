//! Model blob format v3: round trip, refusal of every corruption with its own
//! error, and `Blob::parse` never panicking on arbitrary bytes.
use a3rnn_runtime::blob::layout::{self, entry as ent, hdr};
use a3rnn_runtime::blob::{
    encoded_len, write_into, Act, ActRepr, Blob, BlobError, BlobRepr, DType, Data, JointIo,
    JointIoSide, Kind, Quant, QuantOwner, TensorRepr, CRC,
};

use a3rnn_runtime::config::{cap, ConfigError, JointBounds, ModelConfig, Variant};
use a3rnn_runtime::fixed::Requant;
use a3rnn_runtime::params::{Param, Shape};
use a3rnn_runtime::units::joint_to_raw;
use proptest::prelude::*;
use rand::{rngs::SmallRng, Rng, SeedableRng};

/// A byte buffer whose first byte is 16-byte aligned, as flash images are.
#[derive(Clone)]
struct Aligned {
    words: Vec<u128>,
    len: usize,
}

impl Aligned {
    fn zeroed(len: usize) -> Self {
        Aligned {
            words: vec![0; len.div_ceil(16)],
            len,
        }
    }
    fn from_bytes(b: &[u8]) -> Self {
        let mut a = Aligned::zeroed(b.len());
        a.bytes_mut().copy_from_slice(b);
        a
    }
    fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u128, u8>(&self.words)[..self.len]
    }
    fn bytes_mut(&mut self) -> &mut [u8] {
        &mut bytemuck::cast_slice_mut::<u128, u8>(&mut self.words)[..self.len]
    }
    fn parse(&self) -> Result<Blob<'_>, BlobError> {
        Blob::parse(self.bytes())
    }
}

#[derive(Clone, Debug, PartialEq)]
enum Owned {
    I8(Vec<i8>),
    I16(Vec<i16>),
    I32(Vec<i32>),
}

impl Owned {
    fn data(&self) -> Data<'_> {
        match self {
            Owned::I8(v) => Data::I8(v),
            Owned::I16(v) => Data::I16(v),
            Owned::I32(v) => Data::I32(v),
        }
    }
}

struct Fixture {
    cfg: ModelConfig,
    bounds: JointBounds,
    joint_io: [JointIo; cap::JOINTS],
    tensors: Vec<(Param, Kind, Shape, Quant, Owned)>,
    acts: Vec<ActRepr>,
}

/// A config small enough that a whole blob is a few KB.
fn tiny_config(variant: Variant) -> ModelConfig {
    ModelConfig {
        variant,
        img: 8,
        trunk1: 2,
        trunk2: 2,
        n_bu: 2,
        d_td: 4,
        n_td: 1,
        heads: 1,
        ffn: 4,
        query_hidden: 4,
        lstm_hidden: 2,
        shared_hidden: 2,
        joints: 8,
        tau_bu: 0.01,
        tau_td: 0.5,
    }
}

fn quant(scale: f32, zero_point: i32, real: f64) -> Quant {
    Quant {
        scale,
        zero_point,
        requant: Requant::from_f64(real).unwrap(),
    }
}

/// Channels that get a per-channel requantization pair in the fixture.
const PER_CHANNEL: [Param; 2] = [Param::Trunk1W, Param::LstmJWih];

impl Fixture {
    /// Every parameter `variant` uses, with dtypes of all three kinds: matrices
    /// i8, recurrent matrices i16, vectors i32; two per-channel pairs; three
    /// activation points.
    fn tiny(variant: Variant, seed: u64) -> Fixture {
        let cfg = tiny_config(variant);
        let mut rng = SmallRng::seed_from_u64(seed);
        let mut tensors = Vec::new();
        for &p in Param::ALL.iter().filter(|p| p.used_by(&cfg)) {
            let shape = Kind::Values.expected_shape(p, &cfg);
            let n = shape.numel();
            let data = if shape.rank == 1 {
                Owned::I32((0..n).map(|_| rng.gen()).collect())
            } else if p.name().ends_with("weight_hh") {
                Owned::I16((0..n).map(|_| rng.gen()).collect())
            } else {
                Owned::I8((0..n).map(|_| rng.gen()).collect())
            };
            tensors.push((p, Kind::Values, shape, quant(0.01, 0, 0.25), data));
            if PER_CHANNEL.contains(&p) {
                let ch = shape.dims[0] as usize;
                let rq: Vec<Requant> = (0..ch)
                    .map(|c| Requant::from_f64(1e-3 * (c + 1) as f64).unwrap())
                    .collect();
                let cs = Kind::ChannelMult.expected_shape(p, &cfg);
                tensors.push((
                    p,
                    Kind::ChannelMult,
                    cs,
                    Quant::default(),
                    Owned::I32(rq.iter().map(|r| r.mult).collect()),
                ));
                tensors.push((
                    p,
                    Kind::ChannelShift,
                    cs,
                    Quant::default(),
                    Owned::I8(rq.iter().map(|r| r.shift).collect()),
                ));
            }
        }
        let acts = vec![
            ActRepr {
                act: Act::Image,
                dtype: DType::I8,
                quant: quant(1.0 / 255.0, -128, 0.5),
            },
            ActRepr {
                act: Act::Joints,
                dtype: DType::I16,
                quant: quant(1.0 / 32767.0, 0, 1.0),
            },
            ActRepr {
                act: Act::PredJoints,
                dtype: DType::I16,
                quant: quant(1.0 / 32767.0, 0, 0.75),
            },
        ];
        let mut bounds = JointBounds {
            min: [0.0; cap::JOINTS],
            max: [0.0; cap::JOINTS],
        };
        for j in 0..cap::JOINTS {
            bounds.min[j] = -1.5 + j as f32 * 0.1;
            bounds.max[j] = 2.0 + j as f32 * 0.25;
        }
        // Q14 predictions: one PredJoints step is 2^-14 of the range.
        let joint_io = JointIo::table_from_bounds(&bounds, 1.0 / 16384.0).unwrap();
        Fixture {
            cfg,
            bounds,
            joint_io,
            tensors,
            acts,
        }
    }

    fn write(&self) -> Aligned {
        let reprs: Vec<TensorRepr<'_>> = self
            .tensors
            .iter()
            .map(|(param, kind, shape, quant, d)| TensorRepr {
                param: *param,
                kind: *kind,
                shape: *shape,
                quant: *quant,
                data: d.data(),
            })
            .collect();
        let repr = BlobRepr {
            config: self.cfg,
            bounds: self.bounds,
            joint_io: self.joint_io,
            recipe: Default::default(),
            tensors: &reprs,
            acts: &self.acts,
        };
        let mut out = Aligned::zeroed(encoded_len(&repr).unwrap());
        let n = write_into(&repr, out.bytes_mut()).unwrap();
        assert_eq!(n, out.len);
        out
    }

    fn position(&self, param: Param, kind: Kind) -> usize {
        self.tensors
            .iter()
            .position(|t| t.0 == param && t.1 == kind)
            .unwrap()
    }
}

/// Q14 predictions: one PredJoints step is 2^-14 of the range.
const Q14: f64 = 1.0 / 16384.0;

fn valid() -> (Fixture, Aligned) {
    let f = Fixture::tiny(Variant::A3rnn, 1);
    let b = f.write();
    (f, b)
}

/// Recompute the CRC after a deliberate corruption, so the structural check
/// behind it is what refuses the blob.
fn recrc(b: &mut [u8]) {
    let n = b.len();
    let c = CRC.checksum(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&c.to_le_bytes());
}

fn patch(blob: &Aligned, at: usize, bytes: &[u8]) -> Aligned {
    let mut b = blob.clone();
    b.bytes_mut()[at..at + bytes.len()].copy_from_slice(bytes);
    recrc(b.bytes_mut());
    b
}

fn entry_at(i: usize) -> usize {
    layout::HEADER_LEN + i * layout::ENTRY_LEN
}

/// Named `blob` so `cargo test -p a3rnn-runtime blob` selects every test here.
mod blob {
    use super::*;

    #[test]
    fn round_trip_every_accessor_returns_what_was_written() {
        let (f, b) = valid();
        let blob = b.parse().unwrap();
        assert_eq!(*blob.config(), f.cfg);
        assert_eq!(*blob.bounds(), f.bounds);
        assert_eq!(*blob.joint_io(), f.joint_io);
        assert_ne!(
            f.joint_io[0],
            JointIo::default(),
            "the fixture's table is not trivial"
        );
        assert_eq!(blob.total_len(), b.len);
        assert_eq!(blob.tensor_count(), f.tensors.len());
        assert_eq!(blob.act_count(), f.acts.len());
        assert_eq!(
            blob.as_bytes().as_ptr(),
            b.bytes().as_ptr(),
            "data are read in place"
        );
        for (param, kind, shape, quant, data) in &f.tensors {
            let t = blob.tensor(*param, *kind).unwrap();
            assert_eq!(
                (t.param, t.kind, t.shape, t.quant),
                (*param, *kind, *shape, *quant)
            );
            assert_eq!(t.offset as usize % layout::ALIGN, 0);
            assert!(t.offset as usize >= blob.payload_offset());
            match data {
                Owned::I8(v) => assert_eq!(blob.tensor_i8(*param, *kind).unwrap(), &v[..]),
                Owned::I16(v) => assert_eq!(blob.tensor_i16(*param, *kind).unwrap(), &v[..]),
                Owned::I32(v) => assert_eq!(blob.tensor_i32(*param, *kind).unwrap(), &v[..]),
            }
            // The typed accessors of the other dtypes say "not this type".
            let dt = t.data.dtype();
            assert_eq!(blob.tensor_i8(*param, *kind).is_some(), dt == DType::I8);
            assert_eq!(blob.tensor_i16(*param, *kind).is_some(), dt == DType::I16);
            assert_eq!(blob.tensor_i32(*param, *kind).is_some(), dt == DType::I32);
        }
        let order: Vec<(Param, Kind)> = blob.tensors().map(|t| (t.param, t.kind)).collect();
        let want: Vec<(Param, Kind)> = f.tensors.iter().map(|t| (t.0, t.1)).collect();
        assert_eq!(order, want);
        for a in &f.acts {
            let got = blob.act(a.act).unwrap();
            assert_eq!((got.act, got.dtype, got.quant), (a.act, a.dtype, a.quant));
        }
        assert_eq!(blob.act(Act::TdMap), None);
        assert_eq!(blob.acts().count(), f.acts.len());
        let cr = blob.channel_requant(Param::Trunk1W).unwrap();
        assert_eq!(cr.len(), f.cfg.trunk1 as usize);
        for c in 0..cr.len() {
            assert_eq!(cr.get(c), Requant::from_f64(1e-3 * (c + 1) as f64));
        }
        assert_eq!(cr.get(cr.len()), None);
        assert!(blob.channel_requant(Param::Trunk2W).is_none());
        let n = b.len;
        assert_eq!(
            blob.crc(),
            u32::from_le_bytes(b.bytes()[n - 4..].try_into().unwrap())
        );
    }

    #[test]
    fn every_variant_parses_with_exactly_its_parameters() {
        for v in Variant::ALL {
            let f = Fixture::tiny(v, 2);
            let b = f.write();
            let blob = b.parse().unwrap_or_else(|e| panic!("{v:?}: {e}"));
            for &p in Param::ALL {
                assert_eq!(
                    blob.tensor(p, Kind::Values).is_some(),
                    p.used_by(&f.cfg),
                    "{v:?} {p:?}"
                );
            }
        }
    }

    #[test]
    fn the_tiny_blob_is_a_few_kb() {
        let (_, b) = valid();
        assert!(b.len > 2_000 && b.len < 12_000, "{}", b.len);
    }

    #[test]
    fn every_single_bit_flip_is_refused() {
        let (_, b) = valid();
        let mut m = b.clone();
        let mut accepted = Vec::new();
        for byte in 0..b.len {
            for bit in 0..8 {
                m.bytes_mut()[byte] ^= 1 << bit;
                if m.parse().is_ok() {
                    accepted.push((byte, bit));
                }
                m.bytes_mut()[byte] ^= 1 << bit;
            }
        }
        assert!(accepted.is_empty(), "accepted flips: {accepted:?}");
        assert!(m.parse().is_ok(), "restored blob parses again");
    }

    #[test]
    fn every_truncation_is_refused_as_truncated() {
        let (_, b) = valid();
        for n in 0..b.len {
            let t = Aligned::from_bytes(&b.bytes()[..n]);
            match t.parse() {
                Err(BlobError::Truncated { needed, len }) => {
                    assert_eq!(len, n);
                    assert!(needed > n);
                }
                other => panic!("prefix of {n} bytes: {other:?}"),
            }
        }
    }

    #[test]
    fn trailing_bytes_after_the_blob_are_ignored() {
        let (_, b) = valid();
        let mut long = b.bytes().to_vec();
        long.extend_from_slice(&[0xa5; 100]);
        let a = Aligned::from_bytes(&long);
        let blob = a.parse().unwrap();
        assert_eq!(blob.as_bytes().len(), b.len);
    }

    #[test]
    fn bad_magic_is_refused_before_anything_else() {
        let (_, b) = valid();
        let mut m = b.clone();
        m.bytes_mut()[0..4].copy_from_slice(b"GGUF");
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadMagic { found: *b"GGUF" }
        );
        // Even a short file says "not a blob" rather than "truncated".
        let short = Aligned::from_bytes(b"PK\x03\x04\x00");
        assert!(matches!(short.parse(), Err(BlobError::BadMagic { .. })));
    }

    #[test]
    fn other_format_version_is_refused() {
        let (_, b) = valid();
        assert_eq!(layout::VERSION, 3);
        let m = patch(&b, hdr::VERSION, &4u16.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::UnsupportedVersion {
                found: 4,
                supported: 3
            }
        );
    }

    /// A genuine v1 layout (128-byte header, no joint I/O table, no tensors)
    /// with a correct CRC: refused by version, with the way out in words.
    #[test]
    fn a_v1_blob_is_refused_with_a_rebuild_hint() {
        let mut v1 = vec![0u8; 132];
        v1[0..4].copy_from_slice(&layout::MAGIC);
        v1[4..6].copy_from_slice(&1u16.to_le_bytes());
        v1[8..12].copy_from_slice(&132u32.to_le_bytes());
        v1[12..16].copy_from_slice(&128u32.to_le_bytes());
        v1[22..46].copy_from_slice(&[
            8, 0, 16, 0, 32, 0, 16, 0, 32, 0, 4, 0, 4, 0, 64, 0, 64, 0, 64, 0, 64, 0, 8, 0,
        ]);
        recrc(&mut v1);
        let a = Aligned::from_bytes(&v1);
        let e = a.parse().unwrap_err();
        assert_eq!(
            e,
            BlobError::UnsupportedVersion {
                found: 1,
                supported: layout::VERSION
            }
        );
        let msg = e.to_string();
        assert!(
            msg.contains("version 1")
                && msg.contains("version 3")
                && msg.contains("re-run `a3 quantize`"),
            "{msg}"
        );
        // Also when it is the valid v3 blob relabelled as v1 or v2 (v2 has
        // v3's layout, but an int8 BU head the step does not run).
        let (_, b) = valid();
        for old in [1u16, 2] {
            let m = patch(&b, hdr::VERSION, &old.to_le_bytes());
            assert!(
                matches!(m.parse(), Err(BlobError::UnsupportedVersion { found, .. }) if found == old),
                "version {old}"
            );
        }
    }

    #[test]
    fn the_tensor_table_starts_after_the_joint_io_table() {
        assert_eq!(layout::HEADER_LEN, 320);
        assert_eq!(layout::joint_io::at(0), 128);
        assert_eq!(layout::joint_io::at(cap::JOINTS), layout::HEADER_LEN);
        let (f, b) = valid();
        let blob = b.parse().unwrap();
        let want = layout::align_up(
            320 + 48 * f.tensors.len() + 20 * f.acts.len(),
            layout::ALIGN,
        );
        assert_eq!(Some(blob.payload_offset()), want);
        // The entry bytes are where the layout says.
        let e = layout::joint_io::at(1);
        let rd = |o: usize| i32::from_le_bytes(b.bytes()[e + o..e + o + 4].try_into().unwrap());
        assert_eq!(rd(layout::joint_io::IN_OFFSET), f.joint_io[1].in_offset);
        assert_eq!(rd(layout::joint_io::IN_MULT), f.joint_io[1].in_rq.mult);
        assert_eq!(rd(layout::joint_io::OUT_OFFSET), f.joint_io[1].out_offset);
        assert_eq!(rd(layout::joint_io::OUT_MULT), f.joint_io[1].out_rq.mult);
        assert_eq!(
            b.bytes()[e + layout::joint_io::IN_SHIFT] as i8,
            f.joint_io[1].in_rq.shift
        );
        assert_eq!(
            b.bytes()[e + layout::joint_io::OUT_SHIFT] as i8,
            f.joint_io[1].out_rq.shift
        );
    }

    #[test]
    fn bad_joint_io_requant_is_refused_with_dimension_and_side() {
        let (f, b) = valid();
        let e = layout::joint_io::at(3);
        let m = patch(&b, e + layout::joint_io::IN_MULT, &5i32.to_le_bytes());
        let err = m.parse().unwrap_err();
        assert_eq!(
            err,
            BlobError::BadJointIo {
                dim: 3,
                side: JointIoSide::Input,
                mult: 5,
                shift: f.joint_io[3].in_rq.shift
            }
        );
        let msg = err.to_string();
        assert!(
            msg.contains("dimension 3") && msg.contains("input") && msg.contains("a3 quantize"),
            "{msg}"
        );
        let e = layout::joint_io::at(7);
        let m = patch(&b, e + layout::joint_io::OUT_SHIFT, &40i8.to_le_bytes());
        let err = m.parse().unwrap_err();
        assert_eq!(
            err,
            BlobError::BadJointIo {
                dim: 7,
                side: JointIoSide::Output,
                mult: f.joint_io[7].out_rq.mult,
                shift: 40
            }
        );
        assert!(err.to_string().contains("output"), "{err}");
        // A negative multiplier is invalid too.
        let m = patch(
            &b,
            layout::joint_io::at(0) + layout::joint_io::OUT_MULT,
            &(-(1i32 << 30)).to_le_bytes(),
        );
        assert!(matches!(
            m.parse(),
            Err(BlobError::BadJointIo {
                dim: 0,
                side: JointIoSide::Output,
                ..
            })
        ));
        // Zero requants (a zero-range dimension) are valid.
        let mut z = Fixture::tiny(Variant::A3rnn, 1);
        z.bounds.max[4] = z.bounds.min[4];
        z.joint_io[4] = JointIo::from_bounds(4, z.bounds.min[4], z.bounds.max[4], Q14).unwrap();
        assert_eq!(z.joint_io[4].in_rq, Requant { mult: 0, shift: 0 });
        assert_eq!(z.joint_io[4].out_rq, Requant { mult: 0, shift: 0 });
        let zb = z.write();
        assert_eq!(zb.parse().unwrap().joint_io()[4].in_rq.mult, 0);
    }

    fn rd_i32(b: &Aligned, at: usize) -> i32 {
        i32::from_le_bytes(b.bytes()[at..at + 4].try_into().unwrap())
    }

    #[test]
    fn joint_io_offsets_that_disagree_with_the_bounds_are_refused() {
        use layout::joint_io as jio;
        let (f, b) = valid();
        let expected = f.joint_io[2].in_offset;
        assert_eq!(expected, joint_to_raw(2, f.bounds.min[2]));
        for (side, field) in [
            (JointIoSide::Input, jio::IN_OFFSET),
            (JointIoSide::Output, jio::OUT_OFFSET),
        ] {
            let m = patch(&b, jio::at(2) + field, &(expected + 1).to_le_bytes());
            let e = m.parse().unwrap_err();
            assert_eq!(
                e,
                BlobError::JointIoOffset {
                    dim: 2,
                    side,
                    found: expected + 1,
                    expected
                }
            );
            let msg = e.to_string();
            assert!(
                msg.contains("dimension 2") && msg.contains(side.name()) && msg.contains("bounds"),
                "{msg}"
            );
        }
        // The bounds moved under the table: the same refusal, from the other side.
        let min = f.bounds.min[2] + 0.05;
        let m = patch(&b, hdr::BOUNDS_MIN + 4 * 2, &min.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::JointIoOffset {
                dim: 2,
                side: JointIoSide::Input,
                found: expected,
                expected: joint_to_raw(2, min)
            }
        );
        // Negative twin: bounds and both offsets moved together agree again.
        let raw = joint_to_raw(2, min).to_le_bytes();
        let m = patch(&m, jio::at(2) + jio::IN_OFFSET, &raw);
        let m = patch(&m, jio::at(2) + jio::OUT_OFFSET, &raw);
        assert_eq!(
            m.parse().unwrap().joint_io()[2].in_offset,
            joint_to_raw(2, min)
        );
    }

    #[test]
    fn joint_io_requants_that_disagree_with_the_bounds_range_are_refused() {
        use layout::joint_io as jio;
        let (f, b) = valid();
        // A zero range under non-zero requants.
        let m = patch(&b, hdr::BOUNDS_MAX + 4 * 4, &f.bounds.min[4].to_le_bytes());
        let e = m.parse().unwrap_err();
        assert_eq!(
            e,
            BlobError::JointIoRange {
                dim: 4,
                side: JointIoSide::Input,
                mult: f.joint_io[4].in_rq.mult,
                zero_range: true
            }
        );
        assert!(e.to_string().contains("zero range"), "{e}");
        // A non-zero range under a zero input requant (which alone is valid).
        let m = patch(&b, jio::at(6) + jio::IN_MULT, &0i32.to_le_bytes());
        let m = patch(&m, jio::at(6) + jio::IN_SHIFT, &[0]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::JointIoRange {
                dim: 6,
                side: JointIoSide::Input,
                mult: 0,
                zero_range: false
            }
        );
        // Negative twin: a zero output requant on a non-zero range is what a
        // zero PredJoints scale gives (`JointIo::from_bounds`), and is accepted.
        let m = patch(&b, jio::at(6) + jio::OUT_MULT, &0i32.to_le_bytes());
        let m = patch(&m, jio::at(6) + jio::OUT_SHIFT, &[0]);
        assert_eq!(m.parse().unwrap().joint_io()[6].out_rq.mult, 0);
        assert_eq!(
            rd_i32(&b, jio::at(6) + jio::OUT_OFFSET),
            f.joint_io[6].out_offset
        );
    }

    #[test]
    fn non_zero_padding_is_refused_with_its_offset() {
        // The 54-byte int8 trunk 1 weights laid out last: 2 bytes of tail
        // padding before the CRC, besides the gaps after the tables and
        // between tensors.
        let mut f = Fixture::tiny(Variant::A3rnn, 1);
        let first = f.tensors.remove(0);
        assert_eq!((first.0, first.1), (Param::Trunk1W, Kind::Values));
        f.tensors.push(first);
        let b = f.write();
        let blob = b.parse().unwrap();
        let tables_end = layout::tables_end(f.tensors.len(), f.acts.len());
        let mut gaps = vec![(tables_end, blob.payload_offset())];
        let mut prev = blob.payload_offset();
        for t in blob.tensors() {
            gaps.push((prev, t.offset as usize));
            prev = t.offset as usize + t.data.byte_len();
        }
        gaps.push((prev, b.len - 4));
        let gaps: Vec<(usize, usize)> = gaps.into_iter().filter(|(a, z)| a < z).collect();
        // The fixture has padding of all three kinds.
        assert!(gaps[0].0 == tables_end, "tables to payload: {gaps:?}");
        assert!(gaps.len() >= 3, "{gaps:?}");
        for &(from, to) in &gaps {
            for at in [from, to - 1] {
                let m = patch(&b, at, &[0x20]);
                assert_eq!(
                    m.parse().unwrap_err(),
                    BlobError::NonZeroPadding {
                        offset: at,
                        found: 0x20
                    },
                    "padding {from}..{to}"
                );
            }
        }
        let msg = patch(&b, gaps[1].0, &[0xff])
            .parse()
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("padding") && msg.contains("a3 quantize"),
            "{msg}"
        );
        // Negative twin: the same change one byte before the tail padding,
        // in the int8 weights, is a valid (other) blob.
        let tail = *gaps.last().unwrap();
        assert_eq!(tail.1, b.len - 4, "tail padding was tried");
        let m = patch(&b, tail.0 - 1, &[0x20]);
        assert!(m.parse().is_ok());
    }

    #[test]
    fn the_committed_default_model_still_parses() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/default/model.a3b");
        let bytes = std::fs::read(path).expect("models/default/model.a3b");
        let a = Aligned::from_bytes(&bytes);
        let blob = a.parse().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), layout::VERSION);
        assert_eq!(blob.total_len(), bytes.len());
        for (dim, io) in blob.joint_io().iter().enumerate() {
            assert_eq!(io.in_offset, joint_to_raw(dim, blob.bounds().min[dim]));
        }
    }

    #[test]
    fn undefined_flags_are_refused() {
        let (_, b) = valid();
        let m = patch(&b, hdr::FLAGS, &2u16.to_le_bytes());
        assert_eq!(m.parse().unwrap_err(), BlobError::UnknownFlags { found: 2 });
    }

    #[test]
    fn recipe_round_trips_through_flags_and_blind_ticks() {
        let (_, b) = valid();
        assert_eq!(b.parse().unwrap().recipe(), Default::default());
        let m = patch(&b, hdr::FLAGS, &1u16.to_le_bytes());
        let m = patch(&m, hdr::BLIND_TICKS, &40u16.to_le_bytes());
        let r = m.parse().unwrap().recipe();
        assert_eq!((r.blind_ticks, r.blind_frames), (40, true));
    }

    #[test]
    fn corrupted_payload_byte_is_a_crc_mismatch() {
        let (_, b) = valid();
        let mut m = b.clone();
        let at = m.len - 20;
        m.bytes_mut()[at] ^= 0x10;
        let stored = u32::from_le_bytes(b.bytes()[b.len - 4..].try_into().unwrap());
        match m.parse() {
            Err(BlobError::CrcMismatch {
                stored: s,
                computed,
            }) => {
                assert_eq!(s, stored);
                assert_ne!(computed, stored);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn total_len_not_a_multiple_of_four_is_refused() {
        let (_, b) = valid();
        let m = patch(&b, hdr::TOTAL_LEN, &((b.len - 2) as u32).to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadTotalLen {
                found: (b.len - 2) as u32
            }
        );
    }

    #[test]
    fn misaligned_buffer_is_refused_with_its_offset() {
        let (_, b) = valid();
        let mut shifted = Aligned::zeroed(b.len + 1);
        shifted.bytes_mut()[1..].copy_from_slice(b.bytes());
        assert_eq!(
            Blob::parse(&shifted.bytes()[1..]).unwrap_err(),
            BlobError::MisalignedBuffer { addr_mod: 1 }
        );
    }

    #[test]
    fn shape_disagreeing_with_the_config_is_refused() {
        let (f, b) = valid();
        let i = f.position(Param::Trunk2W, Kind::Values);
        // [trunk2, trunk1, 3, 3] → [trunk2, trunk1, 9, 1]: same numel, wrong shape.
        let mut d = Vec::new();
        for x in [2u32, 2, 9, 1] {
            d.extend_from_slice(&x.to_le_bytes());
        }
        let m = patch(&b, entry_at(i) + ent::DIMS, &d);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::ShapeMismatch {
                param: Param::Trunk2W,
                kind: Kind::Values,
                expected: Shape::of(&[2, 2, 3, 3]),
                found: Shape::of(&[2, 2, 9, 1]),
            }
        );
        let msg = m.parse().unwrap_err().to_string();
        assert!(
            msg.contains("cnn.trunk2.weight")
                && msg.contains("[2, 2, 9, 1]")
                && msg.contains("[2, 2, 3, 3]"),
            "{msg}"
        );
    }

    #[test]
    fn rank_above_four_is_refused() {
        let (_, b) = valid();
        let m = patch(&b, entry_at(0) + ent::RANK, &[5]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadRank {
                param: Param::Trunk1W,
                kind: Kind::Values,
                rank: 5
            }
        );
    }

    #[test]
    fn tensor_past_the_payload_is_out_of_bounds() {
        let (f, b) = valid();
        let i = f.tensors.len() - 1;
        let (param, kind) = (f.tensors[i].0, f.tensors[i].1);
        let far = layout::align_up(b.len, 16).unwrap() as u32;
        let m = patch(&b, entry_at(i) + ent::OFFSET, &far.to_le_bytes());
        match m.parse().unwrap_err() {
            BlobError::OutOfBounds {
                param: p,
                kind: k,
                offset,
                end,
                ..
            } => {
                assert_eq!((p, k, offset, end), (param, kind, far, b.len - 4));
            }
            e => panic!("{e:?}"),
        }
        // An offset into the tables (before the payload) is out of bounds too.
        let m = patch(
            &b,
            entry_at(i) + ent::OFFSET,
            &(layout::HEADER_LEN as u32).to_le_bytes(),
        );
        assert!(matches!(m.parse(), Err(BlobError::OutOfBounds { .. })));
        // A huge offset must not overflow the bounds arithmetic.
        let m = patch(&b, entry_at(i) + ent::OFFSET, &0xffff_fff0u32.to_le_bytes());
        assert!(matches!(m.parse(), Err(BlobError::OutOfBounds { .. })));
    }

    #[test]
    fn unaligned_tensor_offset_is_refused() {
        let (f, b) = valid();
        let i = f.position(Param::QueryW1, Kind::Values);
        let t = b
            .parse()
            .unwrap()
            .tensor(Param::QueryW1, Kind::Values)
            .unwrap();
        let m = patch(&b, entry_at(i) + ent::OFFSET, &(t.offset + 4).to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::Misaligned {
                param: Param::QueryW1,
                kind: Kind::Values,
                offset: t.offset + 4
            }
        );
    }

    #[test]
    fn overlapping_tensors_are_refused() {
        let (f, b) = valid();
        let blob = b.parse().unwrap();
        let i = f.position(Param::QueryB1, Kind::Values);
        let prev = blob.tensor(Param::QueryW1, Kind::Values).unwrap();
        let m = patch(&b, entry_at(i) + ent::OFFSET, &prev.offset.to_le_bytes());
        assert!(matches!(
            m.parse(),
            Err(BlobError::Overlap {
                param: Param::QueryB1,
                ..
            })
        ));
    }

    #[test]
    fn byte_len_disagreeing_with_shape_is_refused() {
        let (_, b) = valid();
        let m = patch(&b, entry_at(0) + ent::BYTE_LEN, &55u32.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadByteLen {
                param: Param::Trunk1W,
                kind: Kind::Values,
                expected: 54,
                found: 55
            }
        );
    }

    #[test]
    fn unknown_or_disallowed_dtype_is_refused() {
        let (f, b) = valid();
        let m = patch(&b, entry_at(0) + ent::DTYPE, &[9]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadDtype {
                param: Param::Trunk1W,
                kind: Kind::Values,
                found: 9
            }
        );
        let i = f.position(Param::Trunk1W, Kind::ChannelShift);
        let m = patch(&b, entry_at(i) + ent::DTYPE, &[DType::I16 as u8]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadDtype {
                param: Param::Trunk1W,
                kind: Kind::ChannelShift,
                found: 2
            }
        );
    }

    #[test]
    fn unknown_param_and_kind_are_refused() {
        let (_, b) = valid();
        let m = patch(&b, entry_at(3) + ent::PARAM, &999u16.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::UnknownParam {
                entry: 3,
                index: 999
            }
        );
        let m = patch(&b, entry_at(0) + ent::KIND, &[7]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::UnknownKind {
                param: Param::Trunk1W,
                found: 7
            }
        );
    }

    #[test]
    fn missing_used_tensor_is_refused_by_name() {
        let mut f = Fixture::tiny(Variant::A3rnn, 1);
        let i = f.position(Param::DecCaOutW, Kind::Values);
        f.tensors.remove(i);
        let e = f.write().parse().unwrap_err();
        assert_eq!(
            e,
            BlobError::MissingTensor {
                param: Param::DecCaOutW,
                kind: Kind::Values
            }
        );
        assert!(e
            .to_string()
            .contains("fusion.dec.cross_attn.out_proj.weight"));
    }

    #[test]
    fn half_a_per_channel_pair_is_a_missing_tensor() {
        let mut f = Fixture::tiny(Variant::A3rnn, 1);
        let i = f.position(Param::LstmJWih, Kind::ChannelShift);
        f.tensors.remove(i);
        assert_eq!(
            f.write().parse().unwrap_err(),
            BlobError::MissingTensor {
                param: Param::LstmJWih,
                kind: Kind::ChannelShift
            }
        );
    }

    #[test]
    fn tensor_of_another_variant_is_unexpected() {
        let mut f = Fixture::tiny(Variant::A3rnn, 1);
        let s = Param::FuseMlpB1.shape(&f.cfg);
        f.tensors.push((
            Param::FuseMlpB1,
            Kind::Values,
            s,
            Quant::default(),
            Owned::I32(vec![0; s.numel()]),
        ));
        assert_eq!(
            f.write().parse().unwrap_err(),
            BlobError::UnexpectedTensor {
                param: Param::FuseMlpB1,
                kind: Kind::Values
            }
        );
    }

    #[test]
    fn duplicate_tensor_is_refused() {
        let mut f = Fixture::tiny(Variant::A3rnn, 1);
        let t = f.tensors[f.position(Param::HeadJB, Kind::Values)].clone();
        f.tensors.push(t);
        assert_eq!(
            f.write().parse().unwrap_err(),
            BlobError::DuplicateTensor {
                param: Param::HeadJB,
                kind: Kind::Values
            }
        );
    }

    #[test]
    fn config_beyond_capacity_is_refused_with_the_field() {
        let (_, b) = valid();
        let n_bu_at = hdr::DIMS + 2 * 3;
        let m = patch(&b, n_bu_at, &17u16.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::Config(ConfigError::Dimension {
                field: "n_bu",
                value: 17,
                max: 16
            })
        );
        let m = patch(&b, hdr::TAU_TD, &f32::NAN.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::Config(ConfigError::Temperature)
        );
        let m = patch(&b, hdr::VARIANT, &[6]);
        assert_eq!(m.parse().unwrap_err(), BlobError::BadVariant { found: 6 });
    }

    #[test]
    fn config_changed_under_the_tensors_is_a_shape_mismatch() {
        // A valid config that disagrees with the stored tensors (trunk1 2 → 3).
        let (_, b) = valid();
        let m = patch(&b, hdr::DIMS + 2, &3u16.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::ShapeMismatch {
                param: Param::Trunk1W,
                kind: Kind::Values,
                expected: Shape::of(&[3, 3, 3, 3]),
                found: Shape::of(&[2, 3, 3, 3]),
            }
        );
    }

    #[test]
    fn non_finite_or_inverted_bounds_are_refused() {
        let (_, b) = valid();
        let m = patch(&b, hdr::BOUNDS_MIN + 4 * 2, &f32::INFINITY.to_le_bytes());
        assert!(matches!(
            m.parse(),
            Err(BlobError::BadBounds { joint: 2, .. })
        ));
        let m = patch(&b, hdr::BOUNDS_MIN + 4 * 5, &100f32.to_le_bytes());
        assert!(matches!(
            m.parse(),
            Err(BlobError::BadBounds { joint: 5, .. })
        ));
    }

    #[test]
    fn reserved_bytes_must_be_zero() {
        let (_, b) = valid();
        let m = patch(&b, hdr::RESERVED2 + 3, &[1]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::ReservedNonZero {
                offset: hdr::RESERVED2 + 3
            }
        );
        let at = layout::joint_io::at(5) + layout::joint_io::RESERVED + 5;
        let m = patch(&b, at, &[0x80]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::ReservedNonZero { offset: at }
        );
        let m = patch(&b, entry_at(2) + ent::RESERVED1, &[1]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::ReservedNonZero {
                offset: entry_at(2) + ent::RESERVED1
            }
        );
    }

    #[test]
    fn tables_or_payload_offset_that_do_not_fit_are_refused() {
        let (_, b) = valid();
        let m = patch(
            &b,
            hdr::TENSOR_COUNT,
            &(cap::MAX_TENSORS as u16 + 1).to_le_bytes(),
        );
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::TooManyTensors {
                count: cap::MAX_TENSORS as u16 + 1,
                max: cap::MAX_TENSORS
            }
        );
        let m = patch(&b, hdr::ACT_COUNT, &1000u16.to_le_bytes());
        assert!(matches!(
            m.parse(),
            Err(BlobError::TooManyActs { count: 1000, .. })
        ));
        let mut small = Fixture::tiny(Variant::A3rnn, 1);
        small.tensors.truncate(1);
        let s = small.write();
        // MAX_TENSORS entries claimed in a blob of a few hundred bytes.
        let m = patch(
            &s,
            hdr::TENSOR_COUNT,
            &(cap::MAX_TENSORS as u16).to_le_bytes(),
        );
        assert!(matches!(m.parse(), Err(BlobError::TablesOverflow { .. })));
        let m = patch(
            &b,
            hdr::PAYLOAD_OFFSET,
            &(b.parse().unwrap().payload_offset() as u32 + 16).to_le_bytes(),
        );
        assert!(matches!(m.parse(), Err(BlobError::BadPayloadOffset { .. })));
    }

    #[test]
    fn invalid_quant_parameters_are_refused_with_their_owner() {
        let (f, b) = valid();
        let owner = QuantOwner::Tensor {
            param: Param::Trunk1W,
            kind: Kind::Values,
        };
        let m = patch(&b, entry_at(0) + ent::MULT, &5i32.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadRequant {
                owner,
                mult: 5,
                shift: Requant::from_f64(0.25).unwrap().shift
            }
        );
        let m = patch(&b, entry_at(0) + ent::SCALE, &(-1f32).to_le_bytes());
        assert!(matches!(m.parse(), Err(BlobError::BadScale { owner: o, .. }) if o == owner));
        let why = m.parse().unwrap_err().to_string();
        assert!(why.contains("has scale -1.000000,"), "{why}");
        let m = patch(&b, entry_at(0) + ent::SCALE, &f32::NAN.to_le_bytes());
        let why = m.parse().unwrap_err().to_string();
        assert!(why.contains("has scale NaN,"), "{why}");
        // An i8 tensor's zero point must fit in i8.
        let m = patch(&b, entry_at(0) + ent::ZERO_POINT, &200i32.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadZeroPoint {
                owner,
                zero_point: 200
            }
        );
        // Activation table entries too.
        let acts_at = entry_at(f.tensors.len());
        let m = patch(&b, acts_at + layout::act::SHIFT, &40i8.to_le_bytes());
        assert!(matches!(
            m.parse(),
            Err(BlobError::BadRequant {
                owner: QuantOwner::Act(Act::Image),
                shift: 40,
                ..
            })
        ));
    }

    #[test]
    fn invalid_per_channel_requant_names_the_channel() {
        let (_, b) = valid();
        let t = b
            .parse()
            .unwrap()
            .tensor(Param::Trunk1W, Kind::ChannelMult)
            .unwrap();
        let m = patch(&b, t.offset as usize + 4, &12345i32.to_le_bytes());
        assert!(matches!(
            m.parse(),
            Err(BlobError::BadChannelRequant {
                param: Param::Trunk1W,
                channel: 1,
                mult: 12345,
                ..
            })
        ));
    }

    #[test]
    fn bad_activation_entries_are_refused() {
        let (f, b) = valid();
        let acts_at = entry_at(f.tensors.len());
        let second = acts_at + layout::ACT_ENTRY_LEN;
        let m = patch(
            &b,
            second + layout::act::ACT,
            &(Act::Image as u16).to_le_bytes(),
        );
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::DuplicateAct { act: Act::Image }
        );
        let m = patch(&b, second + layout::act::ACT, &5000u16.to_le_bytes());
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::UnknownAct {
                entry: 1,
                index: 5000
            }
        );
        let m = patch(&b, acts_at + layout::act::DTYPE, &[0]);
        assert_eq!(
            m.parse().unwrap_err(),
            BlobError::BadActDtype {
                act: Act::Image,
                found: 0
            }
        );
    }

    #[test]
    fn writer_refuses_a_short_output_buffer() {
        let f = Fixture::tiny(Variant::V4, 1);
        let reprs: Vec<TensorRepr<'_>> = f
            .tensors
            .iter()
            .map(|(param, kind, shape, quant, d)| TensorRepr {
                param: *param,
                kind: *kind,
                shape: *shape,
                quant: *quant,
                data: d.data(),
            })
            .collect();
        let repr = BlobRepr {
            config: f.cfg,
            bounds: f.bounds,
            joint_io: f.joint_io,
            recipe: Default::default(),
            tensors: &reprs,
            acts: &f.acts,
        };
        let need = encoded_len(&repr).unwrap();
        let mut buf = vec![0u8; need - 1];
        assert_eq!(
            write_into(&repr, &mut buf),
            Err(a3rnn_runtime::blob::WriteError::BufferTooSmall {
                needed: need,
                len: need - 1
            })
        );
    }

    #[test]
    fn every_error_message_is_a_sentence_with_a_next_step() {
        let (_, b) = valid();
        let mut m = b.clone();
        m.bytes_mut()[200] ^= 1;
        let msg = m.parse().unwrap_err().to_string();
        assert!(
            msg.contains("CRC mismatch") && msg.contains("re-flash"),
            "{msg}"
        );
        let msg = BlobError::MisalignedBuffer { addr_mod: 4 }.to_string();
        assert!(msg.contains("16-byte aligned"), "{msg}");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]

        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
            let a = Aligned::from_bytes(&bytes);
            prop_assert!(a.parse().is_err());
        }

        #[test]
        fn random_bytes_behind_a_valid_magic_and_version_never_panic(
            tail in proptest::collection::vec(any::<u8>(), 0..4096),
            total in 0u32..5000,
        ) {
            let mut bytes = Vec::from(layout::MAGIC);
            bytes.extend_from_slice(&layout::VERSION.to_le_bytes());
            bytes.extend_from_slice(&0u16.to_le_bytes());
            bytes.extend_from_slice(&total.to_le_bytes());
            bytes.extend_from_slice(&tail);
            let mut a = Aligned::from_bytes(&bytes);
            // Give the garbage a correct CRC too, so the structural checks see it.
            if total as usize <= a.len && total >= 4 {
                let t = total as usize;
                recrc(&mut a.bytes_mut()[..t]);
            }
            let _ = a.parse();
        }

        #[test]
        fn random_table_corruption_with_a_fixed_crc_never_panics(
            edits in proptest::collection::vec((0usize..4000, any::<u8>()), 1..12),
        ) {
            let (_, b) = valid();
            let mut m = b.clone();
            let tables = b.parse().unwrap().payload_offset();
            for (at, v) in edits {
                let at = 8 + at % (tables - 8);
                m.bytes_mut()[at] = v;
            }
            recrc(m.bytes_mut());
            if let Ok(blob) = m.parse() {
                // If it still parses, every accessor stays within the buffer.
                for t in blob.tensors() {
                    prop_assert!(t.offset as usize + t.data.byte_len() <= blob.total_len());
                }
            }
        }

        #[test]
        fn truncated_blob_is_always_refused(cut in 0usize..100_000, junk in any::<u8>()) {
            let (_, b) = valid();
            let n = cut % b.len;
            let mut t = Aligned::from_bytes(&b.bytes()[..n]);
            if n > 0 {
                // Whatever the last surviving byte, still refused.
                t.bytes_mut()[n - 1] ^= junk;
            }
            prop_assert!(t.parse().is_err());
        }
    }
}

/// Error messages print f32s without core's float formatting (it keeps panic
/// paths on the firmware); the integer formatter agrees with `{:.6}` truncated.
#[test]
fn f32_in_messages_reads_like_the_float_truncated_to_six_decimals() {
    use a3rnn_runtime::blob::F32Text;
    let show = |v: f32| F32Text(v).to_string();
    assert_eq!(show(f32::NAN), "NaN");
    assert_eq!(show(f32::INFINITY), "inf");
    assert_eq!(show(f32::NEG_INFINITY), "-inf");
    assert_eq!(show(-1.0), "-1.000000");
    assert_eq!(show(0.0), "0.000000");
    assert_eq!(show(1e-30), "0.000000");
    assert_eq!(show(f32::MIN_POSITIVE / 2.0), "0.000000");
    assert_eq!(show(3e9), "(f32 bits 0x4f32d05e)");
    let mut s = 0x1234_5678u32;
    for _ in 0..20_000 {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        let v = f32::from_bits(s);
        if !v.is_finite() || v.abs() >= 2147483648.0 {
            continue;
        }
        // Truncation toward zero at 6 decimals, from the exact f64 value.
        let x = v as f64;
        let int = x.abs().trunc();
        let micro = ((x.abs() - int) * 1e6).floor();
        let sign = if v.is_sign_negative() { "-" } else { "" };
        let want = format!("{sign}{}.{:06}", int as u64, micro as u64);
        assert_eq!(show(v), want, "{v:e}");
    }
}
