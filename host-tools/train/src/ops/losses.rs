//! Loss terms of model.md §5. Each returns its value and *adds* its gradient,
//! scaled by `weight`, into the gradient buffers, so a switched-off term costs
//! nothing and the total is `Σ weight·term`.
use super::Scalar;

/// Mean squared error over `pred.len()` elements; adds `weight·∂/∂pred` into
/// `dpred` and, if given, `weight·∂/∂target` into `dtarget`.
pub fn mse<S: Scalar>(
    pred: &[S],
    target: &[S],
    weight: S,
    dpred: Option<&mut [S]>,
    dtarget: Option<&mut [S]>,
) -> S {
    let n = pred.len().max(1);
    let scale = S::from_f64(2.0 / n as f64) * weight;
    let mut s = S::zero();
    for (&p, &t) in pred.iter().zip(target) {
        s += (p - t) * (p - t);
    }
    if let Some(d) = dpred {
        for ((g, &p), &t) in d.iter_mut().zip(pred).zip(target) {
            *g += scale * (p - t);
        }
    }
    if let Some(d) = dtarget {
        for ((g, &p), &t) in d.iter_mut().zip(pred).zip(target) {
            *g -= scale * (p - t);
        }
    }
    s / S::from_f64(n as f64)
}

/// Movement hinge `mean_k max(0, ‖b_k − a_k‖ − margin)` over points `(x, y)`;
/// adds gradients into `da`, `db`.
pub fn hinge_move<S: Scalar>(
    a: &[S],
    b: &[S],
    margin: S,
    weight: S,
    da: &mut [S],
    db: &mut [S],
) -> S {
    let n = a.len() / 2;
    let mut s = S::zero();
    let scale = weight / S::from_f64(n.max(1) as f64);
    for k in 0..n {
        let (dx, dy) = (b[2 * k] - a[2 * k], b[2 * k + 1] - a[2 * k + 1]);
        let d = (dx * dx + dy * dy).sqrt();
        if d > margin {
            s += d - margin;
            let (gx, gy) = (scale * dx / d, scale * dy / d);
            db[2 * k] += gx;
            db[2 * k + 1] += gy;
            da[2 * k] -= gx;
            da[2 * k + 1] -= gy;
        }
    }
    s / S::from_f64(n.max(1) as f64)
}

/// Bounds term `mean_k dist(p_k, [0,1]²)` (Euclidean distance to the unit
/// square, 0 inside); adds gradients into `dp`.
pub fn bounds<S: Scalar>(p: &[S], weight: S, dp: &mut [S]) -> S {
    let n = p.len() / 2;
    let scale = weight / S::from_f64(n.max(1) as f64);
    let clamp = |v: S| {
        if v < S::zero() {
            S::zero()
        } else if v > S::one() {
            S::one()
        } else {
            v
        }
    };
    let mut s = S::zero();
    for k in 0..n {
        let (ox, oy) = (
            p[2 * k] - clamp(p[2 * k]),
            p[2 * k + 1] - clamp(p[2 * k + 1]),
        );
        let d = (ox * ox + oy * oy).sqrt();
        if d > S::zero() {
            s += d;
            dp[2 * k] += scale * ox / d;
            dp[2 * k + 1] += scale * oy / d;
        }
    }
    s / S::from_f64(n.max(1) as f64)
}
