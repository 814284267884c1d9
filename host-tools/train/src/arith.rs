//! What a training's bits depend on besides its seed, recipe and data: the kernels its
//! matrix products run.
//!
//! faer 0.24's matrix product (with its `std` feature) hands the larger products to
//! `private-gemm-x86` and picks that crate's kernels by the CPU at run time: AVX-512
//! when the CPU has `avx512f`, else AVX2 + FMA (`faer::linalg::matmul`, read in the
//! crate's source). The two kernel sets block and sum in different orders, so the same
//! training on an AVX-512 machine and on an AVX2 one gives different bits from the first
//! product on (measured: 186 of 222 tensors differed after a 300-epoch run). Everything
//! else in the trainer is scalar Rust or glibc's `expf`, whose FMA variant both kinds of
//! machine run. So the kernel set is the fingerprint: recorded in every checkpoint
//! (`run.gemm`), compared on resume (a warning: the run goes on, but not bit for bit as
//! one uninterrupted run on either machine), and in a sweep job's `result.json`.
use serde::{Deserialize, Serialize};

/// The faer release whose kernel choice [`GemmKernels::detect`] mirrors (a test checks
/// `Cargo.lock` against it, so an upgrade revisits the mirror).
pub const FAER_VERSION: &str = "0.24.4";

/// The kernels faer's matrix products run on this CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GemmKernels {
    /// `private-gemm-x86`'s AVX-512 kernels.
    Avx512,
    /// `private-gemm-x86`'s AVX2 + FMA kernels.
    Avx2Fma,
    /// Neither: faer's portable fallback.
    Portable,
}

impl GemmKernels {
    /// What faer picks on this CPU (its own test, in its own order).
    pub fn detect() -> GemmKernels {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return GemmKernels::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                return GemmKernels::Avx2Fma;
            }
        }
        GemmKernels::Portable
    }

    /// The name written in checkpoints and results.
    pub fn name(self) -> &'static str {
        match self {
            GemmKernels::Avx512 => "avx512",
            GemmKernels::Avx2Fma => "avx2-fma",
            GemmKernels::Portable => "portable",
        }
    }
}

/// The warning for resuming a checkpoint whose products ran on `was` (`None`: a
/// checkpoint from before the fingerprint was recorded) on a CPU that runs `now`; `None`
/// when they match.
pub fn resume_warning(was: Option<GemmKernels>, now: GemmKernels) -> Option<String> {
    match was {
        Some(w) if w == now => None,
        Some(w) => Some(format!(
            "warning: the checkpoint's matrix products ran on faer's {} kernels, this CPU runs its \
             {} kernels: the run continues, but its bits are neither those of one uninterrupted \
             run here nor there (README \"Reproducibility\")",
            w.name(),
            now.name()
        )),
        None => Some(format!(
            "warning: the checkpoint does not record its matrix kernels (written before they were \
             recorded); this CPU runs faer's {} kernels, and a checkpoint from a machine that ran \
             others continues on other bits",
            now.name()
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirrored_faer_is_the_one_in_the_lock_file() {
        let lock =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../Cargo.lock"))
                .unwrap();
        let at = lock.find("name = \"faer\"\n").expect("faer in Cargo.lock");
        let version = lock[at..].lines().nth(1).unwrap();
        assert_eq!(version, format!("version = \"{FAER_VERSION}\""));
    }

    #[test]
    fn a_resume_warns_only_where_the_kernels_differ() {
        let now = GemmKernels::detect();
        assert_eq!(resume_warning(Some(now), now), None);
        let w = resume_warning(Some(GemmKernels::Avx512), GemmKernels::Avx2Fma).unwrap();
        assert!(w.contains("avx512") && w.contains("avx2-fma"), "{w}");
        assert!(resume_warning(None, now)
            .unwrap()
            .contains("does not record"));
        // The names round-trip through the checkpoint's JSON.
        for k in [
            GemmKernels::Avx512,
            GemmKernels::Avx2Fma,
            GemmKernels::Portable,
        ] {
            let j = serde_json::to_string(&k).unwrap();
            assert_eq!(j, format!("\"{}\"", k.name()));
            assert_eq!(serde_json::from_str::<GemmKernels>(&j).unwrap(), k);
        }
    }
}
