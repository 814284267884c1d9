//! Spatial softmax over the `h×w` positions of a map with a temperature (as a
//! scale `1/τ`), and the soft-argmax: the expected position under the map in the
//! one coordinate convention (`runtime::coords::pos_f32`, x = col/(W−1)).
//!
//! The raw scores are read through strides so a channels-last feature map
//! (`[hw, c]`, one softmax per channel) and a score matrix (`[rows, hw]`) use
//! the same code.
use super::Scalar;
use a3rnn_runtime::coords::pos_f32;

/// Strided view of `rows` score vectors of `h·w` entries: entry `(r, p)` is
/// `x[r·rs + p·ps]`.
#[derive(Clone, Copy, Debug)]
pub struct Scores {
    /// Number of maps.
    pub rows: usize,
    /// Map height.
    pub h: usize,
    /// Map width.
    pub w: usize,
    /// Stride between maps.
    pub rs: usize,
    /// Stride between positions.
    pub ps: usize,
}

/// Grid coordinates `pos_f32(i, n)` of one axis, on the stack (this runs every
/// tick inside the recurrent loop, which must not allocate).
fn positions<S: Scalar>(n: usize) -> [S; MAX_SIDE] {
    assert!(n <= MAX_SIDE, "map side {n} exceeds {MAX_SIDE}");
    let mut p = [S::zero(); MAX_SIDE];
    for (i, v) in p.iter_mut().enumerate().take(n) {
        *v = S::from_f64(pos_f32(i, n) as f64);
    }
    p
}

/// Largest map side (the image side bounds every map).
const MAX_SIDE: usize = a3rnn_runtime::config::cap::IMG;

/// `a[r] = softmax_p(scale · x[r, p])` and `pt[r] = Σ_p a[r,p]·(x_p, y_p)`.
pub fn forward<S: Scalar>(v: &Scores, x: &[S], scale: S, a: &mut [S], pt: &mut [S]) {
    let hw = v.h * v.w;
    let floor = S::from_f64(super::EXP_FLOOR);
    let (xs, ys) = (positions::<S>(v.w), positions::<S>(v.h));
    for r in 0..v.rows {
        let ar = &mut a[r * hw..(r + 1) * hw];
        let mut m = S::from_f64(f64::NEG_INFINITY);
        if v.ps == 1 {
            for (e, &s) in ar.iter_mut().zip(&x[r * v.rs..r * v.rs + hw]) {
                *e = scale * s;
                m = m.max(*e);
            }
        } else {
            for (p, e) in ar.iter_mut().enumerate() {
                *e = scale * x[r * v.rs + p * v.ps];
                m = m.max(*e);
            }
        }
        let mut s = S::zero();
        for e in ar.iter_mut() {
            let z = *e - m;
            *e = if z < floor { S::zero() } else { z.exp() };
            s += *e;
        }
        let inv = S::one() / s;
        let (mut px, mut py) = (S::zero(), S::zero());
        for (yr, row) in ar.chunks_exact_mut(v.w).enumerate() {
            let mut rs = S::zero();
            for (e, &xc) in row.iter_mut().zip(&xs[..v.w]) {
                *e *= inv;
                px += *e * xc;
                rs += *e;
            }
            py += rs * ys[yr];
        }
        pt[2 * r] = px;
        pt[2 * r + 1] = py;
    }
}

/// Backward of [`forward`]: from `da` (gradient on the maps, optional) and
/// `dpt`, adds into `dx` (same strided layout) and returns `∂L/∂scale`.
/// `tmp` holds `h·w` scratch values.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    v: &Scores,
    x: &[S],
    scale: S,
    a: &[S],
    da: Option<&[S]>,
    dpt: &[S],
    dx: &mut [S],
    tmp: &mut [S],
) -> S {
    let hw = v.h * v.w;
    let (xs, ys) = (positions::<S>(v.w), positions::<S>(v.h));
    let mut dscale = S::zero();
    for r in 0..v.rows {
        let ar = &a[r * hw..(r + 1) * hw];
        let (gx, gy) = (dpt[2 * r], dpt[2 * r + 1]);
        let mut dot = S::zero();
        for p in 0..hw {
            let mut g = gx * xs[p % v.w] + gy * ys[p / v.w];
            if let Some(da) = da {
                g += da[r * hw + p];
            }
            tmp[p] = g;
            dot += g * ar[p];
        }
        for p in 0..hw {
            let dz = ar[p] * (tmp[p] - dot);
            let i = r * v.rs + p * v.ps;
            dx[i] += dz * scale;
            dscale += dz * x[i];
        }
    }
    dscale
}

/// Mean entropy (nats) of `rows` maps of `hw` entries.
pub fn mean_entropy<S: Scalar>(a: &[S], hw: usize) -> f64 {
    let rows = a.len() / hw;
    let mut e = 0.0;
    for v in a.iter().map(|v| v.to_f64()) {
        if v > 0.0 {
            e -= v * v.ln();
        }
    }
    e / rows.max(1) as f64
}
