//! The paper's numbers: Table 1 and Table 2, and the steps they are reported at.
/// (mean, standard deviation) as the paper prints them.
pub type MeanStd = (f64, f64);

/// The paper's Table 1, column "Ours" (PCR from pixels): (task, 100k (mean, std), 500k (mean, std)).
pub const PAPER_TABLE1: &[(&str, MeanStd, MeanStd)] = &[
    ("finger-spin", (933.0, 60.0), (985.0, 3.0)),
    ("cartpole-swingup", (839.0, 20.0), (875.0, 4.0)),
    ("reacher-easy", (443.0, 96.0), (842.0, 94.0)),
    ("cheetah-run", (507.0, 52.0), (750.0, 35.0)),
    ("walker-walk", (540.0, 59.0), (878.0, 18.0)),
    ("ball_in_cup-catch", (936.0, 14.0), (968.0, 3.0)),
];

/// The paper's Table 2 (DMControl100k, means only as printed): (task, pcr, pcr-no-cons,
/// pcr-contrastive). Its PCR row differs from Table 1's "Ours" at 100k (e.g. finger-spin 980.3
/// against 933): both are shown as the paper prints them.
pub const PAPER_TABLE2: &[(&str, f64, f64, f64)] = &[
    ("finger-spin", 980.3, 751.5, 971.5),
    ("cartpole-swingup", 839.3, 817.3, 772.4),
    ("reacher-easy", 455.0, 688.1, 578.8),
    ("cheetah-run", 503.6, 489.4, 469.5),
    ("walker-walk", 524.5, 506.7, 425.4),
    ("ball_in_cup-catch", 936.0, 914.5, 931.1),
];

/// The steps of the two benchmarks (DMControl100k and DMControl500k).
pub const TARGETS: [u64; 2] = [100_000, 500_000];

/// Keys that may differ between the seeds of one group without making it mixed.
pub const IGNORED_KEYS: &[&str] = &["seed", "eval_seed", "adapter", "backend"];

/// The paper's Table 1 "Ours" value of `task` at `step` (100k or 500k).
pub fn paper_table1(task: &str, step: u64) -> Option<(f64, f64)> {
    let row = PAPER_TABLE1.iter().find(|r| r.0 == task)?;
    match step {
        100_000 => Some(row.1),
        500_000 => Some(row.2),
        _ => None,
    }
}

/// The paper's Table 2 value of `variant` on `task` (100k).
pub fn paper_table2(task: &str, variant: &str) -> Option<f64> {
    let row = PAPER_TABLE2.iter().find(|r| r.0 == task)?;
    match variant {
        "pcr" => Some(row.1),
        "pcr-no-cons" => Some(row.2),
        "pcr-contrastive" => Some(row.3),
        _ => None,
    }
}
