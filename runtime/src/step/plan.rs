//! Boot-time resolution of a blob into a [`Plan`]: every weight slice (in
//! place, no copy), every per-row multiplier view, every activation's
//! quantization, and every kernel's shape check, once. After `Plan::new`
//! succeeds, [`super::step`] has nothing left to check.

use crate::blob::{Act, Blob, DType, JointIo, Kind};
use crate::config::{cap, Fusion, ModelConfig};
use crate::fixed::{Requant, RequantRows, LEAKY_SLOPE};
use crate::kernels::conv2d_s8::Conv2dS8Params;
use crate::kernels::dense_s16::DenseS16Params;
use crate::kernels::layernorm_s16::LayerNormS16Params;
use crate::kernels::lstm_s16::LstmS16Weights;
use crate::kernels::mha_s16::MhaParams;
use crate::kernels::spatial_softmax_s16::MapShape;
use crate::layers::{self, Linear, TfLayer};
use crate::params::Param;
use core::fmt;

/// Why a blob cannot be planned (it parsed, but the step cannot run it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanError {
    /// A tensor the step reads is absent or has another dtype than the step needs.
    Tensor {
        /// The parameter.
        param: Param,
        /// The dtype the step reads.
        want: DType,
    },
    /// A weight has no per-row requantization.
    RowRequant(Param),
    /// An activation point the step needs is absent or has another dtype.
    Act {
        /// The point.
        act: Act,
        /// The dtype the step needs.
        want: DType,
    },
    /// An LSTM cell format is not `2^−k`, `k ∈ [8, 15]`.
    CellFormat(Act),
    /// A layer's shapes do not fit its kernel (names the layer).
    Shape(&'static str),
}

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PlanError::Tensor { param, want } => write!(
                f,
                "tensor {} is missing or not {}: this blob was not made by `a3 quantize` for this runtime",
                param.name(),
                want.name()
            ),
            PlanError::RowRequant(p) => write!(f, "weight {} has no per-row requantization", p.name()),
            PlanError::Act { act, want } => write!(
                f,
                "activation point {} is missing or not {}",
                act.name(),
                want.name()
            ),
            PlanError::CellFormat(a) => write!(
                f,
                "LSTM cell point {} is not a power-of-two format 2^-k with k in 8..=15",
                a.name()
            ),
            PlanError::Shape(what) => write!(f, "layer {what}: shapes do not fit its kernel"),
        }
    }
}

/// A dense layer: int8 weights `[out, in]`, i32 bias, per-row requant.
#[derive(Clone, Copy, Debug)]
pub struct Dense<'a> {
    /// Shape.
    pub p: DenseS16Params,
    /// Weights, row-major.
    pub w: &'a [i8],
    /// Bias.
    pub b: &'a [i32],
    /// Per-row multipliers.
    pub rq: RequantRows<'a>,
}

impl<'a> Dense<'a> {
    /// Rows `r0 .. r0 + n` as a layer of their own (rows past the end are
    /// left out: never a panic path; the plan's callers ask only for rows it has).
    pub fn rows(&self, r0: usize, n: usize) -> Dense<'a> {
        let k = self.p.in_len;
        let b = super::part(self.b, r0, n);
        Dense {
            p: DenseS16Params {
                in_len: k,
                out_len: b.len(),
            },
            w: super::part(self.w, r0.wrapping_mul(k), b.len().wrapping_mul(k)),
            b,
            rq: self.rq.sub(r0, b.len()),
        }
    }
}

/// A 3×3 convolution.
#[derive(Clone, Copy, Debug)]
pub struct Conv<'a> {
    /// Shape and zero points.
    pub p: Conv2dS8Params,
    /// Weights, OHWI.
    pub w: &'a [i8],
    /// Bias.
    pub b: &'a [i32],
    /// Per-output-channel multipliers.
    pub rq: RequantRows<'a>,
}

/// A LayerNorm.
pub type Ln<'a> = LayerNormS16Params<'a>;

