// reduce: out[b] (+)= scale * sum_{i, j} x[i, b, j] over x viewed as [outer, mid, inner].
// sum_axes: one workgroup per output element and split of `outer` (workgroup z sums i in
// [z os, (z + 1) os) into out[z mid + b]; the host adds the splits' slabs); each invocation sums a
// strided share, then a tree in workgroup memory. sum_axes_serial: one invocation per output summing in order, for short sums
// (bias gradients over a batch), where a workgroup and its barriers per output cost more than the
// work. No atomics in either, so the result is the same bits every run.
struct Params {
    outer: u32, mid: u32, inner: u32, acc: u32,
    x_off: u32, out_off: u32, scale: f32, os: u32,   // os: outer per split (sum_axes)
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

var<workgroup> part: array<f32, WG>;

@compute @workgroup_size(WG)
fn sum_axes(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) li: u32) {
    let b = wg.x + wg.y * nwg.x;
    let i0 = wg.z * p.os;
    let total = (min(p.outer, i0 + p.os) - i0) * p.inner;
    var s = 0.0;
    if (b < p.mid) {
        if (p.inner == 1u) {
            for (var i = li; i < total; i += WG) {
                s += x[p.x_off + (i0 + i) * p.mid + b];
            }
        } else {
            for (var e = li; e < total; e += WG) {
                let i = e / p.inner;
                let j = e - i * p.inner;
                s += x[p.x_off + ((i0 + i) * p.mid + b) * p.inner + j];
            }
        }
    }
    part[li] = s;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w >>= 1u) {
        if (li < w) { part[li] += part[li + w]; }
        workgroupBarrier();
    }
    if (li == 0u && b < p.mid) {
        let o = p.out_off + wg.z * p.mid + b;
        var v = p.scale * part[0];
        if (p.acc != 0u) { v += out[o]; }
        out[o] = v;
    }
}

@compute @workgroup_size(WG)
fn sum_axes_serial(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = gid.x + gid.y * nwg.x * WG;
    if (b >= p.mid) { return; }
    var s = 0.0;
    for (var i = 0u; i < p.outer; i++) {
        let base = p.x_off + (i * p.mid + b) * p.inner;
        for (var j = 0u; j < p.inner; j++) {
            s += x[base + j];
        }
    }
    var v = p.scale * s;
    if (p.acc != 0u) { v += out[p.out_off + b]; }
    out[p.out_off + b] = v;
}
