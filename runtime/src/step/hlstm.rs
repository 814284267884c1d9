//! The hierarchical LSTM (model.md §3) and the joint head: LSTM_TD, LSTM_BU and
//! LSTM_J read this tick's points / joints and the previous `h_shared`; the
//! shared cell reads their new hidden states; the joint head reads `h_J`.

use super::plan::Plan;
use super::{front, front_mut, part_mut, ActData, CellState, Command, Part, Probe, State, Tally};
use crate::blob::Act;
use crate::config::cap;
use crate::fixed::{round_shift_i64, sat_i16};
use crate::kernels::dense_s16::dense_s16;
use crate::kernels::lstm_s16::{lstm_s16_step, LstmS16Weights};

/// Longest cell input: points or joints ⊕ h_shared, or the shared cell's three hiddens.
const X_MAX: usize = 3 * cap::MAX_HIDDEN + 2 * cap::MAX_N_BU;

fn run_cell<P: Probe>(
    w: &LstmS16Weights,
    x: &[i16],
    cell: &mut CellState,
    acts: [Act; 2],
    tally: &mut Tally,
    probe: &mut P,
) {
    let h = w.hidden;
    let (ch, cc) = (front_mut(&mut cell.h, h), front_mut(&mut cell.c, h));
    tally.ran(lstm_s16_step(w, front(x, w.input_len), ch, cc));
    probe.act(acts[0], Part::whole(h), ActData::I16(cc));
    probe.act(acts[1], Part::whole(h), ActData::I16(ch));
}

/// Points (Q15) ⊕ h_shared (Q15) into `x`; returns the length.
fn points_and_shared(
    x: &mut [i16],
    pts: &[crate::kernels::spatial_softmax_s16::PointQ15],
    hs: &[i16],
) -> usize {
    let np = pts.len();
    for (xy, p) in x.chunks_exact_mut(2).zip(pts) {
        xy.copy_from_slice(&[p.x, p.y]);
    }
    for (o, &v) in part_mut(x, 2 * np, hs.len()).iter_mut().zip(hs) {
        *o = v;
    }
    2 * np + hs.len()
}

/// All four cells and the joint head; returns the `PredJoints` integers.
pub(super) fn cells_and_joint_head<P: Probe>(
    plan: &Plan,
    state: &mut State,
    cmd: &Command,
    joints: &[i32; cap::JOINTS],
    blind: bool,
    tally: &mut Tally,
    probe: &mut P,
) -> [i16; cap::JOINTS] {
    let c = &plan.cfg;
    let hs = c.shared_hidden as usize;
    let h = c.lstm_hidden as usize;
    let h_shared = state.shared.h;
    let h_shared = front(&h_shared, hs);
    let mut x = [0i16; X_MAX];

    points_and_shared(&mut x, front(&cmd.td_points, cmd.n_td as usize), h_shared);
    run_cell(
        &plan.lstm_td,
        &x,
        &mut state.td,
        [Act::LstmTdCell, Act::LstmTdHidden],
        tally,
        probe,
    );
    if let Some(bu) = &plan.bu {
        points_and_shared(&mut x, front(&cmd.bu_points, cmd.n_bu as usize), h_shared);
        run_cell(
            &bu.cell,
            &x,
            &mut state.bu,
            [Act::LstmBuCell, Act::LstmBuHidden],
            tally,
            probe,
        );
    }
    // LSTM_J's input is Q14 (module docs of `step`): normalised joints, or the
    // previous prediction during the blind ticks, then h_shared halved.
    for (dim, xj) in x[..cap::JOINTS].iter_mut().enumerate() {
        *xj = if blind {
            sat_i16(plan.feedback_rq.apply(state.fed_back[dim] as i32))
        } else {
            let (q, s) = plan.joint_io[dim].normalize(joints[dim]);
            tally.sat += s as u32;
            q
        };
    }
    probe.act(
        Act::Joints,
        Part::whole(cap::JOINTS),
        ActData::I16(&x[..cap::JOINTS]),
    );
    for (o, &v) in x[cap::JOINTS..].iter_mut().zip(h_shared) {
        *o = round_shift_i64(v as i64, 1) as i16;
    }
    run_cell(
        &plan.lstm_j,
        &x,
        &mut state.joint,
        [Act::LstmJCell, Act::LstmJHidden],
        tally,
        probe,
    );

    // The shared cell's input: h_TD ⊕ h_BU (if any) ⊕ h_J.
    let h_bu = if plan.bu.is_some() {
        front(&state.bu.h, h)
    } else {
        &[]
    };
    let hiddens = [front(&state.td.h, h), h_bu, front(&state.joint.h, h)];
    for (o, &v) in x.iter_mut().zip(hiddens.into_iter().flatten()) {
        *o = v;
    }
    run_cell(
        &plan.lstm_s,
        &x,
        &mut state.shared,
        [Act::LstmSCell, Act::LstmSHidden],
        tally,
        probe,
    );

    let mut pred = [0i16; cap::JOINTS];
    let l = &plan.head_j;
    tally.ran(dense_s16(
        &l.p,
        front(&state.joint.h, h),
        l.w,
        l.b,
        l.rq,
        &mut pred,
    ));
    probe.act(
        Act::PredJoints,
        Part::whole(cap::JOINTS),
        ActData::I16(&pred),
    );
    pred
}
