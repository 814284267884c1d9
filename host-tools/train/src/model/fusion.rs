//! The fusion of TD and BU queries (model.md §2.4, §6): the Transformer
//! encoder over the BU pseudo-queries (every frame at once, with the
//! cross-attention's K/V), the decoder layer over the TD queries (per tick),
//! or variant (4)'s MLP, or none (A²RNN). The sublayers (`self_attn_*`,
//! `ffn_*`, `ln_bwd`, `lin_bwd`) live here with their only users.
use super::weights::{Ffn, Lin, Mha, G, W};
use super::{add, add_into, add_to, zeros, Dims};
use crate::ops::activations::{leaky_relu, leaky_relu_backward, relu, relu_backward};
use crate::ops::mha::{self, MhaDims};
use crate::ops::{layernorm, linear, Scalar};
use a3rnn_runtime::config::Fusion;
use faer::Par;

/// LayerNorm buffers of `rows × d`.
#[derive(Clone, Debug, Default)]
pub(super) struct Ln<S> {
    y: Vec<S>,
    xhat: Vec<S>,
    rstd: Vec<S>,
}
impl<S: Scalar> Ln<S> {
    fn new(rows: usize, d: usize) -> Self {
        Ln {
            y: zeros(rows * d),
            xhat: zeros(rows * d),
            rstd: zeros(rows),
        }
    }
    fn forward(&mut self, x: &[S], w: &Lin<&[S]>) {
        layernorm::forward(x, w.w, w.b, &mut self.y, &mut self.xhat, &mut self.rstd);
    }
}

/// Attention sublayer buffers.
#[derive(Clone, Debug, Default)]
pub(super) struct Att<S> {
    q: Vec<S>,
    k: Vec<S>,
    v: Vec<S>,
    att: Vec<S>,
    o: Vec<S>,
    out: Vec<S>,
}
impl<S: Scalar> Att<S> {
    fn new(m: &MhaDims, kv: bool) -> Self {
        let (rq, rk) = (m.nb * m.lq * m.d, if kv { m.nb * m.lk * m.d } else { 0 });
        Att {
            q: zeros(rq),
            k: zeros(rk),
            v: zeros(rk),
            att: zeros(m.att_len()),
            o: zeros(rq),
            out: zeros(rq),
        }
    }
}

/// One Transformer layer's buffers (encoder: no `ca`; `ln3` unused).
#[derive(Clone, Debug, Default)]
pub(super) struct Block<S> {
    x0: Vec<S>,
    ln1: Ln<S>,
    sa: Att<S>,
    x1: Vec<S>,
    ln2: Ln<S>,
    ca: Att<S>,
    x2: Vec<S>,
    ln3: Ln<S>,
    fh: Vec<S>,
    fo: Vec<S>,
    x3: Vec<S>,
    lnf: Ln<S>,
}

/// The fusion's activations.
pub(super) struct Fuse<S> {
    enc_m: MhaDims,
    dec_m: MhaDims,
    cross_m: MhaDims,
    /// The encoder layer over every frame's BU tokens.
    enc: Block<S>,
    /// Cross-attention keys and values of the encoded BU tokens, `[N, n_bu, d]`.
    kc: Vec<S>,
    vc: Vec<S>,
    /// The decoder layer of each tick.
    dec: Vec<Block<S>>,
    /// Variant (4): `q_TD ⊕ q_BU` and the hidden layer, per frame.
    fcat: Vec<S>,
    fmh: Vec<S>,
}

impl<S: Scalar> Fuse<S> {
    /// The encoder over every frame's `qbu` (Transformer variants) and the
    /// per-tick buffers.
    pub(super) fn forward_encoder(dm: &Dims, w: &W<S>, qbu: &[S], par: Par) -> Self {
        let (n, b, nbu, ntd, d, heads) = (dm.n, dm.b, dm.nbu, dm.ntd, dm.d, dm.heads);
        let mha_dims = |nb, lq, lk| MhaDims {
            nb,
            lq,
            lk,
            d,
            heads,
        };
        let mut fu = Fuse {
            enc_m: mha_dims(n, nbu, nbu),
            dec_m: mha_dims(b, ntd, ntd),
            cross_m: mha_dims(b, ntd, nbu),
            enc: Block::default(),
            kc: Vec::new(),
            vc: Vec::new(),
            dec: Vec::new(),
            fcat: Vec::new(),
            fmh: Vec::new(),
        };
        match dm.fusion {
            Fusion::Transformer => {
                fu.encode(dm, w, qbu, par);
                let rb = b * ntd;
                fu.dec = (0..dm.t).map(|_| fu.dec_block(rb, dm.ffn)).collect();
            }
            Fusion::Mlp => {
                fu.fcat = zeros::<S>(n * (ntd + nbu) * d);
                fu.fmh = zeros::<S>(n * dm.ffn);
            }
            Fusion::None => {}
        }
        fu
    }

