//! The model configuration: the one home of every A³RNN dimension and variant flag.
//!
//! Trainer, quantizer, blob format and runtime all import [`ModelConfig`]; nothing
//! else defines a model dimension. Defaults follow `shared/design/model.md`.

use serde::{Deserialize, Serialize};

/// Compile-time capacities of the runtime. A blob whose config exceeds any of
/// them is refused at parse time, so static buffers can be sized from these.
pub mod cap {
    /// Input image height and width (pixels).
    pub const IMG: usize = 64;
    /// Input image channels (RGB).
    pub const IMG_C: usize = 3;
    /// Feature map side after the stride-2 trunk conv.
    pub const FEAT: usize = 32;
    /// Largest channel count of any conv layer.
    pub const MAX_CH: usize = 32;
    /// Largest number of BU attention channels.
    pub const MAX_N_BU: usize = 16;
    /// Largest number of TD queries.
    pub const MAX_N_TD: usize = 4;
    /// Largest token width (d_model).
    pub const MAX_D: usize = 32;
    /// Largest feed-forward width inside the Transformer.
    pub const MAX_FFN: usize = 64;
    /// Largest LSTM hidden size (modality cells and shared cell).
    pub const MAX_HIDDEN: usize = 64;
    /// Joint state width (7 Panda joints + gripper).
    pub const JOINTS: usize = 8;
    /// Largest number of tensors a blob may carry.
    /// (A³RNN with per-row requantization of its 27 weights uses 120.)
    pub const MAX_TENSORS: usize = 128;
}

/// The six model variants of the paper's Table II.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Variant {
    /// The proposed model: Transformer fusion, every loss term.
    A3rnn = 0,
    /// A²RNN: no BU branch, `q_A = q_TD`, TD-heatmap reconstruction.
    A2rnn = 1,
    /// (1): Transformer + peripheral reconstruction only.
    V1 = 2,
    /// (2): + foveal reconstruction.
    V2 = 3,
    /// (3): + consistency regularisation.
    V3 = 4,
    /// (4): MLP fusion instead of the Transformer, every loss term.
    V4 = 5,
}

impl Variant {
    /// All variants, in Table II order.
    pub const ALL: [Variant; 6] = [
        Variant::A2rnn,
        Variant::V1,
        Variant::V2,
        Variant::V3,
        Variant::V4,
        Variant::A3rnn,
    ];

    /// Decode the on-wire/blob byte.
    pub fn from_u8(b: u8) -> Option<Variant> {
        Some(match b {
            0 => Variant::A3rnn,
            1 => Variant::A2rnn,
            2 => Variant::V1,
            3 => Variant::V2,
            4 => Variant::V3,
            5 => Variant::V4,
            _ => return None,
        })
    }

    /// The CLI name (`--variant`).
    pub fn name(self) -> &'static str {
        match self {
            Variant::A3rnn => "a3rnn",
            Variant::A2rnn => "a2rnn",
            Variant::V1 => "v1",
            Variant::V2 => "v2",
            Variant::V3 => "v3",
            Variant::V4 => "v4",
        }
    }

    /// Parse a CLI name.
    pub fn from_name(s: &str) -> Option<Variant> {
        Variant::ALL.into_iter().find(|v| v.name() == s)
    }

    /// How BU and TD are fused into the amalgamated queries.
    pub fn fusion(self) -> Fusion {
        match self {
            Variant::A2rnn => Fusion::None,
            Variant::V4 => Fusion::Mlp,
            _ => Fusion::Transformer,
        }
    }

    /// Whether the model has a BU branch (BU head, LSTM_BU) at all.
    pub fn has_bu(self) -> bool {
        self != Variant::A2rnn
    }

    /// Which loss terms are on, per Table II.
    pub fn losses(self) -> LossSwitches {
        let (fov, cons, spatial) = match self {
            Variant::A2rnn => (false, true, false),
            Variant::V1 => (false, false, false),
            Variant::V2 => (true, false, false),
            Variant::V3 => (true, true, false),
            Variant::V4 | Variant::A3rnn => (true, true, true),
        };
        LossSwitches {
            body: true,
            peripheral: true,
            foveal: fov,
            consistency: cons,
            spatial,
        }
    }
}

/// How BU pseudo-queries and TD queries become the amalgamated queries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fusion {
    /// `q_A = q_TD` (A²RNN).
    None,
    /// `q_A = MLP(q_TD ⊕ q_BU)` (variant 4).
    Mlp,
    /// Transformer encoder-decoder (A³RNN).
    Transformer,
}

