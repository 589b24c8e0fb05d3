//! Parsing, grouping, statistics, the tables and the figures.
use super::*;

use crate::test_dirs::tmp_dir as tmp;

/// A run directory: config.toml (task, variant, seed, obs and `extra` lines), metrics.jsonl of
/// `evals` plus `tail` appended verbatim.
fn write_run(
    root: &Path,
    variant: &str,
    seed: i64,
    extra: &str,
    evals: &[(u64, f64)],
    tail: &str,
) -> PathBuf {
    let dir = root.join(format!("cheetah-run/{variant}-pixels/seed{seed}"));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = format!(
        "task = \"cheetah-run\"\nvariant = \"{variant}\"\nseed = {seed}\nobs = \"pixels\"\neval_seed = {}\n{extra}",
        seed + 1_000_000
    );
    std::fs::write(dir.join("config.toml"), cfg).unwrap();
    let mut m = String::new();
    for &(s, r) in evals {
        m.push_str(&format!(
            "{{\"kind\":\"update\",\"env_step\":{s},\"critic_loss\":1.0,\"actor_loss\":0.5,\"alpha\":0.1,\"entropy\":1.0,\"pred_loss\":{},\"cons_loss\":{},\"steps_per_s\":50.0}}\n",
            1.0 / (1.0 + s as f64 / 1e4),
            0.5 / (1.0 + s as f64 / 1e4)
        ));
        m.push_str(&format!(
            "{{\"kind\":\"train\",\"env_step\":{s},\"episode_return\":{r}}}\n"
        ));
        m.push_str(&format!(
            "{{\"kind\":\"eval\",\"env_step\":{s},\"mean_return\":{r},\"returns\":[{r}]}}\n"
        ));
    }
    m.push_str(tail);
    std::fs::write(dir.join(METRICS_FILE), m).unwrap();
    dir
}

/// Seed s returns 100 s + step / 10^4 at every 10k steps up to 500k.
fn linear_evals(seed: i64) -> Vec<(u64, f64)> {
    (1..=50)
        .map(|k| {
            let step = k * 10_000;
            (step, 100.0 * seed as f64 + step as f64 / 1e4)
        })
        .collect()
}

fn run_with(evals: &[(u64, f64)], eval_every: Option<u64>) -> Run {
    Run {
        dir: PathBuf::from("x"),
        task: "cheetah-run".into(),
        variant: "pcr".into(),
        obs: "pixels".into(),
        seed: 1,
        config: BTreeMap::new(),
        eval_every,
        metrics: Metrics {
            evals: evals.to_vec(),
            ..Default::default()
        },
    }
}

