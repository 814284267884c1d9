//! Gradient checks: every op's backward and the whole model's BPTT against
//! central finite differences in f64 (the same generic code the f32 trainer runs).
//!
//! Each check contracts the op's output with a fixed random tensor `r`
//! (`L = Σ r ⊙ y`), so one backward with `dy = r` gives the full input gradient.
use super::api::{Batch, Trainable};
use super::model::{self, term, A3Model, BatchData, RunOpts, N_TERMS};
use super::ops::activations as act;
use super::ops::bilinear::{self, Border, MapDims};
use super::ops::conv2d::{self, ConvGeom, ConvWs};
use super::ops::conv_transpose::{self, ConvTGeom, ConvTWs};
use super::ops::mha::{self, MhaDims};
use super::ops::spatial_softmax::{self, Scores};
use super::ops::{attention_pool, heatmap, layernorm, linear, losses, lstm};
use a3rnn_data::dataset::compute_bounds;
use a3rnn_runtime::config::{ModelConfig, Variant};
use faer::Par;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

fn rnd(rng: &mut StdRng, n: usize, s: f64) -> Vec<f64> {
    (0..n).map(|_| rng.gen_range(-s..s)).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Compare analytic and central-difference gradients of `f` at `x` entry by entry.
fn assert_grad(name: &str, x: &[f64], analytic: &[f64], f: &dyn Fn(&[f64]) -> f64) {
    assert_eq!(x.len(), analytic.len(), "{name}: gradient length");
    let eps = 1e-6;
    let mut worst = 0.0f64;
    let mut norm = 0.0f64;
    for i in 0..x.len() {
        let mut xp = x.to_vec();
        xp[i] += eps;
        let mut xm = x.to_vec();
        xm[i] -= eps;
        let num = (f(&xp) - f(&xm)) / (2.0 * eps);
        let a = analytic[i];
        let err = (a - num).abs() / (1e-6 + a.abs().max(num.abs()));
        assert!(
            (a - num).abs() < 1e-7 || err < 1e-4,
            "{name}[{i}]: analytic {a:e} vs numeric {num:e}"
        );
        worst = worst.max(err);
        norm += num * num;
    }
    assert!(
        norm > 0.0,
        "{name}: gradient is identically zero, the check would be vacuous"
    );
    let _ = worst;
}

#[test]
fn conv2d_backward_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(1);
    for (s, p) in [(2, 1), (1, 1)] {
        let g = ConvGeom::new(6, 5, 3, 4, 3, s, p);
        let nf = 2;
        let x = rnd(&mut rng, nf * g.in_len(), 1.0);
        let w = rnd(&mut rng, g.cout * g.cin * 9, 1.0);
        let b = rnd(&mut rng, g.cout, 1.0);
        let r = rnd(&mut rng, nf * g.out_len(), 1.0);
        let fwd = |x: &[f64], w: &[f64], b: &[f64]| {
            let mut y = vec![0.0; nf * g.out_len()];
            conv2d::forward(&g, x, nf, w, b, &mut y, &mut ConvWs::default(), Par::Seq);
            dot(&y, &r)
        };
        let (mut dx, mut dw, mut db) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
        conv2d::backward(
            &g,
            &x,
            nf,
            &w,
            &r,
            Some(&mut dx),
            &mut dw,
            &mut db,
            &mut ConvWs::default(),
            Par::Seq,
        );
        assert_grad("conv.x", &x, &dx, &|v| fwd(v, &w, &b));
        assert_grad("conv.w", &w, &dw, &|v| fwd(&x, v, &b));
        assert_grad("conv.b", &b, &db, &|v| fwd(&x, &w, v));
    }
}

#[test]
fn conv_transpose_backward_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(2);
    let g = ConvTGeom::new(3, 4, 3, 2, 4, 2, 1);
    assert_eq!(
        (g.conv.h, g.conv.w),
        (6, 8),
        "4×4, stride 2, pad 1 doubles the side"
    );
    let nf = 2;
    let x = rnd(&mut rng, nf * g.in_len(), 1.0);
    let w = rnd(&mut rng, g.in_ch() * g.out_ch() * 16, 1.0);
    let b = rnd(&mut rng, g.out_ch(), 1.0);
    let r = rnd(&mut rng, nf * g.out_len(), 1.0);
    let fwd = |x: &[f64], w: &[f64], b: &[f64]| {
        let mut y = vec![0.0; nf * g.out_len()];
        conv_transpose::forward(&g, x, nf, w, b, &mut y, &mut ConvTWs::default(), Par::Seq);
        dot(&y, &r)
    };
    let (mut dx, mut dw, mut db) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
    conv_transpose::backward(
        &g,
        &x,
        nf,
        &w,
        &r,
        Some(&mut dx),
        &mut dw,
        &mut db,
        &mut ConvTWs::default(),
        Par::Seq,
    );
    assert_grad("convT.x", &x, &dx, &|v| fwd(v, &w, &b));
    assert_grad("convT.w", &w, &dw, &|v| fwd(&x, v, &b));
    assert_grad("convT.b", &b, &db, &|v| fwd(&x, &w, v));
}

