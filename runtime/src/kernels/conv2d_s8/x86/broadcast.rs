//! One output row of the host's 3×3 conv by broadcasting (AVX2): per tap and
//! group of four input channels, the four int16 inputs of a pixel are
//! broadcast (`VPBROADCASTQ`) and multiplied by a packed weight vector of four
//! output channels × those four inputs (`VPMADDWD`); a block of `P` pixels ×
//! `4·V` output channels keeps its sums in registers, so every weight load
//! serves `P` pixels and nothing is summed across lanes until the block ends
//! (one `VPHADDD` per eight outputs). The epilogue ([`Finish8`]) runs on the
//! sums in registers and eight outputs (int8, or int16 for the BU logits)
//! leave as one 8- or 16-byte store.
//!
//! The sums are exact: products `(q_x − z_x)·w` are at most 255·128 in
//! magnitude and the window's sum fits i32 (module docs of `conv2d_s8`), so
//! any order of additions gives the portable kernel's integer sum, and
//! [`Finish8`] is `finish` exactly; hence its bits.

use crate::fixed::fast::x86::{finish8_v, Finish8};
use crate::fixed::ConvOut;
use core::arch::x86_64::{
    __m128i, __m256i, _mm256_add_epi32, _mm256_castsi256_si128, _mm256_extracti128_si256,
    _mm256_hadd_epi32, _mm256_loadu_si256, _mm256_madd_epi16, _mm256_packs_epi16,
    _mm256_packs_epi32, _mm256_permute4x64_epi64, _mm256_set1_epi64x, _mm256_setzero_si256,
    _mm_cvtsi128_si32, _mm_storel_epi64, _mm_storeu_si128, _mm_unpacklo_epi32, _mm_unpacklo_epi64,
};

/// Shape of one output row.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RowGeom {
    /// Input channels padded with zeros to a multiple of 4.
    pub cp: usize,
    /// 1 or 2.
    pub stride: usize,
    /// Output pixels in the row.
    pub ow: usize,
    /// Output channels: 4, or a multiple of 8.
    pub oc: usize,
}

/// Largest sizes the kernel accepts (far above the model's; they only keep
/// the index arithmetic from overflowing).
const MAX_DIM: usize = 1 << 12;

impl RowGeom {
    fn ok(&self) -> bool {
        self.cp > 0
            && self.cp.is_multiple_of(4)
            && self.cp <= MAX_DIM
            && (self.stride == 1 || self.stride == 2)
            && self.ow > 0
            && self.ow <= MAX_DIM
            && (self.oc == 4 || (self.oc > 0 && self.oc.is_multiple_of(8) && self.oc <= MAX_DIM))
    }

    /// int16 values each window row must hold: the padded pixels of the row
    /// the output row reads.
    fn row_len(&self) -> usize {
        ((self.ow - 1) * self.stride + 3) * self.cp
    }

    /// [`Finish8`]s the row needs: one per 8 channels (for `oc = 4`, one for
    /// two pixels × four channels).
    fn fins(&self) -> usize {
        self.oc.div_ceil(8)
    }
}

/// Length of the packed weights of [`pack_weights`] (`None` if the shape is
/// not one [`conv_row`] takes).
pub(crate) fn packed_len(cp: usize, oc: usize) -> Option<usize> {
    let g = RowGeom {
        cp,
        stride: 1,
        ow: 1,
        oc,
    };
    g.ok().then(|| oc * 9 * cp)
}

/// Blocks of output channels: `(first channel, V)` with `4·V` channels each;
/// 16 at a time, then 8, or the one block of 4.
fn block_of(oc: usize, o0: usize) -> usize {
    match oc - o0 {
        4 => 1,
        8..=15 => 2,
        _ => 4,
    }
}

/// The output channel of lane pair `m` (0–3) of vector `v` in a block of `V`
/// vectors: for `V = 1` the pairs are the four channels in order; else the
/// vectors `2u`, `2u + 1` hold channels `8u + {0, 1, 4, 5}` and
/// `8u + {2, 3, 6, 7}`, which is the order `VPHADDD` of the two restores.
fn lane_channel(nv: usize, v: usize, m: usize) -> usize {
    if nv == 1 {
        m
    } else {
        8 * (v / 2) + (m / 2) * 4 + 2 * (v % 2) + m % 2
    }
}

