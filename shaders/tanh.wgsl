// tanh: y = tanh(x); backward dx (+)= dy * (1 - y^2), from the forward output y.
struct Params {
    len: u32, x_off: u32, dy_off: u32, out_off: u32,
    acc: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;    // x (forward) or y (backward)
@group(0) @binding(2) var<storage, read> dy: array<f32>;   // backward only
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

// Not the builtin: drivers may evaluate it as (e^2x - 1) / (e^2x + 1), which is inf / inf past
// |x| ~ 44 and loses relative precision near 0. exp(-2|x|) never overflows; below |x| = 0.25, where
// 1 - exp(-2|x|) would cancel, the odd series to x^7 is used (its next term is under 4e-7 relative).
fn tanh_safe(v: f32) -> f32 {
    let a = abs(v);
    if (a < 0.25) {
        let a2 = a * a;
        return v * (1.0 - a2 * (1.0 / 3.0 - a2 * (2.0 / 15.0 - a2 * (17.0 / 315.0))));
    }
    // 1 - 2t / (1 + t): correctly rounded near saturation (see policy.wgsl's tanh_s).
    let t = exp(-2.0 * a);
    return sign(v) * (1.0 - 2.0 * t / (1.0 + t));
}

@compute @workgroup_size(WG)
fn tanh_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.len) {
        out[p.out_off + i] = tanh_safe(x[p.x_off + i]);
    }
}

@compute @workgroup_size(WG)
fn tanh_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.len) {
        let y = x[p.x_off + i];
        var g = dy[p.dy_off + i] * (1.0 - y * y);
        if (p.acc != 0u) { g += out[p.out_off + i]; }
        out[p.out_off + i] = g;
    }
}
