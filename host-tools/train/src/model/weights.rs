//! Typed views of the model's tensors, resolved once per run from the
//! [`ParamStore`](super::super::api::ParamStore)'s names: the weights as
//! `Weights<&[S]>`, the gradients (same layout) as `Weights<&mut [S]>`, so every
//! part borrows its own tensors by name and the gradient of each is a disjoint
//! `&mut` (no index juggling). Grouped like the parameter names' prefixes
//! (`cnn.`, `fusion.enc.`, `hlstm.td.` …). A tensor the variant does not use is
//! an empty slice.
use super::{rec, LOG_TAU_TD};
use a3rnn_runtime::config::ModelConfig;
use a3rnn_runtime::params::Param;

/// A weight and its bias (linear, conv, LayerNorm gain and bias).
#[derive(Debug, Default)]
pub(super) struct Lin<T> {
    pub(super) w: T,
    pub(super) b: T,
}

/// An LSTM cell's `weight_ih`, `weight_hh`, `bias`.
#[derive(Debug, Default)]
pub(super) struct Cell<T> {
    pub(super) wih: T,
    pub(super) whh: T,
    pub(super) b: T,
}

/// A multi-head attention's packed input projection (`[3d, d]`: Q, K, V) and
/// output projection.
#[derive(Debug, Default)]
pub(super) struct Mha<T> {
    pub(super) inp: Lin<T>,
    pub(super) out: Lin<T>,
}

/// A feed-forward block's two linears.
#[derive(Debug, Default)]
pub(super) struct Ffn<T> {
    pub(super) l1: Lin<T>,
    pub(super) l2: Lin<T>,
}

/// One Transformer layer (`fusion.enc.` has no `cross`, `ln3`).
#[derive(Debug, Default)]
pub(super) struct Layer<T> {
    pub(super) ln1: Lin<T>,
    pub(super) sa: Mha<T>,
    pub(super) ln2: Lin<T>,
    pub(super) ca: Mha<T>,
    pub(super) ln3: Lin<T>,
    pub(super) ffn: Ffn<T>,
    pub(super) norm: Lin<T>,
}

/// A reconstruction decoder: `ConvT` then the output conv (`rec.per.`, `rec.fov.`).
#[derive(Debug, Default)]
pub(super) struct Rec<T> {
    pub(super) up: Lin<T>,
    pub(super) out: Lin<T>,
}

/// Every tensor of the model.
#[derive(Debug, Default)]
pub(super) struct Weights<T> {
    pub(super) trunk1: Lin<T>,
    pub(super) trunk2: Lin<T>,
    pub(super) bu_head: Lin<T>,
    pub(super) td_head: Lin<T>,
    pub(super) query1: Lin<T>,
    pub(super) query2: Lin<T>,
    pub(super) bu_embed: T,
    pub(super) td_embed: T,
    pub(super) enc: Layer<T>,
    pub(super) dec: Layer<T>,
    pub(super) mlp1: Lin<T>,
    pub(super) mlp2: Lin<T>,
    pub(super) lstm_td: Cell<T>,
    pub(super) lstm_bu: Cell<T>,
    pub(super) lstm_j: Cell<T>,
    pub(super) lstm_s: Cell<T>,
    pub(super) head_td: Lin<T>,
    pub(super) head_bu: Lin<T>,
    pub(super) head_j: Lin<T>,
    pub(super) per: Rec<T>,
    pub(super) fov: Rec<T>,
    /// `attn.log_tau_td` when the store has it.
    pub(super) log_tau: Option<T>,
}

/// The weights of a run.
pub(super) type W<'a, S> = Weights<&'a [S]>;
/// The gradients of a run (added into).
pub(super) type G<'a, S> = Weights<&'a mut [S]>;

/// Hands out each named tensor once.
struct Slots<'n, T> {
    names: &'n [String],
    slots: Vec<Option<T>>,
    cfg: &'n ModelConfig,
}

