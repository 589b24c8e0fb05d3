//! `drq`: DrQ (Yarats, Kostrikov and Fergus 2020, "Image Augmentation Is All You Need",
//! docs/algorithm.md#drq): the agent's SAC core from pixels under random shifts, with the TD target
//! averaged over K = 2 augmented views of each next observation and the critic loss summed over
//! M = 2 views of each observation; no auxiliary loss.
use super::{Algorithm, MeanStd, Style, Views};

pub const DRQ: Algorithm = Algorithm {
    name: "drq",
    views: Views {
        obs: 2,
        next: 2,
        positive: false,
    },
    preset: |_| PRESET,
    terms: &[],
    aux: None,
    flops: |_| 0.0,
    style: Style {
        colour: [255, 127, 14],
        table1: true,
        paper_table1: Some(("DrQ", PAPER_TABLE1)),
        paper_table2: &[],
    },
};

/// DrQ's settings where they differ from the shared presets (its `config.yaml` and `drq.py`):
/// 84-pixel renders shifted by up to 4, tanh after the encoder's LayerNorm, convs initialised
/// orthogonal over all their taps, the policy's exact tanh log-determinant (its `SquashedNormal`),
/// one rate of 1e-3 for every network and task, the temperature's
/// Adam at that rate with PyTorch's default betas, and the whole critic (encoder included) tracked
/// at tau 0.01. Its action repeats are the PlaNet benchmark's, which the task presets already are.
const PRESET: &[(&str, &str)] = &[
    ("augmentation", "\"shift\""),
    ("image_size", "84"),
    ("encoder_tanh", "true"),
    ("conv_init", "\"orthogonal\""),
    ("squash", "\"exact\""),
    ("lr", "1e-3"),
    ("alpha_lr", "1e-3"),
    ("alpha_beta1", "0.9"),
    ("critic_tau", "0.01"),
    ("encoder_tau", "0.01"),
];

/// DrQ's column of the PCR paper's Table 1 (from the DrQ paper, five seeds): (task, 100k, 500k).
const PAPER_TABLE1: &[(&str, MeanStd, MeanStd)] = &[
    ("finger-spin", (901.0, 104.0), (938.0, 103.0)),
    ("cartpole-swingup", (759.0, 92.0), (868.0, 10.0)),
    ("reacher-easy", (601.0, 213.0), (942.0, 71.0)),
    ("cheetah-run", (344.0, 67.0), (660.0, 96.0)),
    ("walker-walk", (612.0, 164.0), (921.0, 45.0)),
    ("ball_in_cup-catch", (913.0, 53.0), (963.0, 9.0)),
];
