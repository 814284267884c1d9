//! Transposed 2-D convolution (the reconstruction decoders' upsampling), channels-last.
//!
//! Weights in PyTorch's ConvTranspose2d layout `[cin, cout, k, k]`.
//!
//! When the stride divides the kernel (the decoders' 4×4, stride 2) it runs
//! polyphase: output pixels of one phase `(oy + p) mod s, (ox + p) mod s` see
//! only the kernel taps of that phase, so each phase is a stride-1
//! `k/s × k/s` convolution of the (padded) input, computed with
//! [`super::conv2d`]'s tap products — no im2col/col2im at all. Otherwise it is
//! the adjoint of a convolution: forward = (x · W) then col2im, backward =
//! im2col of the output gradient then two matrix products.
use super::conv2d::{
    col2im, extract, grow, im2col, pad_frames, planar, tap_product, ConvGeom, TAP_CHUNK_ELEMS,
};
use super::{add_row_sums, backward_split, split_frames, GradPart, Scalar};
use faer::Par;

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

/// Scratch of one thread's part of a transposed convolution.
#[derive(Clone, Debug, Default)]
pub struct ConvTPart<S> {
    /// This part's weight-gradient partial (packed layout).
    dwt: Vec<S>,
    /// im2col rows of one chunk.
    cols: Vec<S>,
    /// Padded input frames (polyphase path).
    a: Vec<S>,
    /// A phase's product (polyphase path).
    c: Vec<S>,
    /// A phase's output gradient on the padded grid (polyphase path).
    d: Vec<S>,
}

impl<S: Scalar> GradPart<S> for ConvTPart<S> {
    fn partial(&mut self) -> &mut Vec<S> {
        &mut self.dwt
    }
}

impl<S: Scalar> ConvTPart<S> {
    /// The cols buffer for `n` frames (grown, never shrunk).
    fn cols(&mut self, g: &ConvTGeom, n: usize) -> &mut [S] {
        let c = n * g.conv.ho * g.conv.wo * g.kkco();
        if self.cols.len() < c {
            self.cols.resize(c, S::zero());
        }
        &mut self.cols[..c]
    }
}

/// Reusable buffers of one transposed convolution (grown on first use, reused per call).
#[derive(Clone, Debug, Default)]
pub struct ConvTWs<S> {
    wt: Vec<S>,
    /// Polyphase input-gradient weights (see [`pack_phases`]).
    wx: Vec<S>,
    dwt: Vec<S>,
    parts: Vec<ConvTPart<S>>,
}

