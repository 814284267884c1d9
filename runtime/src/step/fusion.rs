//! The TD queries and their fusion with the BU pseudo-queries (model.md §2.3–2.4):
//! the query MLP from `h_shared`, then the Transformer encoder–decoder
//! (pre-LN, final LNs), variant (4)'s MLP, or nothing (A²RNN).
//!
//! LayerNorm's ε (PyTorch's 1e−5) is folded to 0: with int16 tokens the
//! variance term `ΣD²/d` of any non-constant token exceeds `d²·ε/s_x²` by
//! orders of magnitude (a residual token of spread 0.1 at `s_x = 2^−13` gives
//! about 7·10^5 against 10^3), so ε moves the output by far less than one LSB;
//! a constant token normalises to 0 either way.

use super::plan::{AttnBlock, Dense, FfnBlock, FusionPlan, Plan};
use super::{front, front_mut, part_mut};
use super::{ActData, Part, Probe, Tally};
use crate::blob::Act;
use crate::config::cap;
use crate::fixed::{sat_i16, Requant};
use crate::kernels::dense_s16::{dense_leaky_s16, dense_residual_s16, dense_s16};
use crate::kernels::layernorm_s16::layernorm_s16;
use crate::kernels::mha_s16::mha_s16;

const TOK_BU: usize = cap::MAX_N_BU * cap::MAX_D;
const TOK_TD: usize = cap::MAX_N_TD * cap::MAX_D;
/// i16 elements of the token arena: query hidden, q_TD, seven BU-sized token
/// buffers, the FFN hidden layer, the decoder stream, q_A, variant (4)'s input.
pub(super) const TOKENS_LEN: usize = cap::MAX_FFN
    + 3 * TOK_TD
    + 7 * TOK_BU
    + cap::MAX_N_BU * cap::MAX_FFN
    + (cap::MAX_N_TD + cap::MAX_N_BU) * cap::MAX_D;

/// `a + b`, saturated to int16, counting saturations.
#[inline(always)]
fn add_sat(a: i32, b: i32, tally: &mut Tally) -> i16 {
    let s = a + b;
    let q = sat_i16(s);
    tally.sat += (q as i32 != s) as u32;
    q
}

/// A dense layer with LeakyReLU on the accumulator, over the front of `x`
/// into the front of `out`.
fn dense_leaky(l: &Dense, x: &[i16], out: &mut [i16], tally: &mut Tally) {
    let (x, out) = (front(x, l.p.in_len), front_mut(out, l.p.out_len));
    tally.ran(dense_leaky_s16(&l.p, x, l.w, l.b, l.rq, out));
}

/// One dense layer over the front of `x` into the front of `out`.
fn dense(l: &Dense, x: &[i16], out: &mut [i16], tally: &mut Tally) {
    let (x, out) = (front(x, l.p.in_len), front_mut(out, l.p.out_len));
    tally.ran(dense_s16(&l.p, x, l.w, l.b, l.rq, out));
}

struct Bufs<'t> {
    ln: &'t mut [i16],
    q: &'t mut [i16],
    k: &'t mut [i16],
    v: &'t mut [i16],
    ctx: &'t mut [i16],
    hid: &'t mut [i16],
}

/// `x ← res_rq(x) + rq(W·branch)` row by row, saturated and counted: the
/// output projection (or FFN2) of each token with its residual.
fn project_add(l: &Dense, res_rq: Requant, branch: &[i16], x: &mut [i16], tally: &mut Tally) {
    let (branch, x) = (front(branch, l.p.in_len), front_mut(x, l.p.out_len));
    let sat = tally.ran(dense_residual_s16(&l.p, branch, l.w, l.b, l.rq, res_rq, x));
    tally.sat += sat;
}

