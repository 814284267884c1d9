//! The model's control-path parameters: one table, the one home of their
//! names and shapes.
//!
//! The trainer's safetensors checkpoints use exactly these names (PyTorch
//! conventions: conv weights OIHW, linear weights `[out, in]`, LSTM gate order
//! i, f, g, o), the quantizer reads them by these names, and the blob's tensor
//! table refers to them by their index in [`Param`]. Reconstruction decoders
//! are training-only and live under the trainer's own `rec.` prefix.

use crate::config::{Fusion, ModelConfig};

/// Largest tensor rank.
pub const MAX_RANK: usize = 4;

macro_rules! params {
    ($($(#[$doc:meta])* $v:ident = $name:literal,)*) => {
        /// Every control-path parameter tensor, in blob order.
        #[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
        #[repr(u16)]
        pub enum Param { $($(#[$doc])* $v,)* }

        impl Param {
            /// All parameters, in blob order.
            pub const ALL: &'static [Param] = &[$(Param::$v,)*];

            /// The stable checkpoint name.
            pub const fn name(self) -> &'static str {
                match self { $(Param::$v => $name,)* }
            }
        }
    };
}

params! {
    /// Trunk conv 1 weight `[trunk1, 3, 3, 3]`.
    Trunk1W = "cnn.trunk1.weight",
    /// Trunk conv 1 bias `[trunk1]`.
    Trunk1B = "cnn.trunk1.bias",
    /// Trunk conv 2 weight `[trunk2, trunk1, 3, 3]`.
    Trunk2W = "cnn.trunk2.weight",
    /// Trunk conv 2 bias `[trunk2]`.
    Trunk2B = "cnn.trunk2.bias",
    /// BU head weight `[n_bu, trunk2, 3, 3]`.
    BuHeadW = "cnn.bu_head.weight",
    /// BU head bias `[n_bu]`.
    BuHeadB = "cnn.bu_head.bias",
    /// TD head weight `[d_td, trunk2, 3, 3]`.
    TdHeadW = "cnn.td_head.weight",
    /// TD head bias `[d_td]`.
    TdHeadB = "cnn.td_head.bias",
    /// TD query MLP layer 1 `[query_hidden, shared_hidden]`.
    QueryW1 = "query_mlp.0.weight",
    /// `[query_hidden]`.
    QueryB1 = "query_mlp.0.bias",
    /// TD query MLP layer 2 `[n_td·d_td, query_hidden]`.
    QueryW2 = "query_mlp.2.weight",
    /// `[n_td·d_td]`.
    QueryB2 = "query_mlp.2.bias",
    /// Learned slot embedding of the BU tokens `[n_bu, d_td]`.
    BuEmbed = "fusion.bu_embed",
    /// Learned slot embedding of the TD tokens `[n_td, d_td]`.
    TdEmbed = "fusion.td_embed",
    /// Encoder pre-LN 1 gain `[d]`.
    EncLn1W = "fusion.enc.ln1.weight",
    /// Encoder pre-LN 1 bias `[d]`.
    EncLn1B = "fusion.enc.ln1.bias",
    /// Encoder self-attention Q,K,V projection `[3d, d]`.
    EncSaInW = "fusion.enc.self_attn.in_proj_weight",
    /// `[3d]`.
    EncSaInB = "fusion.enc.self_attn.in_proj_bias",
    /// Encoder self-attention output projection `[d, d]`.
    EncSaOutW = "fusion.enc.self_attn.out_proj.weight",
    /// `[d]`.
    EncSaOutB = "fusion.enc.self_attn.out_proj.bias",
    /// Encoder pre-LN 2 gain `[d]`.
    EncLn2W = "fusion.enc.ln2.weight",
    /// `[d]`.
    EncLn2B = "fusion.enc.ln2.bias",
    /// Encoder FFN layer 1 `[ffn, d]`.
    EncFfnW1 = "fusion.enc.ffn.0.weight",
    /// `[ffn]`.
    EncFfnB1 = "fusion.enc.ffn.0.bias",
    /// Encoder FFN layer 2 `[d, ffn]`.
    EncFfnW2 = "fusion.enc.ffn.2.weight",
    /// `[d]`.
    EncFfnB2 = "fusion.enc.ffn.2.bias",
    /// Encoder final LN gain `[d]`.
    EncNormW = "fusion.enc.norm.weight",
    /// `[d]`.
    EncNormB = "fusion.enc.norm.bias",
    /// Decoder pre-LN 1 (self-attention) gain `[d]`.
    DecLn1W = "fusion.dec.ln1.weight",
    /// `[d]`.
    DecLn1B = "fusion.dec.ln1.bias",
    /// Decoder self-attention Q,K,V projection `[3d, d]`.
    DecSaInW = "fusion.dec.self_attn.in_proj_weight",
    /// `[3d]`.
    DecSaInB = "fusion.dec.self_attn.in_proj_bias",
    /// `[d, d]`.
    DecSaOutW = "fusion.dec.self_attn.out_proj.weight",
    /// `[d]`.
    DecSaOutB = "fusion.dec.self_attn.out_proj.bias",
    /// Decoder pre-LN 2 (cross-attention) gain `[d]`.
    DecLn2W = "fusion.dec.ln2.weight",
    /// `[d]`.
    DecLn2B = "fusion.dec.ln2.bias",
    /// Decoder cross-attention Q,K,V projection `[3d, d]` (Q from TD, K/V from BU).
    DecCaInW = "fusion.dec.cross_attn.in_proj_weight",
    /// `[3d]`.
    DecCaInB = "fusion.dec.cross_attn.in_proj_bias",
    /// `[d, d]`.
    DecCaOutW = "fusion.dec.cross_attn.out_proj.weight",
    /// `[d]`.
    DecCaOutB = "fusion.dec.cross_attn.out_proj.bias",
    /// Decoder pre-LN 3 (FFN) gain `[d]`.
    DecLn3W = "fusion.dec.ln3.weight",
    /// `[d]`.
    DecLn3B = "fusion.dec.ln3.bias",
    /// Decoder FFN layer 1 `[ffn, d]`.
    DecFfnW1 = "fusion.dec.ffn.0.weight",
    /// `[ffn]`.
    DecFfnB1 = "fusion.dec.ffn.0.bias",
    /// Decoder FFN layer 2 `[d, ffn]`.
    DecFfnW2 = "fusion.dec.ffn.2.weight",
    /// `[d]`.
    DecFfnB2 = "fusion.dec.ffn.2.bias",
    /// Decoder final LN gain `[d]`.
    DecNormW = "fusion.dec.norm.weight",
    /// `[d]`.
    DecNormB = "fusion.dec.norm.bias",
    /// Variant (4) fusion MLP layer 1 `[ffn, (n_td + n_bu)·d]`.
    FuseMlpW1 = "fusion.mlp.0.weight",
    /// `[ffn]`.
    FuseMlpB1 = "fusion.mlp.0.bias",
    /// Variant (4) fusion MLP layer 2 `[n_td·d, ffn]`.
    FuseMlpW2 = "fusion.mlp.2.weight",
    /// `[n_td·d]`.
    FuseMlpB2 = "fusion.mlp.2.bias",
    /// LSTM_TD input weights `[4h, 2·n_td + shared_hidden]`.
    LstmTdWih = "hlstm.td.weight_ih",
    /// LSTM_TD recurrent weights `[4h, h]`.
    LstmTdWhh = "hlstm.td.weight_hh",
    /// LSTM_TD bias `[4h]` (one bias: PyTorch's `bias_ih + bias_hh`).
    LstmTdB = "hlstm.td.bias",
    /// LSTM_BU input weights `[4h, 2·n_bu + shared_hidden]`.
    LstmBuWih = "hlstm.bu.weight_ih",
    /// `[4h, h]`.
    LstmBuWhh = "hlstm.bu.weight_hh",
    /// `[4h]`.
    LstmBuB = "hlstm.bu.bias",
    /// LSTM_J input weights `[4h, joints + shared_hidden]`.
    LstmJWih = "hlstm.j.weight_ih",
    /// `[4h, h]`.
    LstmJWhh = "hlstm.j.weight_hh",
    /// `[4h]`.
    LstmJB = "hlstm.j.bias",
    /// Shared LSTM input weights `[4·shared_hidden, (2 or 3)·h]` (h_TD ⊕ h_BU ⊕ h_J).
    LstmSWih = "hlstm.shared.weight_ih",
    /// `[4·shared_hidden, shared_hidden]`.
    LstmSWhh = "hlstm.shared.weight_hh",
    /// `[4·shared_hidden]`.
    LstmSB = "hlstm.shared.bias",
    /// TD point prediction head `[2·n_td, h]`.
    HeadTdW = "head.td.weight",
    /// `[2·n_td]`.
    HeadTdB = "head.td.bias",
    /// BU point prediction head `[2·n_bu, h]`.
    HeadBuW = "head.bu.weight",
    /// `[2·n_bu]`.
    HeadBuB = "head.bu.bias",
    /// Joint prediction head `[joints, h]`.
    HeadJW = "head.j.weight",
    /// `[joints]`.
    HeadJB = "head.j.bias",
}

/// A tensor shape: `rank` leading entries of `dims` are meaningful.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    /// Number of dimensions.
    pub rank: u8,
    /// Dimensions, outermost first; unused entries are 0.
    pub dims: [u32; MAX_RANK],
}

impl Shape {
    /// Build from a slice of at most [`MAX_RANK`] dims.
    pub const fn of(d: &[usize]) -> Shape {
        let mut dims = [0u32; MAX_RANK];
        let mut i = 0;
        while i < d.len() {
            dims[i] = d[i] as u32;
            i += 1;
        }
        Shape {
            rank: d.len() as u8,
            dims,
        }
    }

    /// The meaningful dims.
    pub fn dims(&self) -> &[u32] {
        // The blob parser refuses a rank above MAX_RANK; `get` keeps this
        // total anyway (no panic path), an impossible rank reading as none.
        self.dims.get(..self.rank as usize).unwrap_or(&[])
    }

    /// Number of elements.
    pub fn numel(&self) -> usize {
        self.dims().iter().map(|&d| d as usize).product()
    }
}

impl Param {
    /// Look a parameter up by its checkpoint name.
    pub fn from_name(name: &str) -> Option<Param> {
        Param::ALL.iter().copied().find(|p| p.name() == name)
    }

    /// Decode a blob index.
    pub fn from_index(i: u16) -> Option<Param> {
        Param::ALL.get(i as usize).copied()
    }

    /// Whether `cfg`'s variant has this parameter.
    pub fn used_by(self, cfg: &ModelConfig) -> bool {
        use Param::*;
        let bu = cfg.variant.has_bu();
        let fusion = cfg.variant.fusion();
        match self {
            BuHeadW | BuHeadB | LstmBuWih | LstmBuWhh | LstmBuB | HeadBuW | HeadBuB => bu,
            FuseMlpW1 | FuseMlpB1 | FuseMlpW2 | FuseMlpB2 => fusion == Fusion::Mlp,
            p if (BuEmbed..=DecNormB).contains(&p) => fusion == Fusion::Transformer,
            _ => true,
        }
    }

    /// The shape this parameter must have under `cfg`.
    pub fn shape(self, cfg: &ModelConfig) -> Shape {
        use Param::*;
        let c = |v: u16| v as usize;
        let (t1, t2, nbu, d, ntd) = (
            c(cfg.trunk1),
            c(cfg.trunk2),
            c(cfg.n_bu),
            c(cfg.d_td),
            c(cfg.n_td),
        );
        let (ffn, qh, h, hs, nj) = (
            c(cfg.ffn),
            c(cfg.query_hidden),
            c(cfg.lstm_hidden),
            c(cfg.shared_hidden),
            c(cfg.joints),
        );
        let modalities = if cfg.variant.has_bu() { 3 } else { 2 };
        match self {
            Trunk1W => Shape::of(&[t1, 3, 3, 3]),
            Trunk1B => Shape::of(&[t1]),
            Trunk2W => Shape::of(&[t2, t1, 3, 3]),
            Trunk2B => Shape::of(&[t2]),
            BuHeadW => Shape::of(&[nbu, t2, 3, 3]),
            BuHeadB => Shape::of(&[nbu]),
            TdHeadW => Shape::of(&[d, t2, 3, 3]),
            TdHeadB => Shape::of(&[d]),
            QueryW1 => Shape::of(&[qh, hs]),
            QueryB1 => Shape::of(&[qh]),
            QueryW2 => Shape::of(&[ntd * d, qh]),
            QueryB2 => Shape::of(&[ntd * d]),
            BuEmbed => Shape::of(&[nbu, d]),
            TdEmbed => Shape::of(&[ntd, d]),
            EncSaInW | DecSaInW | DecCaInW => Shape::of(&[3 * d, d]),
            EncSaInB | DecSaInB | DecCaInB => Shape::of(&[3 * d]),
            EncSaOutW | DecSaOutW | DecCaOutW => Shape::of(&[d, d]),
            EncFfnW1 | DecFfnW1 => Shape::of(&[ffn, d]),
            EncFfnB1 | DecFfnB1 => Shape::of(&[ffn]),
            EncFfnW2 | DecFfnW2 => Shape::of(&[d, ffn]),
            EncLn1W | EncLn1B | EncSaOutB | EncLn2W | EncLn2B | EncFfnB2 | EncNormW | EncNormB
            | DecLn1W | DecLn1B | DecSaOutB | DecLn2W | DecLn2B | DecCaOutB | DecLn3W | DecLn3B
            | DecFfnB2 | DecNormW | DecNormB => Shape::of(&[d]),
            FuseMlpW1 => Shape::of(&[ffn, (ntd + nbu) * d]),
            FuseMlpB1 => Shape::of(&[ffn]),
            FuseMlpW2 => Shape::of(&[ntd * d, ffn]),
            FuseMlpB2 => Shape::of(&[ntd * d]),
            LstmTdWih => Shape::of(&[4 * h, 2 * ntd + hs]),
            LstmBuWih => Shape::of(&[4 * h, 2 * nbu + hs]),
            LstmJWih => Shape::of(&[4 * h, nj + hs]),
            LstmTdWhh | LstmBuWhh | LstmJWhh => Shape::of(&[4 * h, h]),
            LstmTdB | LstmBuB | LstmJB => Shape::of(&[4 * h]),
            LstmSWih => Shape::of(&[4 * hs, modalities * h]),
            LstmSWhh => Shape::of(&[4 * hs, hs]),
            LstmSB => Shape::of(&[4 * hs]),
            HeadTdW => Shape::of(&[2 * ntd, h]),
            HeadTdB => Shape::of(&[2 * ntd]),
            HeadBuW => Shape::of(&[2 * nbu, h]),
            HeadBuB => Shape::of(&[2 * nbu]),
            HeadJW => Shape::of(&[nj, h]),
            HeadJB => Shape::of(&[nj]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Variant;

    #[test]
    fn names_are_unique_and_round_trip() {
        for (i, p) in Param::ALL.iter().enumerate() {
            assert_eq!(Param::from_name(p.name()), Some(*p));
            assert_eq!(Param::from_index(i as u16), Some(*p));
            assert_eq!(*p as usize, i);
        }
    }

    #[test]
    fn variants_select_their_fusion_parameters() {
        let mut cfg = ModelConfig::default();
        assert!(Param::DecCaInW.used_by(&cfg) && !Param::FuseMlpW1.used_by(&cfg));
        cfg.variant = Variant::V4;
        assert!(!Param::DecCaInW.used_by(&cfg) && Param::FuseMlpW1.used_by(&cfg));
        cfg.variant = Variant::A2rnn;
        assert!(!Param::BuHeadW.used_by(&cfg) && !Param::EncLn1W.used_by(&cfg));
        assert_eq!(Param::LstmSWih.shape(&cfg).dims(), &[256, 64]);
    }
}