    fn dec_block(&self, rb: usize, ffn: usize) -> Block<S> {
        let d = self.dec_m.d;
        Block {
            x0: zeros(rb * d),
            ln1: Ln::new(rb, d),
            sa: Att::new(&self.dec_m, true),
            x1: zeros(rb * d),
            ln2: Ln::new(rb, d),
            ca: Att::new(&self.cross_m, false),
            x2: zeros(rb * d),
            ln3: Ln::new(rb, d),
            fh: zeros(rb * ffn),
            fo: zeros(rb * d),
            x3: zeros(rb * d),
            lnf: Ln::new(rb, d),
        }
    }

    fn encode(&mut self, dm: &Dims, w: &W<S>, qbu: &[S], par: Par) {
        let (nbu, d, ffn) = (dm.nbu, dm.d, dm.ffn);
        let r = dm.n * nbu;
        let (enc, we) = (&mut self.enc, &w.enc);
        enc.x0 = qbu.to_vec();
        for row in enc.x0.chunks_exact_mut(nbu * d) {
            for (v, &e) in row.iter_mut().zip(w.bu_embed) {
                *v += e;
            }
        }
        enc.ln1 = Ln::new(r, d);
        enc.ln1.forward(&enc.x0, &we.ln1);
        enc.sa = Att::new(&self.enc_m, true);
        self_attn_fwd(&self.enc_m, &enc.ln1.y, &we.sa, &mut enc.sa, par);
        enc.x1 = add(&enc.x0, &enc.sa.out);
        enc.ln2 = Ln::new(r, d);
        enc.ln2.forward(&enc.x1, &we.ln2);
        enc.fh = zeros(r * ffn);
        enc.fo = zeros(r * d);
        ffn_fwd(&enc.ln2.y, r, &we.ffn, &mut enc.fh, &mut enc.fo, par);
        enc.x2 = add(&enc.x1, &enc.fo);
        enc.lnf = Ln::new(r, d);
        enc.lnf.forward(&enc.x2, &we.norm);
        // Cross-attention K/V of the encoded BU tokens: once per frame.
        self.kc = zeros(r * d);
        self.vc = zeros(r * d);
        let (wi, bi) = (w.dec.ca.inp.w, w.dec.ca.inp.b);
        let (y, kc) = (&enc.lnf.y, &mut self.kc);
        linear::forward(y, r, &wi[d * d..2 * d * d], &bi[d..2 * d], kc, par);
        linear::forward(y, r, &wi[2 * d * d..], &bi[2 * d..], &mut self.vc, par);
    }

    /// Tick `t`: the amalgamated queries into `qa` (`[B, n_td, d]`) from `qtd`
    /// (same) and `qbu` (all frames).
    pub(super) fn forward_tick(
        &mut self,
        dm: &Dims,
        w: &W<S>,
        t: usize,
        qtd: &[S],
        qbu: &[S],
        qa: &mut [S],
    ) {
        let (b, ntd, nbu, d, ffn) = (dm.b, dm.ntd, dm.nbu, dm.d, dm.ffn);
        let (f0, f1) = (t * b, (t + 1) * b);
        match dm.fusion {
            Fusion::None => qa.copy_from_slice(qtd),
            Fusion::Mlp => {
                let fin = (ntd + nbu) * d;
                for bi in 0..b {
                    let f = f0 + bi;
                    let row = &mut self.fcat[f * fin..(f + 1) * fin];
                    row[..ntd * d].copy_from_slice(&qtd[bi * ntd * d..(bi + 1) * ntd * d]);
                    row[ntd * d..].copy_from_slice(&qbu[f * nbu * d..(f + 1) * nbu * d]);
                }
                let fmh = &mut self.fmh[f0 * ffn..f1 * ffn];
                let fcat = &self.fcat[f0 * fin..f1 * fin];
                linear::forward(fcat, b, w.mlp1.w, w.mlp1.b, fmh, Par::Seq);
                leaky_relu(fmh);
                linear::forward(fmh, b, w.mlp2.w, w.mlp2.b, qa, Par::Seq);
            }
            Fusion::Transformer => {
                let kr = f0 * nbu * d..f1 * nbu * d;
                let (kc, vc) = (&self.kc[kr.clone()], &self.vc[kr]);
                decode(
                    &self.dec_m,
                    &self.cross_m,
                    &mut self.dec[t],
                    w,
                    qtd,
                    kc,
                    vc,
                    qa,
                );
            }
        }
    }
}

