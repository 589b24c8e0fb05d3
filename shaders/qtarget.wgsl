// qtarget: the clipped double-Q pieces. min2 (forward, and backward with the gradient to the
// smaller, q1 on a tie) and the soft TD target y = r + discount * not_done * (min(q1, q2) -
// exp(log_alpha[0]) * logp), forward only. Elementwise, one invocation per element.
// Outputs go through the one read_write binding `y`: min2_bwd writes dq1 at y_off and dq2 at y2_off
// as `mask` says (bit 0, bit 1), so both may be ranges of one buffer.
struct Params {
    n: u32, mask: u32, acc: u32, _p0: u32,
    q1_off: u32, q2_off: u32, c_off: u32, nd_off: u32,   // c: dout (min2_bwd) or r (td_target)
    logp_off: u32, la_off: u32, y_off: u32, y2_off: u32,
    discount: f32, _p1: u32, _p2: u32, _p3: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> q1: array<f32>;
@group(0) @binding(2) var<storage, read> q2: array<f32>;
@group(0) @binding(3) var<storage, read> c: array<f32>;
@group(0) @binding(4) var<storage, read> not_done: array<f32>;
@group(0) @binding(5) var<storage, read> logp: array<f32>;
@group(0) @binding(6) var<storage, read> log_alpha: array<f32>;
@group(0) @binding(7) var<storage, read_write> y: array<f32>;

@compute @workgroup_size(WG)
fn min2_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i >= p.n) { return; }
    let a = q1[p.q1_off + i];
    let b = q2[p.q2_off + i];
    y[p.y_off + i] = select(b, a, a <= b);
}

@compute @workgroup_size(WG)
fn min2_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i >= p.n) { return; }
    let first = q1[p.q1_off + i] <= q2[p.q2_off + i];
    let d = c[p.c_off + i];
    if ((p.mask & 1u) != 0u) {
        var g = select(0.0, d, first);
        if (p.acc != 0u) { g += y[p.y_off + i]; }
        y[p.y_off + i] = g;
    }
    if ((p.mask & 2u) != 0u) {
        var g = select(d, 0.0, first);
        if (p.acc != 0u) { g += y[p.y2_off + i]; }
        y[p.y2_off + i] = g;
    }
}

@compute @workgroup_size(WG)
fn td_target(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i >= p.n) { return; }
    let a = q1[p.q1_off + i];
    let b = q2[p.q2_off + i];
    let m = select(b, a, a <= b);
    let alpha = exp(log_alpha[p.la_off]);
    y[p.y_off + i] = c[p.c_off + i] + p.discount * not_done[p.nd_off + i] * (m - alpha * logp[p.logp_off + i]);
}
