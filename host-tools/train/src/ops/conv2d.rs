//! 2-D convolution, channels-last, weights in PyTorch OIHW layout.
//!
//! Stride 1 (the trunk's second conv, the heads, the decoders' output convs) runs
//! as a sum over kernel taps: the frames are zero-padded once, and then every tap
//! `(ky, kx)` is one faer product of a *shifted view* of the padded frames with
//! that tap's `cin × cout` weight block — no `k²`-times larger im2col matrix. The
//! output is computed on the padded grid (rows past the right/bottom border are
//! discarded), which is what makes every tap's view one contiguous slice.
//! Other strides use im2col + one faer product per chunk of frames.
//! Frames go through in chunks small enough to stay in cache.
use super::{add_row_sums, backward_split, split_frames, GradPart, Scalar};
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

/// The kernel columns `kx0..kx1` of output column `ox` that land inside the
/// image, and the input column of `kx0` (channels-last, so those taps are one
/// contiguous run of `(kx1 − kx0)·cin` values in both the image and a cols row).
fn kx_run(g: &ConvGeom, ox: usize) -> (usize, usize, usize) {
    let x0 = (ox * g.stride) as isize - g.pad as isize;
    let kx0 = (-x0).clamp(0, g.k as isize) as usize;
    let kx1 = (g.w as isize - x0).clamp(kx0 as isize, g.k as isize) as usize;
    (kx0, kx1, (x0 + kx0 as isize).max(0) as usize)
}

