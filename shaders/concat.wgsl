// concat: out[n, fa + fb] = [a[n, fa], b[n, fb]]; split, its backward, writes one column block of
// src[n, fa + fb] into out[n, width] (+)= src[:, col0 .. col0 + width] per dispatch.
struct Params {
    n: u32, fa: u32, fb: u32, a_off: u32,      // split: a is src
    b_off: u32, out_off: u32, acc: u32, col0: u32,
    width: u32, _p0: u32, _p1: u32, _p2: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;   // concat only
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(WG)
fn concat(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    let w = p.fa + p.fb;
    if (i < p.n * w) {
        let r = i / w;
        let c = i - r * w;
        var v: f32;
        if (c < p.fa) {
            v = a[p.a_off + r * p.fa + c];
        } else {
            v = b[p.b_off + r * p.fb + (c - p.fa)];
        }
        out[p.out_off + i] = v;
    }
}

@compute @workgroup_size(WG)
fn split(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.n * p.width) {
        let r = i / p.width;
        let c = i - r * p.width;
        var v = a[p.a_off + r * (p.fa + p.fb) + p.col0 + c];
        if (p.acc != 0u) { v += out[p.out_off + i]; }
        out[p.out_off + i] = v;
    }
}
