//! The Armv7E-M (Cortex-M4/M7) path of [`conv2d_3x3_s8`](super::conv2d_3x3_s8):
//! `SXTAB16` widening and an `SMLAD` assembly routine of two output channels
//! × two pixels ([`conv3x3_2x2`]), register-blocked. Built on the host too
//! (the primitives have plain-Rust twins with the same arithmetic, compiled
//! when the target has no DSP extension), so its packing is tested by `cargo
//! test`; dispatched to only on Armv7E-M, and tested there against the
//! portable kernel under QEMU (`kernel-check-m7/`). Unsafe code (the
//! instructions, `asm!`; the `core::arch::arm` intrinsics are unstable) only
//! in the primitives, each with a safe signature that checks the slice
//! lengths it relies on, and each block with its safety argument.
//!
//! # Packed int16 layout ("pairs by four")
//! `SXTAB16` sign-extends bytes 0 and 2 of a word into one register and, with
//! `ROR #8`, bytes 1 and 3 into another. So four consecutive int8 values
//! `v0 v1 v2 v3` become two words `lo = (v0, v2)`, `hi = (v1, v3)` (low half
//! first). Activations and weights are both widened this way; `SMLAD` of the
//! `lo` words plus `SMLAD` of the `hi` words is the dot product of the four.
//!
//! # The blocked path ([`conv`])
//! Input rows are widened once per layer call into a ring of three zero-padded
//! int16 rows (`x − z_x`, so padding is a true 0 and borders need no branch),
//! channels padded to a multiple of 4 (`cp`); weights are widened once per
//! chunk of [`CHUNK`] output channels, channel pairs interleaved as the
//! assembly reads them. A window row is then `3·cp` contiguous values for any
//! pixel, and pixel 1 of a pair lies `stride·cp` values after pixel 0.
//! The sums are the exact integer sums of the portable kernel (padding and the
//! padded channels contribute exact zeros), and the epilogue is the same
//! [`finish`], so the outputs are bit-identical.

use super::{check, finish, Conv2dS8Params, ConvOut};
use crate::config::cap;
use crate::fixed::fast::{hi, round, FastRq};
use crate::fixed::{Requant, RequantRows};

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
const fn neg_zp_pair(zp: i32) -> u32 {
    pack(-zp, -zp)
}

