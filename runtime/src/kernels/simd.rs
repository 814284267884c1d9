//! The SIMD helpers several kernels share (each op's own SIMD code lives in
//! its folder: `conv2d_s8/{dsp,x86}`, `dense_s16/dsp`,
//! `attention_pool_s16/{dsp,x86}`; the conv's AVX2 epilogue beside the rule,
//! `fixed::fast::x86`): the x86-64 host's AVX2 probe and [`on_avx2`], the
//! multiversioning of plain integer kernels.
//!
//! SSE2 is part of the x86-64 baseline; AVX2 (twice the lanes) is detected
//! once at run time with `CPUID`/`XGETBV`, as `std`'s
//! `is_x86_feature_detected!` would (this crate is `no_std`). Unsafe code
//! (`CPUID`, `XGETBV`, calling a `#[target_feature]` function) is allowed in
//! this module only for that, each block with its safety argument.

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

#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
pub(crate) use x86::avx2;
#[cfg(all(target_arch = "x86_64", target_feature = "sse2", test))]
pub(crate) use x86::avx2_runs;

#[cfg(all(target_arch = "x86_64", target_feature = "sse2"))]
mod x86 {
    use core::arch::x86_64::{__cpuid, __cpuid_count, _xgetbv};
    use core::sync::atomic::{AtomicU8, Ordering};

    /// Run-time AVX2 support: 0 not yet probed, 1 no, 2 yes.
    static AVX2: AtomicU8 = AtomicU8::new(0);

    /// Does this CPU, and the OS, run AVX2? (CPUID.7.EBX[5] for the instructions;
    /// CPUID.1.ECX[27] OSXSAVE and [28] AVX, then XCR0 bits 1–2 for the OS saving
    /// the YMM registers.)
    pub(crate) fn avx2() -> bool {
        match AVX2.load(Ordering::Relaxed) {
            1 => false,
            2 => true,
            _ => {
                let l1 = __cpuid(1);
                let (osxsave, avx) = (l1.ecx & (1 << 27) != 0, l1.ecx & (1 << 28) != 0);
                // SAFETY: OSXSAVE set means the OS enabled XGETBV (CPUID.1.ECX[27]).
                let ymm_saved = osxsave && unsafe { xcr0() } & 0b110 == 0b110;
                let yes = avx && ymm_saved && __cpuid_count(7, 0).ebx & (1 << 5) != 0;
                AVX2.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
                yes
            }
        }
    }

    /// [`avx2`] for the tests of the paths that use it.
    #[cfg(test)]
    pub(crate) fn avx2_runs() -> bool {
        avx2()
    }

    /// Run `f` compiled for AVX2 where the CPU and OS run it (`None`, `f` not
    /// run, elsewhere): the host's multiversioning of plain integer kernels
    /// (`kernels::on_avx2`). `f` is inlined into an AVX2 function, so LLVM
    /// vectorizes its loops with 256-bit integer instructions; integer code means
    /// the same thing at any width, so the results are the baseline build's bits.
    #[inline(always)]
    pub(crate) fn on_avx2<R>(f: impl FnOnce() -> R) -> Option<R> {
        if !avx2() {
            return None;
        }
        // SAFETY: the CPU and the OS run AVX2 (probed just above).
        Some(unsafe { run_avx2(f) })
    }

    /// # Safety
    /// Only where AVX2 runs.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn run_avx2<R>(f: impl FnOnce() -> R) -> R {
        f()
    }

    /// XCR0, the OS's mask of saved register states.
    ///
    /// # Safety
    /// Only where CPUID.1.ECX[27] (OSXSAVE) is set.
    #[target_feature(enable = "xsave")]
    unsafe fn xcr0() -> u64 {
        // SAFETY: XGETBV of register 0 is enabled (the caller's contract).
        unsafe { _xgetbv(0) }
    }
}