/// One decoder layer over one tick's TD tokens `qtd`, with the BU tokens'
/// cross K/V `kc`, `vc`; writes `qa`.
#[allow(clippy::too_many_arguments)]
fn decode<S: Scalar>(
    dec_m: &MhaDims,
    cross_m: &MhaDims,
    blk: &mut Block<S>,
    w: &W<S>,
    qtd: &[S],
    kc: &[S],
    vc: &[S],
    qa: &mut [S],
) {
    let (d, rb) = (dec_m.d, dec_m.nb * dec_m.lq);
    let wd = &w.dec;
    blk.x0.copy_from_slice(qtd);
    for row in blk.x0.chunks_exact_mut(dec_m.lq * d) {
        for (v, &e) in row.iter_mut().zip(w.td_embed) {
            *v += e;
        }
    }
    blk.ln1.forward(&blk.x0, &wd.ln1);
    self_attn_fwd(dec_m, &blk.ln1.y, &wd.sa, &mut blk.sa, Par::Seq);
    add_into(&blk.x0, &blk.sa.out, &mut blk.x1);
    blk.ln2.forward(&blk.x1, &wd.ln2);
    let (wi, bi) = (wd.ca.inp.w, wd.ca.inp.b);
    linear::forward(
        &blk.ln2.y,
        rb,
        &wi[..d * d],
        &bi[..d],
        &mut blk.ca.q,
        Par::Seq,
    );
    mha::forward(cross_m, &blk.ca.q, kc, vc, &mut blk.ca.att, &mut blk.ca.o);
    let (wo, bo) = (wd.ca.out.w, wd.ca.out.b);
    linear::forward(&blk.ca.o, rb, wo, bo, &mut blk.ca.out, Par::Seq);
    add_into(&blk.x1, &blk.ca.out, &mut blk.x2);
    blk.ln3.forward(&blk.x2, &wd.ln3);
    ffn_fwd(&blk.ln3.y, rb, &wd.ffn, &mut blk.fh, &mut blk.fo, Par::Seq);
    add_into(&blk.x2, &blk.fo, &mut blk.x3);
    let (g, bb) = (wd.norm.w, wd.norm.b);
    layernorm::forward(&blk.x3, g, bb, qa, &mut blk.lnf.xhat, &mut blk.lnf.rstd);
}

/// Gradient workspaces of the fusion's backward (reused every tick).
pub(super) struct FuseGrad<S> {
    /// `∂L/∂kc`, `∂L/∂vc` (all frames, summed over the ticks).
    dkc: Vec<S>,
    dvc: Vec<S>,
    dx0: Vec<S>,
    dx1: Vec<S>,
    dx2: Vec<S>,
    dx3: Vec<S>,
    dln: Vec<S>,
    dfh: Vec<S>,
    do_: Vec<S>,
    dq: Vec<S>,
    sa: Att<S>,
    dfmh: Vec<S>,
    dfcat: Vec<S>,
}

impl<S: Scalar> FuseGrad<S> {
    pub(super) fn new(dm: &Dims, fu: &Fuse<S>) -> Self {
        let (rb, d, ffn) = (dm.b * dm.ntd, dm.d, dm.ffn);
        let tr = dm.fusion == Fusion::Transformer;
        let k = |n: usize| zeros(if tr { n } else { 0 });
        FuseGrad {
            dkc: zeros(fu.kc.len()),
            dvc: zeros(fu.vc.len()),
            dx0: k(rb * d),
            dx1: k(rb * d),
            dx2: k(rb * d),
            dx3: k(rb * d),
            dln: k(rb * d),
            dfh: k(rb * ffn),
            do_: k(rb * d),
            dq: k(rb * d),
            sa: if tr {
                Att::new(&fu.dec_m, true)
            } else {
                Att::default()
            },
            dfmh: zeros(dm.b * ffn),
            dfcat: zeros(dm.b * (dm.ntd + dm.nbu) * d),
        }
    }

