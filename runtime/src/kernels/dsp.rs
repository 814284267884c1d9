//! Cortex-M DSP primitives (Armv7E-M: `SMLAD`, `SXTAB16`): the only unsafe
//! code of the runtime.
//!
//! Each primitive has a safe signature, checks the slice lengths it relies on,
//! and has a plain-Rust twin with the same arithmetic, compiled when the target
//! has no DSP extension (the host), so the blocked kernels that call them are
//! tested on the host too. The DSP versions are tested against the portable
//! kernels under QEMU (`kernel-check-m7/`).
//!
//! # Packed int16 layout ("pairs by four")
//! `SXTAB16` sign-extends bytes 0 and 2 of a word into one register and, with
//! `ROR #8`, bytes 1 and 3 into another. So four consecutive int8 values
//! `v0 v1 v2 v3` become two words `lo = (v0, v2)`, `hi = (v1, v3)` (low half
//! first). Activations and weights are both widened this way; `SMLAD` of the
//! `lo` words plus `SMLAD` of the `hi` words is the dot product of the four.

/// `(lo, hi)` halfwords of one `SXTAB16` result.
#[cfg_attr(a3_dsp, allow(dead_code))]
#[inline(always)]
const fn halves(a: u32) -> (i32, i32) {
    (a as u16 as i16 as i32, (a >> 16) as u16 as i16 as i32)
}

#[inline(always)]
const fn pack(lo: i32, hi: i32) -> u32 {
    (lo as u16 as u32) | ((hi as u16 as u32) << 16)
}

/// `(-zp, -zp)` as the `SXTAB16` addend that subtracts the zero point while
/// widening: `x − zp ∈ [−255, 255]` fits a halfword, so the add never wraps.
pub(crate) const fn neg_zp_pair(zp: i32) -> u32 {
    pack(-zp, -zp)
}

/// `SXTAB16 d, a, b`: `(a.lo + sext(b.byte0), a.hi + sext(b.byte2))`.
#[inline(always)]
pub(crate) fn sxtab16(a: u32, b: u32) -> u32 {
    #[cfg(a3_dsp)]
    {
        let d: u32;
        // SAFETY: one register-to-register instruction of Armv7E-M (which
        // `cfg(a3_dsp)` guarantees); no memory, stack or flags touched.
        unsafe {
            core::arch::asm!(
                "sxtab16 {d}, {a}, {b}",
                d = lateout(reg) d, a = in(reg) a, b = in(reg) b,
                options(pure, nomem, nostack, preserves_flags)
            );
        }
        d
    }
    #[cfg(not(a3_dsp))]
    {
        let (al, ah) = halves(a);
        pack(
            al + (b as u8 as i8 as i32),
            ah + ((b >> 16) as u8 as i8 as i32),
        )
    }
}

/// `SXTAB16 d, a, b, ROR #8`: the same for bytes 1 and 3 of `b`.
#[inline(always)]
pub(crate) fn sxtab16_ror8(a: u32, b: u32) -> u32 {
    #[cfg(a3_dsp)]
    {
        let d: u32;
        // SAFETY: as in `sxtab16`.
        unsafe {
            core::arch::asm!(
                "sxtab16 {d}, {a}, {b}, ror #8",
                d = lateout(reg) d, a = in(reg) a, b = in(reg) b,
                options(pure, nomem, nostack, preserves_flags)
            );
        }
        d
    }
    #[cfg(not(a3_dsp))]
    {
        sxtab16(a, b >> 8)
    }
}

/// Arguments of the assembly routine, laid out as it reads them (offsets in
/// the comments are the ones the assembly uses).
#[repr(C)]
struct Conv2x2Args {
    /// Per kernel row `ky`: the first word of pixel 0's window. (0, 4, 8)
    rows: [*const u32; 3],
    /// Bytes from pixel 0's window to pixel 1's (0 when there is no pixel 1). (12)
    p1_off: usize,
    /// Weight words, channel pair after channel pair; per pair and group
    /// `[c0.lo, c0.hi, c1.lo, c1.hi]`, kernel row after kernel row. (16)
    w: *const u32,
    /// Groups of four values per kernel row, ≥ 1. (20)
    groups: usize,
    /// Out, advanced by the routine: per pair `[c0·p0, c1·p0, c0·p1, c1·p1]`. (24)
    out: *mut [i32; 4],
    /// Channel pairs still to do, ≥ 1; counted down by the routine. (28)
    pairs: usize,
    /// Pixel pairs still to do, ≥ 1; counted down by the routine. (32)
    pix: usize,
    /// Bytes from one pixel pair's windows to the next pair's. (36)
    step: usize,
    /// Channel pairs per pixel pair, ≥ 1 (`pairs` is reset to it). (40)
    pairs0: usize,
}

