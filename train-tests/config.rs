//! Config is the one source of defaults: `pcr-gpu train` and `pcr-gpu sweep` build a new run
//! through `Config::build`, and `bench update` derives its agent from the same preset, so a preset
//! changed in src/config/presets.rs reaches all three.
use pcr_gpu::bench_update::{bench_config, BENCH_TASK};
use pcr_gpu::config::{Augmentation, Build, Config, ObsKind, Variant};
use pcr_gpu::env::TASKS;
use pcr_gpu::sweep::{Spec, SpecArgs};
use pcr_gpu::train::agent_config;

#[test]
fn train_sweep_and_bench_take_the_one_preset() {
    let sets = vec!["batch_size=64".to_string()];
    for task in TASKS {
        for &v in Variant::all() {
            let train = Config::build(&Build {
                task,
                variant: Some(v),
                sets: &sets,
                seed: Some(3),
                ..Default::default()
            })
            .unwrap();
            let spec = Spec::parse(SpecArgs {
                tasks: task,
                variants: v.name(),
                seeds: "3",
                obs: "pixels",
                sets: &sets,
                ..Default::default()
            })
            .unwrap();
            let sweep = spec.config(&spec.grid()[0]).unwrap();
            assert_eq!(train, sweep, "{task} {v}: train and sweep disagree");
            // The preset itself, under the layers: what the two builders must both have started from.
            let mut preset = Config::preset(task, v, ObsKind::Pixels).unwrap();
            preset.apply_set("batch_size=64").unwrap();
            preset.apply_set("seed=3").unwrap();
            assert_eq!(train, preset, "{task} {v}: the builder is not the preset");
        }
    }
    // The benchmark's agent is a run's agent at the benchmark's shape.
    for &v in Variant::all() {
        let mut run = Config::preset(BENCH_TASK, v, ObsKind::Pixels).unwrap();
        if run.augmentation == Augmentation::Shift {
            // Shift keeps the frame's side: the benchmark's input side is the render's.
            for (batch, side) in [(512, 108), (128, 84)] {
                (run.batch_size, run.image_size) = (batch, side);
                let want = agent_config(&run, 6, 0);
                assert_eq!(bench_config(v, batch, side, 6).unwrap(), want, "{v}");
            }
            continue;
        }
        run.batch_size = 512;
        run.augmentation = Augmentation::Translate;
        run.image_size = 100;
        assert_eq!(
            bench_config(v, 512, 108, 6).unwrap(),
            agent_config(&run, 6, 0),
            "{v}"
        );
        run.batch_size = 128;
        run.augmentation = Augmentation::Crop;
        assert_eq!(
            bench_config(v, 128, 84, 6).unwrap(),
            agent_config(&run, 6, 0),
            "{v}"
        );
    }
}

/// `--seed S` (train and sweep) moves the evaluation seed with it, to S + EVAL_SEED_OFFSET, as
/// `--set seed=S` does; an eval_seed set explicitly stays.
#[test]
fn a_seed_option_moves_the_evaluation_seed() {
    use pcr_gpu::config::EVAL_SEED_OFFSET;
    let build = |sets: &[String]| {
        Config::build(&Build {
            task: "cartpole-swingup",
            sets,
            seed: Some(7),
            ..Default::default()
        })
        .unwrap()
    };
    let c = build(&[]);
    assert_eq!((c.seed, c.eval_seed), (7, 7 + EVAL_SEED_OFFSET));
    let c = build(&["eval_seed=42".to_string()]);
    assert_eq!((c.seed, c.eval_seed), (7, 42));
}

/// The benchmark keeps the paper's numbers it was written with (docs/algorithm.md#presets).
#[test]
fn the_benchmark_agent_has_the_papers_settings() {
    let c = bench_config(Variant::PCR, 512, 108, 6).unwrap();
    assert_eq!(
        (c.hidden, c.aux_hidden, c.feature_dim, c.filters),
        (1024, 1024, 50, 32)
    );
    assert_eq!((c.lr, c.encoder_lr, c.alpha_lr), (1e-3, 1e-3, 1e-4));
    assert_eq!((c.beta1, c.alpha_beta1, c.adam_eps), (0.9, 0.5, 1e-8));
    assert_eq!((c.init_temperature, c.discount), (0.1, 0.99));
    assert_eq!((c.critic_tau, c.encoder_tau), (0.01, 0.05));
    assert_eq!((c.actor_update_freq, c.target_update_freq), (2, 2));
    assert_eq!((c.weights.as_slice(), c.seed), (&[1.0, 1.0][..], 1));
    assert!(c.target_center && !c.encoder_tanh && c.algo.aux.is_some());
}