#[test]
fn mean_and_sample_std() {
    let s = mean_std(&[100.0, 200.0, 300.0]).unwrap();
    assert_eq!((s.n, s.mean, s.std), (3, 200.0, Some(100.0)));
    let s = mean_std(&[1.0, 2.0, 3.0, 4.0]).unwrap();
    assert_eq!(s.mean, 2.5);
    assert!((s.std.unwrap() - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
    assert_eq!(
        mean_std(&[5.0]),
        Some(Stat {
            n: 1,
            mean: 5.0,
            std: None
        })
    );
    assert_eq!(mean_std(&[]), None);
}

#[test]
fn three_seeds_give_the_hand_computed_cells() {
    let root = tmp("three");
    for seed in 1..=3 {
        write_run(
            &root,
            "pcr",
            seed,
            "batch_size = 512\n",
            &linear_evals(seed),
            "",
        );
    }
    let (runs, skipped) = load_runs(std::slice::from_ref(&root)).unwrap();
    assert!(skipped.is_empty());
    let groups = group_runs(runs);
    assert_eq!(groups.len(), 1);
    let g = &groups[0];
    assert!(!g.is_mixed());
    // 100k: 110, 210, 310; 500k: 150, 250, 350.
    let want = |mean| Cell::Value {
        stat: Stat {
            n: 3,
            mean,
            std: Some(100.0),
        },
        of: 3,
    };
    assert_eq!(g.cell(100_000), want(210.0));
    assert_eq!(g.cell(500_000), want(250.0));
    assert_eq!(format_cell(&g.cell(100_000)), "210.0 ± 100.0 (n=3)");
    let out = root.join("report");
    let s = report(std::slice::from_ref(&root), &out, &ReportOptions::default()).unwrap();
    let md = std::fs::read_to_string(&s.index).unwrap();
    assert!(
        md.contains("| cheetah-run | 210.0 ± 100.0 (n=3) | 507 ± 52 |  |"),
        "{md}"
    );
    assert!(md.contains("| cheetah-run | 250.0 ± 100.0 (n=3) | 750 ± 35 |  |"));
    assert!(md.contains("| cartpole-swingup |  | 839 ± 20 |  |"));
    assert!(md.contains("sample standard deviation (n - 1)"));
    // Table 2 row: pcr, its paper value 503.6, then the empty variants.
    assert!(md.contains("| cheetah-run | 210.0 ± 100.0 (n=3) | 503.6 |  | 489.4 |"));
    assert!(!md.contains("Data notes"));
}

#[test]
fn one_seed_has_no_std_and_missing_seeds_are_counted() {
    let root = tmp("one");
    write_run(&root, "rad", 1, "", &linear_evals(1), "");
    let short: Vec<_> = linear_evals(2).into_iter().take(10).collect(); // up to 100k
    write_run(&root, "rad", 2, "", &short, "");
    let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
    let g = &group_runs(runs)[0];
    assert_eq!(format_cell(&g.cell(500_000)), "150.0 (n=1 of 2)");
    assert_eq!(format_cell(&g.cell(100_000)), "160.0 ± 70.7 (n=2)");
}

#[test]
fn the_nearest_evaluation_within_one_interval() {
    // No eval_every: the interval is the median gap (10k); 105k is nearest to 100k.
    let mut e: Vec<(u64, f64)> = (1..=9).map(|k| (k * 10_000, k as f64)).collect();
    e.push((105_000, 42.0));
    let r = run_with(&e, None);
    assert_eq!(r.interval(), Some(10_000));
    assert_eq!(r.eval_near(100_000), Some((105_000, 42.0)));
    // A tie takes the earlier.
    let r = run_with(&[(95_000, 1.0), (105_000, 2.0)], Some(10_000));
    assert_eq!(r.eval_near(100_000), Some((95_000, 1.0)));
    // Exactly one interval away: accepted; farther: blank.
    let e: Vec<(u64, f64)> = (1..=9).map(|k| (k * 10_000, k as f64)).collect();
    assert_eq!(run_with(&e, None).eval_near(100_000), Some((90_000, 9.0)));
    let e: Vec<(u64, f64)> = (1..=8).map(|k| (k * 10_000, k as f64)).collect();
    let r = run_with(&e, None);
    assert_eq!(r.eval_near(100_000), None);
    // config.toml's eval_every wins over the gaps.
    assert_eq!(
        run_with(&e, Some(25_000)).eval_near(100_000),
        Some((80_000, 8.0))
    );
    // The median gap ignores a final short one.
    let r = run_with(
        &[(10_000, 0.0), (20_000, 0.0), (30_000, 0.0), (35_000, 0.0)],
        None,
    );
    assert_eq!(r.interval(), Some(10_000));
    assert_eq!(run_with(&[], None).eval_near(100_000), None);
    // A group cell is blank when no seed is near.
    let root = tmp("blank");
    for seed in 1..=3 {
        let e: Vec<_> = linear_evals(seed).into_iter().take(8).collect();
        write_run(&root, "pcr", seed, "eval_every = 10000\n", &e, "");
    }
    let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
    let g = &group_runs(runs)[0];
    assert_eq!(g.cell(100_000), Cell::Empty);
    assert_eq!(format_cell(&g.cell(100_000)), "");
}

#[test]
fn a_truncated_last_line_is_skipped_and_noted() {
    let text = "{\"kind\":\"eval\",\"env_step\":10000,\"mean_return\":1.5,\"returns\":[1.5]}\n\
                {\"kind\":\"eval\",\"env_step\":20000,\"mean_return\":2.5,\"returns\":[2.5]}\n\
                {\"kind\":\"eval\",\"env_st";
    let m = parse_metrics(text);
    assert_eq!(m.evals, vec![(10_000, 1.5), (20_000, 2.5)]);
    assert_eq!(m.notes.len(), 1);
    assert!(m.notes[0].contains("truncated"), "{:?}", m.notes);
    // A complete last line without its newline is used.
    let m = parse_metrics(
        "{\"kind\":\"eval\",\"env_step\":10000,\"mean_return\":1.5,\"returns\":[1.5]}",
    );
    assert_eq!((m.evals.len(), m.notes.len()), (1, 0));
    // A bad line in the middle is skipped and counted.
    let m = parse_metrics(
        "garbage\n{\"kind\":\"eval\",\"env_step\":10000,\"mean_return\":null}\n{\"kind\":\"update\",\"env_step\":5,\"pred_loss\":0.5}\n",
    );
    assert!(m.evals.is_empty());
    assert_eq!(m.aux.len(), 1);
    assert!(m.notes[0].contains("2 unreadable line(s)"), "{:?}", m.notes);

    let root = tmp("trunc");
    for seed in 1..=3 {
        write_run(
            &root,
            "pcr",
            seed,
            "",
            &linear_evals(seed),
            "{\"kind\":\"upd",
        );
    }
    let out = root.join("report");
    let s = report(std::slice::from_ref(&root), &out, &ReportOptions::default()).unwrap();
    let md = std::fs::read_to_string(&s.index).unwrap();
    assert!(md.contains("210.0 ± 100.0 (n=3)"));
    assert!(md.contains("Data notes"));
    assert!(md.contains("truncated"));
}

#[test]
fn mixed_configs_are_flagged_not_averaged() {
    let root = tmp("mixed");
    write_run(
        &root,
        "pcr",
        1,
        "batch_size = 512\nbackend = \"gpu\"\n",
        &linear_evals(1),
        "",
    );
    write_run(
        &root,
        "pcr",
        2,
        "batch_size = 512\nbackend = \"cpu\"\n",
        &linear_evals(2),
        "",
    );
    write_run(
        &root,
        "pcr",
        3,
        "batch_size = 256\nbackend = \"gpu\"\n",
        &linear_evals(3),
        "",
    );
    // Different seeds, eval seeds and backends alone do not make a group mixed, nor do settings
    // that change no number of a run (outputs, checkpoint cadence), set or left out.
    write_run(
        &root,
        "rad",
        1,
        "backend = \"gpu\"\nprogress_every_s = 5\n",
        &linear_evals(1),
        "",
    );
    write_run(
        &root,
        "rad",
        2,
        "backend = \"cpu\"\ncheckpoint_every = 10000\ntensorboard = false\n",
        &linear_evals(2),
        "",
    );
    let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
    let groups = group_runs(runs);
    let pcr = groups.iter().find(|g| g.key.variant == "pcr").unwrap();
    let rad = groups.iter().find(|g| g.key.variant == "rad").unwrap();
    assert!(pcr.is_mixed());
    assert_eq!(pcr.diffs.len(), 1);
    assert_eq!(pcr.diffs[0].key, "batch_size");
    assert_eq!(pcr.cell(100_000), Cell::Mixed);
    assert!(!rad.is_mixed());
    let out = root.join("report");
    let s = report(std::slice::from_ref(&root), &out, &ReportOptions::default()).unwrap();
    let md = std::fs::read_to_string(&s.index).unwrap();
    assert!(
        md.contains("| cheetah-run | mixed † | 507 ± 52 | 160.0 ± 70.7 (n=2) |"),
        "{md}"
    );
    assert!(md.contains("### † cheetah-run pixels pcr: not averaged"));
    assert!(md.contains("- `batch_size`: seed 1: 512, seed 2: 512, seed 3: 256"));
}

#[test]
fn duplicate_seeds_and_observation_kinds() {
    let root = tmp("dup");
    write_run(&root, "pcr", 1, "", &linear_evals(1), "");
    let copy = root.join("copy");
    write_run(&copy, "pcr", 1, "", &linear_evals(1), "");
    // A state run of the same task, variant and seed is another group.
    let state = root.join("state/run");
    std::fs::create_dir_all(&state).unwrap();
    std::fs::write(
        state.join("config.toml"),
        "task = \"cheetah-run\"\nvariant = \"pcr\"\nseed = 1\nobs = \"state\"\n",
    )
    .unwrap();
    let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
    let groups = group_runs(runs);
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0].key.obs, "pixels");
    assert_eq!(groups[0].dup_seeds, vec![1]);
    assert_eq!(groups[0].cell(100_000), Cell::DupSeeds);
    assert_eq!(groups[1].key.obs, "state");
    assert_eq!(groups[1].cell(100_000), Cell::Empty);
}

