//! Adam (Kingma & Ba), exactly as `torch.optim.Adam` computes it, with the
//! EIPL settings of model.md §5: lr 1e-3, ε 1e-7, β 0.9 / 0.999.
//!
//! The moments are plain vectors in [`ParamStore`] order so a checkpoint can
//! store them under the parameters' names and `--resume` continues exactly.
use super::api::ParamStore;
use serde::{Deserialize, Serialize};

/// Adam hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f32,
    /// First-moment decay β1.
    pub beta1: f32,
    /// Second-moment decay β2.
    pub beta2: f32,
    /// ε added to √v̂.
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-7,
        }
    }
}

/// Adam state: step count and the two moment estimates per tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Hyperparameters.
    pub cfg: AdamConfig,
    /// Number of updates taken so far.
    pub step: u64,
    /// First moments, same layout as `ParamStore::values`.
    pub m: Vec<Vec<f32>>,
    /// Second moments, same layout as `ParamStore::values`.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero moments shaped like `params`.
    pub fn new(cfg: AdamConfig, params: &ParamStore) -> Adam {
        let zeros: Vec<Vec<f32>> = params.values.iter().map(|v| vec![0.0; v.len()]).collect();
        Adam {
            cfg,
            step: 0,
            m: zeros.clone(),
            v: zeros,
        }
    }

    /// One update from `params.grads` (which it leaves untouched).
    ///
    /// Per element, as PyTorch: `m ← β1·m + (1−β1)·g`, `v ← β2·v + (1−β2)·g²`,
    /// `p ← p − (lr / (1−β1ᵗ)) · m / (√v / √(1−β2ᵗ) + ε)`.
    pub fn update(&mut self, params: &mut ParamStore) {
        assert_eq!(
            self.m.len(),
            params.values.len(),
            "Adam state / params mismatch"
        );
        self.step += 1;
        let c = self.cfg;
        // Bias corrections in f64: β2ᵗ drifts visibly in f32 after ~10⁴ steps.
        let t = self.step as i32;
        let bc1 = 1.0 - (c.beta1 as f64).powi(t);
        let bc2 = 1.0 - (c.beta2 as f64).powi(t);
        let step_size = (c.lr as f64 / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        for (((p, g), m), v) in params
            .values
            .iter_mut()
            .zip(&params.grads)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            for i in 0..p.len() {
                let gi = g[i];
                m[i] = c.beta1 * m[i] + (1.0 - c.beta1) * gi;
                v[i] = c.beta2 * v[i] + (1.0 - c.beta2) * gi * gi;
                let denom = v[i].sqrt() / bc2_sqrt + c.eps;
                p[i] -= step_size * m[i] / denom;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_two_steps_match_hand_computation() {
        let mut p = ParamStore::default();
        p.add("w", &[2], vec![1.0, -2.0]);
        let mut opt = Adam::new(AdamConfig::default(), &p);

        // Step 1, g = (0.5, −4): m = 0.1g, v = 0.001g², m̂ = g, v̂ = g²,
        // so each weight moves by lr·g/(|g| + ε) ≈ lr·sign(g).
        p.grads[0] = vec![0.5, -4.0];
        opt.update(&mut p);
        let want1 = [
            1.0 - 1e-3 * 0.5 / (0.5 + 1e-7),
            -2.0 + 1e-3 * 4.0 / (4.0 + 1e-7),
        ];
        for (got, want) in p.values[0].iter().zip(want1) {
            assert!((got - want).abs() < 1e-7, "{got} vs {want}");
        }

        // Step 2, g = (0.5, 2): computed by hand in f64.
        p.grads[0] = vec![0.5, 2.0];
        opt.update(&mut p);
        let (b1, b2, lr, eps) = (0.9f64, 0.999f64, 1e-3f64, 1e-7f64);
        for (k, (g1, g2)) in [(0.5f64, 0.5f64), (-4.0, 2.0)].into_iter().enumerate() {
            let m = b1 * (1.0 - b1) * g1 + (1.0 - b1) * g2;
            let v = b2 * (1.0 - b2) * g1 * g1 + (1.0 - b2) * g2 * g2;
            let mhat = m / (1.0 - b1 * b1);
            let vhat = v / (1.0 - b2 * b2);
            let want = want1[k] as f64 - lr * mhat / (vhat.sqrt() + eps);
            let got = p.values[0][k] as f64;
            assert!((got - want).abs() < 1e-6, "elem {k}: {got} vs {want}");
        }
        assert_eq!(opt.step, 2);
        assert!((opt.m[0][1] as f64 - (0.9 * 0.1 * -4.0 + 0.1 * 2.0)).abs() < 1e-6);
    }

    #[test]
    fn zero_gradient_leaves_fresh_weights_alone() {
        let mut p = ParamStore::default();
        p.add("w", &[3], vec![0.25, 0.5, 0.75]);
        let mut opt = Adam::new(AdamConfig::default(), &p);
        opt.update(&mut p);
        assert_eq!(p.values[0], vec![0.25, 0.5, 0.75]);
    }
}
