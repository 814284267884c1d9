//! The Armv7E-M (Cortex-M4/M7) path of BU pooling
//! ([`bu_pool_s16`](super::bu_pool_s16)): four channels' sums over a map with
//! `SMLAxy` on the halves (an `asm!` block with its safety argument; the host
//! compiles the plain-Rust twin). Tested against the portable kernel under
//! QEMU (`kernel-check-m7/`).

/// `Σ_p m[p]·f[p·D + j]` for the four channels `j = 0..4` over every position
/// `p` of `map`, `feat` starting at the group's first channel of position 0
/// and `D` bytes per position. Per two positions: one word of the map
/// (m[p], m[p+1]), one word of features per position split by `SXTB16`,
/// eight `SMLAxy` (16 × 16 + 32) on the halves directly; a map word of two
/// zeros (most of a sharp BU map) adds nothing and skips its features. Wrapping i32 sums,
/// the same bits as the portable kernel's in any order. Slices too short give
/// zeros (the caller sizes them).
#[inline]
pub(super) fn pool4_s16_s8<const D: usize>(map: &[i16], feat: &[i8]) -> [i32; 4] {
    let n = map.len();
    if n == 0 || D < 4 || feat.len() < (n - 1) * D + 4 {
        debug_assert!(n == 0, "pool4_s16_s8: features shorter than the map");
        return [0; 4];
    }
    let pairs = n / 2;
    let mut acc = [0i32; 4];
    #[cfg(a3_dsp)]
    if pairs > 0 {
        let [mut c0, mut c1, mut c2, mut c3] = acc;
        // SAFETY: reads `2·pairs ≤ n` halfwords of `map` and, per position
        // p < 2·pairs whose map word is not zero, the word at byte p·D of
        // `feat` (the zero skip only advances the pointer; in bounds: checked
        // above); writes only the named registers. Word loads at halfword
        // or byte addresses are allowed on Armv7-M (CCR.UNALIGN_TRP is not set).
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {m}, [{pm}], #4",
                // Both map entries 0 (most of a sharp map): nothing to add.
                "cmp {m}, #0",
                "beq 5f",
                "ldr {f}, [{pf}], #{d}",
                "sxtb16 {a}, {f}",
                "sxtb16 {f}, {f}, ror #8",
                "smlabb {c0}, {a}, {m}, {c0}",
                "smlatb {c2}, {a}, {m}, {c2}",
                "smlabb {c1}, {f}, {m}, {c1}",
                "smlatb {c3}, {f}, {m}, {c3}",
                "ldr {f}, [{pf}], #{d}",
                "sxtb16 {a}, {f}",
                "sxtb16 {f}, {f}, ror #8",
                "smlabt {c0}, {a}, {m}, {c0}",
                "smlatt {c2}, {a}, {m}, {c2}",
                "smlabt {c1}, {f}, {m}, {c1}",
                "smlatt {c3}, {f}, {m}, {c3}",
                "subs {n}, {n}, #1",
                "bne 2b",
                "b 6f",
                "5:",
                "add {pf}, {pf}, #{d2}",
                "subs {n}, {n}, #1",
                "bne 2b",
                "6:",
                pm = inout(reg) map.as_ptr() => _,
                pf = inout(reg) feat.as_ptr() => _,
                n = inout(reg) pairs => _,
                d = const D,
                d2 = const 2 * D,
                m = out(reg) _,
                f = out(reg) _,
                a = out(reg) _,
                c0 = inout(reg) c0,
                c1 = inout(reg) c1,
                c2 = inout(reg) c2,
                c3 = inout(reg) c3,
                options(nostack, readonly)
            );
        }
        acc = [c0, c1, c2, c3];
    }
    #[cfg(not(a3_dsp))]
    for p in 0..2 * pairs {
        for (j, a) in acc.iter_mut().enumerate() {
            *a = a.wrapping_add(map[p] as i32 * feat[p * D + j] as i32);
        }
    }
    if n % 2 == 1 {
        let p = n - 1;
        for (j, a) in acc.iter_mut().enumerate() {
            *a = a.wrapping_add(map[p] as i32 * feat[p * D + j] as i32);
        }
    }
    acc
}