#[test]
fn conv_transpose_is_the_adjoint_of_conv() {
    // <conv(x), y> = <x, convT(y)> with the same weights (no bias).
    let mut rng = StdRng::seed_from_u64(3);
    let t = ConvTGeom::new(3, 3, 2, 3, 4, 2, 1);
    let c = t.conv;
    let w = rnd(&mut rng, t.in_ch() * t.out_ch() * 16, 1.0);
    let x = rnd(&mut rng, c.in_len(), 1.0);
    let y = rnd(&mut rng, c.out_len(), 1.0);
    let mut cx = vec![0.0; c.out_len()];
    // conv weight OIHW [cout=cin_T, cin=cout_T, k, k] is exactly the ConvT layout.
    conv2d::forward(
        &c,
        &x,
        1,
        &w,
        &vec![0.0; c.cout],
        &mut cx,
        &mut ConvWs::default(),
        Par::Seq,
    );
    let mut ty = vec![0.0; t.out_len()];
    conv_transpose::forward(
        &t,
        &y,
        1,
        &w,
        &vec![0.0; t.out_ch()],
        &mut ty,
        &mut ConvTWs::default(),
        Par::Seq,
    );
    assert!((dot(&cx, &y) - dot(&x, &ty)).abs() < 1e-9);
}

#[test]
fn linear_backward_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(4);
    let (rows, inp, out) = (3, 5, 4);
    let x = rnd(&mut rng, rows * inp, 1.0);
    let w = rnd(&mut rng, out * inp, 1.0);
    let b = rnd(&mut rng, out, 1.0);
    let r = rnd(&mut rng, rows * out, 1.0);
    let fwd = |x: &[f64], w: &[f64], b: &[f64]| {
        let mut y = vec![0.0; rows * out];
        linear::forward(x, rows, w, b, &mut y, Par::Seq);
        dot(&y, &r)
    };
    let (mut dx, mut dw, mut db) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
    linear::backward(&x, rows, &w, &r, Some(&mut dx), &mut dw, &mut db, Par::Seq);
    assert_grad("linear.x", &x, &dx, &|v| fwd(v, &w, &b));
    assert_grad("linear.w", &w, &dw, &|v| fwd(&x, v, &b));
    assert_grad("linear.b", &b, &db, &|v| fwd(&x, &w, v));
}

#[test]
fn activations_backward_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(5);
    // Keep inputs away from the kinks at 0.
    let x: Vec<f64> = rnd(&mut rng, 20, 2.0)
        .into_iter()
        .map(|v| if v.abs() < 0.05 { v + 0.1 } else { v })
        .collect();
    let r = rnd(&mut rng, 20, 1.0);
    type Fw = fn(&mut [f64]);
    type Bw = fn(&[f64], &mut [f64]);
    let cases: [(&str, Fw, Bw); 4] = [
        ("leaky_relu", act::leaky_relu, act::leaky_relu_backward),
        ("relu", act::relu, act::relu_backward),
        ("sigmoid", act::sigmoid, act::sigmoid_backward),
        ("tanh", act::tanh, act::tanh_backward),
    ];
    for (name, f, b) in cases {
        let mut y = x.clone();
        f(&mut y);
        let mut d = r.clone();
        b(&y, &mut d);
        assert_grad(name, &x, &d, &|v| {
            let mut y = v.to_vec();
            f(&mut y);
            dot(&y, &r)
        });
    }
}

