//! `a3 quantize`: a trained f32 checkpoint becomes a fixed-point model blob.
//!
//! 1. **Calibrate** ([`calibrate`]): run the trainer's own forward step
//!    ([`A3Model::forward_step`]) over whole demonstration sequences in tick
//!    order with the recurrent state carried, and record the range of every
//!    activation point ([`Act`]).
//! 2. **Choose formats** ([`choose_formats`]): int8 affine for the CNN's maps
//!    (min/max) but the BU head's (int16 symmetric over a range clipped at
//!    [`BU_WINDOW_TAUS`] below the peaks: the softmax at τ_BU = 0.01 makes an
//!    int8 step of its logits ~4 τ), int16 symmetric for everything after the CNN (max |x| with
//!    [`HEADROOM_I16`]), fixed formats where the kernel defines one (Q15 maps,
//!    points and hidden states, Q14 joints, Q3.12 gates, a power-of-two cell).
//! 3. **Quantize** ([`build_spec`]): weights symmetric int8 per output row,
//!    biases int32 at the accumulator scale, LayerNorm gains int16, slot
//!    embeddings int16 at their token stream's scale, and every multiplier the
//!    step reads where `runtime::step`'s module docs say it lives.
//! 4. **Measure** ([`report::fidelity`]): the fixed-point step against the
//!    f32 step on held-out sequences, point by point.
//!
//! Why int16 (not int8) where it is used: after the CNN every activation feeds a
//! softmax with a small temperature (attention logits, coordinates) or a
//! 120-tick recurrence (LSTM state), where int8's 2^−7 steps either move a
//! peaked map by a cell or re-enter the state every tick (system.md measured
//! 1.9 % joint RMSE at int8 against 0.5 % with int16 there). The CNN's maps are
//! the bulk of the RAM and MACs and tolerate int8.
#![deny(unsafe_code, missing_docs)]
pub mod inspect;
pub mod pipeline;
pub mod report;

use a3rnn_data::blob_writer::{BlobSpec, HostTensor, TensorData};
use a3rnn_data::dataset::Episode;
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::blob::{ActRepr, DType, JointIo, Kind, Quant};
use a3rnn_runtime::config::{Fusion, JointBounds};
use a3rnn_runtime::fixed::Requant;
use a3rnn_runtime::kernels::attention_pool_s16::{bu_pool_requant, td_requant};
use a3rnn_runtime::kernels::mha_s16::MhaParams;
use a3rnn_runtime::kernels::spatial_softmax_s16::spatial_requant_i16;
use a3rnn_runtime::layers::{self, Linear};
use a3rnn_runtime::params::Param;
use a3rnn_train::api::ParamStore;
use a3rnn_train::model::{A3Model, StepState, LOG_TAU_TD};
use anyhow::{anyhow, bail, Context, Result};
use std::collections::BTreeMap;

/// Headroom over the calibrated max |x| of int16 activations: closed loop
/// visits states a little beyond the demonstrations, and int16 has bits to
/// spare (a 25 % margin costs 0.3 bit).
pub const HEADROOM_I16: f64 = 1.25;
/// How far below a channel's peak (in units of τ_BU) the BU logits' int16
/// range reaches: `e^-40` ≈ 4e-18, far below a Q15 map entry.
pub const BU_WINDOW_TAUS: f64 = 40.0;
/// Q15 scale (probabilities, maps, hidden states): `runtime::fixed`'s.
pub const Q15: f64 = a3rnn_runtime::fixed::Q15_SCALE;
/// Scale of the normalised joints (Q14): `runtime::units`'.
pub const Q14: f64 = a3rnn_runtime::units::JOINT_NORM_SCALE;
/// Scale of the LSTM gate pre-activations (Q3.12): `runtime::fixed`'s.
pub const Q12: f64 = a3rnn_runtime::fixed::Q3_12_SCALE;

/// Observed range of one activation point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Range {
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// For the BU logits: the lowest per-channel, per-frame maximum (a
    /// small-temperature softmax only sees values near its channel's peak).
    pub min_peak: f64,
}

