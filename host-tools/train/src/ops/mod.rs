//! The trainer's differentiable ops, one family per file, each with a hand-written
//! backward checked against central finite differences in f64 (`train::gradcheck`).
//!
//! Every op is generic over [`Scalar`] (f32 for training, f64 for the checks), so
//! there is one code path. Tensors are plain row-major slices, images and feature
//! maps channels-last (`[N, H, W, C]`); the caller owns every buffer, so the
//! recurrent loop runs on workspaces allocated once per batch.
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::fmt::Debug;
use std::iter::Sum;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

pub mod activations;
pub mod attention_pool;
pub mod bilinear;
pub mod conv2d;
pub mod conv_transpose;
pub mod heatmap;
pub mod layernorm;
pub mod linear;
pub mod losses;
pub mod lstm;
pub mod mha;
pub mod spatial_softmax;

/// Exponent below which an `exp` in an op is set to exactly 0 (softmax logit
/// gaps, heatmap Gaussians): `e^−30 ≈ 1e−13` is irrelevant next to the peak's 1,
/// while keeping such values would breed f32 subnormals in every product
/// downstream, which are two orders of magnitude slower on x86.
pub const EXP_FLOOR: f64 = -30.0;

/// The float type an op runs in (f32 to train, f64 to check gradients).
pub trait Scalar:
    Copy
    + Default
    + Debug
    + Send
    + Sync
    + 'static
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + Sum
{
    /// Convert from f64 (constants, data).
    fn from_f64(x: f64) -> Self;
    /// Convert to f64 (metrics, checks).
    fn to_f64(self) -> f64;
    /// e^x.
    fn exp(self) -> Self;
    /// ln x.
    fn ln(self) -> Self;
    /// √x.
    fn sqrt(self) -> Self;
    /// tanh x.
    fn tanh(self) -> Self;
    /// floor x.
    fn floor(self) -> Self;
    /// `C (m×n) = [C +] op(A) · op(B)`, all row-major; `ta`: A is stored `k×m`,
    /// `tb`: B is stored `n×k`.
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        c: &mut [Self],
        accumulate: bool,
        a: &[Self],
        ta: bool,
        b: &[Self],
        tb: bool,
        m: usize,
        n: usize,
        k: usize,
        par: Par,
    ) {
        let (lda, ldb) = (if ta { m } else { k }, if tb { k } else { n });
        Self::gemm_strided(c, accumulate, a, lda, ta, b, ldb, tb, m, n, k, par);
    }
    /// [`Scalar::gemm`] with A's and B's stored rows `lda`, `ldb` elements apart
    /// (may be less than the row length: overlapping rows are how a convolution
    /// reads an implicit im2col view of a padded image).
    #[allow(clippy::too_many_arguments)]
    fn gemm_strided(
        c: &mut [Self],
        accumulate: bool,
        a: &[Self],
        lda: usize,
        ta: bool,
        b: &[Self],
        ldb: usize,
        tb: bool,
        m: usize,
        n: usize,
        k: usize,
        par: Par,
    );
    /// Zero.
    fn zero() -> Self {
        Self::from_f64(0.0)
    }
    /// One.
    fn one() -> Self {
        Self::from_f64(1.0)
    }
    /// The larger of two values.
    fn max(self, o: Self) -> Self {
        if o > self {
            o
        } else {
            self
        }
    }
}

macro_rules! impl_scalar {
    ($t:ty) => {
        impl Scalar for $t {
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            fn tanh(self) -> Self {
                <$t>::tanh(self)
            }
            fn floor(self) -> Self {
                <$t>::floor(self)
            }
            fn gemm_strided(
                c: &mut [Self],
                accumulate: bool,
                a: &[Self],
                lda: usize,
                ta: bool,
                b: &[Self],
                ldb: usize,
                tb: bool,
                m: usize,
                n: usize,
                k: usize,
                par: Par,
            ) {
                if m == 0 || n == 0 {
                    return;
                }
                let c = &mut c[..m * n];
                if k == 0 {
                    if !accumulate {
                        c.iter_mut().for_each(|x| *x = 0.0);
                    }
                    return;
                }
                let (ar, ac) = if ta { (k, m) } else { (m, k) };
                let a = &a[..(ar - 1) * lda + ac];
                let am = MatRef::from_row_major_slice_with_stride(a, ar, ac, lda);
                let am = if ta { am.transpose() } else { am };
                let (br, bc) = if tb { (n, k) } else { (k, n) };
                let b = &b[..(br - 1) * ldb + bc];
                let bm = MatRef::from_row_major_slice_with_stride(b, br, bc, ldb);
                let bm = if tb { bm.transpose() } else { bm };
                let cm = MatMut::from_row_major_slice_mut(c, m, n);
                let acc = if accumulate {
                    Accum::Add
                } else {
                    Accum::Replace
                };
                matmul(cm, acc, am, bm, 1.0, par);
                clear_upper_simd_state();
            }
        }
    };
}
/// Leave the AVX upper register state clean after faer's AVX-512 kernels.
///
/// Measured: without it every later non-VEX (SSE) instruction of this crate's
/// scalar loops paid the AVX→SSE transition penalty (libm `expf` went from 5 ns
/// to ~200 ns per call), which made the whole trainer ~3× slower.
#[inline]
#[allow(unsafe_code)] // the crate's one unsafe block; see the SAFETY note below
fn clear_upper_simd_state() {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: `vzeroupper` only zeroes the upper halves of the vector
            // registers, which no live value occupies between function calls;
            // the CPU supports AVX (checked above).
            unsafe { std::arch::x86_64::_mm256_zeroupper() }
        }
    }
}

