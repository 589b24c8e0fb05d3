//! The agent's update: every variant learns a fixed batch, the GPU and CPU backends agree, and the
//! gradients of each loss match finite differences.
use pcr_gpu::agent::algos::curl::CURL;
use pcr_gpu::agent::algos::drq::DRQ;
use pcr_gpu::agent::algos::pcr::{PCR, PCR_CONTRASTIVE};
use pcr_gpu::agent::{
    Agent, AgentConfig, Algorithm, Frame, FrameKind, ObsSpec, Part, Replay, ReplayShape, ALGORITHMS,
};

/// An agent's algorithm (the variant).
pub type AuxLoss = &'static Algorithm;
use pcr_gpu::backend::cpu::CpuBackend;
use pcr_gpu::backend::gpu::{GpuBackend, KernelSet, Tuning};
use pcr_gpu::backend::{AugmentMode, Backend, Conv2dShape, Ops};
use rand::{RngExt, SeedableRng};

pub use crate::support::gpu::gpu;

/// Every registered variant.
pub fn all_variants() -> impl Iterator<Item = AuxLoss> {
    ALGORITHMS.iter().copied()
}

/// Tiny pixels: 3 frames of 3 x 9 x 9 translated into 17 x 17 (convs 17 -> 8 -> 6 -> 4 -> 2).
pub fn tiny_pixels() -> ObsSpec {
    ObsSpec::Pixels {
        stack: 3,
        image: 9,
        mode: AugmentMode::Translate,
    }
}

/// Tiny pixels shifted (DrQ's augmentation): 3 frames of 3 x 17 x 17.
pub fn shift_pixels() -> ObsSpec {
    ObsSpec::Pixels {
        stack: 3,
        image: 17,
        mode: AugmentMode::Shift,
    }
}

/// Tiny pixels under the variant's own augmentation: translate (PCR's and RAD's on five of the
/// six tasks), DrQ's shift, CURL's crop (3 frames of 3 x 33 x 33 cropped to 17). Under translate
/// CURL's loss on this 4-filter encoder falls for 15 updates, then its features collapse and it
/// sits at ln 4 (chance over a batch of 4); under its own crop it learns.
pub fn own_pixels(aux: AuxLoss) -> ObsSpec {
    match aux.name {
        "drq" => shift_pixels(),
        "curl" => ObsSpec::Pixels {
            stack: 3,
            image: 33,
            mode: AugmentMode::Crop,
        },
        _ => tiny_pixels(),
    }
}

/// A tiny agent of `aux` with the encoder and policy its preset gives it (DrQ's: tanh after the
/// LayerNorm, orthogonal convs, the exact squash correction).
pub fn tiny(obs: ObsSpec, aux: AuxLoss, batch: usize) -> AgentConfig {
    let drq = std::ptr::eq(aux, &DRQ);
    AgentConfig {
        obs,
        action_dim: 2,
        batch,
        hidden: 16,
        aux_hidden: 12,
        feature_dim: 6,
        filters: 4,
        encoder_tanh: drq,
        conv_init: match drq {
            true => pcr_gpu::nn::Init::Orthogonal {
                gain: pcr_gpu::nn::RELU_GAIN,
            },
            false => pcr_gpu::nn::EncoderConfig::RAD_CONV_INIT,
        },
        squash: match drq {
            true => pcr_gpu::backend::Squash::Exact,
            false => pcr_gpu::backend::Squash::Rad,
        },
        algo: aux,
        views: aux.views,
        target_center: true,
        lr: 1e-3,
        encoder_lr: 1e-3,
        alpha_lr: 1e-4,
        beta1: 0.9,
        alpha_beta1: 0.5,
        adam_eps: 1e-8,
        init_temperature: 0.1,
        discount: 0.99,
        critic_tau: 0.01,
        encoder_tau: 0.05,
        actor_update_freq: 1,
        target_update_freq: 1,
        weights: aux.terms.iter().map(|t| t.weight).collect(),
        seed: 3,
    }
}