    fn zero(&mut self) {
        for v in [
            &mut self.dx0,
            &mut self.dx1,
            &mut self.dx2,
            &mut self.dx3,
            &mut self.dln,
            &mut self.dfh,
            &mut self.do_,
            &mut self.dq,
        ] {
            v.iter_mut().for_each(|x| *x = S::zero());
        }
    }
}

impl<S: Scalar> Fuse<S> {
    /// Backward of tick `t` from `dqa` (`[B, n_td, d]`): writes `dqtd` (same),
    /// adds into `dqbu` (all frames) and the cross K/V gradients.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward_tick(
        &self,
        dm: &Dims,
        w: &W<S>,
        t: usize,
        dqa: &[S],
        dqtd: &mut [S],
        dqbu: &mut [S],
        dg: &mut FuseGrad<S>,
        g: &mut G<S>,
        tmp: &mut [S],
    ) {
        let (b, ntd, nbu, d, ffn) = (dm.b, dm.ntd, dm.nbu, dm.d, dm.ffn);
        let (f0, f1) = (t * b, (t + 1) * b);
        dqtd.iter_mut().for_each(|v| *v = S::zero());
        match dm.fusion {
            Fusion::None => dqtd.copy_from_slice(dqa),
            Fusion::Mlp => {
                let fin = (ntd + nbu) * d;
                dg.dfmh.iter_mut().for_each(|v| *v = S::zero());
                dg.dfcat.iter_mut().for_each(|v| *v = S::zero());
                let fmh = &self.fmh[f0 * ffn..f1 * ffn];
                lin_bwd(&w.mlp2, &mut g.mlp2, fmh, b, dqa, Some(&mut dg.dfmh));
                leaky_relu_backward(fmh, &mut dg.dfmh);
                let fcat = &self.fcat[f0 * fin..f1 * fin];
                lin_bwd(&w.mlp1, &mut g.mlp1, fcat, b, &dg.dfmh, Some(&mut dg.dfcat));
                for bi in 0..b {
                    let f = f0 + bi;
                    let r = &dg.dfcat[bi * fin..(bi + 1) * fin];
                    add_to(&mut dqtd[bi * ntd * d..(bi + 1) * ntd * d], &r[..ntd * d]);
                    add_to(&mut dqbu[f * nbu * d..(f + 1) * nbu * d], &r[ntd * d..]);
                }
            }
            Fusion::Transformer => {
                let kr = f0 * nbu * d..f1 * nbu * d;
                self.decode_backward(&self.dec[t], kr, w, dqa, dg, g, tmp);
                // x0 = q_TD + td_embed.
                for row in dg.dx0.chunks_exact(ntd * d) {
                    add_to(g.td_embed, row);
                }
                dqtd.copy_from_slice(&dg.dx0);
            }
        }
    }

    /// Backward of [`decode`] from `dqa` into `dg.dx0`, the K/V rows `kr`.
    #[allow(clippy::too_many_arguments)]
    fn decode_backward(
        &self,
        blk: &Block<S>,
        kr: std::ops::Range<usize>,
        w: &W<S>,
        dqa: &[S],
        dg: &mut FuseGrad<S>,
        g: &mut G<S>,
        tmp: &mut [S],
    ) {
        let (d, rb) = (self.dec_m.d, self.dec_m.nb * self.dec_m.lq);
        let (wd, gd) = (&w.dec, &mut g.dec);
        dg.zero();
        // Final LN.
        ln_bwd(&wd.norm, &mut gd.norm, &blk.lnf, dqa, &mut dg.dx3);
        // x3 = x2 + FFN(LN3(x2)).
        dg.dx2.copy_from_slice(&dg.dx3);
        let (dln, dfh) = (&mut dg.dln, &mut dg.dfh);
        ffn_bwd(
            &wd.ffn,
            &mut gd.ffn,
            &blk.ln3.y,
            rb,
            &blk.fh,
            &dg.dx3,
            dln,
            dfh,
        );
        ln_bwd(&wd.ln3, &mut gd.ln3, &blk.ln3, &dg.dln, &mut dg.dx2);
        // x2 = x1 + CA(LN2(x1), enc).
        dg.dx1.copy_from_slice(&dg.dx2);
        dg.do_.iter_mut().for_each(|v| *v = S::zero());
        let do_ = Some(&mut dg.do_[..]);
        lin_bwd(&wd.ca.out, &mut gd.ca.out, &blk.ca.o, rb, &dg.dx2, do_);
        dg.dq.iter_mut().for_each(|v| *v = S::zero());
        {
            let (dkr, dvr) = (&mut dg.dkc[kr.clone()], &mut dg.dvc[kr.clone()]);
            mha::backward(
                &self.cross_m,
                &blk.ca.q,
                &self.kc[kr.clone()],
                &self.vc[kr.clone()],
                &blk.ca.att,
                &dg.do_,
                &mut dg.dq,
                dkr,
                dvr,
                tmp,
            );
        }
        dg.dln.iter_mut().for_each(|v| *v = S::zero());
        linear::backward(
            &blk.ln2.y,
            rb,
            &wd.ca.inp.w[..d * d],
            &dg.dq,
            Some(&mut dg.dln),
            &mut gd.ca.inp.w[..d * d],
            &mut gd.ca.inp.b[..d],
            Par::Seq,
        );
        ln_bwd(&wd.ln2, &mut gd.ln2, &blk.ln2, &dg.dln, &mut dg.dx1);
        // x1 = x0 + SA(LN1(x0)).
        dg.dx0.copy_from_slice(&dg.dx1);
        dg.dln.iter_mut().for_each(|v| *v = S::zero());
        let (m, y) = (&self.dec_m, &blk.ln1.y);
        let (dln, dsa) = (&mut dg.dln, &mut dg.sa);
        self_attn_bwd(&wd.sa, &mut gd.sa, m, y, &blk.sa, &dg.dx1, dln, dsa, tmp);
        ln_bwd(&wd.ln1, &mut gd.ln1, &blk.ln1, &dg.dln, &mut dg.dx0);
    }

    /// Backward of the encoder side (cross K/V projections, encoder layer, BU
    /// embedding) from the K/V gradients the ticks summed: adds into `dqbu`.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward_encoder(
        &self,
        dm: &Dims,
        w: &W<S>,
        dg: &FuseGrad<S>,
        dqbu: &mut [S],
        g: &mut G<S>,
        tmp: &mut [S],
        par: Par,
    ) {
        if dm.fusion != Fusion::Transformer {
            return;
        }
        let (nbu, d, ffn) = (dm.nbu, dm.d, dm.ffn);
        let r = dm.n * nbu;
        let (enc, we, ge) = (&self.enc, &w.enc, &mut g.enc);
        let mut denc = zeros::<S>(r * d);
        let (wi, gi) = (&w.dec.ca.inp, &mut g.dec.ca.inp);
        let y = &enc.lnf.y;
        let (kw, kb) = (d * d..2 * d * d, d..2 * d);
        let (gw, gb) = (&mut gi.w[kw.clone()], &mut gi.b[kb]);
        linear::backward(y, r, &wi.w[kw], &dg.dkc, Some(&mut denc), gw, gb, par);
        let (gw, gb) = (&mut gi.w[2 * d * d..], &mut gi.b[2 * d..]);
        linear::backward(
            y,
            r,
            &wi.w[2 * d * d..],
            &dg.dvc,
            Some(&mut denc),
            gw,
            gb,
            par,
        );
        let mut dx2 = zeros::<S>(r * d);
        ln_bwd(&we.norm, &mut ge.norm, &enc.lnf, &denc, &mut dx2);
        let mut dx1 = dx2.clone();
        let mut dln = zeros::<S>(r * d);
        let mut dfh = zeros::<S>(r * ffn);
        let y2 = &enc.ln2.y;
        ffn_bwd(
            &we.ffn,
            &mut ge.ffn,
            y2,
            r,
            &enc.fh,
            &dx2,
            &mut dln,
            &mut dfh,
        );
        ln_bwd(&we.ln2, &mut ge.ln2, &enc.ln2, &dln, &mut dx1);
        let mut dx0 = dx1.clone();
        dln.iter_mut().for_each(|v| *v = S::zero());
        let mut dsa = Att::new(&self.enc_m, true);
        let (m, y1) = (&self.enc_m, &enc.ln1.y);
        self_attn_bwd(
            &we.sa, &mut ge.sa, m, y1, &enc.sa, &dx1, &mut dln, &mut dsa, tmp,
        );
        ln_bwd(&we.ln1, &mut ge.ln1, &enc.ln1, &dln, &mut dx0);
        for row in dx0.chunks_exact(nbu * d) {
            add_to(g.bu_embed, row);
        }
        add_to(dqbu, &dx0);
    }
}

