//! The portable [`conv2d_3x3_s8`](super::conv2d_3x3_s8): the reference the
//! DSP and x86 paths are tested against bit for bit, and the path of every
//! target without one (module docs of `conv2d_s8` for the contract).

use super::{check, finish, Conv2dS8Params, ConvOut};
use crate::fixed::{Requant, RequantRows};
use crate::kernels::ShapeError;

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

/// The portable kernel: the reference the DSP path is tested against, and the
/// host's path. Same contract as [`conv2d_3x3_s8`](super::conv2d_3x3_s8).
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