#[test]
fn bad_directories_are_errors_or_skipped() {
    let empty = tmp("empty");
    let e = report(
        std::slice::from_ref(&empty),
        &empty.join("out"),
        &ReportOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains(&empty.display().to_string()) && e.contains("no runs found"),
        "{e}"
    );
    assert!(!e.contains('\n'));
    let missing = empty.join("nope");
    let e = discover(std::slice::from_ref(&missing))
        .unwrap_err()
        .to_string();
    assert!(e.contains("nope") && e.contains("not a directory"), "{e}");

    // A config.toml without variant and seed: skipped with the reason.
    let root = tmp("skip");
    let bad = root.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::write(bad.join("config.toml"), "task = \"cheetah-run\"\n").unwrap();
    let bad2 = root.join("bad2");
    std::fs::create_dir_all(&bad2).unwrap();
    std::fs::write(bad2.join("config.toml"), "this is = = not toml").unwrap();
    let e = report(
        std::slice::from_ref(&root),
        &root.join("out"),
        &ReportOptions::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("no usable runs") && e.contains("lacks variant, seed"),
        "{e}"
    );
    write_run(&root, "pcr", 1, "", &linear_evals(1), "");
    let (runs, skipped) = load_runs(std::slice::from_ref(&root)).unwrap();
    assert_eq!(runs.len(), 1);
    assert_eq!(skipped.len(), 2);
    assert!(skipped[0].reason.contains("lacks variant, seed"));
    assert!(skipped[1].reason.contains("not valid TOML"));
    let s = report(
        std::slice::from_ref(&root),
        &root.join("out"),
        &ReportOptions::default(),
    )
    .unwrap();
    let md = std::fs::read_to_string(&s.index).unwrap();
    assert!(md.contains("## Skipped directories"));
    assert!(md.contains("lacks variant, seed"));
    // A run is not descended into: a config.toml below a run is not another run.
    let nested = root.join("cheetah-run/pcr-pixels/seed1/inner");
    std::fs::create_dir_all(&nested).unwrap();
    std::fs::write(nested.join("config.toml"), "task = \"x\"\n").unwrap();
    assert_eq!(discover(std::slice::from_ref(&root)).unwrap().len(), 3);
}