fn im2col_frame<S: Scalar>(g: &ConvGeom, xf: &[S], cols: &mut [S]) {
    let (kkc, kc, c) = (g.kkc(), g.k * g.cin, g.cin);
    for ox in 0..g.wo {
        let (kx0, kx1, ix0) = kx_run(g, ox);
        for oy in 0..g.ho {
            let row = &mut cols[(oy * g.wo + ox) * kkc..][..kkc];
            for (ky, dst) in row.chunks_exact_mut(kc).enumerate() {
                let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                if iy < 0 || iy >= g.h as isize {
                    dst.iter_mut().for_each(|v| *v = S::zero());
                    continue;
                }
                dst[..kx0 * c].iter_mut().for_each(|v| *v = S::zero());
                dst[kx1 * c..].iter_mut().for_each(|v| *v = S::zero());
                let o = (iy as usize * g.w + ix0) * c;
                dst[kx0 * c..kx1 * c].copy_from_slice(&xf[o..o + (kx1 - kx0) * c]);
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
    let (kkc, kc, c) = (g.kkc(), g.k * g.cin, g.cin);
    // Same (oy, ox, ky, kx) visiting order per input element as a tap-by-tap
    // loop; each contiguous run just adds several taps' disjoint channels at once.
    for oy in 0..g.ho {
        for ox in 0..g.wo {
            let (kx0, kx1, ix0) = kx_run(g, ox);
            let row = &cols[(oy * g.wo + ox) * kkc..][..kkc];
            for (ky, src) in row.chunks_exact(kc).enumerate() {
                let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                if iy < 0 || iy >= g.h as isize {
                    continue;
                }
                let o = (iy as usize * g.w + ix0) * c;
                for (d, &v) in xf[o..o + (kx1 - kx0) * c]
                    .iter_mut()
                    .zip(&src[kx0 * c..kx1 * c])
                {
                    *d += v;
                }
            }
        }
    }
}

/// OIHW `[cout, cin, k, k]` → the im2col weight matrix `[(ky, kx, ci), cout]`
/// (row block `ky·k + kx` is that tap's `cin × cout` matrix).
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

/// Grow `v` to at least `n` elements (never shrinks: one workspace serves
/// convolutions of several shapes without reallocating).
pub(super) fn grow<S: Scalar>(v: &mut Vec<S>, n: usize) -> &mut [S] {
    if v.len() < n {
        v.resize(n, S::zero());
    }
    &mut v[..n]
}

/// Scratch of one thread's part of a convolution.
#[derive(Clone, Debug, Default)]
pub struct ConvPart<S> {
    /// This part's weight-gradient partial (packed layout).
    dwk: Vec<S>,
    /// Padded input frames (tap path) or im2col rows.
    a: Vec<S>,
    /// Padded-grid output (tap path).
    c: Vec<S>,
    /// Padded output gradient (tap path).
    d: Vec<S>,
}

impl<S: Scalar> GradPart<S> for ConvPart<S> {
    fn partial(&mut self) -> &mut Vec<S> {
        &mut self.dwk
    }
}

/// Reusable buffers of one convolution (grown on first use, reused per call).
#[derive(Clone, Debug, Default)]
pub struct ConvWs<S> {
    wk: Vec<S>,
    /// Flipped, channel-swapped packed weights (the tap path's input gradient).
    wkf: Vec<S>,
    dwk: Vec<S>,
    parts: Vec<ConvPart<S>>,
}

/// Elements of scratch one tap-path chunk of frames aims for (~1 MB of f32:
/// the padded input, output and output gradient stay in L2).
pub(super) const TAP_CHUNK_ELEMS: usize = 256 * 1024;

/// Whether `g` takes the tap path: stride 1 and "same" padding (`2p = k − 1`),
/// which makes the input gradient the same kind of convolution (flipped
/// kernel, channels swapped) on the same padded grid.
fn use_taps(g: &ConvGeom) -> bool {
    g.stride == 1 && 2 * g.pad + 1 == g.k
}

/// The padded grid of the tap path: `(hp, wp)`, with `hp·wp` pixels per frame.
fn padded(g: &ConvGeom) -> (usize, usize) {
    (g.h + 2 * g.pad, g.w + 2 * g.pad)
}

/// Frames per tap-path chunk.
fn tap_chunk(g: &ConvGeom) -> usize {
    let (hp, wp) = padded(g);
    (TAP_CHUNK_ELEMS / (hp * wp * (g.cin + 2 * g.cout)).max(1)).max(1)
}

/// Output rows on the padded grid of `n` frames: the last one is the last
/// frame's last real output pixel, so kernel row `ky`'s view — rows shifted by
/// `ky·wp`, `k` pixels wide — ends exactly at the end of the padded input.
fn tap_rows(g: &ConvGeom, n: usize) -> usize {
    let (hp, wp) = padded(g);
    (n - 1) * hp * wp + (g.ho - 1) * wp + g.wo
}

/// Zero-pad `n` frames of `x` (`h × w × c`) by `p` onto `xp`.
#[allow(clippy::too_many_arguments)]
pub(super) fn pad_frames<S: Scalar>(
    h: usize,
    w: usize,
    c: usize,
    p: usize,
    x: &[S],
    n: usize,
    xp: &mut [S],
) {
    let (hp, wp) = (h + 2 * p, w + 2 * p);
    for (xf, pf) in x[..n * h * w * c]
        .chunks_exact(h * w * c)
        .zip(xp.chunks_exact_mut(hp * wp * c))
    {
        for (py, row) in pf.chunks_exact_mut(wp * c).enumerate() {
            if py < p || py >= p + h {
                row.iter_mut().for_each(|v| *v = S::zero());
                continue;
            }
            let iy = py - p;
            row[..p * c].iter_mut().for_each(|v| *v = S::zero());
            row[(p + w) * c..].iter_mut().for_each(|v| *v = S::zero());
            row[p * c..(p + w) * c].copy_from_slice(&xf[iy * w * c..(iy + 1) * w * c]);
        }
    }
}

/// `c (m × co) = Σ_ky view_ky(xp) · wk_ky` on the padded grid: `view_ky` is the
/// implicit im2col matrix of kernel row `ky` — row `r` is the `k` pixels from
/// padded pixel `r + ky·wp` on, i.e. one slice with rows `ci` apart — and
/// `wk_ky` that kernel row's `(kx, ci) × co` block of the packed weights.
/// With few output channels `c` is stored transposed (`co × m`, see
/// [`planar`]); `acc`: add to `c` instead of overwriting it.
#[allow(clippy::too_many_arguments)]
pub(super) fn tap_product<S: Scalar>(
    k: usize,
    wp: usize,
    ci: usize,
    co: usize,
    xp: &[S],
    m: usize,
    wk: &[S],
    c: &mut [S],
    acc: bool,
    par: Par,
) {
    let kc = k * ci;
    for ky in 0..k {
        let a = &xp[ky * wp * ci..];
        let wky = &wk[ky * kc * co..(ky + 1) * kc * co];
        let acc = acc || ky > 0;
        if planar(co) {
            S::gemm_strided(c, acc, wky, co, true, a, ci, true, co, m, kc, par);
        } else {
            S::gemm_strided(c, acc, a, ci, false, wky, co, false, m, co, kc, par);
        }
    }
}

/// Whether a tap product with `co` output channels stores its result planar
/// (`co × rows`): faer vectorises along the result's columns, and a handful of
/// channels would leave most SIMD lanes idle.
pub(super) fn planar(co: usize) -> bool {
    co < 16
}

/// Copy (`add` false: `dst = src + b`) or add (`dst += src`) the padded-grid
/// product `c` of [`tap_product`] at frame `f`'s real pixels into `dst`
/// (`h × w × co` per frame).
#[allow(clippy::too_many_arguments)]
pub(super) fn extract<S: Scalar>(
    c: &[S],
    m: usize,
    (hp, wp): (usize, usize),
    (h, w, co): (usize, usize, usize),
    n: usize,
    b: Option<&[S]>,
    dst: &mut [S],
) {
    for f in 0..n {
        for y in 0..h {
            let r0 = f * hp * wp + y * wp;
            let d = &mut dst[((f * h + y) * w) * co..][..w * co];
            if planar(co) {
                // Channel by channel: contiguous reads from each plane.
                for ch in 0..co {
                    let src = &c[ch * m + r0..][..w];
                    let dst = d[ch..].iter_mut().step_by(co);
                    match b {
                        Some(b) => dst.zip(src).for_each(|(v, &s)| *v = s + b[ch]),
                        None => dst.zip(src).for_each(|(v, &s)| *v += s),
                    }
                }
            } else {
                let src = &c[r0 * co..][..w * co];
                for (px, s) in d.chunks_exact_mut(co).zip(src.chunks_exact(co)) {
                    match b {
                        Some(b) => {
                            for ((v, &s), &bb) in px.iter_mut().zip(s).zip(b) {
                                *v = s + bb;
                            }
                        }
                        None => {
                            for (v, &s) in px.iter_mut().zip(s) {
                                *v += s;
                            }
                        }
                    }
                }
            }
        }
    }
}

/// Tap-path forward of `n` frames: `y = Σ_ky view_ky(x̃)·W_ky + b`.
#[allow(clippy::too_many_arguments)]
fn forward_taps<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    n: usize,
    wk: &[S],
    b: &[S],
    y: &mut [S],
    ws: &mut ConvPart<S>,
    par: Par,
) {
    let (hp, wp) = padded(g);
    let (ci, co, m) = (g.cin, g.cout, tap_rows(g, n));
    let xp = grow(&mut ws.a, n * hp * wp * ci);
    pad_frames(g.h, g.w, ci, g.pad, x, n, xp);
    let c = grow(&mut ws.c, m * co);
    tap_product(g.k, wp, ci, co, xp, m, wk, c, false, par);
    extract(c, m, (hp, wp), (g.ho, g.wo, co), n, Some(b), y);
}

/// Tap-path backward of `n` frames: adds into the part's `dwk` and into `dx`.
/// `wkf` is the packed flipped kernel: `dx = conv(dy, flip(W)ᵀ)` on the same grid.
#[allow(clippy::too_many_arguments)]
fn backward_taps<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    n: usize,
    wkf: &[S],
    dy: &[S],
    dx: Option<&mut [S]>,
    ws: &mut ConvPart<S>,
    par: Par,
) {
    let (hp, wp) = padded(g);
    let (ci, co, m, k, p) = (g.cin, g.cout, tap_rows(g, n), g.k, g.pad);
    let xp = grow(&mut ws.a, n * hp * wp * ci);
    pad_frames(g.h, g.w, ci, p, x, n, xp);
    // dy zero-padded by k − 1 − p = p: on this grid, the output-row view
    // shifted by p·wp + p holds dy at the real rows and zeros (border) at the
    // discarded ones, so it is exactly the padded-grid output gradient.
    let dyp = grow(&mut ws.d, n * hp * wp * co);
    pad_frames(g.ho, g.wo, co, p, dy, n, dyp);
    let dyo = &dyp[(p * wp + p) * co..][..m * co];
    let kc = k * ci;
    for ky in 0..k {
        let a = &xp[ky * wp * ci..];
        let dwky = &mut ws.dwk[ky * kc * co..(ky + 1) * kc * co];
        S::gemm_strided(dwky, true, a, ci, true, dyo, co, false, kc, co, m, par);
    }
    let Some(dx) = dx else { return };
    let c = grow(&mut ws.c, m * ci);
    tap_product(k, wp, co, ci, dyp, m, wkf, c, false, par);
    extract(c, m, (hp, wp), (g.h, g.w, ci), n, None, dx);
}

/// OIHW `[cout, cin, k, k]` → the packed weights of the input-gradient
/// convolution: `[(ky, kx, co), ci] = w[co, ci, k−1−ky, k−1−kx]`.
fn pack_flipped<S: Scalar>(g: &ConvGeom, w: &[S], wkf: &mut [S]) {
    let k = g.k;
    for co in 0..g.cout {
        for ci in 0..g.cin {
            for ky in 0..k {
                for kx in 0..k {
                    wkf[((ky * k + kx) * g.cout + co) * g.cin + ci] =
                        w[((co * g.cin + ci) * k + (k - 1 - ky)) * k + (k - 1 - kx)];
                }
            }
        }
    }
}

/// `y = conv(x, w) + b` over `nf` frames (overwrites `y`). With `Par::Rayon(k)`
/// the frames are split into `k` parts ([`split_frames`]); every frame's
/// output is computed the same way whatever the split.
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
    if nf == 0 {
        return;
    }
    pack_weight(g, w, grow(&mut ws.wk, g.kkc() * g.cout));
    let wk = &ws.wk[..g.kkc() * g.cout];
    let out = Some((&mut y[..nf * g.out_len()], g.out_len()));
    split_frames(nf, par, out, &mut ws.parts, |part, f0, n, y, par| {
        let y = y.expect("forward always has an output");
        let x = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
        forward_part(g, x, n, wk, b, y, part, par);
    });
}

