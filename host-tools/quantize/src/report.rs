//! Fidelity of a blob: the fixed-point step against the trainer's f32 step on
//! the same observations (held-out sequences, state carried), per activation
//! point (SQNR, max |error|) and at the outputs (joint RMSE as a share of each
//! joint's range, attention-point error in image pixels).
use super::{frame, model_joints};
use a3rnn_data::dataset::Episode;
use a3rnn_runtime::blob::{Act, Blob, DType};
use a3rnn_runtime::config::{cap, JointBounds};
use a3rnn_runtime::coords;
use a3rnn_runtime::kernels::spatial_softmax_s16::PointQ15;
use a3rnn_runtime::step::{self, ActData, Observation, Part, Plan, Probe, Scratch, State};
use a3rnn_runtime::units;
use a3rnn_train::api::ParamStore;
use a3rnn_train::model::{A3Model, StepState};
use serde::Serialize;
use std::collections::BTreeMap;

/// Error statistics of one activation point.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct ActStat {
    /// Σ f32².
    pub signal: f64,
    /// Σ (fixed − f32)².
    pub noise: f64,
    /// Largest |fixed − f32|.
    pub max_abs_err: f64,
    /// Elements compared.
    pub n: u64,
}

impl ActStat {
    /// Signal-to-quantization-noise ratio in dB (∞ when exact).
    pub fn sqnr_db(&self) -> f64 {
        if self.noise == 0.0 {
            f64::INFINITY
        } else {
            10.0 * (self.signal / self.noise).log10()
        }
    }
}

/// What [`fidelity`] measured.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Fidelity {
    /// Per activation point.
    pub acts: BTreeMap<&'static str, ActStat>,
    /// Per joint dimension, RMSE of the predicted next joint (radians; the
    /// gripper in its 0..1 units).
    pub joint_rmse: Vec<f64>,
    /// The same as a percentage of each dimension's range (the bounds).
    pub joint_rmse_pct: Vec<f64>,
    /// Mean TD point error, image pixels.
    pub td_point_err_px: f64,
    /// Largest TD point error, image pixels.
    pub td_point_max_px: f64,
    /// Mean BU point error, image pixels (0 for A²RNN).
    pub bu_point_err_px: f64,
    /// Largest BU point error, image pixels.
    pub bu_point_max_px: f64,
    /// Ticks compared.
    pub ticks: usize,
    /// Saturations the step counted over those ticks.
    pub saturations: u64,
}

impl Fidelity {
    /// The worst joint's RMSE as a percentage of its range.
    pub fn worst_joint_pct(&self) -> f64 {
        self.joint_rmse_pct.iter().cloned().fold(0.0, f64::max)
    }
    /// The lowest SQNR over the points compared.
    pub fn min_sqnr_db(&self) -> f64 {
        self.acts
            .values()
            .map(|s| s.sqnr_db())
            .fold(f64::INFINITY, f64::min)
    }
}

/// Compares the fixed activations with the f32 ones of the same tick.
struct Compare<'b> {
    blob: &'b Blob<'b>,
    f32_acts: BTreeMap<Act, Vec<f32>>,
    stats: BTreeMap<Act, ActStat>,
    cursor: BTreeMap<Act, usize>,
    hw: usize,
}

impl Probe for Compare<'_> {
    fn act(&mut self, act: Act, part: Part, data: ActData<'_>) {
        let Some(reference) = self.f32_acts.get(&act) else {
            return;
        };
        let Some(q) = self.blob.act(act) else {
            return;
        };
        let (scale, zp) = (q.quant.scale as f64, q.quant.zero_point);
        let real = |i: usize| -> f64 {
            match data {
                ActData::I8(x) => scale * (x[i] as i32 - zp) as f64,
                ActData::I16(x) => scale * x[i] as f64,
                ActData::Points(p) => {
                    let pt: PointQ15 = p[i / 2];
                    coords::q15_to_unit_f64(if i.is_multiple_of(2) { pt.x } else { pt.y })
                }
            }
        };
        let len = match data {
            ActData::I8(x) => x.len(),
            ActData::I16(x) => x.len(),
            ActData::Points(p) => 2 * p.len(),
        };
        // Where element i of this part sits in the f32 tensor.
        let index: Box<dyn Fn(usize) -> usize> = if act == Act::BuFeat {
            // HWC over the part's channels only.
            let (c0, cg, c) = (part.first, part.count, part.of);
            Box::new(move |i| (i / cg) * c + c0 + i % cg)
        } else {
            if part.first == 0 {
                self.cursor.insert(act, 0);
            }
            let off = *self.cursor.get(&act).unwrap_or(&0);
            self.cursor.insert(act, off + len);
            Box::new(move |i| off + i)
        };
        let _ = self.hw;
        let st = self.stats.entry(act).or_default();
        for i in 0..len {
            let Some(&f) = reference.get(index(i)) else {
                return;
            };
            let e = real(i) - f as f64;
            st.signal += (f as f64) * (f as f64);
            st.noise += e * e;
            st.max_abs_err = st.max_abs_err.max(e.abs());
            st.n += 1;
        }
    }
}