/// Pre-LN self- or cross-attention sub-block with its residual.
#[derive(Clone, Copy, Debug)]
pub struct AttnBlock<'a> {
    /// Pre-LayerNorm of the queries' tokens.
    pub ln: Ln<'a>,
    /// Q, K, V projection `[3d, d]`.
    pub qkv: Dense<'a>,
    /// The attention's requants.
    pub mha: MhaParams,
    /// Output projection `[d, d]` into the residual's scale.
    pub out: Dense<'a>,
    /// The residual input into the residual's scale.
    pub res_rq: Requant,
}

/// Pre-LN feed-forward sub-block with its residual.
#[derive(Clone, Copy, Debug)]
pub struct FfnBlock<'a> {
    /// Pre-LayerNorm.
    pub ln: Ln<'a>,
    /// `[ffn, d]`, ReLU.
    pub w1: Dense<'a>,
    /// `[d, ffn]` into the residual's scale.
    pub w2: Dense<'a>,
    /// The residual input into the residual's scale.
    pub res_rq: Requant,
}

/// The Transformer fusion (model.md §2.4).
#[derive(Clone, Copy, Debug)]
pub struct Transformer<'a> {
    /// BU slot embedding at the encoder input's scale.
    pub bu_embed: &'a [i16],
    /// BU pseudo-queries → encoder input scale.
    pub enc_in_rq: Requant,
    /// Encoder self-attention.
    pub enc_sa: AttnBlock<'a>,
    /// Encoder FFN.
    pub enc_ffn: FfnBlock<'a>,
    /// Encoder final LN.
    pub enc_norm: Ln<'a>,
    /// TD slot embedding at the decoder input's scale.
    pub td_embed: &'a [i16],
    /// TD queries → decoder input scale.
    pub dec_in_rq: Requant,
    /// Decoder self-attention.
    pub dec_sa: AttnBlock<'a>,
    /// Decoder cross-attention (K/V rows of `qkv` read the encoder output).
    pub dec_ca: AttnBlock<'a>,
    /// Decoder FFN.
    pub dec_ffn: FfnBlock<'a>,
    /// Decoder final LN: the amalgamated queries.
    pub dec_norm: Ln<'a>,
}

/// Variant (4)'s fusion MLP.
#[derive(Clone, Copy, Debug)]
pub struct FuseMlp<'a> {
    /// `[ffn, (n_td + n_bu)·d]`, LeakyReLU.
    pub w1: Dense<'a>,
    /// q_BU → q_TD's scale (the MLP's one input scale).
    pub bu_rq: Requant,
    /// `[n_td·d, ffn]`.
    pub w2: Dense<'a>,
}

/// How the amalgamated queries are made.
// The Transformer variant is large, but the plan is built once and there is
// no allocator to box it: the size is the price of a plan that is plain data.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug)]
pub enum FusionPlan<'a> {
    /// A²RNN: `q_A = q_TD`.
    None,
    /// Variant (4).
    Mlp(FuseMlp<'a>),
    /// A³RNN and (1)–(3).
    Transformer(Transformer<'a>),
}

/// The BU branch.
#[derive(Clone, Copy, Debug)]
pub struct BuPlan<'a> {
    /// BU head conv (no activation).
    pub head: Conv<'a>,
    /// Spatial-softmax exponent requant (τ_BU folded in).
    pub map_rq: Requant,
    /// Pooling requant into the pseudo-queries' scale.
    pub pool_rq: Requant,
    /// LSTM_BU.
    pub cell: LstmS16Weights<'a>,
}

