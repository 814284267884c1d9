//! Bilinear patch cut (model.md §4, foveal reconstruction): a `p×p` patch of a
//! channels-last map sampled around a real-valued centre, differentiable in the
//! map and in the centre. Outside the map a sample reads zero (the paper's cut,
//! [`Border::Zero`]) or the nearest border cell ([`Border::Edge`], a named option).
//!
//! Sample `(i, j)` sits at `(cy + i − (p−1)/2, cx + j − (p−1)/2)` in index units,
//! so a 5×5 cut of the 32×32 map at feature column `cx` and a 10×10 cut of the
//! 64×64 image at `2·cx + 0.5` cover the same pixels.
use super::Scalar;

/// What a sample outside the map reads.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Border {
    /// Zero (`grid_sample`'s default padding, as the paper's cut): a cut at a
    /// corner is mostly zeros, in the features and in the target alike.
    #[default]
    Zero,
    /// The nearest cell of the map (replicate padding): a cut at a corner shows
    /// the corner's own content, so a border point is no cheaper to reconstruct
    /// than the content it sits on.
    Edge,
}

impl Border {
    /// The flag's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Border::Zero => "zero",
            Border::Edge => "edge",
        }
    }
}

/// A `h×w×c` map and what is read outside it.
#[derive(Clone, Copy, Debug)]
pub struct MapDims {
    /// Height.
    pub h: usize,
    /// Width.
    pub w: usize,
    /// Channels.
    pub c: usize,
    /// Samples outside the map.
    pub border: Border,
}

#[inline]
fn corner(m: &MapDims, y: isize, x: isize) -> Option<usize> {
    let inside = y >= 0 && x >= 0 && y < m.h as isize && x < m.w as isize;
    let (y, x) = match (inside, m.border) {
        (true, _) => (y as usize, x as usize),
        (false, Border::Zero) => return None,
        (false, Border::Edge) => (
            y.clamp(0, m.h as isize - 1) as usize,
            x.clamp(0, m.w as isize - 1) as usize,
        ),
    };
    Some((y * m.w + x) * m.c)
}

/// Cut a `p×p×c` patch of `map` centred at `(cy, cx)` into `out` (overwrites).
pub fn forward<S: Scalar>(md: &MapDims, map: &[S], cy: S, cx: S, p: usize, out: &mut [S]) {
    let half = S::from_f64((p as f64 - 1.0) / 2.0);
    let c = md.c;
    for i in 0..p {
        let sy = cy + S::from_f64(i as f64) - half;
        let y0 = sy.floor();
        let fy = sy - y0;
        let y0 = y0.to_f64() as isize;
        for j in 0..p {
            let sx = cx + S::from_f64(j as f64) - half;
            let x0 = sx.floor();
            let fx = sx - x0;
            let x0 = x0.to_f64() as isize;
            let o = &mut out[(i * p + j) * c..(i * p + j + 1) * c];
            o.iter_mut().for_each(|v| *v = S::zero());
            let ws = [
                (0, 0, (S::one() - fy) * (S::one() - fx)),
                (0, 1, (S::one() - fy) * fx),
                (1, 0, fy * (S::one() - fx)),
                (1, 1, fy * fx),
            ];
            for (dy, dx, wgt) in ws {
                if let Some(k) = corner(md, y0 + dy, x0 + dx) {
                    for (v, &m) in o.iter_mut().zip(&map[k..k + c]) {
                        *v += wgt * m;
                    }
                }
            }
        }
    }
}

/// Backward of [`forward`]: adds into `dmap` (if given) and returns `(∂L/∂cy, ∂L/∂cx)`.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    md: &MapDims,
    map: &[S],
    cy: S,
    cx: S,
    p: usize,
    dout: &[S],
    mut dmap: Option<&mut [S]>,
) -> (S, S) {
    let half = S::from_f64((p as f64 - 1.0) / 2.0);
    let c = md.c;
    let (mut gcy, mut gcx) = (S::zero(), S::zero());
    for i in 0..p {
        let sy = cy + S::from_f64(i as f64) - half;
        let y0 = sy.floor();
        let fy = sy - y0;
        let y0 = y0.to_f64() as isize;
        for j in 0..p {
            let sx = cx + S::from_f64(j as f64) - half;
            let x0 = sx.floor();
            let fx = sx - x0;
            let x0 = x0.to_f64() as isize;
            let d = &dout[(i * p + j) * c..(i * p + j + 1) * c];
            // Corner values dotted with the output gradient.
            let mut v = [S::zero(); 4];
            let ks = [
                corner(md, y0, x0),
                corner(md, y0, x0 + 1),
                corner(md, y0 + 1, x0),
                corner(md, y0 + 1, x0 + 1),
            ];
            for (q, k) in ks.iter().enumerate() {
                if let Some(k) = *k {
                    v[q] = d.iter().zip(&map[k..k + c]).map(|(&a, &b)| a * b).sum();
                }
            }
            gcx += (S::one() - fy) * (v[1] - v[0]) + fy * (v[3] - v[2]);
            gcy += (S::one() - fx) * (v[2] - v[0]) + fx * (v[3] - v[1]);
            if let Some(dm) = dmap.as_deref_mut() {
                let ws = [
                    (S::one() - fy) * (S::one() - fx),
                    (S::one() - fy) * fx,
                    fy * (S::one() - fx),
                    fy * fx,
                ];
                for (q, k) in ks.iter().enumerate() {
                    if let Some(k) = *k {
                        for (g, &a) in dm[k..k + c].iter_mut().zip(d) {
                            *g += ws[q] * a;
                        }
                    }
                }
            }
        }
    }
    (gcy, gcx)
}
