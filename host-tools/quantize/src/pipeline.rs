//! The whole quantization of a checkpoint: calibrate on some demonstrations, choose the
//! formats, build and write the blob, prove it parses and plans, and measure its fidelity
//! on the demonstrations held out of calibration. What `a3 quantize` prints and what a
//! sweep's `after = ["quantize"]` step records.
use crate::report::{fidelity, Fidelity};
use crate::{build_spec, calibrate, choose_formats, Format};
use a3rnn_data::blob_writer::{write_blob, AlignedBlob};
use a3rnn_data::dataset::{Dataset, Episode};
use a3rnn_runtime::blob::Act;
use a3rnn_runtime::step::Plan;
use a3rnn_train::checkpoint::Checkpoint;
use a3rnn_train::model::A3Model;
use anyhow::{ensure, Context, Result};
use std::collections::BTreeMap;

/// Split episode indices: `n_calib` for calibration, the rest held out,
/// the held-out ones spread evenly over the recording (every place).
pub fn split(total: usize, n_calib: usize) -> (Vec<usize>, Vec<usize>) {
    let n_held = total.saturating_sub(n_calib);
    let held: Vec<usize> = (0..n_held)
        .map(|i| ((2 * i + 1) * total) / (2 * n_held))
        .collect();
    let calib = (0..total).filter(|i| !held.contains(i)).collect();
    (calib, held)
}

/// The default calibration share: all but one episode in five (12 of 15).
pub fn default_calib(total: usize) -> usize {
    total - total / 5
}

/// Which pass a progress tick belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pass {
    /// Calibration (one tick per demonstration tick).
    Calibrate,
    /// The fidelity measurement on the held-out episodes.
    Fidelity,
}

/// A quantized checkpoint.
pub struct Quantized {
    /// The blob's bytes (what goes to flash).
    pub bytes: Vec<u8>,
    /// The chosen format of every activation point.
    pub formats: BTreeMap<Act, Format>,
    /// Fixed point against the f32 model on the held-out episodes (the calibration
    /// episodes when none is held out).
    pub fidelity: Fidelity,
    /// Calibration episode indices.
    pub calib: Vec<usize>,
    /// Held-out episode indices.
    pub held_out: Vec<usize>,
    /// Multiply-accumulates per tick.
    pub macs: usize,
}

/// Ticks of each pass, for progress bars: `(calibration, fidelity)`.
pub fn pass_ticks(data: &Dataset, n_calib: usize) -> (u64, u64) {
    let (c, h) = split(data.episodes.len(), n_calib);
    let ticks = |ix: &[usize]| {
        ix.iter()
            .map(|&i| data.episodes[i].len() as u64)
            .sum::<u64>()
    };
    let h = if h.is_empty() { ticks(&c) } else { ticks(&h) };
    (ticks(&c), h)
}

/// Quantize `ckpt` calibrating on `n_calib` of `data`'s episodes (default
/// [`default_calib`]); `progress` is called once per tick of each pass.
pub fn quantize_checkpoint(
    ckpt: &Checkpoint,
    data: &Dataset,
    n_calib: Option<usize>,
    mut progress: impl FnMut(Pass),
) -> Result<Quantized> {
    let (model, params) = A3Model::from_checkpoint(ckpt)?;
    let total = data.episodes.len();
    ensure!(total > 0, "the calibration data holds no episodes");
    let n_calib = n_calib.unwrap_or(default_calib(total));
    ensure!(
        (1..=total).contains(&n_calib),
        "--calib-episodes must be between 1 and {total} (the recording's episodes), not {n_calib}"
    );
    let (ci, hi) = split(total, n_calib);
    let pick = |ix: &[usize]| -> Vec<&Episode> { ix.iter().map(|&i| &data.episodes[i]).collect() };
    let (calib_eps, held_eps) = (pick(&ci), pick(&hi));
    // The checkpoint's bounds normalise, as in training and `a3 eval`.
    let bounds = ckpt.bounds;
    let cal = calibrate(&model, &params, &bounds, &calib_eps, || {
        progress(Pass::Calibrate)
    });
    let formats = choose_formats(&model, &cal)?;
    let spec = build_spec(&model, &params, &bounds, &formats)?;
    let bytes = write_blob(&spec).context("writing the blob")?;
    let blob = AlignedBlob::from_bytes(&bytes);
    let parsed = blob
        .parse()
        .map_err(|e| anyhow::anyhow!("the blob just written does not parse: {e}"))?;
    let plan =
        Plan::new(&parsed).map_err(|e| anyhow::anyhow!("the step cannot run the blob: {e}"))?;
    let eval_eps = if held_eps.is_empty() {
        &calib_eps
    } else {
        &held_eps
    };
    let fid = fidelity(&model, &params, &bounds, &parsed, eval_eps, || {
        progress(Pass::Fidelity)
    })?;
    Ok(Quantized {
        macs: plan.macs(),
        bytes,
        formats,
        fidelity: fid,
        calib: ci,
        held_out: hi,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn held_out_episodes_are_spread_over_the_recording() {
        let (c, h) = split(15, 12);
        assert_eq!(h, vec![2, 7, 12]);
        assert_eq!(c.len(), 12);
        let (c, h) = split(4, 4);
        assert!(h.is_empty());
        assert_eq!(c, vec![0, 1, 2, 3]);
        assert_eq!(default_calib(15), 12);
    }
}
