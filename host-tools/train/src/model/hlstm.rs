//! The hierarchical LSTM (model.md §3): the TD, BU and joint cells on this
//! tick's points and joints (each with the previous shared state), and the
//! shared cell on their three hidden states. Run per tick inside the recurrent
//! loop; the weight gradients are taken over all ticks at once afterwards.
use super::heads::head_j_row;
use super::step::{CellState, StepState};
use super::weights::{Cell, G, W};
use super::{add_to, zeros, Dims};
use crate::ops::{lstm, Scalar};
use faer::Par;

/// One cell over a batch: states with `T + 1` slots (slot 0 = the initial
/// state), inputs and gates per tick.
pub(super) struct CellTape<S> {
    /// Hidden size.
    hd: usize,
    /// Input width.
    xin: usize,
    /// `h`, `[T + 1, B, hd]`.
    pub(super) h: Vec<S>,
    /// `c`, `[T + 1, B, hd]`.
    pub(super) c: Vec<S>,
    /// Inputs, `[T, B, xin]`.
    x: Vec<S>,
    /// Gate activations, `[T, B, 4·hd]`.
    gates: Vec<S>,
}

impl<S: Scalar> CellTape<S> {
    fn new(dm: &Dims, hd: usize, xin: usize, on: bool) -> Self {
        let k = |n: usize| zeros::<S>(if on { n } else { 0 });
        CellTape {
            hd,
            xin,
            h: zeros((dm.t + 1) * dm.b * hd),
            c: zeros((dm.t + 1) * dm.b * hd),
            x: k(dm.n * xin),
            gates: k(dm.n * 4 * hd),
        }
    }

    /// Hidden state of sequence `bi` at slot `s`.
    pub(super) fn h_at(&self, s: usize, b: usize, bi: usize) -> &[S] {
        let o = (s * b + bi) * self.hd;
        &self.h[o..o + self.hd]
    }

    fn x_row(&mut self, f: usize) -> &mut [S] {
        &mut self.x[f * self.xin..(f + 1) * self.xin]
    }

    /// One LSTM step at tick `t` (slot `t` → slot `t + 1`).
    fn step(&mut self, w: &Cell<&[S]>, t: usize, b: usize) {
        let (hd, xin) = (self.hd, self.xin);
        let (s0, s1) = (t * b * hd, (t + 1) * b * hd);
        let (hl, hr) = self.h.split_at_mut(s1);
        let (cl, cr) = self.c.split_at_mut(s1);
        lstm::forward(
            &self.x[t * b * xin..(t + 1) * b * xin],
            &hl[s0..],
            &cl[s0..],
            w.wih,
            w.whh,
            w.b,
            b,
            &mut self.gates[t * b * 4 * hd..(t + 1) * b * 4 * hd],
            &mut cr[..b * hd],
            &mut hr[..b * hd],
        );
    }

    /// Seeds slot 0 from a closed-loop state (when its size fits).
    fn load(&mut self, st: &CellState, tt: usize) {
        for (dst, src) in [(&mut self.h, &st.h), (&mut self.c, &st.c)] {
            if src.len() == dst.len() / (tt + 1) {
                for (a, &v) in dst.iter_mut().zip(src) {
                    *a = S::from_f64(v as f64);
                }
            }
        }
    }

    /// The last slot, as a closed-loop state.
    fn save(&self, tt: usize) -> CellState {
        let last = |v: &[S]| {
            let wdt = v.len() / (tt + 1);
            v[tt * wdt..].iter().map(|x| x.to_f64() as f32).collect()
        };
        CellState {
            h: last(&self.h),
            c: last(&self.c),
        }
    }
}

/// The four cells' activations.
pub(super) struct Hlstm<S> {
    pub(super) td: CellTape<S>,
    pub(super) bu: CellTape<S>,
    pub(super) j: CellTape<S>,
    pub(super) shared: CellTape<S>,
}