/// Pack OHWI int8 weights (`oc` rows of `9·c`) for [`conv_row`]: per block of
/// channels, per tap, per group of four input channels, `V` vectors of eight
/// i32 lanes, lane `L` = the pair of inputs `4q + 2(L mod 2) + {0, 1}` of
/// channel [`lane_channel`]`(V, v, L / 2)`; inputs `≥ c` are zeros. `false`
/// (nothing useful written) if the lengths do not match.
pub(crate) fn pack_weights(
    weights: &[i8],
    c: usize,
    cp: usize,
    oc: usize,
    out: &mut [i16],
) -> bool {
    if c == 0 || c > cp || packed_len(cp, oc) != Some(out.len()) || weights.len() != oc * 9 * c {
        return false;
    }
    // Lanes 2m, 2m + 1 of a vector are one channel's four inputs 4q..4q + 4
    // in order: the packing copies runs of four (zeros past `c`).
    let mut dst = out.chunks_exact_mut(4);
    let mut o0 = 0;
    while o0 < oc {
        let nv = block_of(oc, o0);
        for t in 0..9 {
            for q in 0..cp / 4 {
                for v in 0..nv {
                    for m in 0..4 {
                        let o = o0 + lane_channel(nv, v, m);
                        let at = (o * 9 + t) * c + 4 * q;
                        let src = weights.get(at..at + c.saturating_sub(4 * q).min(4));
                        if let Some(d) = dst.next() {
                            d.fill(0);
                            for (d, &w) in d.iter_mut().zip(src.unwrap_or(&[])) {
                                *d = w as i16;
                            }
                        }
                    }
                }
            }
        }
        o0 += 4 * nv;
    }
    true
}

/// One output row: `rows[ky]` the padded, widened input row `oy·s + ky`
/// (pixel `x` at `x·cp`, padding pixel 0 included), `ws` from
/// [`pack_weights`], `fin[g]` the epilogue of channels `8g..8g + 8` (for
/// `oc = 4`: channels `0, 1, 2, 3, 0, 1, 2, 3`, two pixels), `out` the row's
/// `ow·oc` outputs (HWC). `false` (nothing written) if a length does not
/// fit the shape; a [`Finish8`] exists only where AVX2 runs, so that is
/// proven by `fin` being long enough.
pub(crate) fn conv_row<T: ConvOut>(
    rows: [&[i16]; 3],
    g: RowGeom,
    ws: &[i16],
    fin: &[Finish8<T>],
    out: &mut [T],
) -> bool {
    if !g.ok()
        || rows.iter().any(|r| r.len() < g.row_len())
        || packed_len(g.cp, g.oc).is_none_or(|n| ws.len() < n)
        || fin.len() < g.fins()
        || out.len() != g.ow * g.oc
    {
        return false;
    }
    // SAFETY: a `Finish8` exists (`fin` is not empty: `fins() ≥ 1`), and
    // `Finish8::new` makes one only where the CPU and OS run AVX2. Every read
    // and write of `conv_row_avx2` stays in the lengths checked just above
    // (its comments say which).
    unsafe {
        conv_row_avx2(
            rows.map(<[i16]>::as_ptr),
            g,
            ws.as_ptr(),
            fin,
            out.as_mut_ptr(),
        )
    };
    true
}