/// A replay of `len` transitions in episodes of 5 steps, random frames, actions and rewards.
pub fn filled<B: Ops>(b: &mut B, cfg: &AgentConfig, len: usize, seed: u64) -> Replay {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let kind = match cfg.obs {
        ObsSpec::Pixels { image, .. } => FrameKind::Pixels {
            bytes: 3 * image * image,
        },
        ObsSpec::State { dim } => FrameKind::State { dim },
    };
    let shape = ReplayShape {
        kind,
        capacity: len,
        stack: cfg.obs.stack(),
        action_dim: cfg.action_dim,
        episode_len: 5,
    };
    let mut r = Replay::new(b, shape).unwrap();
    let frame = |rng: &mut rand::rngs::StdRng| -> (Vec<u8>, Vec<f32>) {
        match kind {
            FrameKind::Pixels { bytes } => {
                ((0..bytes).map(|_| rng.random::<u8>()).collect(), vec![])
            }
            FrameKind::State { dim } => (
                vec![],
                (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect(),
            ),
        }
    };
    fn as_frame(f: &(Vec<u8>, Vec<f32>)) -> Frame<'_> {
        if f.1.is_empty() {
            Frame::Pixels(&f.0)
        } else {
            Frame::State(&f.1)
        }
    }
    for t in 0..len {
        if t % 5 == 0 {
            let f = frame(&mut rng);
            r.start_episode(b, as_frame(&f)).unwrap();
        }
        let a: Vec<f32> = (0..cfg.action_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let f = frame(&mut rng);
        r.push(b, &a, rng.random_range(0.0..1.0), as_frame(&f))
            .unwrap();
    }
    r
}

/// `updates` updates on the batch of counter 0 every time: the losses at the first and last.
pub fn fixed_batch<B: Ops>(
    b: &mut B,
    cfg: AgentConfig,
    updates: usize,
) -> Vec<pcr_gpu::agent::Stats> {
    let replay = filled(b, &cfg, 8, 11);
    let mut agent = Agent::new(b, cfg).unwrap();
    let mut out = Vec::new();
    for _ in 0..updates {
        agent.updates = 0;
        agent.update(b, &replay, 0).unwrap();
        let s = agent.stats(b).unwrap();
        assert!(s.non_finite().is_none(), "{s:?}");
        out.push(s);
    }
    out
}

pub fn check_falls(what: &str, st: &[pcr_gpu::agent::Stats], aux: AuxLoss) {
    let (a, z) = (st[0], st[st.len() - 1]);
    assert!(
        z.critic_loss < 0.5 * a.critic_loss,
        "{what}: critic loss {} -> {}",
        a.critic_loss,
        z.critic_loss
    );
    let names: Vec<&str> = a.terms().map(|t| t.0).collect();
    let want: Vec<&str> = aux.terms.iter().map(|t| t.name).collect();
    assert_eq!(names, want, "{what}: the logged terms are the variant's");
    for t in aux.terms {
        let (x0, x1) = (a.term(t.name).unwrap(), z.term(t.name).unwrap());
        assert!(x1 < 0.8 * x0, "{what}: {} {x0} -> {x1}", t.name);
    }
}

/// Updates on the fixed batch: at 40, whether the losses fell far enough depended on the replay's
/// random frames (2 of 5 seeds passed); at 100 all five do.
const NUP: usize = 100;
#[test]
fn every_variant_learns_a_fixed_batch_on_the_cpu() {
    for aux in all_variants() {
        for obs in [own_pixels(aux), ObsSpec::State { dim: 5 }] {
            let st = fixed_batch(&mut CpuBackend::new(), tiny(obs, aux, 4), NUP);
            check_falls(&format!("{aux:?} {obs:?}"), &st, aux);
        }
    }
}

#[test]
fn the_aux_variants_and_drq_learn_a_fixed_batch_on_the_gpu() {
    let mut g = gpu();
    let g = &mut *g;
    for aux in [&PCR, &PCR_CONTRASTIVE, &DRQ, &CURL] {
        let st = fixed_batch(g, tiny(own_pixels(aux), aux, 4), NUP);
        check_falls(&format!("gpu {aux:?}"), &st, aux);
    }
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0.0f32, |m, x| m.max(x.abs()))
}

fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = max_abs(want).max(1e-6);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= tol * scale,
            "{what}[{i}]: gpu {g} cpu {w} (scale {scale})"
        );
    }
}