#[cfg(a3_dsp)]
extern "C" {
    fn a3rnn_dsp_conv3x3_2x2(args: *mut Conv2x2Args);
}

// Two output channels × two pixels: four accumulators, and per group of four
// values 4 LDRD + 8 SMLAD for 16 MACs. All 14 usable registers are taken
// (r0/r2 the two pixels' windows, r1 the weights, r3 the count, r4–r7 the
// sums, r8–r11 activations, r12/lr weights), which inline `asm!` cannot have
// (r6, r7 are reserved there), hence a whole AAPCS function. The arguments
// pointer is kept on the stack and reread once per kernel row.
#[cfg(a3_dsp)]
core::arch::global_asm!(
    ".pushsection .text.a3rnn_dsp_conv3x3_2x2,\"ax\",%progbits",
    ".syntax unified",
    ".thumb",
    ".macro a3rnn_conv_group",
    "ldrd r8, r9, [r0], #8",
    "ldrd r10, r11, [r2], #8",
    "ldrd r12, lr, [r1], #8",
    "smlad r4, r8, r12, r4",
    "smlad r4, r9, lr, r4",
    "smlad r6, r10, r12, r6",
    "smlad r6, r11, lr, r6",
    "ldrd r12, lr, [r1], #8",
    "smlad r5, r8, r12, r5",
    "smlad r5, r9, lr, r5",
    "smlad r7, r10, r12, r7",
    "smlad r7, r11, lr, r7",
    ".endm",
    ".global a3rnn_dsp_conv3x3_2x2",
    ".type a3rnn_dsp_conv3x3_2x2, %function",
    ".p2align 2",
    ".thumb_func",
    "a3rnn_dsp_conv3x3_2x2:",
    "push {{r0, r4-r11, lr}}",
    // One pixel pair per iteration of 6: every channel pair from the first
    // weights, the sums following the previous pixel pair's.
    "6:",
    "ldr r1, [r0, #16]",
    "ldr r3, [r0, #40]",
    "str r3, [r0, #28]",
    // One channel pair per iteration; its weights follow the previous pair's.
    "4:",
    "movs r4, #0",
    "movs r5, #0",
    "movs r6, #0",
    "movs r7, #0",
    ".irp ky, 0, 4, 8",
    "ldr r12, [sp]",
    "ldr r0, [r12, #\\ky]",
    "ldr r2, [r12, #12]",
    "add r2, r2, r0",
    "ldr r3, [r12, #20]",
    // groups mod 4 first (bit 0, then bit 1 of the count), then four per
    // iteration: a quarter of the loop overhead.
    "lsrs r3, r3, #1",
    "bcc 2f",
    "a3rnn_conv_group",
    "2:",
    "lsrs r3, r3, #1",
    "bcc 5f",
    "a3rnn_conv_group",
    "a3rnn_conv_group",
    "5:",
    "cmp r3, #0",
    "beq 3f",
    "1:",
    "a3rnn_conv_group",
    "a3rnn_conv_group",
    "a3rnn_conv_group",
    "a3rnn_conv_group",
    "subs r3, r3, #1",
    "bne 1b",
    "3:",
    ".endr",
    "ldr r0, [sp]",
    "ldr r2, [r0, #24]",
    "stm r2!, {{r4-r7}}",
    "str r2, [r0, #24]",
    "ldr r3, [r0, #28]",
    "subs r3, r3, #1",
    "str r3, [r0, #28]",
    "bne 4b",
    "ldr r3, [r0, #32]",
    "subs r3, r3, #1",
    "beq 9f",
    "str r3, [r0, #32]",
    "ldr r2, [r0, #36]",
    "ldm r0, {{r1, r3, r12}}",
    "add r1, r1, r2",
    "add r3, r3, r2",
    "add r12, r12, r2",
    "stm r0, {{r1, r3, r12}}",
    "b 6b",
    "9:",
    "pop {{r0, r4-r11, pc}}",
    ".size a3rnn_dsp_conv3x3_2x2, . - a3rnn_dsp_conv3x3_2x2",
    ".purgem a3rnn_conv_group",
    ".popsection",
);