/// # Safety
/// AVX2 runs; `g.ok()`; each `rows[ky]` has `g.row_len()` readable values,
/// `ws` `packed_len` values, `fin` at least `g.fins()` entries, `out`
/// `ow·oc` writable values.
#[target_feature(enable = "avx2")]
unsafe fn conv_row_avx2<T: ConvOut>(
    rows: [*const i16; 3],
    g: RowGeom,
    ws: *const i16,
    fin: &[Finish8<T>],
    out: *mut T,
) {
    let (cp, ow, oc) = (g.cp, g.ow, g.oc);
    let step = g.stride * cp;
    let mut o0 = 0;
    let mut wb = ws;
    while o0 < oc {
        let nv = block_of(oc, o0);
        let mut x0 = 0;
        while x0 < ow {
            // SAFETY (all three arms): pixels ≤ ow − 1 read values up to
            // `(ow − 1)·step + 3·cp = row_len` of each row; the block's
            // weights are `9·cp·4·nv` values from `wb`, inside `ws` (the
            // blocks' sizes add up to `packed_len`); stores go to pixels
            // `< ow`, channels `< oc` (see `store8`/`store4`).
            unsafe {
                match nv {
                    1 => {
                        const P: usize = 8;
                        let acc = block::<P, 1>(rows, cp, wb, x0, ow, step);
                        let f = fin.first();
                        for i in 0..P / 2 {
                            let x = x0 + 2 * i;
                            if x >= ow {
                                break;
                            }
                            // [p0: c0, c1 | p1: c0, c1 | p0: c2, c3 | p1: c2, c3]
                            // → [p0: c0–c3 | p1: c0–c3].
                            let r = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_hadd_epi32(
                                acc[2 * i][0],
                                acc[2 * i + 1][0],
                            ));
                            if let Some(f) = f {
                                let dst = out.add(x * 4);
                                if x + 1 < ow {
                                    store8(f, r, dst);
                                } else {
                                    store4(f, r, dst);
                                }
                            }
                        }
                        x0 += P;
                    }
                    2 => {
                        const P: usize = 4;
                        let acc = block::<P, 2>(rows, cp, wb, x0, ow, step);
                        for (j, a) in acc.iter().enumerate() {
                            if x0 + j < ow {
                                let r = _mm256_hadd_epi32(a[0], a[1]);
                                if let Some(f) = fin.get(o0 / 8) {
                                    store8(f, r, out.add((x0 + j) * oc + o0));
                                }
                            }
                        }
                        x0 += P;
                    }
                    _ => {
                        const P: usize = 2;
                        let acc = block::<P, 4>(rows, cp, wb, x0, ow, step);
                        for (j, a) in acc.iter().enumerate() {
                            if x0 + j < ow {
                                let dst = out.add((x0 + j) * oc + o0);
                                if let Some(f) = fin.get(o0 / 8) {
                                    store8(f, _mm256_hadd_epi32(a[0], a[1]), dst);
                                }
                                if let Some(f) = fin.get(o0 / 8 + 1) {
                                    store8(f, _mm256_hadd_epi32(a[2], a[3]), dst.add(8));
                                }
                            }
                        }
                        x0 += P;
                    }
                }
            }
        }
        // SAFETY: stays within (or one past the end of) `ws`, as above.
        wb = unsafe { wb.add(9 * cp * 4 * nv) };
        o0 += 4 * nv;
    }
}

/// The sums of `P` pixels `x0 + j` × `4·V` channels (lane pairs unsummed)
/// over the 3×3 window. Pixels past the row's last repeat it (computed, not
/// stored), so reads stay within the row.
///
/// # Safety
/// AVX2 runs; every row holds `(ow − 1)·step + 3·cp` values; `w` holds
/// `9·cp·4·V` values.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn block<const P: usize, const V: usize>(
    rows: [*const i16; 3],
    cp: usize,
    w: *const i16,
    x0: usize,
    ow: usize,
    step: usize,
) -> [[__m256i; V]; P] {
    let mut acc = [[_mm256_setzero_si256(); V]; P];
    let mut off = [0usize; P];
    for (j, o) in off.iter_mut().enumerate() {
        *o = (x0 + j).min(ow - 1) * step;
    }
    let mut wp = w;
    for row in rows {
        for kx in 0..3 {
            let mut xp = [row; P];
            for (x, o) in xp.iter_mut().zip(off) {
                // SAFETY: offset `off + kx·cp < off + 3·cp`, inside the row.
                *x = unsafe { row.add(o + kx * cp) };
            }
            for _ in 0..cp / 4 {
                let mut wv = [_mm256_setzero_si256(); V];
                for (v, wv) in wv.iter_mut().enumerate() {
                    // SAFETY: `9·cp/4` steps of `16·V` values: inside `w`.
                    *wv = unsafe { _mm256_loadu_si256(wp.add(16 * v).cast()) };
                }
                // SAFETY: as above.
                wp = unsafe { wp.add(16 * V) };
                for (a, x) in acc.iter_mut().zip(xp.iter_mut()) {
                    // SAFETY: four values at `off + kx·cp + 4q`, q < cp/4:
                    // inside the row; unaligned read.
                    let xv = _mm256_set1_epi64x(unsafe { x.cast::<i64>().read_unaligned() });
                    // SAFETY: advances within the row (or one past the tap).
                    *x = unsafe { x.add(4) };
                    for (a, wv) in a.iter_mut().zip(wv) {
                        *a = _mm256_add_epi32(*a, _mm256_madd_epi16(xv, wv));
                    }
                }
            }
        }
    }
    acc
}

/// Epilogue of eight sums, then the eight outputs to `dst`.
///
/// # Safety
/// AVX2 runs; `dst` has 8 writable values.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn store8<T: ConvOut>(f: &Finish8<T>, sums: __m256i, dst: *mut T) {
    let y = finish8_v(f, sums);
    if size_of::<T>() == 1 {
        // SAFETY: 8 writable bytes (the caller's contract); no alignment needed.
        unsafe { _mm_storel_epi64(dst.cast::<__m128i>(), pack8(y)) };
    } else {
        // SAFETY: 8 writable halfwords = 16 bytes; unaligned store.
        unsafe { _mm_storeu_si128(dst.cast::<__m128i>(), pack16(y)) };
    }
}

