//! 2-D convolution, channels-last, as im2col + one faer matrix product per chunk
//! of frames (the whole batch's frames go through at once, chunked only to bound
//! the im2col buffer). Weights in PyTorch OIHW layout.
use super::{add_row_sums, Scalar};
use faer::Par;
use rayon::prelude::*;

/// Shape of a convolution: input `h×w×cin`, kernel `k×k`, output `ho×wo×cout`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Kernel side.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub pad: usize,
    /// Output height.
    pub ho: usize,
    /// Output width.
    pub wo: usize,
}

impl ConvGeom {
    /// The geometry of a `k×k`, stride `s`, pad `p` convolution on `h×w×cin`.
    pub fn new(h: usize, w: usize, cin: usize, cout: usize, k: usize, s: usize, p: usize) -> Self {
        ConvGeom {
            h,
            w,
            cin,
            cout,
            k,
            stride: s,
            pad: p,
            ho: (h + 2 * p - k) / s + 1,
            wo: (w + 2 * p - k) / s + 1,
        }
    }
    /// Elements of one input frame.
    pub fn in_len(&self) -> usize {
        self.h * self.w * self.cin
    }
    /// Elements of one output frame.
    pub fn out_len(&self) -> usize {
        self.ho * self.wo * self.cout
    }
    /// Width of one im2col row.
    pub fn kkc(&self) -> usize {
        self.k * self.k * self.cin
    }
    /// Frames per chunk so an im2col buffer stays near 2 M elements.
    pub fn chunk(&self) -> usize {
        (2_000_000 / (self.ho * self.wo * self.kkc()).max(1)).max(1)
    }
}

/// im2col of `nf` frames: `cols[(f, oy, ox), (ky, kx, ci)]`, zero outside the image.
/// Frames are independent, so with `Par::Rayon` they are split over threads
/// (disjoint writes: the result does not depend on the thread count).
pub fn im2col<S: Scalar>(g: &ConvGeom, x: &[S], nf: usize, cols: &mut [S], par: Par) {
    let rf = g.ho * g.wo * g.kkc();
    let body =
        |(f, cf): (usize, &mut [S])| im2col_frame(g, &x[f * g.in_len()..(f + 1) * g.in_len()], cf);
    if matches!(par, Par::Rayon(_)) && nf > 1 {
        cols[..nf * rf]
            .par_chunks_mut(rf)
            .enumerate()
            .for_each(body);
    } else {
        cols[..nf * rf].chunks_mut(rf).enumerate().for_each(body);
    }
}

fn im2col_frame<S: Scalar>(g: &ConvGeom, xf: &[S], cols: &mut [S]) {
    let kkc = g.kkc();
    for oy in 0..g.ho {
        for ox in 0..g.wo {
            let row = &mut cols[(oy * g.wo + ox) * kkc..][..kkc];
            for ky in 0..g.k {
                let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                let dst = &mut row[ky * g.k * g.cin..(ky + 1) * g.k * g.cin];
                if iy < 0 || iy >= g.h as isize {
                    dst.iter_mut().for_each(|v| *v = S::zero());
                    continue;
                }
                for kx in 0..g.k {
                    let ix = (ox * g.stride + kx) as isize - g.pad as isize;
                    let d = &mut dst[kx * g.cin..(kx + 1) * g.cin];
                    if ix < 0 || ix >= g.w as isize {
                        d.iter_mut().for_each(|v| *v = S::zero());
                    } else {
                        let o = (iy as usize * g.w + ix as usize) * g.cin;
                        d.copy_from_slice(&xf[o..o + g.cin]);
                    }
                }
            }
        }
    }
}

/// The adjoint of [`im2col`]: scatter-add `cols` back into `x` (`nf` frames;
/// per-frame disjoint, so threads do not change the result).
pub fn col2im<S: Scalar>(g: &ConvGeom, cols: &[S], nf: usize, x: &mut [S], par: Par) {
    let rf = g.ho * g.wo * g.kkc();
    let body = |(f, xf): (usize, &mut [S])| col2im_frame(g, &cols[f * rf..(f + 1) * rf], xf);
    if matches!(par, Par::Rayon(_)) && nf > 1 {
        x[..nf * g.in_len()]
            .par_chunks_mut(g.in_len())
            .enumerate()
            .for_each(body);
    } else {
        x[..nf * g.in_len()]
            .chunks_mut(g.in_len())
            .enumerate()
            .for_each(body);
    }
}

fn col2im_frame<S: Scalar>(g: &ConvGeom, cols: &[S], xf: &mut [S]) {
    let kkc = g.kkc();
    for oy in 0..g.ho {
        for ox in 0..g.wo {
            let row = &cols[(oy * g.wo + ox) * kkc..][..kkc];
            for ky in 0..g.k {
                let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                if iy < 0 || iy >= g.h as isize {
                    continue;
                }
                for kx in 0..g.k {
                    let ix = (ox * g.stride + kx) as isize - g.pad as isize;
                    if ix < 0 || ix >= g.w as isize {
                        continue;
                    }
                    let o = (iy as usize * g.w + ix as usize) * g.cin;
                    let s = &row[(ky * g.k + kx) * g.cin..][..g.cin];
                    for (d, &v) in xf[o..o + g.cin].iter_mut().zip(s) {
                        *d += v;
                    }
                }
            }
        }
    }
}

/// OIHW `[cout, cin, k, k]` → the im2col weight matrix `[(ky, kx, ci), cout]`.
fn pack_weight<S: Scalar>(g: &ConvGeom, w: &[S], wk: &mut [S]) {
    let k = g.k;
    for co in 0..g.cout {
        for ci in 0..g.cin {
            for ky in 0..k {
                for kx in 0..k {
                    wk[((ky * k + kx) * g.cin + ci) * g.cout + co] =
                        w[((co * g.cin + ci) * k + ky) * k + kx];
                }
            }
        }
    }
}

