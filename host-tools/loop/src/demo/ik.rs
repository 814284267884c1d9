//! Differential inverse kinematics on the plant's grip-site Jacobian.
//!
//! Damped least squares (`dq = Jᵀ(JJᵀ + λ²I)⁻¹ e`), with a small null-space pull
//! toward a rest posture so the redundant seventh joint does not drift.
use crate::plant::protocol::ARM_JOINTS;
use faer::linalg::solvers::Solve;
use faer::Mat;

/// Damping of the least-squares solve (metres / radians).
pub const LAMBDA: f64 = 0.05;
/// Gain of the null-space pull toward the rest posture, per tick.
pub const NULL_GAIN: f64 = 0.05;

/// Orientation error (axis·angle, world frame) that rotates `cur` toward `des`.
/// Both are 3×3 row-major; their columns are the frame axes in world.
pub fn rotation_error(cur: &[f32; 9], des: &[f32; 9]) -> [f64; 3] {
    let col = |m: &[f32; 9], j: usize| [m[j] as f64, m[3 + j] as f64, m[6 + j] as f64];
    let mut e = [0.0; 3];
    for j in 0..3 {
        let (a, b) = (col(cur, j), col(des, j));
        e[0] += 0.5 * (a[1] * b[2] - a[2] * b[1]);
        e[1] += 0.5 * (a[2] * b[0] - a[0] * b[2]);
        e[2] += 0.5 * (a[0] * b[1] - a[1] * b[0]);
    }
    e
}

/// Joint step that moves the grip site by `err` (3 linear + 3 angular) given the
/// 6×7 row-major Jacobian, plus a null-space pull from `q` toward `rest`.
pub fn dls_step(
    jac: &[f32; 6 * ARM_JOINTS],
    err: &[f64; 6],
    q: &[f32; ARM_JOINTS],
    rest: &[f32; ARM_JOINTS],
) -> [f64; ARM_JOINTS] {
    let j = Mat::<f64>::from_fn(6, ARM_JOINTS, |r, c| jac[r * ARM_JOINTS + c] as f64);
    let jjt = &j * j.transpose() + Mat::<f64>::identity(6, 6) * (LAMBDA * LAMBDA);
    let lu = jjt.partial_piv_lu();
    let e = Mat::<f64>::from_fn(6, 1, |r, _| err[r]);
    let dq = j.transpose() * lu.solve(&e);
    // Null-space projector N = I − J⁺J with the damped pseudo-inverse J⁺ = Jᵀ(JJᵀ+λ²I)⁻¹.
    let pinv = j.transpose() * lu.solve(Mat::<f64>::identity(6, 6));
    let n = Mat::<f64>::identity(ARM_JOINTS, ARM_JOINTS) - &pinv * &j;
    let pull = Mat::<f64>::from_fn(ARM_JOINTS, 1, |r, _| {
        NULL_GAIN * (rest[r] as f64 - q[r] as f64)
    });
    let dn = n * pull;
    let mut out = [0.0; ARM_JOINTS];
    for (i, o) in out.iter_mut().enumerate() {
        *o = dq[(i, 0)] + dn[(i, 0)];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_error_is_zero_for_equal_frames_and_names_the_axis_otherwise() {
        let id = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(rotation_error(&id, &id), [0.0; 3]);
        // Desired frame rotated by +0.1 rad about z: the error points along +z.
        let (s, c) = (0.1f32.sin(), 0.1f32.cos());
        let rz = [c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0];
        let e = rotation_error(&id, &rz);
        assert!(e[0].abs() < 1e-9 && e[1].abs() < 1e-9);
        assert!((e[2] - 0.1f64.sin()).abs() < 1e-6, "{e:?}");
    }

    #[test]
    fn dls_step_moves_along_the_jacobian_direction_that_reduces_the_error() {
        // A Jacobian whose first three joints move the site along x, y, z.
        let mut jac = [0.0f32; 42];
        jac[0] = 1.0; // row 0 (x), joint 0
        jac[ARM_JOINTS + 1] = 1.0; // row 1 (y), joint 1
        jac[2 * ARM_JOINTS + 2] = 1.0; // row 2 (z), joint 2
        let q = [0.0; ARM_JOINTS];
        let dq = dls_step(&jac, &[0.1, -0.2, 0.0, 0.0, 0.0, 0.0], &q, &q);
        assert!(dq[0] > 0.09 && dq[0] < 0.1, "{dq:?}");
        assert!(dq[1] < -0.18 && dq[1] > -0.2, "{dq:?}");
        assert!(dq[2].abs() < 1e-12 && dq[3].abs() < 1e-12, "{dq:?}");
    }
}
