// relu: y = max(x, 0) (NaN passes through, as on the CPU); backward dx (+)= dy * (y > 0), from the
// forward output y.
struct Params {
    len: u32, x_off: u32, dy_off: u32, out_off: u32,
    acc: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;    // x (forward) or y (backward)
@group(0) @binding(2) var<storage, read> dy: array<f32>;   // backward only
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn relu_fwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.len) {
        let v = x[p.x_off + i];
        out[p.out_off + i] = select(v, 0.0, v < 0.0);
    }
}

@compute @workgroup_size(WG)
fn relu_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.len) {
        var g = select(0.0, dy[p.dy_off + i], x[p.x_off + i] > 0.0);
        if (p.acc != 0u) { g += out[p.out_off + i]; }
        out[p.out_off + i] = g;
    }
}
