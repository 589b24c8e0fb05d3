//! The paper's numbers as the variants' own files declare them (`agent::algos`, [`Style`]), and
//! the steps they are reported at.
use crate::agent::algos::Style;
use crate::config::Variant;

pub use crate::agent::algos::MeanStd;

/// The steps of the two benchmarks (DMControl100k and DMControl500k).
pub const TARGETS: [u64; 2] = [100_000, 500_000];

/// Keys that may differ between the seeds of one group without making it mixed: the seeds, where
/// it ran, and settings that change no number of a run (its outputs, and the checkpoint cadence:
/// a resume is bitwise the uninterrupted run). A run file written before one of them existed
/// leaves it out, which does not count as a difference either.
pub const IGNORED_KEYS: &[&str] = &[
    "seed",
    "eval_seed",
    "adapter",
    "backend",
    "tensorboard",
    "eval_video",
    "progress_every_s",
    "checkpoint_every",
    "checkpoint_keep",
];

/// The report style of the variant called `variant`, if it is one.
pub fn style(variant: &str) -> Option<&'static Style> {
    let v: Variant = variant.parse().ok()?;
    Some(&v.algo().style)
}

/// The variants with a column in Table 1, in the registry's order.
pub fn table1_variants() -> Vec<Variant> {
    Variant::all()
        .iter()
        .copied()
        .filter(|v| v.algo().style.table1)
        .collect()
}

/// The name of `variant`'s column in the paper's Table 1 ("Ours" for pcr), if it has one.
pub fn paper_table1_name(variant: &str) -> Option<&'static str> {
    style(variant)?.paper_table1.map(|p| p.0)
}

/// The paper's Table 1 value of `variant` on `task` at `step` (100k or 500k).
pub fn paper_table1(variant: &str, task: &str, step: u64) -> Option<MeanStd> {
    let (_, rows) = style(variant)?.paper_table1?;
    let row = rows.iter().find(|r| r.0 == task)?;
    match step {
        100_000 => Some(row.1),
        500_000 => Some(row.2),
        _ => None,
    }
}

/// Whether the paper's Table 2 has a column for `variant`.
pub fn in_paper_table2(variant: &str) -> bool {
    style(variant).is_some_and(|s| !s.paper_table2.is_empty())
}

/// The paper's Table 2 value of `variant` on `task` (100k).
pub fn paper_table2(task: &str, variant: &str) -> Option<f64> {
    let rows = style(variant)?.paper_table2;
    rows.iter().find(|r| r.0 == task).map(|r| r.1)
}