#[test]
fn the_report_writes_pngs_and_notes_missing_checkpoints() {
    let root = tmp("png");
    for seed in 1..=3 {
        write_run(&root, "pcr", seed, "", &linear_evals(seed), "");
        write_run(&root, "rad", seed, "", &linear_evals(seed + 1), "");
    }
    let out = root.join("report");
    let s = report(
        std::slice::from_ref(&root),
        &out,
        &ReportOptions { gifs: true },
    )
    .unwrap();
    assert_eq!((s.runs, s.groups, s.skipped), (6, 2, 0));
    assert_eq!(s.pngs.len(), 2);
    for p in &s.pngs {
        let bytes = std::fs::read(p).unwrap();
        assert!(bytes.len() > 1000, "{}", p.display());
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", p.display());
    }
    let md = std::fs::read_to_string(&s.index).unwrap();
    assert!(md.contains("![cheetah-run returns](cheetah-run-pixels-returns.png)"));
    assert!(md.contains("![cheetah-run auxiliary losses](cheetah-run-pixels-aux-losses.png)"));
    // The best pcr seed is 3 (last evaluation 350).
    assert!(
        md.contains(
            "cheetah-run pixels pcr seed 3 (last evaluation 350.0): skipped, no checkpoint"
        ),
        "{md}"
    );
    assert!(s.gifs.is_empty());
}

