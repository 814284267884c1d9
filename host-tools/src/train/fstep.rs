//! The trainer's closed-loop step, forward only: one tick of the f32 model on
//! one frame, no training graph, handing out the activation at every runtime
//! [`Act`] point in the layout the fixed-point step reports it
//! (`runtime::step::ActData`: conv outputs HWC, maps CHW, tokens row-major,
//! Q/K/V as `[3][n][d]`, points `[x, y]`). The quantizer calibrates on these
//! activations and compares the fixed-point step against them.
//!
//! It is the same model as [`A3Model::run`] (same ops, same parameters, same
//! state type [`StepState`]); `tests::forward_step_matches_the_training_graph`
//! pins the two together over whole sequences for every variant.
use super::api::ParamStore;
use super::model::{A3Model, CellState, StepState, LOG_TAU_TD};
use super::ops::activations::{leaky_relu, relu};
use super::ops::conv2d::{self, ConvGeom, ConvWs};
use super::ops::mha::{self, MhaDims};
use super::ops::spatial_softmax::{self, Scores};
use super::ops::{attention_pool, layernorm, linear, lstm};
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::config::Fusion;
use a3rnn_runtime::params::Param;
use faer::Par;

/// One tick's outputs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FTick {
    /// Predicted next joints, normalised.
    pub joints_next: Vec<f32>,
    /// TD points `[x, y]`.
    pub td_points: Vec<[f32; 2]>,
    /// BU points `[x, y]` (empty for A²RNN).
    pub bu_points: Vec<[f32; 2]>,
}

struct W<'a> {
    ps: &'a ParamStore,
}

impl W<'_> {
    fn p(&self, q: Param) -> &[f32] {
        let i = self
            .ps
            .index(q.name())
            .unwrap_or_else(|| panic!("parameter {} missing", q.name()));
        &self.ps.values[i]
    }
}

fn ln(x: &[f32], n: usize, d: usize, g: &[f32], b: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0; n * d];
    let (mut xh, mut rs) = (vec![0.0; n * d], vec![0.0; n]);
    layernorm::forward(x, g, b, &mut y, &mut xh, &mut rs);
    y
}

fn lin(x: &[f32], rows: usize, w: &[f32], b: &[f32]) -> Vec<f32> {
    let mut y = vec![0.0; rows * b.len()];
    linear::forward(x, rows, w, b, &mut y, Par::Seq);
    y
}

fn points(pt: &[f32]) -> Vec<[f32; 2]> {
    pt.chunks_exact(2).map(|c| [c[0], c[1]]).collect()
}

/// Pre-LN attention sub-block: `x + out(attn(LN(x), kv))`.
#[allow(clippy::too_many_arguments)]
fn attn_block(
    w: &W,
    ps: [Param; 6],
    x: &[f32],
    kv: Option<&[f32]>,
    n_q: usize,
    n_k: usize,
    d: usize,
    heads: usize,
    acts: [Act; 4],
    probe: &mut dyn FnMut(Act, &[f32]),
) -> Vec<f32> {
    let [lw, lb, iw, ib, ow, ob] = ps;
    let y = ln(x, n_q, d, w.p(lw), w.p(lb));
    probe(acts[0], &y);
    let (wi, bi) = (w.p(iw), w.p(ib));
    let src = kv.unwrap_or(&y);
    let q = lin(&y, n_q, &wi[..d * d], &bi[..d]);
    let k = lin(src, n_k, &wi[d * d..2 * d * d], &bi[d..2 * d]);
    let v = lin(src, n_k, &wi[2 * d * d..], &bi[2 * d..]);
    probe(acts[1], &[q.clone(), k.clone(), v.clone()].concat());
    let m = MhaDims {
        nb: 1,
        lq: n_q,
        lk: n_k,
        d,
        heads,
    };
    let (mut att, mut o) = (vec![0.0; m.att_len()], vec![0.0; n_q * d]);
    mha::forward(&m, &q, &k, &v, &mut att, &mut o);
    probe(acts[2], &o);
    let out = lin(&o, n_q, w.p(ow), w.p(ob));
    let r: Vec<f32> = x.iter().zip(&out).map(|(a, b)| a + b).collect();
    probe(acts[3], &r);
    r
}

