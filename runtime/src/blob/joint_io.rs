//! The joint I/O table of the blob header (format v2 and later): per joint dimension,
//! the integer affine maps between raw joint units ([`crate::units`]) and the
//! model's Q14 normalised joints, so the fixed-point step never touches a
//! float. The quantizer computes them ([`JointIo::from_bounds`]); the step
//! applies them ([`JointIo::normalize`], [`JointIo::denormalize`]).

use crate::config::{cap, JointBounds};
use crate::fixed::{sat_i16, Requant};
use crate::units::{joint_to_raw, raw_per_unit, JOINT_NORM_ONE};

/// Integer maps of one joint dimension between raw units and the model.
///
/// **Input** (a raw reading → the `in.joints` Q14 activation):
///
/// ```text
/// q14 = sat_i16( in_rq.apply( raw.saturating_sub(in_offset) ) )
/// ```
///
/// i.e. `(raw − min_raw) · 2^14 / range_raw`, rounded once (the
/// [`Requant::apply`] rule) and saturated to `i16` (real `[-2, 2)`).
///
/// **Output** (the int16 `PredJoints` activation `q` → a raw joint target):
///
/// ```text
/// raw = out_offset.saturating_add( out_rq.apply(q as i32) )
/// ```
///
/// i.e. `min_raw + q · pred_scale · range_raw`, rounded once, saturated to `i32`.
///
/// A dimension with `max == min` has both requants zero: every input maps to
/// 0 and every output to `min`, as [`JointBounds::normalize`] does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct JointIo {
    /// Raw value subtracted before the input requant (= the raw minimum).
    pub in_offset: i32,
    /// Raw units → Q14: `2^14 / range_raw`.
    pub in_rq: Requant,
    /// Raw value added after the output requant (= the raw minimum).
    pub out_offset: i32,
    /// PredJoints units → raw: `pred_scale · range_raw`.
    pub out_rq: Requant,
}

impl JointIo {
    /// A raw joint reading as the model's Q14 input, and whether any step
    /// saturated (the offset subtraction or the `i16` result: the reading lies
    /// outside `[-2, 2)` in normalised units). Integer only.
    #[inline]
    pub fn normalize(&self, raw: i32) -> (i16, bool) {
        let (d, over) = match raw.checked_sub(self.in_offset) {
            Some(d) => (d, false),
            None => (raw.saturating_sub(self.in_offset), true),
        };
        let v = self.in_rq.apply(d);
        let q = sat_i16(v);
        (q, over || q as i32 != v)
    }

    /// The model's int16 `PredJoints` activation as a raw joint target.
    /// Integer only; saturates to `i32`.
    #[inline]
    pub fn denormalize(&self, q: i16) -> i32 {
        self.out_offset.saturating_add(self.out_rq.apply(q as i32))
    }

    /// Host side (floats): the maps of dimension `dim` for bounds
    /// `[min, max]` (real units: rad, or gripper 0…1) and the real scale of
    /// one `PredJoints` step, `pred_scale` (normalised units per LSB, e.g.
    /// `2^-14` for Q14 predictions).
    ///
    /// `in_offset = out_offset = joint_to_raw(dim, min)`, `range_raw =
    /// (max − min) · raw_per_unit(dim)`, `in_rq = 2^14 / range_raw`, `out_rq =
    /// pred_scale · range_raw`; a zero range gives zero requants. `None` if
    /// the bounds are not finite with `min ≤ max`, `pred_scale` is negative
    /// or not finite, or a scale is outside [`Requant`]'s range.
    pub fn from_bounds(dim: usize, min: f32, max: f32, pred_scale: f64) -> Option<JointIo> {
        if !(min.is_finite() && max.is_finite() && min <= max) {
            return None;
        }
        if !(pred_scale.is_finite() && pred_scale >= 0.0) {
            return None;
        }
        let offset = joint_to_raw(dim, min);
        let range_raw = (max as f64 - min as f64) * raw_per_unit(dim);
        let (in_rq, out_rq) = if range_raw > 0.0 {
            (
                Requant::from_f64(JOINT_NORM_ONE as f64 / range_raw)?,
                Requant::from_f64(pred_scale * range_raw)?,
            )
        } else {
            (Requant::default(), Requant::default())
        };
        Some(JointIo {
            in_offset: offset,
            in_rq,
            out_offset: offset,
            out_rq,
        })
    }