impl Range {
    fn empty() -> Range {
        Range {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            min_peak: f64::INFINITY,
        }
    }
    /// Record the per-channel maxima of an HWC map of `c` channels.
    fn add_peaks(&mut self, x: &[f32], c: usize) {
        for ch in 0..c {
            let m = x
                .iter()
                .skip(ch)
                .step_by(c)
                .fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            self.min_peak = self.min_peak.min(m as f64);
        }
    }
    fn add(&mut self, x: &[f32]) {
        for &v in x {
            self.min = self.min.min(v as f64);
            self.max = self.max.max(v as f64);
        }
    }
    /// Largest magnitude (at least a tiny positive number).
    pub fn max_abs(&self) -> f64 {
        self.min.abs().max(self.max.abs()).max(1e-6)
    }
}

/// Calibrated ranges of every activation point the f32 step produced.
pub type Calibration = BTreeMap<Act, Range>;

/// Frame `t` of an episode recorded at `img × img` pixels.
pub fn frame(e: &Episode, t: usize, img: usize) -> &[u8] {
    let fl = img * img * 3;
    &e.images[t * fl..(t + 1) * fl]
}

/// The joints an episode's tick feeds the model (normalised with `bounds`).
pub fn model_joints(bounds: &JointBounds, e: &Episode, t: usize) -> Vec<f32> {
    bounds.normalize(&e.joints[t]).to_vec()
}

/// Run the f32 step over whole episodes (state carried, zero at each start)
/// and record every activation's range.
pub fn calibrate(
    model: &A3Model,
    params: &ParamStore,
    bounds: &JointBounds,
    episodes: &[&Episode],
    mut progress: impl FnMut(),
) -> Calibration {
    let mut cal = Calibration::new();
    for e in episodes {
        let mut st = StepState::default();
        for t in 0..e.len() {
            let j = model_joints(bounds, e, t);
            let nbu = model.cfg.n_bu as usize;
            let img = frame(e, t, model.cfg.img as usize);
            model.forward_step(params, &mut st, img, &j, &mut |a, x| {
                let r = cal.entry(a).or_insert_with(Range::empty);
                r.add(x);
                if a == Act::BuFeat {
                    r.add_peaks(x, nbu);
                }
            });
            progress();
        }
    }
    cal
}

/// Storage format of one activation point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Format {
    /// Storage dtype.
    pub dtype: DType,
    /// Real scale.
    pub scale: f64,
    /// Zero point (int8 affine only).
    pub zero_point: i32,
}

impl Format {
    fn i16(scale: f64) -> Format {
        Format {
            dtype: DType::I16,
            scale,
            zero_point: 0,
        }
    }
    /// Real value of a stored integer.
    pub fn real(&self, q: i32) -> f64 {
        self.scale * (q - self.zero_point) as f64
    }
}

/// Why each format was chosen (the report prints it).
pub fn why(act: Act) -> &'static str {
    use Act::*;
    match act {
        Image => "int8: the camera's 8 bits, exact",
        Trunk1 | Trunk2 | TdFeat => "int8 affine: CNN maps, min/max calibrated",
        BuFeat => "int16: BU logits, softmax at tau_BU (an int8 step was ~4 tau); from 40 tau_BU below the lowest channel peak (lower values clip on purpose)",
        BuMap | TdMap => "Q15: softmax maps",
        BuPoints | TdPoints => "Q15: coordinates in [0,1]",
        Joints => "Q14: normalised joints (room to leave [0,1])",
        LstmTdCell | LstmBuCell | LstmJCell | LstmSCell => {
            "int16 2^-k: LSTM cell, 120-tick recurrence"
        }
        LstmTdHidden | LstmBuHidden | LstmJHidden | LstmSHidden => "Q15: LSTM hidden state",
        EncProbs | DecProbs | DecCaProbs => "Q0.31 inside the kernel: attention weights",
        _ => "int16: feeds a small-temperature softmax or the recurrence",
    }
}

/// Cell fraction bits: the finest format whose range holds the calibrated
/// |c| with headroom.
fn cell_bits(r: &Range) -> u32 {
    let need = r.max_abs() * HEADROOM_I16;
    (8..=15u32)
        .rev()
        .find(|&k| need < (1u32 << (15 - k)) as f64)
        .unwrap_or(8)
}

