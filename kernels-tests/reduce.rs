//! sum_axes: GPU against CPU for the layouts the agent uses, and against a plain sum.
use crate::common::*;
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::{Axes, Backend, ReduceOps};

#[test]
fn sum_axes_gpu_matches_cpu() {
    // (outer, mid, inner): column sums, a total, conv-bias style, and a long total.
    sum_axes_cases(
        &[
            (7, 13, 1),
            (1, 1, 1000),
            (3, 5, 37),
            (1, 1, 300_001),
            (513, 1024, 1),
        ],
        None,
    );
}

/// The outer axis cut into slabs (as a GPU does for few outputs over long sums): even and uneven
/// splits, more splits than fit, both layouts.
#[test]
fn sum_axes_with_outer_splits_gpu_matches_cpu() {
    sum_axes_cases(&[(7, 13, 1), (9, 5, 37), (64, 32, 121)], Some(4));
    sum_axes_cases(&[(3, 5, 37), (10, 3, 1)], Some(3));
    sum_axes_cases(&[(2, 6, 50)], Some(7));
}

fn sum_axes_cases(cases: &[(usize, usize, usize)], splits: Option<usize>) {
    for (i, &(o, m, inn)) in cases.iter().enumerate() {
        for acc in [false, true] {
            let mut g = gpu();
            g.set_reduce_splits(splits);
            let mut c = CpuBackend::new();
            let x = to32(&randv(i as u64, o * m * inn, 1.0));
            let (xc, xg) = up2(&mut c, &mut g, &x);
            let (yc, yg) = if acc {
                init2(&mut c, &mut g, &to32(&randv(99, m, 1.0)))
            } else {
                out2(&mut c, &mut g, m)
            };
            let axes = Axes {
                outer: o,
                mid: m,
                inner: inn,
            };
            c.sum_axes(xc.view(), yc.view(), axes, 0.5, acc).unwrap();
            g.sum_axes(xg.view(), yg.view(), axes, 0.5, acc).unwrap();
            let want = read(&mut c, yc);
            let got = read(&mut *g, yg);
            g.set_reduce_splits(None);
            assert_close32(
                &format!("sum_axes {o}x{m}x{inn} acc={acc} splits {splits:?}"),
                &got,
                &want,
                GPU_TOL,
            );
            if !acc {
                // And against an f64 sum of the same layout.
                let x64 = to64(&x);
                let exact: Vec<f64> = (0..m)
                    .map(|b| {
                        0.5 * (0..o)
                            .map(|a| {
                                x64[(a * m + b) * inn..(a * m + b + 1) * inn]
                                    .iter()
                                    .sum::<f64>()
                            })
                            .sum::<f64>()
                    })
                    .collect();
                assert_close("sum_axes vs f64", &to64(&want), &exact, 1e-5);
            }
        }
    }
}

/// Both reduction kernels are reached (checked through the per-op timestamp profile, which this
/// also tests where the adapter has timestamp queries).
#[test]
fn sum_axes_uses_both_kernels_and_profiling_reports_them() {
    let mut g = gpu();
    if !g.set_profiling(true) {
        eprintln!("adapter has no timestamp queries; skipping");
        return;
    }
    g.take_profile();
    let x = g.upload(&vec![1.0; 5000 * 70]).unwrap();
    let y = g.alloc_f32(70).unwrap();
    g.sum_axes(
        x.slice(0, 350),
        y.view(),
        Axes {
            outer: 5,
            mid: 70,
            inner: 1,
        },
        1.0,
        false,
    )
    .unwrap();
    g.sum_axes(
        x.view(),
        y.view(),
        Axes {
            outer: 5000,
            mid: 70,
            inner: 1,
        },
        1.0,
        false,
    )
    .unwrap();
    g.sync().unwrap();
    let prof = g.take_profile();
    g.set_profiling(false);
    for key in ["reduce::sum_axes_serial", "reduce::sum_axes"] {
        let t = prof
            .get(key)
            .unwrap_or_else(|| panic!("{key} not in {prof:?}"));
        assert_eq!(t.calls, 1);
        assert!(t.total_ms > 0.0);
    }
    assert_eq!(read(&mut *g, y), vec![5000.0; 70]);
}
