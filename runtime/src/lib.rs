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
//! - [`kernels`]: one fixed-point kernel per file, each tested against f64.
//! - [`reference`](mod@reference): the f32 path of the same kernels.
//! - [`units`]: raw joint units (micro-radians, Q15 gripper), Q14 normalised joints.
//! - [`blob`]: model blob format v3: checked view over flash bytes.
#![no_std]
#![deny(missing_docs)]
// `deny`, not `forbid`: two modules are allowed unsafe code, each block with
// its safety argument: `kernels::dsp`, the Cortex-M DSP instructions (`asm!`;
// the `core::arch::arm` intrinsics are unstable), and `kernels::x86` (with its
// submodules), the SSE2/AVX2 intrinsics of the host's conv and pooling paths
// and its AVX2 multiversioning. Nothing else may use it.
#![deny(unsafe_code)]

pub mod blob;
pub mod config;
pub mod coords;
pub mod fixed;
pub mod gripper;
pub mod kernels;
pub mod params;
pub mod reference;
pub mod step;
pub mod units;