/// The storage format of every activation point (module docs).
pub fn choose_formats(model: &A3Model, cal: &Calibration) -> Result<BTreeMap<Act, Format>> {
    use Act::*;
    let mut f = BTreeMap::new();
    for (&a, r) in cal {
        let fmt = match a {
            Image => Format {
                dtype: DType::I8,
                scale: 1.0 / 255.0,
                zero_point: -128,
            },
            BuFeat => {
                // The BU softmax (τ_BU) sees only values within a few tens of
                // τ of each channel's peak; anything lower contributes below
                // e^-BU_WINDOW_TAUS and may clip. int16 (symmetric) then
                // resolves the peaks far below τ, which is what moves the BU
                // points; the headroom keeps a brighter peak than calibration
                // saw from saturating into a tie.
                let hi = r.max.max(0.0);
                let floor = r.min_peak - BU_WINDOW_TAUS * model.cfg.tau_bu as f64;
                let lo = r.min.min(0.0).max(floor.min(hi - 1e-6));
                Format::i16((hi.max(-lo) * HEADROOM_I16 / 32767.0).max(1e-8))
            }
            Trunk1 | Trunk2 | TdFeat => {
                let (lo, hi) = (r.min.min(0.0), r.max.max(0.0));
                let scale = ((hi - lo) / 255.0).max(1e-8);
                let zp = (-128.0 - lo / scale).round().clamp(-128.0, 127.0) as i32;
                Format {
                    dtype: DType::I8,
                    scale,
                    zero_point: zp,
                }
            }
            BuMap | TdMap | EncProbs | DecProbs | DecCaProbs => Format::i16(Q15),
            BuPoints | TdPoints => Format::i16(1.0 / a3rnn_runtime::coords::COORD_ONE as f64),
            Joints => Format::i16(Q14),
            LstmTdHidden | LstmBuHidden | LstmJHidden | LstmSHidden => Format::i16(Q15),
            LstmTdCell | LstmBuCell | LstmJCell | LstmSCell => {
                Format::i16(1.0 / (1u64 << cell_bits(r)) as f64)
            }
            LstmTdGates | LstmBuGates | LstmJGates | LstmSGates => Format::i16(Q12),
            _ => Format::i16(r.max_abs() * HEADROOM_I16 / 32767.0),
        };
        f.insert(a, fmt);
    }
    // Variant (4): q_BU joins q_TD's scale inside the MLP, so q_TD's scale
    // covers both (the conversion then never saturates).
    if model.cfg.variant.fusion() == Fusion::Mlp {
        let s = f[&TdQueries].scale.max(f[&BuQueries].scale);
        f.insert(TdQueries, Format::i16(s));
    }
    // The attention weights live inside the kernel (Q0.31); their entries
    // carry the score exponent's multiplier.
    if model.cfg.variant.fusion() == Fusion::Transformer {
        for a in [EncProbs, DecProbs, DecCaProbs] {
            f.insert(a, Format::i16(Q15));
        }
    }
    Ok(f)
}

fn rq(x: f64, what: &str) -> Result<Requant> {
    Requant::from_f64(x).ok_or_else(|| anyhow!("multiplier {x:e} of {what} is out of range"))
}

/// Per-row symmetric int8: values and each row's scale.
fn quant_rows(w: &[f32], rows: usize) -> (Vec<i8>, Vec<f64>) {
    let cols = w.len() / rows.max(1);
    let mut q = Vec::with_capacity(w.len());
    let mut s = Vec::with_capacity(rows);
    for row in w.chunks(cols.max(1)) {
        let m = row.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        let sc = if m > 0.0 { m / 127.0 } else { 1.0 };
        s.push(sc);
        q.extend(
            row.iter()
                .map(|&v| (v as f64 / sc).round().clamp(-127.0, 127.0) as i8),
        );
    }
    (q, s)
}

/// OIHW → OHWI (the conv kernel's layout).
fn ohwi(w: &[f32], o: usize, i: usize) -> Vec<f32> {
    let mut out = vec![0.0; w.len()];
    for oc in 0..o {
        for ic in 0..i {
            for k in 0..9 {
                out[(oc * 9 + k) * i + ic] = w[(oc * i + ic) * 9 + k];
            }
        }
    }
    out
}