/// Which loss terms a variant trains with (model.md §5, Table II).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LossSwitches {
    /// Joint MSE.
    pub body: bool,
    /// Peripheral (whole next image) reconstruction.
    pub peripheral: bool,
    /// Foveal patch reconstruction at both TD point sides.
    pub foveal: bool,
    /// BU coordinate consistency + TD foveal consistency (A²RNN: TD coordinate consistency).
    pub consistency: bool,
    /// Movement hinge + bounds term.
    pub spatial: bool,
}

/// Every dimension and hyperparameter the control path needs.
///
/// Temperatures are stored as `f32` here because they are *training*
/// hyperparameters; the fixed-point runtime never reads them at run time —
/// the quantizer folds them into requantization multipliers in the blob.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Which variant of Table II.
    pub variant: Variant,
    /// Input image side (square), pixels.
    pub img: u16,
    /// Trunk conv 1 output channels (stride 2).
    pub trunk1: u16,
    /// Trunk conv 2 output channels.
    pub trunk2: u16,
    /// Number of BU attention channels, N_BU.
    pub n_bu: u16,
    /// TD feature width and Transformer d_model, D_TD.
    pub d_td: u16,
    /// Number of TD queries, N_TD.
    pub n_td: u16,
    /// Attention heads in the Transformer.
    pub heads: u16,
    /// Feed-forward width inside the Transformer (and the fusion MLP of variant 4).
    pub ffn: u16,
    /// Hidden width of the TD query MLP.
    pub query_hidden: u16,
    /// Hidden size of each modality LSTM.
    pub lstm_hidden: u16,
    /// Hidden size of the shared LSTM.
    pub shared_hidden: u16,
    /// Joint state width (7 joints + gripper).
    pub joints: u16,
    /// BU spatial-softmax temperature τ_BU.
    pub tau_bu: f32,
    /// TD attention temperature τ_TD (the scores are divided by √D_TD · τ_TD).
    pub tau_td: f32,
}

impl Default for ModelConfig {
    fn default() -> Self {
        ModelConfig {
            variant: Variant::A3rnn,
            img: 64,
            trunk1: 16,
            trunk2: 32,
            n_bu: 16,
            d_td: 32,
            n_td: 4,
            heads: 2,
            ffn: 64,
            query_hidden: 64,
            lstm_hidden: 32,
            shared_hidden: 64,
            joints: 8,
            tau_bu: 1e-2,
            tau_td: 1e-2,
        }
    }
}

/// How many dimension fields a [`ModelConfig`] has.
pub const N_DIMS: usize = 12;

/// The names of the dimension fields, in the order of [`ModelConfig::dims`].
pub const DIM_NAMES: [&str; N_DIMS] = [
    "img",
    "trunk1",
    "trunk2",
    "n_bu",
    "d_td",
    "n_td",
    "heads",
    "ffn",
    "query_hidden",
    "lstm_hidden",
    "shared_hidden",
    "joints",
];

/// Why a config cannot run on this runtime build.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// A dimension exceeds its compiled capacity or is zero.
    Dimension {
        /// Field name.
        field: &'static str,
        /// Value found.
        value: u16,
        /// Largest value allowed.
        max: u16,
    },
    /// `d_td` is not a multiple of `heads`.
    HeadSplit,
    /// A temperature is not a finite positive number.
    Temperature,
}

impl ModelConfig {
    /// Feature map side (the trunk halves the image once).
    pub fn feat(&self) -> usize {
        self.img as usize / 2
    }

    /// Per-head width of the Transformer.
    pub fn head_dim(&self) -> usize {
        (self.d_td / self.heads.max(1)) as usize
    }

    /// The dimension fields in their one order ([`DIM_NAMES`]): the blob header
    /// stores them in this order and `a3 inspect` prints them in it.
    pub fn dims(&self) -> [u16; N_DIMS] {
        [
            self.img,
            self.trunk1,
            self.trunk2,
            self.n_bu,
            self.d_td,
            self.n_td,
            self.heads,
            self.ffn,
            self.query_hidden,
            self.lstm_hidden,
            self.shared_hidden,
            self.joints,
        ]
    }

