//! `conv2d_3x3_s8`: 3×3 convolution, stride 1 or 2, padding 1, int8 in,
//! int8 or int16 out ([`ConvOut`]).
//!
//! # Layouts
//! - Activations are **HWC** (channels-last): element `(y, x, c)` of an
//!   `H×W×C` map is at `(y·W + x)·C + c`. A 3×3 window row then is one
//!   contiguous run of `3·C` values, so each output channel's sum is three
//!   contiguous dot products.
//! - Weights are **OHWI**: `(o, ky, kx, i)` at `((o·3 + ky)·3 + kx)·C_in + i`,
//!   so a weight row matches the input run element for element. The PyTorch
//!   checkpoint is OIHW; the quantizer reorders once, off the device.
//!
//! # Quantization
//! Input `x = s_x·(q_x − z_x)` (int8 affine), weights `w = s_w[o]·q_w`
//! (int8 symmetric, per output channel), bias `b = s_x·s_w[o]·q_b` (i32),
//! output `y = s_y·(q_y − z_y)`. The kernel forms the exact integer sum
//! `acc = q_b + Σ q_w·(q_x − z_x)` in i32, optionally applies the fused
//! LeakyReLU in the integer domain ([`leaky_relu_acc`]), then
//! `q_y = sat(rq[o](acc) + z_y)` with `rq[o] ≈ s_x·s_w[o]/s_y`, saturated to
//! the output type: int8 for the CNN maps ([`requant_to_i8`]), int16 where
//! int8 steps are too coarse (the BU logits, which a softmax at τ_BU = 0.01
//! sharpens a hundredfold).
//! Padding pixels are real zeros (`q_x = z_x`), so they are skipped.
//!
//! # Overflow
//! Each product is at most `255·128 = 32 640` in magnitude; with at most
//! `9·C_in ≤ 9·cap::MAX_CH = 288` products the sum stays below `2^24`, and the
//! bias is added with saturation, so the i32 accumulator never wraps.
//!
//! # Error bound
//! Without LeakyReLU the result is **exactly** the requantization rule applied
//! to the exact integer sum (0 LSB; the tests check equality against an i64
//! sum and an i128 rational rounding). With LeakyReLU on a negative sum the
//! slope is rounded once more, so the result is within **1 LSB** of
//! `round(0.3·acc·rq)`.

use super::ShapeError;
#[cfg(doc)]
use crate::fixed::requant_to_i8;
use crate::fixed::{leaky_relu_acc, PreparedRequant, Requant, RequantRows};

/// An output element of the conv: `i8` or `i16`. Every path saturates its
/// requantized value to `[MIN, MAX]` and stores it with [`ConvOut::narrow`],
/// so one rule serves both widths.
pub trait ConvOut: Copy + Default + sealed::Sealed + 'static {
    /// Smallest value.
    const MIN: i32;
    /// Largest value.
    const MAX: i32;
    /// A value already in `[MIN, MAX]` as this type.
    fn narrow(v: i32) -> Self;
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for i8 {}
    impl Sealed for i16 {}
}

impl ConvOut for i8 {
    const MIN: i32 = i8::MIN as i32;
    const MAX: i32 = i8::MAX as i32;
    #[inline(always)]
    fn narrow(v: i32) -> i8 {
        v as i8
    }
}

impl ConvOut for i16 {
    const MIN: i32 = i16::MIN as i32;
    const MAX: i32 = i16::MAX as i32;
    #[inline(always)]
    fn narrow(v: i32) -> i16 {
        v as i16
    }
}

/// Shape and quantization parameters of one 3×3, padding-1 convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dS8Params {
    /// Input height.
    pub in_h: usize,
    /// Input width.
    pub in_w: usize,
    /// Input channels.
    pub in_c: usize,
    /// Output channels.
    pub out_c: usize,
    /// Stride, 1 or 2.
    pub stride: usize,
    /// Input zero point `z_x`.
    pub input_zp: i32,
    /// Output zero point `z_y`.
    pub output_zp: i32,
    /// Fused LeakyReLU: the negative slope as a multiplier (0.3), or `None`.
    pub leaky: Option<Requant>,
}