impl<S: Scalar> ConvTWs<S> {
    /// Size the packed weights for `g` (never shrinks).
    fn fit(&mut self, g: &ConvTGeom) -> usize {
        let n = g.in_ch() * g.kkco();
        if self.wt.len() < n {
            self.wt.resize(n, S::zero());
            self.wx.resize(n, S::zero());
            self.dwt.resize(n, S::zero());
        }
        n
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

/// Whether `g` runs polyphase (the stride divides the kernel).
fn use_phases(g: &ConvTGeom) -> bool {
    g.conv.k.is_multiple_of(g.conv.stride)
}

/// Polyphase grid: `(kq, hp, wp, hq, wq)` — taps per phase side `kq = k/s`,
/// the input padded by `kq − 1`, and a phase image's side `hi + kq − 1`.
fn phase_grid(g: &ConvTGeom) -> (usize, usize, usize, usize, usize) {
    let c = &g.conv;
    let kq = c.k / c.stride;
    let (hp, wp) = (c.ho + 2 * (kq - 1), c.wo + 2 * (kq - 1));
    (kq, hp, wp, c.ho + kq - 1, c.wo + kq - 1)
}

/// Frames per polyphase chunk.
fn phase_chunk(g: &ConvTGeom) -> usize {
    let (_, hp, wp, _, _) = phase_grid(g);
    let s2co = g.conv.stride * g.conv.stride * g.out_ch();
    (TAP_CHUNK_ELEMS / (hp * wp * (2 * g.in_ch() + 2 * s2co)).max(1)).max(1)
}

/// Visit `f(w_index, wf_index, wx_index)` for every weight: the phases'
/// forward tap weights side by side, `wf[(j, l, ci), (ph, co)] =
/// w[ci, co, ry + s(kq−1−j), rx + s(kq−1−l)]` with phase `ph = ry·s + rx` (a
/// correlation of the padded input; all phases read the same input view), and
/// the input-gradient weights `wx[(j, l, (ph, co)), ci] = w[ci, co, ry + s·j, rx + s·l]`.
fn phase_taps(g: &ConvTGeom, mut f: impl FnMut(usize, usize, usize, usize)) {
    let (kq, ..) = phase_grid(g);
    let (k, s, ci_n, co_n) = (g.conv.k, g.conv.stride, g.in_ch(), g.out_ch());
    let nph = s * s * co_n;
    for ry in 0..s {
        for rx in 0..s {
            let ph = (ry * s + rx) * co_n;
            for j in 0..kq {
                for l in 0..kq {
                    for ci in 0..ci_n {
                        for co in 0..co_n {
                            let (ky, kx) = (ry + s * (kq - 1 - j), rx + s * (kq - 1 - l));
                            let wi = ((ci * co_n + co) * k + ky) * k + kx;
                            let fi = ((j * kq + l) * ci_n + ci) * nph + ph + co;
                            let xw = ((ci * co_n + co) * k + ry + s * j) * k + rx + s * l;
                            let xi = ((j * kq + l) * nph + ph + co) * ci_n + ci;
                            f(wi, fi, xw, xi);
                        }
                    }
                }
            }
        }
    }
}

/// The output pixel of phase `r`'s phase-image index `a`, if inside the image.
fn phase_px(g: &ConvTGeom, a: usize, r: usize, len: usize) -> Option<usize> {
    (g.conv.stride * a + r)
        .checked_sub(g.conv.pad)
        .filter(|&o| o < len)
}

/// Polyphase forward of `n` frames: one tap product gives every phase image
/// (phases side by side as channels), then every output pixel is written once
/// (its phase's value plus the bias).
#[allow(clippy::too_many_arguments)]
fn forward_phases<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    n: usize,
    wf: &[S],
    b: &[S],
    y: &mut [S],
    part: &mut ConvTPart<S>,
    par: Par,
) {
    let (kq, hp, wp, hq, wq) = phase_grid(g);
    let (ci, co, s) = (g.in_ch(), g.out_ch(), g.conv.stride);
    let (ho, wo, nph) = (g.conv.h, g.conv.w, s * s * co);
    let m = (n - 1) * hp * wp + (hq - 1) * wp + wq;
    let xp = grow(&mut part.a, n * hp * wp * ci);
    pad_frames(g.conv.ho, g.conv.wo, ci, kq - 1, x, n, xp);
    let c = grow(&mut part.c, m * nph);
    tap_product(kq, wp, ci, nph, xp, m, wf, c, false, par);
    for f in 0..n {
        for a in 0..hq {
            for ry in 0..s {
                let Some(oy) = phase_px(g, a, ry, ho) else {
                    continue;
                };
                for bx in 0..wq {
                    for rx in 0..s {
                        let Some(ox) = phase_px(g, bx, rx, wo) else {
                            continue;
                        };
                        let (r, ph) = (f * hp * wp + a * wp + bx, (ry * s + rx) * co);
                        let d = &mut y[((f * ho + oy) * wo + ox) * co..][..co];
                        for (ch, v) in d.iter_mut().enumerate() {
                            let src = if planar(nph) {
                                c[(ph + ch) * m + r]
                            } else {
                                c[r * nph + ph + ch]
                            };
                            *v = src + b[ch];
                        }
                    }
                }
            }
        }
    }
}

/// Polyphase backward of `n` frames: adds into the part's `dwt` (`wf` layout
/// of [`phase_taps`]) and into `dx`.
#[allow(clippy::too_many_arguments)]
fn backward_phases<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    n: usize,
    wx: &[S],
    dy: &[S],
    dx: Option<&mut [S]>,
    part: &mut ConvTPart<S>,
    par: Par,
) {
    let (kq, hp, wp, hq, wq) = phase_grid(g);
    let (ci, co, s) = (g.in_ch(), g.out_ch(), g.conv.stride);
    let (ho, wo, hi, wi, nph) = (g.conv.h, g.conv.w, g.conv.ho, g.conv.wo, s * s * co);
    let m = (n - 1) * hp * wp + (hq - 1) * wp + wq;
    let xp = grow(&mut part.a, n * hp * wp * ci);
    pad_frames(hi, wi, ci, kq - 1, x, n, xp);
    // The phases' output gradients side by side on the phase-image grid, zero
    // where a phase image has no output pixel and on the discarded rows.
    let dpg = grow(&mut part.d, n * hp * wp * nph);
    dpg.iter_mut().for_each(|v| *v = S::zero());
    for f in 0..n {
        for a in 0..hq {
            for ry in 0..s {
                let Some(oy) = phase_px(g, a, ry, ho) else {
                    continue;
                };
                for bx in 0..wq {
                    for rx in 0..s {
                        let Some(ox) = phase_px(g, bx, rx, wo) else {
                            continue;
                        };
                        let (r, ph) = (f * hp * wp + a * wp + bx, (ry * s + rx) * co);
                        dpg[r * nph + ph..][..co]
                            .copy_from_slice(&dy[((f * ho + oy) * wo + ox) * co..][..co]);
                    }
                }
            }
        }
    }
    let kc = kq * ci;
    for j in 0..kq {
        let av = &xp[j * wp * ci..];
        let dwj = &mut part.dwt[j * kc * nph..(j + 1) * kc * nph];
        S::gemm_strided(dwj, true, av, ci, true, dpg, nph, false, kc, nph, m, par);
    }
    if let Some(dx) = dx {
        let mx = (n - 1) * hp * wp + (hi - 1) * wp + wi;
        let c = grow(&mut part.c, mx * ci);
        tap_product(kq, wp, nph, ci, dpg, mx, wx, c, false, par);
        extract(c, mx, (hp, wp), (hi, wi, ci), n, None, dx);
    }
}