/// Everything [`super::step`] reads, resolved from the blob at boot. Its
/// fields are the crate's (a plan is made only by [`Plan::new`], so every
/// kernel's shape check has passed on it); other crates read what they need
/// through the accessors below.
#[derive(Clone, Copy, Debug)]
pub struct Plan<'a> {
    /// The blob's config.
    pub(crate) cfg: ModelConfig,
    /// Bytes of one observation image.
    pub(crate) frame_len: usize,
    /// Feature map shape (`feat × feat`).
    pub(crate) feat: usize,
    /// Trunk conv 1 (stride 2).
    pub(crate) trunk1: Conv<'a>,
    /// Trunk conv 2.
    pub(crate) trunk2: Conv<'a>,
    /// TD head.
    pub(crate) td_head: Conv<'a>,
    /// Zero point of `f_TD`.
    pub(crate) td_zp: i32,
    /// BU branch (absent for A²RNN).
    pub(crate) bu: Option<BuPlan<'a>>,
    /// Query MLP layer 1 (LeakyReLU).
    pub(crate) query1: Dense<'a>,
    /// Query MLP layer 2.
    pub(crate) query2: Dense<'a>,
    /// Fusion.
    pub(crate) fusion: FusionPlan<'a>,
    /// TD attention exponent requant.
    pub(crate) td_rq: Requant,
    /// LSTM_TD.
    pub(crate) lstm_td: LstmS16Weights<'a>,
    /// LSTM_J.
    pub(crate) lstm_j: LstmS16Weights<'a>,
    /// Shared cell.
    pub(crate) lstm_s: LstmS16Weights<'a>,
    /// Joint head.
    pub(crate) head_j: Dense<'a>,
    /// PredJoints → Q14 (the blind-tick feedback).
    pub(crate) feedback_rq: Requant,
    /// Raw joint units ↔ the model's.
    pub(crate) joint_io: [JointIo; cap::JOINTS],
    /// Episode ticks `1..blind_ticks` feed back the joint prediction.
    pub(crate) blind_ticks: u16,
    /// Hold the first frame during the blind ticks.
    pub(crate) blind_frames: bool,
}

/// Which kernel runs a dense layer, so the plan runs that kernel's check.
#[derive(Clone, Copy)]
enum DenseKernel {
    /// `dense_s16`.
    Plain,
    /// `dense_leaky_s16` or `dense_residual_s16`.
    Fused,
}

struct R<'b, 'a>(&'b Blob<'a>);

