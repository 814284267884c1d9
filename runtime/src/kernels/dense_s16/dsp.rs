//! The Armv7E-M (Cortex-M4/M7) path of [`dot_s8_s16`](super::dot_s8_s16),
//! the dot product of [`dense_s16`](super::dense_s16), the LSTM cells and the
//! TD scores: four values per `SXTB16`/`PKHBT`/`SMLAD` step (an `asm!` block
//! with its safety argument; the host compiles the plain-Rust twin). Tested
//! against the portable dot product under QEMU (`kernel-check-m7/`).

/// `Σ w[i]·x[i]` over the first `4·(min(len) / 4)` elements (the caller adds
/// the tail): per four, `SXTB16` splits the weights into (w0, w2) and (w1, w3),
/// `PKHBT`/`PKHTB` pair the activations the same way, two `SMLAD`s. Exact
/// while the i32 sum cannot overflow (the callers' documented bounds), so it
/// equals the portable sum in any order.
#[cfg_attr(not(a3_dsp), allow(dead_code))]
#[inline]
pub(super) fn dot4_s8_s16(w: &[i8], x: &[i16]) -> i32 {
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
}
