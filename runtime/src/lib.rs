//! # a3rnn-runtime
//!
//! `#![no_std]`, allocation-free inference of the quantized A³RNN policy, one
//! deterministic tick at a time, on static buffers, reading its weights in
//! place from a flashed model blob.
//!
//! Layout (one concept, one home):
//! - [`config`]: model dimensions, variants, compiled capacities.
//! - [`coords`]: the coordinate convention of attention points.
//! - [`fixed`]: Q-formats, saturation, the one requantization rule.
//! - [`kernels`]: one fixed-point kernel per op, a folder with its backends
//!   (portable, Armv7E-M DSP, x86-64) where it has fast paths.
//! - [`units`]: raw joint units (micro-radians, Q15 gripper), Q14 normalised joints.
//! - [`params`]: names and shapes of the control-path tensors; [`layers`]: which
//!   of them (and which activation points) make up each layer, declared once.
//! - [`blob`]: model blob format v3: checked view over flash bytes.
#![no_std]
#![deny(missing_docs)]
// `deny`, not `forbid`: the ops' fast paths are allowed unsafe code, module
// by module, each block with its safety argument: the Cortex-M DSP
// instructions (`asm!`; the `core::arch::arm` intrinsics are unstable) in
// `kernels::{conv2d_s8, dense_s16, attention_pool_s16}::dsp`; the host's
// SSE2/AVX2 intrinsics in `kernels::conv2d_s8::x86::{broadcast, dot}`,
// `kernels::attention_pool_s16::x86` and the conv's AVX2 epilogue
// `fixed::fast::x86`; the AVX2 probe and multiversioning in `kernels::simd`.
// Nothing else may use it.
#![deny(unsafe_code)]

pub mod blob;
pub mod config;
pub mod coords;
pub mod fixed;
pub mod gripper;
pub mod kernels;
pub mod layers;
pub mod params;
pub mod step;
pub mod units;