impl<'a> R<'_, 'a> {
    fn i8(&self, p: Param) -> Result<&'a [i8], PlanError> {
        self.0.tensor_i8(p, Kind::Values).ok_or(PlanError::Tensor {
            param: p,
            want: DType::I8,
        })
    }
    fn i16(&self, p: Param) -> Result<&'a [i16], PlanError> {
        self.0.tensor_i16(p, Kind::Values).ok_or(PlanError::Tensor {
            param: p,
            want: DType::I16,
        })
    }
    fn i32(&self, p: Param) -> Result<&'a [i32], PlanError> {
        self.0.tensor_i32(p, Kind::Values).ok_or(PlanError::Tensor {
            param: p,
            want: DType::I32,
        })
    }
    fn tensor_rq(&self, p: Param) -> Result<Requant, PlanError> {
        self.0
            .tensor(p, Kind::Values)
            .map(|t| t.quant.requant)
            .ok_or(PlanError::RowRequant(p))
    }
    fn rows(&self, p: Param) -> Result<RequantRows<'a>, PlanError> {
        let c = self.0.channel_requant(p).ok_or(PlanError::RowRequant(p))?;
        RequantRows::split(c.mults(), c.shifts()).ok_or(PlanError::RowRequant(p))
    }
    fn act(&self, a: Act, want: DType) -> Result<crate::blob::Quant, PlanError> {
        match self.0.act(a) {
            Some(q) if q.dtype == want => Ok(q.quant),
            _ => Err(PlanError::Act { act: a, want }),
        }
    }
    fn act_rq(&self, a: Act, want: DType) -> Result<Requant, PlanError> {
        Ok(self.act(a, want)?.requant)
    }
    /// A dense layer checked by the shape check of the kernel that runs it
    /// (`kernel`): [`DenseS16Params::shapes_ok`] for `dense_s16`, rows up to
    /// `DENSE_S16_MAX_IN`, or [`DenseS16Params::fused_shapes_ok`] for the
    /// fused kernels, rows of any length.
    fn dense(
        &self,
        l: Linear,
        in_len: usize,
        kernel: DenseKernel,
        name: &'static str,
    ) -> Result<Dense<'a>, PlanError> {
        let (wv, bv, rq) = (self.i8(l.w)?, self.i32(l.b)?, self.rows(l.w)?);
        let out_len = bv.len();
        let p = DenseS16Params { in_len, out_len };
        let lens = (in_len, wv.len(), bv.len(), rq.len(), out_len);
        let ok = match kernel {
            DenseKernel::Plain => p.shapes_ok(lens.0, lens.1, lens.2, lens.3, lens.4),
            DenseKernel::Fused => p.fused_shapes_ok(lens.0, lens.1, lens.2, lens.3, lens.4),
        };
        if !ok {
            return Err(PlanError::Shape(name));
        }
        Ok(Dense {
            p,
            w: wv,
            b: bv,
            rq,
        })
    }
    /// An MLP of `in_len` → `out_len`: layer 1 fused with its LeakyReLU
    /// (`dense_leaky_s16`), layer 2 plain, hidden width at most `MAX_FFN`.
    fn mlp(
        &self,
        m: &layers::Mlp,
        in_len: usize,
        out_len: usize,
    ) -> Result<(Dense<'a>, Dense<'a>), PlanError> {
        let w1 = self.dense(m.l1.wb, in_len, DenseKernel::Fused, m.l1.name)?;
        let w2 = self.dense(m.l2.wb, w1.p.out_len, DenseKernel::Plain, m.l2.name)?;
        if w2.p.out_len != out_len || w1.p.out_len > cap::MAX_FFN {
            return Err(PlanError::Shape(m.name));
        }
        Ok((w1, w2))
    }
    /// A conv of `l` from side `hw.0` to side `hw.1`, with the zero points
    /// `zps` of its input and output.
    fn conv(
        &self,
        l: &layers::Conv,
        hw: (usize, usize),
        zps: (i32, i32),
    ) -> Result<Conv<'a>, PlanError> {
        let (wv, bv, rq) = (self.i8(l.wb.w)?, self.i32(l.wb.b)?, self.rows(l.wb.w)?);
        let out_c = bv.len();
        let in_c = wv.len() / (9 * out_c.max(1));
        let p = Conv2dS8Params {
            in_h: hw.0,
            in_w: hw.0,
            in_c,
            out_c,
            stride: l.stride as usize,
            input_zp: zps.0,
            output_zp: zps.1,
            leaky: l.leaky.then_some(LEAKY_SLOPE),
        };
        // The kernel's own check on the lengths the step passes (its buffers
        // are sized by the shape), and the output side the plan expects.
        let ok = p.shapes_ok(p.input_len(), wv.len(), bv.len(), rq.len(), p.output_len());
        if !ok || p.out_h() != hw.1 {
            return Err(PlanError::Shape(l.name));
        }
        Ok(Conv {
            p,
            w: wv,
            b: bv,
            rq,
        })
    }
    fn ln(&self, l: Linear, d: usize, name: &'static str) -> Result<Ln<'a>, PlanError> {
        let ln = LayerNormS16Params {
            gain: self.i16(l.w)?,
            bias: self.i32(l.b)?,
            eps_q: 0,
            rq_out: self.tensor_rq(l.w)?,
        };
        if !ln.shapes_ok(d, d) {
            return Err(PlanError::Shape(name));
        }
        Ok(ln)
    }
    fn cell_bits(&self, a: Act) -> Result<u32, PlanError> {
        let rq = self.act_rq(a, DType::I16)?;
        let k = 1 - rq.shift as i32;
        if rq.mult != 1 << 30 || !(8..=15).contains(&k) {
            return Err(PlanError::CellFormat(a));
        }
        Ok(k as u32)
    }
    fn cell(
        &self,
        l: &layers::Cell,
        input_len: usize,
        hidden: usize,
    ) -> Result<LstmS16Weights<'a>, PlanError> {
        let w = LstmS16Weights {
            input_len,
            hidden,
            w_ih: self.i8(l.wih)?,
            w_hh: self.i8(l.whh)?,
            bias: self.i32(l.b)?,
            rq_ih: self.rows(l.wih)?,
            rq_hh: self.rows(l.whh)?,
            cell_frac_bits: self.cell_bits(l.c)?,
        };
        if !w.shapes_ok(input_len, hidden, hidden) {
            return Err(PlanError::Shape(l.name));
        }
        Ok(w)
    }
    /// An attention sublayer of `n_q` query and `n_k` key/value tokens of `d`.
    fn attn(
        &self,
        l: &layers::Attn,
        (n_q, n_k): (usize, usize),
        d: usize,
        heads: usize,
    ) -> Result<AttnBlock<'a>, PlanError> {
        let name = l.name;
        let mha = MhaParams {
            n_q,
            n_k,
            d,
            heads,
            score_rq: self.act_rq(l.probs, DType::I16)?,
            out_rq: self.act_rq(l.ctx, DType::I16)?,
        };
        // The lengths the step passes: n_q query and n_k key/value tokens
        // of d, n_k scores (its score buffer holds `cap::MAX_N_BU`).
        if !mha.shapes_ok(n_q * d, n_k * d, n_k * d, n_k, n_q * d) || n_k > cap::MAX_N_BU {
            return Err(PlanError::Shape(name));
        }
        let qkv = self.dense(l.in_proj, d, DenseKernel::Plain, name)?;
        let out = self.dense(l.out_proj, d, DenseKernel::Fused, name)?;
        if qkv.p.out_len != 3 * d || out.p.out_len != d {
            return Err(PlanError::Shape(name));
        }
        Ok(AttnBlock {
            ln: self.ln(l.ln.wb, d, name)?,
            qkv,
            mha,
            out,
            res_rq: self.act_rq(l.res, DType::I16)?,
        })
    }
    fn ffn(&self, l: &layers::Ffn, d: usize) -> Result<FfnBlock<'a>, PlanError> {
        let w1 = self.dense(l.l1, d, DenseKernel::Plain, l.name)?;
        let w2 = self.dense(l.l2, w1.p.out_len, DenseKernel::Fused, l.name)?;
        if w2.p.out_len != d || w1.p.out_len > cap::MAX_FFN {
            return Err(PlanError::Shape(l.name));
        }
        Ok(FfnBlock {
            ln: self.ln(l.ln.wb, d, l.name)?,
            w1,
            w2,
            res_rq: self.act_rq(l.res, DType::I16)?,
        })
    }
    /// The Transformer fusion: `enc` over `n_bu` tokens, `dec` over `n_td`.
    fn transformer(
        &self,
        (enc, dec): (&TfLayer, &TfLayer),
        cfg: &ModelConfig,
    ) -> Result<Transformer<'a>, PlanError> {
        let u = |v: u16| v as usize;
        let (nbu, d, ntd, heads) = (u(cfg.n_bu), u(cfg.d_td), u(cfg.n_td), u(cfg.heads));
        let bu_embed = self.i16(enc.embed)?;
        let td_embed = self.i16(dec.embed)?;
        if bu_embed.len() != nbu * d || td_embed.len() != ntd * d {
            return Err(PlanError::Shape("fusion embeddings"));
        }
        let norm = |l: &TfLayer| self.ln(l.norm.wb, d, l.norm.name);
        Ok(Transformer {
            bu_embed,
            enc_in_rq: self.act_rq(enc.input, DType::I16)?,
            enc_sa: self.attn(&enc.sa, (nbu, nbu), d, heads)?,
            enc_ffn: self.ffn(&enc.ffn, d)?,
            enc_norm: norm(enc)?,
            td_embed,
            dec_in_rq: self.act_rq(dec.input, DType::I16)?,
            dec_sa: self.attn(&dec.sa, (ntd, ntd), d, heads)?,
            // A decoder without cross-attention is not this model's (the
            // declaration has one): refused as a shape, never a panic.
            dec_ca: match &dec.ca {
                Some(ca) => self.attn(ca, (ntd, nbu), d, heads)?,
                None => return Err(PlanError::Shape("fusion.dec")),
            },
            dec_ffn: self.ffn(&dec.ffn, d)?,
            dec_norm: norm(dec)?,
        })
    }
}

