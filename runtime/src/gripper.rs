//! The gripper rule of the closed loop, in integers (so the firmware runs
//! exactly what the host runs).
//!
//! The model predicts the next *recorded* gripper value, which the dataset
//! records as the issued command smoothed by `s ← s + ½·(g − s)`. The rule
//! recovers the command that prediction implies, `g = s + (p − s)/½ = 2p − s`,
//! and applies EIPL's thresholds with hysteresis: close above 0.7, open below
//! 0.3, hold in between; then it advances `s` with the command it issued.
//! Values are Q15 (`units::GRIPPER_ONE` = 32768 ≙ 1.0); `s` stays a dyadic
//! fraction, rounded half up to Q15 after 15 halvings.

use crate::fixed::round_shift_i64;

/// Q15 one.
pub const ONE: i32 = 32768;
/// The smoothing of the recorded gripper value, `s ← s + 2^−SMOOTH_SHIFT·(g − s)`:
/// the rule below (`2p − s`, a halving) is written for 1.
pub const SMOOTH_SHIFT: u32 = 1;
/// The same factor as a real number, for the demonstrations that record the
/// smoothed value (host side).
pub const SMOOTH: f32 = 1.0 / (1u32 << SMOOTH_SHIFT) as f32;
const _: () = assert!(
    SMOOTH_SHIFT == 1,
    "command() and the update are written for ½"
);
/// Close threshold, `round(0.7·2^15)`.
pub const CLOSE_ABOVE: i32 = 22938;
/// Open threshold, `round(0.3·2^15)`.
pub const OPEN_BELOW: i32 = 9830;

/// The rule's state: whether the gripper is closed and the smoothed value
/// the model is fed. Starts open at 0.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GripperRule {
    closed: bool,
    smoothed: i32,
}

impl GripperRule {
    /// The smoothed gripper value the model is fed this tick (Q15).
    pub fn input(&self) -> i32 {
        self.smoothed
    }

    /// Whether the last command closed the gripper.
    pub fn closed(&self) -> bool {
        self.closed
    }

    /// From the predicted (de-normalised) gripper value `p` (Q15): the command
    /// (true = closed), advancing the smoothed input.
    pub fn command(&mut self, predicted: i32) -> bool {
        let implied = 2 * predicted as i64 - self.smoothed as i64;
        if implied > CLOSE_ABOVE as i64 {
            self.closed = true;
        } else if implied < OPEN_BELOW as i64 {
            self.closed = false;
        }
        let g = if self.closed { ONE } else { 0 } as i64;
        self.smoothed = round_shift_i64(self.smoothed as i64 + g, 1) as i32;
        self.closed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_the_command_implied_by_the_smoothed_prediction() {
        let q = |v: f64| (v * 32768.0).round() as i32;
        let mut g = GripperRule::default();
        // From s = 0, p = 0.3 implies 0.6: dead band, stays open.
        assert!(!g.command(q(0.3)));
        assert_eq!(g.input(), 0);
        // p = 0.5 implies 1.0: closes; s becomes 0.5.
        assert!(g.command(q(0.5)));
        assert_eq!(g.input(), q(0.5));
        // From s = 0.5, p = 0.5 implies 0.5: holds closed; s = 0.75.
        assert!(g.command(q(0.5)));
        assert_eq!(g.input(), q(0.75));
        // From s = 0.75: p = 0.55 implies 0.35 (holds); then s = 0.875, p = 0.45 implies 0.025: opens.
        assert!(g.command(q(0.55)));
        assert!(!g.command(q(0.45)));
    }

    #[test]
    fn extreme_predictions_do_not_overflow() {
        let mut g = GripperRule::default();
        assert!(g.command(i32::MAX));
        assert!(!g.command(i32::MIN));
        assert!((0..=ONE).contains(&g.input()));
    }
}
