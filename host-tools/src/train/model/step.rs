//! The closed loop (model.md "One control tick"): the recurrent state carried
//! between ticks, with the H-LSTM's cells by name, and one tick of the model
//! on one frame — the training graph's own forward at `B = T = 1`, so closed
//! loop and training agree to the bit. (The forward-only step that hands out
//! the activation at every runtime `Act` point is [`super::super::fstep`].)
use super::losses::N_TERMS;
use super::{A3Model, BatchData, RunOpts, LOG_TAU_TD};
use crate::train::api::{ParamStore, TickView};
use faer::Par;

/// One LSTM cell's state, f32.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CellState {
    /// Hidden state.
    pub h: Vec<f32>,
    /// Cell state.
    pub c: Vec<f32>,
}

impl CellState {
    fn zeros(n: usize) -> Self {
        CellState {
            h: vec![0.0; n],
            c: vec![0.0; n],
        }
    }
}

/// Closed-loop recurrent state (all cells), f32.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepState {
    /// LSTM_TD.
    pub td: CellState,
    /// LSTM_BU (zeros for A²RNN).
    pub bu: CellState,
    /// LSTM_J.
    pub j: CellState,
    /// LSTM_shared.
    pub shared: CellState,
    /// Ticks stepped since the episode began.
    pub tick: usize,
    /// The last joint prediction (normalised), fed back while `tick < blind_ticks`.
    pub jhat: Vec<f32>,
    /// The episode's first frame, shown again while `tick < blind_ticks` with
    /// `blind_frames`.
    pub first_frame: Vec<u8>,
}

impl A3Model {
    /// The state at the first tick of an episode.
    pub(super) fn zero_step_state(&self) -> StepState {
        let (h, hs) = (
            self.cfg.lstm_hidden as usize,
            self.cfg.shared_hidden as usize,
        );
        StepState {
            td: CellState::zeros(h),
            bu: CellState::zeros(h),
            j: CellState::zeros(h),
            shared: CellState::zeros(hs),
            tick: 0,
            jhat: Vec::new(),
            first_frame: Vec::new(),
        }
    }

    /// The frame the model sees this tick (`img×img×3` of `image`): the
    /// episode's first frame while `blind_frames` holds it (kept in `state`).
    pub(crate) fn shown_frame<'a>(&self, state: &'a mut StepState, image: &'a [u8]) -> &'a [u8] {
        let img = self.cfg.img as usize;
        let fl = img * img * 3;
        if self.blind_frames && state.tick == 0 {
            state.first_frame = image[..fl].to_vec();
        }
        if self.blind_frames && state.tick < self.blind_ticks {
            &state.first_frame[..fl]
        } else {
            &image[..fl]
        }
    }

    /// One closed-loop tick on `image` (u8, `img×img×3`) and the normalised `joints`.
    pub(super) fn step_once(
        &self,
        params: &ParamStore,
        state: &mut StepState,
        image: &[u8],
        joints: &[f32],
    ) -> TickView {
        let nj = self.cfg.joints as usize;
        let shown = self.shown_frame(state, image);
        let data = BatchData::<f32> {
            b: 1,
            t: 1,
            images: shown.iter().map(|&v| v as f32 / 255.0).collect(),
            joints: joints[..nj].to_vec(),
            cube_px: vec![[f32::NAN; 2]],
        };
        let opts = RunOpts {
            weights: [0.0; N_TERMS],
            sigma2: 0.1,
            learn_tau_td: params.index(LOG_TAU_TD).is_some(),
            tau_td: self.cfg.tau_td as f64,
            joint_noise: 0.0,
            image_noise: 0.0,
            noise_seed: 0,
            blind_ticks: self.blind_ticks,
            blind_frames: false,
        };
        self.run(
            &params.names,
            &params.values,
            None,
            &data,
            &opts,
            Some(state),
            Par::Seq,
        )
        .last
    }
}
