//! `rad`: SAC from pixels with data augmentation (Laskin et al. 2020), the base every other
//! variant adds to (docs/algorithm.md#variants): the agent's SAC core on one augmented view of
//! each observation and next observation, no auxiliary loss.
use super::{Algorithm, Style, Views};

pub const RAD: Algorithm = Algorithm {
    name: "rad",
    views: Views::ONE,
    preset: |_| &[],
    terms: &[],
    aux: None,
    flops: |_| 0.0,
    style: Style {
        colour: [31, 119, 180],
        table1: true,
        paper_table1: None,
        paper_table2: &[],
    },
};