/// Sums of a 3×3 window for `pairs` pairs of output channels × two pixels,
/// for `out.len() / pairs` pixel pairs in a row, over int16 values packed
/// pairs-by-four (module docs).
///
/// `rows[ky]` starts at the first pixel pair's pixel-0 window in kernel row
/// `ky`; pixel 1's window starts `p1_off` words later (0 = the same pixel
/// again), and each next pixel pair's windows `step` words after the previous
/// pair's. `w` holds the pairs' weights one pair after the other
/// (`12·groups` words each), per group `[c0.lo, c0.hi, c1.lo, c1.hi]`, kernel
/// row after kernel row. Each product is at most `255·128` in magnitude, so
/// for windows of up to `2^31 / 32 640` values (far more than any 3×3 layer)
/// the i32 sums are exact and their order does not matter: they equal the
/// portable kernel's sums. Writes, pixel pair after pixel pair, per channel
/// pair `[c0·p0, c1·p0, c0·p1, c1·p1]`; slices too short for the shape give
/// zeros (the caller sizes them, so this never happens).
#[inline]
pub(crate) fn conv3x3_2x2(
    rows: [&[u32]; 3],
    (p1_off, step): (usize, usize),
    w: &[u32],
    (groups, pairs): (usize, usize),
    out: &mut [[i32; 4]],
) {
    let win = 2 * groups;
    let pix = out.len().checked_div(pairs).unwrap_or(0);
    if groups == 0
        || pix == 0
        || out.len() != pix * pairs
        || w.len() < 12 * groups * pairs
        || rows
            .iter()
            .any(|r| r.len() < (pix - 1) * step + p1_off + win)
    {
        debug_assert!(false, "conv3x3_2x2: slices shorter than the windows");
        out.iter_mut().for_each(|a| *a = [0; 4]);
        return;
    }
    #[cfg(a3_dsp)]
    {
        let mut args = Conv2x2Args {
            rows: [rows[0].as_ptr(), rows[1].as_ptr(), rows[2].as_ptr()],
            p1_off: 4 * p1_off,
            w: w.as_ptr(),
            groups,
            out: out.as_mut_ptr(),
            pairs,
            pix,
            step: 4 * step,
            pairs0: pairs,
        };
        // SAFETY: for pixel pair q < pix and each channel pair the routine
        // reads `2·groups` words from each `rows[ky] + q·step` and from
        // `rows[ky] + q·step + p1_off` (checked above to lie inside each
        // slice: the last pair's window ends at `(pix−1)·step + p1_off + win`)
        // and `12·groups` words of `w` per channel pair (all pairs: checked),
        // and writes `pix·pairs = out.len()` `[i32; 4]` of `out` in order, and
        // the fields of `args`. All pointers come from slices of u32, so they
        // are word aligned as LDRD/LDM/STM need. It saves and restores r4–r11
        // and returns through the saved lr (AAPCS) with the stack as it found it.
        unsafe { a3rnn_dsp_conv3x3_2x2(&mut args) };
    }
    #[cfg(not(a3_dsp))]
    {
        let _ = core::mem::size_of::<Conv2x2Args>();
        for (q, accs) in out.chunks_exact_mut(pairs).enumerate() {
            for (pair, acc) in accs.iter_mut().enumerate() {
                *acc = [0; 4];
                let wp = &w[pair * 12 * groups..];
                for (ky, row) in rows.iter().enumerate() {
                    let row = &row[q * step..];
                    for g in 0..groups {
                        let wg = &wp[(ky * groups + g) * 4..][..4];
                        for half in 0..2 {
                            let x0 = halves(row[2 * g + half]);
                            let x1 = halves(row[p1_off + 2 * g + half]);
                            let c0 = halves(wg[half]);
                            let c1 = halves(wg[2 + half]);
                            acc[0] += x0.0 * c0.0 + x0.1 * c0.1;
                            acc[1] += x0.0 * c1.0 + x0.1 * c1.1;
                            acc[2] += x1.0 * c0.0 + x1.1 * c0.1;
                            acc[3] += x1.0 * c1.0 + x1.1 * c1.1;
                        }
                    }
                }
            }
        }
    }
}

