//! The model's layer graph, declared once: which parameter tensors
//! ([`Param`]) and which activation points ([`Act`], whose blob entries carry
//! the layer's single multipliers and formats) make up each layer.
//!
//! Four readers walk these tables instead of spelling the lists out: the
//! runtime's boot-time plan (`step::plan`), the quantizer's blob spec
//! (`a3rnn-quantize`'s `build_spec`), and the trainer's typed weight views and
//! its f32 step (`a3rnn-train`'s `model/weights.rs`, `model/step.rs`). Each
//! reader keeps what is its own (kernel choice, formats, buffer wiring); what
//! a layer *is* lives here. Plain `const` data: no allocation, no iterators,
//! nothing to run at boot.
//!
//! A layer's `name` is the prefix its parameters share (checked by
//! `every_parameter_is_in_one_layer_under_its_prefix`); the plan names it when
//! a blob's shapes do not fit, the trainer's views group by it.

use crate::blob::Act;
use crate::params::Param;
use Param::*;

/// A weight and its bias (a dense or conv layer; a LayerNorm's gain and bias).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Linear {
    /// The weight (a LayerNorm's gain).
    pub w: Param,
    /// The bias.
    pub b: Param,
}

/// A 3×3 convolution of the CNN (padding 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv {
    /// The parameters' prefix.
    pub name: &'static str,
    /// Weight (OIHW in the checkpoint) and bias.
    pub wb: Linear,
    /// The map it reads.
    pub input: Act,
    /// The map it writes.
    pub output: Act,
    /// Stride.
    pub stride: u8,
    /// LeakyReLU on the output.
    pub leaky: bool,
}

/// A dense layer `y = W x + b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dense {
    /// The parameters' prefix.
    pub name: &'static str,
    /// Weight `[out, in]` and bias.
    pub wb: Linear,
    /// Its output point.
    pub output: Act,
}

/// Two dense layers with an activation between them (PyTorch's
/// `Sequential` numbering: `.0`, activation, `.2`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mlp {
    /// The layers' common prefix.
    pub name: &'static str,
    /// First layer (its output is the hidden point).
    pub l1: Dense,
    /// Second layer.
    pub l2: Dense,
}

/// A LayerNorm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Norm {
    /// The parameters' prefix.
    pub name: &'static str,
    /// Gain and bias.
    pub wb: Linear,
    /// Its output point.
    pub output: Act,
}

/// A pre-LN attention sublayer `res = residual + out(attn(LN(residual), kv))`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Attn {
    /// The attention's prefix.
    pub name: &'static str,
    /// The pre-LayerNorm of the queries' tokens.
    pub ln: Norm,
    /// Packed Q, K, V projection `[3d, d]`.
    pub in_proj: Linear,
    /// Output projection `[d, d]`.
    pub out_proj: Linear,
    /// Q, K, V (their common format).
    pub qkv: Act,
    /// Attention weights (their entry carries the score exponent's multiplier).
    pub probs: Act,
    /// Context (probabilities × V; its entry carries the value multiplier).
    pub ctx: Act,
    /// The sublayer's output stream (its entry: the residual input's multiplier).
    pub res: Act,
    /// The residual input stream.
    pub residual: Act,
    /// Keys' and values' source: `None` for self-attention (the LN's output).
    pub kv: Option<Act>,
}

/// A pre-LN feed-forward sublayer `res = residual + W2 relu(W1 LN(residual))`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Ffn {
    /// The sublayer's prefix.
    pub name: &'static str,
    /// The pre-LayerNorm.
    pub ln: Norm,
    /// `[ffn, d]`.
    pub l1: Linear,
    /// Hidden layer (after ReLU).
    pub hidden: Act,
    /// `[d, ffn]`.
    pub l2: Linear,
    /// The sublayer's output stream.
    pub res: Act,
    /// The residual input stream.
    pub residual: Act,
}