struct Builder<'a> {
    params: &'a ParamStore,
    fmt: &'a BTreeMap<Act, Format>,
    tensors: Vec<HostTensor>,
    /// The single multipliers of activation entries.
    act_rq: BTreeMap<Act, Requant>,
}

impl Builder<'_> {
    fn w(&self, p: Param) -> Result<&[f32]> {
        let i = self
            .params
            .index(p.name())
            .ok_or_else(|| anyhow!("the checkpoint has no {}", p.name()))?;
        Ok(&self.params.values[i])
    }
    fn s(&self, a: Act) -> Result<f64> {
        self.fmt
            .get(&a)
            .map(|f| f.scale)
            .ok_or_else(|| anyhow!("no calibration for {}", a.name()))
    }
    fn push(&mut self, param: Param, kind: Kind, scale: f64, requant: Requant, data: TensorData) {
        self.tensors.push(HostTensor {
            param,
            kind,
            quant: Quant {
                scale: scale as f32,
                zero_point: 0,
                requant,
            },
            data,
        });
    }
    /// A weight quantized per row, its bias at `s_in(row)·s_w[row]`, and the
    /// per-row multipliers `s_in(row)·s_w[row]·gain(row)`.
    fn layer(
        &mut self,
        Linear { w, b }: Linear,
        values: Vec<f32>,
        rows: usize,
        s_in: &dyn Fn(usize) -> f64,
        gain: &dyn Fn(usize) -> f64,
        tensor_rq: Requant,
    ) -> Result<()> {
        let (q, sw) = quant_rows(&values, rows);
        let bias = self.w(b)?;
        if bias.len() != rows {
            bail!(
                "{} has {} entries, {} has {rows} rows",
                b.name(),
                bias.len(),
                w.name()
            );
        }
        let qb: Vec<i32> = (0..rows)
            .map(|r| {
                let v = bias[r] as f64 / (s_in(r) * sw[r]);
                v.round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
            })
            .collect();
        let mut mults = Vec::with_capacity(rows);
        let mut shifts = Vec::with_capacity(rows);
        for (r, s) in sw.iter().enumerate() {
            let m = rq(s_in(r) * s * gain(r), w.name())?;
            mults.push(m.mult);
            shifts.push(m.shift);
        }
        let smax = sw.iter().cloned().fold(0.0, f64::max);
        self.push(w, Kind::Values, smax, tensor_rq, TensorData::I8(q));
        self.push(
            w,
            Kind::ChannelMult,
            0.0,
            Requant::default(),
            TensorData::I32(mults),
        );
        self.push(
            w,
            Kind::ChannelShift,
            0.0,
            Requant::default(),
            TensorData::I8(shifts),
        );
        self.push(
            b,
            Kind::Values,
            0.0,
            Requant::default(),
            TensorData::I32(qb),
        );
        Ok(())
    }
    /// A layer the step does not run (the next-point prediction heads, which
    /// only the training losses read): int8 rows and an int32 bias, no
    /// multipliers (saves flash; the blob format requires the tensors).
    fn unused(&mut self, Linear { w, b }: Linear, s_in: f64) -> Result<()> {
        let rows = self.w(b)?.len();
        let (q, sw) = quant_rows(self.w(w)?, rows);
        let qb: Vec<i32> = self
            .w(b)?
            .iter()
            .zip(&sw)
            .map(|(&v, s)| (v as f64 / (s_in * s)).round() as i32)
            .collect();
        let smax = sw.iter().cloned().fold(0.0, f64::max);
        self.push(w, Kind::Values, smax, Requant::default(), TensorData::I8(q));
        self.push(
            b,
            Kind::Values,
            0.0,
            Requant::default(),
            TensorData::I32(qb),
        );
        Ok(())
    }
    fn dense(&mut self, l: Linear, s_in: f64, s_out: f64) -> Result<()> {
        let v = self.w(l.w)?.to_vec();
        let rows = self.w(l.b)?.len();
        self.layer(l, v, rows, &|_| s_in, &|_| 1.0 / s_out, Requant::default())
    }
    /// An MLP reading `s_in`; its hidden and output points' scales.
    fn mlp(&mut self, m: &layers::Mlp, s_in: f64) -> Result<()> {
        let s_h = self.s(m.l1.output)?;
        self.dense(m.l1.wb, s_in, s_h)?;
        self.dense(m.l2.wb, s_h, self.s(m.l2.output)?)
    }
    fn conv(&mut self, l: &layers::Conv) -> Result<()> {
        let (s_in, s_out) = (self.s(l.input)?, self.s(l.output)?);
        let o = self.w(l.wb.b)?.len();
        let wv = self.w(l.wb.w)?;
        let i = wv.len() / (9 * o);
        let v = ohwi(wv, o, i);
        self.layer(l.wb, v, o, &|_| s_in, &|_| 1.0 / s_out, Requant::default())
    }
    fn ln(&mut self, l: &layers::Norm) -> Result<()> {
        let (w, b, out) = (l.wb.w, l.wb.b, l.output);
        let g = self.w(w)?.to_vec();
        let beta = self.w(b)?.to_vec();
        let m = g.iter().fold(0.0f64, |m, &v| m.max((v as f64).abs()));
        let sg = if m > 0.0 { m / 32767.0 } else { 1.0 };
        let qg: Vec<i16> = g.iter().map(|&v| (v as f64 / sg).round() as i16).collect();
        let qb: Vec<i32> = beta
            .iter()
            .map(|&v| (v as f64 / (sg * Q12)).round() as i32)
            .collect();
        let r = rq(sg * Q12 / self.s(out)?, w.name())?;
        self.push(w, Kind::Values, sg, r, TensorData::I16(qg));
        self.push(
            b,
            Kind::Values,
            sg * Q12,
            Requant::default(),
            TensorData::I32(qb),
        );
        Ok(())
    }
    fn embed(&mut self, p: Param, at: Act) -> Result<()> {
        let s = self.s(at)?;
        let q: Vec<i16> = self
            .w(p)?
            .iter()
            .map(|&v| (v as f64 / s).round().clamp(-32768.0, 32767.0) as i16)
            .collect();
        self.push(p, Kind::Values, s, Requant::default(), TensorData::I16(q));
        Ok(())
    }
    /// An LSTM cell whose input is at `s_x`.
    fn cell(&mut self, l: &layers::Cell, s_x: f64, hidden: usize) -> Result<()> {
        let (wih, whh, b) = (l.wih, l.whh, l.b);
        let rows = 4 * hidden;
        let v = self.w(wih)?.to_vec();
        let ih = Linear { w: wih, b };
        self.layer(ih, v, rows, &|_| s_x, &|_| 1.0 / Q12, Requant::default())?;
        // The recurrent product has no bias of its own: quantize it alone.
        let v = self.w(whh)?.to_vec();
        let (q, sw) = quant_rows(&v, rows);
        let (mut mults, mut shifts) = (Vec::new(), Vec::new());
        for s in &sw {
            let m = rq(Q15 * s / Q12, whh.name())?;
            mults.push(m.mult);
            shifts.push(m.shift);
        }
        let smax = sw.iter().cloned().fold(0.0, f64::max);
        self.push(
            whh,
            Kind::Values,
            smax,
            Requant::default(),
            TensorData::I8(q),
        );
        self.push(
            whh,
            Kind::ChannelMult,
            0.0,
            Requant::default(),
            TensorData::I32(mults),
        );
        self.push(
            whh,
            Kind::ChannelShift,
            0.0,
            Requant::default(),
            TensorData::I8(shifts),
        );
        Ok(())
    }
    /// A pre-LN attention sublayer of heads of width `hd` (module docs of
    /// `runtime::step`: Q rows read the LN's output, K/V rows `kv`'s).
    fn attn(&mut self, a: &layers::Attn, d: usize, hd: usize) -> Result<()> {
        self.ln(&a.ln)?;
        let (s_q_in, s_kv_in) = (self.s(a.ln.output)?, self.s(a.kv.unwrap_or(a.ln.output))?);
        let (s_qkv, s_ctx, s_res) = (self.s(a.qkv)?, self.s(a.ctx)?, self.s(a.res)?);
        let v = self.w(a.in_proj.w)?.to_vec();
        let s_in = |r: usize| if r < d { s_q_in } else { s_kv_in };
        self.layer(
            a.in_proj,
            v,
            3 * d,
            &s_in,
            &|_| 1.0 / s_qkv,
            Requant::default(),
        )?;
        let (score, out) = MhaParams::requants(s_qkv, s_qkv, s_qkv, s_ctx, hd)
            .ok_or_else(|| anyhow!("attention multipliers of {} out of range", a.qkv.name()))?;
        self.act_rq.insert(a.probs, score);
        self.act_rq.insert(a.ctx, out);
        self.dense(a.out_proj, s_ctx, s_res)?;
        let res = rq(self.s(a.residual)? / s_res, a.res.name())?;
        self.act_rq.insert(a.res, res);
        Ok(())
    }
    /// A pre-LN feed-forward sublayer.
    fn ffn(&mut self, f: &layers::Ffn) -> Result<()> {
        self.ln(&f.ln)?;
        let (s_ln, s_h, s_res) = (self.s(f.ln.output)?, self.s(f.hidden)?, self.s(f.res)?);
        self.dense(f.l1, s_ln, s_h)?;
        self.dense(f.l2, s_h, s_res)?;
        let res = rq(self.s(f.residual)? / s_res, f.res.name())?;
        self.act_rq.insert(f.res, res);
        Ok(())
    }
    /// One Transformer layer: its tokens' multiplier, slot embedding,
    /// sublayers and final norm, in the blob's tensor order.
    fn tf_layer(&mut self, l: &layers::TfLayer, d: usize, hd: usize) -> Result<()> {
        let input = rq(self.s(l.tokens)? / self.s(l.input)?, l.input.name())?;
        self.act_rq.insert(l.input, input);
        self.embed(l.embed, l.input)?;
        self.attn(&l.sa, d, hd)?;
        if let Some(ca) = &l.ca {
            self.attn(ca, d, hd)?;
        }
        self.ffn(&l.ffn)?;
        self.ln(&l.norm)
    }
}