/// The joint input of one tick.
pub(super) struct JointIn<'a, S> {
    /// Noisy measured joints (all frames).
    pub(super) noisy: &'a [S],
    /// Clean measured joints (all frames).
    pub(super) clean: &'a [S],
    /// The prediction fed back at the run's first tick (closed loop).
    pub(super) prev_jhat: &'a [S],
    /// Whether this tick takes the model's own previous prediction.
    pub(super) fed_back: bool,
}

impl<S: Scalar> Hlstm<S> {
    pub(super) fn new(dm: &Dims) -> Self {
        let (h, hs, nm) = (dm.h, dm.hs, dm.nm());
        Hlstm {
            td: CellTape::new(dm, h, 2 * dm.ntd + hs, true),
            bu: CellTape::new(dm, h, 2 * dm.nbu + hs, dm.bu),
            j: CellTape::new(dm, h, dm.nj + hs, true),
            shared: CellTape::new(dm, hs, nm * h, true),
        }
    }

    /// Seeds slot 0 from a closed-loop state.
    pub(super) fn load(&mut self, st: &StepState, tt: usize) {
        self.td.load(&st.td, tt);
        self.bu.load(&st.bu, tt);
        self.j.load(&st.j, tt);
        self.shared.load(&st.shared, tt);
    }

    /// The last slot of every cell into `st`.
    pub(super) fn save(&self, tt: usize, st: &mut StepState) {
        st.td = self.td.save(tt);
        st.bu = self.bu.save(tt);
        st.j = self.j.save(tt);
        st.shared = self.shared.save(tt);
    }

    /// Tick `t`: the three modality cells on `pttd`, `ptbu` (all frames) and the
    /// joints, then the shared cell.
    pub(super) fn forward_tick(
        &mut self,
        dm: &Dims,
        w: &W<S>,
        t: usize,
        pttd: &[S],
        ptbu: &[S],
        ji: &JointIn<S>,
    ) {
        let (b, h, hs, ntd, nbu, nj) = (dm.b, dm.h, dm.hs, dm.ntd, dm.nbu, dm.nj);
        for bi in 0..b {
            let f = t * b + bi;
            let hrow = &self.shared.h[(t * b + bi) * hs..(t * b + bi + 1) * hs];
            let r = self.td.x_row(f);
            r[..2 * ntd].copy_from_slice(&pttd[f * 2 * ntd..(f + 1) * 2 * ntd]);
            r[2 * ntd..].copy_from_slice(hrow);
            if dm.bu {
                let r = self.bu.x_row(f);
                r[..2 * nbu].copy_from_slice(&ptbu[f * 2 * nbu..(f + 1) * 2 * nbu]);
                r[2 * nbu..].copy_from_slice(hrow);
            }
            let o = (t * b + bi) * h;
            let (jh, jx) = (&self.j.h, &mut self.j.x[f * (nj + hs)..(f + 1) * (nj + hs)]);
            if ji.fed_back {
                // The previous tick's prediction, with this tick's noise.
                let pred = &mut jx[..nj];
                if t == 0 {
                    pred.copy_from_slice(ji.prev_jhat);
                } else {
                    head_j_row(w.head_j.w, w.head_j.b, &jh[o..o + h], pred);
                }
                for (i, v) in pred.iter_mut().enumerate() {
                    *v += ji.noisy[f * nj + i] - ji.clean[f * nj + i];
                }
            } else {
                jx[..nj].copy_from_slice(&ji.noisy[f * nj..(f + 1) * nj]);
            }
            jx[nj..].copy_from_slice(hrow);
        }
        self.td.step(&w.lstm_td, t, b);
        if dm.bu {
            self.bu.step(&w.lstm_bu, t, b);
        }
        self.j.step(&w.lstm_j, t, b);
        let nm = dm.nm();
        for bi in 0..b {
            let f = t * b + bi;
            let (td, bu, j) = (&self.td, &self.bu, &self.j);
            let r = self.shared.x_row(f);
            r[..h].copy_from_slice(td.h_at(t + 1, b, bi));
            if dm.bu {
                r[h..2 * h].copy_from_slice(bu.h_at(t + 1, b, bi));
            }
            r[(nm - 1) * h..].copy_from_slice(j.h_at(t + 1, b, bi));
        }
        self.shared.step(&w.lstm_s, t, b);
    }
}

