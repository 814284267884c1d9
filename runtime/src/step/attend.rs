//! The A³ module's attention (model.md §2): BU spatial softmax → BU points and
//! pseudo-queries (channel group by channel group), and the TD attention
//! (the A² step) → TD maps and points.

use super::plan::{BuPlan, Conv, Plan};
use super::{front, front_mut, part, ActData, Command, Part, Probe, Tally, BU_GROUP, HW};
use crate::blob::Act;
use crate::config::cap;
use crate::kernels::attention_pool_s16::{bu_pool_s16, td_attention_s16, TdParams};
use crate::kernels::conv2d_s8::Conv2dS8Params;
use crate::kernels::softmax_s16::PRE_SHIFT_I16;
use crate::kernels::spatial_softmax_s16::softmax_map;

/// The regions the BU branch reads and writes (step's module docs).
pub(super) struct BuRegions<'r> {
    /// Trunk 2's output.
    pub a: &'r [u8],
    /// `f_TD`.
    pub b: &'r [u8],
    /// One group of BU head channels.
    pub g: &'r mut [u8],
    /// One BU map and its exps.
    pub m: &'r mut [u8],
    /// The pooled tokens, `[n_bu, d]`.
    pub tokens: &'r mut [i16],
}

/// BU head (int16 logits) in groups of [`BU_GROUP`] channels (trunk 2 in `a`, `f_TD` in `b`)
/// → one map at a time in `m` → the point into `cmd`, the pooled token into
/// `tokens` (`[n_bu, d]`).
pub(super) fn bu_branch<P: Probe>(
    plan: &Plan,
    bu: &BuPlan,
    r: BuRegions,
    cmd: &mut Command,
    t: &mut Tally,
    probe: &mut P,
) {
    let BuRegions { a, b, g, m, tokens } = r;
    let feat = plan.feat;
    let hw = feat * feat;
    let shape = plan.td_shape();
    let d = shape.c;
    let nbu = bu.head.p.out_c;
    let in_c = bu.head.p.in_c;
    let trunk2: &[i8] = bytemuck::cast_slice(front(a, hw * in_c));
    let f_td: &[i8] = bytemuck::cast_slice(front(b, hw * d));
    let (map, exps) = m.split_at_mut(2 * HW);
    // Typed views of the whole regions first (their lengths and alignment are
    // constants), then the plan's part of them.
    let map = front_mut(bytemuck::cast_slice_mut::<u8, i16>(map), hw);
    let exps: &mut [u32] = bytemuck::cast_slice_mut(&mut exps[..4 * HW]);
    // One BU point and one pooled token per channel, in channel order.
    let mut outs = cmd
        .bu_points
        .iter_mut()
        .zip(tokens.chunks_exact_mut(d.max(1)));
    for g0 in (0..nbu).step_by(BU_GROUP) {
        let cg = (nbu - g0).min(BU_GROUP);
        let group = Conv {
            p: Conv2dS8Params {
                out_c: cg,
                ..bu.head.p
            },
            w: part(bu.head.w, g0 * 9 * in_c, cg * 9 * in_c),
            b: part(bu.head.b, g0, cg),
            rq: bu.head.rq.sub(g0, cg),
        };
        // The BU logits are int16: at τ_BU = 0.01 an int8 step was ~4 τ.
        let g16 = front_mut(bytemuck::cast_slice_mut::<u8, i16>(g), hw * cg);
        super::cnn::conv(&group, trunk2, g16, t);
        let channels = Part {
            first: g0,
            count: cg,
            of: nbu,
        };
        probe.act(Act::BuFeat, channels, ActData::I16(g16));
        for (j, (pt, tok)) in outs.by_ref().take(cg).enumerate() {
            let ch = g0 + j;
            let g16: &[i16] = g16;
            // Channel j of the group's HWC map (Plan::new: every index is in it).
            let logit = |i: usize| g16.get(i * cg + j).map_or(0, |&v| v as i32);
            *pt = t.ran(softmax_map(
                feat,
                feat,
                logit,
                PRE_SHIFT_I16,
                bu.map_rq,
                exps,
                map,
            ));
            let one = Part {
                first: ch,
                count: 1,
                of: nbu,
            };
            probe.act(Act::BuMap, one, ActData::I16(map));
            t.ran(bu_pool_s16(
                map, 1, f_td, shape, plan.td_zp, bu.pool_rq, tok,
            ));
        }
    }
    cmd.n_bu = nbu as u8;
    probe.act(
        Act::BuPoints,
        Part::whole(nbu),
        ActData::Points(front(&cmd.bu_points, nbu)),
    );
    probe.act(
        Act::BuQueries,
        Part::whole(nbu),
        ActData::I16(front(tokens, nbu * d)),
    );
}

/// The A² step: amalgamated queries `q_a` (`[n_td, d]`) against `f_TD` (in
/// `b`) → TD maps (in `td`) and the TD points into `cmd`.
pub(super) fn td_attention<P: Probe>(
    plan: &Plan,
    q_a: &[i16],
    b: &[u8],
    td: &mut [u8],
    cmd: &mut Command,
    t: &mut Tally,
    probe: &mut P,
) {
    let shape = plan.td_shape();
    let (hw, d) = (shape.hw(), shape.c);
    let ntd = plan.cfg.n_td as usize;
    let f_td: &[i8] = bytemuck::cast_slice(front(b, hw * d));
    let (scores, rest) = td.split_at_mut(4 * HW);
    let (exps, maps) = rest.split_at_mut(4 * HW);
    let scores = front_mut(bytemuck::cast_slice_mut::<u8, i32>(scores), hw);
    let exps = front_mut(bytemuck::cast_slice_mut::<u8, u32>(exps), hw);
    let maps: &mut [i16] = bytemuck::cast_slice_mut(&mut maps[..2 * cap::MAX_N_TD * HW]);
    let maps = front_mut(maps, ntd * hw);
    let p = TdParams {
        n_q: ntd,
        shape,
        feat_zp: plan.td_zp,
        rq: plan.td_rq,
    };
    let points = front_mut(&mut cmd.td_points, ntd);
    t.ran(td_attention_s16(
        front(q_a, ntd * d),
        f_td,
        &p,
        scores,
        exps,
        maps,
        points,
    ));
    cmd.n_td = ntd as u8;
    probe.act(Act::TdMap, Part::whole(ntd), ActData::I16(maps));
    probe.act(
        Act::TdPoints,
        Part::whole(ntd),
        ActData::Points(front(&cmd.td_points, ntd)),
    );
}