/// Forward of `n` frames on one part's scratch, chunk by chunk.
#[allow(clippy::too_many_arguments)]
fn forward_part<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    n: usize,
    wk: &[S],
    b: &[S],
    y: &mut [S],
    part: &mut ConvPart<S>,
    par: Par,
) {
    let (il, ol) = (g.in_len(), g.out_len());
    let ch = if use_taps(g) { tap_chunk(g) } else { g.chunk() };
    for f0 in (0..n).step_by(ch) {
        let m = ch.min(n - f0);
        let xc = &x[f0 * il..(f0 + m) * il];
        let yc = &mut y[f0 * ol..(f0 + m) * ol];
        if use_taps(g) {
            forward_taps(g, xc, m, wk, b, yc, part, par);
        } else {
            let r = m * g.ho * g.wo;
            let cols = grow(&mut part.a, r * g.kkc());
            im2col(g, xc, m, cols, par);
            S::gemm(yc, false, cols, false, wk, false, r, g.cout, g.kkc(), par);
            super::add_bias(yc, b);
        }
    }
}

/// Gradients of [`forward`]: adds into `dw`, `db` and (if given) `dx`.
///
/// With `Par::Rayon(k)` the frames are split into `k` contiguous parts, each run
/// sequentially on its own thread with its own weight-gradient partial, and the
/// partials are summed in part order ([`backward_split`]): the weight-gradient
/// product (a small `kkc × cout` output over a long reduction) does not
/// parallelise inside faer, and this split keeps the result a function of the
/// thread count only.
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
    if nf == 0 {
        return;
    }
    let nw = g.kkc() * g.cout;
    grow(&mut ws.dwk, nw);
    // The tap path's input gradient is a convolution with the flipped kernel;
    // im2col's is a product with the plain packed weights.
    let wk = if use_taps(g) {
        pack_flipped(g, w, grow(&mut ws.wkf, nw));
        &ws.wkf[..nw]
    } else {
        pack_weight(g, w, grow(&mut ws.wk, nw));
        &ws.wk[..nw]
    };
    let dx = dx.map(|d| (&mut d[..nf * g.in_len()], g.in_len()));
    backward_split(
        nf,
        par,
        dx,
        &mut ws.parts,
        |part, f0, n, dxp, par| {
            let x = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
            let dy = &dy[f0 * g.out_len()..(f0 + n) * g.out_len()];
            backward_part(g, x, n, wk, dy, dxp, part, par);
        },
        &mut ws.dwk[..nw],
    );
    add_row_sums(&dy[..nf * g.out_len()], g.cout, db);
    unpack_add(g, &ws.dwk[..nw], dw);
}

