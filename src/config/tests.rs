//! Layers, presets, ranges, the run file.
use super::*;
use crate::env::{PAPER_TASKS, TASKS};

fn pcr(task: &str) -> Config {
    Config::preset(task, Variant::PCR, ObsKind::Pixels).unwrap()
}

fn err(r: Result<impl fmt::Debug>) -> String {
    match r {
        Err(Error::Config(m)) => m,
        other => panic!("expected a Config error, got {other:?}"),
    }
}

#[test]
fn presets_match_table_b1() {
    use Augmentation::{Crop, Translate};
    let table = [
        ("cartpole-swingup", 8, 1e-3, Translate),
        ("reacher-easy", 4, 1e-3, Translate),
        ("cheetah-run", 4, 2e-4, Translate),
        ("walker-walk", 2, 1e-3, Crop),
        ("ball_in_cup-catch", 4, 1e-3, Translate),
        ("finger-spin", 2, 1e-3, Translate),
    ];
    assert_eq!(table.map(|t| t.0), PAPER_TASKS);
    for (task, repeat, lr, aug) in table {
        let c = pcr(task);
        c.validate().unwrap();
        assert_eq!(c.task, task);
        assert_eq!(c.action_repeat, repeat, "{task}");
        assert_eq!(c.lr, lr, "{task}");
        assert_eq!(c.encoder_lr, lr, "{task}");
        assert_eq!(c.augmentation, aug, "{task}");
        // Shared values.
        assert_eq!(c.batch_size, 512);
        assert_eq!(c.init_steps, 1000);
        assert_eq!(c.replay_capacity, 100_000);
        assert_eq!(c.frame_stack, 3);
        assert_eq!(c.hidden_dim, 1024);
        assert_eq!(c.aux_hidden_dim, 1024);
        assert_eq!(c.feature_dim, 50);
        assert_eq!(c.num_filters, 32);
        assert_eq!(c.discount, 0.99);
        assert_eq!(c.init_temperature, 0.1);
        assert_eq!(c.actor_update_freq, 2);
        assert_eq!(c.target_update_freq, 2);
        assert_eq!(c.critic_tau, 0.01);
        assert_eq!(c.encoder_tau, 0.05);
        assert_eq!(c.alpha_lr, 1e-4);
        assert_eq!((c.lambda_pred, c.lambda_cons), (1.0, 1.0));
        assert_eq!(c.eval_every, 10_000);
        assert_eq!(c.eval_episodes, 10);
        assert_eq!(c.env_steps, 100_000);
        assert_eq!(c.image_size, 100);
        assert!(!c.encoder_tanh);
        assert_eq!(c.target_view, TargetView::Center);
        assert_eq!((c.beta1, c.alpha_beta1, c.adam_eps), (0.9, 0.5, 1e-8));
        assert_eq!(c.eval_seed, c.seed + EVAL_SEED_OFFSET);
        let s = if aug == Crop { 84 } else { 108 };
        assert_eq!(c.crop_size(), s);
        assert_eq!(c.agent_steps(), 100_000u64.div_ceil(repeat as u64));
    }
    assert_eq!(pcr("cheetah-run").agent_steps(), 25_000);
}

#[test]
fn the_camera_is_the_tasks_own_and_follows_a_task_change() {
    for task in TASKS {
        let spec = crate::env::spec(task).unwrap();
        assert_eq!(pcr(task).camera, spec.camera, "{task}");
    }
    // DrQ, DrQ-v2 and Dreamer render quadruped from camera 2, every other task from camera 0.
    assert_eq!(
        (pcr("quadruped-walk").camera, pcr("walker-run").camera),
        (2, 0)
    );
    let mut c = pcr("cartpole-swingup");
    c.apply_set("camera=1").unwrap();
    assert_eq!(c.camera, 1);
    // A task given in a layer brings its own camera, feature size and rates.
    c.apply_set("task=humanoid-run").unwrap();
    assert_eq!(c.camera, crate::env::spec("humanoid-run").unwrap().camera);
    assert_eq!((c.feature_dim, c.lr), (100, 8e-5));
    assert!(err(c.apply_set("camera=-1")).contains("camera"));
}