/// `Σ w[i]·x[i]` over the first `4·(min(len) / 4)` elements (the caller adds
/// the tail): per four, `SXTB16` splits the weights into (w0, w2) and (w1, w3),
/// `PKHBT`/`PKHTB` pair the activations the same way, two `SMLAD`s. Exact
/// while the i32 sum cannot overflow (the callers' documented bounds), so it
/// equals the portable sum in any order.
#[cfg_attr(not(a3_dsp), allow(dead_code))]
#[inline]
pub(crate) fn dot4_s8_s16(w: &[i8], x: &[i16]) -> i32 {
    let quads = w.len().min(x.len()) / 4;
    if quads == 0 {
        return 0;
    }
    #[cfg(a3_dsp)]
    {
        let mut acc: i32 = 0;
        // SAFETY: reads `4·quads` bytes from `w` and `4·quads` halfwords from
        // `x`, both within the slices (`quads` is from their lengths); writes
        // only the named registers. `x` is 2-byte aligned, and LDR of a word
        // at a halfword address is allowed on Armv7-M (unaligned word access
        // traps only if CCR.UNALIGN_TRP is set, which nothing here sets).
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {wv}, [{pw}], #4",
                "ldr {x0}, [{px}], #4",
                "ldr {x1}, [{px}], #4",
                "sxtb16 {we}, {wv}",
                "sxtb16 {wv}, {wv}, ror #8",
                "pkhbt {t}, {x0}, {x1}, lsl #16",
                "pkhtb {x1}, {x1}, {x0}, asr #16",
                "smlad {acc}, {we}, {t}, {acc}",
                "smlad {acc}, {wv}, {x1}, {acc}",
                "subs {n}, {n}, #1",
                "bne 2b",
                pw = inout(reg) w.as_ptr() => _,
                px = inout(reg) x.as_ptr() => _,
                n = inout(reg) quads => _,
                acc = inout(reg) acc,
                wv = out(reg) _,
                we = out(reg) _,
                x0 = out(reg) _,
                x1 = out(reg) _,
                t = out(reg) _,
                options(nostack, readonly)
            );
        }
        acc
    }
    #[cfg(not(a3_dsp))]
    {
        w[..4 * quads]
            .iter()
            .zip(&x[..4 * quads])
            .map(|(&w, &x)| w as i32 * x as i32)
            .sum()
    }
}

/// `Σ_p m[p]·f[p·D + j]` for the four channels `j = 0..4` over every position
/// `p` of `map`, `feat` starting at the group's first channel of position 0
/// and `D` bytes per position. Per two positions: one word of the map
/// (m[p], m[p+1]), one word of features per position split by `SXTB16`,
/// eight `SMLAxy` (16 × 16 + 32) on the halves directly; a map word of two
/// zeros (most of a sharp BU map) adds nothing and skips its features. Wrapping i32 sums,
/// the same bits as the portable kernel's in any order. Slices too short give
/// zeros (the caller sizes them).
#[inline]
pub(crate) fn pool4_s16_s8<const D: usize>(map: &[i16], feat: &[i8]) -> [i32; 4] {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dot4_sums_whole_groups_of_four_only() {
        let w: [i8; 7] = [-128, 127, -1, 1, 5, 6, 7];
        let x: [i16; 7] = [-32768, 32767, -32768, 9, 100, 100, 100];
        let want: i32 = (0..4).map(|i| w[i] as i32 * x[i] as i32).sum();
        assert_eq!(dot4_s8_s16(&w, &x), want);
        assert_eq!(dot4_s8_s16(&w[..3], &x), 0);
    }

    #[test]
    fn sxtab16_widens_bytes_0_2_and_1_3_with_the_zero_point_subtracted() {
        let b = u32::from_le_bytes([0x80, 0x7f, 0xff, 0x01]); // -128, 127, -1, 1
        let nz = neg_zp_pair(-128);
        assert_eq!(halves(sxtab16(nz, b)), (0, 127));
        assert_eq!(halves(sxtab16_ror8(nz, b)), (255, 129));
        let nz = neg_zp_pair(127);
        assert_eq!(halves(sxtab16(nz, b)), (-255, -128));
        assert_eq!(halves(sxtab16_ror8(nz, b)), (0, -126));
    }
}