    /// The inverse of [`ModelConfig::dims`]: a config from its dimension fields.
    /// Unchecked: call [`ModelConfig::validate`] on the result.
    pub fn from_dims(variant: Variant, dims: [u16; N_DIMS], tau_bu: f32, tau_td: f32) -> Self {
        let [img, trunk1, trunk2, n_bu, d_td, n_td, heads, ffn, query_hidden, lstm_hidden, shared_hidden, joints] =
            dims;
        ModelConfig {
            variant,
            img,
            trunk1,
            trunk2,
            n_bu,
            d_td,
            n_td,
            heads,
            ffn,
            query_hidden,
            lstm_hidden,
            shared_hidden,
            joints,
            tau_bu,
            tau_td,
        }
    }

    /// Check every dimension against the runtime's compiled capacities.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let caps = [
            cap::IMG,
            cap::MAX_CH,
            cap::MAX_CH,
            cap::MAX_N_BU,
            cap::MAX_D,
            cap::MAX_N_TD,
            cap::MAX_D,
            cap::MAX_FFN,
            cap::MAX_FFN,
            cap::MAX_HIDDEN,
            cap::MAX_HIDDEN,
            cap::JOINTS,
        ];
        let checks = DIM_NAMES.into_iter().zip(self.dims()).zip(caps);
        for ((field, value), max) in checks {
            if value == 0 || value as usize > max {
                return Err(ConfigError::Dimension {
                    field,
                    value,
                    max: max as u16,
                });
            }
        }
        if !self.img.is_multiple_of(2) {
            return Err(ConfigError::Dimension {
                field: "img",
                value: self.img,
                max: cap::IMG as u16,
            });
        }
        if !self.d_td.is_multiple_of(self.heads) {
            return Err(ConfigError::HeadSplit);
        }
        let ok = |t: f32| t.is_finite() && t > 0.0;
        if !ok(self.tau_bu) || !ok(self.tau_td) {
            return Err(ConfigError::Temperature);
        }
        Ok(())
    }
}

/// Per-dimension min/max normalisation bounds of the joint state, taken from
/// the training sequences and stored with the model (model.md §1).
///
/// Normalised value: `(j − min) / (max − min)` in `[0, 1]`. The fixed-point
/// path never reads these floats per tick; the quantizer folds them into
/// integer affine maps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct JointBounds {
    /// Smallest value per dimension.
    pub min: [f32; cap::JOINTS],
    /// Largest value per dimension.
    pub max: [f32; cap::JOINTS],
}

impl JointBounds {
    /// Normalise one joint vector to `[0, 1]` (f32 reference / trainer side).
    /// A dimension with `max == min` maps to 0.
    pub fn normalize(&self, j: &[f32; cap::JOINTS]) -> [f32; cap::JOINTS] {
        let mut out = [0.0; cap::JOINTS];
        for i in 0..cap::JOINTS {
            let r = self.max[i] - self.min[i];
            out[i] = if r > 0.0 {
                (j[i] - self.min[i]) / r
            } else {
                0.0
            };
        }
        out
    }

    /// Inverse of [`JointBounds::normalize`].
    pub fn denormalize(&self, n: &[f32; cap::JOINTS]) -> [f32; cap::JOINTS] {
        let mut out = [0.0; cap::JOINTS];
        for i in 0..cap::JOINTS {
            out[i] = self.min[i] + n[i] * (self.max[i] - self.min[i]);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_fits_capacities() {
        assert_eq!(ModelConfig::default().validate(), Ok(()));
    }

    #[test]
    fn oversized_dimension_is_named() {
        let c = ModelConfig {
            n_bu: 17,
            ..Default::default()
        };
        assert_eq!(
            c.validate(),
            Err(ConfigError::Dimension {
                field: "n_bu",
                value: 17,
                max: 16
            })
        );
    }

    #[test]
    fn variant_names_round_trip() {
        for v in Variant::ALL {
            assert_eq!(Variant::from_name(v.name()), Some(v));
            assert_eq!(Variant::from_u8(v as u8), Some(v));
        }
    }

    #[test]
    fn table_ii_switches() {
        assert!(!Variant::V1.losses().foveal);
        assert!(Variant::V2.losses().foveal && !Variant::V2.losses().consistency);
        assert!(Variant::V3.losses().consistency && !Variant::V3.losses().spatial);
        assert!(Variant::A3rnn.losses().spatial);
        assert_eq!(Variant::V4.fusion(), Fusion::Mlp);
        assert!(!Variant::A2rnn.has_bu());
    }
}