#[test]
fn tasks_beyond_the_paper_take_drqv2s_action_repeat() {
    use Augmentation::{Crop, Translate};
    let others: Vec<_> = TASKS.iter().filter(|t| !PAPER_TASKS.contains(t)).collect();
    assert!(others.len() >= 17, "{others:?}");
    for task in others {
        let c = pcr(task);
        c.validate().unwrap();
        assert_eq!(c.action_repeat, 2, "{task}");
        // DrQ-v2's cfgs/task/humanoid_*.yaml: lr 8e-5, feature_dim 100.
        let (lr, feature_dim) = match task.starts_with("humanoid-") {
            true => (8e-5, 100),
            false => (1e-3, 50),
        };
        assert_eq!((c.lr, c.encoder_lr), (lr, lr), "{task}");
        assert_eq!(c.feature_dim, feature_dim, "{task}");
        let aug = if task.starts_with("walker-") {
            Crop
        } else {
            Translate
        };
        assert_eq!(c.augmentation, aug, "{task}");
        assert_eq!(c.batch_size, 512, "{task}");
        // DrQ-v2's quadruped_run sets replay_buffer_size 100000: every preset's already.
        assert_eq!(c.replay_capacity, 100_000, "{task}");
    }
}

#[test]
fn unknown_task_names_the_valid_tasks() {
    let m = err(Config::preset("dog-run", Variant::PCR, ObsKind::Pixels));
    assert!(m.contains("dog-run") && m.contains("task"), "{m}");
    for t in TASKS {
        assert!(m.contains(t), "{m}");
    }
}

#[test]
fn enum_names_roundtrip_and_errors_list_names() {
    for v in Variant::all() {
        assert_eq!(v.to_string().parse::<Variant>().unwrap(), *v);
    }
    for v in ObsKind::ALL {
        assert_eq!(v.to_string().parse::<ObsKind>().unwrap(), *v);
    }
    for v in BackendKind::ALL {
        assert_eq!(v.to_string().parse::<BackendKind>().unwrap(), *v);
    }
    for v in Augmentation::ALL {
        assert_eq!(v.to_string().parse::<Augmentation>().unwrap(), *v);
    }
    for v in TargetView::ALL {
        assert_eq!(v.to_string().parse::<TargetView>().unwrap(), *v);
    }
    assert_eq!(
        "pcr-no-cons".parse::<Variant>().unwrap().algo(),
        &crate::agent::algos::pcr::PCR_NO_CONS
    );
    let m = err("sac".parse::<Variant>());
    assert!(m.contains("pcr, pcr-no-cons, pcr-contrastive, rad"), "{m}");
    let m = err("tpu".parse::<BackendKind>());
    assert!(m.contains("gpu, cpu"), "{m}");
}

/// KEYS is the struct's field list, in order (the serialized table has exactly these keys).
#[test]
fn keys_are_the_fields() {
    let mut c = pcr("walker-walk");
    c.adapter = Some("llvmpipe".into());
    let t: toml::Table = toml::from_str(&c.to_toml()).unwrap();
    let mut keys: Vec<&str> = t.keys().map(String::as_str).collect();
    let mut want = KEYS.to_vec();
    keys.sort();
    want.sort();
    assert_eq!(keys, want);
    let text = toml::to_string(&c).unwrap();
    let order: Vec<&str> = text
        .lines()
        .filter_map(|l| l.split_once(" = ").map(|(k, _)| k))
        .collect();
    assert_eq!(order, KEYS);
    for top in ["task", "variant", "seed", "obs", "backend"] {
        assert!(
            text.contains(&format!("\n{top} = ")) || text.starts_with(top),
            "{top}"
        );
    }
}

#[test]
fn toml_roundtrip() {
    for task in TASKS {
        for v in Variant::all() {
            let mut c = Config::preset(task, *v, ObsKind::Pixels).unwrap();
            let back: Config = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
            assert_eq!(back, c);
            assert_eq!(Config::from_full_toml(&c.to_toml(), "t").unwrap(), c);
            c.adapter = Some("NVIDIA H100".into());
            c.seed = 7;
            c.lr = 3.3e-4;
            c.adam_eps = 1e-7;
            c.obs = ObsKind::State;
            c.backend = BackendKind::Cpu;
            let back: Config = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
            assert_eq!(back, c);
            assert_eq!(Config::from_full_toml(&c.to_toml(), "t").unwrap(), c);
        }
    }
    let text = pcr("cheetah-run").to_toml();
    assert!(text.contains("lr = 0.0002\n"), "{text}");
    assert!(text.contains("variant = \"pcr\"\n"), "{text}");
}

