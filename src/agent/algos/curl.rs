//! `curl`: CURL (Laskin, Srinivas and Abbeel 2020, docs/algorithm.md#curl): RAD's SAC from random
//! crops with a contrastive loss on the critic encoder. The query is the online encoder's features
//! of the observation's crop (the one the critic saw), the key the target (momentum) encoder's of
//! an independent crop of the same observation, scored through a learned bilinear W; InfoNCE over
//! the batch, the other samples' keys the negatives. Its gradients reach the encoder and W.
use super::{Algorithm, Aux, AuxBatch, AuxiliaryLoss, MeanStd, Style, Term, Views};
use crate::agent::AgentConfig;
use crate::backend::{InfoNceBwd, InfoNceFwd, InfoNceScratch, Ops, View};
use crate::nn::{Init, Kind, ParamSet, ParamSpec};
use crate::{Error, Result};

pub const CURL: Algorithm = Algorithm {
    name: "curl",
    views: Views {
        obs: 1,
        next: 1,
        positive: true,
    },
    preset: |_| PRESET,
    terms: &[Term {
        name: "curl_loss",
        weight_key: None,
        weight: 1.0,
    }],
    aux: Some(Aux {
        build: |b, cfg, seed| Ok(Box::new(Curl::new(b, cfg, seed)?)),
        targets: false,
        // CURL's code steps the contrastive loss after the critic, the actor and the EMA, with
        // two Adams over the encoder (one of the encoder's, one over CURL's module, which holds
        // the encoder too).
        after_target: true,
        encoder_optimisers: 2,
    }),
    flops: |cfg| {
        let (b, f) = (cfg.batch as f64, cfg.feature_dim as f64);
        2.0 * 3.0 * (b * f * f + b * b * f)
    },
    style: Style {
        colour: [140, 86, 75],
        table1: true,
        paper_table1: Some(("CURL", PAPER_TABLE1)),
        paper_table2: &[],
    },
};

/// CURL's settings where they differ from the shared presets: random crops of 100-pixel renders
/// to 84 on every task (the shared presets translate on five). Its other values (rates with
/// cheetah's 2e-4, encoder tau 0.05, critic tau 0.01, the temperature's 1e-4 and beta 0.5,
/// actor and target every 2) are the shared ones.
const PRESET: &[(&str, &str)] = &[("augmentation", "\"crop\""), ("image_size", "100")];

/// CURL's column of the PCR paper's Table 1 (from the CURL paper): (task, 100k, 500k).
const PAPER_TABLE1: &[(&str, MeanStd, MeanStd)] = &[
    ("finger-spin", (767.0, 56.0), (926.0, 45.0)),
    ("cartpole-swingup", (582.0, 146.0), (841.0, 45.0)),
    ("reacher-easy", (538.0, 233.0), (929.0, 44.0)),
    ("cheetah-run", (299.0, 48.0), (518.0, 28.0)),
    ("walker-walk", (403.0, 24.0), (902.0, 43.0)),
    ("ball_in_cup-catch", (769.0, 43.0), (959.0, 27.0)),
];

/// W and the loss's buffers.
pub struct Curl {
    set: ParamSet,
    w: View,
    w_grad: View,
    scratch: InfoNceScratch,
    dz: View,
    weight: f32,
    n: usize,
    f: usize,
}

impl Curl {
    fn new(b: &mut dyn Ops, cfg: &AgentConfig, seed: u64) -> Result<Self> {
        let (n, f) = (cfg.batch, cfg.feature_dim);
        let mut s = ParamSpec::new();
        // CURL draws W with torch.rand: uniform in [0, 1).
        s.add(
            "w",
            &[f, f],
            Kind::Weight,
            Init::Uniform { lo: 0.0, hi: 1.0 },
        )?;
        let set = ParamSet::new(b, s, seed)?;
        let p = set.get("w", &[f, f])?;
        let mut alloc = |len: usize| -> Result<View> { Ok(b.alloc_f32(len)?.view()) };
        Ok(Self {
            w: p.value,
            w_grad: p.grad,
            scratch: InfoNceScratch {
                kw: alloc(n * f)?,
                prob: alloc(n * n)?,
                dlogits: alloc(n * n)?,
                dlk: alloc(n * f)?,
            },
            dz: alloc(n * f)?,
            weight: cfg.weights.first().copied().unwrap_or(1.0),
            set,
            n,
            f,
        })
    }
}

impl AuxiliaryLoss for Curl {
    fn params(&self) -> &ParamSet {
        &self.set
    }

    fn grads(&mut self, b: &mut dyn Ops, x: &AuxBatch) -> Result<View> {
        let (n, f) = (self.n, self.f);
        let key = x
            .zbar_pos
            .ok_or_else(|| Error::Train("CURL's loss without its positive view".into()))?;
        b.infonce_fwd(InfoNceFwd {
            q: x.z,
            k: key,
            w: self.w,
            loss: x.stats.slice(0, 1),
            scratch: self.scratch,
            n,
            f,
        })?;
        b.infonce_bwd(InfoNceBwd {
            q: x.z,
            k: key,
            w: self.w,
            scratch: self.scratch,
            scale: self.weight,
            dq: self.dz,
            dw: self.w_grad,
            n,
            f,
            acc: false,
        })?;
        Ok(self.dz)
    }
}