/// `y = convT(x, w) + b` over `nf` frames (overwrites `y`); frames split over
/// threads as [`super::conv2d::forward`]'s are.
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
    if nf == 0 {
        return;
    }
    let nw = ws.fit(g);
    let phases = use_phases(g);
    if phases {
        phase_taps(g, |wi, fi, _, _| ws.wt[fi] = w[wi]);
    } else {
        pack(g, w, &mut ws.wt[..nw]);
    }
    let wt = &ws.wt[..nw];
    let out = Some((&mut y[..nf * g.out_len()], g.out_len()));
    split_frames(nf, par, out, &mut ws.parts, |part, f0, n, y, par| {
        let y = y.expect("forward always has an output");
        let x = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
        if phases {
            let ch = phase_chunk(g);
            for c0 in (0..n).step_by(ch) {
                let m = ch.min(n - c0);
                let xc = &x[c0 * g.in_len()..(c0 + m) * g.in_len()];
                let yc = &mut y[c0 * g.out_len()..(c0 + m) * g.out_len()];
                forward_phases(g, xc, m, wt, b, yc, part, par);
            }
        } else {
            forward_part(g, x, n, wt, y, part, par);
            super::add_bias(y, b);
        }
    });
}

/// Forward of `nf` frames on one part's scratch (no bias), chunk by chunk.
fn forward_part<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    nf: usize,
    wt: &[S],
    y: &mut [S],
    part: &mut ConvTPart<S>,
    par: Par,
) {
    y.iter_mut().for_each(|v| *v = S::zero());
    let rows_f = g.conv.ho * g.conv.wo;
    let ch = g.conv.chunk();
    for f0 in (0..nf).step_by(ch) {
        let n = ch.min(nf - f0);
        let r = n * rows_f;
        let cols = part.cols(g, n);
        let xc = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
        S::gemm(
            cols,
            false,
            xc,
            false,
            wt,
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
    }
}

/// Gradients of [`forward`]: adds into `dw`, `db` and (if given) `dx`.
/// Split over threads by frames as [`super::conv2d::backward`] is
/// ([`backward_split`]: partials summed in part order, deterministic for a
/// given thread count).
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
    if nf == 0 {
        return;
    }
    let nw = ws.fit(g);
    let phases = use_phases(g);
    if phases {
        phase_taps(g, |_, _, xw, xi| ws.wx[xi] = w[xw]);
    } else {
        pack(g, w, &mut ws.wt[..nw]);
    }
    let wt = if phases { &ws.wx[..nw] } else { &ws.wt[..nw] };
    let dx = dx.map(|d| (&mut d[..nf * g.in_len()], g.in_len()));
    backward_split(
        nf,
        par,
        dx,
        &mut ws.parts,
        |part, f0, n, mut dxp, par| {
            let x = &x[f0 * g.in_len()..(f0 + n) * g.in_len()];
            let dy = &dy[f0 * g.out_len()..(f0 + n) * g.out_len()];
            if !phases {
                return backward_part(g, x, n, wt, dy, dxp, part, par);
            }
            let (il, ol, ch) = (g.in_len(), g.out_len(), phase_chunk(g));
            for c0 in (0..n).step_by(ch) {
                let m = ch.min(n - c0);
                let dxc = dxp.as_deref_mut().map(|d| &mut d[c0 * il..(c0 + m) * il]);
                let (xc, dyc) = (&x[c0 * il..(c0 + m) * il], &dy[c0 * ol..(c0 + m) * ol]);
                backward_phases(g, xc, m, wt, dyc, dxc, part, par);
            }
        },
        &mut ws.dwt[..nw],
    );
    add_row_sums(&dy[..nf * g.out_len()], g.out_ch(), db);
    if phases {
        phase_taps(g, |wi, fi, _, _| dw[wi] += ws.dwt[fi]);
    } else {
        unpack_add(g, &ws.dwt[..nw], dw);
    }
}