/// Pre-LN self-attention sublayer output (`a.out`) of `x` (already normalised).
fn self_attn_fwd<S: Scalar>(m: &MhaDims, x: &[S], w: &Mha<&[S]>, a: &mut Att<S>, par: Par) {
    let (d, r) = (m.d, m.nb * m.lq);
    let (wi, bi) = (w.inp.w, w.inp.b);
    linear::forward(x, r, &wi[..d * d], &bi[..d], &mut a.q, par);
    linear::forward(x, r, &wi[d * d..2 * d * d], &bi[d..2 * d], &mut a.k, par);
    linear::forward(x, r, &wi[2 * d * d..], &bi[2 * d..], &mut a.v, par);
    mha::forward(m, &a.q, &a.k, &a.v, &mut a.att, &mut a.o);
    linear::forward(&a.o, r, w.out.w, w.out.b, &mut a.out, par);
}

/// Backward of [`self_attn_fwd`]: adds into `dx`; `ws` holds the q/k/v/o gradients.
#[allow(clippy::too_many_arguments)]
fn self_attn_bwd<S: Scalar>(
    w: &Mha<&[S]>,
    g: &mut Mha<&mut [S]>,
    m: &MhaDims,
    x: &[S],
    a: &Att<S>,
    dout: &[S],
    dx: &mut [S],
    ws: &mut Att<S>,
    tmp: &mut [S],
) {
    let (d, r) = (m.d, m.nb * m.lq);
    for v in [&mut ws.q, &mut ws.k, &mut ws.v, &mut ws.o] {
        v.iter_mut().for_each(|x| *x = S::zero());
    }
    lin_bwd(&w.out, &mut g.out, &a.o, r, dout, Some(&mut ws.o));
    let tmp2 = &mut tmp[..m.lk];
    mha::backward(
        m, &a.q, &a.k, &a.v, &a.att, &ws.o, &mut ws.q, &mut ws.k, &mut ws.v, tmp2,
    );
    for (j, dq) in [&ws.q, &ws.k, &ws.v].into_iter().enumerate() {
        let (wr, br) = (j * d * d..(j + 1) * d * d, j * d..(j + 1) * d);
        linear::backward(
            x,
            r,
            &w.inp.w[wr.clone()],
            dq,
            Some(&mut *dx),
            &mut g.inp.w[wr],
            &mut g.inp.b[br],
            Par::Seq,
        );
    }
}

