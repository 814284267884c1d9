//! Raw joint units: the one home of how joint readings and joint targets are
//! represented as integers on the controller.
//!
//! The joint vector has [`cap::JOINTS`] = 8 dimensions:
//!
//! | dims | meaning | raw integer (`i32`) | raw per unit |
//! |---|---|---|---|
//! | `0..7` ([`ARM_JOINTS`]) | the 7 Panda arm joint angles | micro-radians | [`MICRORAD_PER_RAD`] = 10⁶ per rad |
//! | `7` ([`GRIPPER_DIM`]) | gripper value, 0 open … 1 closed | Q15 | [`GRIPPER_ONE`] = 32768 per 1.0 |
//!
//! An `i32` in micro-radians spans ±2147 rad; Q15 gripper values span ±65536
//! (1.0 = 32768 fits, unlike in `i16`).
//!
//! The model itself sees *normalised* joints, `(j − min) / (max − min)` with
//! the blob's [`JointBounds`](crate::config::JointBounds), stored as Q14
//! ([`JOINT_NORM_FRAC`]): real = `q / 2^14`, so an `i16` holds `[-2, 2)` — a
//! held-out cube place can take the arm a little outside the training bounds.
//! The integer maps raw ↔ Q14 are the blob's joint I/O table
//! ([`crate::blob::JointIo`]); the fixed-point step uses only those.
//!
//! The helpers below use floats: they are for the host side (the plant
//! bridge, the quantizer, tests) and for `Blob::parse`, which checks the
//! joint I/O offsets against the bounds once at boot. The per-tick step
//! never calls them.

use crate::config::cap;

/// Number of arm joints (dimensions `0..ARM_JOINTS`, micro-radians).
pub const ARM_JOINTS: usize = 7;
/// The gripper's dimension (Q15, 0 open … 1 closed).
pub const GRIPPER_DIM: usize = 7;
/// Raw units (micro-radians) per radian of an arm joint.
pub const MICRORAD_PER_RAD: f64 = 1e6;
/// The raw value of a fully closed gripper (1.0 in Q15).
pub const GRIPPER_ONE: i32 = 32768;
/// Fractional bits of a normalised joint value (Q14: real = `q / 2^14`).
pub const JOINT_NORM_FRAC: u32 = 14;
/// Normalised 1.0 in Q14 (`1 << JOINT_NORM_FRAC`).
pub const JOINT_NORM_ONE: i32 = 1 << JOINT_NORM_FRAC;

/// The real value of one Q14 step of a normalised joint, `2^−14` (host side).
pub const JOINT_NORM_SCALE: f64 = 1.0 / JOINT_NORM_ONE as f64;

const _: () = assert!(ARM_JOINTS + 1 == cap::JOINTS && GRIPPER_DIM == ARM_JOINTS);

/// The Panda's arm joint ranges `[min, max]`, µrad (`panda_joint1..7`, Franka's
/// datasheet, the limits robosuite's model uses): the firmware's safety clamp and the
/// dataset's range check both read this table.
pub const PANDA_JOINT_LIMITS_URAD: [[i32; 2]; ARM_JOINTS] = [
    [-2_897_300, 2_897_300],
    [-1_762_800, 1_762_800],
    [-2_897_300, 2_897_300],
    [-3_071_800, -69_800],
    [-2_897_300, 2_897_300],
    [-17_500, 3_752_500],
    [-2_897_300, 2_897_300],
];

/// [`PANDA_JOINT_LIMITS_URAD`] in radians (host side).
pub const PANDA_JOINT_LIMITS_RAD: [[f32; 2]; ARM_JOINTS] = {
    let mut out = [[0.0f32; 2]; ARM_JOINTS];
    let mut j = 0;
    while j < ARM_JOINTS {
        let [lo, hi] = PANDA_JOINT_LIMITS_URAD[j];
        out[j] = [
            (lo as f64 / MICRORAD_PER_RAD) as f32,
            (hi as f64 / MICRORAD_PER_RAD) as f32,
        ];
        j += 1;
    }
    out
};

/// Raw units per real unit of dimension `dim`: [`MICRORAD_PER_RAD`] for the
/// arm joints, [`GRIPPER_ONE`] for the gripper (and any dimension past it).
pub fn raw_per_unit(dim: usize) -> f64 {
    if dim < ARM_JOINTS {
        MICRORAD_PER_RAD
    } else {
        GRIPPER_ONE as f64
    }
}

/// A real joint value (rad, or gripper 0…1) as its raw integer: rounded half
/// away from zero and saturated to `i32` (NaN gives 0). Host side, and the
/// blob parser's check of the joint I/O offsets (f64 multiply and add only,
/// so every IEEE target gives the same integer).
pub fn joint_to_raw(dim: usize, v: f32) -> i32 {
    let x = v as f64 * raw_per_unit(dim);
    // `as` truncates toward zero and saturates (NaN → 0): no libm needed.
    (if x >= 0.0 { x + 0.5 } else { x - 0.5 }) as i32
}