impl_scalar!(f32);
impl_scalar!(f64);

/// Sum of the rows of `x` (`rows × n`) added into `out` (bias gradients).
pub fn add_row_sums<S: Scalar>(x: &[S], n: usize, out: &mut [S]) {
    for row in x.chunks_exact(n) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// Add `b` to every row of `x` (`rows × b.len()`).
pub fn add_bias<S: Scalar>(x: &mut [S], b: &[S]) {
    for row in x.chunks_exact_mut(b.len()) {
        for (o, &v) in row.iter_mut().zip(b) {
            *o += v;
        }
    }
}

/// Run `run(part_ws, f0, n, out_part, par)` over the frames `0..nf`, split into
/// contiguous parts when `par` is `Par::Rayon(k)`: `k` parts (at most one per
/// frame), each sequential on its own thread with its own workspace
/// `parts[p]` (grown on first use and then reused, so repeated calls do not
/// allocate). `out` (`nf × frame_len`) is split along with the frames. With one
/// part `run` gets the caller's `par`. Returns the number of parts used; the
/// split depends only on `nf` and the thread count.
pub fn split_frames<S: Scalar, P: Default + Send>(
    nf: usize,
    par: Par,
    out: Option<(&mut [S], usize)>,
    parts: &mut Vec<P>,
    run: impl Fn(&mut P, usize, usize, Option<&mut [S]>, Par) + Sync,
) -> usize {
    use rayon::prelude::*;
    let k = match par {
        Par::Rayon(k) => k.get().min(nf),
        _ => 1,
    };
    let per = nf.div_ceil(k.max(1)).max(1);
    let np = nf.div_ceil(per).max(1);
    if parts.len() < np {
        parts.resize_with(np, P::default);
    }
    if np == 1 {
        run(
            &mut parts[0],
            0,
            nf,
            out.map(|(o, len)| &mut o[..nf * len]),
            par,
        );
        return 1;
    }
    let part = |(p, (ws, o)): (usize, (&mut P, Option<&mut [S]>))| {
        let f0 = p * per;
        run(ws, f0, per.min(nf - f0), o, Par::Seq);
    };
    match out {
        Some((o, len)) => parts[..np]
            .par_iter_mut()
            .zip(o[..nf * len].par_chunks_mut(per * len))
            .map(|(w, o)| (w, Some(o)))
            .enumerate()
            .for_each(part),
        None => parts[..np]
            .par_iter_mut()
            .map(|w| (w, None))
            .enumerate()
            .for_each(part),
    }
    np
}

/// A per-part workspace of [`backward_split`]: holds the part's weight-gradient partial.
pub trait GradPart<S>: Default + Send {
    /// The part's weight-gradient partial (resized and zeroed by [`backward_split`]).
    fn partial(&mut self) -> &mut Vec<S>;
}

/// Frame-split backward of a weighted op: [`split_frames`] with `run` adding
/// the part's weight-gradient partial into `part_ws.partial()` (zeroed here
/// first, `sum.len()` long), then `sum = Σ partials` in part order — so the
/// result is a function of the thread count only, never of scheduling.
pub fn backward_split<S: Scalar, P: GradPart<S>>(
    nf: usize,
    par: Par,
    dx: Option<(&mut [S], usize)>,
    parts: &mut Vec<P>,
    run: impl Fn(&mut P, usize, usize, Option<&mut [S]>, Par) + Sync,
    sum: &mut [S],
) {
    let n = sum.len();
    let np = split_frames(nf, par, dx, parts, |ws, f0, nfp, o, par| {
        let d = ws.partial();
        if d.len() < n {
            d.resize(n, S::zero());
        }
        d[..n].iter_mut().for_each(|v| *v = S::zero());
        run(ws, f0, nfp, o, par)
    });
    sum.copy_from_slice(&parts[0].partial()[..n]);
    for ws in &mut parts[1..np] {
        for (a, &b) in sum.iter_mut().zip(&ws.partial()[..n]) {
            *a += b;
        }
    }
}

/// Deterministic test inputs in `[-0.5, 0.5)`, different per `seed`, for the
/// direct-loop comparisons of the convolution tests.
#[cfg(test)]
fn test_values(n: usize, seed: usize) -> Vec<f64> {
    (0..n)
        .map(|i| ((i * 7919 + seed * 104_729) % 1009) as f64 / 1009.0 - 0.5)
        .collect()
}