/// Backward over `nf` frames, adding into the part's `dwk` and into `dx`,
/// chunk by chunk; `wk` is [`pack_flipped`]'s layout on the tap path,
/// [`pack_weight`]'s otherwise.
#[allow(clippy::too_many_arguments)]
fn backward_part<S: Scalar>(
    g: &ConvGeom,
    x: &[S],
    nf: usize,
    wk: &[S],
    dy: &[S],
    mut dx: Option<&mut [S]>,
    part: &mut ConvPart<S>,
    par: Par,
) {
    let (il, ol, kkc) = (g.in_len(), g.out_len(), g.kkc());
    let ch = if use_taps(g) { tap_chunk(g) } else { g.chunk() };
    for f0 in (0..nf).step_by(ch) {
        let n = ch.min(nf - f0);
        let xc = &x[f0 * il..(f0 + n) * il];
        let dyc = &dy[f0 * ol..(f0 + n) * ol];
        let dxc = dx.as_deref_mut().map(|d| &mut d[f0 * il..(f0 + n) * il]);
        if use_taps(g) {
            backward_taps(g, xc, n, wk, dyc, dxc, part, par);
            continue;
        }
        let r = n * g.ho * g.wo;
        let cols = grow(&mut part.a, r * kkc);
        im2col(g, xc, n, cols, par);
        S::gemm(
            &mut part.dwk,
            true,
            cols,
            true,
            dyc,
            false,
            kkc,
            g.cout,
            r,
            par,
        );
        if let Some(dxc) = dxc {
            // Reuse the cols buffer for dcols: x's columns are no longer needed.
            S::gemm(cols, false, dyc, false, wk, true, r, kkc, g.cout, par);
            col2im(g, cols, n, dxc, par);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_values as rnd;
    use super::*;

    /// Direct-loop convolution and its gradients (the definition, in f64).
    fn reference(
        g: &ConvGeom,
        x: &[f64],
        nf: usize,
        w: &[f64],
        b: &[f64],
        dy: &[f64],
    ) -> [Vec<f64>; 4] {
        let (mut y, mut dx) = (vec![0.0; nf * g.out_len()], vec![0.0; nf * g.in_len()]);
        let (mut dw, mut db) = (vec![0.0; w.len()], vec![0.0; b.len()]);
        for f in 0..nf {
            for oy in 0..g.ho {
                for ox in 0..g.wo {
                    for co in 0..g.cout {
                        let o = ((f * g.ho + oy) * g.wo + ox) * g.cout + co;
                        y[o] = b[co];
                        db[co] += dy[o];
                        for ci in 0..g.cin {
                            for ky in 0..g.k {
                                for kx in 0..g.k {
                                    let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                                    let ix = (ox * g.stride + kx) as isize - g.pad as isize;
                                    if iy < 0 || ix < 0 || iy >= g.h as isize || ix >= g.w as isize
                                    {
                                        continue;
                                    }
                                    let i =
                                        ((f * g.h + iy as usize) * g.w + ix as usize) * g.cin + ci;
                                    let wi = ((co * g.cin + ci) * g.k + ky) * g.k + kx;
                                    y[o] += w[wi] * x[i];
                                    dx[i] += w[wi] * dy[o];
                                    dw[wi] += x[i] * dy[o];
                                }
                            }
                        }
                    }
                }
            }
        }
        [y, dx, dw, db]
    }

    fn run(g: &ConvGeom, nf: usize, par: Par, ws: &mut ConvWs<f64>) -> [Vec<f64>; 4] {
        let (x, w, b) = (
            rnd(nf * g.in_len(), 1),
            rnd(g.cout * g.kkc(), 2),
            rnd(g.cout, 3),
        );
        let dy = rnd(nf * g.out_len(), 4);
        let mut y = vec![0.0; nf * g.out_len()];
        forward(g, &x, nf, &w, &b, &mut y, ws, par);
        let (mut dx, mut dw, mut db) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
        backward(g, &x, nf, &w, &dy, Some(&mut dx), &mut dw, &mut db, ws, par);
        [y, dx, dw, db]
    }

    #[test]
    fn every_path_and_split_matches_the_direct_loops() {
        // Tap path with wide and planar products, more than one chunk; the
        // im2col path (stride 2); one workspace shared by all shapes.
        let shapes = [
            (ConvGeom::new(8, 8, 16, 32, 3, 1, 1), 40),
            (ConvGeom::new(9, 7, 8, 3, 3, 1, 1), 5),
            (ConvGeom::new(7, 6, 32, 16, 5, 1, 2), 3),
            (ConvGeom::new(9, 8, 3, 16, 3, 2, 1), 4),
        ];
        assert!(
            tap_chunk(&shapes[0].0) < shapes[0].1,
            "the first shape spans chunks"
        );
        let mut ws = ConvWs::default();
        for (g, nf) in shapes {
            let (x, w, b) = (
                rnd(nf * g.in_len(), 1),
                rnd(g.cout * g.kkc(), 2),
                rnd(g.cout, 3),
            );
            let want = reference(&g, &x, nf, &w, &b, &rnd(nf * g.out_len(), 4));
            for par in [Par::Seq, Par::rayon(3)] {
                let got = run(&g, nf, par, &mut ws);
                for (name, (a, e)) in ["y", "dx", "dw", "db"].iter().zip(got.iter().zip(&want)) {
                    let err = a
                        .iter()
                        .zip(e)
                        .map(|(a, e)| (a - e).abs())
                        .fold(0.0, f64::max);
                    assert!(err < 1e-12, "{g:?} {par:?} {name}: max error {err:e}");
                }
            }
        }
    }

    #[test]
    fn split_backward_is_deterministic_for_a_thread_count() {
        let g = ConvGeom::new(8, 8, 16, 32, 3, 1, 1);
        let mut ws = ConvWs::default();
        let first = run(&g, 13, Par::rayon(3), &mut ws);
        for _ in 0..3 {
            assert_eq!(run(&g, 13, Par::rayon(3), &mut ws), first);
        }
    }
}
