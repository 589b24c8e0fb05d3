//! The counter-based RNG every random draw of an update uses, the same function on the host and in
//! the shaders (sample.wgsl): no state to save, so a checkpoint needs only counters.

/// The purposes of the counter-based draws ([`draw`]'s `stream`): every number in one place, so
/// that no two uses share a stream. sample.wgsl gets the first three as constants.
pub mod stream {
    /// `sample_batch`'s transition index.
    pub const TRANSITION: u32 = 0;
    /// `sample_batch`'s augmentation offsets of the observations.
    pub const OFFSETS_OBS: u32 = 1;
    /// Those of the next observations (crop; translate reuses the observations').
    pub const OFFSETS_NEXT: u32 = 2;
    /// The policy's noise on the next observations (the TD target).
    pub const NEXT_POLICY: u32 = 16;
    /// The policy's noise in the actor loss.
    pub const ACTOR: u32 = 17;
    /// The noise of a sampled action while training.
    pub const ACT: u32 = 18;
    /// The uniform warm-up actions.
    pub const RANDOM_ACTION: u32 = 20;
    /// The offsets of a batch's extra views: view `v` (1 <= v < MAX_VIEWS) of the observations
    /// takes stream `VIEW_OBS + v`, of the next observations `VIEW_NEXT + v`; the positive view
    /// (an independent augmentation of each observation) takes `POSITIVE`.
    pub const VIEW_OBS: u32 = 32;
    pub const VIEW_NEXT: u32 = 40;
    pub const POSITIVE: u32 = 48;
    /// The policy's noise on next-observation view `v >= 1` of the TD target: `VIEW_NEXT_POLICY + v`
    /// (view 0 takes `NEXT_POLICY`).
    pub const VIEW_NEXT_POLICY: u32 = 56;

    /// The policy-noise stream of next-observation view `v` of the TD target.
    pub fn next_policy(v: usize) -> u32 {
        match v {
            0 => NEXT_POLICY,
            v => VIEW_NEXT_POLICY + v as u32,
        }
    }
    /// The most views of the observations or of the next observations a batch may draw.
    pub const MAX_VIEWS: usize = 8;
}

/// The PCG output hash (the RXS-M-XS permutation of one LCG step), wrapping u32 arithmetic:
/// `s = x 747796405 + 2891336453; w = ((s >> ((s >> 28) + 4)) ^ s) 277803737; (w >> 22) ^ w`.
pub fn pcg(x: u32) -> u32 {
    let s = x.wrapping_mul(747796405).wrapping_add(2891336453);
    let w = ((s >> ((s >> 28) + 4)) ^ s).wrapping_mul(277803737);
    (w >> 22) ^ w
}

/// The counter-based RNG every device draw uses, the same function in the shaders (sample.wgsl):
/// `pcg(pcg(pcg(pcg(j) ^ stream) ^ counter) ^ seed)`. `seed` names the run, `counter` the step,
/// `stream` the purpose (0 transition, 1 and 2 augmentation offsets, others free for noise) and
/// `j` the element.
pub fn draw(seed: u32, counter: u32, stream: u32, j: u32) -> u32 {
    pcg(pcg(pcg(pcg(j) ^ stream) ^ counter) ^ seed)
}

/// Element `j` of `randn(seed, counter, stream)`, in f32 exactly as the GPU computes it (up to the
/// driver's log/cos rounding). With `h1 = draw(.., 2j)`, `h2 = draw(.., 2j + 1)`:
/// `u1 = ((h1 >> 8) + 1) 2^-24` in (0, 1], `u2 = (h2 >> 8) 2^-24` in [0, 1),
/// `z = sqrt(-2 ln u1) cos(2 pi u2)`. Evaluated as `ln u1 = -(m + m^2/2 + m^3/3 + m^4/4)` for
/// `m = 1 - u1 < 2^-7` (exact m; a driver's log near 1 is only accurate absolutely, and the sqrt
/// would magnify that) and `cos(2 pi u2) = -cos(2 pi (u2 - 1/2))` (argument in [-pi, pi), where
/// drivers' cos is accurate).
pub fn randn_value(seed: u32, counter: u32, stream: u32, j: u32) -> f32 {
    let h1 = draw(seed, counter, stream, j.wrapping_mul(2));
    let h2 = draw(seed, counter, stream, j.wrapping_mul(2).wrapping_add(1));
    box_muller(h1, h2)
}

const INV_2_24: f32 = 1.0 / 16_777_216.0;

fn box_muller(h1: u32, h2: u32) -> f32 {
    let k1 = (h1 >> 8) + 1;
    let u1 = k1 as f32 * INV_2_24;
    let m = (16_777_216 - k1) as f32 * INV_2_24;
    let ln_u1 = if m < 1.0 / 128.0 {
        -(m + m * m * (0.5 + m * (1.0 / 3.0 + m * 0.25)))
    } else {
        u1.ln()
    };
    let u2 = (h2 >> 8) as f32 * INV_2_24;
    let c = -(2.0 * std::f32::consts::PI * (u2 - 0.5)).cos();
    (-2.0 * ln_u1).sqrt() * c
}