#[test]
fn spatial_softmax_backward_matches_finite_differences_in_scores_and_temperature() {
    let mut rng = StdRng::seed_from_u64(6);
    let (h, w, c) = (3, 4, 2);
    // Channels-last view (the BU layout): entry (r, p) at p·c + r.
    let v = Scores {
        rows: c,
        h,
        w,
        rs: 1,
        ps: c,
    };
    let x = rnd(&mut rng, h * w * c, 2.0);
    let ra = rnd(&mut rng, c * h * w, 1.0);
    let rp = rnd(&mut rng, c * 2, 1.0);
    let scale = 1.7;
    let fwd = |x: &[f64], s: f64| {
        let (mut a, mut pt) = (vec![0.0; c * h * w], vec![0.0; 2 * c]);
        spatial_softmax::forward(&v, x, s, &mut a, &mut pt);
        dot(&a, &ra) + dot(&pt, &rp)
    };
    let (mut a, mut pt) = (vec![0.0; c * h * w], vec![0.0; 2 * c]);
    spatial_softmax::forward(&v, &x, scale, &mut a, &mut pt);
    let mut dx = vec![0.0; x.len()];
    let mut tmp = vec![0.0; h * w];
    let ds = spatial_softmax::backward(&v, &x, scale, &a, Some(&ra), &rp, &mut dx, &mut tmp);
    assert_grad("softmax.x", &x, &dx, &|u| fwd(u, scale));
    assert_grad("softmax.scale", &[scale], &[ds], &|u| fwd(&x, u[0]));
    // Soft-argmax of a one-hot-like map lands on that cell in the [0,1] convention.
    let mut peaked = vec![0.0; h * w * c];
    peaked[(2 * w + 3) * c] = 50.0;
    spatial_softmax::forward(&v, &peaked, 1.0, &mut a, &mut pt);
    assert!(
        (pt[0] - 1.0).abs() < 1e-9 && (pt[1] - 1.0).abs() < 1e-9,
        "{pt:?}"
    );
}

#[test]
fn attention_pool_backward_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(7);
    let (rows, hw, d) = (3, 5, 4);
    let m = rnd(&mut rng, rows * hw, 1.0);
    let f = rnd(&mut rng, hw * d, 1.0);
    let r = rnd(&mut rng, rows * d, 1.0);
    let fwd = |m: &[f64], f: &[f64]| {
        let mut q = vec![0.0; rows * d];
        attention_pool::forward(m, f, rows, hw, d, &mut q);
        dot(&q, &r)
    };
    let (mut dm, mut df) = (vec![0.0; m.len()], vec![0.0; f.len()]);
    attention_pool::backward(&m, &f, &r, rows, hw, d, &mut dm, &mut df);
    assert_grad("pool.m", &m, &dm, &|v| fwd(v, &f));
    assert_grad("pool.f", &f, &df, &|v| fwd(&m, v));
}

#[test]
fn mha_backward_matches_finite_differences_for_cross_attention() {
    let mut rng = StdRng::seed_from_u64(8);
    let m = MhaDims {
        nb: 2,
        lq: 2,
        lk: 3,
        d: 4,
        heads: 2,
    };
    let q = rnd(&mut rng, m.nb * m.lq * m.d, 1.0);
    let k = rnd(&mut rng, m.nb * m.lk * m.d, 1.0);
    let v = rnd(&mut rng, m.nb * m.lk * m.d, 1.0);
    let r = rnd(&mut rng, m.nb * m.lq * m.d, 1.0);
    let fwd = |q: &[f64], k: &[f64], v: &[f64]| {
        let (mut att, mut o) = (vec![0.0; m.att_len()], vec![0.0; q.len()]);
        mha::forward(&m, q, k, v, &mut att, &mut o);
        dot(&o, &r)
    };
    let (mut att, mut o) = (vec![0.0; m.att_len()], vec![0.0; q.len()]);
    mha::forward(&m, &q, &k, &v, &mut att, &mut o);
    let (mut dq, mut dk, mut dv) = (vec![0.0; q.len()], vec![0.0; k.len()], vec![0.0; v.len()]);
    mha::backward(
        &m,
        &q,
        &k,
        &v,
        &att,
        &r,
        &mut dq,
        &mut dk,
        &mut dv,
        &mut [0.0; 3],
    );
    assert_grad("mha.q", &q, &dq, &|u| fwd(u, &k, &v));
    assert_grad("mha.k", &k, &dk, &|u| fwd(&q, u, &v));
    assert_grad("mha.v", &v, &dv, &|u| fwd(&q, &k, u));
}

#[test]
fn layernorm_backward_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(9);
    let (rows, d) = (3, 5);
    let x = rnd(&mut rng, rows * d, 2.0);
    let g = rnd(&mut rng, d, 1.0);
    let b = rnd(&mut rng, d, 1.0);
    let r = rnd(&mut rng, rows * d, 1.0);
    let fwd = |x: &[f64], g: &[f64], b: &[f64]| {
        let (mut y, mut xh, mut rs) = (vec![0.0; rows * d], vec![0.0; rows * d], vec![0.0; rows]);
        layernorm::forward(x, g, b, &mut y, &mut xh, &mut rs);
        dot(&y, &r)
    };
    let (mut y, mut xh, mut rs) = (vec![0.0; rows * d], vec![0.0; rows * d], vec![0.0; rows]);
    layernorm::forward(&x, &g, &b, &mut y, &mut xh, &mut rs);
    let (mut dx, mut dg, mut db) = (vec![0.0; x.len()], vec![0.0; d], vec![0.0; d]);
    layernorm::backward(&xh, &rs, &g, &r, &mut dx, &mut dg, &mut db);
    assert_grad("ln.x", &x, &dx, &|v| fwd(v, &g, &b));
    assert_grad("ln.g", &g, &dg, &|v| fwd(&x, v, &b));
    assert_grad("ln.b", &b, &db, &|v| fwd(&x, &g, v));
}