#[test]
fn apply_set_each_type() {
    let mut c = pcr("cheetah-run");
    c.apply_set("batch_size=256").unwrap();
    assert_eq!(c.batch_size, 256);
    c.apply_set("env_steps = 500000").unwrap();
    assert_eq!(c.env_steps, 500_000);
    c.apply_set("seed=3").unwrap();
    assert_eq!((c.seed, c.eval_seed), (3, 3 + EVAL_SEED_OFFSET));
    c.apply_set("lr=1e-3").unwrap();
    assert_eq!((c.lr, c.encoder_lr), (1e-3, 1e-3));
    c.apply_set("discount=1").unwrap();
    assert_eq!(c.discount, 1.0);
    c.apply_set("encoder_tanh=true").unwrap();
    assert!(c.encoder_tanh);
    c.apply_set("augmentation=crop").unwrap();
    assert_eq!(c.augmentation, Augmentation::Crop);
    c.apply_set("target_view=\"random\"").unwrap();
    assert_eq!(c.target_view, TargetView::Random);
    c.apply_set("backend=cpu").unwrap();
    assert_eq!(c.backend, BackendKind::Cpu);
    c.apply_set("obs=state").unwrap();
    assert_eq!(c.obs, ObsKind::State);
    c.apply_set("adapter=NVIDIA H100").unwrap();
    assert_eq!(c.adapter.as_deref(), Some("NVIDIA H100"));
    c.apply_set("adapter=").unwrap();
    assert_eq!(c.adapter, None);
    c.apply_set("variant=rad").unwrap();
    assert_eq!(
        (c.variant, c.lambda_pred, c.lambda_cons),
        (Variant::RAD, 0.0, 0.0)
    );
    c.validate().unwrap();
    // An explicit eval_seed, encoder_lr or aux_hidden_dim no longer follows its source.
    c.apply_set("eval_seed=42").unwrap();
    c.apply_set("seed=5").unwrap();
    assert_eq!(c.eval_seed, 42);
    c.apply_set("encoder_lr=5e-4").unwrap();
    c.apply_set("lr=2e-4").unwrap();
    assert_eq!((c.lr, c.encoder_lr), (2e-4, 5e-4));
    c.apply_set("hidden_dim=256").unwrap();
    assert_eq!(c.aux_hidden_dim, 256);
    c.apply_set("aux_hidden_dim=128").unwrap();
    c.apply_set("hidden_dim=512").unwrap();
    assert_eq!(c.aux_hidden_dim, 128);
    // A checkpoint at every evaluation: checkpoint_every follows eval_every until set itself.
    c.apply_set("eval_every=5000").unwrap();
    assert_eq!(c.checkpoint_every, 5000);
    c.apply_set("checkpoint_every=20000").unwrap();
    c.apply_set("eval_every=2000").unwrap();
    assert_eq!((c.eval_every, c.checkpoint_every), (2000, 20000));
    // Changing the task re-applies its Table B.1 keys.
    c.apply_set("task=cartpole-swingup").unwrap();
    assert_eq!((c.action_repeat, c.lr, c.encoder_lr), (8, 1e-3, 1e-3));
    assert_eq!(c.augmentation, Augmentation::Translate);
    assert!(err(c.apply_set("batch_size")).contains("key=value"));
}

#[test]
fn apply_toml_layers() {
    let mut c = pcr("walker-walk");
    c.apply_toml(
        "lambda_cons = 0.5\nvariant = \"pcr-contrastive\"\nbatch_size = 128\nlr = 5e-4\n",
        "my.toml",
    )
    .unwrap();
    // variant applies before lambda_cons (KEYS order), so the file's lambda_cons wins.
    assert_eq!(c.variant.name(), "pcr-contrastive");
    assert_eq!((c.lambda_pred, c.lambda_cons), (1.0, 0.5));
    assert_eq!((c.batch_size, c.lr, c.encoder_lr), (128, 5e-4, 5e-4));
    c.validate().unwrap();
    let m = err(c.apply_toml("batch_size = \"big\"", "my.toml"));
    assert!(m.starts_with("my.toml: config key batch_size"), "{m}");
    assert!(m.contains("integer"), "{m}");
    let m = err(c.apply_toml("lr = true", "my.toml"));
    assert!(m.contains("lr") && m.contains("a number"), "{m}");
    let m = err(c.apply_toml("batch_size = ", "my.toml"));
    assert!(m.starts_with("my.toml: line 1: not valid TOML"), "{m}");
    let m = err(c.apply_toml("seed = -1", "my.toml"));
    assert!(m.contains("seed") && m.contains("non-negative"), "{m}");
}

