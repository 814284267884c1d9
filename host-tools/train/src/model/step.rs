//! The closed loop (model.md "One control tick"): the recurrent state carried
//! between ticks, with the H-LSTM's cells by name, and the one f32 step of the
//! model on one frame. `Trainable::step` (eval, `control/`) and the quantizer
//! (calibration, fidelity report) both run [`A3Model::forward_step`].
//!
//! The step is the training graph's forward at `B = T = 1` written once more
//! on buffers sized at the first tick ([`StepScratch`], kept in the state), so
//! a tick allocates nothing after the first. It calls the ops the graph calls,
//! in the graph's order and with the same arguments (the same `gemm`s with
//! `Par::Seq`, the same LayerNorm, attention, LSTM and softmax kernels, the
//! fed-back prediction by `head_j_row`, the reported one by `linear`), so its
//! outputs, state and activations are the graph's to the bit:
//! `tests::the_step_is_the_training_graph_to_the_bit` compares every variant
//! against [`A3Model::run`] over whole sequences with blind ticks and frames.
//!
//! It hands out the activation at every runtime [`Act`] point in the layout
//! the fixed-point step reports it (`runtime::step::ActData`: conv outputs
//! HWC, maps CHW, tokens row-major, Q/K/V as `[3][n][d]` — cross-attention
//! `[q; k; v]` with `n_td` then `n_bu` rows — points `[x, y]`).
use super::heads::head_j_row;
use super::metrics::query_bu_cos_into;
use super::weights::{Cell, Ffn, Lin, Mha, W};
use super::A3Model;
use crate::api::{ParamStore, TickView};
use crate::ops::activations::{leaky_relu, relu};
use crate::ops::conv2d::{self, ConvGeom, ConvWs};
use crate::ops::mha::{self, MhaDims};
use crate::ops::spatial_softmax::{self, Scores};
use crate::ops::{attention_pool, layernorm, linear, lstm, Scalar};
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::config::Fusion;
use a3rnn_runtime::layers;
use faer::Par;

/// One LSTM cell's state, f32.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellState {
    /// Hidden state.
    pub h: Vec<f32>,
    /// Cell state.
    pub c: Vec<f32>,
}

impl CellState {
    /// Zeros of width `n`, reusing the buffers.
    fn zero(&mut self, n: usize) {
        for v in [&mut self.h, &mut self.c] {
            v.clear();
            v.resize(n, 0.0);
        }
    }
}

/// Closed-loop recurrent state (all cells), f32.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepState {
    /// LSTM_TD.
    pub td: CellState,
    /// LSTM_BU (zeros for A²RNN).
    pub bu: CellState,
    /// LSTM_J.
    pub j: CellState,
    /// LSTM_shared.
    pub shared: CellState,
    /// Ticks stepped since the episode began.
    pub tick: usize,
    /// The last joint prediction (normalised), fed back while `tick < blind_ticks`.
    pub jhat: Vec<f32>,
    /// The episode's first frame, shown again while `tick < blind_ticks` with
    /// `blind_frames`.
    pub first_frame: Vec<u8>,
    /// The step's buffers (no state: kept here so a tick need not allocate).
    pub scratch: StepScratch,
}

impl StepState {
    /// Back to the first tick of an episode, keeping every buffer.
    pub fn reset(&mut self) {
        for cell in [&mut self.td, &mut self.bu, &mut self.j, &mut self.shared] {
            cell.h.iter_mut().for_each(|v| *v = 0.0);
            cell.c.iter_mut().for_each(|v| *v = 0.0);
        }
        self.tick = 0;
        self.jhat.clear();
    }
}