/// Feed-forward `W2·ReLU(W1·x + b1) + b2`.
fn ffn_fwd<S: Scalar>(x: &[S], r: usize, w: &Ffn<&[S]>, hbuf: &mut [S], out: &mut [S], par: Par) {
    linear::forward(x, r, w.l1.w, w.l1.b, hbuf, par);
    relu(hbuf);
    linear::forward(hbuf, r, w.l2.w, w.l2.b, out, par);
}

/// Backward of [`ffn_fwd`]: writes `dx` (overwrites), uses `dh` as scratch.
#[allow(clippy::too_many_arguments)]
fn ffn_bwd<S: Scalar>(
    w: &Ffn<&[S]>,
    g: &mut Ffn<&mut [S]>,
    x: &[S],
    r: usize,
    hbuf: &[S],
    dout: &[S],
    dx: &mut [S],
    dh: &mut [S],
) {
    dh.iter_mut().for_each(|v| *v = S::zero());
    dx.iter_mut().for_each(|v| *v = S::zero());
    lin_bwd(&w.l2, &mut g.l2, hbuf, r, dout, Some(&mut *dh));
    relu_backward(hbuf, dh);
    lin_bwd(&w.l1, &mut g.l1, x, r, dh, Some(dx));
}

/// LayerNorm backward into `dx` (adds).
fn ln_bwd<S: Scalar>(w: &Lin<&[S]>, g: &mut Lin<&mut [S]>, ln: &Ln<S>, dy: &[S], dx: &mut [S]) {
    layernorm::backward(&ln.xhat, &ln.rstd, w.w, dy, dx, g.w, g.b);
}

/// Linear backward (sequential) into a weight's gradient view.
pub(super) fn lin_bwd<S: Scalar>(
    w: &Lin<&[S]>,
    g: &mut Lin<&mut [S]>,
    x: &[S],
    rows: usize,
    dy: &[S],
    dx: Option<&mut [S]>,
) {
    linear::backward(x, rows, w.w, dy, dx, g.w, g.b, Par::Seq);
}