#[test]
fn unknown_key_is_named() {
    let mut c = pcr("walker-walk");
    let m = err(c.apply_set("batchsize=3"));
    assert_eq!(
        m,
        "--set: unknown config key 'batchsize' (did you mean 'batch_size'?)"
    );
    let m = err(c.apply_toml("learning_rate = 1e-3", "f.toml"));
    assert!(
        m.starts_with("f.toml: unknown config key 'learning_rate'"),
        "{m}"
    );
    let m = err(c.apply_toml("[agent]\nlr = 1e-3", "f.toml"));
    assert!(m.contains("'agent'"), "{m}");
}

#[test]
fn bad_values_name_the_key() {
    let c = pcr("walker-walk");
    let mut d = c.clone();
    let m = err(d.apply_set("batch_size=0"));
    assert_eq!(
        m,
        "--set: config key batch_size = 0 is out of range: must be >= 1"
    );
    let m = err(d.clone().apply_set("lr=-1"));
    assert_eq!(
        m,
        "--set: config key lr = -1 is out of range: must be > 0 and finite"
    );
    let m = err(d.clone().apply_set("discount=2"));
    assert_eq!(
        m,
        "--set: config key discount = 2 is out of range: must be in [0, 1]"
    );
    let m = err(d.clone().apply_set("augmentation=flip"));
    assert_eq!(
        m,
        "--set: config key augmentation = \"flip\" is not allowed: must be one of crop, translate, shift"
    );
    let m = err(d.clone().apply_set("critic_views=0"));
    assert_eq!(
        m,
        "--set: config key critic_views = 0 is out of range: must be in 1..=8"
    );
    let m = err(d.clone().apply_set("target_views=9"));
    assert!(m.contains("target_views = 9") && m.contains("1..=8"), "{m}");
    let m = err(d.clone().apply_set("conv_init=xavier"));
    assert!(m.contains("delta_orthogonal, orthogonal"), "{m}");
    assert_eq!(d, c, "a failed layer leaves the config unchanged");
    let mut e = c.clone();
    let m = err(e.apply_toml("batch_size = 64\ndiscount = 2", "f.toml"));
    assert!(m.contains("discount = 2"), "{m}");
    assert_eq!(e, c, "a failed layer leaves the config unchanged");
    let m = err(d.clone().apply_set("critic_tau=0"));
    assert!(m.contains("critic_tau = 0") && m.contains("(0, 1]"), "{m}");
    let m = err(d.clone().apply_set("lr=nan"));
    assert!(m.contains("lr = NaN"), "{m}");
    let m = err(d.clone().apply_set("seed=abc"));
    assert!(m.contains("config key seed") && m.contains("abc"), "{m}");
    let m = err(d.clone().apply_set("encoder_tanh=yes"));
    assert!(
        m.contains("encoder_tanh") && m.contains("true or false"),
        "{m}"
    );
    let m = err(d.clone().apply_set("task=dog-run"));
    assert!(m.contains("task") && m.contains("walker-walk"), "{m}");
    // validate(): the same ranges on a struct edited directly, and the rules relating keys.
    d.batch_size = 0;
    assert!(err(d.validate()).contains("batch_size = 0"));
    let mut d = c.clone();
    d.replay_capacity = 100;
    let m = err(d.validate());
    assert_eq!(
        m,
        "config key replay_capacity = 100 is out of range: must be >= batch_size (512)"
    );
    let mut d = c.clone();
    d.image_size = 30;
    let m = err(d.validate());
    assert!(m.contains("image_size = 30") && m.contains(">= 31"), "{m}");
    d.image_size = 31;
    assert_eq!(d.crop_size(), 15);
    d.validate().unwrap();
    d.augmentation = Augmentation::Translate;
    d.image_size = 7;
    d.validate().unwrap();
    d.image_size = 6;
    assert!(err(d.validate()).contains(">= 7"));
}