/// Pre-LN feed-forward sub-block: `x + W2 relu(W1 LN(x))`.
fn ffn_block(
    w: &W,
    ps: [Param; 6],
    x: &[f32],
    n: usize,
    d: usize,
    acts: [Act; 3],
    probe: &mut dyn FnMut(Act, &[f32]),
) -> Vec<f32> {
    let [lw, lb, w1, b1, w2, b2] = ps;
    let y = ln(x, n, d, w.p(lw), w.p(lb));
    probe(acts[0], &y);
    let mut h = lin(&y, n, w.p(w1), w.p(b1));
    relu(&mut h);
    probe(acts[1], &h);
    let o = lin(&h, n, w.p(w2), w.p(b2));
    let r: Vec<f32> = x.iter().zip(&o).map(|(a, b)| a + b).collect();
    probe(acts[2], &r);
    r
}

/// One LSTM cell step on the state vectors `h`, `c` (updated in place).
fn cell(w: &W, ps: [Param; 3], x: &[f32], h: &mut Vec<f32>, c: &mut Vec<f32>) {
    let [wih, whh, b] = ps;
    let hd = h.len();
    let mut gates = vec![0.0; 4 * hd];
    let (mut cn, mut hn) = (vec![0.0; hd], vec![0.0; hd]);
    lstm::forward(
        x,
        h,
        c,
        w.p(wih),
        w.p(whh),
        w.p(b),
        1,
        &mut gates,
        &mut cn,
        &mut hn,
    );
    *h = hn;
    *c = cn;
}