/// The raw integer observation of an episode tick (the host's boundary
/// conversion: radians → µrad, gripper → Q15).
pub fn raw_joints(j: &[f32; cap::JOINTS]) -> [i32; cap::JOINTS] {
    std::array::from_fn(|d| units::joint_to_raw(d, j[d]))
}

/// Run both steps over `episodes` and compare (module docs).
pub fn fidelity(
    model: &A3Model,
    params: &ParamStore,
    bounds: &JointBounds,
    blob: &Blob,
    episodes: &[&Episode],
    mut progress: impl FnMut(),
) -> anyhow::Result<Fidelity> {
    let plan = Plan::new(blob).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut scratch = Box::<Scratch>::default();
    let hw = plan.feat() * plan.feat();
    let nj = cap::JOINTS;
    let mut sq = vec![0.0f64; nj];
    let (mut td_sum, mut td_max, mut td_n) = (0.0f64, 0.0f64, 0usize);
    let (mut bu_sum, mut bu_max, mut bu_n) = (0.0f64, 0.0f64, 0usize);
    let mut out = Fidelity::default();
    let mut stats = BTreeMap::new();
    let px = |a: [f32; 2], b: PointQ15| {
        let px_per_unit = coords::IMAGE_PX_PER_UNIT as f64;
        let dx = (a[0] as f64 - coords::q15_to_unit_f64(b.x)) * px_per_unit;
        let dy = (a[1] as f64 - coords::q15_to_unit_f64(b.y)) * px_per_unit;
        (dx * dx + dy * dy).sqrt()
    };
    for e in episodes {
        let mut fs = StepState::default();
        let mut qs = Box::<State>::default();
        for t in 0..e.len() {
            let mut f32_acts = BTreeMap::new();
            let j = model_joints(bounds, e, t);
            let img = frame(e, t, model.cfg.img as usize);
            let f = model.forward_step(params, &mut fs, img, &j, &mut |a, x| {
                f32_acts.insert(a, x.to_vec());
            });
            let mut cmp = Compare {
                blob,
                f32_acts,
                stats: std::mem::take(&mut stats),
                cursor: BTreeMap::new(),
                hw,
            };
            let obs = Observation {
                image: img,
                joints: raw_joints(&e.joints[t]),
            };
            let cmd = step::step_probed(&plan, &mut qs, &mut scratch, &obs, &mut cmp);
            stats = cmp.stats;
            out.saturations += cmd.saturations as u64;
            let fj = bounds.denormalize(&f.joints_next.clone().try_into().unwrap_or([0.0; 8]));
            for d in 0..nj {
                let q = units::raw_to_joint(d, cmd.joints[d]) as f64;
                sq[d] += (q - fj[d] as f64).powi(2);
            }
            for (a, &b) in f.td_points.iter().zip(&cmd.td_points[..cmd.n_td as usize]) {
                let e = px(*a, b);
                td_sum += e;
                td_max = td_max.max(e);
                td_n += 1;
            }
            for (a, &b) in f.bu_points.iter().zip(&cmd.bu_points[..cmd.n_bu as usize]) {
                let e = px(*a, b);
                bu_sum += e;
                bu_max = bu_max.max(e);
                bu_n += 1;
            }
            out.ticks += 1;
            progress();
        }
    }
    let n = out.ticks.max(1) as f64;
    out.joint_rmse = sq.iter().map(|s| (s / n).sqrt()).collect();
    out.joint_rmse_pct = out
        .joint_rmse
        .iter()
        .enumerate()
        .map(|(d, r)| {
            let range = (bounds.max[d] - bounds.min[d]) as f64;
            if range > 0.0 {
                100.0 * r / range
            } else {
                0.0
            }
        })
        .collect();
    out.td_point_err_px = td_sum / td_n.max(1) as f64;
    out.td_point_max_px = td_max;
    out.bu_point_err_px = bu_sum / bu_n.max(1) as f64;
    out.bu_point_max_px = bu_max;
    out.acts = stats.into_iter().map(|(a, s)| (a.name(), s)).collect();
    Ok(out)
}

/// The dtype name for reports.
pub fn dtype_name(d: DType) -> &'static str {
    d.name()
}