/// One Transformer layer of the fusion (model.md §2.4) with its tokens.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TfLayer {
    /// Learned slot embedding added to the tokens.
    pub embed: Param,
    /// The tokens it takes (pseudo-queries or TD queries).
    pub tokens: Act,
    /// Tokens + embedding (its entry: the tokens' multiplier into it).
    pub input: Act,
    /// Self-attention.
    pub sa: Attn,
    /// Cross-attention (decoder only).
    pub ca: Option<Attn>,
    /// Feed-forward.
    pub ffn: Ffn,
    /// Final LayerNorm.
    pub norm: Norm,
}

/// An LSTM cell (gate order i, f, g, o).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Cell {
    /// The parameters' prefix.
    pub name: &'static str,
    /// Input weights `[4h, in]`.
    pub wih: Param,
    /// Recurrent weights `[4h, h]`.
    pub whh: Param,
    /// Bias `[4h]`.
    pub b: Param,
    /// Gate pre-activations.
    pub gates: Act,
    /// Cell state (its entry: the cell format `2^−k`).
    pub c: Act,
    /// Hidden state.
    pub h: Act,
}

const fn lin(w: Param, b: Param) -> Linear {
    Linear { w, b }
}

const fn norm(name: &'static str, w: Param, b: Param, output: Act) -> Norm {
    Norm {
        name,
        wb: lin(w, b),
        output,
    }
}

const fn dense(name: &'static str, w: Param, b: Param, output: Act) -> Dense {
    Dense {
        name,
        wb: lin(w, b),
        output,
    }
}

const fn conv(name: &'static str, wb: Linear, io: (Act, Act), stride: u8, leaky: bool) -> Conv {
    Conv {
        name,
        wb,
        input: io.0,
        output: io.1,
        stride,
        leaky,
    }
}

/// Trunk conv 1 (stride 2: image → feature map side).
pub const TRUNK1: Conv = conv(
    "cnn.trunk1",
    lin(Trunk1W, Trunk1B),
    (Act::Image, Act::Trunk1),
    2,
    true,
);
/// Trunk conv 2.
pub const TRUNK2: Conv = conv(
    "cnn.trunk2",
    lin(Trunk2W, Trunk2B),
    (Act::Trunk1, Act::Trunk2),
    1,
    true,
);
/// TD head: `f_TD`.
pub const TD_HEAD: Conv = conv(
    "cnn.td_head",
    lin(TdHeadW, TdHeadB),
    (Act::Trunk2, Act::TdFeat),
    1,
    true,
);
/// BU head: the BU logits `f_BU` (no activation).
pub const BU_HEAD: Conv = conv(
    "cnn.bu_head",
    lin(BuHeadW, BuHeadB),
    (Act::Trunk2, Act::BuFeat),
    1,
    false,
);

/// The TD query MLP (LeakyReLU between): `h_shared → q_TD`.
pub const QUERY_MLP: Mlp = Mlp {
    name: "query_mlp",
    l1: dense("query_mlp.0", QueryW1, QueryB1, Act::QueryHidden),
    l2: dense("query_mlp.2", QueryW2, QueryB2, Act::TdQueries),
};

/// Variant (4)'s fusion MLP (LeakyReLU between): `q_TD ⊕ q_BU → q_A`.
pub const FUSION_MLP: Mlp = Mlp {
    name: "fusion.mlp",
    l1: dense("fusion.mlp.0", FuseMlpW1, FuseMlpB1, Act::FuseHidden),
    l2: dense("fusion.mlp.2", FuseMlpW2, FuseMlpB2, Act::FuseOut),
};

