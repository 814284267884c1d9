//! Fixed-point kernels, one per file, named by operation and data type
//! (CMSIS-NN style). Each is a plain reference kernel tested against an f64
//! reference; error bounds are stated in each file's docs and test names.
pub mod attention_pool_s16;
pub mod conv2d_s8;
// The x86-64 host's conv path (its buffers live on the stack).
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
mod conv2d_s8_wide;
pub mod dense_s16;
pub mod dense_s8;
// The one module with unsafe code: the DSP instructions (see lib.rs).
#[allow(unsafe_code)]
pub(crate) mod dsp;
pub mod exp_s16;
pub mod layernorm_s16;
pub mod lstm_s16;
pub mod mha_s16;
pub mod sigmoid_tanh_s16;
pub mod softmax_s16;
pub mod spatial_softmax_s16;
// The second module with unsafe code: SSE2/AVX2 intrinsics for the host (see
// lib.rs).
#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
#[allow(unsafe_code)]
mod x86;

/// Run `f` compiled for AVX2 on an x86-64 host whose CPU runs it; `None` (`f`
/// not run) elsewhere, and the caller runs the same code as built. Only for
/// integer code, whose results do not depend on the vector width: the bits
/// are the same. `f` should be the only caller of an `#[inline(always)]`
/// body, so that it is inlined into the AVX2 function (a closure with two
/// callers is not, and stays baseline code).
#[inline(always)]
pub(crate) fn on_avx2<R>(f: impl FnOnce() -> R) -> Option<R> {
    #[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
    return x86::on_avx2(f);
    #[cfg(not(all(target_arch = "x86_64", target_feature = "sse2")))]
    {
        let _ = f;
        None
    }
}