/// One cell's gradients: on its states (`T + 1` slots, like the tape), the
/// carried `∂L/∂c` of the tick being back-propagated, and on its gates.
pub(super) struct CellGrad<S> {
    pub(super) dh: Vec<S>,
    dcarry: Vec<S>,
    dgates: Vec<S>,
}

impl<S: Scalar> CellGrad<S> {
    fn new(dm: &Dims, tape: &CellTape<S>) -> Self {
        CellGrad {
            dh: zeros(tape.h.len()),
            dcarry: zeros(dm.b * tape.hd),
            dgates: zeros(tape.gates.len()),
        }
    }
}

/// The four cells' gradients, and the input-gradient scratch of one tick.
pub(super) struct HlstmGrad<S> {
    pub(super) td: CellGrad<S>,
    pub(super) bu: CellGrad<S>,
    pub(super) j: CellGrad<S>,
    pub(super) shared: CellGrad<S>,
    dx_s: Vec<S>,
    dx_m: Vec<S>,
}

impl<S: Scalar> HlstmGrad<S> {
    pub(super) fn new(dm: &Dims, tape: &Hlstm<S>) -> Self {
        let (b, h, hs) = (dm.b, dm.h, dm.hs);
        HlstmGrad {
            td: CellGrad::new(dm, &tape.td),
            bu: CellGrad::new(dm, &tape.bu),
            j: CellGrad::new(dm, &tape.j),
            shared: CellGrad::new(dm, &tape.shared),
            dx_s: zeros(b * dm.nm() * h),
            dx_m: zeros(b * (2 * dm.ntd.max(dm.nbu) + hs).max(dm.nj + hs)),
        }
    }
}

/// Backward of one cell's step at tick `t` from `dg.dh` (slot `t + 1`): writes
/// `dx` (`[B, xin]`), adds into `dg.dh` at slot `t`.
fn step_backward<S: Scalar>(
    tape: &CellTape<S>,
    w: &Cell<&[S]>,
    t: usize,
    b: usize,
    dg: &mut CellGrad<S>,
    dx: &mut [S],
) {
    let hd = tape.hd;
    let (f0, f1) = (t * b, (t + 1) * b);
    let (s_prev, s_cur) = (t * b * hd, (t + 1) * b * hd);
    dx.iter_mut().for_each(|v| *v = S::zero());
    let (lo, hi) = dg.dh.split_at_mut(s_cur);
    lstm::backward(
        &tape.gates[f0 * 4 * hd..f1 * 4 * hd],
        &tape.c[s_prev..s_prev + b * hd],
        &tape.c[s_cur..s_cur + b * hd],
        w.wih,
        w.whh,
        b,
        &hi[..b * hd],
        &mut dg.dcarry,
        &mut dg.dgates[f0 * 4 * hd..f1 * 4 * hd],
        dx,
        &mut lo[s_prev..s_prev + b * hd],
    );
}

/// Backward of a cell fed by points and the shared state (TD, BU) at tick `t`:
/// the points' part of its input gradient into `dpt` (`np2` values a frame),
/// the rest into the shared state's gradient `dsh` at slot `t`. `dx_m` is scratch.
#[allow(clippy::too_many_arguments)]
fn points_cell_backward<S: Scalar>(
    tape: &CellTape<S>,
    w: &Cell<&[S]>,
    t: usize,
    b: usize,
    dg: &mut CellGrad<S>,
    dx_m: &mut [S],
    dpt: &mut [S],
    np2: usize,
    dsh: &mut [S],
    hs: usize,
) {
    let xin = tape.xin;
    let dx = &mut dx_m[..b * xin];
    step_backward(tape, w, t, b, dg, dx);
    for bi in 0..b {
        let f = t * b + bi;
        let r = &dx[bi * xin..(bi + 1) * xin];
        add_to(&mut dpt[f * np2..(f + 1) * np2], &r[..np2]);
        let o = t * b * hs + bi * hs;
        add_to(&mut dsh[o..o + hs], &r[np2..]);
    }
}

