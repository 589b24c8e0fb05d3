// sample: the counter-based RNG (the same function as backend::rl::draw on the host) and the ops
// built on it. sample_batch draws a replay minibatch, one invocation per sample: transition
// t = draw(seed, counter, 0, i) % size (seed, counter and size read from `key`, so the uniform block
// stays the same from one update to the next; size clamped into 1..=cap), its frame ids (obs: table row [0, S), next obs: [1, S]), its
// action and reward, and augmentation offsets draw(.., 1, 2i + k) % (max_off + 1) (next obs: the same
// ones if `same`, else stream 2). randn writes Box-Muller normals, randint draw(.., stream, j) %
// (max_off + 1), one invocation per element.
// Every output, u32 or f32, goes through the one read_write binding `y` (f32 as bitcast bits, so the
// gather is exact) at its own offset; outputs in different buffers take one dispatch each, `mask`
// saying which this one writes. Five storage bindings in all.
struct Params {
    key_off: u32, cap: u32, _p3: u32, n: u32,
    stack: u32, a: u32, max_off: u32, same: u32,
    mask: u32, table_off: u32, act_off: u32, rew_off: u32,   // mask: 1 idx_obs, 2 idx_next,
    y_io: u32, y_in: u32, y_oo: u32, y_on: u32,              // 4 offs_obs, 8 offs_next, 16 act, 32 rew
    y_act: u32, y_rew: u32, stream: u32, len: u32,           // stream, len, y_out: randn, randint
    y_out: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> key: array<u32>;
@group(0) @binding(2) var<storage, read> table: array<u32>;
@group(0) @binding(3) var<storage, read> actions: array<f32>;
@group(0) @binding(4) var<storage, read> rewards: array<f32>;
@group(0) @binding(5) var<storage, read_write> y: array<u32>;

@compute @workgroup_size(WG)
fn sample_batch(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i >= p.n) { return; }
    let seed = key[p.key_off];
    let counter = key[p.key_off + 1u];
    let size = clamp(key[p.key_off + 2u], 1u, p.cap);
    let st = p.stack;
    let t = draw(seed, counter, STREAM_TRANSITION, i) % size;
    let row = p.table_off + t * (st + 1u);
    for (var j = 0u; j < st; j++) {
        if ((p.mask & 1u) != 0u) { y[p.y_io + i * st + j] = table[row + j]; }
        if ((p.mask & 2u) != 0u) { y[p.y_in + i * st + j] = table[row + 1u + j]; }
    }
    let range = p.max_off + 1u;
    for (var k = 2u * i; k < 2u * i + 2u; k++) {
        let o = draw(seed, counter, STREAM_OFFSETS_OBS, k) % range;
        if ((p.mask & 4u) != 0u) { y[p.y_oo + k] = o; }
        if ((p.mask & 8u) != 0u) {
            var o2 = o;
            if (p.same == 0u) { o2 = draw(seed, counter, STREAM_OFFSETS_NEXT, k) % range; }
            y[p.y_on + k] = o2;
        }
    }
    if ((p.mask & 16u) != 0u) {
        for (var k = 0u; k < p.a; k++) {
            y[p.y_act + i * p.a + k] = bitcast<u32>(actions[p.act_off + t * p.a + k]);
        }
    }
    if ((p.mask & 32u) != 0u) { y[p.y_rew + i] = bitcast<u32>(rewards[p.rew_off + t]); }
}

const INV_2_24: f32 = 5.9604644775390625e-8;
const TWO_PI: f32 = 6.283185307179586;

// z = sqrt(-2 ln u1) cos(2 pi u2), u1 = ((h1 >> 8) + 1) 2^-24 in (0, 1], u2 = (h2 >> 8) 2^-24. As
// backend::rl::randn_value: ln u1 by its series in m = 1 - u1 (exact) below 2^-7, where the built-in
// log is only accurate absolutely; cos(2 pi u2) as -cos(2 pi (u2 - 1/2)), argument in [-pi, pi).
@compute @workgroup_size(WG)
fn randn(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = elem(gid, nwg);
    if (j >= p.len) { return; }
    let seed = key[p.key_off];
    let counter = key[p.key_off + 1u];
    let h1 = draw(seed, counter, p.stream, 2u * j);
    let h2 = draw(seed, counter, p.stream, 2u * j + 1u);
    let k1 = (h1 >> 8u) + 1u;
    let u1 = f32(k1) * INV_2_24;
    let m = f32(16777216u - k1) * INV_2_24;
    var ln_u1: f32;
    if (m < 1.0 / 128.0) {
        ln_u1 = -(m + m * m * (0.5 + m * (1.0 / 3.0 + m * 0.25)));
    } else {
        ln_u1 = log(u1);
    }
    let u2 = f32(h2 >> 8u) * INV_2_24;
    let c = -cos(TWO_PI * (u2 - 0.5));
    y[p.y_out + j] = bitcast<u32>(sqrt(-2.0 * ln_u1) * c);
}

// Uniform integers in [0, max_off] (max_off < u32::MAX; range = max_off + 1 as for the offsets).
@compute @workgroup_size(WG)
fn randint(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = elem(gid, nwg);
    if (j >= p.len) { return; }
    let seed = key[p.key_off];
    let counter = key[p.key_off + 1u];
    y[p.y_out + j] = draw(seed, counter, p.stream, j) % (p.max_off + 1u);
}