/// The encoder layer over the BU pseudo-queries.
pub const ENCODER: TfLayer = TfLayer {
    embed: BuEmbed,
    tokens: Act::BuQueries,
    input: Act::EncIn,
    sa: Attn {
        name: "fusion.enc.self_attn",
        ln: norm("fusion.enc.ln1", EncLn1W, EncLn1B, Act::EncLn1),
        in_proj: lin(EncSaInW, EncSaInB),
        out_proj: lin(EncSaOutW, EncSaOutB),
        qkv: Act::EncQkv,
        probs: Act::EncProbs,
        ctx: Act::EncCtx,
        res: Act::EncRes1,
        residual: Act::EncIn,
        kv: None,
    },
    ca: None,
    ffn: Ffn {
        name: "fusion.enc.ffn",
        ln: norm("fusion.enc.ln2", EncLn2W, EncLn2B, Act::EncLn2),
        l1: lin(EncFfnW1, EncFfnB1),
        hidden: Act::EncFfnHidden,
        l2: lin(EncFfnW2, EncFfnB2),
        res: Act::EncRes2,
        residual: Act::EncRes1,
    },
    norm: norm("fusion.enc.norm", EncNormW, EncNormB, Act::EncOut),
};

/// The decoder layer over the TD queries; its cross-attention reads the
/// encoder's output. Its final norm's output is `q_A`.
pub const DECODER: TfLayer = TfLayer {
    embed: TdEmbed,
    tokens: Act::TdQueries,
    input: Act::DecIn,
    sa: Attn {
        name: "fusion.dec.self_attn",
        ln: norm("fusion.dec.ln1", DecLn1W, DecLn1B, Act::DecLn1),
        in_proj: lin(DecSaInW, DecSaInB),
        out_proj: lin(DecSaOutW, DecSaOutB),
        qkv: Act::DecQkv,
        probs: Act::DecProbs,
        ctx: Act::DecCtx,
        res: Act::DecRes1,
        residual: Act::DecIn,
        kv: None,
    },
    ca: Some(Attn {
        name: "fusion.dec.cross_attn",
        ln: norm("fusion.dec.ln2", DecLn2W, DecLn2B, Act::DecLn2),
        in_proj: lin(DecCaInW, DecCaInB),
        out_proj: lin(DecCaOutW, DecCaOutB),
        qkv: Act::DecCaQkv,
        probs: Act::DecCaProbs,
        ctx: Act::DecCaCtx,
        res: Act::DecRes2,
        residual: Act::DecRes1,
        kv: Some(ENCODER.norm.output),
    }),
    ffn: Ffn {
        name: "fusion.dec.ffn",
        ln: norm("fusion.dec.ln3", DecLn3W, DecLn3B, Act::DecLn3),
        l1: lin(DecFfnW1, DecFfnB1),
        hidden: Act::DecFfnHidden,
        l2: lin(DecFfnW2, DecFfnB2),
        res: Act::DecRes3,
        residual: Act::DecRes2,
    },
    norm: norm("fusion.dec.norm", DecNormW, DecNormB, Act::DecOut),
};

/// LSTM_TD: `pt_TD ⊕ h_shared`.
pub const LSTM_TD: Cell = Cell {
    name: "hlstm.td",
    wih: LstmTdWih,
    whh: LstmTdWhh,
    b: LstmTdB,
    gates: Act::LstmTdGates,
    c: Act::LstmTdCell,
    h: Act::LstmTdHidden,
};
/// LSTM_BU: `pt_BU ⊕ h_shared`.
pub const LSTM_BU: Cell = Cell {
    name: "hlstm.bu",
    wih: LstmBuWih,
    whh: LstmBuWhh,
    b: LstmBuB,
    gates: Act::LstmBuGates,
    c: Act::LstmBuCell,
    h: Act::LstmBuHidden,
};
/// LSTM_J: `j ⊕ h_shared`.
pub const LSTM_J: Cell = Cell {
    name: "hlstm.j",
    wih: LstmJWih,
    whh: LstmJWhh,
    b: LstmJB,
    gates: Act::LstmJGates,
    c: Act::LstmJCell,
    h: Act::LstmJHidden,
};
/// LSTM_shared: `h_TD ⊕ h_BU ⊕ h_J`.
pub const LSTM_SHARED: Cell = Cell {
    name: "hlstm.shared",
    wih: LstmSWih,
    whh: LstmSWhh,
    b: LstmSB,
    gates: Act::LstmSGates,
    c: Act::LstmSCell,
    h: Act::LstmSHidden,
};
/// The four cells, in the order a tick runs them.
pub const CELLS: [Cell; 4] = [LSTM_TD, LSTM_BU, LSTM_J, LSTM_SHARED];