    /// Host side: [`JointIo::from_bounds`] for every dimension of `bounds`.
    /// `Err(dim)` names the first dimension that has no valid maps.
    pub fn table_from_bounds(
        bounds: &JointBounds,
        pred_scale: f64,
    ) -> Result<[JointIo; cap::JOINTS], usize> {
        let mut t = [JointIo::default(); cap::JOINTS];
        for (dim, io) in t.iter_mut().enumerate() {
            *io = JointIo::from_bounds(dim, bounds.min[dim], bounds.max[dim], pred_scale)
                .ok_or(dim)?;
        }
        Ok(t)
    }
}

/// Which side of a joint I/O entry (for [`super::BlobError::BadJointIo`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointIoSide {
    /// The raw → Q14 input map.
    Input,
    /// The PredJoints → raw output map.
    Output,
}

impl JointIoSide {
    /// `"input"` or `"output"`.
    pub fn name(self) -> &'static str {
        match self {
            JointIoSide::Input => "input",
            JointIoSide::Output => "output",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::{raw_to_joint, GRIPPER_DIM};

    const Q14: f64 = 1.0 / 16384.0;

    /// Realistic Panda bounds (rad) and the gripper's 0…1.
    fn bounds() -> JointBounds {
        JointBounds {
            min: [-0.3, -0.9, -0.25, -2.6, -0.12, 1.4, 0.3, 0.0],
            max: [0.4, 0.7, 0.35, -1.7, 0.15, 2.9, 1.35, 1.0],
        }
    }

    /// Input tolerance, in Q14 LSB, against the f32 `JointBounds::normalize`
    /// of the same reading: 0.5 (rounding of the result) + 0.5 raw of offset
    /// rounding and 0.5 raw of reading rounding (`2^14 / range_raw` each) +
    /// 0.02 of f32 slack in the reference.
    fn in_tol(range_raw: f64) -> f64 {
        0.5 + 16384.0 / range_raw + 0.02
    }

    /// Output tolerance, in raw units, against the f32 `denormalize` giving
    /// `real`: 0.5 (offset rounding) + 0.5 (result rounding) + the f32
    /// reference's own rounding, 3 ε_f32 of the magnitudes it adds (at most
    /// about 3 µrad for these bounds).
    fn out_tol(dim: usize, min: f32, step: f32, real: f32) -> f64 {
        let mag = (min.abs() + step.abs() + real.abs()) as f64;
        1.0 + 3.0 * f32::EPSILON as f64 * mag * raw_per_unit(dim)
    }

    #[test]
    fn maps_agree_with_the_f32_bounds_within_the_stated_tolerance() {
        let b = bounds();
        let t = JointIo::table_from_bounds(&b, Q14).unwrap();
        for dim in 0..cap::JOINTS {
            let io = t[dim];
            let (lo, hi) = (b.min[dim], b.max[dim]);
            let range_raw = (hi as f64 - lo as f64) * raw_per_unit(dim);
            let span = hi - lo;
            for k in -10..=30 {
                // From 0.5 below the bounds to 0.5 above, in steps of span/20.
                let v = lo + span * (k as f32 / 20.0);
                let mut j = [0.0f32; cap::JOINTS];
                j[dim] = v;
                let want = b.normalize(&j)[dim] as f64 * 16384.0;
                let (q, sat) = io.normalize(joint_to_raw(dim, v));
                assert!(!sat, "dim {dim} v {v}");
                let err = (q as f64 - want).abs();
                assert!(
                    err <= in_tol(range_raw),
                    "dim {dim} v {v}: q {q} want {want}"
                );
            }
            for q in [-32768i16, -20000, -16384, -1, 0, 1, 5000, 16384, 32767] {
                let mut n = [0.0f32; cap::JOINTS];
                n[dim] = (q as f64 * Q14) as f32;
                let real = b.denormalize(&n)[dim];
                let want = real as f64 * raw_per_unit(dim);
                let raw = io.denormalize(q);
                let tol = out_tol(dim, lo, n[dim] * span, real);
                assert!(
                    (raw as f64 - want).abs() <= tol,
                    "dim {dim} q {q}: raw {raw} want {want}"
                );
            }
        }
    }

    #[test]
    fn reading_to_prediction_round_trip_loses_at_most_half_a_q14_step() {
        let b = bounds();
        let t = JointIo::table_from_bounds(&b, Q14).unwrap();
        for (dim, io) in t.iter().enumerate() {
            let range_raw = (b.max[dim] as f64 - b.min[dim] as f64) * raw_per_unit(dim);
            // Half a Q14 step of the range, plus 1.5 raw of rounding.
            let tol = range_raw / 32768.0 + 1.5;
            let (lo, hi) = (joint_to_raw(dim, b.min[dim]), joint_to_raw(dim, b.max[dim]));
            for k in 0..=64 {
                let raw = lo + ((hi - lo) as i64 * k / 64) as i32;
                let (q, sat) = io.normalize(raw);
                assert!(!sat);
                let back = io.denormalize(q);
                assert!(
                    ((back - raw) as f64).abs() <= tol,
                    "dim {dim} raw {raw} q {q} back {back}"
                );
            }
            // The bounds themselves land on 0 and 2^14.
            assert_eq!(io.normalize(lo).0, 0);
            assert!((io.normalize(hi).0 as i32 - JOINT_NORM_ONE).abs() <= 1);
        }
        // Gripper: closed reads as 1.0 exactly, and 1.0 predicted is closed.
        let g = t[GRIPPER_DIM];
        assert_eq!(g.normalize(32768), (16384, false));
        assert_eq!(g.denormalize(16384), 32768);
        assert_eq!(raw_to_joint(GRIPPER_DIM, g.denormalize(8192)), 0.5);
    }

    #[test]
    fn saturation_is_reported() {
        let io = JointIo::from_bounds(0, -0.3, 0.4, Q14).unwrap();
        // 2 ranges above the minimum is exactly the top of Q14 in i16.
        let two_up = joint_to_raw(0, -0.3 + 2.0 * 0.7);
        assert_eq!(io.normalize(two_up), (i16::MAX, true));
        assert_eq!(io.normalize(joint_to_raw(0, 3.0)), (i16::MAX, true));
        assert_eq!(io.normalize(joint_to_raw(0, -2.0)), (i16::MIN, true));
        // Just inside [-2, 2) is not.
        let (q, sat) = io.normalize(joint_to_raw(0, -0.3 + 1.99 * 0.7));
        assert!(!sat && q > 32000, "{q}");
        let (q, sat) = io.normalize(joint_to_raw(0, -0.3 - 1.99 * 0.7));
        assert!(!sat && q < -32000, "{q}");
        // The offset subtraction saturating is reported too.
        let neg = JointIo {
            in_offset: -10,
            ..io
        };
        assert!(neg.normalize(i32::MAX).1);
        // Output saturates to i32 instead of wrapping.
        let big = JointIo {
            out_offset: i32::MAX - 5,
            ..io
        };
        assert_eq!(big.denormalize(i16::MAX), i32::MAX);
    }

    #[test]
    fn zero_range_maps_everything_to_zero_and_to_min() {
        let io = JointIo::from_bounds(3, -1.5, -1.5, Q14).unwrap();
        assert_eq!(io.in_rq, Requant { mult: 0, shift: 0 });
        assert_eq!(io.out_rq, Requant { mult: 0, shift: 0 });
        assert_eq!(io.in_offset, -1_500_000);
        for raw in [-3_000_000, -1_500_000, 0, 2_000_000] {
            assert_eq!(io.normalize(raw), (0, false));
        }
        for q in [i16::MIN, 0, 1234, i16::MAX] {
            assert_eq!(io.denormalize(q), -1_500_000);
        }
        let mut b = bounds();
        b.max[3] = b.min[3];
        let mut j = [0.0f32; cap::JOINTS];
        j[3] = 0.7;
        assert_eq!(b.normalize(&j)[3], 0.0);
    }

    #[test]
    fn unusable_bounds_or_scales_give_none() {
        assert_eq!(JointIo::from_bounds(0, 0.4, -0.3, Q14), None);
        assert_eq!(JointIo::from_bounds(0, f32::NAN, 0.4, Q14), None);
        assert_eq!(JointIo::from_bounds(0, -0.3, f32::INFINITY, Q14), None);
        assert_eq!(JointIo::from_bounds(0, -0.3, 0.4, -1.0), None);
        // A range of 1e-12 rad: 2^14 / 1e-6 raw is beyond Requant's 2^30.
        assert_eq!(JointIo::from_bounds(0, 0.0, 1e-12, Q14), None);
        let mut b = bounds();
        b.min[5] = f32::NAN;
        assert_eq!(JointIo::table_from_bounds(&b, Q14), Err(5));
    }
}