/// `updates` updates from the same start on both backends: losses, gradients and parameters agree.
pub fn check_same_update(g: &mut GpuBackend, cfg: &AgentConfig, updates: u64, what: &str) {
    let aux = cfg.algo;
    let len = cfg.batch.max(8);
    let mut c = CpuBackend::new();
    let rc = filled(&mut c, cfg, len, 5);
    let rg = filled(g, cfg, len, 5);
    let mut ac = Agent::new(&mut c, cfg.clone()).unwrap();
    let mut ag = Agent::new(g, cfg.clone()).unwrap();
    for step in 0..updates {
        ac.update(&mut c, &rc, step).unwrap();
        ag.update(g, &rg, step).unwrap();
    }
    let (sc, sg) = (ac.stats(&mut c).unwrap(), ag.stats(g).unwrap());
    let rel = |a: f32, b: f32| (a - b).abs() / b.abs().max(1e-3);
    assert!(
        rel(sg.critic_loss, sc.critic_loss) < 1e-3,
        "{what}: {sg:?} vs {sc:?}"
    );
    assert!(
        rel(sg.actor_loss, sc.actor_loss) < 1e-3,
        "{what}: {sg:?} vs {sc:?}"
    );
    for t in aux.terms {
        assert!(
            rel(sg.term(t.name).unwrap(), sc.term(t.name).unwrap()) < 1e-3,
            "{what} {}: {sg:?} vs {sc:?}",
            t.name
        );
    }
    let mut pairs = vec![
        ("critic", &ac.critic.set, &ag.critic.set),
        ("actor", &ac.actor.set, &ag.actor.set),
        (
            "critic_target",
            &ac.critic_target.set,
            &ag.critic_target.set,
        ),
    ];
    if let (Some(x), Some(y)) = (ac.aux_set(), ag.aux_set()) {
        pairs.push(("aux", x, y));
    }
    for (name, pc, pg) in pairs {
        let want = c.read(pc.grads.view()).unwrap();
        let got = g.read(pg.grads.view()).unwrap();
        assert_close(&format!("{what} {aux:?} {name} grads"), &got, &want, 2e-3);
        // Tensor by tensor too, each on its own scale (floored at 1e-3 of the set's, for tensors
        // whose gradient is all but zero), so a small tensor's error is not lost in a large one's.
        let floor = 1e-3 * max_abs(&want);
        for e in pc.spec().entries() {
            let r = e.off..e.off + e.len;
            let scale = max_abs(&want[r.clone()]).max(floor);
            let err = got[r.clone()]
                .iter()
                .zip(&want[r])
                .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                err <= 2e-3 * scale,
                "{what} {aux:?} {name} grads of {}: max error {err:e} on a scale of {scale:e}",
                e.name
            );
        }
        // Adam moves each parameter by about lr per step whatever the gradient's size, so
        // parameters agree to a fraction of lr.
        let want = c.read(pc.params.view()).unwrap();
        let got = g.read(pg.params.view()).unwrap();
        for (i, (x, y)) in got.iter().zip(&want).enumerate() {
            assert!(
                (x - y).abs() <= 0.5 * cfg.lr,
                "{what} {aux:?} {name} params[{i}]: {x} vs {y}"
            );
        }
    }
}

#[test]
fn gpu_and_cpu_give_the_same_update() {
    let mut g = gpu();
    let g = &mut *g;
    for aux in [&PCR, &PCR_CONTRASTIVE, &DRQ, &CURL] {
        check_same_update(g, &tiny(tiny_pixels(), aux, 4), 2, "tiny");
    }
    check_same_update(g, &tiny(shift_pixels(), &DRQ, 4), 2, "tiny shift");
}