/// [`store8`] of the first four outputs only (an odd row's last pixel).
///
/// # Safety
/// AVX2 runs; `dst` has 4 writable values.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn store4<T: ConvOut>(f: &Finish8<T>, sums: __m256i, dst: *mut T) {
    let y = finish8_v(f, sums);
    if size_of::<T>() == 1 {
        // SAFETY: 4 writable bytes (the caller's contract); unaligned write.
        unsafe {
            dst.cast::<i32>()
                .write_unaligned(_mm_cvtsi128_si32(pack8(y)))
        };
    } else {
        // SAFETY: 4 writable halfwords = 8 bytes; no alignment needed.
        unsafe { _mm_storel_epi64(dst.cast::<__m128i>(), pack16(y)) };
    }
}

/// Eight i32 already in `[-32768, 32767]` → eight halfwords.
#[target_feature(enable = "avx2")]
#[inline]
fn pack16(y: __m256i) -> __m128i {
    // Per 128-bit half: [y0..y3, y0..y3] (then y4..y7); the low 64 bits of each.
    let h = _mm256_packs_epi32(y, y);
    _mm_unpacklo_epi64(_mm256_castsi256_si128(h), _mm256_extracti128_si256::<1>(h))
}

/// Eight i32 already in `[-128, 127]` → eight bytes in the low half.
#[target_feature(enable = "avx2")]
#[inline]
fn pack8(y: __m256i) -> __m128i {
    // Per 128-bit half: [y0..y3] (then [y4..y7]) in the low four bytes.
    let b = _mm256_packs_epi16(_mm256_packs_epi32(y, y), _mm256_setzero_si256());
    _mm_unpacklo_epi32(_mm256_castsi256_si128(b), _mm256_extracti128_si256::<1>(b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixed::Requant;
    extern crate std;
    use std::vec::Vec;

    /// Lengths that do not fit the shape are refused (nothing written, no
    /// panic): short rows, short weights, too few epilogues, a wrong output
    /// length, shapes the kernel does not take.
    #[test]
    fn conv_row_and_packing_refuse_what_does_not_fit() {
        let Some(f) = Finish8::new([0; 8], [Requant::from_f64(0.01).unwrap(); 8], None, 0) else {
            std::println!("no AVX2 on this CPU: the broadcast path is not used here");
            return;
        };
        let g = RowGeom {
            cp: 8,
            stride: 2,
            ow: 5,
            oc: 16,
        };
        let row: Vec<i16> = std::vec![1; g.row_len()];
        let ws: Vec<i16> = std::vec![1; packed_len(8, 16).unwrap()];
        let mut out = std::vec![7i8; 5 * 16];
        let r = &row[..];
        assert!(conv_row([r, r, r], g, &ws, &[f, f], &mut out));
        let short = &row[..g.row_len() - 1];
        // (row 1, weights, epilogues, output length, shape)
        type Case<'a> = (&'a [i16], &'a [i16], usize, usize, RowGeom);
        let bad: [Case; 6] = [
            (short, &ws, 2, 80, g),
            (r, &ws[1..], 2, 80, g),
            (r, &ws, 1, 80, g),
            (r, &ws, 2, 79, g),
            (r, &ws, 2, 5 * 12, RowGeom { oc: 12, ..g }),
            (r, &ws, 2, 80, RowGeom { cp: 6, ..g }),
        ];
        for (i, (row, ws, nf, n, g)) in bad.into_iter().enumerate() {
            let mut out = std::vec![7i8; n];
            assert!(
                !conv_row([r, row, r], g, ws, &[f, f][..nf], &mut out),
                "case {i}"
            );
            assert!(out.iter().all(|&v| v == 7), "case {i}: nothing written");
        }
        let w = std::vec![1i8; 16 * 9 * 5];
        let mut packed = std::vec![0i16; packed_len(8, 16).unwrap()];
        assert!(pack_weights(&w, 5, 8, 16, &mut packed));
        assert!(!pack_weights(&w[1..], 5, 8, 16, &mut packed));
        assert!(!pack_weights(&w, 5, 8, 16, &mut packed[1..]));
        assert!(!pack_weights(&w, 9, 8, 16, &mut packed));
        assert!(packed_len(8, 12).is_none() && packed_len(6, 16).is_none());
    }
}
