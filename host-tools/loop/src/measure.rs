//! What `a3 verify` measures beside the closed loop: how far the fixed-point controller's
//! decisions are from the f32 model's on the same observations ([`Divergence`]), and the
//! spread of the firmware's tick cost ([`TickCost`]).
use crate::control::Action;
use crate::link::Target;
use crate::plant::protocol::ARM_JOINTS;
use a3rnn_runtime::config::JointBounds;
use serde::Serialize;

/// Fixed-vs-f32 divergence accumulated over ticks.
#[derive(Clone, Debug, Default)]
pub struct Divergence {
    ticks: u64,
    joint_sq_pct: f64,
    joint_max_rad: f64,
    td: (f64, u64),
    bu: (f64, u64),
    gripper_differs: u64,
}

/// Mean distance in image pixels between two point sets paired by index.
fn point_px(a: &[[f32; 2]], b: &[[f32; 2]]) -> (f64, u64) {
    let px = |p: [f32; 2]| crate::control::firmware::image_px(p);
    a.iter().zip(b).fold((0.0, 0), |(s, n), (&p, &q)| {
        let (p, q) = (px(p), px(q));
        let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() as f64;
        (s + d, n + 1)
    })
}

impl Divergence {
    /// Add one tick: the firmware's decision against the f32 model's.
    pub fn add(&mut self, fixed: &Action, f: &Action, bounds: &JointBounds) {
        self.ticks += 1;
        for d in 0..ARM_JOINTS {
            let diff = (fixed.targets[d] - f.targets[d]) as f64;
            let range = (bounds.max[d] - bounds.min[d]).max(1e-6) as f64;
            self.joint_sq_pct += (100.0 * diff / range).powi(2);
            self.joint_max_rad = self.joint_max_rad.max(diff.abs());
        }
        for (acc, (a, b)) in [
            (&mut self.td, (&fixed.td_points, &f.td_points)),
            (&mut self.bu, (&fixed.bu_points, &f.bu_points)),
        ] {
            let (s, n) = point_px(a, b);
            acc.0 += s;
            acc.1 += n;
        }
        self.gripper_differs += u64::from(fixed.gripper != f.gripper);
    }
    /// The summary.
    pub fn report(&self) -> DivergenceReport {
        let mean = |(s, n): (f64, u64)| if n == 0 { 0.0 } else { s / n as f64 };
        DivergenceReport {
            ticks: self.ticks,
            joint_rmse_pct: if self.ticks == 0 {
                0.0
            } else {
                (self.joint_sq_pct / (self.ticks as f64 * ARM_JOINTS as f64)).sqrt()
            },
            joint_max_rad: self.joint_max_rad,
            td_point_px: mean(self.td),
            bu_point_px: mean(self.bu),
            gripper_differs: self.gripper_differs,
        }
    }
}

/// Fixed vs f32 over a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DivergenceReport {
    /// Ticks compared.
    pub ticks: u64,
    /// RMS joint-target difference, % of each joint's range (the checkpoint's bounds).
    pub joint_rmse_pct: f64,
    /// Largest joint-target difference, radians.
    pub joint_max_rad: f64,
    /// Mean TD point distance, image pixels.
    pub td_point_px: f64,
    /// Mean BU point distance, image pixels.
    pub bu_point_px: f64,
    /// Ticks at which the gripper decisions differ.
    pub gripper_differs: u64,
}

/// Min / median / max of the firmware's tick cost.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct TickCost {
    /// Smallest.
    pub min: u64,
    /// Median (lower of the two middle values).
    pub median: u64,
    /// Largest.
    pub max: u64,
}

impl TickCost {
    /// Over the costs of every tick (all zero when there were none).
    pub fn of(costs: &[u64]) -> TickCost {
        let mut c = costs.to_vec();
        c.sort_unstable();
        match c.len() {
            0 => TickCost::default(),
            n => TickCost {
                min: c[0],
                median: c[(n - 1) / 2],
                max: c[n - 1],
            },
        }
    }
}

/// The unit of a target's `tick_cost`.
pub fn cost_unit(t: Target) -> &'static str {
    match t {
        Target::Host => "ns",
        Target::QemuM7 => "insns",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_cost_and_divergence_summaries() {
        assert_eq!(
            TickCost::of(&[5, 1, 9, 3]),
            TickCost {
                min: 1,
                median: 3,
                max: 9
            }
        );
        assert_eq!(TickCost::of(&[]), TickCost::default());
        let bounds = JointBounds {
            min: [-1.0; 8],
            max: [1.0; 8],
        };
        let mut d = Divergence::default();
        let a = Action {
            targets: [0.0; ARM_JOINTS],
            gripper: 1.0,
            td_points: vec![[0.0, 0.0]],
            bu_points: vec![],
        };
        let mut b = a.clone();
        b.targets[0] = 0.2; // 10 % of the range of 2
        b.td_points[0] = [0.5, 0.0]; // 31 image px
        b.gripper = 0.0;
        d.add(&a, &b, &bounds);
        let r = d.report();
        assert!(
            (r.joint_rmse_pct - (100.0f64 / 7.0).sqrt()).abs() < 1e-4,
            "{r:?}"
        );
        assert!((r.joint_max_rad - 0.2).abs() < 1e-6);
        assert!((r.td_point_px - 31.0).abs() < 1e-4);
        assert_eq!(r.gripper_differs, 1);
    }
}