/// The path a real GPU takes (tiled matmuls, split-K encoder fc, batch-split conv weight gradients,
/// split bias sums), forced on whatever adapter runs the tests, against the CPU: one whole update.
/// Not two: with the delta-orthogonal init some channels get an exactly-zero gradient, Adam turns
/// its rounding noise into a step of ±1e-10 or 0 depending on the backend, and in the next update
/// relu of a bias at 1e-10 against 0 flips whole masks (seen here at update 2, a 5% gradient
/// difference in one layer with parameters equal to 1e-9).
#[test]
fn gpu_tuned_path_gives_the_cpu_update() {
    let mut guard = gpu();
    let g = &mut *guard;
    g.set_tuning(Some(Tuning::Gpu));
    // Frames of 60 translated into 68: convs 68 -> 33 -> 31 -> 29 -> 27, fc from 4 x 27 x 27.
    let obs = ObsSpec::Pixels {
        stack: 3,
        image: 60,
        mode: AugmentMode::Translate,
    };
    let cfg = tiny(obs, &PCR, 32);
    let conv1 = Conv2dShape {
        n: 32,
        c_in: 9,
        h: 68,
        w: 68,
        c_out: 4,
        stride: 2,
    };
    // The shapes do reach every split (one 64 x 64 output tile for the fc at batch 32).
    assert!(g.dw_splits(conv1) > 1, "conv1 dw unsplit");
    assert!(
        g.reduce_splits(32, 4, 33 * 33) > 1,
        "conv1 bias sum unsplit"
    );
    assert!(g.k_splits(1, 4 * 27 * 27) > 1, "encoder fc unsplit");
    check_gpu_tuned_update(g, &cfg, "gpu-tuned");
}

/// One update under GPU tuning with each kernel set (gemm, its convolutions split over pixels,
/// and direct), against the CPU; the backend's tuning and kernels restored after.
fn check_gpu_tuned_update(g: &mut GpuBackend, cfg: &AgentConfig, what: &str) {
    let kernels = g.kernels();
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        for k in [KernelSet::Gemm, KernelSet::Direct] {
            g.set_kernels(k);
            check_same_update(g, cfg, 1, &format!("{what} {}", k.name()));
        }
    }));
    g.set_tuning(None);
    g.set_kernels(kernels);
    if let Err(e) = r {
        std::panic::resume_unwind(e);
    }
}

/// The same at the paper's layer sizes (32 filters, 84 x 84 crops of 100 so the fc reads 32 x 35 x 35,
/// F = 50, hidden and aux hidden 1024, 6 actions) at batch 4, with both kernel generations: the
/// kernels' tiles meet the real channel and feature counts. With learning rates of zero: Adam's
/// first step is ±lr for any gradient, so at these widths the many coordinates whose gradient is
/// rounding noise move the critic apart on the two backends, and the actor's and aux gradients,
/// taken after the critic's step, differ by percents (seen: 6% on the actor with lr = 1e-3, both
/// kernel generations alike). Unmoved parameters keep every gradient of the update comparable.
/// Crops of 100 into 84, not 84 into 68: there, one of conv1's 123,008 pre-activations is 1.5e-8
/// on the GPU and 0 on the CPU, so its ReLU passes a gradient of 0.005 on one backend only, and
/// conv0's and conv1's gradients differ by 1% (every other tensor, and every activation, within
/// 1e-4): a kink of the loss, not a kernel error.
#[test]
fn gpu_tuned_path_gives_the_cpu_update_at_the_paper_layer_shapes() {
    let mut guard = gpu();
    let g = &mut *guard;
    g.set_tuning(Some(Tuning::Gpu));
    let obs = ObsSpec::Pixels {
        stack: 3,
        image: 100,
        mode: AugmentMode::Crop,
    };
    let cfg = AgentConfig {
        action_dim: 6,
        hidden: 1024,
        aux_hidden: 1024,
        feature_dim: 50,
        filters: 32,
        lr: 0.0,
        encoder_lr: 0.0,
        alpha_lr: 0.0,
        ..tiny(obs, &PCR, 4)
    };
    check_gpu_tuned_update(g, &cfg, "paper shapes");
}

