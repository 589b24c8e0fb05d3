// InfoNCE's non-matmul parts (the host does kw = k W^T, logits = q kw^T and the gradient products
// with the matmul op):
//   softmax_xent — row softmax of logits[n, n] minus the row max, and the mean cross-entropy with
//                  the diagonal as labels, log(sum_j e^(l_ij - m_i)) - (l_ii - m_i). One workgroup;
//                  each invocation takes whole rows, then a tree over the row losses. mask: 1 writes
//                  prob, 2 the loss, both through `out` (the host gives each output buffer a dispatch).
//   dlogits      — dlogits = (prob - I) * scale / n, elementwise.
struct Params {
    n: u32, src_off: u32, prob_off: u32, loss_off: u32,   // src: logits (forward) or prob (backward)
    dl_off: u32, mask: u32, scale: f32, _pad: u32,
}
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

var<workgroup> red: array<f32, WG>;

@compute @workgroup_size(WG)
fn softmax_xent(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var r = li; r < p.n; r += WG) {
        let base = p.src_off + r * p.n;
        var m = src[base];
        for (var j = 1u; j < p.n; j++) { m = max(m, src[base + j]); }
        var z = 0.0;
        for (var j = 0u; j < p.n; j++) { z += exp(src[base + j] - m); }
        if ((p.mask & 1u) != 0u) {
            for (var j = 0u; j < p.n; j++) {
                out[p.prob_off + r * p.n + j] = exp(src[base + j] - m) / z;
            }
        }
        s += log(z) - (src[base + r] - m);
    }
    red[li] = s;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w >>= 1u) {
        if (li < w) { red[li] += red[li + w]; }
        workgroupBarrier();
    }
    if (li == 0u && (p.mask & 2u) != 0u) { out[p.loss_off] = red[0] / f32(p.n); }
}

@compute @workgroup_size(WG)
fn dlogits(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i < p.n * p.n) {
        let r = i / p.n;
        var v = src[p.src_off + i];
        if (i - r * p.n == r) { v -= 1.0; }
        out[p.dl_off + i] = v * p.scale / f32(p.n);
    }
}
