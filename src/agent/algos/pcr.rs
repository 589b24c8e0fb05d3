//! PCR (docs/algorithm.md#losses): RAD's SAC with an auxiliary loss on the critic encoder's
//! features. A dynamics model h (MLP + LayerNorm) on `[z_t | a_t]`, the prediction term
//! `L_pred = cos(q_alpha(h(z_t, a_t)), zbar_{t+1})` and the consistency term against
//! `zhat_{t+1} = h(zbar_t, a_t)`: cosine through q_beta (`pcr`), InfoNCE through q_beta and a
//! bilinear W (`pcr-contrastive`), or none (`pcr-no-cons`).
use super::{Algorithm, Aux, AuxBatch, AuxiliaryLoss, MeanStd, Style, Term, Views};
use crate::agent::AgentConfig;
use crate::backend::{Cols, CosineBwd, InfoNceBwd, InfoNceFwd, InfoNceScratch, Ops, View};
use crate::nn::{Init, Kind, LayerNorm, Mlp, MlpShape, ParamSet, ParamSpec};
use crate::Result;

/// L_pred, weighed by `lambda_pred`.
const PRED: Term = Term {
    name: "pred_loss",
    weight_key: Some("lambda_pred"),
    weight: 1.0,
};

/// The consistency term (cosine or InfoNCE), weighed by `lambda_cons`.
const CONS: Term = Term {
    name: "cons_loss",
    weight_key: Some("lambda_cons"),
    weight: 1.0,
};

/// `pcr`: L_pred and the cosine consistency term.
pub const PCR: Algorithm = Algorithm {
    name: "pcr",
    views: Views::ONE,
    preset: |_| &[],
    terms: &[PRED, CONS],
    aux: Some(Aux::before_target(|b, cfg, seed| {
        Ok(Box::new(Pcr::new(b, cfg, seed, ConsKind::Cosine)?))
    })),
    flops: |cfg| flops(cfg, ConsKind::Cosine),
    style: Style {
        colour: [214, 39, 40],
        table1: true,
        paper_table1: Some(("Ours", PAPER_TABLE1)),
        paper_table2: &table2(0),
    },
};

/// `pcr-no-cons`: L_pred alone.
pub const PCR_NO_CONS: Algorithm = Algorithm {
    name: "pcr-no-cons",
    views: Views::ONE,
    preset: |_| &[],
    terms: &[PRED],
    aux: Some(Aux::before_target(|b, cfg, seed| {
        Ok(Box::new(Pcr::new(b, cfg, seed, ConsKind::None)?))
    })),
    flops: |cfg| flops(cfg, ConsKind::None),
    style: Style {
        colour: [44, 160, 44],
        table1: false,
        paper_table1: None,
        paper_table2: &table2(1),
    },
};

/// `pcr-contrastive`: L_pred and InfoNCE in place of the cosine consistency term.
pub const PCR_CONTRASTIVE: Algorithm = Algorithm {
    name: "pcr-contrastive",
    aux: Some(Aux::before_target(|b, cfg, seed| {
        Ok(Box::new(Pcr::new(b, cfg, seed, ConsKind::InfoNce)?))
    })),
    flops: |cfg| flops(cfg, ConsKind::InfoNce),
    style: Style {
        colour: [148, 103, 189],
        table1: false,
        paper_table1: None,
        paper_table2: &table2(2),
    },
    ..PCR
};

/// The paper's Table 1, column "Ours" (PCR from pixels, five seeds): (task, 100k, 500k).
const PAPER_TABLE1: &[(&str, MeanStd, MeanStd)] = &[
    ("finger-spin", (933.0, 60.0), (985.0, 3.0)),
    ("cartpole-swingup", (839.0, 20.0), (875.0, 4.0)),
    ("reacher-easy", (443.0, 96.0), (842.0, 94.0)),
    ("cheetah-run", (507.0, 52.0), (750.0, 35.0)),
    ("walker-walk", (540.0, 59.0), (878.0, 18.0)),
    ("ball_in_cup-catch", (936.0, 14.0), (968.0, 3.0)),
];

/// The paper's Table 2 (DMControl100k, means only as printed): (task, [pcr, pcr-no-cons,
/// pcr-contrastive]). Its PCR row differs from Table 1's "Ours" at 100k (e.g. finger-spin 980.3
/// against 933): reports show both as the paper prints them.
const PAPER_TABLE2: [(&str, [f64; 3]); 6] = [
    ("finger-spin", [980.3, 751.5, 971.5]),
    ("cartpole-swingup", [839.3, 817.3, 772.4]),
    ("reacher-easy", [455.0, 688.1, 578.8]),
    ("cheetah-run", [503.6, 489.4, 469.5]),
    ("walker-walk", [524.5, 506.7, 425.4]),
    ("ball_in_cup-catch", [936.0, 914.5, 931.1]),
];