impl Conv2dS8Params {
    /// Output height: `(in_h + 2·1 − 3)/stride + 1` (0 for a shape
    /// [`shapes_ok`](Self::shapes_ok) refuses: no division can fail).
    pub const fn out_h(&self) -> usize {
        out_len(self.in_h, self.stride)
    }
    /// Output width.
    pub const fn out_w(&self) -> usize {
        out_len(self.in_w, self.stride)
    }
    /// Required input length (HWC).
    pub const fn input_len(&self) -> usize {
        self.in_h * self.in_w * self.in_c
    }
    /// Required weight length (OHWI).
    pub const fn weight_len(&self) -> usize {
        self.out_c * 9 * self.in_c
    }
    /// Required output length (HWC).
    pub const fn output_len(&self) -> usize {
        self.out_h() * self.out_w() * self.out_c
    }
    /// Multiply-accumulates of one call (counting padded taps, as is usual).
    pub const fn macs(&self) -> usize {
        self.output_len() * 9 * self.in_c
    }
    /// Whether slices of these lengths fit this shape: the check the caller
    /// (blob validation) runs once, so the kernel itself only debug-asserts.
    pub const fn shapes_ok(
        &self,
        input: usize,
        weights: usize,
        bias: usize,
        requant: usize,
        output: usize,
    ) -> bool {
        (self.stride == 1 || self.stride == 2)
            && self.in_h > 0
            && self.in_w > 0
            && self.in_c > 0
            && input == self.input_len()
            && weights == self.weight_len()
            && bias == self.out_c
            && requant == self.out_c
            && output == self.output_len()
    }
}

/// Outputs along one axis of `n` inputs at `stride`, padding 1: `(n − 1)/stride + 1`;
/// 0 for `n = 0` or `stride = 0` (refused by `shapes_ok`).
const fn out_len(n: usize, stride: usize) -> usize {
    match (n.wrapping_sub(1)).checked_div(stride) {
        Some(q) if n > 0 => q + 1,
        _ => 0,
    }
}

/// `v[start..start + len]`, or empty if `v` is shorter: a slice shorter than
/// the shape (which the caller's one shape check never lets through) reads as
/// empty, so the kernel has no panic path.
#[inline(always)]
fn run_at(v: &[i8], start: usize, len: usize) -> &[i8] {
    v.get(start..start + len).unwrap_or(&[])
}

/// `Σ q_w·(q_x − z_x)` over two equally long runs.
#[inline(always)]
fn dot_zp(x: &[i8], w: &[i8], zp: i32) -> i32 {
    x.iter()
        .zip(w)
        .map(|(&x, &w)| (x as i32 - zp) * w as i32)
        .sum()
}

/// The epilogue every path shares: saturating bias, fused LeakyReLU,
/// requant, zero point, saturation to `T` (for `i8`, [`requant_to_i8`]).
#[inline(always)]
pub(crate) fn finish<T: ConvOut>(
    sum: i32,
    bias: i32,
    leaky: Option<PreparedRequant>,
    rq: PreparedRequant,
    zp: i32,
) -> T {
    let mut acc = sum.saturating_add(bias);
    if let Some(slope) = leaky {
        acc = leaky_relu_acc(acc, slope);
    }
    T::narrow(rq.apply(acc).saturating_add(zp).clamp(T::MIN, T::MAX))
}

