//! Transposed 2-D convolution (the reconstruction decoders' upsampling), channels-last.
//!
//! It is the adjoint of a convolution: forward = (x · W) then col2im, backward =
//! im2col of the output gradient then two matrix products. Weights in PyTorch's
//! ConvTranspose2d layout `[cin, cout, k, k]`.
use super::conv2d::{col2im, im2col, ConvGeom};
use super::{add_row_sums, Scalar};
use faer::Par;
use rayon::prelude::*;

/// Shape of a transposed convolution `hi×wi×cin → ho×wo×cout`,
/// `ho = (hi − 1)·s − 2p + k`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvTGeom {
    /// The convolution this one is the transpose of (its input = our output).
    pub conv: ConvGeom,
}

impl ConvTGeom {
    /// Geometry from the input side.
    pub fn new(
        hi: usize,
        wi: usize,
        cin: usize,
        cout: usize,
        k: usize,
        s: usize,
        p: usize,
    ) -> Self {
        let ho = (hi - 1) * s + k - 2 * p;
        let wo = (wi - 1) * s + k - 2 * p;
        let conv = ConvGeom::new(ho, wo, cout, cin, k, s, p);
        debug_assert_eq!((conv.ho, conv.wo), (hi, wi));
        ConvTGeom { conv }
    }
    /// Input channels.
    pub fn in_ch(&self) -> usize {
        self.conv.cout
    }
    /// Output channels.
    pub fn out_ch(&self) -> usize {
        self.conv.cin
    }
    /// Elements of one input frame.
    pub fn in_len(&self) -> usize {
        self.conv.out_len()
    }
    /// Elements of one output frame.
    pub fn out_len(&self) -> usize {
        self.conv.in_len()
    }
    fn kkco(&self) -> usize {
        self.conv.kkc()
    }
}

/// Reusable buffers of one transposed convolution.
#[derive(Clone, Debug, Default)]
pub struct ConvTWs<S> {
    wt: Vec<S>,
    dwt: Vec<S>,
    cols: Vec<S>,
}

impl<S: Scalar> ConvTWs<S> {
    fn fit(&mut self, g: &ConvTGeom, nf: usize) {
        let n = g.in_ch() * g.kkco();
        self.wt.resize(n, S::zero());
        self.dwt.resize(n, S::zero());
        let c = g.conv.chunk().min(nf) * g.conv.ho * g.conv.wo * g.kkco();
        if self.cols.len() < c {
            self.cols.resize(c, S::zero());
        }
    }
}

/// `[cin, cout, k, k]` → `[cin, (ky, kx, co)]`.
fn pack<S: Scalar>(g: &ConvTGeom, w: &[S], wt: &mut [S]) {
    let (k, ci_n, co_n) = (g.conv.k, g.in_ch(), g.out_ch());
    for ci in 0..ci_n {
        for co in 0..co_n {
            for ky in 0..k {
                for kx in 0..k {
                    wt[ci * k * k * co_n + (ky * k + kx) * co_n + co] =
                        w[((ci * co_n + co) * k + ky) * k + kx];
                }
            }
        }
    }
}

fn unpack_add<S: Scalar>(g: &ConvTGeom, dwt: &[S], dw: &mut [S]) {
    let (k, ci_n, co_n) = (g.conv.k, g.in_ch(), g.out_ch());
    for ci in 0..ci_n {
        for co in 0..co_n {
            for ky in 0..k {
                for kx in 0..k {
                    dw[((ci * co_n + co) * k + ky) * k + kx] +=
                        dwt[ci * k * k * co_n + (ky * k + kx) * co_n + co];
                }
            }
        }
    }
}