/// `x ← x + out_proj(attention(LN(x), kv))`; `kv = None` is self-attention
/// (K/V from the same LN output), else K/V rows read `kv`'s tokens.
fn attn_block<P: Probe>(
    blk: &AttnBlock,
    x: &mut [i16],
    kv: Option<&[i16]>,
    bufs: &mut Bufs,
    acts: [Act; 4],
    tally: &mut Tally,
    probe: &mut P,
) {
    let [a_ln, a_qkv, a_ctx, a_res] = acts;
    let (n_q, n_k) = (blk.mha.n_q, blk.mha.n_k);
    let d = blk.mha.d.max(1); // > 0 (Plan::new)
    for (xi, li) in x.chunks_exact(d).zip(bufs.ln.chunks_exact_mut(d)).take(n_q) {
        tally.ran(layernorm_s16(&blk.ln, xi, li));
    }
    probe.act(
        a_ln,
        Part::whole(n_q),
        ActData::I16(front(bufs.ln, n_q * d)),
    );
    let (wq, wk, wv) = (
        blk.qkv.rows(0, d),
        blk.qkv.rows(d, d),
        blk.qkv.rows(2 * d, d),
    );
    for (li, qi) in bufs
        .ln
        .chunks_exact(d)
        .zip(bufs.q.chunks_exact_mut(d))
        .take(n_q)
    {
        dense(&wq, li, qi, tally);
    }
    let src: &[i16] = kv.unwrap_or(bufs.ln);
    let kv_out = bufs.k.chunks_exact_mut(d).zip(bufs.v.chunks_exact_mut(d));
    for (s, (kj, vj)) in src.chunks_exact(d).zip(kv_out).take(n_k) {
        dense(&wk, s, kj, tally);
        dense(&wv, s, vj, tally);
    }
    for (t, buf, n) in [(0, &bufs.q, n_q), (1, &bufs.k, n_k), (2, &bufs.v, n_k)] {
        let part = Part {
            first: t,
            count: 1,
            of: 3,
        };
        probe.act(a_qkv, part, ActData::I16(front(buf, n * d)));
    }
    let mut scores = [0i64; cap::MAX_N_BU];
    tally.ran(mha_s16(
        front(bufs.q, n_q * d),
        front(bufs.k, n_k * d),
        front(bufs.v, n_k * d),
        &blk.mha,
        front_mut(&mut scores, n_k),
        front_mut(bufs.ctx, n_q * d),
    ));
    probe.act(
        a_ctx,
        Part::whole(n_q),
        ActData::I16(front(bufs.ctx, n_q * d)),
    );
    for (xi, c) in x
        .chunks_exact_mut(d)
        .zip(bufs.ctx.chunks_exact(d))
        .take(n_q)
    {
        project_add(&blk.out, blk.res_rq, c, xi, tally);
    }
    probe.act(a_res, Part::whole(n_q), ActData::I16(front(x, n_q * d)));
}

/// `x ← x + W2·relu(W1·LN(x))`.
fn ffn_block<P: Probe>(
    blk: &FfnBlock,
    x: &mut [i16],
    n: usize,
    bufs: &mut Bufs,
    acts: [Act; 3],
    tally: &mut Tally,
    probe: &mut P,
) {
    let [a_ln, a_hid, a_res] = acts;
    let d = blk.w2.p.out_len.max(1); // > 0 (Plan::new)
    let f = blk.w1.p.out_len.max(1);
    let tokens = x.chunks_exact(d).zip(bufs.ln.chunks_exact_mut(d));
    for ((xi, li), hid) in tokens.zip(bufs.hid.chunks_exact_mut(f)).take(n) {
        tally.ran(layernorm_s16(&blk.ln, xi, li));
        dense(&blk.w1, li, hid, tally);
        hid.iter_mut().for_each(|v| *v = (*v).max(0));
    }
    probe.act(a_ln, Part::whole(n), ActData::I16(front(bufs.ln, n * d)));
    probe.act(a_hid, Part::whole(n), ActData::I16(front(bufs.hid, n * f)));
    for (xi, hid) in x.chunks_exact_mut(d).zip(bufs.hid.chunks_exact(f)).take(n) {
        project_add(&blk.w2, blk.res_rq, hid, xi, tally);
    }
    probe.act(a_res, Part::whole(n), ActData::I16(front(x, n * d)));
}

/// LayerNorm of each of the first `n` tokens of width `d` of `x` into `out`.
fn layernorm_tokens(
    ln: &crate::step::plan::Ln,
    (x, d, n): (&[i16], usize, usize),
    out: &mut [i16],
    tally: &mut Tally,
) {
    let d = d.max(1); // > 0 (Plan::new)
    for (xi, oi) in x.chunks_exact(d).zip(out.chunks_exact_mut(d)).take(n) {
        tally.ran(layernorm_s16(ln, xi, oi));
    }
}

/// `out = tally(rq(tokens) + embed)`: a token stream at its input scale.
fn embed(
    tokens: &[i16],
    rq: crate::fixed::Requant,
    emb: &[i16],
    out: &mut [i16],
    tally: &mut Tally,
) {
    for ((o, &t), &e) in out.iter_mut().zip(tokens).zip(emb) {
        *o = add_sat(rq.apply(t as i32), e as i32, tally);
    }
}