/// 3×3 convolution, padding 1, stride 1 or 2, HWC int8 activations, OHWI int8
/// weights with per-output-channel requantization (see the module docs for
/// layouts, quantization and the error bound: exact, or ≤ 1 LSB with LeakyReLU).
///
/// On Armv7E-M (Cortex-M4/M7) this runs the DSP path (SMLAD, register-blocked
/// two output channels × two pixels), bit-identical to
/// [`conv2d_3x3_s8_portable`]; on x86-64 hosts `conv2d_s8_wide` (with AVX2,
/// the broadcast conv of `x86::conv3x3`, blocks of pixels × channels in
/// registers; otherwise int16 `PMADDWD` over two pixels × four channels),
/// bit-identical too; elsewhere, and for shapes beyond either path's buffers (more than 32
/// input or output channels, maps larger than the model's), the portable
/// kernel.
///
/// Shapes must satisfy [`Conv2dS8Params::shapes_ok`], else [`ShapeError`]
/// and nothing is written.
pub fn conv2d_3x3_s8<T: ConvOut>(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [T],
) -> Result<(), ShapeError> {
    check(p, input, weights, bias, requant, output.len())?;
    #[cfg(a3_dsp)]
    if blocked::conv(p, input, weights, bias, requant, output) {
        return Ok(());
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    if super::conv2d_s8_wide::conv(p, input, weights, bias, requant, output) {
        return Ok(());
    }
    conv2d_3x3_s8_portable(p, input, weights, bias, requant, output)
}

/// The shape check every path starts from (the fast paths run it too, so
/// each is correct on its own).
#[inline(always)]
pub(crate) fn check(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: usize,
) -> Result<(), ShapeError> {
    let ok = p.shapes_ok(
        input.len(),
        weights.len(),
        bias.len(),
        requant.len(),
        output,
    );
    ok.then_some(()).ok_or(ShapeError("conv2d_3x3_s8"))
}

/// The portable kernel: the reference the DSP path is tested against, and the
/// host's path. Same contract as [`conv2d_3x3_s8`].
pub fn conv2d_3x3_s8_portable<T: ConvOut>(
    p: &Conv2dS8Params,
    input: &[i8],
    weights: &[i8],
    bias: &[i32],
    requant: RequantRows,
    output: &mut [T],
) -> Result<(), ShapeError> {
    check(p, input, weights, bias, requant, output.len())?;
    let (h, w, c, s) = (p.in_h, p.in_w, p.in_c, p.stride);
    let (oh, ow, oc) = (p.out_h(), p.out_w(), p.out_c);
    let leaky = p.leaky.map(Requant::prepare);
    let mut pixels = output.chunks_exact_mut(oc.max(1));
    for oy in 0..oh {
        // Window rows iy = oy·s + ky − 1 that fall inside the image.
        let ky0 = if oy * s == 0 { 1 } else { 0 };
        let ky1 = if oy * s + 1 >= h { 1 } else { 2 };
        for ox in 0..ow {
            let kx0 = if ox * s == 0 { 1 } else { 0 };
            let kx1 = if ox * s + 1 >= w { 1 } else { 2 };
            let run = (kx1 - kx0 + 1) * c;
            let ix0 = ox * s + kx0 - 1;
            // `check` sized the output: there is a pixel for every (oy, ox).
            let Some(out_px) = pixels.next() else {
                return Ok(());
            };
            for (o, out) in out_px.iter_mut().enumerate() {
                let mut acc = 0i32;
                for ky in ky0..=ky1 {
                    let iy = oy * s + ky - 1;
                    let xr = run_at(input, (iy * w + ix0) * c, run);
                    let wr = run_at(weights, ((o * 3 + ky) * 3 + kx0) * c, run);
                    acc += dot_zp(xr, wr, p.input_zp);
                }
                let b = bias.get(o).copied().unwrap_or(0);
                *out = finish(acc, b, leaky, requant.at(o).prepare(), p.output_zp);
            }
        }
    }
    Ok(())
}

/// The register-blocked path over [`dsp::conv3x3_2x2`](super::dsp): built on
/// the host too (with the primitives' plain-Rust twins) so its packing is
/// tested there; dispatched to only on Armv7E-M.
///
/// Input rows are widened once per layer call into a ring of three zero-padded
/// int16 rows (`x − z_x`, so padding is a true 0 and borders need no branch),
/// channels padded to a multiple of 4 (`cp`); weights are widened once per
/// chunk of [`CHUNK`] output channels, channel pairs interleaved as the
/// assembly reads them. A window row is then `3·cp` contiguous values for any
/// pixel, and pixel 1 of a pair lies `stride·cp` values after pixel 0.
/// The sums are the exact integer sums of the portable kernel (padding and the
/// padded channels contribute exact zeros), and the epilogue is the same
/// [`finish`], so the outputs are bit-identical.
#[cfg_attr(not(a3_dsp), allow(dead_code))]
pub(crate) mod blocked {
    use super::{check, finish, Conv2dS8Params, ConvOut, Requant, RequantRows};
    use crate::config::cap;
    use crate::kernels::dsp::{conv3x3_2x2, neg_zp_pair, sxtab16, sxtab16_ror8};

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

    /// A multiplier of the requantization rule ([`Requant::apply`],
    /// `floor((x·m + 2^(k−1)) / 2^k)`, `k = 31 − shift`) in the cheapest
    /// exact form for its `k`: the epilogue's per-output arithmetic.
    #[derive(Clone, Copy)]
    enum FastRq {
        /// `k ≥ 33`: the rounding term `2^(k−1)` is a whole multiple of
        /// `2^32`, so `floor(v / 2^32) = hi(x·m) + 2^(k−33)` exactly and the
        /// rule is `(hi(x·m) + add) >> sh` with `sh = k − 32` (`SMMUL`, add,
        /// shift). The sum fits an i32: it is the rule's own `v >> 32`.
        Hi { m: i32, add: i32, sh: u32 },
        /// `k = 32`: `hi(x·m + 2^31)`, the rule unshifted (`SMMULR`).
        Round { m: i32 },
        /// `k < 32` (scales of 1/2 and more): the rule as it stands.
        Other,
    }

    impl FastRq {
        fn new(r: Requant) -> FastRq {
            let k = 31 - r.shift as i32;
            if (33..=62).contains(&k) {
                FastRq::Hi {
                    m: r.mult,
                    add: 1 << (k - 33),
                    sh: (k - 32) as u32,
                }
            } else if k == 32 {
                FastRq::Round { m: r.mult }
            } else {
                FastRq::Other
            }
        }
    }

    #[inline(always)]
    fn hi(x: i32, m: i32, add: i32, sh: u32) -> i32 {
        (((x as i64 * m as i64) >> 32) as i32).wrapping_add(add) >> sh
    }

    #[inline(always)]
    fn round(x: i32, m: i32) -> i32 {
        ((x as i64 * m as i64 + (1 << 31)) >> 32) as i32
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
            (None, FastRq::Hi { m, add, sh }) => {
                epilogue_row(sums, pairs, j, row_out, oc, o, |s| {
                    out(hi(s.saturating_add(bias), m, add, sh))
                })
            }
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
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    extern crate std;
    use rand::{rngs::SmallRng, Rng, SeedableRng};
    use std::vec::Vec;

    /// Exact rational rounding of `acc·r` where `r = m·2^(shift−31)`, half up, in i128.
    pub(crate) fn exact_requant(acc: i64, rq: Requant) -> i64 {
        let num = acc as i128 * rq.mult as i128;
        let den = 1i128 << (31 - rq.shift as i32);
        (2 * num + den).div_euclid(2 * den) as i64
    }

    /// Exact i64 conv sum at one output (padding = real zero).
    fn exact_sum(
        p: &Conv2dS8Params,
        x: &[i8],
        w: &[i8],
        b: &[i32],
        oy: usize,
        ox: usize,
        o: usize,
    ) -> i64 {
        let mut acc = b[o] as i64;
        for ky in 0..3 {
            for kx in 0..3 {
                let iy = (oy * p.stride + ky) as isize - 1;
                let ix = (ox * p.stride + kx) as isize - 1;
                if iy < 0 || ix < 0 || iy >= p.in_h as isize || ix >= p.in_w as isize {
                    continue;
                }
                for i in 0..p.in_c {
                    let xv = x[(iy as usize * p.in_w + ix as usize) * p.in_c + i] as i64
                        - p.input_zp as i64;
                    acc += xv * w[((o * 3 + ky) * 3 + kx) * p.in_c + i] as i64;
                }
            }
        }
        acc
    }

    fn random_case(
        rng: &mut SmallRng,
        stride: usize,
        leaky: bool,
    ) -> (Conv2dS8Params, Vec<i8>, Vec<i8>, Vec<i32>, Vec<Requant>) {
        let p = Conv2dS8Params {
            in_h: rng.gen_range(1..12),
            in_w: rng.gen_range(1..12),
            in_c: rng.gen_range(1..9),
            out_c: rng.gen_range(1..7),
            stride,
            input_zp: rng.gen_range(-128..=127),
            output_zp: rng.gen_range(-128..=127),
            leaky: leaky.then(|| Requant::from_f64(0.3).unwrap()),
        };
        let x = (0..p.input_len()).map(|_| rng.gen()).collect();
        let w = (0..p.weight_len()).map(|_| rng.gen()).collect();
        let b = (0..p.out_c)
            .map(|_| rng.gen_range(-100_000..100_000))
            .collect();
        let rq = (0..p.out_c)
            .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-5.0..-2.0))).unwrap())
            .collect();
        (p, x, w, b, rq)
    }

    /// Biases for the fast paths' tests: a quarter near `i32::MAX`, a quarter
    /// near `i32::MIN` (the saturating bias add), the rest moderate.
    pub(crate) fn extreme_biases(rng: &mut SmallRng, n: usize) -> Vec<i32> {
        (0..n)
            .map(|_| match rng.gen_range(0..4) {
                0 => i32::MAX - rng.gen_range(0..1000),
                1 => i32::MIN + rng.gen_range(0..1000),
                _ => rng.gen_range(-2_000_000..2_000_000),
            })
            .collect()
    }

    /// Multipliers `10^u`, `u` uniform in `[−9, top)`: from all-zero outputs
    /// to saturating ones.
    pub(crate) fn wide_requants(rng: &mut SmallRng, n: usize, top: f64) -> Vec<Requant> {
        (0..n)
            .map(|_| Requant::from_f64(10f64.powf(rng.gen_range(-9.0..top))).unwrap())
            .collect()
    }

    #[test]
    fn conv_equals_requant_of_exact_integer_sum_without_activation() {
        let mut rng = SmallRng::seed_from_u64(11);
        for case in 0..300 {
            let (p, x, w, b, rq) = random_case(&mut rng, 1 + case % 2, false);
            let mut out = std::vec![0i8; p.output_len()];
            conv2d_3x3_s8(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
            for oy in 0..p.out_h() {
                for ox in 0..p.out_w() {
                    for o in 0..p.out_c {
                        let acc = exact_sum(&p, &x, &w, &b, oy, ox, o);
                        let want =
                            (exact_requant(acc, rq[o]) + p.output_zp as i64).clamp(-128, 127);
                        let got = out[(oy * p.out_w() + ox) * p.out_c + o] as i64;
                        assert_eq!(got, want, "case {case} p={p:?} at ({oy},{ox},{o})");
                    }
                }
            }
        }
    }

    #[test]
    fn conv_with_leaky_relu_is_within_1_lsb_of_exact() {
        let mut rng = SmallRng::seed_from_u64(12);
        let mut max_diff = 0;
        for case in 0..300 {
            let (p, x, w, b, rq) = random_case(&mut rng, 1 + case % 2, true);
            let mut out = std::vec![0i8; p.output_len()];
            conv2d_3x3_s8(&p, &x, &w, &b, rq[..].into(), &mut out).unwrap();
            for oy in 0..p.out_h() {
                for ox in 0..p.out_w() {
                    for o in 0..p.out_c {
                        let acc = exact_sum(&p, &x, &w, &b, oy, ox, o);
                        // Exact real result: acc·(acc<0 ? 0.3 : 1)·rq, rounded once.
                        let real = if acc < 0 {
                            0.3 * acc as f64
                        } else {
                            acc as f64
                        } * rq[o].to_f64();
                        let want =
                            ((real + 0.5).floor() as i64 + p.output_zp as i64).clamp(-128, 127);
                        let got = out[(oy * p.out_w() + ox) * p.out_c + o] as i64;
                        let d = (got - want).abs();
                        max_diff = max_diff.max(d);
                        assert!(
                            d <= 1,
                            "case {case} at ({oy},{ox},{o}): got {got} want {want}"
                        );
                    }
                }
            }
        }
        assert!(max_diff <= 1);
    }

    /// Against an f64 conv of the *unquantized* data. Per output the test
    /// derives the bound from the quantization steps:
    /// `s_y/2 + Σ|w|·s_x/2 + Σ|x|·s_w/2 + (s_x/2)(s_w/2)·taps + s_b/2`,
    /// plus saturation excluded by choosing scales that cover the range.
    #[test]
    fn conv_matches_f64_float_conv_within_quantization_bound() {
        let mut rng = SmallRng::seed_from_u64(13);
        for &(h, c_in, c_out, stride) in &[(9usize, 3usize, 5usize, 2usize), (8, 6, 4, 1)] {
            let xr: Vec<f64> = (0..h * h * c_in)
                .map(|_| rng.gen_range(-0.2..0.95))
                .collect();
            let wr: Vec<f64> = (0..c_out * 9 * c_in)
                .map(|_| rng.gen_range(-0.5..0.5))
                .collect();
            let br: Vec<f64> = (0..c_out).map(|_| rng.gen_range(-0.3..0.3)).collect();
            // Input affine over [-0.2, 1.0].
            let s_x: f64 = 1.2 / 255.0;
            let z_x = -128 + (0.2 / s_x).round() as i32;
            let qx: Vec<i8> = xr
                .iter()
                .map(|&v| ((v / s_x).round() as i32 + z_x).clamp(-128, 127) as i8)
                .collect();
            let mut s_w = std::vec![0.0; c_out];
            let mut qw = std::vec![0i8; wr.len()];
            for o in 0..c_out {
                let row = &wr[o * 9 * c_in..][..9 * c_in];
                s_w[o] = row.iter().fold(0.0f64, |m, v| m.max(v.abs())) / 127.0;
                for (k, v) in row.iter().enumerate() {
                    qw[o * 9 * c_in + k] = (v / s_w[o]).round() as i8;
                }
            }
            let qb: Vec<i32> = (0..c_out)
                .map(|o| (br[o] / (s_x * s_w[o])).round() as i32)
                .collect();
            let p = Conv2dS8Params {
                in_h: h,
                in_w: h,
                in_c: c_in,
                out_c: c_out,
                stride,
                input_zp: z_x,
                output_zp: 0,
                leaky: None,
            };
            // f64 conv of the unquantized data, with the per-output error bound.
            let mut want = Vec::new();
            for oy in 0..p.out_h() {
                for ox in 0..p.out_w() {
                    for o in 0..c_out {
                        let (mut y, mut sw_abs, mut sx_abs, mut taps) = (br[o], 0.0, 0.0, 0.0);
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let iy = (oy * stride + ky) as isize - 1;
                                let ix = (ox * stride + kx) as isize - 1;
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= h as isize {
                                    continue;
                                }
                                for i in 0..c_in {
                                    let xv = xr[(iy as usize * h + ix as usize) * c_in + i];
                                    let wv = wr[((o * 3 + ky) * 3 + kx) * c_in + i];
                                    y += xv * wv;
                                    sw_abs += wv.abs();
                                    sx_abs += xv.abs();
                                    taps += 1.0;
                                }
                            }
                        }
                        want.push((y, sw_abs, sx_abs, taps));
                    }
                }
            }
            // Symmetric output scale covering the range, so nothing saturates.
            let s_y = want.iter().fold(0.0f64, |m, w| m.max(w.0.abs())) * 1.05 / 127.0;
            let rq: Vec<Requant> = (0..c_out)
                .map(|o| Requant::from_f64(s_x * s_w[o] / s_y).unwrap())
                .collect();
            let mut out = std::vec![0i8; p.output_len()];
            conv2d_3x3_s8(&p, &qx, &qw, &qb, rq[..].into(), &mut out).unwrap();
            for (k, &(y, sw_abs, sx_abs, taps)) in want.iter().enumerate() {
                let o = k % c_out;
                let bound = s_y / 2.0
                    + sw_abs * s_x / 2.0
                    + sx_abs * s_w[o] / 2.0
                    + taps * s_x * s_w[o] / 4.0
                    + s_x * s_w[o] / 2.0
                    + 1e-9;
                let got = s_y * out[k] as f64;
                assert!(
                    (got - y).abs() <= bound,
                    "output {k}: got {got} want {y} bound {bound}"
                );
            }
        }
    }

    /// The blocked (DSP) path's packing and epilogue, with the primitives'
    /// plain-Rust twins on the host: bit-identical to the portable kernel on
    /// random shapes (odd channel counts, odd widths, both strides), extreme
    /// biases and multipliers, LeakyReLU on and off. The same comparison runs
    /// with the real SMLAD path under QEMU (`kernel-check-m7`).
    #[test]
    fn blocked_path_is_bit_identical_to_portable_kernel() {
        let mut rng = SmallRng::seed_from_u64(14);
        for case in 0..400 {
            // random_case's shape and zero points, with up to 32 input channels.
            let (mut p, ..) = random_case(&mut rng, 1 + case % 2, case % 3 == 0);
            p.in_c = rng.gen_range(1..=32);
            p.out_c = rng.gen_range(1..=20);
            let x: Vec<i8> = (0..p.input_len()).map(|_| rng.gen()).collect();
            let w: Vec<i8> = (0..p.weight_len()).map(|_| rng.gen()).collect();
            let b = extreme_biases(&mut rng, p.out_c);
            let rq = wide_requants(&mut rng, p.out_c, 1.0);
            let mut want = std::vec![0i8; p.output_len()];
            let mut got = std::vec![0x55i8; p.output_len()];
            conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
            assert!(
                blocked::conv(&p, &x, &w, &b, rq[..].into(), &mut got),
                "case {case} {p:?}"
            );
            assert_eq!(got, want, "case {case} {p:?}");
        }
    }

    /// A case for the int16 output (the BU logits' kernel): the model's BU
    /// head group shape first, then random shapes; output zero points at both
    /// int16 ends; multipliers from 1e−9 to just under 1/2 (`top`), so the
    /// outputs run from all-zero to saturating both int16 ends; LeakyReLU on
    /// every other case.
    #[allow(clippy::type_complexity)]
    pub(crate) fn i16_case(
        rng: &mut SmallRng,
        case: usize,
        out_cs: &[usize],
    ) -> (Conv2dS8Params, Vec<i8>, Vec<i8>, Vec<i32>, Vec<Requant>) {
        let (in_h, in_w, in_c, out_c, stride) = match case {
            0 => (32, 32, 32, 4, 1),
            1 => (32, 32, 32, 16, 1),
            _ => (
                rng.gen_range(1..14),
                rng.gen_range(1..20),
                rng.gen_range(1..=32),
                out_cs[rng.gen_range(0..out_cs.len())],
                1 + case % 2,
            ),
        };
        let p = Conv2dS8Params {
            in_h,
            in_w,
            in_c,
            out_c,
            stride,
            input_zp: rng.gen_range(-128..=127),
            output_zp: match case % 4 {
                0 => 0,
                1 => -32768,
                2 => 32767,
                _ => rng.gen_range(-32768..=32767),
            },
            leaky: (case % 2 == 1).then_some(crate::fixed::LEAKY_SLOPE),
        };
        let x = (0..p.input_len()).map(|_| rng.gen()).collect();
        let w = (0..p.weight_len()).map(|_| rng.gen()).collect();
        let b = extreme_biases(rng, p.out_c);
        let rq = wide_requants(rng, p.out_c, -0.302);
        (p, x, w, b, rq)
    }

    /// int16 outputs: the requantization rule on the exact integer sum,
    /// saturated to int16 (0 LSB without LeakyReLU), by the portable kernel
    /// and by the host's dispatch; the blocked (DSP) path's packing and
    /// epilogue bit-identical to them.
    #[test]
    fn int16_outputs_are_the_rule_on_the_exact_sum_on_every_path() {
        let mut rng = SmallRng::seed_from_u64(31);
        for case in 0..120 {
            let (p, x, w, b, rq) = i16_case(&mut rng, case, &[1, 3, 4, 8, 16]);
            let mut want = std::vec![0i16; p.output_len()];
            conv2d_3x3_s8_portable(&p, &x, &w, &b, rq[..].into(), &mut want).unwrap();
            if p.leaky.is_none() {
                for oy in 0..p.out_h() {
                    for ox in 0..p.out_w() {
                        for o in 0..p.out_c {
                            let acc = exact_sum(&p, &x, &w, &b, oy, ox, o)
                                .clamp(i32::MIN as i64, i32::MAX as i64);
                            let exact = (exact_requant(acc, rq[o]) + p.output_zp as i64)
                                .clamp(-32768, 32767);
                            let got = want[(oy * p.out_w() + ox) * p.out_c + o] as i64;
                            assert_eq!(got, exact, "case {case} {p:?} at ({oy},{ox},{o})");
                        }
                    }
                }
            }
            let mut got = std::vec![0x5555i16; p.output_len()];
            conv2d_3x3_s8(&p, &x, &w, &b, rq[..].into(), &mut got).unwrap();
            assert_eq!(got, want, "dispatch, case {case} {p:?}");
            let mut got = std::vec![0x5555i16; p.output_len()];
            assert!(blocked::conv(&p, &x, &w, &b, rq[..].into(), &mut got));
            assert_eq!(got, want, "blocked, case {case} {p:?}");
        }
    }

    #[test]
    fn shapes_ok_refuses_wrong_lengths_and_strides() {
        let p = Conv2dS8Params {
            in_h: 64,
            in_w: 64,
            in_c: 3,
            out_c: 16,
            stride: 2,
            input_zp: 0,
            output_zp: 0,
            leaky: None,
        };
        assert_eq!((p.out_h(), p.out_w()), (32, 32));
        assert!(p.shapes_ok(64 * 64 * 3, 16 * 27, 16, 16, 32 * 32 * 16));
        assert!(!p.shapes_ok(64 * 64 * 3, 16 * 27, 16, 16, 32 * 32 * 16 - 1));
        assert!(!Conv2dS8Params { stride: 3, ..p }.shapes_ok(
            64 * 64 * 3,
            16 * 27,
            16,
            16,
            22 * 22 * 16
        ));
    }
}