#[test]
fn lstm_bptt_over_three_steps_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(10);
    let (rows, inp, hd, steps) = (2, 3, 2, 3);
    let g4 = 4 * hd;
    let xs = rnd(&mut rng, steps * rows * inp, 1.0);
    let wih = rnd(&mut rng, g4 * inp, 1.0);
    let whh = rnd(&mut rng, g4 * hd, 1.0);
    let b = rnd(&mut rng, g4, 1.0);
    let rh = rnd(&mut rng, steps * rows * hd, 1.0);
    // Runs the sequence; returns loss and (gates, c, h) per step (slot 0 = zero state).
    let run = |xs: &[f64], wih: &[f64], whh: &[f64], b: &[f64]| {
        let mut h = vec![0.0; (steps + 1) * rows * hd];
        let mut c = vec![0.0; (steps + 1) * rows * hd];
        let mut gates = vec![0.0; steps * rows * g4];
        for t in 0..steps {
            let s = rows * hd;
            let (hl, hr) = h.split_at_mut((t + 1) * s);
            let (cl, cr) = c.split_at_mut((t + 1) * s);
            lstm::forward(
                &xs[t * rows * inp..(t + 1) * rows * inp],
                &hl[t * s..],
                &cl[t * s..],
                wih,
                whh,
                b,
                rows,
                &mut gates[t * rows * g4..(t + 1) * rows * g4],
                &mut cr[..s],
                &mut hr[..s],
            );
        }
        (dot(&h[rows * hd..], &rh), gates, c, h)
    };
    let (_, gates, c, h) = run(&xs, &wih, &whh, &b);
    let s = rows * hd;
    let mut dh = vec![0.0; (steps + 1) * s];
    dh[s..].copy_from_slice(&rh);
    let mut dc = vec![0.0; s];
    let mut dg = vec![0.0; steps * rows * g4];
    let mut dx = vec![0.0; xs.len()];
    for t in (0..steps).rev() {
        let (lo, hi) = dh.split_at_mut((t + 1) * s);
        lstm::backward(
            &gates[t * rows * g4..(t + 1) * rows * g4],
            &c[t * s..(t + 1) * s],
            &c[(t + 1) * s..(t + 2) * s],
            &wih,
            &whh,
            rows,
            &hi[..s],
            &mut dc,
            &mut dg[t * rows * g4..(t + 1) * rows * g4],
            &mut dx[t * rows * inp..(t + 1) * rows * inp],
            &mut lo[t * s..],
        );
    }
    let (mut dwih, mut dwhh, mut db) = (
        vec![0.0; wih.len()],
        vec![0.0; whh.len()],
        vec![0.0; b.len()],
    );
    lstm::weight_grads(
        &dg,
        &xs,
        &h[..steps * s],
        steps * rows,
        &mut dwih,
        &mut dwhh,
        &mut db,
        Par::Seq,
    );
    assert_grad("lstm.x", &xs, &dx, &|v| run(v, &wih, &whh, &b).0);
    assert_grad("lstm.wih", &wih, &dwih, &|v| run(&xs, v, &whh, &b).0);
    assert_grad("lstm.whh", &whh, &dwhh, &|v| run(&xs, &wih, v, &b).0);
    assert_grad("lstm.b", &b, &db, &|v| run(&xs, &wih, &whh, v).0);
}

#[test]
fn bilinear_cut_backward_matches_finite_differences_in_map_and_centre() {
    let mut rng = StdRng::seed_from_u64(11);
    for border in [bilinear::Border::Zero, bilinear::Border::Edge] {
        let md = MapDims {
            h: 6,
            w: 5,
            c: 2,
            border,
        };
        let map = rnd(&mut rng, md.h * md.w * md.c, 1.0);
        let p = 3;
        let r = rnd(&mut rng, p * p * md.c, 1.0);
        // Centres off the integer grid (bilinear is not differentiable on it):
        // inside, near the border, and with samples beyond it on both axes.
        for (cy, cx) in [(2.3, 1.6), (0.4, 3.7), (-0.6, 4.3)] {
            let fwd = |m: &[f64], cy: f64, cx: f64| {
                let mut o = vec![0.0; p * p * md.c];
                bilinear::forward(&md, m, cy, cx, p, &mut o);
                dot(&o, &r)
            };
            let mut dm = vec![0.0; map.len()];
            let (gy, gx) = bilinear::backward(&md, &map, cy, cx, p, &r, Some(&mut dm));
            assert_grad("bilinear.map", &map, &dm, &|v| fwd(v, cy, cx));
            assert_grad("bilinear.centre", &[cy, cx], &[gy, gx], &|v| {
                fwd(&map, v[0], v[1])
            });
        }
    }
}

