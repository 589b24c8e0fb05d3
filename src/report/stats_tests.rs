//! The statistics against values worked by hand.
use super::stats::*;

#[test]
fn iqm_drops_a_quarter_from_each_end_rounded_down() {
    // 8 scores: 2 dropped from each end, (3 + 4 + 5 + 6) / 4.
    assert_eq!(iqm(&[8.0, 1.0, 7.0, 2.0, 6.0, 3.0, 5.0, 4.0]), 4.5);
    // 3 scores: nothing dropped, the mean.
    assert_eq!(iqm(&[5.0, 1.0, 3.0]), 3.0);
    // 5 scores: 1 dropped from each end: (2 + 3 + 100) / 3 keeps the outlier 100 but not 1000.
    assert_eq!(iqm(&[1000.0, 2.0, 3.0, 100.0, 1.0]), 35.0);
    // 15 (3 runs x 5 episodes): 3 dropped from each end, the middle 9 averaged.
    let xs: Vec<f64> = (1..=15).map(f64::from).collect();
    assert_eq!(iqm(&xs), 8.0);
    // Pooled over tasks: one sample set.
    assert_eq!(
        iqm_tasks(&[vec![1.0, 2.0, 3.0, 4.0], vec![5.0, 6.0, 7.0, 8.0]]),
        4.5
    );
}

#[test]
fn probability_of_improvement_counts_ties_as_half() {
    // (1,2): 0, (1,0): 1, (2,2): 1/2, (2,0): 1.
    assert_eq!(improvement_one(&[1.0, 2.0], &[2.0, 0.0]), 0.625);
    assert_eq!(improvement_one(&[3.0, 3.0], &[3.0, 3.0]), 0.5);
    assert_eq!(improvement_one(&[1.0], &[2.0, 3.0, 0.5]), 1.0 / 3.0);
    // Averaged over tasks, not pooled: 1 on the first, 0 on the second.
    let x = [vec![10.0, 11.0], vec![0.0]];
    let y = [vec![1.0], vec![5.0, 6.0, 7.0]];
    assert_eq!(improvement(&x, &y), 0.5);
}

#[test]
fn quantiles_interpolate_as_numpy_does() {
    let s = [1.0, 2.0, 3.0, 4.0];
    // np.percentile([1, 2, 3, 4], [2.5, 50, 97.5]) = [1.075, 2.5, 3.925]
    assert!((quantile_sorted(&s, 0.025) - 1.075).abs() < 1e-12);
    assert_eq!(quantile_sorted(&s, 0.5), 2.5);
    assert!((quantile_sorted(&s, 0.975) - 3.925).abs() < 1e-12);
    assert_eq!(quantile_sorted(&s, 0.0), 1.0);
    assert_eq!(quantile_sorted(&s, 1.0), 4.0);
    assert_eq!(quantile_sorted(&[7.0], 0.3), 7.0);
}

#[test]
fn the_bootstrap_is_stratified_by_task() {
    let bs = Bootstrap {
        reps: 2000,
        ..Default::default()
    };
    // Within each task every run scores the same: a resample within tasks cannot move the
    // pooled IQM, where one that mixed the tasks' runs would.
    let i = bs.iqm(&[vec![0.0, 0.0, 0.0], vec![10.0, 10.0, 10.0]]);
    assert_eq!((i.point, i.lo, i.hi), (5.0, 5.0, 5.0));
    // X beats Y on every pair of every task: P = 1 in every resample.
    let p = bs.improvement(
        &[vec![5.0, 6.0], vec![9.0]],
        &[vec![1.0, 2.0, 3.0], vec![0.0, 8.0]],
    );
    assert_eq!((p.point, p.lo, p.hi), (1.0, 1.0, 1.0));
}

#[test]
fn the_bootstrap_interval_of_two_runs() {
    // Resamples of {0, 1} of size 2 have means 0, 1/2, 1 with chances 1/4, 1/2, 1/4: the 2.5%
    // and 97.5% points are 0 and 1, and about half the draws sit at 1/2.
    let bs = Bootstrap::default();
    let i = bs.iqm(&[vec![0.0, 1.0]]);
    assert_eq!((i.point, i.lo, i.hi), (0.5, 0.0, 1.0));
    // A 40% interval lies inside the middle half: [1/2, 1/2].
    let narrow = Bootstrap {
        confidence: 0.4,
        ..bs
    };
    let i = narrow.iqm(&[vec![0.0, 1.0]]);
    assert_eq!((i.lo, i.hi), (0.5, 0.5));
}

#[test]
fn the_bootstrap_is_fixed_by_its_seed() {
    let scores = [vec![310.0, 444.2, 520.0], vec![120.0, 700.0, 610.0]];
    let bs = Bootstrap {
        reps: 5000,
        ..Default::default()
    };
    let a = bs.iqm(&scores);
    assert_eq!(a, bs.iqm(&scores));
    let other = Bootstrap { seed: 7, ..bs }.iqm(&scores);
    assert_eq!(a.point, other.point);
    assert_ne!((a.lo, a.hi), (other.lo, other.hi));
    assert!(a.lo < a.point && a.point < a.hi);
}