impl A3Model {
    /// One closed-loop tick of the f32 model (module docs), with the recurrent
    /// state carried in `state` exactly as [`super::api::Trainable::step`]
    /// carries it: blind ticks feed back the previous prediction, blind
    /// frames hold the first frame, the τ_TD is the model's (or the learned one).
    pub fn forward_step(
        &self,
        params: &ParamStore,
        state: &mut StepState,
        image: &[u8],
        joints: &[f32],
        probe: &mut dyn FnMut(Act, &[f32]),
    ) -> FTick {
        let c = &self.cfg;
        let u = |v: u16| v as usize;
        let (img, feat) = (u(c.img), u(c.img) / 2);
        let hw = feat * feat;
        let (t1, t2, nbu, d, ntd, _heads) = (
            u(c.trunk1),
            u(c.trunk2),
            u(c.n_bu),
            u(c.d_td),
            u(c.n_td),
            u(c.heads),
        );
        let (h, hs) = (u(c.lstm_hidden), u(c.shared_hidden));
        let bu = c.variant.has_bu();
        let w = W { ps: params };
        if state.td.h.is_empty() {
            for (cell, k) in [
                (&mut state.td, h),
                (&mut state.bu, h),
                (&mut state.j, h),
                (&mut state.shared, hs),
            ] {
                *cell = CellState {
                    h: vec![0.0; k],
                    c: vec![0.0; k],
                };
            }
        }
        let shown = self.shown_frame(state, image);
        let x: Vec<f32> = shown.iter().map(|&v| v as f32 / 255.0).collect();
        probe(Act::Image, &x);
        let mut ws = ConvWs::default();
        let conv = |g: ConvGeom, x: &[f32], wp: Param, bp: Param, ws: &mut ConvWs<f32>| {
            let mut y = vec![0.0; g.out_len()];
            conv2d::forward(&g, x, 1, w.p(wp), w.p(bp), &mut y, ws, Par::Seq);
            y
        };
        let mut a1 = conv(
            ConvGeom::new(img, img, 3, t1, 3, 2, 1),
            &x,
            Param::Trunk1W,
            Param::Trunk1B,
            &mut ws,
        );
        leaky_relu(&mut a1);
        probe(Act::Trunk1, &a1);
        let mut a2 = conv(
            ConvGeom::new(feat, feat, t1, t2, 3, 1, 1),
            &a1,
            Param::Trunk2W,
            Param::Trunk2B,
            &mut ws,
        );
        leaky_relu(&mut a2);
        probe(Act::Trunk2, &a2);
        let mut ftd = conv(
            ConvGeom::new(feat, feat, t2, d, 3, 1, 1),
            &a2,
            Param::TdHeadW,
            Param::TdHeadB,
            &mut ws,
        );
        leaky_relu(&mut ftd);
        probe(Act::TdFeat, &ftd);
        let (mut ptbu, mut qbu) = (Vec::new(), Vec::new());
        if bu {
            let fbu = conv(
                ConvGeom::new(feat, feat, t2, nbu, 3, 1, 1),
                &a2,
                Param::BuHeadW,
                Param::BuHeadB,
                &mut ws,
            );
            probe(Act::BuFeat, &fbu);
            let view = Scores {
                rows: nbu,
                h: feat,
                w: feat,
                rs: 1,
                ps: nbu,
            };
            let mut m = vec![0.0; nbu * hw];
            ptbu = vec![0.0; 2 * nbu];
            spatial_softmax::forward(&view, &fbu, 1.0 / c.tau_bu, &mut m, &mut ptbu);
            probe(Act::BuMap, &m);
            probe(Act::BuPoints, &ptbu);
            qbu = vec![0.0; nbu * d];
            attention_pool::forward(&m, &ftd, nbu, hw, d, &mut qbu);
            probe(Act::BuQueries, &qbu);
        }
        let hsh = state.shared.h.clone();
        let mut q1 = lin(&hsh, 1, w.p(Param::QueryW1), w.p(Param::QueryB1));
        leaky_relu(&mut q1);
        probe(Act::QueryHidden, &q1);
        let qtd = lin(&q1, 1, w.p(Param::QueryW2), w.p(Param::QueryB2));
        probe(Act::TdQueries, &qtd);
        let qa = match c.variant.fusion() {
            Fusion::None => qtd.clone(),
            Fusion::Mlp => {
                let cat = [qtd.clone(), qbu.clone()].concat();
                let mut fh = lin(&cat, 1, w.p(Param::FuseMlpW1), w.p(Param::FuseMlpB1));
                leaky_relu(&mut fh);
                probe(Act::FuseHidden, &fh);
                let o = lin(&fh, 1, w.p(Param::FuseMlpW2), w.p(Param::FuseMlpB2));
                probe(Act::FuseOut, &o);
                o
            }
            Fusion::Transformer => self.transformer(&w, &qtd, &qbu, probe),
        };
        let tau = match params.index(LOG_TAU_TD) {
            Some(i) if self.learn_tau_td => params.values[i][0].exp(),
            _ => c.tau_td,
        };
        let mut sc = vec![0.0; ntd * hw];
        for n in 0..ntd {
            for p in 0..hw {
                sc[n * hw + p] = (0..d).map(|k| qa[n * d + k] * ftd[p * d + k]).sum();
            }
        }
        // Same product order as the training graph's gemm is not guaranteed, so
        // the equivalence test allows float rounding.
        let view = Scores {
            rows: ntd,
            h: feat,
            w: feat,
            rs: hw,
            ps: 1,
        };
        let (mut atd, mut pttd) = (vec![0.0; ntd * hw], vec![0.0; 2 * ntd]);
        let scale = 1.0 / ((d as f32).sqrt() * tau);
        spatial_softmax::forward(&view, &sc, scale, &mut atd, &mut pttd);
        probe(Act::TdMap, &atd);
        probe(Act::TdPoints, &pttd);

        self.hlstm_step(&w, state, &pttd, &ptbu, hsh, joints, probe)
    }