/// The buffers of one tick, sized at the first tick and reused; they carry
/// nothing from one tick to the next.
#[derive(Clone, Debug, Default)]
pub struct StepScratch {
    x: Vec<f32>,
    a1: Vec<f32>,
    a2: Vec<f32>,
    ftd: Vec<f32>,
    fbu: Vec<f32>,
    mbu: Vec<f32>,
    ptbu: Vec<f32>,
    qbu: Vec<f32>,
    q1: Vec<f32>,
    qtd: Vec<f32>,
    qa: Vec<f32>,
    fcat: Vec<f32>,
    fh: Vec<f32>,
    /// Transformer residual streams and the encoder's output.
    r0: Vec<f32>,
    r1: Vec<f32>,
    eo: Vec<f32>,
    tx: Sublayer,
    sc: Vec<f32>,
    atd: Vec<f32>,
    pttd: Vec<f32>,
    xin: Vec<f32>,
    gates: Vec<f32>,
    hn: Vec<f32>,
    cn: Vec<f32>,
    jfb: Vec<f32>,
    conv: ConvWs<f32>,
    view: TickView,
}

/// Scratch never differs in meaning, so two states compare by their state alone.
impl PartialEq for StepScratch {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// Buffers of one Transformer sublayer.
#[derive(Clone, Debug, Default)]
struct Sublayer {
    y: Vec<f32>,
    xh: Vec<f32>,
    rs: Vec<f32>,
    qkv: Vec<f32>,
    att: Vec<f32>,
    o: Vec<f32>,
    out: Vec<f32>,
    hid: Vec<f32>,
}

/// `v` as `n` zeros, within its capacity after the first tick. (Zeroed as the
/// graph's fresh buffers are, whether or not an op reads its output first.)
fn zeroed(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    v.clear();
    v.resize(n, 0.0);
    v
}

/// `r = a + b` elementwise, as the graph's `add`.
fn add_into(a: &[f32], b: &[f32], r: &mut Vec<f32>) {
    r.clear();
    r.extend(a.iter().zip(b).map(|(&x, &y)| x + y));
}

fn lin(l: &Lin<&[f32]>, x: &[f32], rows: usize, y: &mut Vec<f32>) {
    linear::forward(x, rows, l.w, l.b, zeroed(y, rows * l.b.len()), Par::Seq);
}

fn ln(l: &Lin<&[f32]>, x: &[f32], rows: usize, y: &mut Vec<f32>, t: &mut Sublayer) {
    let n = x.len();
    let (ys, xh, rs) = (zeroed(y, n), zeroed(&mut t.xh, n), zeroed(&mut t.rs, rows));
    layernorm::forward(x, l.w, l.b, ys, xh, rs);
}

fn conv(g: ConvGeom, l: &Lin<&[f32]>, x: &[f32], y: &mut Vec<f32>, ws: &mut ConvWs<f32>) {
    conv2d::forward(&g, x, 1, l.w, l.b, zeroed(y, g.out_len()), ws, Par::Seq);
}

/// Pre-LN attention sublayer `r = x + out(attn(LN(x), kv))` of the layer
/// `decl` (its points go to `probe`); `kv` are the cross-attention's
/// keys/values source (`None`: self-attention).
#[allow(clippy::too_many_arguments)]
fn attn_block(
    (lw, w): (&Lin<&[f32]>, &Mha<&[f32]>),
    decl: &layers::Attn,
    x: &[f32],
    kv: Option<&[f32]>,
    (n_q, n_k, heads): (usize, usize, usize),
    probe: &mut dyn FnMut(Act, &[f32]),
    t: &mut Sublayer,
    r: &mut Vec<f32>,
) {
    let d = x.len() / n_q;
    let mut y = std::mem::take(&mut t.y);
    ln(lw, x, n_q, &mut y, t);
    t.y = y;
    probe(decl.ln.output, &t.y);
    let (wi, bi) = (w.inp.w, w.inp.b);
    let qkv = zeroed(&mut t.qkv, (n_q + 2 * n_k) * d);
    let (q, kvb) = qkv.split_at_mut(n_q * d);
    let (k, v) = kvb.split_at_mut(n_k * d);
    let src = kv.unwrap_or(&t.y);
    linear::forward(&t.y, n_q, &wi[..d * d], &bi[..d], q, Par::Seq);
    linear::forward(src, n_k, &wi[d * d..2 * d * d], &bi[d..2 * d], k, Par::Seq);
    linear::forward(src, n_k, &wi[2 * d * d..], &bi[2 * d..], v, Par::Seq);
    probe(decl.qkv, &t.qkv);
    let m = MhaDims {
        nb: 1,
        lq: n_q,
        lk: n_k,
        d,
        heads,
    };
    let (q, kvb) = t.qkv.split_at(n_q * d);
    let (k, v) = kvb.split_at(n_k * d);
    let (att, o) = (zeroed(&mut t.att, m.att_len()), zeroed(&mut t.o, n_q * d));
    mha::forward(&m, q, k, v, att, o);
    probe(decl.ctx, &t.o);
    lin(&w.out, &t.o, n_q, &mut t.out);
    add_into(x, &t.out, r);
    probe(decl.res, r);
}

/// Pre-LN feed-forward sublayer `r = x + W2 relu(W1 LN(x))` of the layer `decl`.
fn ffn_block(
    (lw, w): (&Lin<&[f32]>, &Ffn<&[f32]>),
    decl: &layers::Ffn,
    x: &[f32],
    n: usize,
    probe: &mut dyn FnMut(Act, &[f32]),
    t: &mut Sublayer,
    r: &mut Vec<f32>,
) {
    let mut y = std::mem::take(&mut t.y);
    ln(lw, x, n, &mut y, t);
    t.y = y;
    probe(decl.ln.output, &t.y);
    lin(&w.l1, &t.y, n, &mut t.hid);
    relu(&mut t.hid);
    probe(decl.hidden, &t.hid);
    lin(&w.l2, &t.hid, n, &mut t.out);
    add_into(x, &t.out, r);
    probe(decl.res, r);
}

/// One LSTM step of `cell` on input `x` (the graph's `CellTape::step` at
/// `B = 1`); its cell and hidden states go to `probe` as `decl`'s points.
fn cell_step(
    (w, decl): (&Cell<&[f32]>, &layers::Cell),
    x: &[f32],
    cell: &mut CellState,
    gates: &mut Vec<f32>,
    hn: &mut Vec<f32>,
    cn: &mut Vec<f32>,
    probe: &mut dyn FnMut(Act, &[f32]),
) {
    let hd = cell.h.len();
    let (g, c, h) = (zeroed(gates, 4 * hd), zeroed(cn, hd), zeroed(hn, hd));
    lstm::forward(x, &cell.h, &cell.c, w.wih, w.whh, w.b, 1, g, c, h);
    // Copied, not swapped: swapping would move capacities between cells of
    // different widths and make later ticks allocate.
    cell.h.copy_from_slice(hn);
    cell.c.copy_from_slice(cn);
    probe(decl.c, &cell.c);
    probe(decl.h, &cell.h);
}

impl A3Model {
    /// The state at the first tick of an episode.
    pub(super) fn zero_step_state(&self) -> StepState {
        let mut st = StepState::default();
        self.size_cells(&mut st);
        st
    }