/// The τ_TD the step folds in: the learned one, or the model's (the
/// checkpoint's epoch's, when a schedule was still warm).
pub fn tau_td(model: &A3Model, params: &ParamStore) -> f64 {
    match params.index(LOG_TAU_TD) {
        Some(i) if model.learn_tau_td => (params.values[i][0] as f64).exp(),
        _ => model.cfg.tau_td as f64,
    }
}

/// Quantize every tensor and derive every multiplier (module docs), walking
/// the layer declaration (`runtime::layers`) in the blob's tensor order.
pub fn build_spec(
    model: &A3Model,
    params: &ParamStore,
    bounds: &JointBounds,
    fmt: &BTreeMap<Act, Format>,
) -> Result<BlobSpec> {
    use layers::*;
    let cfg = model.cfg;
    let (d, heads) = (cfg.d_td as usize, cfg.heads as usize);
    let (h, hs) = (cfg.lstm_hidden as usize, cfg.shared_hidden as usize);
    let mut bl = Builder {
        params,
        fmt,
        tensors: Vec::new(),
        act_rq: BTreeMap::new(),
    };
    for l in [&TRUNK1, &TRUNK2, &TD_HEAD] {
        bl.conv(l)?;
    }
    if cfg.variant.has_bu() {
        bl.conv(&BU_HEAD)?;
        let map = spatial_requant_i16(bl.s(BU_HEAD.output)?, cfg.tau_bu as f64)
            .ok_or_else(|| anyhow!("BU softmax multiplier out of range"))?;
        bl.act_rq.insert(Act::BuMap, map);
        let pool = bu_pool_requant(bl.s(TD_HEAD.output)?, bl.s(Act::BuQueries)?)
            .ok_or_else(|| anyhow!("BU pooling multiplier out of range"))?;
        bl.act_rq.insert(Act::BuQueries, pool);
    }
    bl.mlp(&QUERY_MLP, Q15)?;
    let s_qa = match cfg.variant.fusion() {
        Fusion::None => bl.s(QUERY_MLP.l2.output)?,
        Fusion::Mlp => {
            // q_BU joins q_TD's scale on the way in: the first layer's
            // tensor multiplier (`choose_formats` made q_TD's cover both).
            let m = &FUSION_MLP;
            let s_tdq = bl.s(QUERY_MLP.l2.output)?;
            let bu_rq = rq(bl.s(Act::BuQueries)? / s_tdq, "fusion.mlp input")?;
            let v = bl.w(m.l1.wb.w)?.to_vec();
            let rows = bl.w(m.l1.wb.b)?.len();
            let s_fh = bl.s(m.l1.output)?;
            bl.layer(m.l1.wb, v, rows, &|_| s_tdq, &|_| 1.0 / s_fh, bu_rq)?;
            bl.dense(m.l2.wb, s_fh, bl.s(m.l2.output)?)?;
            bl.s(m.l2.output)?
        }
        Fusion::Transformer => {
            for l in [&ENCODER, &DECODER] {
                bl.tf_layer(l, d, d / heads)?;
            }
            bl.s(DECODER.norm.output)?
        }
    };
    let tau = tau_td(model, params);
    let td = td_requant(s_qa, bl.s(TD_HEAD.output)?, d, tau)
        .ok_or_else(|| anyhow!("TD attention multiplier out of range (τ_TD {tau})"))?;
    bl.act_rq.insert(Act::TdMap, td);
    bl.cell(&LSTM_TD, Q15, h)?;
    if cfg.variant.has_bu() {
        bl.cell(&LSTM_BU, Q15, h)?;
        bl.unused(HEAD_BU.wb, Q15)?;
    }
    bl.cell(&LSTM_J, Q14, h)?;
    bl.cell(&LSTM_SHARED, Q15, hs)?;
    bl.unused(HEAD_TD.wb, Q15)?;
    let s_pj = bl.s(HEAD_J.output)?;
    bl.dense(HEAD_J.wb, Q15, s_pj)?;
    let feedback = rq(s_pj / Q14, "head.j feedback")?;
    bl.act_rq.insert(HEAD_J.output, feedback);
    for c in CELLS {
        if let Some(f) = fmt.get(&c.c) {
            let k = (1.0 / f.scale).log2().round() as i32;
            let cell = Requant::new_checked(1 << 30, (1 - k) as i8).context("cell format")?;
            bl.act_rq.insert(c.c, cell);
        }
    }
    let joint_io = JointIo::table_from_bounds(bounds, s_pj)
        .map_err(|dim| anyhow!("joint dimension {dim}: its bounds give no valid integer map"))?;
    let acts = fmt
        .iter()
        .map(|(&act, f)| ActRepr {
            act,
            dtype: f.dtype,
            quant: Quant {
                scale: f.scale as f32,
                zero_point: f.zero_point,
                requant: bl.act_rq.get(&act).copied().unwrap_or_default(),
            },
        })
        .collect();
    Ok(BlobSpec {
        config: cfg,
        bounds: *bounds,
        joint_io,
        tensors: bl.tensors,
        acts,
        recipe: a3rnn_runtime::blob::Recipe {
            blind_ticks: model.blind_ticks.min(u16::MAX as usize) as u16,
            blind_frames: model.blind_frames,
        },
    })
}

#[cfg(test)]
mod tests;

/// A blob of a freshly initialised model of `cfg` (seed `seed`), calibrated
/// on `episodes` by the same code as `a3 quantize`: for tests and benchmarks
/// that need a runnable blob of a given shape without training one.
pub fn quantize_initialised(
    cfg: a3rnn_runtime::config::ModelConfig,
    seed: u64,
    episodes: &[&Episode],
) -> Result<Vec<u8>> {
    use a3rnn_train::api::Trainable;
    let model = A3Model::new(cfg, false);
    let params = model.init(seed);
    let bounds = a3rnn_data::dataset::compute_bounds(
        &episodes.iter().map(|e| (*e).clone()).collect::<Vec<_>>(),
    );
    let cal = calibrate(&model, &params, &bounds, episodes, || {});
    let fmt = choose_formats(&model, &cal)?;
    Ok(a3rnn_data::blob_writer::write_blob(&build_spec(
        &model, &params, &bounds, &fmt,
    )?)?)
}
