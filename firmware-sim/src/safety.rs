//! The safety limits every command passes through before it leaves the
//! firmware: the one home of their values.
//!
//! - Joint limits: the Franka Panda's documented position limits (`q_min`,
//!   `q_max`, Franka Control Interface documentation, "Robot and interface
//!   specifications"), in micro-radians.
//! - Per-tick change: at most [`MAX_STEP_URAD`] = 0.2 rad per joint per 0.1 s
//!   tick (2 rad/s, below the Panda's 2.175–2.61 rad/s velocity limits),
//!   relative to the last command sent; the first command after boot or reset
//!   is limited relative to the observed joints.
//! - Watchdog: when no valid observation has arrived for [`WATCHDOG_SLOTS`]
//!   frame slots (every received frame, valid or not, and every `Poll` is one
//!   slot), the firmware holds its last command and flags `WATCHDOG_HOLD`.
//!   Counted in frames, not time: the firmware reads no clock.
use crate::link::{Status, ARM_JOINTS};

/// Lower position limits, µrad (Panda q_min: `units::PANDA_JOINT_LIMITS_URAD`).
pub const JOINT_MIN_URAD: [i32; ARM_JOINTS] = limits(0);
/// Upper position limits, µrad (Panda q_max: `units::PANDA_JOINT_LIMITS_URAD`).
pub const JOINT_MAX_URAD: [i32; ARM_JOINTS] = limits(1);

/// Column `k` (0 min, 1 max) of the one table of joint limits.
const fn limits(k: usize) -> [i32; ARM_JOINTS] {
    let mut out = [0; ARM_JOINTS];
    let mut j = 0;
    while j < ARM_JOINTS {
        out[j] = a3rnn_runtime::units::PANDA_JOINT_LIMITS_URAD[j][k];
        j += 1;
    }
    out
}
/// Largest change of any joint target from one command to the next, µrad
/// (0.2 rad per 0.1 s tick).
pub const MAX_STEP_URAD: i32 = 200_000;
/// Frame slots without a valid observation after which the watchdog holds.
pub const WATCHDOG_SLOTS: u32 = 3;

/// `q` clamped into the joint limits.
pub fn within_limits(q: &[i32; ARM_JOINTS]) -> [i32; ARM_JOINTS] {
    let mut out = *q;
    for (j, v) in out.iter_mut().enumerate() {
        *v = (*v).clamp(JOINT_MIN_URAD[j], JOINT_MAX_URAD[j]);
    }
    out
}

/// Limit `target` to [`MAX_STEP_URAD`] around `reference` (which must lie
/// within the joint limits), then to the joint limits. Returns the safe
/// target and which clamps bit (`CLAMPED_RATE`, `CLAMPED_LIMIT`).
pub fn clamp(
    target: &[i32; ARM_JOINTS],
    reference: &[i32; ARM_JOINTS],
) -> ([i32; ARM_JOINTS], Status) {
    let mut out = [0i32; ARM_JOINTS];
    let mut status = Status::empty();
    for j in 0..ARM_JOINTS {
        let r = reference[j];
        let lo = r.saturating_sub(MAX_STEP_URAD);
        let hi = r.saturating_add(MAX_STEP_URAD);
        let t = target[j];
        // `lo ≤ hi` always; max/min rather than `clamp`, whose `lo ≤ hi`
        // assertion the compiler cannot see through the saturations.
        let rate = t.max(lo).min(hi);
        if rate != t {
            status |= Status::CLAMPED_RATE;
        }
        let lim = rate.clamp(JOINT_MIN_URAD[j], JOINT_MAX_URAD[j]);
        if lim != rate {
            status |= Status::CLAMPED_LIMIT;
        }
        out[j] = lim;
    }
    (out, status)
}

/// Whether `q` is within the joint limits and within [`MAX_STEP_URAD`] of
/// `previous` (the invariant every command satisfies; for tests and the host).
pub fn is_safe_step(q: &[i32; ARM_JOINTS], previous: &[i32; ARM_JOINTS]) -> bool {
    (0..ARM_JOINTS).all(|j| {
        q[j] >= JOINT_MIN_URAD[j]
            && q[j] <= JOINT_MAX_URAD[j]
            && (i64::from(q[j]) - i64::from(previous[j])).abs() <= i64::from(MAX_STEP_URAD)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_are_ordered_and_match_the_documented_radians() {
        for j in 0..ARM_JOINTS {
            assert!(JOINT_MIN_URAD[j] < JOINT_MAX_URAD[j]);
        }
        assert_eq!(JOINT_MAX_URAD[3], -69_800);
        assert_eq!(JOINT_MAX_URAD[5], 3_752_500);
    }

    #[test]
    fn a_far_target_is_rate_limited_then_limit_clamped() {
        let reference = within_limits(&[0; ARM_JOINTS]);
        let (q, s) = clamp(&[i32::MAX; ARM_JOINTS], &reference);
        assert!(s.contains(Status::CLAMPED_RATE));
        assert!(is_safe_step(&q, &reference));
        // Joint 4's upper limit (−0.0698 rad) is below reference + step.
        assert!(s.contains(Status::CLAMPED_LIMIT));
        assert_eq!(q[3], JOINT_MAX_URAD[3]);
        let (q2, s2) = clamp(&reference, &reference);
        assert_eq!(q2, reference);
        assert!(s2.is_empty());
    }

    #[test]
    fn extreme_references_and_targets_never_overflow() {
        let refs = [within_limits(&[i32::MIN; 7]), within_limits(&[i32::MAX; 7])];
        for r in refs {
            for t in [[i32::MIN; 7], [i32::MAX; 7], [0; 7]] {
                let (q, _) = clamp(&t, &r);
                assert!(is_safe_step(&q, &r));
            }
        }
    }
}