/// Column `k` of [`PAPER_TABLE2`].
const fn table2(k: usize) -> [(&'static str, f64); 6] {
    let t = &PAPER_TABLE2;
    [
        (t[0].0, t[0].1[k]),
        (t[1].0, t[1].1[k]),
        (t[2].0, t[2].1[k]),
        (t[3].0, t[3].1[k]),
        (t[4].0, t[4].1[k]),
        (t[5].0, t[5].1[k]),
    ]
}

/// Which consistency term.
#[derive(Clone, Copy, PartialEq, Eq)]
enum ConsKind {
    None,
    Cosine,
    InfoNce,
}

/// Per update, with G the aux hidden size: h forward twice (target and online) and backward
/// once, q_alpha forward and backward; q_beta forward and backward where there is a consistency
/// term; InfoNCE's three products of B x F x F and B x B x F.
fn flops(cfg: &AgentConfig, term: ConsKind) -> f64 {
    let (b, a, f, g) = (
        cfg.batch as f64,
        cfg.action_dim as f64,
        cfg.feature_dim as f64,
        cfg.aux_hidden as f64,
    );
    let d_fwd = (f + a) * g + g * f;
    let p_fwd = 2.0 * f * g;
    let mut x = b * (d_fwd + d_fwd + p_fwd + 2.0 * p_fwd + 2.0 * d_fwd);
    if term != ConsKind::None {
        x += b * (p_fwd + 2.0 * p_fwd);
    }
    if term == ConsKind::InfoNce {
        x += 3.0 * (b * f * f + b * b * f);
    }
    2.0 * x
}

/// The consistency term's head and buffers.
enum Consistency {
    None,
    /// Cosine through q_beta.
    Cosine {
        head: Mlp,
        dc: View,
    },
    /// InfoNCE through q_beta and W.
    InfoNce {
        head: Mlp,
        dc: View,
        w: View,
        w_grad: View,
        scratch: InfoNceScratch,
    },
}

pub struct Pcr {
    set: ParamSet,
    /// h on the online features (with gradient) and on the target features (without).
    dyn_on: Mlp,
    ln_on: LayerNorm,
    dyn_tg: Mlp,
    ln_tg: LayerNorm,
    /// q_alpha.
    pred: Mlp,
    cons: Consistency,
    lambda_pred: f32,
    lambda_cons: f32,
    in_on: View,
    in_tg: View,
    dp: View,
    dh: View,
    dz: View,
    n: usize,
    f: usize,
    a: usize,
}

impl Pcr {
    fn new<B: Ops + ?Sized>(
        b: &mut B,
        cfg: &AgentConfig,
        seed: u64,
        term: ConsKind,
    ) -> Result<Self> {
        let (n, a, f, h) = (cfg.batch, cfg.action_dim, cfg.feature_dim, cfg.aux_hidden);
        let dynamics = MlpShape::new(f + a, &[h], f);
        let head = MlpShape::new(f, &[h], f);
        let mut s = ParamSpec::new();
        Mlp::register(&mut s, "dyn", &dynamics)?;
        LayerNorm::register(&mut s, "dyn_ln", f)?;
        Mlp::register(&mut s, "pred", &head)?;
        if term != ConsKind::None {
            Mlp::register(&mut s, "cons", &head)?;
        }
        if term == ConsKind::InfoNce {
            s.add("w", &[f, f], Kind::Weight, Init::Orthogonal { gain: 1.0 })?;
        }
        let set = ParamSet::new(b, s, seed)?;
        let alloc = |b: &mut B, len: usize| -> Result<View> { Ok(b.alloc_f32(len)?.view()) };
        let dyn_on = Mlp::new(b, &set, "dyn", &dynamics, n, true)?;
        let ln_on = LayerNorm::new(b, &set, "dyn_ln", f, n)?;
        let dyn_tg = Mlp::new(b, &set, "dyn", &dynamics, n, false)?;
        let ln_tg = LayerNorm::new(b, &set, "dyn_ln", f, n)?;
        let pred = Mlp::new(b, &set, "pred", &head, n, true)?;
        let cons = match term {
            ConsKind::None => Consistency::None,
            ConsKind::Cosine => Consistency::Cosine {
                head: Mlp::new(b, &set, "cons", &head, n, true)?,
                dc: alloc(b, n * f)?,
            },
            ConsKind::InfoNce => {
                let p = set.get("w", &[f, f])?;
                Consistency::InfoNce {
                    head: Mlp::new(b, &set, "cons", &head, n, true)?,
                    dc: alloc(b, n * f)?,
                    w: p.value,
                    w_grad: p.grad,
                    scratch: InfoNceScratch {
                        kw: alloc(b, n * f)?,
                        prob: alloc(b, n * n)?,
                        dlogits: alloc(b, n * n)?,
                        dlk: alloc(b, n * f)?,
                    },
                }
            }
        };
        Ok(Self {
            in_on: alloc(b, n * (f + a))?,
            in_tg: alloc(b, n * (f + a))?,
            dp: alloc(b, n * f)?,
            dh: alloc(b, n * f)?,
            dz: alloc(b, n * f)?,
            dyn_on,
            ln_on,
            dyn_tg,
            ln_tg,
            pred,
            cons,
            lambda_pred: cfg.weights[0],
            lambda_cons: cfg.weights.get(1).copied().unwrap_or(0.0),
            set,
            n,
            f,
            a,
        })
    }
}

impl AuxiliaryLoss for Pcr {
    fn params(&self) -> &ParamSet {
        &self.set
    }

    fn grads(&mut self, b: &mut dyn Ops, x: &AuxBatch) -> Result<View> {
        let (n, f, a) = (self.n, self.f, self.a);
        let (zbar_t, zbar_next) = match (x.zbar_t, x.zbar_next) {
            (Some(t), Some(next)) => (t, next),
            _ => return Err(crate::Error::Train("PCR's loss without its targets".into())),
        };
        // zhat_{t+1} = h(zbar_t, a_t) with the current h, no gradient.
        let zhat = if x.frozen_targets {
            self.ln_tg.output(n)
        } else {
            b.concat(zbar_t, x.act, self.in_tg, Cols { n, fa: f, fb: a })?;
            let ht = self.dyn_tg.forward(b, self.in_tg, n)?;
            self.ln_tg.forward(b, ht, n)?
        };
        b.concat(x.z, x.act, self.in_on, Cols { n, fa: f, fb: a })?;
        let ho = self.dyn_on.forward(b, self.in_on, n)?;
        let hz = self.ln_on.forward(b, ho, n)?;
        let p = self.pred.forward(b, hz, n)?;
        b.cosine_fwd(p, zbar_next, x.stats.slice(0, 1), n, f)?;
        b.cosine_bwd(CosineBwd {
            p,
            t: zbar_next,
            scale: self.lambda_pred,
            dp: self.dp,
            n,
            f,
            acc: false,
        })?;
        let dh_pred = self.pred.backward_dx(b, self.dp, false)?;
        b.copy(dh_pred, self.dh)?;
        let lambda = self.lambda_cons;
        let cons_head = match &mut self.cons {
            Consistency::None => None,
            Consistency::Cosine { head, dc } => {
                let c = head.forward(b, hz, n)?;
                b.cosine_fwd(c, zhat, x.stats.slice(1, 1), n, f)?;
                b.cosine_bwd(CosineBwd {
                    p: c,
                    t: zhat,
                    scale: lambda,
                    dp: *dc,
                    n,
                    f,
                    acc: false,
                })?;
                Some((head, *dc))
            }
            Consistency::InfoNce {
                head,
                dc,
                w,
                w_grad,
                scratch,
            } => {
                let c = head.forward(b, hz, n)?;
                b.infonce_fwd(InfoNceFwd {
                    q: c,
                    k: zhat,
                    w: *w,
                    loss: x.stats.slice(1, 1),
                    scratch: *scratch,
                    n,
                    f,
                })?;
                b.infonce_bwd(InfoNceBwd {
                    q: c,
                    k: zhat,
                    w: *w,
                    scratch: *scratch,
                    scale: lambda,
                    dq: *dc,
                    dw: *w_grad,
                    n,
                    f,
                    acc: false,
                })?;
                Some((head, *dc))
            }
        };
        if let Some((head, dc)) = cons_head {
            let dh_cons = head.backward_dx(b, dc, false)?;
            b.add(dh_cons, self.dh)?;
        }
        let dho = self.ln_on.backward(b, self.dh, false)?;
        let dcat = self.dyn_on.backward_dx(b, dho, false)?;
        b.split(dcat, Some(self.dz), None, Cols { n, fa: f, fb: a }, false)?;
        // dyn_tg and ln_tg ran without gradients: their tensors' gradients are dyn_on's alone.
        Ok(self.dz)
    }
}