    /// Cells of the model's widths (zeros) unless they already have them.
    fn size_cells(&self, st: &mut StepState) {
        let (h, hs) = (
            self.cfg.lstm_hidden as usize,
            self.cfg.shared_hidden as usize,
        );
        for (cell, n) in [
            (&mut st.td, h),
            (&mut st.bu, h),
            (&mut st.j, h),
            (&mut st.shared, hs),
        ] {
            if cell.h.len() != n || cell.c.len() != n {
                cell.zero(n);
            }
        }
    }

    /// One closed-loop tick of the f32 model (module docs) on `image` (u8,
    /// `img×img×3`) and the normalised `joints`, with the recurrent state carried
    /// in `state`: blind ticks feed back the previous prediction, blind frames
    /// hold the first frame, τ_TD is the learned one when the store has it.
    /// Every `Act` activation goes through `probe`.
    pub fn forward_step<'s>(
        &self,
        params: &ParamStore,
        state: &'s mut StepState,
        image: &[u8],
        joints: &[f32],
        probe: &mut dyn FnMut(Act, &[f32]),
    ) -> &'s TickView {
        self.size_cells(state);
        let fl = self.cfg.img as usize * self.cfg.img as usize * 3;
        if self.blind_frames && state.tick == 0 {
            state.first_frame.clear();
            state.first_frame.extend_from_slice(&image[..fl]);
        }
        let s = &mut state.scratch;
        let shown = if self.blind_frames && state.tick < self.blind_ticks {
            &state.first_frame[..fl]
        } else {
            &image[..fl]
        };
        s.x.clear();
        s.x.extend(shown.iter().map(|&v| v as f32 / 255.0));
        probe(Act::Image, &s.x);
        // The typed views, borrowed in place (no allocation; one name lookup
        // per tensor per tick, as the graph resolves them once per run).
        let w = W::view(&self.cfg, &params.names, &params.values);
        self.vision(&w, s, probe);
        self.queries(&w, s, &state.shared.h, probe);
        self.attend(&w, s, probe);
        self.hlstm(&w, state, joints, probe);
        &state.scratch.view
    }

    /// CNN trunk, TD head and the BU branch (maps, points, pseudo-queries).
    fn vision(&self, w: &W<f32>, s: &mut StepScratch, probe: &mut dyn FnMut(Act, &[f32])) {
        use layers::{BU_HEAD, TD_HEAD, TRUNK1, TRUNK2};
        let c = &self.cfg;
        let u = |v: u16| v as usize;
        let (img, feat) = (u(c.img), u(c.img) / 2);
        let (t1, t2, nbu, d) = (u(c.trunk1), u(c.trunk2), u(c.n_bu), u(c.d_td));
        let hw = feat * feat;
        let g1 = ConvGeom::new(img, img, 3, t1, 3, TRUNK1.stride as usize, 1);
        conv(g1, &w.trunk1, &s.x, &mut s.a1, &mut s.conv);
        leaky_relu(&mut s.a1);
        probe(TRUNK1.output, &s.a1);
        let g2 = ConvGeom::new(feat, feat, t1, t2, 3, TRUNK2.stride as usize, 1);
        conv(g2, &w.trunk2, &s.a1, &mut s.a2, &mut s.conv);
        leaky_relu(&mut s.a2);
        probe(TRUNK2.output, &s.a2);
        let gt = ConvGeom::new(feat, feat, t2, d, 3, TD_HEAD.stride as usize, 1);
        conv(gt, &w.td_head, &s.a2, &mut s.ftd, &mut s.conv);
        leaky_relu(&mut s.ftd);
        probe(TD_HEAD.output, &s.ftd);
        if !c.variant.has_bu() {
            for v in [&mut s.fbu, &mut s.mbu, &mut s.ptbu, &mut s.qbu] {
                v.clear();
            }
            return;
        }
        let gb = ConvGeom::new(feat, feat, t2, nbu, 3, BU_HEAD.stride as usize, 1);
        conv(gb, &w.bu_head, &s.a2, &mut s.fbu, &mut s.conv);
        probe(BU_HEAD.output, &s.fbu);
        let view = Scores {
            rows: nbu,
            h: feat,
            w: feat,
            rs: 1,
            ps: nbu,
        };
        // The graph's `S::from_f64(1 / τ_BU)`.
        let scale = (1.0 / c.tau_bu as f64) as f32;
        let (m, pt) = (zeroed(&mut s.mbu, nbu * hw), zeroed(&mut s.ptbu, 2 * nbu));
        spatial_softmax::forward(&view, &s.fbu, scale, m, pt);
        probe(Act::BuMap, &s.mbu);
        probe(Act::BuPoints, &s.ptbu);
        let q = zeroed(&mut s.qbu, nbu * d);
        attention_pool::forward(&s.mbu, &s.ftd, nbu, hw, d, q);
        probe(Act::BuQueries, &s.qbu);
    }

    /// The TD queries from the previous shared state `hsh`, fused with the BU
    /// pseudo-queries into `q_A`.
    fn queries(
        &self,
        w: &W<f32>,
        s: &mut StepScratch,
        hsh: &[f32],
        probe: &mut dyn FnMut(Act, &[f32]),
    ) {
        use layers::{FUSION_MLP, QUERY_MLP};
        lin(&w.query1, hsh, 1, &mut s.q1);
        leaky_relu(&mut s.q1);
        probe(QUERY_MLP.l1.output, &s.q1);
        lin(&w.query2, &s.q1, 1, &mut s.qtd);
        probe(QUERY_MLP.l2.output, &s.qtd);
        match self.cfg.variant.fusion() {
            Fusion::None => {
                s.qa.clear();
                s.qa.extend_from_slice(&s.qtd);
            }
            Fusion::Mlp => {
                s.fcat.clear();
                s.fcat.extend_from_slice(&s.qtd);
                s.fcat.extend_from_slice(&s.qbu);
                lin(&w.mlp1, &s.fcat, 1, &mut s.fh);
                leaky_relu(&mut s.fh);
                probe(FUSION_MLP.l1.output, &s.fh);
                lin(&w.mlp2, &s.fh, 1, &mut s.qa);
                probe(FUSION_MLP.l2.output, &s.qa);
            }
            Fusion::Transformer => self.transformer(w, s, probe),
        }
    }

    /// The Transformer fusion of one tick → `q_A` (the encoder over this
    /// frame's BU tokens, then the decoder layer over the TD tokens).
    fn transformer(&self, w: &W<f32>, s: &mut StepScratch, probe: &mut dyn FnMut(Act, &[f32])) {
        use layers::{DECODER as DEC, ENCODER as ENC};
        let c = &self.cfg;
        let (nbu, ntd, heads) = (c.n_bu as usize, c.n_td as usize, c.heads as usize);
        let (t, we, wd) = (&mut s.tx, &w.enc, &w.dec);
        add_into(&s.qbu, w.bu_embed, &mut s.r0);
        probe(ENC.input, &s.r0);
        let dims = (nbu, nbu, heads);
        attn_block(
            (&we.ln1, &we.sa),
            &ENC.sa,
            &s.r0,
            None,
            dims,
            probe,
            t,
            &mut s.r1,
        );
        ffn_block(
            (&we.ln2, &we.ffn),
            &ENC.ffn,
            &s.r1,
            nbu,
            probe,
            t,
            &mut s.r0,
        );
        ln(&we.norm, &s.r0, nbu, &mut s.eo, t);
        probe(ENC.norm.output, &s.eo);
        add_into(&s.qtd, w.td_embed, &mut s.r0);
        probe(DEC.input, &s.r0);
        let dims = (ntd, ntd, heads);
        attn_block(
            (&wd.ln1, &wd.sa),
            &DEC.sa,
            &s.r0,
            None,
            dims,
            probe,
            t,
            &mut s.r1,
        );
        match &DEC.ca {
            Some(ca) => {
                let (x, kv, dims) = (&s.r1, Some(&s.eo[..]), (ntd, nbu, heads));
                attn_block((&wd.ln2, &wd.ca), ca, x, kv, dims, probe, t, &mut s.r0);
            }
            // (The declared decoder has one; without it the stream passes on.)
            None => s.r0.clone_from(&s.r1),
        }
        ffn_block(
            (&wd.ln3, &wd.ffn),
            &DEC.ffn,
            &s.r0,
            ntd,
            probe,
            t,
            &mut s.r1,
        );
        ln(&wd.norm, &s.r1, ntd, &mut s.qa, t);
        probe(DEC.norm.output, &s.qa);
    }

    /// The A² step: TD maps and points of `q_A` on this frame's `f_TD`.
    fn attend(&self, w: &W<f32>, s: &mut StepScratch, probe: &mut dyn FnMut(Act, &[f32])) {
        let c = &self.cfg;
        let (feat, d, ntd) = (c.img as usize / 2, c.d_td as usize, c.n_td as usize);
        let hw = feat * feat;
        // As the graph: the learned τ_TD whenever the store carries it.
        let tau = match w.log_tau {
            Some(v) => v[0].exp(),
            None => c.tau_td,
        };
        let scale = 1.0 / ((d as f32).sqrt() * tau);
        let sc = zeroed(&mut s.sc, ntd * hw);
        f32::gemm(sc, false, &s.qa, false, &s.ftd, true, ntd, hw, d, Par::Seq);
        let view = Scores {
            rows: ntd,
            h: feat,
            w: feat,
            rs: hw,
            ps: 1,
        };
        let (a, pt) = (zeroed(&mut s.atd, ntd * hw), zeroed(&mut s.pttd, 2 * ntd));
        spatial_softmax::forward(&view, &s.sc, scale, a, pt);
        probe(Act::TdMap, &s.atd);
        probe(Act::TdPoints, &s.pttd);
    }

    /// The H-LSTM of one tick on this tick's points and joints (the graph's
    /// `Hlstm::forward_tick` at `B = 1`), the joint head, and the view.
    fn hlstm(
        &self,
        w: &W<f32>,
        st: &mut StepState,
        joints: &[f32],
        probe: &mut dyn FnMut(Act, &[f32]),
    ) {
        use layers::{HEAD_J, LSTM_BU, LSTM_J, LSTM_SHARED, LSTM_TD};
        let (nj, h) = (self.cfg.joints as usize, self.cfg.lstm_hidden as usize);
        let bu = self.cfg.variant.has_bu();
        let StepState {
            td,
            bu: cbu,
            j,
            shared,
            tick,
            jhat,
            scratch: s,
            ..
        } = st;
        let (xin, g, hn, cn) = (&mut s.xin, &mut s.gates, &mut s.hn, &mut s.cn);
        let cat = |xin: &mut Vec<f32>, a: &[f32], b: &[f32]| {
            xin.clear();
            xin.extend_from_slice(a);
            xin.extend_from_slice(b);
        };
        cat(xin, &s.pttd, &shared.h);
        cell_step((&w.lstm_td, &LSTM_TD), xin, td, g, hn, cn, probe);
        if bu {
            cat(xin, &s.ptbu, &shared.h);
            cell_step((&w.lstm_bu, &LSTM_BU), xin, cbu, g, hn, cn, probe);
        }
        xin.clear();
        if *tick > 0 && *tick < self.blind_ticks {
            // The previous prediction plus the graph's noise term `noisy − clean`,
            // here `m − m`: 0, but it keeps the graph's bits (−0 → +0, ∞ → NaN).
            match jhat.len() == nj {
                true => xin.extend_from_slice(jhat),
                false => xin.resize(nj, 0.0),
            }
            #[allow(clippy::eq_op)]
            for (v, &m) in xin.iter_mut().zip(joints) {
                *v += m - m;
            }
        } else {
            xin.extend_from_slice(&joints[..nj]);
        }
        probe(Act::Joints, xin);
        xin.extend_from_slice(&shared.h);
        cell_step((&w.lstm_j, &LSTM_J), xin, j, g, hn, cn, probe);
        xin.clear();
        xin.extend_from_slice(&td.h);
        if bu {
            xin.extend_from_slice(&cbu.h[..h]);
        }
        xin.extend_from_slice(&j.h);
        cell_step((&w.lstm_s, &LSTM_SHARED), xin, shared, g, hn, cn, probe);
        // The graph reports `ĵ` from its batched head (`linear`) and feeds back
        // `head_j_row`'s; both are kept so either matches it to the bit.
        let v = &mut s.view;
        lin(&w.head_j, &j.h, 1, &mut v.joints_next);
        probe(HEAD_J.output, &v.joints_next);
        let jfb = zeroed(&mut s.jfb, nj);
        head_j_row(w.head_j.w, w.head_j.b, &j.h, jfb);
        jhat.clear();
        jhat.extend_from_slice(jfb);
        *tick += 1;
        let pts = |v: &mut Vec<[f32; 2]>, pt: &[f32]| {
            v.clear();
            v.extend(pt.chunks_exact(2).map(|c| [c[0], c[1]]));
        };
        pts(&mut v.td_points, &s.pttd);
        pts(&mut v.bu_points, &s.ptbu);
        v.bu_maps.clear();
        v.bu_maps.extend_from_slice(&s.mbu);
        match bu {
            true => query_bu_cos_into(&s.qa, &s.qbu, self.cfg.d_td as usize, &mut v.query_bu_cos),
            false => v.query_bu_cos.clear(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::tiny_config as tiny;
    use super::super::{BatchData, RunOpts, LOG_TAU_TD, N_TERMS};
    use super::*;
    use crate::api::Trainable;
    use a3rnn_runtime::config::Variant;

    /// One tick of the training graph itself ([`A3Model::run`] at `B = T = 1`,
    /// no loss weights, no noise), with the blind frame held as the step holds it.
    fn graph_tick(
        m: &A3Model,
        params: &ParamStore,
        st: &mut StepState,
        first: &mut Vec<u8>,
        image: &[u8],
        joints: &[f32],
    ) -> TickView {
        if st.tick == 0 {
            *first = image.to_vec();
        }
        let shown = if m.blind_frames && st.tick < m.blind_ticks {
            &first[..]
        } else {
            image
        };
        let data = BatchData::<f32> {
            b: 1,
            t: 1,
            images: shown.iter().map(|&v| v as f32 / 255.0).collect(),
            joints: joints.to_vec(),
            cube_px: vec![[f32::NAN; 2]],
        };
        let opts = RunOpts {
            weights: [0.0; N_TERMS],
            sigma2: 0.1,
            fovea_border: Default::default(),
            learn_tau_td: params.index(LOG_TAU_TD).is_some(),
            tau_td: m.cfg.tau_td as f64,
            joint_noise: 0.0,
            image_noise: 0.0,
            noise_seed: 0,
            blind_ticks: m.blind_ticks,
            blind_frames: false,
        };
        let (names, values) = (&params.names, &params.values);
        m.run(names, values, None, &data, &opts, Some(st), Par::Seq)
            .last
    }

    /// Every float of a view, as bits (`==` would let `-0.0` pass for `0.0`).
    fn bits(v: &TickView) -> Vec<u32> {
        let pts = v.td_points.iter().chain(&v.bu_points).flatten();
        let rest = v
            .joints_next
            .iter()
            .chain(&v.bu_maps)
            .chain(&v.query_bu_cos);
        pts.chain(rest).map(|x| x.to_bits()).collect()
    }

    /// Every cell and the fed-back prediction, as bits.
    fn state_bits(s: &StepState) -> Vec<u32> {
        let cells = [&s.td, &s.bu, &s.j, &s.shared];
        let v = cells.into_iter().flat_map(|c| c.h.iter().chain(&c.c));
        v.chain(&s.jhat).map(|x| x.to_bits()).collect()
    }

    #[test]
    fn the_step_is_the_training_graph_to_the_bit() {
        for v in Variant::ALL {
            for learn_tau in [false, true] {
                let mut model = A3Model::new(tiny(v), learn_tau);
                model.blind_ticks = 3;
                model.blind_frames = true;
                let params = model.init(7);
                let (mut s1, mut s2) = (model.zero_state(), model.zero_state());
                let mut first = Vec::new();
                let mut acts = 0;
                for t in 0..12u32 {
                    let image: Vec<u8> = (0..16 * 16 * 3)
                        .map(|i| ((i as u32 * 37 + t * 11) % 251) as u8)
                        .collect();
                    let joints: Vec<f32> =
                        (0..8).map(|i| 0.1 * i as f32 + 0.01 * t as f32).collect();
                    let a = graph_tick(&model, &params, &mut s1, &mut first, &image, &joints);
                    let b = model.forward_step(&params, &mut s2, &image, &joints, &mut |_, x| {
                        acts += x.len()
                    });
                    assert_eq!(bits(&a), bits(b), "{v:?} tick {t}");
                    assert_eq!(&a, b, "{v:?} tick {t}");
                    assert_eq!(state_bits(&s1), state_bits(&s2), "{v:?} tick {t}");
                    assert_eq!(s1.tick, s2.tick);
                }
                assert!(acts > 0);
            }
        }
    }

    #[test]
    fn a_reset_state_replays_the_episode() {
        let model = A3Model::new(tiny(Variant::A3rnn), false);
        let params = model.init(3);
        let mut st = model.zero_state();
        let run = |st: &mut StepState| {
            (0..4u8)
                .map(|t| {
                    let image = vec![t * 40; 16 * 16 * 3];
                    model.step(&params, st, &image, &[0.1; 8])
                })
                .collect::<Vec<_>>()
        };
        let first = run(&mut st);
        st.reset();
        assert_eq!(run(&mut st), first);
    }
}