    /// The H-LSTM of one tick on this tick's points and joints and the previous
    /// shared state `hsh`, and the joint head.
    #[allow(clippy::too_many_arguments)]
    fn hlstm_step(
        &self,
        w: &W,
        state: &mut StepState,
        pttd: &[f32],
        ptbu: &[f32],
        hsh: Vec<f32>,
        joints: &[f32],
        probe: &mut dyn FnMut(Act, &[f32]),
    ) -> FTick {
        let nj = self.cfg.joints as usize;
        let bu = self.cfg.variant.has_bu();
        // H-LSTM.
        let (htd, ctd) = (&mut state.td.h, &mut state.td.c);
        let (hbu, cbu) = (&mut state.bu.h, &mut state.bu.c);
        let (hj, cj) = (&mut state.j.h, &mut state.j.c);
        let (hsv, csv) = (&mut state.shared.h, &mut state.shared.c);
        cell(
            w,
            [Param::LstmTdWih, Param::LstmTdWhh, Param::LstmTdB],
            &[pttd, &hsh[..]].concat(),
            htd,
            ctd,
        );
        probe(Act::LstmTdCell, ctd);
        probe(Act::LstmTdHidden, htd);
        if bu {
            cell(
                w,
                [Param::LstmBuWih, Param::LstmBuWhh, Param::LstmBuB],
                &[ptbu, &hsh[..]].concat(),
                hbu,
                cbu,
            );
            probe(Act::LstmBuCell, cbu);
            probe(Act::LstmBuHidden, hbu);
        }
        let blind = state.tick > 0 && state.tick < self.blind_ticks && state.jhat.len() == nj;
        let jin: Vec<f32> = if blind {
            state.jhat.clone()
        } else {
            joints[..nj].to_vec()
        };
        probe(Act::Joints, &jin);
        cell(
            w,
            [Param::LstmJWih, Param::LstmJWhh, Param::LstmJB],
            &[jin, hsh].concat(),
            hj,
            cj,
        );
        probe(Act::LstmJCell, cj);
        probe(Act::LstmJHidden, hj);
        let xs = if bu {
            [htd.clone(), hbu.clone(), hj.clone()].concat()
        } else {
            [htd.clone(), hj.clone()].concat()
        };
        cell(
            w,
            [Param::LstmSWih, Param::LstmSWhh, Param::LstmSB],
            &xs,
            hsv,
            csv,
        );
        probe(Act::LstmSCell, csv);
        probe(Act::LstmSHidden, hsv);
        let jp = lin(hj, 1, w.p(Param::HeadJW), w.p(Param::HeadJB));
        probe(Act::PredJoints, &jp);
        state.jhat = jp.clone();
        state.tick += 1;
        FTick {
            joints_next: jp,
            td_points: points(pttd),
            bu_points: points(ptbu),
        }
    }