/// Central differences of `loss` over the `k` largest-gradient coordinates of every tensor of
/// `set` (so each conv, fc, LayerNorm and head is checked), against the gradients `grad` the agent
/// wrote; errors are relative to the set's largest gradient.
fn fd_check(
    what: &str,
    b: &mut CpuBackend,
    (agent, replay, part): (&mut Agent, &Replay, Part),
    params: pcr_gpu::backend::Buf,
    (entries, grad): (&[pcr_gpu::nn::Entry], &[f32]),
    k: usize,
) {
    let base = b.read(params.view()).unwrap();
    let scale = grad.iter().fold(0.0f32, |m, g| m.max(g.abs()));
    assert!(scale > 0.0, "{what}: all gradients zero");
    let mut picks = Vec::new();
    for e in entries {
        let mut order: Vec<usize> = (e.off..e.off + e.len).collect();
        order.sort_by(|&i, &j| grad[j].abs().total_cmp(&grad[i].abs()));
        picks.extend(order.into_iter().take(k));
    }
    // f32 losses of a ReLU network: h trades roundoff (~1e-7 / h) against curvature and kinks
    // (~h); at 1e-4 the worst error measured over five replay seeds is ~5e-3 of the largest
    // gradient (at 3e-4 one coordinate of seed 9 straddles a ReLU kink: 1.5e-2), while a real bug
    // (a lost factor, a wrong sign, a missing path) is of order 1.
    let h = 1e-4f32;
    let mut worst = 0.0f32;
    for &i in &picks {
        let mut eval = |d: f32| {
            let mut p = base.clone();
            p[i] += d;
            b.write(params.view(), &p).unwrap();
            agent.loss_grads(b, replay, part).unwrap() as f64
        };
        let fd = ((eval(h) - eval(-h)) / (2.0 * h as f64)) as f32;
        let err = (fd - grad[i]).abs() / scale;
        worst = worst.max(err);
        assert!(
            err < 1e-2,
            "{what}[{i}]: analytic {} finite difference {fd} (largest gradient {scale})",
            grad[i]
        );
    }
    b.write(params.view(), &base).unwrap();
    eprintln!(
        "{what}: worst error {worst:.2e} of the largest gradient over {} coordinates",
        picks.len()
    );
}

#[test]
fn agent_gradients_match_finite_differences() {
    for aux in [&PCR, &PCR_CONTRASTIVE, &DRQ, &CURL] {
        check_fd(aux);
    }
}

/// Each loss of `aux`'s agent (critic, actor, and its auxiliary loss if it has one) against central
/// differences, on a small crop agent at a generic point.
pub fn check_fd(aux: AuxLoss) {
    {
        let mut b = CpuBackend::new();
        // Big enough that the LayerNorms see features with some spread (with 16 mostly-zero
        // features a LayerNorm's 1/std is ~300 and central differences do not converge), and
        // crop rather than translate: translate's zero border makes conv0's pre-activations equal
        // its bias there, a ReLU kink at ~0 that central differences straddle.
        let obs = ObsSpec::Pixels {
            stack: 3,
            image: 37,
            mode: AugmentMode::Crop,
        };
        let mut cfg = tiny(obs, aux, 3);
        cfg.filters = 8;
        if let Some(w) = cfg.weights.get_mut(1) {
            *w = 0.7; // lambda_cons
        }
        let replay = filled(&mut b, &cfg, 6, 9);
        let mut agent = Agent::new(&mut b, cfg).unwrap();
        // A generic point: the init's zero biases sit on ReLU kinks wherever a patch is all
        // zero (the pre-activation is then the bias itself), which central differences straddle.
        let mut rng = rand::rngs::StdRng::seed_from_u64(17);
        let mut sets = vec![
            agent.critic.set.params,
            agent.critic_target.set.params,
            agent.actor.set.params,
        ];
        sets.extend(agent.aux_set().map(|s| s.params));
        for p in sets {
            let v: Vec<f32> = b
                .read(p.view())
                .unwrap()
                .iter()
                .map(|x| x + rng.random_range(-0.05..0.05))
                .collect();
            b.write(p.view(), &v).unwrap();
        }
        let parts = [
            (Part::Critic, "critic"),
            (Part::Actor, "actor"),
            (Part::Aux, "aux"),
        ];
        for (part, name) in parts.into_iter().take(2 + aux.aux.is_some() as usize) {
            agent.testing().freeze_targets = false;
            agent.loss_grads(&mut b, &replay, part).unwrap();
            agent.testing().freeze_targets = true;
            let enc_only = |s: &pcr_gpu::nn::ParamSet| -> Vec<pcr_gpu::nn::Entry> {
                s.spec()
                    .entries()
                    .iter()
                    .filter(|e| e.name.starts_with("enc."))
                    .cloned()
                    .collect()
            };
            let all = |s: &pcr_gpu::nn::ParamSet| s.spec().entries().to_vec();
            type SetRow = (
                &'static str,
                pcr_gpu::backend::Buf,
                pcr_gpu::backend::Buf,
                Vec<pcr_gpu::nn::Entry>,
            );
            let sets: Vec<SetRow> = match part {
                Part::Critic => vec![(
                    "critic",
                    agent.critic.set.params,
                    agent.critic.set.grads,
                    all(&agent.critic.set),
                )],
                Part::Actor => vec![(
                    "actor",
                    agent.actor.set.params,
                    agent.actor.set.grads,
                    all(&agent.actor.set),
                )],
                Part::Aux => {
                    let aux = agent.aux_set().unwrap();
                    vec![
                        ("aux", aux.params, aux.grads, all(aux)),
                        // Only the encoder's range carries the aux gradient.
                        (
                            "critic encoder",
                            agent.critic.set.params,
                            agent.critic.set.grads,
                            enc_only(&agent.critic.set),
                        ),
                    ]
                }
            };
            for (set, params, grads, entries) in sets {
                let g = b.read(grads.view()).unwrap();
                fd_check(
                    &format!("{aux:?} {name} loss, {set}"),
                    &mut b,
                    (&mut agent, &replay, part),
                    params,
                    (&entries, &g),
                    2,
                );
            }
        }
    }
}

