//! What a run shows besides its loss: the attention metrics against the cube
//! pixel (Table I's, and the TD map's entropy), and the last tick's views for
//! the closed loop (points, BU maps, the query–pseudo-query cosines of Fig. 3).
use super::Dims;
use crate::api::{AttnMetrics, TickView};
use crate::ops::spatial_softmax;
use crate::ops::Scalar;

/// What the last tick's view reads (all frames).
pub(super) struct Shown<'a, S> {
    pub(super) jhat: &'a [S],
    pub(super) pttd: &'a [S],
    pub(super) ptbu: &'a [S],
    pub(super) mbu: &'a [S],
    pub(super) qa: &'a [S],
    pub(super) qbu: &'a [S],
}

/// The views of the last tick's last frame (closed loop runs `B = T = 1`).
pub(super) fn last_tick<S: Scalar>(dm: &Dims, s: &Shown<S>) -> TickView {
    let (ntd, nbu, nj, d, hw) = (dm.ntd, dm.nbu, dm.nj, dm.d, dm.hw);
    let fl = (dm.t - 1) * dm.b;
    let f32s = |v: &[S]| v.iter().map(|x| x.to_f64() as f32).collect::<Vec<f32>>();
    let points = |pts: &[S], k: usize| {
        (0..k)
            .map(|i| {
                [
                    pts[fl * 2 * k + 2 * i].to_f64() as f32,
                    pts[fl * 2 * k + 2 * i + 1].to_f64() as f32,
                ]
            })
            .collect()
    };
    TickView {
        joints_next: f32s(&s.jhat[fl * nj..(fl + 1) * nj]),
        td_points: points(s.pttd, ntd),
        bu_points: if dm.bu {
            points(s.ptbu, nbu)
        } else {
            Vec::new()
        },
        bu_maps: if dm.bu {
            f32s(&s.mbu[fl * nbu * hw..(fl + 1) * nbu * hw])
        } else {
            Vec::new()
        },
        query_bu_cos: if dm.bu {
            query_bu_cos(
                &s.qa[fl * ntd * d..(fl + 1) * ntd * d],
                &s.qbu[fl * nbu * d..(fl + 1) * nbu * d],
                d,
            )
        } else {
            Vec::new()
        },
    }
}

/// Mean cosine similarity of each amalgamated query with the BU pseudo-queries (Fig. 3).
fn query_bu_cos<S: Scalar>(qa: &[S], qbu: &[S], d: usize) -> Vec<f32> {
    let mut out = Vec::new();
    query_bu_cos_into(qa, qbu, d, &mut out);
    out
}

/// [`query_bu_cos`] into `out` (cleared), so the closed-loop step reuses its buffer.
pub(super) fn query_bu_cos_into<S: Scalar>(qa: &[S], qbu: &[S], d: usize, out: &mut Vec<f32>) {
    out.clear();
    let norm = |v: &[S]| {
        v.iter()
            .map(|x| x.to_f64() * x.to_f64())
            .sum::<f64>()
            .sqrt()
            .max(1e-12)
    };
    out.extend(qa.chunks_exact(d).map(|q| {
        let nq = norm(q);
        let s: f64 = qbu
            .chunks_exact(d)
            .map(|u| {
                q.iter()
                    .zip(u)
                    .map(|(a, b)| a.to_f64() * b.to_f64())
                    .sum::<f64>()
                    / (nq * norm(u))
            })
            .sum();
        (s / (qbu.len() / d).max(1) as f64) as f32
    }));
}

/// The one distance from an attention point to a pixel (the judge's).
pub use a3rnn_loop::judge::point_px_dist;

/// TD/BU attention metrics against the cube pixel (frames with a NaN cube pixel skipped).
pub(super) fn metrics<S: Scalar>(
    dm: &Dims,
    pttd: &[S],
    ptbu: &[S],
    atd: &[S],
    cube: &[[f32; 2]],
) -> AttnMetrics {
    let point = |pts: &[S], i: usize| [pts[i].to_f64() as f32, pts[i + 1].to_f64() as f32];
    let (mut dist, mut within, mut cnt, mut ticks, mut bu_d, mut bu_cnt) =
        (0.0f64, 0.0f64, 0usize, 0usize, 0.0f64, 0usize);
    for (f, c) in cube.iter().enumerate().take(dm.n) {
        if !c[0].is_finite() {
            continue;
        }
        let mut nearest = f64::INFINITY;
        for k in 0..dm.ntd {
            let e = point_px_dist(point(pttd, f * 2 * dm.ntd + 2 * k), *c);
            dist += e;
            nearest = nearest.min(e);
            cnt += 1;
        }
        // The metric: a tick counts when any of its TD points is on the cube.
        within += (nearest <= 3.0) as u8 as f64;
        ticks += 1;
        if dm.bu {
            let m = (0..dm.nbu)
                .map(|k| point_px_dist(point(ptbu, f * 2 * dm.nbu + 2 * k), *c))
                .fold(f64::INFINITY, f64::min);
            bu_d += m;
            bu_cnt += 1;
        }
    }
    let c = cnt.max(1) as f64;
    AttnMetrics {
        td_px_dist: (dist / c) as f32,
        td_within_3px: (within / ticks.max(1) as f64) as f32,
        td_entropy: spatial_softmax::mean_entropy(atd, dm.hw) as f32,
        bu_px_dist: (bu_d / bu_cnt.max(1) as f64) as f32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use a3rnn_runtime::config::Fusion;

    #[test]
    fn a_tick_counts_as_on_the_cube_when_any_td_point_is_within_3_px() {
        let dm = Dims {
            b: 1,
            t: 2,
            n: 2,
            img: 64,
            feat: 32,
            hw: 4,
            t1: 1,
            t2: 1,
            nbu: 0,
            d: 1,
            ntd: 2,
            heads: 1,
            ffn: 1,
            qh: 1,
            h: 1,
            hs: 1,
            nj: 1,
            bu: false,
            fusion: Fusion::Transformer,
        };
        // The cube at image px (31.5, 31.5) = feature coordinate 0.5.
        let cube = [[31.5, 31.5]; 2];
        // Tick 0: one point on the cube, one 31 px away; tick 1: both far.
        let pttd = [0.5, 0.5, 0.0, 0.5, 0.0, 0.5, 1.0, 0.5];
        let atd = [0.25f64; 16];
        let m = metrics(&dm, &pttd, &[], &atd, &cube);
        assert_eq!(m.td_within_3px, 0.5);
        assert!((m.td_px_dist - (0.0 + 31.0 + 31.0 + 31.0) / 4.0).abs() < 1e-4);
    }
}