/// [`joint_to_raw`] in integers only, bit for bit (the test compares them on every
/// class of f32): the boot-time check of a blob's joint I/O table runs it on the
/// controller, whose FPU has no f64 (the f64 version pulls in software floating point).
/// `v · raw_per_unit` of an f32 is exact in 45 bits, so the product and the rounding
/// (half away from zero, saturating like `as i32`, NaN → 0) are done on the mantissa.
pub fn joint_to_raw_int(dim: usize, v: f32) -> i32 {
    let bits = v.to_bits();
    let neg = bits >> 31 != 0;
    let exp = ((bits >> 23) & 0xff) as i32;
    let frac = (bits & 0x7f_ffff) as i64;
    if exp == 0xff {
        return if frac != 0 {
            0
        } else if neg {
            i32::MIN
        } else {
            i32::MAX
        };
    }
    // v = m · 2^e exactly.
    let (m, e) = if exp == 0 {
        (frac, -149)
    } else {
        (frac | 0x80_0000, exp - 150)
    };
    let k: i64 = if dim < ARM_JOINTS {
        1_000_000
    } else {
        GRIPPER_ONE as i64
    };
    let p = m * k; // < 2^24 · 2^20 = 2^44
    let mag: i64 = if e >= 0 {
        // p · 2^e ≥ 2^31 once e ≥ 20 (m ≥ 2^23 for a normal number): saturates.
        if e >= 20 {
            i64::MAX
        } else {
            p << e
        }
    } else {
        let s = (-e) as u32;
        if s > 62 {
            0
        } else {
            (p + (1i64 << (s - 1))) >> s
        }
    };
    if neg {
        if mag > 1i64 << 31 {
            i32::MIN
        } else {
            (-mag) as i32
        }
    } else if mag > i32::MAX as i64 {
        i32::MAX
    } else {
        mag as i32
    }
}

/// A raw joint integer as its real value (rad, or gripper 0…1). Host side.
pub fn raw_to_joint(dim: usize, raw: i32) -> f32 {
    (raw as f64 / raw_per_unit(dim)) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    // The edge literals are written as decimals around the i32 µrad limit
    // (±2147.483647 rad); f32 rounds them, which is what the test wants.
    #[allow(clippy::excessive_precision)]
    fn the_integer_joint_to_raw_is_the_f64_one_bit_for_bit() {
        let edges = [
            0.0,
            -0.0,
            0.5e-6,
            -0.5e-6,
            1.5e-6,
            -2.5e-6,
            1.0,
            -1.0,
            2.8973,
            -3.0718,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            // Around the i32 saturation of µrad (2147.483647 rad).
            2147.4836,
            -2147.4836,
            2147.484,
            -2147.484,
            65535.99,
            -65536.0,
            1e30,
            -1e30,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            // Exact ties of the gripper's Q15 (x.5 raw units): half away from zero.
            1.0 / 65536.0,
            -1.0 / 65536.0,
            3.0 / 65536.0,
            -3.0 / 65536.0,
        ];
        // Every f32 bit pattern class: a sweep with a large odd stride.
        let sweep = (0..400_000u32).map(|k| f32::from_bits(k.wrapping_mul(10_737)));
        let values = || edges.iter().copied().chain(sweep.clone());
        for dim in [0, GRIPPER_DIM] {
            for v in values() {
                assert_eq!(
                    joint_to_raw_int(dim, v),
                    joint_to_raw(dim, v),
                    "dim {dim}, v {v:e}"
                );
            }
        }
    }

    #[test]
    fn raw_units_round_trip_and_saturate() {
        assert_eq!(joint_to_raw(0, 1.0), 1_000_000);
        assert_eq!(joint_to_raw(6, -0.3), -300_000);
        assert_eq!(joint_to_raw(GRIPPER_DIM, 1.0), GRIPPER_ONE);
        assert_eq!(joint_to_raw(GRIPPER_DIM, 0.5), 16384);
        assert_eq!(joint_to_raw(0, 1e30), i32::MAX);
        assert_eq!(joint_to_raw(0, -1e30), i32::MIN);
        assert_eq!(joint_to_raw(0, f32::NAN), 0);
        // Half away from zero.
        assert_eq!(joint_to_raw(GRIPPER_DIM, 1.5 / 32768.0), 2);
        assert_eq!(joint_to_raw(GRIPPER_DIM, -1.5 / 32768.0), -2);
        for dim in 0..cap::JOINTS {
            for v in [-2.8973f32, -0.3, 0.0, 0.123_456, 0.4, 1.0, 2.8973] {
                let back = raw_to_joint(dim, joint_to_raw(dim, v));
                let tol = 0.5 / raw_per_unit(dim) as f32 + 1e-6;
                assert!((back - v).abs() <= tol, "dim {dim} {v} -> {back}");
            }
        }
    }
}
