//! The derived-key rule: a key a layer set is never re-derived from its source.
use super::*;

/// A derived key a layer set keeps its value even when that value equals the one derived from the
/// source: `--seed 11 --set eval_seed=1000001` evaluates with 1000001, not 1000011.
#[test]
fn an_explicit_derived_key_stays_put_even_at_the_derived_value() {
    let sets = [format!("eval_seed={}", 1 + EVAL_SEED_OFFSET)];
    let c = Config::build(&Build {
        task: "cartpole-swingup",
        sets: &sets,
        seed: Some(11),
        ..Default::default()
    })
    .unwrap();
    assert_eq!((c.seed, c.eval_seed), (11, 1 + EVAL_SEED_OFFSET));
    // Unset, it follows: 11 + the offset.
    let c = Config::build(&Build {
        task: "cartpole-swingup",
        seed: Some(11),
        ..Default::default()
    })
    .unwrap();
    assert_eq!(c.eval_seed, 11 + EVAL_SEED_OFFSET);
    // The same for the other derived keys, each set to its derived value before its source moves.
    let mut c = Config::preset("cartpole-swingup", Variant::PCR, ObsKind::Pixels).unwrap();
    c.apply_set(&format!("encoder_lr={}", c.lr)).unwrap();
    c.apply_set(&format!("aux_hidden_dim={}", c.hidden_dim))
        .unwrap();
    c.apply_set(&format!("checkpoint_every={}", c.eval_every))
        .unwrap();
    let (encoder_lr, aux, every) = (c.encoder_lr, c.aux_hidden_dim, c.checkpoint_every);
    c.apply_set("lr=2e-4").unwrap();
    c.apply_set("hidden_dim=256").unwrap();
    c.apply_set("eval_every=5000").unwrap();
    assert_eq!(
        (c.encoder_lr, c.aux_hidden_dim, c.checkpoint_every),
        (encoder_lr, aux, every)
    );
}
