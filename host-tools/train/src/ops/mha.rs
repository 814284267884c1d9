//! Multi-head scaled dot-product attention (self or cross), batched over `nb`
//! independent instances. The Q/K/V and output projections are plain
//! [`super::linear`] calls on the sub-blocks of PyTorch's `in_proj_weight`
//! (`[Wq; Wk; Wv]`), done by the caller, so the cross-attention's K/V of the
//! BU tokens can be projected once per frame outside the recurrent loop.
use super::Scalar;

/// Sizes of one attention call.
#[derive(Clone, Copy, Debug)]
pub struct MhaDims {
    /// Independent instances.
    pub nb: usize,
    /// Query tokens per instance.
    pub lq: usize,
    /// Key/value tokens per instance.
    pub lk: usize,
    /// Model width (all heads).
    pub d: usize,
    /// Heads (`d / heads` per head).
    pub heads: usize,
}

impl MhaDims {
    /// Elements of the attention weights.
    pub fn att_len(&self) -> usize {
        self.nb * self.heads * self.lq * self.lk
    }
}

/// `o[b, i, h·hd..] = Σ_j softmax_j(q_h[b,i]·k_h[b,j]/√hd) v_h[b,j]`; stores the
/// weights in `att` (`[nb, heads, lq, lk]`). Overwrites `o`.
pub fn forward<S: Scalar>(m: &MhaDims, q: &[S], k: &[S], v: &[S], att: &mut [S], o: &mut [S]) {
    let hd = m.d / m.heads;
    let scale = S::from_f64(1.0 / (hd as f64).sqrt());
    for b in 0..m.nb {
        for h in 0..m.heads {
            for i in 0..m.lq {
                let qi = &q[(b * m.lq + i) * m.d + h * hd..][..hd];
                let a = &mut att[((b * m.heads + h) * m.lq + i) * m.lk..][..m.lk];
                let mut mx = S::from_f64(f64::NEG_INFINITY);
                for j in 0..m.lk {
                    let kj = &k[(b * m.lk + j) * m.d + h * hd..][..hd];
                    let s: S = qi.iter().zip(kj).map(|(&x, &y)| x * y).sum::<S>() * scale;
                    a[j] = s;
                    mx = mx.max(s);
                }
                let mut sum = S::zero();
                for e in a.iter_mut() {
                    *e = (*e - mx).exp();
                    sum += *e;
                }
                let inv = S::one() / sum;
                a.iter_mut().for_each(|e| *e *= inv);
                let oi = &mut o[(b * m.lq + i) * m.d + h * hd..][..hd];
                oi.iter_mut().for_each(|e| *e = S::zero());
                for j in 0..m.lk {
                    let vj = &v[(b * m.lk + j) * m.d + h * hd..][..hd];
                    for (e, &x) in oi.iter_mut().zip(vj) {
                        *e += a[j] * x;
                    }
                }
            }
        }
    }
}

/// Backward of [`forward`]: adds into `dq`, `dk`, `dv`. `tmp` holds `lk` values.
#[allow(clippy::too_many_arguments)]
pub fn backward<S: Scalar>(
    m: &MhaDims,
    q: &[S],
    k: &[S],
    v: &[S],
    att: &[S],
    dout: &[S],
    dq: &mut [S],
    dk: &mut [S],
    dv: &mut [S],
    tmp: &mut [S],
) {
    let hd = m.d / m.heads;
    let scale = S::from_f64(1.0 / (hd as f64).sqrt());
    for b in 0..m.nb {
        for h in 0..m.heads {
            for i in 0..m.lq {
                let a = &att[((b * m.heads + h) * m.lq + i) * m.lk..][..m.lk];
                let doi = &dout[(b * m.lq + i) * m.d + h * hd..][..hd];
                let mut dot = S::zero();
                for j in 0..m.lk {
                    let vo = (b * m.lk + j) * m.d + h * hd;
                    let da: S = doi.iter().zip(&v[vo..vo + hd]).map(|(&x, &y)| x * y).sum();
                    for (g, &x) in dv[vo..vo + hd].iter_mut().zip(doi) {
                        *g += a[j] * x;
                    }
                    tmp[j] = da;
                    dot += da * a[j];
                }
                let qo = (b * m.lq + i) * m.d + h * hd;
                for j in 0..m.lk {
                    let ds = a[j] * (tmp[j] - dot) * scale;
                    let ko = (b * m.lk + j) * m.d + h * hd;
                    for t in 0..hd {
                        dq[qo + t] += ds * k[ko + t];
                        dk[ko + t] += ds * q[qo + t];
                    }
                }
            }
        }
    }
}
