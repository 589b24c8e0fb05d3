// mse: loss = mean (pred - targ)^2 over all elements (one workgroup, a tree); backward
// dp (+)= scale * 2 (pred - targ) / len.
struct Params {
    len: u32, p_off: u32, t_off: u32, out_off: u32,
    acc: u32, scale: f32, _p0: u32, _p1: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> pred: array<f32>;
@group(0) @binding(2) var<storage, read> targ: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

var<workgroup> red: array<f32, WG>;

@compute @workgroup_size(WG)
fn mse_fwd(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var i = li; i < p.len; i += WG) {
        let d = pred[p.p_off + i] - targ[p.t_off + i];
        s += d * d;
    }
    red[li] = s;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w >>= 1u) {
        if (li < w) { red[li] += red[li + w]; }
        workgroupBarrier();
    }
    if (li == 0u) { out[p.out_off] = red[0] / f32(p.len); }
}

@compute @workgroup_size(WG)
fn mse_bwd(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.len) {
        var g = p.scale * 2.0 * (pred[p.p_off + i] - targ[p.t_off + i]) / f32(p.len);
        if (p.acc != 0u) { g += out[p.out_off + i]; }
        out[p.out_off + i] = g;
    }
}
