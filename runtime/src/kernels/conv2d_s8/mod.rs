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
//!
//! # Backends (one contract, side by side)
//! This file holds the contract: [`Conv2dS8Params`] with its one shape check
//! ([`Conv2dS8Params::shapes_ok`]), the epilogue every path shares
//! (`finish`), and the dispatch [`conv2d_3x3_s8`]. The backends:
//! - `portable.rs`: [`conv2d_3x3_s8_portable`], the reference every fast path
//!   is held to bit for bit, and the path of every other target;
//! - `dsp.rs`: Armv7E-M (Cortex-M4/M7), `SMLAD` register-blocked 2 channels ×
//!   2 pixels in an assembly routine, the epilogue in `fixed::fast::FastRq`'s
//!   forms;
//! - `x86/`: the x86-64 host, `mod.rs` the two paths' buffers and packing,
//!   `broadcast.rs` (AVX2, blocks of pixels × channels in registers, the
//!   epilogue `fixed::fast::x86::Finish8`), `dot.rs` (SSE2/AVX2 `PMADDWD`
//!   windows for every other shape).
//!
//! Every fast path runs the same shape check first and returns `false`
//! (nothing written) for shapes beyond its buffers, which then run portable.

use super::ShapeError;
#[cfg(doc)]
use crate::fixed::requant_to_i8;
use crate::fixed::{leaky_relu_acc, PreparedRequant, Requant, RequantRows};

/// An output element of the conv: `i8` or `i16` (defined with the rule in
/// [`crate::fixed`], whose fast epilogue forms are generic over it too).
pub use crate::fixed::ConvOut;
pub use portable::conv2d_3x3_s8_portable;

// The Armv7E-M path (SMLAD): built on the host too, with the primitives'
// plain-Rust twins, so its packing is tested there; dispatched to only on
// Armv7E-M. Unsafe: the DSP instructions (`asm!`; see lib.rs).
#[cfg_attr(not(a3_dsp), allow(dead_code))]
#[allow(unsafe_code)]
pub(crate) mod dsp;
mod portable;
#[cfg(test)]
pub(crate) mod tests;
// The x86-64 host's paths (SSE2/AVX2 intrinsics; their buffers live on the
// stack). Unsafe: the intrinsics (see lib.rs).
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
mod x86;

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
/// [`conv2d_3x3_s8_portable`] (`dsp.rs`); on x86-64 hosts the `x86` paths
/// (with AVX2, the broadcast conv of `x86/broadcast.rs`, blocks of pixels ×
/// channels in registers; otherwise int16 `PMADDWD` over two pixels × four
/// channels, `x86/dot.rs`), bit-identical too; elsewhere, and for shapes beyond either path's buffers (more than 32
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
    if dsp::conv(p, input, weights, bias, requant, output) {
        return Ok(());
    }
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    if x86::conv(p, input, weights, bias, requant, output) {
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