/// The conv stack's output side for an input side, as docs/algorithm.md#encoder states it.
#[test]
fn min_encoder_input_is_the_smallest_that_fits() {
    let out = |s: usize| {
        (s >= 3)
            .then(|| (s - 3) / 2 + 1)
            .and_then(|d| d.checked_sub(6))
    };
    assert_eq!(out(84), Some(35));
    assert_eq!(out(108), Some(47));
    assert!(out(MIN_ENCODER_INPUT).unwrap() >= 1);
    assert!(out(MIN_ENCODER_INPUT - 1).is_none_or(|d| d == 0));
}

#[test]
fn variant_lambda_rule() {
    let c = Config::preset(
        "walker-walk",
        "pcr-no-cons".parse().unwrap(),
        ObsKind::Pixels,
    )
    .unwrap();
    assert_eq!((c.lambda_pred, c.lambda_cons), (1.0, 0.0));
    c.validate().unwrap();
    let mut d = c.clone();
    d.apply_set("lambda_cons=1").unwrap();
    let m = err(d.validate());
    assert!(
        m.starts_with("config key lambda_cons = 1 is not allowed with variant pcr-no-cons"),
        "{m}"
    );
    let r = Config::preset("walker-walk", Variant::RAD, ObsKind::Pixels).unwrap();
    assert_eq!((r.lambda_pred, r.lambda_cons), (0.0, 0.0));
    r.validate().unwrap();
    let mut d = r.clone();
    d.apply_set("lambda_pred=0.5").unwrap();
    let m = err(d.validate());
    assert!(
        m.contains("lambda_pred = 0.5") && m.contains("variant rad"),
        "{m}"
    );
    // Switching variant re-applies its lambdas; a later layer may set allowed ones.
    let mut d = r.clone();
    d.apply_set("variant=pcr").unwrap();
    assert_eq!((d.lambda_pred, d.lambda_cons), (1.0, 1.0));
    d.apply_set("lambda_cons=2").unwrap();
    d.validate().unwrap();
    let mut d = c.clone();
    d.apply_set("lambda_pred=0").unwrap();
    d.validate().unwrap();
}

