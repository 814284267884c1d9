//! The CNN (model.md §1): the shared trunk and the TD head. The BU head runs
//! in channel groups inside the BU branch (`attend`), so `f_BU` is never whole.

use super::plan::{Conv, Plan};
use super::{ActData, Part, Probe, Tally};
use crate::blob::Act;
use crate::kernels::conv2d_s8::{conv2d_3x3_s8, ConvOut};

/// Run one planned convolution from `input` into the front of `output`;
/// returns the output length. Buffers shorter than the shape (which
/// `Plan::new` never allows) are the kernel's refusal: counted, nothing run,
/// 0 returned, so no slice can fail.
pub(super) fn conv<T: ConvOut>(c: &Conv, input: &[i8], output: &mut [T], t: &mut Tally) -> usize {
    let n = c.p.output_len();
    let input = input.get(..c.p.input_len()).unwrap_or_default();
    let output = output.get_mut(..n).unwrap_or_default();
    t.ran(conv2d_3x3_s8(&c.p, input, c.w, c.b, c.rq, output).map(|()| n))
}

/// Image → region A (int8, `q = v − 128`), trunk 1 A → B, trunk 2 B → A,
/// TD head A → B. Leaves trunk 2's output in A and `f_TD` in B.
pub(super) fn trunk_and_td_head<P: Probe>(
    plan: &Plan,
    image: &[u8],
    a: &mut [u8],
    b: &mut [u8],
    t: &mut Tally,
    probe: &mut P,
) {
    let n = plan.frame_len;
    let a8: &mut [i8] = bytemuck::cast_slice_mut(a);
    let b8: &mut [i8] = bytemuck::cast_slice_mut(b);
    {
        // Plan sizes the regions; a region too short would read as empty.
        let x = a8.get_mut(..n).unwrap_or_default();
        // The image's zero point is −128 (Plan checks it): q = v − 128 exactly.
        for (q, &v) in x.iter_mut().zip(image) {
            *q = (v ^ 0x80) as i8;
        }
        probe.act(Act::Image, Part::whole(n), ActData::I8(x));
    }
    let k = conv(&plan.trunk1, a8, b8, t);
    let out = b8.get(..k).unwrap_or_default();
    probe.act(Act::Trunk1, Part::whole(k), ActData::I8(out));
    let k = conv(&plan.trunk2, b8, a8, t);
    let out = a8.get(..k).unwrap_or_default();
    probe.act(Act::Trunk2, Part::whole(k), ActData::I8(out));
    let k = conv(&plan.td_head, a8, b8, t);
    let out = b8.get(..k).unwrap_or_default();
    probe.act(Act::TdFeat, Part::whole(k), ActData::I8(out));
}