impl<S: Scalar> Hlstm<S> {
    /// Backward of tick `t`: the shared cell, then the TD, BU and joint cells.
    /// Adds into `dpttd`, `dptbu` (all frames), the shared state's gradient at
    /// slot `t` and, for a fed-back joint input, into the joint head.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn backward_tick(
        &self,
        dm: &Dims,
        w: &W<S>,
        t: usize,
        fed_back: bool,
        dg: &mut HlstmGrad<S>,
        dpttd: &mut [S],
        dptbu: &mut [S],
        g: &mut G<S>,
    ) {
        let (b, h, hs, nm) = (dm.b, dm.h, dm.hs, dm.nm());
        step_backward(&self.shared, &w.lstm_s, t, b, &mut dg.shared, &mut dg.dx_s);
        for bi in 0..b {
            let o = (t + 1) * b * h + bi * h;
            let r = &dg.dx_s[bi * nm * h..(bi + 1) * nm * h];
            add_to(&mut dg.td.dh[o..o + h], &r[..h]);
            if dm.bu {
                add_to(&mut dg.bu.dh[o..o + h], &r[h..2 * h]);
            }
            add_to(&mut dg.j.dh[o..o + h], &r[(nm - 1) * h..]);
        }
        // Modality cells.
        let dsh = &mut dg.shared.dh[..];
        let (ntd2, dx) = (2 * dm.ntd, &mut dg.dx_m[..]);
        points_cell_backward(
            &self.td, &w.lstm_td, t, b, &mut dg.td, dx, dpttd, ntd2, dsh, hs,
        );
        if dm.bu {
            let (nbu2, dx) = (2 * dm.nbu, &mut dg.dx_m[..]);
            points_cell_backward(
                &self.bu, &w.lstm_bu, t, b, &mut dg.bu, dx, dptbu, nbu2, dsh, hs,
            );
        }
        let nj = dm.nj;
        let dx = &mut dg.dx_m[..b * self.j.xin];
        step_backward(&self.j, &w.lstm_j, t, b, &mut dg.j, dx);
        for bi in 0..b {
            let r = &dx[bi * self.j.xin..(bi + 1) * self.j.xin];
            if t > 0 && fed_back {
                // A fed-back joint input is W_J h_j(t−1) + b_J: its gradient goes
                // to the joint head and to h_j of tick t−1 (slot t), which is
                // back-propagated next iteration.
                let o = t * b * h + bi * h;
                let (wj, hj) = (w.head_j.w, &self.j.h);
                for (i, &dv) in r[..nj].iter().enumerate() {
                    g.head_j.b[i] += dv;
                    for kk in 0..h {
                        g.head_j.w[i * h + kk] += dv * hj[o + kk];
                        dg.j.dh[o + kk] += dv * wj[i * h + kk];
                    }
                }
            }
            let o = t * b * hs + bi * hs;
            add_to(&mut dg.shared.dh[o..o + hs], &r[nj..]);
        }
    }

    /// The cells' weight gradients over all ticks at once (`h_prev` = slots `0..T`).
    pub(super) fn weight_grads(&self, dm: &Dims, dg: &HlstmGrad<S>, g: &mut G<S>, par: Par) {
        let n = dm.n;
        for (tape, d, gc) in [
            (&self.td, &dg.td, &mut g.lstm_td),
            (&self.bu, &dg.bu, &mut g.lstm_bu),
            (&self.j, &dg.j, &mut g.lstm_j),
            (&self.shared, &dg.shared, &mut g.lstm_s),
        ] {
            if tape.gates.is_empty() {
                continue;
            }
            let h = &tape.h[..n * tape.hd];
            lstm::weight_grads(&d.dgates, &tape.x, h, n, gc.wih, gc.whh, gc.b, par);
        }
    }
}
