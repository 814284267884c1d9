//! Activation points: the non-parameter tensors whose quantization the
//! quantizer measures on calibration frames and the runtime needs to
//! requantize between layers.
//!
//! Only their quantization parameters are stored (the activations themselves
//! live in the runtime's static buffers); lookup tables (sigmoid, tanh, exp)
//! are compiled into the runtime, not stored. The ids are the blob's encoding:
//! **append only** — a new point goes at the end, so older blobs keep parsing.
//! Every entry is optional in the blob; the runtime's plan checks at boot that
//! the points it uses are present (see [`crate::blob::Blob::act`]).

macro_rules! acts {
    ($($(#[$doc:meta])* $v:ident = $name:literal,)*) => {
        /// An activation point of the control path, in blob id order.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
        #[repr(u16)]
        pub enum Act { $($(#[$doc])* $v,)* }

        impl Act {
            /// All activation points, in id order.
            pub const ALL: &'static [Act] = &[$(Act::$v,)*];

            /// A stable, human-readable name (for `a3 inspect` and reports).
            pub const fn name(self) -> &'static str {
                match self { $(Act::$v => $name,)* }
            }
        }
    };
}

acts! {
    /// Camera image scaled to `[0, 1]`.
    Image = "in.image",
    /// Joint state, min-max normalised to `[0, 1]` with the blob's bounds.
    Joints = "in.joints",
    /// Trunk conv 1 output (after LeakyReLU).
    Trunk1 = "cnn.trunk1",
    /// Trunk conv 2 output (after LeakyReLU).
    Trunk2 = "cnn.trunk2",
    /// BU head logits `f_BU`.
    BuFeat = "cnn.bu_head",
    /// TD feature map `f_TD` (after LeakyReLU).
    TdFeat = "cnn.td_head",
    /// BU spatial-softmax maps `m_BU`.
    BuMap = "a3.bu_map",
    /// BU attention points `pt_BU`.
    BuPoints = "a3.bu_points",
    /// BU pseudo-queries `q_BU`.
    BuQueries = "a3.bu_queries",
    /// TD query MLP hidden layer (after LeakyReLU).
    QueryHidden = "query_mlp.0",
    /// TD queries `q_TD`.
    TdQueries = "query_mlp.2",
    /// Encoder input tokens (pseudo-queries + slot embedding).
    EncIn = "fusion.enc.in",
    /// Encoder pre-LN 1 output.
    EncLn1 = "fusion.enc.ln1",
    /// Encoder Q, K, V projections.
    EncQkv = "fusion.enc.self_attn.qkv",
    /// Encoder attention probabilities.
    EncProbs = "fusion.enc.self_attn.probs",
    /// Encoder attention context (probabilities × V).
    EncCtx = "fusion.enc.self_attn.ctx",
    /// Encoder residual after self-attention.
    EncRes1 = "fusion.enc.res1",
    /// Encoder pre-LN 2 output.
    EncLn2 = "fusion.enc.ln2",
    /// Encoder FFN hidden layer (after ReLU).
    EncFfnHidden = "fusion.enc.ffn.hidden",
    /// Encoder residual after the FFN.
    EncRes2 = "fusion.enc.res2",
    /// Encoder final LN output (the encoded BU tokens).
    EncOut = "fusion.enc.norm",
    /// Decoder input tokens (TD queries + slot embedding).
    DecIn = "fusion.dec.in",
    /// Decoder pre-LN 1 output.
    DecLn1 = "fusion.dec.ln1",
    /// Decoder self-attention Q, K, V projections.
    DecQkv = "fusion.dec.self_attn.qkv",
    /// Decoder self-attention probabilities.
    DecProbs = "fusion.dec.self_attn.probs",
    /// Decoder self-attention context.
    DecCtx = "fusion.dec.self_attn.ctx",
    /// Decoder residual after self-attention.
    DecRes1 = "fusion.dec.res1",
    /// Decoder pre-LN 2 output.
    DecLn2 = "fusion.dec.ln2",
    /// Decoder cross-attention Q, K, V projections.
    DecCaQkv = "fusion.dec.cross_attn.qkv",
    /// Decoder cross-attention probabilities.
    DecCaProbs = "fusion.dec.cross_attn.probs",
    /// Decoder cross-attention context.
    DecCaCtx = "fusion.dec.cross_attn.ctx",
    /// Decoder residual after cross-attention.
    DecRes2 = "fusion.dec.res2",
    /// Decoder pre-LN 3 output.
    DecLn3 = "fusion.dec.ln3",
    /// Decoder FFN hidden layer (after ReLU).
    DecFfnHidden = "fusion.dec.ffn.hidden",
    /// Decoder residual after the FFN.
    DecRes3 = "fusion.dec.res3",
    /// Decoder final LN output: the amalgamated queries `q_A`.
    DecOut = "fusion.dec.norm",
    /// Variant (4) fusion MLP hidden layer.
    FuseHidden = "fusion.mlp.0",
    /// Variant (4) fusion MLP output `q_A`.
    FuseOut = "fusion.mlp.2",
    /// TD attention scores `q_A · f_TD / (√D · τ_TD)`.
    TdScores = "a3.td_scores",
    /// TD attention maps.
    TdMap = "a3.td_map",
    /// TD attention points `pt_TD`.
    TdPoints = "a3.td_points",
    /// LSTM_TD gate pre-activations.
    LstmTdGates = "hlstm.td.gates",
    /// LSTM_TD cell state.
    LstmTdCell = "hlstm.td.c",
    /// LSTM_TD hidden state.
    LstmTdHidden = "hlstm.td.h",
    /// LSTM_BU gate pre-activations.
    LstmBuGates = "hlstm.bu.gates",
    /// LSTM_BU cell state.
    LstmBuCell = "hlstm.bu.c",
    /// LSTM_BU hidden state.
    LstmBuHidden = "hlstm.bu.h",
    /// LSTM_J gate pre-activations.
    LstmJGates = "hlstm.j.gates",
    /// LSTM_J cell state.
    LstmJCell = "hlstm.j.c",
    /// LSTM_J hidden state.
    LstmJHidden = "hlstm.j.h",
    /// Shared LSTM gate pre-activations.
    LstmSGates = "hlstm.shared.gates",
    /// Shared LSTM cell state.
    LstmSCell = "hlstm.shared.c",
    /// Shared LSTM hidden state.
    LstmSHidden = "hlstm.shared.h",
    /// Predicted next TD points.
    PredTd = "head.td",
    /// Predicted next BU points.
    PredBu = "head.bu",
    /// Predicted next joints (normalised; de-normalised with the blob's bounds).
    PredJoints = "head.j",
}

/// Number of activation points.
pub const N_ACTS: usize = Act::ALL.len();

impl Act {
    /// Decode a blob id.
    pub fn from_index(i: u16) -> Option<Act> {
        Act::ALL.get(i as usize).copied()
    }

    /// Look a point up by its name.
    pub fn from_name(name: &str) -> Option<Act> {
        Act::ALL.iter().copied().find(|a| a.name() == name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn act_ids_and_names_round_trip() {
        for (i, a) in Act::ALL.iter().enumerate() {
            assert_eq!(*a as usize, i);
            assert_eq!(Act::from_index(i as u16), Some(*a));
            assert_eq!(Act::from_name(a.name()), Some(*a));
        }
        assert_eq!(Act::from_index(N_ACTS as u16), None);
    }
}
