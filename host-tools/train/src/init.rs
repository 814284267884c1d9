//! Parameter initialisers (model.md §5, from EIPL): Xavier-uniform weights,
//! orthogonal LSTM recurrent weights, zero biases.
//!
//! Every function draws from a caller-owned seeded rng, so a model's `init`
//! is a pure function of its seed. Shapes follow PyTorch conventions
//! (`[out, in]` linear, `[out, in, kh, kw]` conv), and fans are computed the
//! way `torch.nn.init` does, so a checkpoint's statistics match a PyTorch run.
use faer::Mat;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};

/// The rng every initialiser in this crate is meant to be fed: ChaCha-based,
/// so a seed gives the same numbers on every platform.
pub fn seeded_rng(seed: u64) -> StdRng {
    StdRng::seed_from_u64(seed)
}

/// `(fan_in, fan_out)` of a PyTorch-shaped weight: dim 0 = out, dim 1 = in,
/// the rest is the receptive field. A 1-D shape counts as `[n, 1]`.
pub fn fans(shape: &[usize]) -> (usize, usize) {
    match shape {
        [] => (1, 1),
        [n] => (1, *n),
        [out, inp, rest @ ..] => {
            let rf: usize = rest.iter().product();
            (inp * rf, out * rf)
        }
    }
}

/// Xavier (Glorot) uniform: `U(−b, b)`, `b = gain·√(6 / (fan_in + fan_out))`, gain 1.
pub fn xavier_uniform<R: Rng + ?Sized>(rng: &mut R, shape: &[usize]) -> Vec<f32> {
    let (fan_in, fan_out) = fans(shape);
    let bound = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
    let n: usize = shape.iter().product();
    (0..n).map(|_| rng.gen_range(-bound..=bound)).collect()
}

/// Orthogonal init (`torch.nn.init.orthogonal_`): the weight, flattened to
/// `rows = shape[0]` × `cols = rest`, gets orthonormal columns (tall) or rows
/// (wide). QR of a Gaussian matrix (faer, in f64), with the signs of `R`'s
/// diagonal folded into `Q` so the result is uniformly (Haar) distributed.
///
/// For an LSTM recurrent weight `[4H, H]` this gives `WᵀW = I_H`.
pub fn orthogonal<R: Rng + ?Sized>(rng: &mut R, shape: &[usize]) -> Vec<f32> {
    let rows = shape.first().copied().unwrap_or(1);
    let cols: usize = shape.iter().skip(1).product();
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    // Factor the tall orientation; transpose back if the weight is wide.
    let (m, n) = if rows >= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let draws: Vec<f64> = (0..m * n).map(|_| StandardNormal.sample(rng)).collect();
    let a = Mat::<f64>::from_fn(m, n, |i, j| draws[i * n + j]);
    let qr = a.as_ref().qr();
    let q = qr.compute_thin_Q();
    let r = qr.thin_R();
    let sign: Vec<f64> = (0..n)
        .map(|j| if r[(j, j)] < 0.0 { -1.0 } else { 1.0 })
        .collect();
    let mut out = vec![0.0f32; rows * cols];
    for i in 0..m {
        for j in 0..n {
            let v = (q[(i, j)] * sign[j]) as f32;
            if rows >= cols {
                out[i * cols + j] = v;
            } else {
                out[j * cols + i] = v;
            }
        }
    }
    out
}

/// Zeros of the shape's size (biases).
pub fn zeros(shape: &[usize]) -> Vec<f32> {
    vec![0.0; shape.iter().product()]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gram(w: &[f32], rows: usize, cols: usize) -> Vec<f64> {
        // WᵀW, cols × cols.
        let mut g = vec![0.0f64; cols * cols];
        for a in 0..cols {
            for b in 0..cols {
                g[a * cols + b] = (0..rows)
                    .map(|i| w[i * cols + a] as f64 * w[i * cols + b] as f64)
                    .sum();
            }
        }
        g
    }

    #[test]
    fn orthogonal_tall_weight_has_orthonormal_columns() {
        let (rows, cols) = (128, 32); // LSTM [4H, H]
        let w = orthogonal(&mut seeded_rng(7), &[rows, cols]);
        let g = gram(&w, rows, cols);
        for a in 0..cols {
            for b in 0..cols {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((g[a * cols + b] - want).abs() < 1e-5, "QᵀQ[{a},{b}]");
            }
        }
    }

    #[test]
    fn orthogonal_wide_weight_has_orthonormal_rows() {
        let (rows, cols) = (8, 20);
        let w = orthogonal(&mut seeded_rng(3), &[rows, cols]);
        for a in 0..rows {
            for b in 0..rows {
                let dot: f64 = (0..cols)
                    .map(|j| w[a * cols + j] as f64 * w[b * cols + j] as f64)
                    .sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-5, "QQᵀ[{a},{b}]");
            }
        }
    }

    #[test]
    fn xavier_bound_follows_conv_fans() {
        let shape = [16, 3, 3, 3];
        assert_eq!(fans(&shape), (27, 144));
        let bound = (6.0f32 / (27.0 + 144.0)).sqrt();
        let w = xavier_uniform(&mut seeded_rng(1), &shape);
        assert_eq!(w.len(), 16 * 27);
        assert!(w.iter().all(|x| x.abs() <= bound));
        // Uniform on [−b, b] has variance b²/3; 432 draws land within 25 %.
        let var = w.iter().map(|x| x * x).sum::<f32>() / w.len() as f32;
        assert!((var / (bound * bound / 3.0) - 1.0).abs() < 0.25, "{var}");
    }

    #[test]
    fn same_seed_same_weights_other_seed_other_weights() {
        let a = xavier_uniform(&mut seeded_rng(5), &[4, 4]);
        let b = xavier_uniform(&mut seeded_rng(5), &[4, 4]);
        let c = xavier_uniform(&mut seeded_rng(6), &[4, 4]);
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(zeros(&[2, 3]), vec![0.0; 6]);
    }
}