/// The aux step reuses the actor step's critic-encoder activations; the result is the same, bit
/// for bit, as recomputing them.
#[test]
fn reusing_the_actor_steps_features_changes_nothing() {
    for aux in [&PCR, &PCR_CONTRASTIVE] {
        let cfg = tiny(tiny_pixels(), aux, 4);
        let mut out = Vec::new();
        for no_reuse in [false, true] {
            let mut b = CpuBackend::new();
            let replay = filled(&mut b, &cfg, 8, 21);
            let mut agent = Agent::new(&mut b, cfg.clone()).unwrap();
            agent.testing().no_reuse = no_reuse;
            for step in 0..4 {
                agent.update(&mut b, &replay, step).unwrap();
            }
            let mut v = b.read(agent.critic.set.params.view()).unwrap();
            v.extend(b.read(agent.aux_set().unwrap().params.view()).unwrap());
            out.push(v);
        }
        assert!(out[0] == out[1], "{aux:?}: reuse changed the update");
    }
}

/// `updates` updates, each followed by a deterministic `act` on a fixed observation and, with
/// `with_q`, `q_value` of that action: (the Qs, the critic's and actor's parameters after).
fn q_after_updates<B: Ops>(
    b: &mut B,
    cfg: &AgentConfig,
    updates: u64,
    with_q: bool,
) -> (Vec<f32>, Vec<f32>) {
    let replay = filled(b, cfg, 8, 31);
    let mut agent = Agent::new(b, cfg.clone()).unwrap();
    let obs: Vec<u8> = (0..3 * 3 * 9 * 9).map(|i| (i * 37 % 251) as u8).collect();
    let mut qs = Vec::new();
    for step in 0..updates {
        agent.update(b, &replay, step).unwrap();
        let a = agent.act(b, Frame::Pixels(&obs), true, 0).unwrap();
        if with_q {
            qs.push(agent.q_value(b, &a).unwrap());
        }
    }
    if with_q {
        let err = agent.q_value(b, &[0.0; 3]).unwrap_err().to_string();
        assert!(err.contains("expected 2"), "{err}");
    }
    let mut v = b.read(agent.critic.set.params.view()).unwrap();
    v.extend(b.read(agent.actor.set.params.view()).unwrap());
    (qs, v)
}

/// Evaluation's Q at the start state reads the critic between updates through the first rows of
/// the batch buffers: the updates after it are bit for bit those of a run without it, and the GPU
/// gives the CPU's Q.
#[test]
fn q_value_leaves_training_unchanged_and_gpu_equals_cpu() {
    let cfg = tiny(tiny_pixels(), &PCR, 4);
    let mut b = CpuBackend::new();
    let (qs, with_q) = q_after_updates(&mut b, &cfg, 4, true);
    let (_, without) = q_after_updates(&mut b, &cfg, 4, false);
    assert!(with_q == without, "q_value changed the updates after it");
    assert!(qs.iter().all(|q| q.is_finite()), "{qs:?}");
    assert!(qs.windows(2).any(|w| w[0] != w[1]), "Q never moved: {qs:?}");

    let mut g = gpu();
    let (gq, _) = q_after_updates(&mut *g, &cfg, 4, true);
    assert_close("q_value", &gq, &qs, 1e-4);
}