impl<T: Default> Slots<'_, T> {
    fn name(&mut self, n: &str) -> Option<T> {
        let i = self.names.iter().position(|x| x == n)?;
        self.slots[i].take()
    }
    fn p(&mut self, q: Param) -> T {
        match self.name(q.name()) {
            Some(v) => v,
            None => {
                assert!(
                    !q.used_by(self.cfg),
                    "parameter {} missing from the store",
                    q.name()
                );
                T::default()
            }
        }
    }
    fn lin(&mut self, w: Param, b: Param) -> Lin<T> {
        Lin {
            w: self.p(w),
            b: self.p(b),
        }
    }
    fn cell(&mut self, wih: Param, whh: Param, b: Param) -> Cell<T> {
        Cell {
            wih: self.p(wih),
            whh: self.p(whh),
            b: self.p(b),
        }
    }
    fn mha(&mut self, [iw, ib, ow, ob]: [Param; 4]) -> Mha<T> {
        Mha {
            inp: self.lin(iw, ib),
            out: self.lin(ow, ob),
        }
    }
    fn ffn(&mut self, [w1, b1, w2, b2]: [Param; 4]) -> Ffn<T> {
        Ffn {
            l1: self.lin(w1, b1),
            l2: self.lin(w2, b2),
        }
    }
    fn rec(&mut self, [w0, b0, w2, b2]: [&str; 4]) -> Rec<T> {
        let mut t = |n: &str| self.name(n).unwrap_or_default();
        Rec {
            up: Lin { w: t(w0), b: t(b0) },
            out: Lin { w: t(w2), b: t(b2) },
        }
    }
}

impl<T: Default> Weights<T> {
    /// The tensors `values` (one per name of `names`, in store order) by part.
    /// Panics when a tensor `cfg` uses is missing.
    pub(super) fn resolve(
        cfg: &ModelConfig,
        names: &[String],
        values: impl IntoIterator<Item = T>,
    ) -> Self {
        use Param::*;
        let mut s = Slots {
            names,
            slots: values.into_iter().map(Some).collect(),
            cfg,
        };
        Weights {
            trunk1: s.lin(Trunk1W, Trunk1B),
            trunk2: s.lin(Trunk2W, Trunk2B),
            bu_head: s.lin(BuHeadW, BuHeadB),
            td_head: s.lin(TdHeadW, TdHeadB),
            query1: s.lin(QueryW1, QueryB1),
            query2: s.lin(QueryW2, QueryB2),
            bu_embed: s.p(BuEmbed),
            td_embed: s.p(TdEmbed),
            enc: Layer {
                ln1: s.lin(EncLn1W, EncLn1B),
                sa: s.mha([EncSaInW, EncSaInB, EncSaOutW, EncSaOutB]),
                ln2: s.lin(EncLn2W, EncLn2B),
                ca: Mha::default(),
                ln3: Lin::default(),
                ffn: s.ffn([EncFfnW1, EncFfnB1, EncFfnW2, EncFfnB2]),
                norm: s.lin(EncNormW, EncNormB),
            },
            dec: Layer {
                ln1: s.lin(DecLn1W, DecLn1B),
                sa: s.mha([DecSaInW, DecSaInB, DecSaOutW, DecSaOutB]),
                ln2: s.lin(DecLn2W, DecLn2B),
                ca: s.mha([DecCaInW, DecCaInB, DecCaOutW, DecCaOutB]),
                ln3: s.lin(DecLn3W, DecLn3B),
                ffn: s.ffn([DecFfnW1, DecFfnB1, DecFfnW2, DecFfnB2]),
                norm: s.lin(DecNormW, DecNormB),
            },
            mlp1: s.lin(FuseMlpW1, FuseMlpB1),
            mlp2: s.lin(FuseMlpW2, FuseMlpB2),
            lstm_td: s.cell(LstmTdWih, LstmTdWhh, LstmTdB),
            lstm_bu: s.cell(LstmBuWih, LstmBuWhh, LstmBuB),
            lstm_j: s.cell(LstmJWih, LstmJWhh, LstmJB),
            lstm_s: s.cell(LstmSWih, LstmSWhh, LstmSB),
            head_td: s.lin(HeadTdW, HeadTdB),
            head_bu: s.lin(HeadBuW, HeadBuB),
            head_j: s.lin(HeadJW, HeadJB),
            per: s.rec([rec::PER0_W, rec::PER0_B, rec::PER2_W, rec::PER2_B]),
            fov: s.rec([rec::FOV0_W, rec::FOV0_B, rec::FOV2_W, rec::FOV2_B]),
            log_tau: s.name(LOG_TAU_TD),
        }
    }
}