/// `SXTAB16 d, a, b`: `(a.lo + sext(b.byte0), a.hi + sext(b.byte2))`.
#[inline(always)]
fn sxtab16(a: u32, b: u32) -> u32 {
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
fn sxtab16_ror8(a: u32, b: u32) -> u32 {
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
fn conv3x3_2x2(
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

/// Widest padded channel count the buffers hold.
const MAX_CP: usize = cap::MAX_CH;
/// Words of one padded row: `(in_w + 2)·cp / 2` (34·32/2 for the model's
/// 32-wide layers; trunk 1, 66·4/2, fits too).
const ROW_WORDS: usize = (cap::FEAT + 2) * MAX_CP / 2;
/// Widest output row the DSP path takes (its sums are held for the epilogue).
const MAX_OW: usize = 2 * cap::FEAT;
/// Output channels whose widened weights are held at once.
const CHUNK: usize = 8;
/// Words of one channel's widened weights at most: `9·cp / 2`.
const K_WORDS: usize = 9 * MAX_CP / 2;

/// Halfword position of value `e` of a row in the pairs-by-four layout.
#[inline(always)]
fn slot(e: usize) -> (usize, u32) {
    let word = (e & !3) / 2 + (e & 1);
    (word, if e & 2 == 0 { 0 } else { 16 })
}

/// Widen input row `iy` into `row` (interior pixels only: the borders stay
/// the zeros they were made with). Four bytes → two words by `SXTAB16`
/// with `−z_x` as the addend; padded channels are read as the byte `z_x`,
/// so they widen to 0.
fn widen_row(p: &Conv2dS8Params, input: &[i8], iy: usize, cp: usize, row: &mut [u32]) {
    let (w, c) = (p.in_w, p.in_c);
    let Some(src) = input.get(iy * w * c..(iy + 1) * w * c) else {
        return;
    };
    let nz = neg_zp_pair(p.input_zp);
    // Pixel x starts at value (x + 1)·cp, word (x + 1)·cp/2.
    let dst = row.get_mut(cp / 2..).unwrap_or(&mut []);
    if c == cp {
        for (d, s) in dst.chunks_exact_mut(2).zip(src.chunks_exact(4)) {
            let b = u32::from_le_bytes([s[0] as u8, s[1] as u8, s[2] as u8, s[3] as u8]);
            d[0] = sxtab16(nz, b);
            d[1] = sxtab16_ror8(nz, b);
        }
    } else if c == 3 {
        // Trunk 1 (RGB): the fourth byte is the zero point, widening to 0.
        let zb = p.input_zp as i8 as u8;
        for (d, px) in dst.chunks_exact_mut(2).zip(src.chunks_exact(3)) {
            let b = u32::from_le_bytes([px[0] as u8, px[1] as u8, px[2] as u8, zb]);
            d[0] = sxtab16(nz, b);
            d[1] = sxtab16_ror8(nz, b);
        }
    } else {
        let zb = p.input_zp as i8 as u8;
        // `max(1)`: the same chunks for every shape `conv` accepts (c ≥ 1),
        // and no panic path for the compiler to keep.
        for (d, px) in dst
            .chunks_exact_mut((cp / 2).max(1))
            .zip(src.chunks_exact(c.max(1)))
        {
            for (g, d) in d.chunks_exact_mut(2).enumerate() {
                let at = |i: usize| px.get(4 * g + i).map_or(zb, |&v| v as u8);
                let b = u32::from_le_bytes([at(0), at(1), at(2), at(3)]);
                d[0] = sxtab16(nz, b);
                d[1] = sxtab16_ror8(nz, b);
            }
        }
    }
}

/// Widen output channels `o0..o0 + n` into `wbuf`: per channel pair and
/// group of four values `[c0.lo, c0.hi, c1.lo, c1.hi]`; a missing odd
/// channel and the padded input channels are zeros.
fn pack_weights(
    p: &Conv2dS8Params,
    weights: &[i8],
    cp: usize,
    o0: usize,
    n: usize,
    wbuf: &mut [u32],
) {
    let c = p.in_c;
    let kw = 9 * cp / 2;
    wbuf.iter_mut().for_each(|v| *v = 0);
    for j in 0..n {
        let (pair, second) = (j / 2, j % 2);
        let base = pair * 2 * kw;
        let src = weights
            .get((o0 + j) * 9 * c..(o0 + j + 1) * 9 * c)
            .unwrap_or(&[]);
        for (t, px) in src.chunks_exact(c).enumerate() {
            for (i, &v) in px.iter().enumerate() {
                // Value e of this channel's window (tap t = ky·3 + kx).
                let e = t * cp + i;
                let (word, sh) = slot(e);
                // Group g's two words sit at 4g + {0,1} for c0, 4g + {2,3} for c1.
                let idx = base + (word / 2) * 4 + second * 2 + word % 2;
                if let Some(wd) = wbuf.get_mut(idx) {
                    *wd |= (v as i16 as u16 as u32) << sh;
                }
            }
        }
    }
}

/// Channel `j` of the chunk (output channel `o`) for one output row: `f`
/// of each pixel's sum into `row_out` (pixels `oc` apart). A closure per
/// requantization case, so the per-output tests are compiled out; the
/// two iterators walk the sums and the outputs with one end test each.
#[inline(always)]
fn epilogue_row<T: ConvOut>(
    sums: &[[i32; 4]],
    pairs: usize,
    j: usize,
    row_out: &mut [T],
    oc: usize,
    o: usize,
    f: impl Fn(i32) -> T,
) {
    let c = j & 1;
    let mut outs = row_out.iter_mut().skip(o).step_by(oc.max(1));
    for a in sums.iter().skip(j / 2).step_by(pairs.max(1)) {
        match outs.next() {
            Some(v) => *v = f(a[c]),
            None => return,
        }
        match outs.next() {
            Some(v) => *v = f(a[2 + c]),
            None => return,
        }
    }
}

/// `finish` for one channel in the forms of [`FastRq`]: the same rule
/// step by step (saturating bias, LeakyReLU below zero, requant, zero
/// point, saturation), so the same bits. `None` if a multiplier is of
/// the `Other` kind (the caller then runs `finish` itself).
// Not inlined: in its own frame the loop keeps every parameter in a
// register (inside the layer loop they were spilled and reloaded per output).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn fast_row<T: ConvOut>(
    sums: &[[i32; 4]],
    pairs: usize,
    j: usize,
    row_out: &mut [T],
    oc: usize,
    o: usize,
    bias: i32,
    leaky: Option<FastRq>,
    rq: FastRq,
    zp: i32,
) -> bool {
    let out = |v: i32| T::narrow(v.saturating_add(zp).clamp(T::MIN, T::MAX));
    match (leaky, rq) {
        (None, FastRq::Hi { m, add, sh }) => epilogue_row(sums, pairs, j, row_out, oc, o, |s| {
            out(hi(s.saturating_add(bias), m, add, sh))
        }),
        (None, FastRq::Round { m }) => epilogue_row(sums, pairs, j, row_out, oc, o, |s| {
            out(round(s.saturating_add(bias), m))
        }),
        (Some(FastRq::Round { m: l }), FastRq::Hi { m, add, sh }) => {
            epilogue_row(sums, pairs, j, row_out, oc, o, |s| {
                let a = s.saturating_add(bias);
                let a = if a >= 0 { a } else { round(a, l) };
                out(hi(a, m, add, sh))
            })
        }
        (Some(FastRq::Round { m: l }), FastRq::Round { m }) => {
            epilogue_row(sums, pairs, j, row_out, oc, o, |s| {
                let a = s.saturating_add(bias);
                let a = if a >= 0 { a } else { round(a, l) };
                out(round(a, m))
            })
        }
        _ => return false,
    }
    true
}

/// Run the layer; `false` (nothing written) if the shape exceeds the buffers
/// or the slices do not fit it, so the caller runs the portable kernel.
pub(crate) fn conv<T: ConvOut>(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [T],
) -> bool {
    let (h, w, c, s) = (p.in_h, p.in_w, p.in_c, p.stride);
    let cp = (c + 3) & !3;
    let row_words = (w + 2) * cp / 2;
    if cp > MAX_CP
        || row_words > ROW_WORDS
        || p.out_w() > MAX_OW
        || !(-128..=127).contains(&p.input_zp)
        || check(p, input, weights, bias, requant, output.len()).is_err()
    {
        return false;
    }
    let (oh, ow, oc) = (p.out_h(), p.out_w(), p.out_c);
    let groups = 3 * cp / 4;
    let kw = 9 * cp / 2;
    let mut rows = [[0u32; ROW_WORDS]; 3];
    // Padded input row (iy + 1) held by each ring slot; slot = that mod 3.
    let mut held = [usize::MAX; 3];
    let mut wbuf = [0u32; CHUNK * K_WORDS];
    // One output row's sums: per pixel pair, per channel pair, [c0·p0, c1·p0, c0·p1, c1·p1].
    let mut sums = [[0i32; 4]; MAX_OW.div_ceil(2) * CHUNK / 2];
    let leaky = p.leaky.map(Requant::prepare);
    let fast_leaky = p.leaky.map(FastRq::new);
    for o0 in (0..oc).step_by(CHUNK) {
        let n = (oc - o0).min(CHUNK);
        let pairs = n.div_ceil(2);
        pack_weights(p, weights, cp, o0, n, &mut wbuf);
        // The chunk's biases and multipliers (in their epilogue form),
        // decoded once instead of per row (the rare `Other` multipliers
        // are prepared where they are used, to keep the stack small).
        let mut b = [0i32; CHUNK];
        let mut fast = [FastRq::Other; CHUNK];
        for j in 0..n {
            b[j] = bias.get(o0 + j).copied().unwrap_or(0);
            fast[j] = FastRq::new(requant.at(o0 + j));
        }
        for oy in 0..oh {
            for ky in 0..3 {
                let r = oy * s + ky; // padded row index: input row r − 1
                let k = r % 3;
                if held[k] != r {
                    let row = &mut rows[k][..row_words];
                    // A real row overwrites every interior value (the
                    // borders stay zero); a padding row is all zero.
                    if r >= 1 && r <= h {
                        widen_row(p, input, r - 1, cp, row);
                    } else {
                        row.iter_mut().for_each(|v| *v = 0);
                    }
                    held[k] = r;
                }
            }
            let rk = [(oy * s) % 3, (oy * s + 1) % 3, (oy * s + 2) % 3];
            // The row's full pixel pairs in one call (pixel 1 is `s`
            // pixels after pixel 0, the next pair `2·s` after), then an
            // odd last pixel alone (pixel 1 = pixel 0, its sums unused).
            let px = s * cp / 2; // words per stride step
            let win = |start: usize| {
                [
                    rows[rk[0]].get(start..row_words).unwrap_or(&[]),
                    rows[rk[1]].get(start..row_words).unwrap_or(&[]),
                    rows[rk[2]].get(start..row_words).unwrap_or(&[]),
                ]
            };
            let wk = wbuf.get(..pairs * 2 * kw).unwrap_or(&[]);
            let full = ow / 2;
            if full > 0 {
                let acc = sums.get_mut(..full * pairs).unwrap_or(&mut []);
                conv3x3_2x2(win(0), (px, 2 * px), wk, (groups, pairs), acc);
            }
            if ow % 2 == 1 {
                let at = full * pairs;
                let acc = sums.get_mut(at..at + pairs).unwrap_or(&mut []);
                conv3x3_2x2(win(2 * full * px), (0, 0), wk, (groups, pairs), acc);
            }
            // The row's epilogue channel by channel, so each channel's
            // bias and multiplier stay in registers across its pixels.
            let row_out = output
                .get_mut(oy * ow * oc..(oy + 1) * ow * oc)
                .unwrap_or(&mut []);
            let sums = sums.get(..ow.div_ceil(2) * pairs).unwrap_or(&[]);
            for j in 0..n {
                let o = o0 + j;
                let bj = b[j];
                if fast_row(
                    sums,
                    pairs,
                    j,
                    row_out,
                    oc,
                    o,
                    bj,
                    fast_leaky,
                    fast[j],
                    p.output_zp,
                ) {
                    continue;
                }
                let rqj = requant.at(o).prepare();
                match leaky {
                    None => epilogue_row(sums, pairs, j, row_out, oc, o, |sum| {
                        finish(sum, bj, None, rqj, p.output_zp)
                    }),
                    Some(l) => epilogue_row(sums, pairs, j, row_out, oc, o, |sum| {
                        finish(sum, bj, Some(l), rqj, p.output_zp)
                    }),
                }
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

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