impl<'a> Plan<'a> {
    /// Resolve and check everything the step needs (module docs), walking
    /// the layer declaration ([`crate::layers`]).
    pub fn new(blob: &Blob<'a>) -> Result<Plan<'a>, PlanError> {
        use layers::*;
        let r = R(blob);
        let cfg = *blob.config();
        let u = |v: u16| v as usize;
        let (img, feat) = (u(cfg.img), cfg.feat());
        let (nbu, d, ntd) = (u(cfg.n_bu), u(cfg.d_td), u(cfg.n_td));
        let (h, hs, nj) = (u(cfg.lstm_hidden), u(cfg.shared_hidden), u(cfg.joints));
        if nj != cap::JOINTS {
            return Err(PlanError::Shape("joints"));
        }
        let zp = |a: Act| r.act(a, DType::I8).map(|q| q.zero_point);
        let (z_img, z_t1, z_t2, z_td) = (
            zp(TRUNK1.input)?,
            zp(TRUNK2.input)?,
            zp(TD_HEAD.input)?,
            zp(TD_HEAD.output)?,
        );
        if z_img != -128 {
            return Err(PlanError::Shape("in.image (zero point must be -128)"));
        }
        let trunk1 = r.conv(&TRUNK1, (img, feat), (z_img, z_t1))?;
        let trunk2 = r.conv(&TRUNK2, (feat, feat), (z_t1, z_t2))?;
        let td_head = r.conv(&TD_HEAD, (feat, feat), (z_t2, z_td))?;
        if trunk1.p.in_c != cap::IMG_C
            || trunk2.p.in_c != trunk1.p.out_c
            || td_head.p.in_c != trunk2.p.out_c
            || td_head.p.out_c != d
            || img * img * cap::IMG_C > super::FRAME_BYTES
        {
            return Err(PlanError::Shape("cnn"));
        }
        let bu = if cfg.variant.has_bu() {
            // int16 logits (blob v3): the softmax at τ_BU needs steps ≪ τ.
            let z_bu = r.act(BU_HEAD.output, DType::I16)?.zero_point;
            let head = r.conv(&BU_HEAD, (feat, feat), (z_t2, z_bu))?;
            if head.p.out_c != nbu || head.p.in_c != trunk2.p.out_c {
                return Err(PlanError::Shape(BU_HEAD.name));
            }
            r.act(Act::BuMap, DType::I16)?;
            Some(BuPlan {
                head,
                map_rq: r.act_rq(Act::BuMap, DType::I16)?,
                pool_rq: r.act_rq(Act::BuQueries, DType::I16)?,
                cell: r.cell(&LSTM_BU, 2 * nbu + hs, h)?,
            })
        } else {
            None
        };
        let (query1, query2) = r.mlp(&QUERY_MLP, hs, ntd * d)?;
        let fusion = match cfg.variant.fusion() {
            Fusion::None => FusionPlan::None,
            Fusion::Mlp => {
                let (w1, w2) = r.mlp(&FUSION_MLP, (ntd + nbu) * d, ntd * d)?;
                FusionPlan::Mlp(FuseMlp {
                    w1,
                    bu_rq: r.tensor_rq(FUSION_MLP.l1.wb.w)?,
                    w2,
                })
            }
            Fusion::Transformer => {
                FusionPlan::Transformer(r.transformer((&ENCODER, &DECODER), &cfg)?)
            }
        };
        let n_mod = if cfg.variant.has_bu() { 3 } else { 2 };
        let head_j = r.dense(HEAD_J.wb, h, DenseKernel::Plain, HEAD_J.name)?;
        if head_j.p.out_len != nj {
            return Err(PlanError::Shape(HEAD_J.name));
        }
        Ok(Plan {
            cfg,
            frame_len: img * img * cap::IMG_C,
            feat,
            trunk1,
            trunk2,
            td_head,
            td_zp: z_td,
            bu,
            query1,
            query2,
            fusion,
            td_rq: r.act_rq(Act::TdMap, DType::I16)?,
            lstm_td: r.cell(&LSTM_TD, 2 * ntd + hs, h)?,
            lstm_j: r.cell(&LSTM_J, nj + hs, h)?,
            lstm_s: r.cell(&LSTM_SHARED, n_mod * h, hs)?,
            head_j,
            feedback_rq: r.act_rq(HEAD_J.output, DType::I16)?,
            joint_io: *blob.joint_io(),
            blind_ticks: blob.recipe().blind_ticks,
            blind_frames: blob.recipe().blind_frames,
        })
    }

    /// The blob's model config.
    pub fn config(&self) -> &ModelConfig {
        &self.cfg
    }

    /// Bytes of one observation image (`img·img·3`).
    pub fn frame_len(&self) -> usize {
        self.frame_len
    }

    /// Side of the feature maps (`feat × feat`).
    pub fn feat(&self) -> usize {
        self.feat
    }

    /// Episode ticks `1..blind_ticks` feed back the joint prediction (0 = off).
    pub fn blind_ticks(&self) -> u16 {
        self.blind_ticks
    }

    /// Whether the first frame is held during the blind ticks.
    pub fn blind_frames(&self) -> bool {
        self.blind_frames
    }

    /// Feature map shape of `f_TD` (HWC).
    pub fn td_shape(&self) -> MapShape {
        MapShape {
            h: self.feat,
            w: self.feat,
            c: self.cfg.d_td as usize,
        }
    }

    /// Multiply-accumulates of one tick (convolutions, dense layers, LSTM
    /// products, attention dot products, pooling).
    pub fn macs(&self) -> usize {
        let c = &self.cfg;
        let hw = self.feat * self.feat;
        let (d, nbu, ntd) = (c.d_td as usize, c.n_bu as usize, c.n_td as usize);
        let dense = |l: &Dense| l.p.macs();
        let mut m = self.trunk1.p.macs() + self.trunk2.p.macs() + self.td_head.p.macs();
        m += dense(&self.query1) + dense(&self.query2);
        m += ntd * hw * d; // TD scores
        m += self.lstm_td.macs() + self.lstm_j.macs() + self.lstm_s.macs() + dense(&self.head_j);
        if let Some(bu) = &self.bu {
            m += bu.head.p.macs() + nbu * hw * d + bu.cell.macs();
        }
        let attn = |b: &AttnBlock, n_q: usize, n_k: usize| {
            let d = b.mha.d;
            n_q * d * d + 2 * n_k * d * d + 2 * n_q * n_k * d + n_q * d * d
        };
        let ffn = |f: &FfnBlock, n: usize| n * (dense(&f.w1) + dense(&f.w2));
        match &self.fusion {
            FusionPlan::None => {}
            FusionPlan::Mlp(f) => m += dense(&f.w1) + dense(&f.w2),
            FusionPlan::Transformer(t) => {
                m += attn(&t.enc_sa, nbu, nbu) + ffn(&t.enc_ffn, nbu);
                m += attn(&t.dec_sa, ntd, ntd) + attn(&t.dec_ca, ntd, nbu) + ffn(&t.dec_ffn, ntd);
            }
        }
        m
    }
}