    /// The Transformer fusion of one tick → `q_A`.
    fn transformer(
        &self,
        w: &W,
        qtd: &[f32],
        qbu: &[f32],
        probe: &mut dyn FnMut(Act, &[f32]),
    ) -> Vec<f32> {
        use Param::*;
        let c = &self.cfg;
        let (nbu, d, ntd, heads) = (
            c.n_bu as usize,
            c.d_td as usize,
            c.n_td as usize,
            c.heads as usize,
        );
        let xe: Vec<f32> = qbu.iter().zip(w.p(BuEmbed)).map(|(a, b)| a + b).collect();
        probe(Act::EncIn, &xe);
        let xe = attn_block(
            w,
            [EncLn1W, EncLn1B, EncSaInW, EncSaInB, EncSaOutW, EncSaOutB],
            &xe,
            None,
            nbu,
            nbu,
            d,
            heads,
            [Act::EncLn1, Act::EncQkv, Act::EncCtx, Act::EncRes1],
            probe,
        );
        let xe = ffn_block(
            w,
            [EncLn2W, EncLn2B, EncFfnW1, EncFfnB1, EncFfnW2, EncFfnB2],
            &xe,
            nbu,
            d,
            [Act::EncLn2, Act::EncFfnHidden, Act::EncRes2],
            probe,
        );
        let eo = ln(&xe, nbu, d, w.p(EncNormW), w.p(EncNormB));
        probe(Act::EncOut, &eo);
        let xd: Vec<f32> = qtd.iter().zip(w.p(TdEmbed)).map(|(a, b)| a + b).collect();
        probe(Act::DecIn, &xd);
        let xd = attn_block(
            w,
            [DecLn1W, DecLn1B, DecSaInW, DecSaInB, DecSaOutW, DecSaOutB],
            &xd,
            None,
            ntd,
            ntd,
            d,
            heads,
            [Act::DecLn1, Act::DecQkv, Act::DecCtx, Act::DecRes1],
            probe,
        );
        let xd = attn_block(
            w,
            [DecLn2W, DecLn2B, DecCaInW, DecCaInB, DecCaOutW, DecCaOutB],
            &xd,
            Some(&eo),
            ntd,
            nbu,
            d,
            heads,
            [Act::DecLn2, Act::DecCaQkv, Act::DecCaCtx, Act::DecRes2],
            probe,
        );
        let xd = ffn_block(
            w,
            [DecLn3W, DecLn3B, DecFfnW1, DecFfnB1, DecFfnW2, DecFfnB2],
            &xd,
            ntd,
            d,
            [Act::DecLn3, Act::DecFfnHidden, Act::DecRes3],
            probe,
        );
        let qa = ln(&xd, ntd, d, w.p(DecNormW), w.p(DecNormB));
        probe(Act::DecOut, &qa);
        qa
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::api::Trainable;
    use a3rnn_runtime::config::{ModelConfig, Variant};

    /// A small config (16-px image) for fast tests.
    pub(crate) fn tiny(variant: Variant) -> ModelConfig {
        ModelConfig {
            variant,
            img: 16,
            trunk1: 4,
            trunk2: 8,
            n_bu: 4,
            d_td: 8,
            n_td: 2,
            heads: 2,
            ffn: 16,
            query_hidden: 16,
            lstm_hidden: 8,
            shared_hidden: 16,
            joints: 8,
            tau_bu: 0.05,
            tau_td: 0.1,
        }
    }

    #[test]
    fn forward_step_matches_the_training_graph() {
        for v in Variant::ALL {
            let mut model = A3Model::new(tiny(v), false);
            model.threads = 1;
            model.blind_ticks = 3;
            model.blind_frames = true;
            let params = model.init(7);
            let (mut s1, mut s2) = (model.zero_state(), model.zero_state());
            let mut worst = 0.0f32;
            for t in 0..12u32 {
                let image: Vec<u8> = (0..16 * 16 * 3)
                    .map(|i| ((i as u32 * 37 + t * 11) % 251) as u8)
                    .collect();
                let joints: Vec<f32> = (0..8).map(|i| 0.1 * i as f32 + 0.01 * t as f32).collect();
                let a = model.step(&params, &mut s1, &image, &joints);
                let b = model.forward_step(&params, &mut s2, &image, &joints, &mut |_, _| {});
                for (x, y) in a.joints_next.iter().zip(&b.joints_next) {
                    worst = worst.max((x - y).abs());
                }
                for (x, y) in a.td_points.iter().zip(&b.td_points) {
                    worst = worst.max((x[0] - y[0]).abs().max((x[1] - y[1]).abs()));
                }
                assert_eq!(a.bu_points.len(), b.bu_points.len());
            }
            assert!(worst < 1e-4, "{v:?}: worst difference {worst}");
        }
    }
}