#[test]
fn bilinear_border_zero_reads_zero_and_edge_reads_the_nearest_cell() {
    let map: Vec<f64> = (0..12).map(|v| v as f64 + 1.0).collect();
    let cut = |border| {
        let md = MapDims {
            h: 3,
            w: 4,
            c: 1,
            border,
        };
        let mut o = vec![0.0; 9];
        // Centre on cell (0, 0): the first row and column of the cut are outside.
        bilinear::forward(&md, &map, 0.0, 0.0, 3, &mut o);
        o
    };
    assert_eq!(
        cut(bilinear::Border::Zero),
        [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 0.0, 5.0, 6.0]
    );
    assert_eq!(
        cut(bilinear::Border::Edge),
        [1.0, 1.0, 2.0, 1.0, 1.0, 2.0, 5.0, 5.0, 6.0]
    );
}

#[test]
fn heatmap_backward_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(12);
    let pts: Vec<f64> = (0..6).map(|_| rng.gen_range(0.0..1.0)).collect();
    let (h, w) = (4, 5);
    let r = rnd(&mut rng, h * w, 1.0);
    let s2 = 0.05;
    let fwd = |p: &[f64]| {
        let mut o = vec![0.0; h * w];
        heatmap::forward(p, h, w, s2, &mut o, &mut Default::default());
        dot(&o, &r)
    };
    let mut dp = vec![0.0; 6];
    heatmap::backward(&pts, h, w, s2, &r, &mut dp, &mut Default::default());
    assert_grad("heatmap.pts", &pts, &dp, &fwd);
}

#[test]
fn loss_terms_backward_match_finite_differences() {
    let mut rng = StdRng::seed_from_u64(13);
    let a = rnd(&mut rng, 8, 1.0);
    let b = rnd(&mut rng, 8, 1.0);
    let (mut da, mut db) = (vec![0.0; 8], vec![0.0; 8]);
    losses::mse(&a, &b, 0.7, Some(&mut da), Some(&mut db));
    assert_grad("mse.pred", &a, &da, &|v| {
        0.7 * losses::mse(v, &b, 1.0, None, None)
    });
    assert_grad("mse.target", &b, &db, &|v| {
        0.7 * losses::mse(&a, v, 1.0, None, None)
    });
    let (mut da, mut db) = (vec![0.0; 8], vec![0.0; 8]);
    let hv = losses::hinge_move(&a, &b, 0.1, 1.0, &mut da, &mut db);
    assert!(hv > 0.0);
    assert_grad("hinge.a", &a, &da, &|v| {
        losses::hinge_move(v, &b, 0.1, 1.0, &mut [0.0; 8], &mut [0.0; 8])
    });
    assert_grad("hinge.b", &b, &db, &|v| {
        losses::hinge_move(&a, v, 0.1, 1.0, &mut [0.0; 8], &mut [0.0; 8])
    });
    let pts = [-0.3, 0.5, 1.2, 1.4, 0.5, 0.5, 0.2, -0.1];
    let mut dp = vec![0.0; 8];
    let bv = losses::bounds(&pts, 1.0, &mut dp);
    assert!(bv > 0.0);
    assert_grad("bounds", &pts, &dp, &|v| {
        losses::bounds(v, 1.0, &mut [0.0; 8])
    });
    assert_eq!(
        &dp[4..6],
        &[0.0, 0.0],
        "a point inside the square costs nothing"
    );
}

/// A tiny config (img 8, a few channels) of `variant`.
fn tiny(variant: Variant) -> ModelConfig {
    ModelConfig {
        variant,
        img: 8,
        trunk1: 3,
        trunk2: 4,
        n_bu: 3,
        d_td: 4,
        n_td: 2,
        heads: 2,
        ffn: 6,
        query_hidden: 5,
        lstm_hidden: 3,
        shared_hidden: 4,
        joints: 8,
        // Soft maps so finite differences see smooth functions.
        tau_bu: 0.5,
        tau_td: 0.3,
    }
}