/// `y = convT(x, w) + b` over `nf` frames (overwrites `y`).
#[allow(clippy::too_many_arguments)]
pub fn forward<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    nf: usize,
    w: &[S],
    b: &[S],
    y: &mut [S],
    ws: &mut ConvTWs<S>,
    par: Par,
) {
    ws.fit(g, nf);
    pack(g, w, &mut ws.wt);
    let rows_f = g.conv.ho * g.conv.wo;
    y[..nf * g.out_len()]
        .iter_mut()
        .for_each(|v| *v = S::zero());
    let mut f0 = 0;
    while f0 < nf {
        let n = g.conv.chunk().min(nf - f0);
        let r = n * rows_f;
        let cols = &mut ws.cols[..r * g.kkco()];
        let xc = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
        S::gemm(
            cols,
            false,
            xc,
            false,
            &ws.wt,
            false,
            r,
            g.kkco(),
            g.in_ch(),
            par,
        );
        col2im(
            &g.conv,
            cols,
            n,
            &mut y[f0 * g.out_len()..(f0 + n) * g.out_len()],
            par,
        );
        f0 += n;
    }
    super::add_bias(&mut y[..nf * g.out_len()], b);
}

/// Gradients of [`forward`]: adds into `dw`, `db` and (if given) `dx`.
/// Split over threads by frames as [`super::conv2d::backward`] is (partials summed
/// in part order: deterministic for a given thread count).
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    nf: usize,
    w: &[S],
    dy: &[S],
    dx: Option<&mut [S]>,
    dw: &mut [S],
    db: &mut [S],
    ws: &mut ConvTWs<S>,
    par: Par,
) {
    ws.fit(g, nf);
    pack(g, w, &mut ws.wt);
    ws.dwt.iter_mut().for_each(|v| *v = S::zero());
    let parts = match par {
        Par::Rayon(k) => k.get().min(nf),
        _ => 1,
    };
    if parts <= 1 {
        backward_part(g, x, nf, &ws.wt, dy, dx, &mut ws.dwt, &mut ws.cols, par);
    } else {
        let per = nf.div_ceil(parts);
        let wt = &ws.wt;
        let run = |p: usize, dxp: Option<&mut [S]>| {
            let f0 = p * per;
            let n = per.min(nf - f0);
            let mut dwt = vec![S::zero(); wt.len()];
            let mut cols =
                vec![S::zero(); g.conv.chunk().min(n) * g.conv.ho * g.conv.wo * g.kkco()];
            backward_part(
                g,
                &x[f0 * g.in_len()..],
                n,
                wt,
                &dy[f0 * g.out_len()..],
                dxp,
                &mut dwt,
                &mut cols,
                Par::Seq,
            );
            dwt
        };
        let partials: Vec<Vec<S>> = match dx {
            Some(dx) => dx[..nf * g.in_len()]
                .par_chunks_mut(per * g.in_len())
                .enumerate()
                .map(|(p, d)| run(p, Some(d)))
                .collect(),
            None => (0..nf.div_ceil(per))
                .into_par_iter()
                .map(|p| run(p, None))
                .collect(),
        };
        for part in &partials {
            for (a, &b) in ws.dwt.iter_mut().zip(part) {
                *a += b;
            }
        }
    }
    add_row_sums(&dy[..nf * g.out_len()], g.out_ch(), db);
    unpack_add(g, &ws.dwt, dw);
}

#[allow(clippy::too_many_arguments)]
fn backward_part<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    nf: usize,
    wt: &[S],
    dy: &[S],
    mut dx: Option<&mut [S]>,
    dwt: &mut [S],
    cols_buf: &mut [S],
    par: Par,
) {
    let rows_f = g.conv.ho * g.conv.wo;
    let mut f0 = 0;
    while f0 < nf {
        let n = g.conv.chunk().min(nf - f0);
        let r = n * rows_f;
        let cols = &mut cols_buf[..r * g.kkco()];
        im2col(
            &g.conv,
            &dy[f0 * g.out_len()..(f0 + n) * g.out_len()],
            n,
            cols,
            par,
        );
        let xc = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
        S::gemm(
            dwt,
            true,
            xc,
            true,
            cols,
            false,
            g.in_ch(),
            g.kkco(),
            r,
            par,
        );
        if let Some(dx) = dx.as_deref_mut() {
            let dxc = &mut dx[f0 * g.in_len()..(f0 + n) * g.in_len()];
            S::gemm(
                dxc,
                true,
                cols,
                false,
                wt,
                true,
                r,
                g.in_ch(),
                g.kkco(),
                par,
            );
        }
        f0 += n;
    }
}
