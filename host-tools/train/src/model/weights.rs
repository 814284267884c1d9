//! Typed views of the model's tensors, resolved once per run from the
//! [`ParamStore`](super::super::api::ParamStore)'s names: the weights as
//! `Weights<&[S]>`, the gradients (same layout) as `Weights<&mut [S]>`, so every
//! part borrows its own tensors by name and the gradient of each is a disjoint
//! `&mut` (no index juggling). Grouped like the parameter names' prefixes
//! (`cnn.`, `fusion.enc.`, `hlstm.td.` …). A tensor the variant does not use is
//! an empty slice.
use super::{rec, LOG_TAU_TD};
use a3rnn_runtime::config::ModelConfig;
use a3rnn_runtime::layers;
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

/// Hands out each named tensor (once: `get` may take it).
struct Slots<'c, F> {
    get: F,
    cfg: &'c ModelConfig,
}

impl<T: Default, F: FnMut(&str) -> Option<T>> Slots<'_, F> {
    fn name(&mut self, n: &str) -> Option<T> {
        (self.get)(n)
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
    fn lin(&mut self, l: layers::Linear) -> Lin<T> {
        Lin {
            w: self.p(l.w),
            b: self.p(l.b),
        }
    }
    fn cell(&mut self, l: &layers::Cell) -> Cell<T> {
        Cell {
            wih: self.p(l.wih),
            whh: self.p(l.whh),
            b: self.p(l.b),
        }
    }
    fn mha(&mut self, a: &layers::Attn) -> Mha<T> {
        Mha {
            inp: self.lin(a.in_proj),
            out: self.lin(a.out_proj),
        }
    }
    /// A Transformer layer. The trainer numbers a layer's pre-LNs in order,
    /// as the checkpoint names do: the self-attention's `ln1`, then the
    /// cross-attention's (decoder only) and the FFN's; the encoder's `ca` and
    /// `ln3` are empty.
    fn layer(&mut self, l: &layers::TfLayer) -> Layer<T> {
        let (ln1, sa) = (self.lin(l.sa.ln.wb), self.mha(&l.sa));
        let (ln_ca, ca) = match &l.ca {
            Some(ca) => (self.lin(ca.ln.wb), self.mha(ca)),
            None => Default::default(),
        };
        let ln_ffn = self.lin(l.ffn.ln.wb);
        let (ln2, ln3) = match l.ca {
            Some(_) => (ln_ca, ln_ffn),
            None => (ln_ffn, Lin::default()),
        };
        let ffn = Ffn {
            l1: self.lin(l.ffn.l1),
            l2: self.lin(l.ffn.l2),
        };
        Layer {
            ln1,
            sa,
            ln2,
            ca,
            ln3,
            ffn,
            norm: self.lin(l.norm.wb),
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
        let mut slots: Vec<Option<T>> = values.into_iter().map(Some).collect();
        Self::walk(cfg, |n| {
            let i = names.iter().position(|x| x == n)?;
            slots[i].take()
        })
    }

    /// Every tensor by part, from `get` (by name), walking the runtime's
    /// layer declaration (`a3rnn_runtime::layers`).
    fn walk(cfg: &ModelConfig, get: impl FnMut(&str) -> Option<T>) -> Self {
        use layers::*;
        let mut s = Slots { get, cfg };
        Weights {
            trunk1: s.lin(TRUNK1.wb),
            trunk2: s.lin(TRUNK2.wb),
            bu_head: s.lin(BU_HEAD.wb),
            td_head: s.lin(TD_HEAD.wb),
            query1: s.lin(QUERY_MLP.l1.wb),
            query2: s.lin(QUERY_MLP.l2.wb),
            bu_embed: s.p(ENCODER.embed),
            td_embed: s.p(DECODER.embed),
            enc: s.layer(&ENCODER),
            dec: s.layer(&DECODER),
            mlp1: s.lin(FUSION_MLP.l1.wb),
            mlp2: s.lin(FUSION_MLP.l2.wb),
            lstm_td: s.cell(&LSTM_TD),
            lstm_bu: s.cell(&LSTM_BU),
            lstm_j: s.cell(&LSTM_J),
            lstm_s: s.cell(&LSTM_SHARED),
            head_td: s.lin(HEAD_TD.wb),
            head_bu: s.lin(HEAD_BU.wb),
            head_j: s.lin(HEAD_J.wb),
            per: s.rec([rec::PER0_W, rec::PER0_B, rec::PER2_W, rec::PER2_B]),
            fov: s.rec([rec::FOV0_W, rec::FOV0_B, rec::FOV2_W, rec::FOV2_B]),
            log_tau: s.name(LOG_TAU_TD),
        }
    }
}

impl<'a, S> Weights<&'a [S]> {
    /// The weights of a store's `names` and `values`, borrowed in place: no
    /// allocation (the closed-loop step resolves them every tick).
    pub(super) fn view(cfg: &ModelConfig, names: &[String], values: &'a [Vec<S>]) -> Self {
        Self::walk(cfg, |n| {
            let i = names.iter().position(|x| x == n)?;
            values.get(i).map(|v| &v[..])
        })
    }
}