#[allow(clippy::too_many_arguments)]
fn backward_part<S: Scalar>(
    g: &ConvTGeom,
    x: &[S],
    nf: usize,
    wt: &[S],
    dy: &[S],
    mut dx: Option<&mut [S]>,
    part: &mut ConvTPart<S>,
    par: Par,
) {
    let rows_f = g.conv.ho * g.conv.wo;
    let ch = g.conv.chunk();
    for f0 in (0..nf).step_by(ch) {
        let n = ch.min(nf - f0);
        let r = n * rows_f;
        part.cols(g, n);
        let ConvTPart { dwt, cols, .. } = part;
        let cols = &mut cols[..r * g.kkco()];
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
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_values as rnd;
    use super::*;

    /// Direct-loop transposed convolution and its gradients (f64).
    fn reference(
        g: &ConvTGeom,
        x: &[f64],
        nf: usize,
        w: &[f64],
        b: &[f64],
        dy: &[f64],
    ) -> [Vec<f64>; 4] {
        let c = &g.conv;
        let (ci_n, co_n, k) = (g.in_ch(), g.out_ch(), c.k);
        let mut y: Vec<f64> = (0..nf * g.out_len()).map(|i| b[i % co_n]).collect();
        let mut dx = vec![0.0; x.len()];
        let mut dw = vec![0.0; w.len()];
        let mut db = vec![0.0; b.len()];
        for (i, &v) in dy.iter().enumerate() {
            db[i % co_n] += v;
        }
        for f in 0..nf {
            for iy in 0..c.ho {
                for ix in 0..c.wo {
                    for ky in 0..k {
                        for kx in 0..k {
                            let oy = (iy * c.stride + ky) as isize - c.pad as isize;
                            let ox = (ix * c.stride + kx) as isize - c.pad as isize;
                            if oy < 0 || ox < 0 || oy >= c.h as isize || ox >= c.w as isize {
                                continue;
                            }
                            for ci in 0..ci_n {
                                for co in 0..co_n {
                                    let xi = ((f * c.ho + iy) * c.wo + ix) * ci_n + ci;
                                    let o =
                                        ((f * c.h + oy as usize) * c.w + ox as usize) * co_n + co;
                                    let wi = ((ci * co_n + co) * k + ky) * k + kx;
                                    y[o] += x[xi] * w[wi];
                                    dx[xi] += dy[o] * w[wi];
                                    dw[wi] += dy[o] * x[xi];
                                }
                            }
                        }
                    }
                }
            }
        }
        [y, dx, dw, db]
    }

    #[test]
    fn every_path_and_split_matches_the_direct_loops() {
        // Polyphase with wide (side-by-side phases ≥ 16 channels) and planar
        // products, more than one chunk; the im2col path (stride ∤ kernel).
        let shapes = [
            (ConvTGeom::new(6, 6, 32, 8, 4, 2, 1), 40),
            (ConvTGeom::new(5, 4, 16, 2, 4, 2, 1), 3),
            (ConvTGeom::new(4, 5, 8, 3, 3, 2, 1), 3),
        ];
        assert!(
            phase_chunk(&shapes[0].0) < shapes[0].1,
            "the first shape spans chunks"
        );
        let mut ws = ConvTWs::default();
        for (g, nf) in shapes {
            let k = g.conv.k;
            let x = rnd(nf * g.in_len(), 1);
            let w = rnd(g.in_ch() * g.out_ch() * k * k, 2);
            let b = rnd(g.out_ch(), 3);
            let dy = rnd(nf * g.out_len(), 4);
            let want = reference(&g, &x, nf, &w, &b, &dy);
            for par in [Par::Seq, Par::rayon(3)] {
                let mut y = vec![0.0; nf * g.out_len()];
                forward(&g, &x, nf, &w, &b, &mut y, &mut ws, par);
                let (mut dx, mut dw, mut db) =
                    (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
                backward(
                    &g,
                    &x,
                    nf,
                    &w,
                    &dy,
                    Some(&mut dx),
                    &mut dw,
                    &mut db,
                    &mut ws,
                    par,
                );
                for (name, (a, e)) in ["y", "dx", "dw", "db"]
                    .iter()
                    .zip([y, dx, dw, db].iter().zip(&want))
                {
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
}