/// Check the model's gradient of each loss term in `terms` separately (all other
/// terms switched off) on a random subset of every tensor, at weights perturbed
/// by ±`spread` around the init (large enough that hinge and bounds are active). The finite differences
/// read every term's value from one pair of runs; the analytic gradient of each
/// term comes from its own backward with only that term on.
fn model_check(variant: Variant, terms: &[usize], learn_tau: bool, tau_td: f32, spread: f64) {
    model_check_fed_back(variant, terms, learn_tau, tau_td, spread, 0, Border::Zero);
}

/// [`model_check`] with the first `blind_ticks` ticks feeding back the joint
/// prediction (`RunOpts::blind_ticks`).
fn model_check_fed_back(
    variant: Variant,
    terms: &[usize],
    learn_tau: bool,
    tau_td: f32,
    spread: f64,
    blind_ticks: usize,
    fovea_border: Border,
) {
    let cfg = ModelConfig {
        tau_td,
        ..tiny(variant)
    };
    let model = A3Model {
        cfg,
        learn_tau_td: learn_tau,
        threads: 1,
        blind_ticks,
        blind_frames: false,
    };
    let ps = model.init(3);
    let mut rng = StdRng::seed_from_u64(17);
    // Non-zero biases and perturbed gains, so no path is degenerate at the check point.
    let w: Vec<Vec<f64>> = ps
        .values
        .iter()
        .map(|v| {
            v.iter()
                .map(|&x| x as f64 + rng.gen_range(-spread..spread))
                .collect()
        })
        .collect();
    let eps = model::synthetic_episodes(8, 4, 2, 5);
    let batch = Batch {
        episodes: eps.iter().collect(),
        bounds: compute_bounds(&eps),
    };
    let data = BatchData::<f64>::from_batch(&cfg, &batch);
    let opts = |weights| RunOpts {
        weights,
        sigma2: 0.1,
        fovea_border,
        learn_tau_td: learn_tau,
        tau_td: cfg.tau_td as f64,
        joint_noise: 0.05,
        image_noise: 0.02,
        noise_seed: 9,
        blind_ticks,
        blind_frames: false,
    };
    let grads: Vec<Vec<Vec<f64>>> = terms
        .iter()
        .map(|&t| {
            let mut weights = [0.0; N_TERMS];
            weights[t] = 1.0;
            let mut g: Vec<Vec<f64>> = w.iter().map(|v| vec![0.0; v.len()]).collect();
            let out = model.run(
                &ps.names,
                &w,
                Some(&mut g),
                &data,
                &opts(weights),
                None,
                Par::Seq,
            );
            assert!(
                out.terms[t] > 0.0,
                "{variant:?} term {t}: the term is zero, the check would be vacuous"
            );
            g
        })
        .collect();
    let all_on = opts([1.0; N_TERMS]);
    let values = |w: &[Vec<f64>]| {
        model
            .run(&ps.names, w, None, &data, &all_on, None, Par::Seq)
            .terms
    };
    let h = 1e-6;
    let mut nonzero = vec![0usize; terms.len()];
    let mut failures = Vec::new();
    for (pi, name) in ps.names.iter().enumerate() {
        let n = w[pi].len();
        for _ in 0..2.min(n) {
            let i = rng.gen_range(0..n);
            let mut wp = w.clone();
            wp[pi][i] += h;
            let mut wm = w.clone();
            wm[pi][i] -= h;
            let (vp, vm) = (values(&wp), values(&wm));
            for (k, &t) in terms.iter().enumerate() {
                let num = (vp[t] - vm[t]) / (2.0 * h);
                let a = grads[k][pi][i];
                let err = (a - num).abs() / (1e-7 + a.abs().max(num.abs()));
                if !((a - num).abs() < 1e-8 || err < 1e-3) {
                    failures.push(format!(
                        "term {t} {name}[{i}]: analytic {a:e} vs numeric {num:e}"
                    ));
                }
                if num.abs() > 1e-8 {
                    nonzero[k] += 1;
                }
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{variant:?}: gradient mismatches:\n{}",
        failures.join("\n")
    );
    for (k, &t) in terms.iter().enumerate() {
        assert!(
            nonzero[k] > 5,
            "{variant:?} term {t}: only {} non-zero gradient entries checked",
            nonzero[k]
        );
    }
}

const ALL_TERMS: [usize; N_TERMS] = [
    term::BODY,
    term::REC_PER,
    term::FOV_ENC,
    term::FOV_DEC,
    term::REG_COORD,
    term::REG_FOV,
    term::REG_MOVE,
    term::REG_BOUNDS,
];

#[test]
fn a3rnn_model_gradient_matches_finite_differences_for_every_loss_term() {
    // A low τ_TD makes the TD points jump more than the hinge's 10% margin.
    model_check(Variant::A3rnn, &ALL_TERMS[..6], false, 0.3, 0.3);
    model_check(Variant::A3rnn, &[term::REG_BOUNDS], false, 0.3, 1.0);
    model_check(Variant::A3rnn, &[term::REG_MOVE], false, 0.02, 1.0);
}

#[test]
fn fed_back_joint_inputs_are_differentiated_through() {
    // 4 ticks, ticks 1 and 2 fed back: the body term's gradient runs through the
    // joint head twice per tick (its output and the next tick's input).
    model_check_fed_back(
        Variant::A3rnn,
        &[term::BODY, term::REC_PER],
        false,
        0.3,
        0.3,
        3,
        Border::Zero,
    );
}

#[test]
fn foveal_terms_with_edge_cuts_match_finite_differences() {
    // Spread 1.0 pushes TD points to the border, where the edge rule differs.
    let fov = [term::FOV_ENC, term::FOV_DEC, term::REG_FOV];
    model_check_fed_back(Variant::A3rnn, &fov, false, 0.3, 1.0, 0, Border::Edge);
}

#[test]
fn a3rnn_learned_td_temperature_gradient_matches_finite_differences() {
    model_check(Variant::A3rnn, &[term::BODY, term::FOV_ENC], true, 0.3, 0.3);
}

#[test]
fn a2rnn_model_gradient_matches_finite_differences_for_every_loss_term() {
    // A²RNN has no BU branch: no foveal consistency term.
    let terms: Vec<usize> = ALL_TERMS
        .into_iter()
        .filter(|&t| t != term::REG_FOV && t != term::REG_MOVE)
        .collect();
    model_check(Variant::A2rnn, &terms, false, 0.3, 0.3);
    model_check(Variant::A2rnn, &[term::REG_MOVE], false, 0.02, 1.0);
}

#[test]
fn v4_mlp_fusion_model_gradient_matches_finite_differences_for_every_loss_term() {
    model_check(Variant::V4, &ALL_TERMS[..6], false, 0.3, 0.3);
    model_check(Variant::V4, &[term::REG_BOUNDS], false, 0.3, 1.0);
    model_check(Variant::V4, &[term::REG_MOVE], false, 0.02, 1.0);
}

#[test]
fn table_ii_variants_switch_their_loss_terms() {
    let w = |v: Variant| model::term_weights(&tiny(v), &v.losses(), 0.1, 1.0);
    assert_eq!(w(Variant::V1), [1.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(w(Variant::V2), [1.0, 0.1, 0.1, 0.1, 0.0, 0.0, 0.0, 0.0]);
    assert_eq!(w(Variant::V3), [1.0, 0.1, 0.1, 0.1, 1.0, 1.0, 0.0, 0.0]);
    assert_eq!(w(Variant::A3rnn), [1.0, 0.1, 0.1, 0.1, 1.0, 1.0, 1.0, 1.0]);
    assert_eq!(w(Variant::A2rnn), [1.0, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
}

#[test]
fn every_variant_runs_forward_backward_with_finite_losses() {
    for v in Variant::ALL {
        let cfg = tiny(v);
        let model = A3Model {
            cfg,
            learn_tau_td: false,
            threads: 1,
            blind_ticks: 0,
            blind_frames: false,
        };
        let mut ps = model.init(1);
        let eps = model::synthetic_episodes(8, 5, 2, 2);
        let batch = Batch {
            episodes: eps.iter().collect(),
            bounds: compute_bounds(&eps),
        };
        let tc = super::api::TrainConfig::paper(cfg);
        let (l, m) = model.forward_backward(&mut ps, &batch, &tc, 0);
        assert!(l.total.is_finite() && l.total > 0.0, "{v:?}: {l:?}");
        assert!(m.td_entropy.is_finite() && m.td_entropy > 0.0);
        assert!(ps.grads.iter().flatten().all(|g| g.is_finite()));
        assert!(ps.grads.iter().flatten().any(|&g| g != 0.0));
    }
}

#[test]
fn closed_loop_step_reproduces_the_training_forward_tick_by_tick() {
    step_matches_training_forward(0, false);
}

#[test]
fn closed_loop_step_feeds_back_its_prediction_like_training() {
    step_matches_training_forward(3, false);
}

#[test]
fn closed_loop_step_holds_the_first_frame_like_training() {
    step_matches_training_forward(3, true);
}

fn step_matches_training_forward(blind_ticks: usize, blind_frames: bool) {
    let cfg = tiny(Variant::A3rnn);
    let model = A3Model {
        cfg,
        learn_tau_td: false,
        threads: 1,
        blind_ticks,
        blind_frames,
    };
    let ps = model.init(4);
    let eps = model::synthetic_episodes(8, 4, 1, 3);
    let batch = Batch {
        episodes: eps.iter().collect(),
        bounds: compute_bounds(&eps),
    };
    let data = BatchData::<f32>::from_batch(&cfg, &batch);
    let opts = RunOpts {
        fovea_border: Border::Zero,
        weights: [0.0; N_TERMS],
        sigma2: 0.1,
        learn_tau_td: false,
        tau_td: cfg.tau_td as f64,
        joint_noise: 0.0,
        image_noise: 0.0,
        noise_seed: 0,
        blind_ticks,
        blind_frames,
    };
    let mut st = model.zero_state();
    let fl = 8 * 8 * 3;
    for t in 0..4 {
        let view = model.step(
            &ps,
            &mut st,
            &eps[0].images[t * fl..(t + 1) * fl],
            &data.joints[t * 8..(t + 1) * 8],
        );
        // The training forward over ticks 0..=t from zero state ends in the same view.
        let sub = BatchData {
            b: 1,
            t: t + 1,
            images: data.images[..(t + 1) * fl].to_vec(),
            joints: data.joints[..(t + 1) * 8].to_vec(),
            cube_px: data.cube_px[..t + 1].to_vec(),
        };
        let full = model
            .run(&ps.names, &ps.values, None, &sub, &opts, None, Par::Seq)
            .last;
        for (a, b) in view.joints_next.iter().zip(&full.joints_next) {
            assert!((a - b).abs() < 1e-5, "tick {t}: {a} vs {b}");
        }
        assert_eq!(view.td_points.len(), 2);
        for (a, b) in view.td_points.iter().zip(&full.td_points) {
            assert!((a[0] - b[0]).abs() < 1e-5 && (a[1] - b[1]).abs() < 1e-5);
        }
    }
}

#[test]
fn feature_to_pixel_rule_matches_the_runtime_helper_at_64_px() {
    for x in [0.0f32, 0.25, 0.5, 1.0] {
        let ours = model::feat_px(x as f64, 32);
        assert!((ours - a3rnn_runtime::coords::feat_to_image_px(x) as f64).abs() < 1e-5);
    }
}

#[test]
fn thread_split_gives_the_same_gradients_and_repeats_bit_exactly() {
    let cfg = tiny(Variant::A3rnn);
    let eps = model::synthetic_episodes(8, 6, 3, 8);
    let batch = Batch {
        episodes: eps.iter().collect(),
        bounds: compute_bounds(&eps),
    };
    let tc = super::api::TrainConfig {
        image_noise: 0.05,
        ..super::api::TrainConfig::paper(cfg)
    };
    let grads = |threads: usize| {
        let model = A3Model {
            cfg,
            learn_tau_td: false,
            threads,
            blind_ticks: 0,
            blind_frames: false,
        };
        let mut ps = model.init(2);
        let (l, _) = model.forward_backward(&mut ps, &batch, &tc, 5);
        (l, ps.grads)
    };
    let (l1, g1) = grads(1);
    let (l2, g2) = grads(2);
    let (l2b, g2b) = grads(2);
    assert_eq!(
        (l2, &g2),
        (l2b, &g2b),
        "same seed and thread count must repeat bit-exactly"
    );
    assert!((l1.total - l2.total).abs() <= 1e-5 * l1.total.abs());
    for (a, b) in g1.iter().flatten().zip(g2.iter().flatten()) {
        assert!(
            (a - b).abs() <= 1e-4 * (a.abs() + b.abs()) + 1e-7,
            "{a} vs {b}"
        );
    }
}

#[test]
fn plain_gradient_descent_on_the_f32_path_lowers_the_loss() {
    let cfg = tiny(Variant::A3rnn);
    let model = A3Model {
        cfg,
        learn_tau_td: true,
        threads: 1,
        blind_ticks: 0,
        blind_frames: false,
    };
    let eps = model::synthetic_episodes(8, 8, 2, 4);
    let batch = Batch {
        episodes: eps.iter().collect(),
        bounds: compute_bounds(&eps),
    };
    let tc = super::api::TrainConfig {
        joint_noise: 0.0,
        learn_tau_td: true,
        ..super::api::TrainConfig::paper(cfg)
    };
    let mut ps = model.init(6);
    let mut first = None;
    let mut last = 0.0;
    for step in 0..60 {
        ps.zero_grad();
        let (l, _) = model.forward_backward(&mut ps, &batch, &tc, step);
        first.get_or_insert(l.total);
        last = l.total;
        for (v, g) in ps.values.iter_mut().zip(&ps.grads) {
            for (x, d) in v.iter_mut().zip(g) {
                *x -= 0.1 * d;
            }
        }
    }
    let first = first.unwrap();
    assert!(last < 0.7 * first, "loss {first} → {last}");
}