/// Next TD points (training only: the step does not run it).
pub const HEAD_TD: Dense = dense("head.td", HeadTdW, HeadTdB, Act::PredTd);
/// Next BU points (training only).
pub const HEAD_BU: Dense = dense("head.bu", HeadBuW, HeadBuB, Act::PredBu);
/// Next joints: the command.
pub const HEAD_J: Dense = dense("head.j", HeadJW, HeadJB, Act::PredJoints);

#[cfg(test)]
mod tests {
    use super::*;

    /// Every parameter of the declaration with the prefix of the layer that
    /// holds it, in declaration order.
    struct Declared {
        out: [(Param, &'static str); Param::ALL.len()],
        n: usize,
    }

    impl Declared {
        fn lin(&mut self, l: Linear, name: &'static str) {
            self.one(l.w, name);
            self.one(l.b, name);
        }
        fn one(&mut self, p: Param, name: &'static str) {
            self.out[self.n] = (p, name);
            self.n += 1;
        }
    }

    fn declared() -> Declared {
        let mut d = Declared {
            out: [(Trunk1W, ""); Param::ALL.len()],
            n: 0,
        };
        for c in [TRUNK1, TRUNK2, BU_HEAD, TD_HEAD] {
            d.lin(c.wb, c.name);
        }
        for m in [QUERY_MLP, FUSION_MLP] {
            d.lin(m.l1.wb, m.l1.name);
            d.lin(m.l2.wb, m.l2.name);
        }
        for t in [ENCODER, DECODER] {
            d.one(t.embed, "fusion.");
            for a in [Some(t.sa), t.ca].into_iter().flatten() {
                d.lin(a.ln.wb, a.ln.name);
                d.lin(a.in_proj, a.name);
                d.lin(a.out_proj, a.name);
            }
            d.lin(t.ffn.ln.wb, t.ffn.ln.name);
            d.lin(t.ffn.l1, t.ffn.name);
            d.lin(t.ffn.l2, t.ffn.name);
            d.lin(t.norm.wb, t.norm.name);
        }
        for c in CELLS {
            d.one(c.wih, c.name);
            d.one(c.whh, c.name);
            d.one(c.b, c.name);
        }
        for h in [HEAD_TD, HEAD_BU, HEAD_J] {
            d.lin(h.wb, h.name);
        }
        d
    }

    #[test]
    fn every_parameter_is_in_one_layer_under_its_prefix() {
        let d = declared();
        assert_eq!(d.n, Param::ALL.len());
        let decl = &d.out[..];
        for p in Param::ALL {
            let mut holders = decl.iter().filter(|(q, _)| q == p);
            let (_, name) = holders.next().expect("every parameter is declared");
            assert!(holders.next().is_none(), "{} declared twice", p.name());
            let rest = p.name().strip_prefix(name);
            assert!(
                rest.is_some_and(|r| name.ends_with('.') || r.starts_with('.')),
                "{} is not under its layer's prefix {name}",
                p.name()
            );
        }
    }

    #[test]
    fn each_sublayer_reads_the_stream_the_one_before_it_wrote() {
        for t in [ENCODER, DECODER] {
            assert_eq!(t.sa.residual, t.input);
            let last = t.ca.map_or(t.sa.res, |ca| {
                assert_eq!(ca.residual, t.sa.res);
                ca.res
            });
            assert_eq!(t.ffn.residual, last);
        }
        assert_eq!(QUERY_MLP.l2.output, DECODER.tokens);
        assert_eq!(TD_HEAD.input, TRUNK2.output);
        assert_eq!(BU_HEAD.input, TRUNK2.output);
        assert_eq!(TRUNK2.input, TRUNK1.output);
    }
}