/// Add the im2col-layout weight gradient into an OIHW gradient.
fn unpack_add<S: Scalar>(g: &ConvGeom, dwk: &[S], dw: &mut [S]) {
    let k = g.k;
    for co in 0..g.cout {
        for ci in 0..g.cin {
            for ky in 0..k {
                for kx in 0..k {
                    dw[((co * g.cin + ci) * k + ky) * k + kx] +=
                        dwk[((ky * k + kx) * g.cin + ci) * g.cout + co];
                }
            }
        }
    }
}

/// Reusable buffers of one convolution (allocated once, reused per call).
#[derive(Clone, Debug, Default)]
pub struct ConvWs<S> {
    wk: Vec<S>,
    dwk: Vec<S>,
    cols: Vec<S>,
}

impl<S: Scalar> ConvWs<S> {
    fn fit(&mut self, g: &ConvGeom, nf: usize) {
        let n = g.kkc() * g.cout;
        self.wk.resize(n, S::zero());
        self.dwk.resize(n, S::zero());
        let c = g.chunk().min(nf) * g.ho * g.wo * g.kkc();
        if self.cols.len() < c {
            self.cols.resize(c, S::zero());
        }
    }
}

/// `y = conv(x, w) + b` over `nf` frames.
#[allow(clippy::too_many_arguments)]
pub fn forward<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    nf: usize,
    w: &[S],
    b: &[S],
    y: &mut [S],
    ws: &mut ConvWs<S>,
    par: Par,
) {
    ws.fit(g, nf);
    pack_weight(g, w, &mut ws.wk);
    let (rows_f, kkc) = (g.ho * g.wo, g.kkc());
    let mut f0 = 0;
    while f0 < nf {
        let n = g.chunk().min(nf - f0);
        let cols = &mut ws.cols[..n * rows_f * kkc];
        im2col(g, &x[f0 * g.in_len()..(f0 + n) * g.in_len()], n, cols, par);
        let yc = &mut y[f0 * g.out_len()..(f0 + n) * g.out_len()];
        S::gemm(
            yc,
            false,
            cols,
            false,
            &ws.wk,
            false,
            n * rows_f,
            g.cout,
            kkc,
            par,
        );
        super::add_bias(yc, b);
        f0 += n;
    }
}

/// Gradients of [`forward`]: adds into `dw`, `db` and (if given) `dx`.
///
/// With `Par::Rayon(k)` the frames are split into `k` contiguous parts, each run
/// sequentially on its own thread with its own weight-gradient partial, and the
/// partials are summed in part order: the weight-gradient product (a small
/// `kkc × cout` output over a long reduction) does not parallelise inside faer,
/// and this split keeps the result a function of the thread count only.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    nf: usize,
    w: &[S],
    dy: &[S],
    dx: Option<&mut [S]>,
    dw: &mut [S],
    db: &mut [S],
    ws: &mut ConvWs<S>,
    par: Par,
) {
    ws.fit(g, nf);
    pack_weight(g, w, &mut ws.wk);
    ws.dwk.iter_mut().for_each(|v| *v = S::zero());
    let parts = match par {
        Par::Rayon(k) => k.get().min(nf),
        _ => 1,
    };
    if parts <= 1 {
        backward_part(g, x, nf, &ws.wk, dy, dx, &mut ws.dwk, &mut ws.cols, par);
    } else {
        let per = nf.div_ceil(parts);
        let wk = &ws.wk;
        let run = |p: usize, dxp: Option<&mut [S]>| {
            let f0 = p * per;
            let n = per.min(nf - f0);
            let mut dwk = vec![S::zero(); wk.len()];
            let mut cols = vec![S::zero(); g.chunk().min(n) * g.ho * g.wo * g.kkc()];
            backward_part(
                g,
                &x[f0 * g.in_len()..],
                n,
                wk,
                &dy[f0 * g.out_len()..],
                dxp,
                &mut dwk,
                &mut cols,
                Par::Seq,
            );
            dwk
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
            for (a, &b) in ws.dwk.iter_mut().zip(part) {
                *a += b;
            }
        }
    }
    add_row_sums(&dy[..nf * g.out_len()], g.cout, db);
    unpack_add(g, &ws.dwk, dw);
}

/// Backward over `nf` frames with packed weights `wk`, adding into `dwk` and `dx`.
#[allow(clippy::too_many_arguments)]
fn backward_part<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    nf: usize,
    wk: &[S],
    dy: &[S],
    mut dx: Option<&mut [S]>,
    dwk: &mut [S],
    cols_buf: &mut [S],
    par: Par,
) {
    let (rows_f, kkc) = (g.ho * g.wo, g.kkc());
    let mut f0 = 0;
    while f0 < nf {
        let n = g.chunk().min(nf - f0);
        let r = n * rows_f;
        let cols = &mut cols_buf[..r * kkc];
        im2col(g, &x[f0 * g.in_len()..(f0 + n) * g.in_len()], n, cols, par);
        let dyc = &dy[f0 * g.out_len()..(f0 + n) * g.out_len()];
        S::gemm(dwk, true, cols, true, dyc, false, kkc, g.cout, r, par);
        if let Some(dx) = dx.as_deref_mut() {
            // Reuse the cols buffer for dcols: x's columns are no longer needed.
            S::gemm(cols, false, dyc, false, wk, true, r, kkc, g.cout, par);
            col2im(
                g,
                cols,
                n,
                &mut dx[f0 * g.in_len()..(f0 + n) * g.in_len()],
                par,
            );
        }
        f0 += n;
    }
}