/// The amalgamated queries `q_A` (`[n_td, d]`, a slice of `tok`) from the
/// previous shared hidden state and the BU pseudo-queries.
pub(super) fn queries<'t, P: Probe>(
    plan: &Plan,
    h_shared: &[i16],
    bu_tokens: &[i16],
    tok: &'t mut [i16],
    tally: &mut Tally,
    probe: &mut P,
) -> &'t [i16] {
    let c = &plan.cfg;
    let (d, ntd, nbu) = (c.d_td as usize, c.n_td as usize, c.n_bu as usize);
    let (qh, rest) = tok.split_at_mut(cap::MAX_FFN);
    let (qtd, rest) = rest.split_at_mut(TOK_TD);
    let (xd, rest) = rest.split_at_mut(TOK_TD);
    let (qa, rest) = rest.split_at_mut(TOK_TD);
    let (xe, rest) = rest.split_at_mut(TOK_BU);
    let (eo, rest) = rest.split_at_mut(TOK_BU);
    let (ln, rest) = rest.split_at_mut(TOK_BU);
    let (q, rest) = rest.split_at_mut(TOK_BU);
    let (k, rest) = rest.split_at_mut(TOK_BU);
    let (v, rest) = rest.split_at_mut(TOK_BU);
    let (ctx, rest) = rest.split_at_mut(TOK_BU);
    let (hid, cat) = rest.split_at_mut(cap::MAX_N_BU * cap::MAX_FFN);

    let nqh = plan.query1.p.out_len;
    dense_leaky(&plan.query1, h_shared, qh, tally);
    probe.act(
        Act::QueryHidden,
        Part::whole(nqh),
        ActData::I16(front(qh, nqh)),
    );
    dense(&plan.query2, qh, qtd, tally);
    probe.act(
        Act::TdQueries,
        Part::whole(ntd),
        ActData::I16(front(qtd, ntd * d)),
    );
    match &plan.fusion {
        FusionPlan::None => qtd,
        FusionPlan::Mlp(f) => {
            // cat = q_TD ⊕ rq(q_BU).
            for (o, &q) in cat.iter_mut().zip(front(qtd, ntd * d)) {
                *o = q;
            }
            for (o, &t) in part_mut(cat, ntd * d, nbu * d).iter_mut().zip(bu_tokens) {
                *o = sat_i16(f.bu_rq.apply(t as i32));
            }
            let nh = f.w1.p.out_len;
            dense_leaky(&f.w1, cat, hid, tally);
            probe.act(
                Act::FuseHidden,
                Part::whole(nh),
                ActData::I16(front(hid, nh)),
            );
            dense(&f.w2, hid, qa, tally);
            probe.act(
                Act::FuseOut,
                Part::whole(ntd),
                ActData::I16(front(qa, ntd * d)),
            );
            qa
        }
        FusionPlan::Transformer(t) => {
            let mut bufs = Bufs {
                ln,
                q,
                k,
                v,
                ctx,
                hid,
            };
            let xe = front_mut(xe, nbu * d);
            embed(
                front(bu_tokens, nbu * d),
                t.enc_in_rq,
                t.bu_embed,
                xe,
                tally,
            );
            probe.act(Act::EncIn, Part::whole(nbu), ActData::I16(xe));
            attn_block(
                &t.enc_sa,
                xe,
                None,
                &mut bufs,
                [Act::EncLn1, Act::EncQkv, Act::EncCtx, Act::EncRes1],
                tally,
                probe,
            );
            ffn_block(
                &t.enc_ffn,
                xe,
                nbu,
                &mut bufs,
                [Act::EncLn2, Act::EncFfnHidden, Act::EncRes2],
                tally,
                probe,
            );
            layernorm_tokens(&t.enc_norm, (xe, d, nbu), eo, tally);
            let eo = front(eo, nbu * d);
            probe.act(Act::EncOut, Part::whole(nbu), ActData::I16(eo));
            let xd = front_mut(xd, ntd * d);
            embed(front(qtd, ntd * d), t.dec_in_rq, t.td_embed, xd, tally);
            probe.act(Act::DecIn, Part::whole(ntd), ActData::I16(xd));
            attn_block(
                &t.dec_sa,
                xd,
                None,
                &mut bufs,
                [Act::DecLn1, Act::DecQkv, Act::DecCtx, Act::DecRes1],
                tally,
                probe,
            );
            attn_block(
                &t.dec_ca,
                xd,
                Some(eo),
                &mut bufs,
                [Act::DecLn2, Act::DecCaQkv, Act::DecCaCtx, Act::DecRes2],
                tally,
                probe,
            );
            ffn_block(
                &t.dec_ffn,
                xd,
                ntd,
                &mut bufs,
                [Act::DecLn3, Act::DecFfnHidden, Act::DecRes3],
                tally,
                probe,
            );
            layernorm_tokens(&t.dec_norm, (xd, d, ntd), qa, tally);
            probe.act(
                Act::DecOut,
                Part::whole(ntd),
                ActData::I16(front(qa, ntd * d)),
            );
            qa
        }
    }
}