fn temp_dir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("pcr-config-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn run_dir_save_and_load() {
    let dir = temp_dir("roundtrip");
    let mut c = pcr("finger-spin");
    c.apply_set("seed=11").unwrap();
    c.save_run(&dir).unwrap();
    assert!(!dir.join("config.toml.tmp").exists());
    assert_eq!(Config::load_run(&dir).unwrap(), c);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn load_run_missing_key_is_named() {
    let dir = temp_dir("missing");
    let c = pcr("reacher-easy");
    c.save_run(&dir).unwrap();
    let path = dir.join("config.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let cut: String = text
        .lines()
        .filter(|l| !l.starts_with("encoder_tau = "))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&path, cut).unwrap();
    let m = err(Config::load_run(&dir));
    assert!(
        m.contains("config.toml") && m.contains("missing config key 'encoder_tau'"),
        "{m}"
    );
    std::fs::write(&path, format!("{text}extra = 1\n")).unwrap();
    let m = err(Config::load_run(&dir));
    assert!(m.contains("unknown config key 'extra'"), "{m}");
    std::fs::write(&path, text.replace("batch_size = 512", "batch_size = 0")).unwrap();
    let m = err(Config::load_run(&dir));
    assert!(
        m.contains("config.toml") && m.contains("batch_size = 0"),
        "{m}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    let gone = Config::load_run(&dir).unwrap_err().to_string();
    assert!(
        gone.contains("config.toml") && gone.contains("cannot read"),
        "{gone}"
    );
}

/// A variant's own preset: applied over the task's (derived keys follow), and re-derived when a
/// layer changes the task, so a key it sets for one task only goes back to the task's value.
#[test]
fn a_variant_preset_applies_over_the_task_and_follows_a_task_change() {
    const WITH_PRESET: Algorithm = Algorithm {
        name: "preset-test",
        preset: |task| match task {
            "cheetah-run" => &[("lr", "5e-4"), ("batch_size", "128")],
            _ => &[("batch_size", "128"), ("augmentation", "\"crop\"")],
        },
        ..crate::agent::algos::rad::RAD
    };
    let v = Variant::of(&WITH_PRESET);
    let c = Config::preset("cartpole-swingup", v, ObsKind::Pixels).unwrap();
    let task = pcr("cartpole-swingup");
    assert_eq!(
        (c.batch_size, c.lr, c.action_repeat),
        (128, task.lr, task.action_repeat)
    );
    assert_eq!(c.augmentation, Augmentation::Crop);
    let c = Config::preset("cheetah-run", v, ObsKind::Pixels).unwrap();
    assert_eq!((c.batch_size, c.lr, c.encoder_lr), (128, 5e-4, 5e-4));
    assert_eq!(c.augmentation, pcr("cheetah-run").augmentation);
    let mut c = Config::preset("walker-walk", v, ObsKind::Pixels).unwrap();
    c.apply_set("task=cheetah-run").unwrap();
    assert_eq!((c.lr, c.encoder_lr, c.batch_size), (5e-4, 5e-4, 128));
    c.apply_set("task=cartpole-swingup").unwrap();
    assert_eq!((c.lr, c.batch_size), (task.lr, 128));
    assert_eq!(c.augmentation, Augmentation::Crop);
    // A layer's own value wins over the preset's, whatever the order of its lines.
    c.apply_toml("batch_size = 64\ntask = \"cheetah-run\"\n", "t.toml")
        .unwrap();
    assert_eq!((c.lr, c.batch_size), (5e-4, 64));
    // A preset with a bad value names the variant.
    const BAD: Algorithm = Algorithm {
        name: "bad-preset",
        preset: |_| &[("batch_size", "0")],
        ..crate::agent::algos::rad::RAD
    };
    let m = err(Config::preset(
        "cartpole-swingup",
        Variant::of(&BAD),
        ObsKind::Pixels,
    ));
    assert!(m.contains("bad-preset") && m.contains("batch_size"), "{m}");
}

/// DrQ's and CURL's presets hold their papers' settings over the task's (docs/algorithm.md#drq,
/// #curl), and a change of variant takes them away again.
#[test]
fn the_baselines_presets_follow_their_papers() {
    let v = |name: &str| name.parse::<Variant>().unwrap();
    let d = Config::preset("cheetah-run", v("drq"), ObsKind::Pixels).unwrap();
    assert_eq!(d.augmentation, Augmentation::Shift);
    assert_eq!((d.image_size, d.crop_size()), (84, 84));
    assert!(d.encoder_tanh);
    assert_eq!(d.conv_init, ConvInit::Orthogonal);
    assert_eq!(d.squash, Squash::Exact);
    // One rate on every task: not cheetah's 2e-4.
    assert_eq!(
        (d.lr, d.encoder_lr, d.alpha_lr, d.alpha_beta1),
        (1e-3, 1e-3, 1e-3, 0.9)
    );
    assert_eq!((d.critic_tau, d.encoder_tau), (0.01, 0.01));
    assert_eq!((d.critic_views, d.target_views), (2, 2));
    assert_eq!(
        (d.action_repeat, d.batch_size, d.init_temperature),
        (4, 512, 0.1)
    );
    assert_eq!((d.actor_update_freq, d.target_update_freq), (2, 2));
    d.validate().unwrap();

    let c = Config::preset("cheetah-run", v("curl"), ObsKind::Pixels).unwrap();
    assert_eq!(
        (c.augmentation, c.image_size, c.crop_size()),
        (Augmentation::Crop, 100, 84)
    );
    assert_eq!((c.lr, c.encoder_lr), (2e-4, 2e-4));
    assert_eq!((c.critic_tau, c.encoder_tau), (0.01, 0.05));
    assert_eq!((c.alpha_lr, c.alpha_beta1), (1e-4, 0.5));
    assert_eq!((c.critic_views, c.target_views), (1, 1));
    assert_eq!(c.term_weights(), vec![1.0]);
    assert_eq!(
        (c.squash, c.conv_init),
        (Squash::Rad, ConvInit::DeltaOrthogonal)
    );
    c.validate().unwrap();
    let c = Config::preset("cartpole-swingup", v("curl"), ObsKind::Pixels).unwrap();
    assert_eq!((c.augmentation, c.lr), (Augmentation::Crop, 1e-3));

    // drq, then pcr: the task's and the shared presets come back.
    let mut p = Config::preset("cartpole-swingup", v("drq"), ObsKind::Pixels).unwrap();
    p.apply_set("variant=pcr").unwrap();
    assert_eq!(p, pcr("cartpole-swingup"));
    // A layer's view counts win over the variant's.
    let mut d = Config::preset("cartpole-swingup", v("drq"), ObsKind::Pixels).unwrap();
    d.apply_toml("critic_views = 1\ntarget_views = 3\n", "t.toml")
        .unwrap();
    assert_eq!((d.critic_views, d.target_views), (1, 3));
}