/// Three seeds that differ: the curve is their mean with a min-max band, drawn in the
/// variant's band colour (none when the seeds agree); the aux losses get the same.
#[test]
fn the_band_spans_the_seeds_and_is_drawn() {
    let band_pixels = |png: &Path, rgb: [u8; 3]| {
        let img = image::open(png).unwrap().to_rgb8();
        img.pixels()
            .filter(|p| p.0.iter().zip(rgb).all(|(a, b)| a.abs_diff(b) <= 2))
            .count()
    };
    for differ in [true, false] {
        let root = tmp(&format!("band-{differ}"));
        for seed in 1..=3 {
            let k = if differ { seed } else { 1 };
            let tail = format!(
                "{{\"kind\":\"update\",\"env_step\":5000,\"critic_loss\":1.0,\"actor_loss\":0.5,\"alpha\":0.1,\"entropy\":1.0,\"pred_loss\":{},\"cons_loss\":0.5}}\n",
                0.1 * k as f64
            );
            write_run(&root, "pcr", seed, "", &linear_evals(k), &tail);
        }
        let (runs, _) = load_runs(std::slice::from_ref(&root)).unwrap();
        let groups = group_runs(runs);
        let g = &groups[0];
        let series = plot::return_series(g);
        let (x, m, lo, hi) = series[0].1[0];
        assert_eq!(x, 10_000.0);
        let (m_want, lo_want, hi_want) = if differ {
            (201.0, 101.0, 301.0)
        } else {
            (101.0, 101.0, 101.0)
        };
        assert!((m - m_want).abs() < 1e-9 && lo == lo_want && hi == hi_want);
        let aux = plot::aux_series(g);
        let pred = aux.iter().find(|a| a.0.ends_with("pred_loss")).unwrap();
        let at = pred
            .2
            .iter()
            .find(|q| q.0 <= 6250.0 && q.0 >= 5000.0)
            .unwrap();
        let want = if differ { (0.1, 0.3) } else { (0.1, 0.1) };
        assert!((at.2 - want.0).abs() < 1e-12 && (at.3 - want.1).abs() < 1e-12);
        let png = root.join("returns.png");
        plot::returns(&png, "t", "cheetah-run", &[g]).unwrap();
        let n = band_pixels(&png, plot::band_rgb("pcr"));
        if differ {
            assert!(n > 10_000, "{n} band pixels");
        } else {
            assert!(n < 500, "{n} band-coloured pixels where the seeds agree");
        }
    }
}

/// The returns' axis ends at the runs' last step: a run just past 100k is not drawn on a 500k axis;
/// the 500k value becomes an arrow at the edge, the 100k one stays a marker.
#[test]
fn the_returns_axis_ends_at_the_runs() {
    let markers = || {
        vec![(
            plotters::style::RGBColor(1, 2, 3),
            "paper pcr".to_string(),
            vec![(100_000.0, 839.0, 20.0), (500_000.0, 875.0, 4.0)],
        )]
    };
    let steps = |m: &Vec<plot::Marker>| {
        m.iter()
            .flat_map(|x| x.2.iter().map(|p| p.0))
            .collect::<Vec<_>>()
    };
    let end = plot::axis_end(Some(120_000.0), steps(&markers()).into_iter());
    assert_eq!(end, 120_000.0);
    let (inside, beyond) = plot::split_markers(markers(), end);
    assert_eq!(steps(&inside), vec![100_000.0]);
    assert_eq!(beyond.len(), 1);
    assert_eq!((beyond[0].1, beyond[0].2), (500_000.0, 875.0));
    // Before 100k only the next value of each variant is an arrow.
    let (inside, beyond) = plot::split_markers(markers(), 50_000.0);
    assert!(inside[0].2.is_empty());
    assert_eq!(beyond[0].1, 100_000.0);
    // No runs: the axis reaches the last paper value.
    assert_eq!(
        plot::axis_end(None, steps(&markers()).into_iter()),
        500_000.0
    );
}
