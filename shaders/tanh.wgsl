// tanh: y = tanh(x); backward dx (+)= dy * (1 - y^2), from the forward output y.
struct Params {
    len: u32, x_off: u32, dy_off: u32, out_off: u32,
    acc: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;    // x (forward) or y (backward)
@group(0) @binding(2) var<storage, read> dy: array<f32>;   // backward only
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn tanh_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i < p.len) {
        out[p.out_off + i] = tanh_s(x[p.x_off + i]);
    }
}

@compute @workgroup_size(WG)
fn tanh_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = elem(gid, nwg);
    if (i < p.len) {
        let y = x[p.x_off + i];
        var g = dy[p.dy_off + i] * (1.0 - y * y);
        if (p.acc != 0u) { g += out[p.out_off + i]; }
        out[p.out_off + i] = g;
    }
}
